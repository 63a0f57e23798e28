//! `stride run` end to end on a tiny config: collection, training, evaluation
//! and the comparison table; a learner that publishes only at its end; an
//! evaluator killed mid-run, which fails the run with its name; and a SIGTERM
//! in the middle of training that stops every process and leaves no iceoryx2
//! service of the run behind. No child is left a zombie in any of them.

use std::time::{Duration, Instant};

use stride_deploy::run_result::RunResult;
use stride_proto::metric_lines::{EpisodeRecord, QGridRecord, TrainRecord, read_records};
use stride_tests::{ChildGuard, children_of, services_with_prefix, zombie_children_of};

/// The policy versions an evaluator played, in order.
fn versions_played(path: &std::path::Path) -> anyhow::Result<Vec<Option<u64>>> {
    Ok(read_records::<EpisodeRecord>(path)?.into_iter().map(|e| e.policy_version).collect())
}

/// Waits until `pid` has no zombie child (an exited child the supervisor has
/// not reaped); the supervisor polls every child several times a second.
fn assert_no_zombies(pid: u32) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while !zombie_children_of(pid).is_empty() {
        assert!(Instant::now() < deadline, "zombie children of {pid}: {:?}", zombie_children_of(pid));
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The child of `parent` whose command line names `needle`.
fn child_running(parent: u32, needle: &str) -> Option<u32> {
    children_of(parent).into_iter().find(|child| {
        std::fs::read(format!("/proc/{child}/cmdline")).is_ok_and(|cmd| String::from_utf8_lossy(&cmd).contains(needle))
    })
}

/// Starts a run in `dir` whose learner trains a million updates and waits
/// until it trains (its learner wrote metrics); the run, its dir and its pid.
fn start_endless_training(dir: &std::path::Path) -> anyhow::Result<(ChildGuard, std::path::PathBuf, u32)> {
    let run_dir = dir.join("run");
    let config = dir.join("long.toml");
    std::fs::write(&config, tiny_config(&run_dir, 1_000_000))?;
    let run = ChildGuard::spawn("run", &["run", config.to_str().unwrap()], &dir.join("run.log"))?;
    let pid = run.pid().expect("running");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !std::fs::read_to_string(run_dir.join("learner-metrics.jsonl")).is_ok_and(|m| !m.is_empty()) {
        anyhow::ensure!(Instant::now() < deadline, "training never started:\n{}", run.log());
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok((run, run_dir, pid))
}

fn tiny_config(run_dir: &std::path::Path, updates: u64) -> String {
    tiny_config_publishing(run_dir, updates, 100)
}

fn tiny_config_publishing(run_dir: &std::path::Path, updates: u64, publish_every: u64) -> String {
    let actor = |id: u32, dt: f64| {
        format!(
            "[[actors]]\nactor_id = {id}\nseed = {}\nepisodes = 2\n[actors.env]\nname = \"pendulum\"\ndt = {dt}\n\
             episode_seconds = 5.0\n[actors.policy]\nkind = \"scripted\"\n\n",
            10 + id
        )
    };
    format!(
        "run_dir = \"{}\"\n\n[replay]\nlisten = \"127.0.0.1:0\"\nmin_size = 64\n\n[replay.record]\ndir = \"data\"\n\n{}{}{}\
         [learner]\nhidden = [16, 16]\nbatch_size = 64\nupdates = {updates}\npublish_every = {publish_every}\nmetrics_every = 100\n\
         checkpoint_every = 100\n\n[evaluation]\nepisodes = 2\n",
        run_dir.display(),
        actor(0, 0.02),
        actor(1, 0.01),
        actor(2, 0.005)
    )
}

/// `stride run` of `config` (written to `dir`) until it exits successfully:
/// its result, its log and its pid.
fn run_to_the_end(
    dir: &std::path::Path,
    config: &str,
    run_dir: &std::path::Path,
) -> anyhow::Result<(RunResult, String, u32)> {
    let path = dir.join("run.toml");
    std::fs::write(&path, config)?;
    let mut run = ChildGuard::spawn("run", &["run", path.to_str().unwrap()], &dir.join("run.log"))?;
    let pid = run.pid().expect("running");
    let status = run.wait(Duration::from_secs(300))?;
    let log = run.log();
    assert!(status.success(), "{log}");
    Ok((RunResult::read(run_dir)?, log, pid))
}

#[test]
fn the_default_loop_runs_small() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let run_dir = dir.path().join("run");
    let (result, log, pid) = run_to_the_end(dir.path(), &tiny_config(&run_dir, 300), &run_dir)?;
    assert_eq!(result.final_version, 3, "final version 300 / 100 = 3:\n{log}");
    assert_eq!(result.per_dt.iter().map(|r| r.dt).collect::<Vec<_>>(), [0.02, 0.01, 0.005]);
    for row in &result.per_dt {
        // Two evaluation episodes of the final version and of the random policy, every
        // behaviour episode; sparse rewards are 100·δt per upright step, never negative.
        assert_eq!((row.learned.episodes, row.random.episodes), (2, 2), "{row:?}");
        assert!(row.behaviour.episodes >= 1, "{row:?}");
        for mean in [row.behaviour.mean, row.random.mean, row.learned.mean] {
            assert!(mean.is_some_and(|m| m.is_finite() && m >= 0.0), "{row:?}");
        }
    }
    assert!(run_dir.join("checkpoints/checkpoint.safetensors").exists());
    let train = read_records::<TrainRecord>(&run_dir.join("learner-metrics.jsonl"))?;
    assert_eq!(train.iter().map(|t| t.step).collect::<Vec<_>>(), [100, 200, 300], "one line per 100 updates");
    for id in 0..3 {
        let played = versions_played(&run_dir.join(format!("eval-{id}.jsonl")))?;
        assert!(played.contains(&Some(3)), "evaluator {id} played the final version: {played:?}");
    }
    let grids = read_records::<QGridRecord>(&run_dir.join("q-grid.jsonl"))?;
    assert_eq!(grids.len(), 3, "one Q grid per δt from the final checkpoint");
    assert!(grids.iter().all(|g| g.step == 300 && g.check().is_ok()), "{grids:?}");
    assert!(services_with_prefix(&format!("stride/run-{pid}")).is_empty());
    Ok(())
}

#[test]
fn sigterm_stops_every_process_of_a_run() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    // Training runs: the learner, evaluators and baselines are up.
    let (mut run, _run_dir, pid) = start_endless_training(dir.path())?;
    let children = children_of(pid);
    assert!(children.len() >= 5, "replay, learner and evaluators are children: {children:?}");
    run.terminate(Duration::from_secs(60))?;
    for child in children {
        // The supervisor reaps every child before `stride run` exits.
        assert!(!std::path::Path::new(&format!("/proc/{child}")).exists(), "child {child} left running");
    }
    assert!(
        services_with_prefix(&format!("stride/run-{pid}")).is_empty(),
        "{:?}",
        services_with_prefix(&format!("stride/run-{pid}"))
    );
    Ok(())
}

#[test]
fn a_learner_that_publishes_only_at_its_end_is_still_evaluated() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let run_dir = dir.path().join("run");
    let config = dir.path().join("slow.toml");
    // Version 0 at the start, version 1 at update 5000 (some seconds later):
    // nothing in between, so evaluators must start with version 0.
    std::fs::write(&config, tiny_config_publishing(&run_dir, 5000, 1_000_000))?;
    let mut run = ChildGuard::spawn("run", &["run", config.to_str().unwrap()], &dir.path().join("run.log"))?;
    let pid = run.pid().expect("running");
    let status = run.wait(Duration::from_secs(300))?;
    let log = run.log();
    assert!(status.success(), "{log}");
    assert_eq!(RunResult::read(&run_dir)?.final_version, 1, "{log}");
    for id in 0..3 {
        let played = versions_played(&run_dir.join(format!("eval-{id}.jsonl")))?;
        let final_episodes = played.iter().filter(|v| **v == Some(1)).count();
        assert_eq!(final_episodes, 2, "evaluator {id} played the final version twice: {played:?}");
        assert!(played.contains(&Some(0)), "evaluator {id} played version 0 while waiting: {played:?}");
    }
    assert!(children_of(pid).is_empty());
    Ok(())
}

#[test]
fn an_evaluator_killed_mid_run_fails_the_run_with_its_name() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (mut run, run_dir, pid) = start_endless_training(dir.path())?;
    // The random baselines finish their episodes early: they must be reaped.
    let deadline = Instant::now() + Duration::from_secs(120);
    while (0..3).any(|id| {
        std::fs::read_to_string(run_dir.join(format!("random-{id}.jsonl"))).map_or(0, |t| t.lines().count()) < 2
    }) {
        anyhow::ensure!(Instant::now() < deadline, "baselines did not finish:\n{}", run.log());
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_no_zombies(pid);
    let children = children_of(pid);
    let eval = child_running(pid, "eval-1.toml").expect("evaluator eval-1 runs");
    std::process::Command::new("kill").arg("-KILL").arg(eval.to_string()).status()?;
    // Within seconds, not after the million updates.
    let status = run.wait(Duration::from_secs(60))?;
    let log = run.log();
    assert!(!status.success(), "{log}");
    assert!(log.contains("eval-1 exited early (signal: 9"), "{log}");
    assert!(log.contains("eval-1.log"), "names the evaluator's log:\n{log}");
    for child in children {
        assert!(!std::path::Path::new(&format!("/proc/{child}")).exists(), "child {child} left running or unreaped");
    }
    Ok(())
}

#[test]
fn a_sharded_run_routes_each_actor_to_its_shard_and_trains_on_all_of_them() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let run_dir = dir.path().join("run");
    // Actor 1 (δt 0.01) publishes to shard 1 over Insert, as from another host;
    // actor 2 (δt 0.005) to shard 1 over iceoryx2; actor 0 is not routed: shard
    // `id % 2` = 0, over iceoryx2.
    let sharding = "[sharding]\nshards = 2\n[[sharding.route]]\nactor_id = 1\nshard = 1\ntransport = \"insert\"\n\
                    [[sharding.route]]\nactor_id = 2\nshard = 1\n";
    let config = format!("{}\n{sharding}", tiny_config(&run_dir, 200));
    let (result, log, pid) = run_to_the_end(dir.path(), &config, &run_dir)?;
    assert_eq!(result.final_version, 2, "{log}");
    assert_eq!(result.per_dt.iter().map(|r| r.dt).collect::<Vec<_>>(), [0.02, 0.01, 0.005]);
    // Each shard recorded exactly its actors' steps.
    let actors_in = |shard: usize| -> anyhow::Result<std::collections::BTreeSet<u32>> {
        let steps = stride_tests::recorded_steps(&run_dir.join(format!("data/shard-{shard}")))?;
        assert!(steps.values().all(|&n| n == 1), "no step recorded twice");
        Ok(steps.keys().map(|k| k.0).collect())
    };
    assert_eq!(actors_in(0)?, [0].into());
    assert_eq!(actors_in(1)?, [1, 2].into());
    // The learner sampled both.
    let train = read_records::<TrainRecord>(&run_dir.join("learner-metrics.jsonl"))?;
    let last = train.last().expect("metrics lines");
    assert!(last.rows_by_shard.len() == 2 && last.rows_by_shard.iter().all(|&r| r > 0), "{last:?}");
    for shard in 0..2 {
        assert!(services_with_prefix(&format!("stride/run-{pid}/shard-{shard}")).is_empty());
    }
    Ok(())
}
