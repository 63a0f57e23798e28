//! `stride experiment` end to end on a tiny spec (2 methods × 1 seed × a few
//! hundred updates): the dataset is recorded once, both learners train through
//! the replay and push versions to evaluators, and the results table and every
//! figure are written; a rerun reuses everything; `stride plot` redraws the
//! figures from the JSONL metrics alone; no iceoryx2 service is left behind;
//! an evaluator killed mid-grid stops the experiment with its name; a dataset
//! of online agents (one per δt, learning from scratch) is recorded whole and
//! served trimmed to its tail, with behaviour cloning and `--set` on the grid.

use std::time::Duration;

use stride_tests::{ChildGuard, children_of, services_with_prefix};

fn tiny_spec(dir: &std::path::Path) -> String {
    spec_with_updates(dir, 300)
}

fn spec_with_updates(dir: &std::path::Path, updates: u64) -> String {
    let actor = |id: u32, dt: f64| {
        format!(
            "[[dataset.actors]]\nactor_id = {id}\nseed = {}\nepisodes = 2\n[dataset.actors.env]\nname = \"pendulum\"\n\
             dt = {dt}\nepisode_seconds = 5.0\n[dataset.actors.policy]\nkind = \"scripted\"\n\
             noise = {{ ou_theta = 2.0, ou_sigma = 1.0, epsilon = 0.1, segment_rate_hz = 0.3, segment_seconds = 1.0 }}\n\n",
            20 + id
        )
    };
    format!(
        "dir = \"{}\"\nmethods = [\"naive\", \"adaptive\"]\nseeds = 1\nupdates = {updates}\neval_every = 100\n\
         eval_episodes = 2\nslots = 2\nreference_episodes = 2\n\n[replay]\nlisten = \"127.0.0.1:0\"\nmin_size = 64\n\n\
         [learner]\nhidden = [16, 16]\nbatch_size = 64\nmetrics_every = 100\n\n{}{}{}",
        dir.display(),
        actor(0, 0.02),
        actor(1, 0.01),
        actor(2, 0.005)
    )
}

/// Starts an experiment of a million updates per unit in `tmp`: its dir, spec, process and pid.
fn start_endless_grid(
    tmp: &std::path::Path,
) -> anyhow::Result<(std::path::PathBuf, std::path::PathBuf, ChildGuard, u32)> {
    let exp = tmp.join("exp");
    let spec = tmp.join("long.toml");
    std::fs::write(&spec, spec_with_updates(&exp, 1_000_000))?;
    let run = ChildGuard::spawn("experiment", &["experiment", spec.to_str().unwrap()], &tmp.join("long.log"))?;
    let pid = run.pid().expect("running");
    Ok((exp, spec, run, pid))
}

const FIGURES: [&str; 6] =
    ["q_per_dt.png", "eval_average.png", "eval_per_dt.png", "gridworld.png", "q_grid_naive.png", "q_grid_adaptive.png"];

fn is_png(path: &std::path::Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.len() > 1000 && b.starts_with(b"\x89PNG\r\n\x1a\n"))
}

#[test]
fn a_tiny_experiment_produces_the_table_and_every_figure_and_resumes() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let exp = tmp.path().join("exp");
    let spec = tmp.path().join("tiny.toml");
    std::fs::write(&spec, tiny_spec(&exp))?;
    let args = ["experiment", spec.to_str().unwrap()];
    let mut first = ChildGuard::spawn("experiment", &args, &tmp.path().join("first.log"))?;
    let pid = first.pid().expect("running");
    let status = first.wait(Duration::from_secs(400))?;
    let log = first.log();
    assert!(status.success(), "{log}");

    // The results: both methods, one seed each, a finite normalized score at every δt.
    assert!(exp.join("results.md").exists());
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(exp.join("results.json"))?)?;
    assert_eq!(json["methods"].as_array().map(Vec::len), Some(2), "{json}");
    let results = stride_analysis::analyse_experiment(&exp)?;
    for method in ["naive", "adaptive"] {
        let m = results.method(method).unwrap_or_else(|| panic!("{method} missing"));
        assert_eq!(m.seeds, [0], "{method}");
        let mut dts: Vec<f64> = m.per_dt.iter().map(|c| c.dt.seconds()).collect();
        dts.sort_by(f64::total_cmp);
        assert_eq!(dts, [0.005, 0.01, 0.02], "{method}");
        for cell in &m.per_dt {
            assert_eq!(cell.summary.n, 1, "{method} {:?}", cell.dt);
            assert!(cell.summary.mean.is_finite(), "{method} {:?}: {:?}", cell.dt, cell.summary);
        }
        assert!(m.average.mean.is_finite(), "{method}: {:?}", m.average);
    }
    for figure in FIGURES {
        assert!(is_png(&exp.join("figures").join(figure)), "{figure} missing or not a PNG");
    }
    // Each unit finished, and its evaluators played the last version at every δt.
    for unit in ["naive-s0", "adaptive-s0"] {
        let dir = exp.join("runs").join(unit);
        let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("unit.json"))?)?;
        assert_eq!(record["complete"], true, "{unit}");
        for dt in ["0.02", "0.01", "0.005"] {
            let evals = std::fs::read_to_string(dir.join(format!("eval-{dt}.jsonl")))?;
            let last = evals.lines().filter(|l| l.contains("\"policy_step\":300")).count();
            assert!(last >= 2, "{unit} δt {dt}: {last} episodes of the final version");
        }
        assert!(std::fs::read_to_string(dir.join("q-grid.jsonl"))?.lines().count() == 3, "{unit}: one grid per δt");
    }
    let summary = exp.join("dataset").join("summary.txt");
    let recorded_at = std::fs::metadata(&summary)?.modified()?;
    assert!(std::fs::read_to_string(&summary)?.contains("dt_0.005"), "inspect table of the dataset");

    // A rerun trains nothing and records nothing again.
    let mut second = ChildGuard::spawn("experiment", &args, &tmp.path().join("second.log"))?;
    let status = second.wait(Duration::from_secs(200))?;
    let log = second.log();
    assert!(status.success(), "{log}");
    assert!(log.contains("0 units trained now, 2 reused, 0 failed"), "{log}");
    assert_eq!(std::fs::metadata(&summary)?.modified()?, recorded_at, "the dataset was recorded again");

    // `stride plot` redraws every figure from the metrics alone.
    std::fs::remove_dir_all(exp.join("figures"))?;
    let mut plot = ChildGuard::spawn("plot", &["plot", exp.to_str().unwrap()], &tmp.path().join("plot.log"))?;
    let status = plot.wait(Duration::from_secs(120))?;
    assert!(status.success(), "{}", plot.log());
    for figure in FIGURES {
        assert!(is_png(&exp.join("figures").join(figure)), "{figure} not redrawn");
    }
    // A single unit's directory is a run directory too.
    let unit = exp.join("runs").join("adaptive-s0");
    let mut plot = ChildGuard::spawn("plot", &["plot", unit.to_str().unwrap()], &tmp.path().join("plot-run.log"))?;
    assert!(plot.wait(Duration::from_secs(120))?.success(), "{}", plot.log());
    assert!(is_png(&unit.join("figures").join("q_per_dt.png")));

    for prefix in [format!("stride/experiment-{pid}"), format!("stride/run-{pid}")] {
        let left = services_with_prefix(&prefix);
        assert!(left.is_empty(), "iceoryx2 services left behind: {left:?}");
    }
    Ok(())
}

#[test]
fn online_agents_make_the_dataset_and_bc_is_the_floor() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let exp = tmp.path().join("exp");
    let actor = |id: u32, dt: f64| {
        format!(
            "[[dataset.actors]]\nactor_id = {id}\nseed = {}\nepisodes = 1\n[dataset.actors.env]\nname = \"pendulum\"\n\
             dt = {dt}\nepisode_steps = 100\n[dataset.actors.policy]\nkind = \"random\"\n\n",
            40 + id
        )
    };
    // Each agent: 1 random episode (100 steps), then 400 SAC updates of 32 rows at
    // one update per inserted transition; the learners see the last 300 transitions.
    let spec = format!(
        "dir = \"{}\"\nmethods = [\"naive\", \"bc\"]\nseeds = 1\nupdates = 1000\neval_every = 100\n\
         eval_episodes = 1\nslots = 2\nreference_episodes = 1\n\n[replay]\nlisten = \"127.0.0.1:0\"\nmin_size = 64\n\
         capacity_per_table = 300\n\n[learner]\nhidden = [16, 16]\nbatch_size = 64\nmetrics_every = 50\n\n\
         [dataset.online]\nsamples_per_insert = 32.0\neval_episodes = 1\n\n[dataset.online.learner]\nhidden = [16, 16]\n\
         batch_size = 32\nupdates = 400\npublish_every = 100\ncql_weight = 0.0\n\n{}{}",
        exp.display(),
        actor(0, 0.02),
        actor(1, 0.01)
    );
    let file = tmp.path().join("online.toml");
    std::fs::write(&file, spec)?;
    let args = ["experiment", file.to_str().unwrap(), "--set", "updates=200", "--set", "learner.policy_lr=1e-3"];
    let mut run = ChildGuard::spawn("experiment", &args, &tmp.path().join("online.log"))?;
    let status = run.wait(Duration::from_secs(500))?;
    let log = run.log();
    assert!(status.success(), "{log}");

    let data = exp.join("dataset");
    for id in [0, 1] {
        let recorded = std::fs::read_dir(data.join("data").join(format!("actor-{id}")))?
            .filter_map(|e| e.ok())
            .any(|e| e.path().extension().is_some_and(|x| x == "mcap"));
        assert!(recorded, "agent {id}'s replay recorded");
        // Its behaviour lines: the random warm-up, then episodes of its own versions.
        let lines = std::fs::read_to_string(data.join(format!("behaviour-{id}.jsonl")))?;
        let episodes: Vec<serde_json::Value> = lines.lines().map(serde_json::from_str).collect::<Result<_, _>>()?;
        assert!(episodes.len() >= 4, "agent {id}: {} episodes", episodes.len());
        assert!(episodes[0]["policy_version"].is_null(), "agent {id}: warm-up first");
        assert!(episodes.iter().any(|e| e["policy_version"].as_u64() > Some(0)), "agent {id} followed its learner");
    }
    // The whole replays are the dataset (400 updates × 32 rows / 32 per insert ≈ 400
    // transitions after the warm-up, give or take the limiter's slack).
    let summary = std::fs::read_to_string(data.join("summary.txt"))?;
    assert!(summary.contains("dt_0.02") && summary.contains("dt_0.01"), "{summary}");
    // `--set` reached the grid; BC trained no critic and reports the policy gap.
    let unit: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(exp.join("runs").join("bc-s0").join("unit.json"))?)?;
    assert_eq!((unit["complete"].as_bool(), unit["updates"].as_u64()), (Some(true), Some(200)));
    let metrics = std::fs::read_to_string(exp.join("runs").join("bc-s0").join("learner-metrics.jsonl"))?;
    let last: serde_json::Value = serde_json::from_str(metrics.lines().last().expect("a train line"))?;
    assert_eq!(last["mean_q_per_dt"], serde_json::json!({}), "{last}");
    assert!(last["policy_gap_per_dt"]["0.01"].as_f64().is_some_and(f64::is_finite), "{last}");
    // BC's 200 updates take milliseconds, far less than its evaluators take to
    // start: only the learner's hold for them lets each play all three versions.
    for dt in ["0.02", "0.01"] {
        let lines = std::fs::read_to_string(exp.join("runs").join("bc-s0").join(format!("eval-{dt}.jsonl")))?;
        let steps: std::collections::BTreeSet<u64> = lines
            .lines()
            .map(serde_json::from_str::<serde_json::Value>)
            .collect::<Result<Vec<_>, _>>()?
            .iter()
            .filter(|l| l["kind"] == "episode")
            .filter_map(|l| l["policy_step"].as_u64())
            .collect();
        assert_eq!(steps.into_iter().collect::<Vec<_>>(), [0, 100, 200], "BC's evaluator at δt {dt}");
    }
    let naive = std::fs::read_to_string(exp.join("runs").join("naive-s0").join("learner-metrics.jsonl"))?;
    let last: serde_json::Value = serde_json::from_str(naive.lines().last().expect("a train line"))?;
    assert!(last["td_error_per_dt"]["0.02"].as_f64().is_some_and(f64::is_finite), "{last}");
    let results = stride_analysis::analyse_experiment(&exp)?;
    assert!(results.method("bc").is_some() && results.method("naive").is_some());
    Ok(())
}

#[test]
fn sigterm_mid_grid_stops_everything_and_a_rerun_trains_the_unfinished_units() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let (exp, spec, mut run, pid) = start_endless_grid(tmp.path())?;
    let args = ["experiment", spec.to_str().unwrap()];
    // Wait until both learners train (their metrics files grow).
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    let training = |unit: &str| {
        std::fs::read_to_string(exp.join("runs").join(unit).join("learner-metrics.jsonl")).is_ok_and(|m| !m.is_empty())
    };
    while !(training("naive-s0") && training("adaptive-s0")) {
        anyhow::ensure!(std::time::Instant::now() < deadline, "training never started:\n{}", run.log());
        std::thread::sleep(Duration::from_millis(50));
    }
    let children = children_of(pid);
    // The replay, two learners and three evaluators each.
    assert!(children.len() >= 9, "{children:?}");
    let status = run.terminate(Duration::from_secs(60))?;
    assert!(!status.success(), "an interrupted experiment reports failure:\n{}", run.log());
    assert!(run.log().contains("rerun the same command"), "{}", run.log());
    for child in children {
        assert!(!std::path::Path::new(&format!("/proc/{child}")).exists(), "child {child} left running");
    }
    for prefix in [format!("stride/experiment-{pid}"), format!("stride/run-{pid}")] {
        let left = services_with_prefix(&prefix);
        assert!(left.is_empty(), "iceoryx2 services left behind: {left:?}");
    }
    for unit in ["naive-s0", "adaptive-s0"] {
        let record: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(exp.join("runs").join(unit).join("unit.json"))?)?;
        assert_eq!(record["complete"], false, "{unit} was interrupted");
    }

    // The same experiment with a budget that finishes: the dataset is reused
    // and both interrupted units are trained again from scratch.
    std::fs::write(&spec, spec_with_updates(&exp, 200))?;
    let mut rerun = ChildGuard::spawn("experiment", &args, &tmp.path().join("rerun.log"))?;
    let status = rerun.wait(Duration::from_secs(300))?;
    let log = rerun.log();
    assert!(status.success(), "{log}");
    assert!(log.contains("2 units trained now, 0 reused, 0 failed"), "{log}");
    assert!(log.contains("dataset already recorded"), "{log}");
    Ok(())
}

#[test]
fn an_evaluator_killed_mid_grid_stops_the_experiment_with_its_name() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let (_exp, _spec, mut run, pid) = start_endless_grid(tmp.path())?;
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    let evaluator = loop {
        let found = children_of(pid).into_iter().find(|child| {
            std::fs::read(format!("/proc/{child}/cmdline"))
                .is_ok_and(|cmd| String::from_utf8_lossy(&cmd).contains("naive-s0/eval-0.01.toml"))
        });
        if let Some(child) = found {
            break child;
        }
        anyhow::ensure!(std::time::Instant::now() < deadline, "no evaluator started:\n{}", run.log());
        std::thread::sleep(Duration::from_millis(50));
    };
    let children = children_of(pid);
    std::process::Command::new("kill").arg("-KILL").arg(evaluator.to_string()).status()?;
    let status = run.wait(Duration::from_secs(60))?;
    let log = run.log();
    assert!(!status.success(), "{log}");
    assert!(log.contains("naive-s0: eval-0.01 exited early (signal: 9"), "{log}");
    assert!(log.contains("eval-0.01.log"), "{log}");
    for child in children {
        assert!(!std::path::Path::new(&format!("/proc/{child}")).exists(), "child {child} left running");
    }
    Ok(())
}
