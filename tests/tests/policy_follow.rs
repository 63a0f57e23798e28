//! Actors that follow a learner (evaluators) across real processes: a live
//! learner that has not published yet is waited for as long as it answers
//! health checks, and a learner that never answers makes the actor fail with
//! a reason instead of hanging, and a learner holding for two evaluators
//! trains on when one of them is killed mid-hold. (That version 0 is streamed
//! at once is tested beside the policy service.)

use std::time::{Duration, Instant};

use stride_proto::metric_lines::{EpisodeRecord, read_records};
use stride_tests::{ChildGuard, start_service, unique_prefix};

/// Evaluator 9's config following `learner` at δt 0.01 with `metrics`.
fn evaluator_toml(learner: &str, prefix: &str, metrics: &std::path::Path, wait_for_learner: f64) -> String {
    evaluator_toml_with_id(9, learner, prefix, metrics, wait_for_learner)
}

/// An evaluator config with `actor_id` following `learner` at δt 0.01 with `metrics`.
fn evaluator_toml_with_id(
    actor_id: u32,
    learner: &str,
    prefix: &str,
    metrics: &std::path::Path,
    wait_for_learner: f64,
) -> String {
    format!(
        "actor_id = {actor_id}\nseed = 1\nservice_prefix = \"{prefix}\"\npublish = false\nwait_for_learner_seconds = {wait_for_learner}\n\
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
        let played = versions_played(&metrics)?;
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

/// The versions an evaluator's metric lines say it played, in order.
fn versions_played(metrics: &std::path::Path) -> anyhow::Result<Vec<Option<u64>>> {
    Ok(read_records::<EpisodeRecord>(metrics)?.into_iter().map(|e| e.policy_version).collect())
}

#[test]
fn a_holding_learner_trains_on_when_one_of_its_evaluators_is_killed_mid_hold() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let prefix = unique_prefix("follow-hold-kill");
    let (_replay, replay_addr) =
        start_service("replay", dir.path(), &["replay", "--service-prefix", &prefix, "--min-size", "64"])?;
    let mut actor = ChildGuard::spawn(
        "actor",
        &["actor", "--actor-id", "1", "--dt", "0.01", "--seed", "5", "--episodes", "2", "--service-prefix", &prefix],
        &dir.path().join("actor.log"),
    )?;
    assert!(actor.wait(Duration::from_secs(120))?.success(), "{}", actor.log());
    // Holds at steps 100, 200, 300 and 400 for versions 0–3, each for two
    // evaluators, at most 3 s each; version 4 is the end of training.
    let learner_toml = dir.path().join("learner.toml");
    std::fs::write(
        &learner_toml,
        format!(
            "replay = \"http://{replay_addr}\"\nhidden = [16, 16]\nbatch_size = 32\nupdates = 400\npublish_every = 100\n\
             hold_for_evaluators = 2\nhold_timeout_seconds = 3\nseed = 3\n"
        ),
    )?;
    let (mut learner, learner_addr) =
        start_service("learner", dir.path(), &["learner", "--config", learner_toml.to_str().unwrap()])?;
    let learner_url = format!("http://{learner_addr}");
    let mut evaluators = Vec::new();
    for id in [9, 10] {
        let metrics = dir.path().join(format!("eval-{id}.jsonl"));
        let toml = dir.path().join(format!("eval-{id}.toml"));
        std::fs::write(&toml, evaluator_toml_with_id(id, &learner_url, &prefix, &metrics, 30.0))?;
        let guard = ChildGuard::spawn(
            &format!("evaluator-{id}"),
            &["actor", "--config", toml.to_str().unwrap()],
            &dir.path().join(format!("eval-{id}.log")),
        )?;
        evaluators.push((guard, metrics));
    }
    let [(doomed, doomed_metrics), (survivor, survivor_metrics)] = &mut evaluators[..] else { unreachable!() };

    // Evaluator 9 dies by SIGKILL once it has played version 0: it reports
    // nothing more, so a later hold (or this one, if the report was not yet
    // sent) can only end at its timeout.
    let deadline = Instant::now() + Duration::from_secs(120);
    while !versions_played(doomed_metrics)?.contains(&Some(0)) {
        anyhow::ensure!(Instant::now() < deadline, "evaluator 9 never played version 0:\n{}", doomed.log());
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!doomed.kill9()?.success());

    // The learner finishes and the surviving evaluator plays its last version.
    let deadline = Instant::now() + Duration::from_secs(120);
    while !versions_played(survivor_metrics)?.contains(&Some(4)) {
        anyhow::ensure!(
            Instant::now() < deadline,
            "versions played by evaluator 10: {:?}\nlearner:\n{}",
            versions_played(survivor_metrics)?,
            learner.log()
        );
        anyhow::ensure!(survivor.pid().is_some(), "evaluator 10 exited:\n{}", survivor.log());
        std::thread::sleep(Duration::from_millis(50));
    }
    wait_for_log(&mut learner, "training finished", Duration::from_secs(60))?;
    let log = learner.log();
    assert!(log.contains("evaluators did not report the version played in time"), "{log}");
    let finished = log.lines().find(|l| l.contains("training finished")).expect("waited for it");
    let timeouts: u64 = finished
        .split_whitespace()
        .find_map(|field| field.strip_prefix("hold_timeouts="))
        .expect("the final line counts the holds that timed out")
        .parse()?;
    assert!((1..=4).contains(&timeouts), "{finished}");
    assert!(finished.contains("versions=4"), "{finished}");
    // Every version the survivor saw, it played; none twice.
    let played = versions_played(survivor_metrics)?;
    assert_eq!(played, (0..=4).map(Some).collect::<Vec<_>>(), "{}", survivor.log());
    Ok(())
}
