//! The Python package `stride_actor` held to the Rust crates' standard: its
//! pytest tests, `ruff check`, `ruff format --check` and `mypy`, with the
//! venv's pinned tools and the config in `actor/python/pyproject.toml`, run by
//! `cargo test --workspace` like every other test.

/// Runs `python -m <args>` in `actor/python`; fails with its output.
fn run(args: &[&str]) -> anyhow::Result<()> {
    let python = stride_actor::python::interpreter()?;
    stride_tests::python_module(&python, &stride_actor::python::package_dir(), args, &[])
}

#[test]
fn the_packages_pytest_tests_pass() -> anyhow::Result<()> {
    // No cache directory in the checkout.
    run(&["pytest", "-q", "-p", "no:cacheprovider", "tests"])
}

#[test]
fn ruff_finds_nothing_and_the_code_is_formatted() -> anyhow::Result<()> {
    run(&["ruff", "check", "--no-cache", "."])?;
    run(&["ruff", "format", "--check", "--no-cache", "."])
}

#[test]
fn mypy_finds_nothing() -> anyhow::Result<()> {
    run(&["mypy", "--cache-dir", "/dev/null"])
}
