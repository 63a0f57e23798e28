//! Every config file shipped in `deploy/` parses and validates, and the `stride`
//! binary documents every option in `--help`. (As an integration test of this
//! package it also makes `cargo test --workspace` build the `stride` binary that
//! the multi-process tests in `tests/` run.)

use std::path::{Path, PathBuf};

use stride_actor::ActorConfig;
use stride_deploy::experiment::ExperimentSpec;
use stride_deploy::run_config::RunConfig;
use stride_replay::ReplayConfig;

fn toml_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).expect("deploy dir") {
        let path = entry.expect("entry").path();
        if path.is_dir() {
            files.extend(toml_files(&path));
        } else if path.extension().is_some_and(|e| e == "toml") && path.file_name().is_some_and(|n| n != "Cargo.toml") {
            files.push(path);
        }
    }
    files
}

#[test]
fn every_shipped_config_parses_and_validates() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let files = toml_files(root);
    assert!(files.len() >= 3, "expected the sample configs, found {files:?}");
    for path in files {
        let text = std::fs::read_to_string(&path).expect("readable");
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if name == "replay.toml" || name.starts_with("replay-") {
            let config: ReplayConfig = toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            config.validate().unwrap_or_else(|p| panic!("{}: {p:?}", path.display()));
        } else if name == "learner.toml" {
            let config: stride_learner::LearnerConfig =
                toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            config.validate().unwrap_or_else(|p| panic!("{}: {p:?}", path.display()));
        } else if name == "actor.toml" || name.starts_with("actor-") {
            let config: ActorConfig = toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            config.validate().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        } else if path.parent().is_some_and(|d| d.ends_with("experiments")) {
            ExperimentSpec::load(&path.display().to_string()).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        } else {
            RunConfig::load(Some(&path)).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        }
    }
}

#[test]
fn every_option_and_subcommand_is_documented() {
    use clap::CommandFactory;
    fn check(cmd: &clap::Command, path: &str) {
        for arg in cmd.get_arguments() {
            if arg.get_id() == "help" || arg.get_id() == "version" {
                continue;
            }
            assert!(arg.get_help().is_some(), "`{path} --{}` has no help text", arg.get_id());
        }
        for sub in cmd.get_subcommands() {
            assert!(sub.get_about().is_some(), "`{path} {}` has no description", sub.get_name());
            check(sub, &format!("{path} {}", sub.get_name()));
        }
    }
    let cmd = stride_deploy::cli::Cli::command();
    cmd.clone().debug_assert();
    check(&cmd, "stride");
}

#[test]
fn the_binary_answers_help() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_stride")).arg("--help").output().expect("stride runs");
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("replay"));
}
