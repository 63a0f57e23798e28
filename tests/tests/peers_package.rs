//! The peer scripts of `bench/peers` (d3rlpy CQL and BC on stride's MCAP
//! datasets, `offline_peers.py`; the CORL and JaxCQL timing harnesses) held to
//! the standard of the rest: their pytest tests, `ruff check`, `ruff format
//! --check` and `mypy`, with the pinned tools of `bench/peers/.venv` and the
//! config in `bench/peers/pyproject.toml`, run by `cargo test --workspace`.
//!
//! The venv is made by `bench/peers/setup.sh` on first use (d3rlpy and torch from
//! PyPI: a few minutes and ~6 GB the first time, a check of the imports after);
//! the tests read `stride_actor` from this checkout, whose extension module the
//! Python actors' venv builds, and play Rust envs with the workspace's `stride`
//! binary.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn peers_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/peers")
}

/// The peers' interpreter, after `setup.sh` (once per test process).
fn python() -> anyhow::Result<PathBuf> {
    static PYTHON: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    PYTHON
        .get_or_init(|| {
            // stride_actor's extension module (read from the checkout by the peers).
            stride_actor::python::interpreter().map_err(|e| e.to_string())?;
            let out = Command::new("bash")
                .arg(peers_dir().join("setup.sh"))
                .output()
                .map_err(|e| format!("running bench/peers/setup.sh: {e}"))?;
            if !out.status.success() {
                return Err(format!(
                    "bench/peers/setup.sh failed ({}):\n{}\n{}",
                    out.status,
                    String::from_utf8_lossy(&out.stdout),
                    String::from_utf8_lossy(&out.stderr)
                ));
            }
            Ok(peers_dir().join(".venv/bin/python"))
        })
        .clone()
        .map_err(anyhow::Error::msg)
}

/// Runs `python -m <args>` in `bench/peers`; fails with its output.
fn run(args: &[&str]) -> anyhow::Result<()> {
    // The tests that play Rust envs or read `stride inspect` run, not skip.
    let stride = stride_tests::stride_bin();
    stride_tests::python_module(&python()?, &peers_dir(), args, &[("STRIDE_BIN", stride.as_os_str())])
}

#[test]
fn the_peers_pytest_tests_pass() -> anyhow::Result<()> {
    run(&["pytest", "-q", "-p", "no:cacheprovider", "tests"])
}

#[test]
fn ruff_finds_nothing_in_the_peers_and_their_code_is_formatted() -> anyhow::Result<()> {
    run(&["ruff", "check", "--no-cache", "."])?;
    run(&["ruff", "format", "--check", "--no-cache", "."])
}

#[test]
fn mypy_finds_nothing_in_the_peers() -> anyhow::Result<()> {
    run(&["mypy", "--cache-dir", "/dev/null"])
}
