//! `stride run` end to end on a tiny config: collection, training, evaluation
//! and the comparison table; and a SIGTERM in the middle of training that stops
//! every process and leaves no iceoryx2 service of the run behind.

use std::time::{Duration, Instant};

use stride_tests::{ChildGuard, children_of, services_with_prefix};

fn tiny_config(run_dir: &std::path::Path, updates: u64) -> String {
    let actor = |id: u32, dt: f64| {
        format!(
            "[[actors]]\nactor_id = {id}\nseed = {}\nepisodes = 2\n[actors.env]\nname = \"pendulum\"\ndt = {dt}\n\
             episode_seconds = 5.0\n[actors.policy]\nkind = \"scripted\"\n\n",
            10 + id
        )
    };
    format!(
        "run_dir = \"{}\"\n\n[replay]\nlisten = \"127.0.0.1:0\"\nmin_size = 64\n\n[replay.record]\ndir = \"data\"\n\n{}{}{}\
         [learner]\nhidden = [16, 16]\nbatch_size = 64\nupdates = {updates}\npublish_every = 100\nmetrics_every = 100\n\
         checkpoint_every = 100\n\n[evaluation]\nepisodes = 2\n",
        run_dir.display(),
        actor(0, 0.02),
        actor(1, 0.01),
        actor(2, 0.005)
    )
}

#[test]
fn the_default_loop_runs_small() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let run_dir = dir.path().join("run");
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, tiny_config(&run_dir, 300))?;
    let mut run = ChildGuard::spawn("run", &["run", config.to_str().unwrap()], &dir.path().join("run.log"))?;
    let pid = run.pid().expect("running");
    let status = run.wait(Duration::from_secs(300))?;
    let log = run.log();
    assert!(status.success(), "{log}");
    for dt in ["0.02", "0.01", "0.005"] {
        assert!(log.lines().any(|l| l.trim_start().starts_with(dt) && l.contains("ep)")), "no row for δt {dt}:\n{log}");
    }
    assert!(log.contains("CQL adaptive v3"), "final version 300 / 100 = 3:\n{log}");
    assert!(run_dir.join("checkpoints/checkpoint.safetensors").exists());
    let metrics = std::fs::read_to_string(run_dir.join("learner-metrics.jsonl"))?;
    assert_eq!(metrics.lines().count(), 3);
    for id in 0..3 {
        let eval = std::fs::read_to_string(run_dir.join(format!("eval-{id}.jsonl")))?;
        assert!(eval.contains("\"policy_version\":3"), "evaluator {id} played the final version");
    }
    let grid = std::fs::read_to_string(run_dir.join("q-grid.jsonl"))?;
    assert_eq!(grid.lines().count(), 3, "one Q grid per δt from the final checkpoint");
    assert!(grid.lines().all(|l| l.contains("\"step\":300")), "{grid}");
    assert!(services_with_prefix(&format!("stride/run-{pid}")).is_empty());
    Ok(())
}

#[test]
fn sigterm_stops_every_process_of_a_run() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let run_dir = dir.path().join("run");
    let config = dir.path().join("long.toml");
    std::fs::write(&config, tiny_config(&run_dir, 1_000_000))?;
    let mut run = ChildGuard::spawn("run", &["run", config.to_str().unwrap()], &dir.path().join("run.log"))?;
    let pid = run.pid().expect("running");
    // Wait until training runs: the learner, evaluators and baselines are up.
    let deadline = Instant::now() + Duration::from_secs(120);
    while !std::fs::read_to_string(run_dir.join("learner-metrics.jsonl")).is_ok_and(|m| !m.is_empty()) {
        anyhow::ensure!(Instant::now() < deadline, "training never started:\n{}", run.log());
        std::thread::sleep(Duration::from_millis(50));
    }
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
