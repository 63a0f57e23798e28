//! Actors that follow a learner (evaluators) across real processes: a live
//! learner that has not published yet is waited for as long as it answers
//! health checks, and a learner that never answers makes the actor fail with
//! a reason instead of hanging. (That version 0 is streamed at once is
//! tested beside the policy service.)

use std::time::{Duration, Instant};

use stride_proto::metric_lines::{EpisodeRecord, read_records};
use stride_tests::{ChildGuard, start_service, unique_prefix};

/// An evaluator config following `learner` at δt 0.01 with `metrics`.
fn evaluator_toml(learner: &str, prefix: &str, metrics: &std::path::Path, wait_for_learner: f64) -> String {
    format!(
        "actor_id = 9\nseed = 1\nservice_prefix = \"{prefix}\"\npublish = false\nwait_for_learner_seconds = {wait_for_learner}\n\
         metrics_path = \"{}\"\n[env]\nname = \"pendulum\"\ndt = 0.01\nepisode_seconds = 2.0\n\
         [policy]\nkind = \"learned\"\nlearner = \"{learner}\"\ndeterministic = true\nepisodes_per_version = 1\n",
        metrics.display()
    )
}

/// Waits until `guard`'s log contains `needle`, failing if it exits first.
fn wait_for_log(guard: &mut ChildGuard, needle: &str, timeout: Duration) -> anyhow::Result<()> {
    let deadline = Instant::now() + timeout;
    while !guard.log().contains(needle) {
        anyhow::ensure!(guard.pid().is_some(), "exited before logging {needle:?}:\n{}", guard.log());
        if let Ok(status) = guard.wait(Duration::from_millis(50)) {
            anyhow::bail!("exited ({status}) before logging {needle:?}:\n{}", guard.log());
        }
        anyhow::ensure!(Instant::now() < deadline, "no {needle:?} within {timeout:?}:\n{}", guard.log());
    }
    Ok(())
}

#[test]
fn an_evaluator_waits_for_a_live_learner_that_has_not_published_yet() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let prefix = unique_prefix("follow");
    let (_replay, replay_addr) =
        start_service("replay", dir.path(), &["replay", "--service-prefix", &prefix, "--min-size", "64"])?;
    // The replay is empty, so the learner serves health checks but publishes
    // nothing until data arrives (it needs a table to size its networks).
    let learner_toml = dir.path().join("learner.toml");
    std::fs::write(
        &learner_toml,
        format!(
            "replay = \"http://{replay_addr}\"\nhidden = [16, 16]\nbatch_size = 32\nupdates = 400\npublish_every = 100\n\
             seed = 3\n[sampler]\nmode = \"adaptive\"\n"
        ),
    )?;
    let (_learner, learner_addr) =
        start_service("learner", dir.path(), &["learner", "--config", learner_toml.to_str().unwrap()])?;

    let metrics = dir.path().join("eval.jsonl");
    let eval_toml = dir.path().join("eval.toml");
    // Gives up after 1 s of silence: the wait below lasts far longer, so the
    // evaluator is still there only because the learner keeps answering.
    std::fs::write(&eval_toml, evaluator_toml(&format!("http://{learner_addr}"), &prefix, &metrics, 1.0))?;
    let mut eval = ChildGuard::spawn(
        "evaluator",
        &["actor", "--config", eval_toml.to_str().unwrap()],
        &dir.path().join("eval.log"),
    )?;
    wait_for_log(&mut eval, "waiting for the learner's first policy version", Duration::from_secs(60))?;
    assert!(!eval.log().contains("does not answer"), "the learner answers health checks:\n{}", eval.log());

    // Data arrives; the learner publishes version 0 and trains; the evaluator plays.
    let mut actor = ChildGuard::spawn(
        "actor",
        &["actor", "--actor-id", "1", "--dt", "0.01", "--seed", "5", "--episodes", "2", "--service-prefix", &prefix],
        &dir.path().join("actor.log"),
    )?;
    assert!(actor.wait(Duration::from_secs(120))?.success(), "{}", actor.log());
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let played: Vec<Option<u64>> =
            read_records::<EpisodeRecord>(&metrics)?.into_iter().map(|e| e.policy_version).collect();
        if played.contains(&Some(4)) {
            break;
        }
        anyhow::ensure!(
            eval.pid().is_some() && eval.wait(Duration::from_millis(100)).is_err(),
            "evaluator exited:\n{}",
            eval.log()
        );
        anyhow::ensure!(Instant::now() < deadline, "versions played: {played:?}\nevaluator:\n{}", eval.log());
    }
    Ok(())
}

#[test]
fn an_evaluator_fails_on_a_learner_that_never_answers() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    // A loopback port nobody listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let metrics = dir.path().join("eval.jsonl");
    let eval_toml = dir.path().join("eval.toml");
    let prefix = unique_prefix("follow-dead");
    std::fs::write(&eval_toml, evaluator_toml(&format!("http://127.0.0.1:{port}"), &prefix, &metrics, 1.0))?;
    let mut eval = ChildGuard::spawn(
        "evaluator",
        &["actor", "--config", eval_toml.to_str().unwrap()],
        &dir.path().join("eval.log"),
    )?;
    let status = eval.wait(Duration::from_secs(60))?;
    let log = eval.log();
    assert!(!status.success(), "{log}");
    assert!(log.contains(&format!("the learner at http://127.0.0.1:{port} has not answered")), "{log}");
    Ok(())
}
