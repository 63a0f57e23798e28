//! Drives the public API on synthetic experiment and run directories whose numbers are
//! chosen so the table can be computed by hand.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use serde_json::json;
use stride_analysis::{AnalysisError, analyse_experiment, plot_dir, write_experiment_report};
use stride_records::metric_lines::{EpisodeRecord, QGridRecord, TrainRecord, to_line};

const DTS: [f64; 3] = [0.02, 0.01, 0.005];
const T: f64 = 10.0;
/// scipy.stats.t.ppf(0.975, 1): the 2-seed CI multiplier.
const T_975_1: f64 = 12.706205;

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::create_dir_all(path.parent().unwrap())?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Two episodes whose normalized returns average to `score`: returns 100·T·score/100 ± 50.
fn episodes(dt: f64, version: u64, step: u64, score: f64) -> String {
    let centre = score * T; // 100 · T · score / 100
    let mut s = String::new();
    for (i, r) in [centre - 50.0, centre + 50.0].into_iter().enumerate() {
        let line = to_line(&EpisodeRecord {
            actor_id: 1000,
            dt,
            episode: i as u64,
            episode_return: r,
            steps: (T / dt).round() as u64,
            policy_version: Some(version),
            policy_step: Some(step),
            time: 0.0,
            success: None,
            max_success: None,
        });
        writeln!(s, "{line}").unwrap();
    }
    s
}

/// A unit evaluated at `dts` with final scores `finals` (earlier points score half).
fn unit(exp: &Path, name: &str, spec: serde_json::Value, dts: &[f64], finals: &[f64]) -> Result<()> {
    let dir = exp.join("runs").join(name);
    write(&dir.join("unit.json"), &spec.to_string())?;
    let mut train = String::new();
    for step in [500u64, 1000, 1500, 2000, 2500, 3000] {
        let q = dts.iter().enumerate().map(|(i, dt)| (dt.to_string(), Some(step as f32 / 100.0 - i as f32)));
        writeln!(train, "{}", to_line(&train_record(step, q.collect())))?;
    }
    // Lines of other kinds are the business of other readers.
    writeln!(train, "{}", json!({"kind": "checkpoint", "step": 3000}))?;
    write(&dir.join("learner-metrics.jsonl"), &train)?;
    for (dt, final_score) in dts.iter().zip(finals) {
        // The final point is written first: order in the file must not matter.
        let text = episodes(*dt, 3, 3000, *final_score)
            + &episodes(*dt, 1, 1000, final_score / 2.0)
            + &episodes(*dt, 2, 2000, final_score * 0.75);
        write(&dir.join(format!("eval-{}.jsonl", dt)), &text)?;
    }
    Ok(())
}

fn train_record(step: u64, mean_q_per_dt: std::collections::BTreeMap<String, Option<f32>>) -> TrainRecord {
    TrainRecord {
        step,
        td_loss: [Some(1.0); 2],
        cql_loss: [Some(1.0); 2],
        policy_loss: Some(0.0),
        alpha_loss: Some(0.0),
        alpha: Some(1.0),
        mean_q: Some(1.0),
        td_error_per_dt: mean_q_per_dt.iter().map(|(k, v)| (k.clone(), v.map(|q| 0.1 * q))).collect(),
        policy_gap_per_dt: mean_q_per_dt.keys().map(|k| (k.clone(), Some(0.3))).collect(),
        mean_q_per_dt,
        mean_log_pi: Some(0.0),
        updates_per_second: 100.0,
        batch_wait_fraction: 0.0,
        policy_version: step / 1000,
        rows_by_shard: Vec::new(),
    }
}

fn spec(method: &str, seed: u64, dt_filter: Option<f64>, complete: bool) -> serde_json::Value {
    let eval_dts: Vec<f64> = dt_filter.map_or(DTS.to_vec(), |dt| vec![dt]);
    json!({"method": method, "seed": seed, "dt_filter": dt_filter, "eval_dts": eval_dts, "updates": 3000,
        "eval_every": 1000, "episode_seconds": T, "complete": complete})
}

fn q_grid(dir: &Path, dts: &[f64]) -> Result<()> {
    let mut text = String::new();
    for dt in dts {
        let theta: Vec<f64> = (0..9).map(|i| -3.0 + 0.75 * i as f64).collect();
        let theta_dot: Vec<f64> = (0..7).map(|i| -6.0 + 2.0 * i as f64).collect();
        let q = theta_dot
            .iter()
            .map(|w| theta.iter().map(|t| Some(50.0 - 5.0 * t.abs() - w.abs() - dt * 100.0)).collect())
            .collect();
        writeln!(text, "{}", to_line(&QGridRecord { dt: *dt, step: 3000, theta, theta_dot, q }))?;
    }
    write(&dir.join("q-grid.jsonl"), &text)
}

/// naive and adaptive × seeds 0, 1; individual × seed 0; an incomplete adaptive seed 2.
fn synthetic_experiment(exp: &Path) -> Result<()> {
    let reference = json!({"episode_seconds": T, "dts": DTS, "policies": {
        "behaviour": {"0.02": [500.0, 600.0], "0.01": [400.0, 500.0], "0.005": [300.0, 400.0]},
        "scripted": {"0.02": [820.0, 830.0], "0.01": [820.0, 830.0], "0.005": [820.0, 830.0]},
        "random": {"0.02": [0.0, 10.0], "0.01": [0.0, 10.0], "0.005": [0.0, 0.0]}}});
    write(&exp.join("reference.json"), &reference.to_string())?;
    unit(exp, "naive-s0", spec("naive", 0, None, true), &DTS, &[60.0, 50.0, 30.0])?;
    unit(exp, "naive-s1", spec("naive", 1, None, true), &DTS, &[70.0, 54.0, 40.0])?;
    unit(exp, "adaptive-s0", spec("adaptive", 0, None, true), &DTS, &[90.0, 80.0, 60.0])?;
    unit(exp, "adaptive-s1", spec("adaptive", 1, None, true), &DTS, &[92.0, 84.0, 64.0])?;
    // Would drag adaptive down if it were counted.
    unit(exp, "adaptive-s2", spec("adaptive", 2, None, false), &DTS, &[0.0, 0.0, 0.0])?;
    for (dt, score) in DTS.iter().zip([80.0, 70.0, 50.0]) {
        unit(exp, &format!("individual-{dt}-s0"), spec("individual", 0, Some(*dt), true), &[*dt], &[score])?;
    }
    q_grid(&exp.join("runs/adaptive-s0"), &DTS)?;
    // A torn line: skipped, counted, not fatal.
    let torn = exp.join("runs/naive-s0/eval-0.02.jsonl");
    let mut text = std::fs::read_to_string(&torn)?;
    text.push_str("{\"kind\":\"episode\",\"dt\":0.0");
    std::fs::write(&torn, text)?;
    Ok(())
}

/// "m ± h" for two seeds, computed here independently of the crate's statistics.
fn two_seed_cell(a: f64, b: f64) -> String {
    format!("{:.1} ± {:.1}", (a + b) / 2.0, T_975_1 * (a - b).abs() / 2.0)
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} is not a PNG", path.display());
    assert!(bytes.len() > 5_000, "{} is only {} bytes", path.display(), bytes.len());
}

#[test]
fn experiment_report_has_hand_computed_table_and_every_figure() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let exp = tmp.path();
    synthetic_experiment(exp)?;
    let report = write_experiment_report(exp)?;
    let md = std::fs::read_to_string(exp.join("results.md"))?;
    assert_eq!(md, report.markdown);

    let naive_row = |i: usize| two_seed_cell([60.0, 50.0, 30.0][i], [70.0, 54.0, 40.0][i]);
    let adaptive_row = |i: usize| two_seed_cell([90.0, 80.0, 60.0][i], [92.0, 84.0, 64.0][i]);
    for (i, dt) in ["0.02", "0.01", "0.005"].iter().enumerate() {
        let individual = format!("{:.1} ± –", [80.0, 70.0, 50.0][i]);
        let behaviour = format!("{:.1}", [55.0, 45.0, 35.0][i]);
        let row = format!("| {dt} | {} | {} | {individual} | {behaviour} | 82.5 |", naive_row(i), adaptive_row(i));
        assert!(md.contains(&row), "missing row {row:?} in\n{md}");
    }
    let average = format!(
        "| Average | {} | {} | {:.1} ± – |",
        two_seed_cell(140.0 / 3.0, 164.0 / 3.0),
        two_seed_cell(230.0 / 3.0, 240.0 / 3.0),
        200.0 / 3.0
    );
    assert!(md.contains(&average), "missing {average:?} in\n{md}");
    // The values the helper produced, spelled out once so a broken helper cannot hide.
    assert!(md.contains("| 0.02 | 65.0 ± 63.5 | 91.0 ± 12.7 |"), "{md}");
    assert!(md.contains("| Average | 50.7 ± 50.8 | 78.3 ± 21.2 |"), "{md}");
    // Learning speed: each unit's points score f/2, 3f/4 and f, so its mean over training is 3f/4.
    let learning = format!(
        "| 0.02 | {} | {} | {} |",
        two_seed_cell(0.75 * 60.0, 0.75 * 70.0),
        two_seed_cell(0.75 * 90.0, 0.75 * 92.0),
        "60.0 ± –"
    );
    assert!(md.contains(&learning), "missing learning-speed row {learning:?} in\n{md}");
    let over = &report.results.method("adaptive").unwrap().over_training;
    assert!((over.average.mean - 0.75 * (91.0 + 82.0 + 62.0) / 3.0).abs() < 1e-9, "{over:?}");
    // Adaptive is above naive everywhere, but the two-seed intervals overlap; the paired
    // differences at 0.02 are 90 − 60 and 92 − 70 (30 and 22): 26.0 ± t·4.
    let paired = format!("yes ({:+.1} ± {:.1})", 26.0, T_975_1 * 4.0);
    assert!(md.contains(&format!("| Naive mixing | {paired} |")), "missing {paired:?} in\n{md}");
    assert!(md.contains("Incomplete runs excluded: 1."), "{md}");
    assert!(md.contains("Malformed metrics lines skipped: 1."), "{md}");
    assert!(md.contains("| 0.005 | 37.5 ± 3.5 | 62.0 ± 6.3 |"), "paper table missing:\n{md}");
    assert!(md.contains("percentage of the episode spent upright"), "{md}");

    let results = &report.results;
    let ordering = results.adaptive_vs_naive.as_ref().context("adaptive and naive are both present")?;
    assert!(ordering.holds_everywhere());
    assert_eq!(ordering.rows.len(), 4);
    let reversed = results.compare("naive", "adaptive").context("both present")?;
    assert!(reversed.rows.iter().all(|r| !r.holds));
    assert_eq!(results.method("adaptive").unwrap().seeds, vec![0, 1]);
    assert_eq!(results.method("adaptive").unwrap().final_steps, vec![3000]);

    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(exp.join("results.json"))?)?;
    assert_eq!(json["methods"][0]["method"], "naive");
    assert_eq!(json["methods"][2]["per_dt"][0]["summary"]["ci95"], serde_json::Value::Null);
    assert_eq!(json["incomplete_runs"], 1);

    let names: Vec<String> =
        report.figures.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    for expected in [
        "q_per_dt.png",
        "td_error_per_dt.png",
        "policy_gap_per_dt.png",
        "eval_average.png",
        "eval_per_dt.png",
        "q_grid_adaptive.png",
        "gridworld.png",
    ] {
        assert!(names.iter().any(|n| n == expected), "{expected} not in {names:?}");
        assert_png(&exp.join("figures").join(expected));
    }
    assert!(!names.iter().any(|n| n == "q_grid_naive.png"), "naive has no q-grid: {names:?}");

    // Curves, like the table, leave out the incomplete adaptive seed 2 (it scored 0).
    let experiment = stride_analysis::load_experiment(exp)?;
    let curves = stride_analysis::curves::eval_per_dt(&experiment, "adaptive");
    let (step, last) = *curves[&stride_analysis::Dt::new(0.02)].last().context("adaptive has a curve")?;
    assert_eq!((step, last.n, last.mean), (3000, 2, 91.0));
    let average = stride_analysis::curves::eval_average(&experiment, "individual");
    assert!((average.last().unwrap().1.mean - 200.0 / 3.0).abs() < 1e-9, "{average:?}");
    Ok(())
}

#[test]
fn analyse_without_reference_still_scores() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let exp = tmp.path();
    unit(exp, "a", spec("adaptive", 0, None, true), &DTS, &[90.0, 80.0, 60.0])?;
    let results = analyse_experiment(exp)?;
    assert!(results.references.is_empty());
    assert!(results.adaptive_vs_naive.is_none());
    assert_eq!(results.method("adaptive").unwrap().average.mean, 230.0 / 3.0);
    assert!(results.to_markdown().contains("| 0.02 | 90.0 ± – |"));
    Ok(())
}

/// An evaluator that starts late (here: only the final version) is named in the
/// report, with how many of its scheduled points it has; a full schedule is not.
#[test]
fn units_whose_evaluators_missed_versions_are_named() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let exp = tmp.path();
    let late = exp.join("runs/naive-s0");
    write(&late.join("unit.json"), &spec("naive", 0, None, true).to_string())?;
    let full = exp.join("runs/naive-s1");
    write(&full.join("unit.json"), &spec("naive", 1, None, true).to_string())?;
    for dt in DTS {
        write(&late.join(format!("eval-{dt}.jsonl")), &episodes(dt, 3, 3000, 50.0))?;
        let all: String = (0..4).map(|v| episodes(dt, v, v * 1000, 50.0)).collect();
        write(&full.join(format!("eval-{dt}.jsonl")), &all)?;
    }
    let results = analyse_experiment(exp)?;
    let want: Vec<String> = DTS.iter().map(|dt| format!("naive-s0 at δt {dt}: 1 of 4")).collect();
    assert_eq!(results.missing_evaluations, want);
    assert!(results.to_markdown().contains("naive-s0 at δt 0.02: 1 of 4; naive-s0 at δt 0.01: 1 of 4"));
    // Both seeds are still scored by their final point.
    assert_eq!(results.method("naive").unwrap().seeds.len(), 2);
    Ok(())
}

/// The end-of-training score averages the last five points of each seed, whatever
/// order the file lists them in: seed 0 scores 0, 10, …, 70 (last five 30…70: 50),
/// seed 1 the reverse (last five 40…0: 20), while their final points are 70 and 0.
#[test]
fn end_of_training_is_the_mean_of_the_last_five_evaluation_points() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let exp = tmp.path();
    for (seed, rising) in [(0u64, true), (1, false)] {
        let dir = exp.join(format!("runs/naive-s{seed}"));
        write(&dir.join("unit.json"), &spec("naive", seed, None, true).to_string())?;
        for dt in DTS {
            let text: String = (0..8u64)
                .rev()
                .map(|v| episodes(dt, v, v * 1000, if rising { 10.0 * v as f64 } else { 70.0 - 10.0 * v as f64 }))
                .collect();
            write(&dir.join(format!("eval-{dt}.jsonl")), &text)?;
        }
    }
    let results = analyse_experiment(exp)?;
    let naive = results.method("naive").context("naive is scored")?;
    let end: Vec<f64> = naive.end_of_training.per_dt[0].scores.iter().map(|s| s.score).collect();
    assert_eq!(end, vec![50.0, 20.0]);
    let last: Vec<f64> = naive.per_dt[0].scores.iter().map(|s| s.score).collect();
    assert_eq!(last, vec![70.0, 0.0]);
    assert_eq!(naive.end_of_training.average.mean, 35.0);
    let md = results.to_markdown();
    let row = format!("| 0.02 | {} |", two_seed_cell(50.0, 20.0));
    let section = md.split("End of training").nth(1).context("the end-of-training table is written")?;
    assert!(section.split("Learning speed").next().is_some_and(|t| t.contains(&row)), "missing {row:?} in\n{md}");
    Ok(())
}

/// FrankaKitchen: episodes return the number of sub-tasks completed and also carry a
/// success signal (any sub-task done). The units say they are scored by sub-tasks, so
/// the success signal must not turn the table into max success.
#[test]
fn kitchen_units_are_scored_by_sub_tasks_completed_not_by_their_success_signal() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let exp = tmp.path();
    let dts = [0.08, 0.06];
    let kitchen_episodes = |dt: f64, returns: &[f64]| -> String {
        returns
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let line = to_line(&EpisodeRecord {
                    actor_id: 1000,
                    dt,
                    episode: i as u64,
                    episode_return: *r,
                    steps: (32.0 / dt).round() as u64,
                    policy_version: Some(3),
                    policy_step: Some(3000),
                    time: 0.0,
                    success: Some(f64::from(*r > 0.0)),
                    max_success: Some(f64::from(*r > 0.0)),
                });
                format!("{line}\n")
            })
            .collect()
    };
    for (seed, returns) in [(0u64, [[4.0, 2.0], [1.0, 0.0]]), (1, [[3.0, 3.0], [2.0, 1.0]])] {
        let dir = exp.join("runs").join(format!("adaptive-s{seed}"));
        let unit = json!({"method": "adaptive", "seed": seed, "eval_dts": dts, "updates": 3000, "eval_every": 1000,
            "episode_seconds": 32.0, "complete": true, "score": {"sub_tasks": 4}});
        write(&dir.join("unit.json"), &unit.to_string())?;
        for (dt, r) in dts.iter().zip(returns) {
            write(&dir.join(format!("eval-{dt}.jsonl")), &kitchen_episodes(*dt, &r))?;
        }
    }
    let reference = json!({"episode_seconds": 32.0, "dts": dts, "score": {"sub_tasks": 4},
        "policies": {"scripted": {"0.08": [4.0, 4.0], "0.06": [4.0, 2.0]}}});
    write(&exp.join("reference.json"), &reference.to_string())?;
    let results = analyse_experiment(exp)?;
    let adaptive = results.method("adaptive").context("adaptive")?;
    // By hand: seed 0 scores 75 and 12.5, seed 1 scores 75 and 37.5 (100 × mean return / 4).
    let cells: Vec<f64> = adaptive.per_dt.iter().map(|c| c.summary.mean).collect();
    assert_eq!(cells, vec![75.0, 25.0], "per δt, mean over the two seeds");
    // Max success would have given 100 and 50.
    assert_eq!(results.references[0].per_dt.iter().map(|(_, s)| s.mean).collect::<Vec<_>>(), vec![100.0, 75.0]);
    let md = results.to_markdown();
    assert!(md.contains("Score = 100 × return / 4"), "{md}");
    assert!(md.contains("kitchen-complete") && md.contains("34.6 ± 8.7"), "the paper's kitchen rows: {md}");
    Ok(())
}

#[test]
fn plot_dir_on_a_single_run() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let run = tmp.path().join("run");
    let mut train = String::new();
    for step in [100u64, 200, 300] {
        let q = [("0.02".to_string(), Some(step as f32)), ("0.01".to_string(), Some(1.0))];
        writeln!(train, "{}", to_line(&train_record(step, q.into_iter().collect())))?;
    }
    write(&run.join("learner-metrics.jsonl"), &train)?;
    write(&run.join("eval-a.jsonl"), &(episodes(0.02, 1, 100, 20.0) + &episodes(0.02, 2, 200, 40.0)))?;
    write(&run.join("eval-b.jsonl"), &(episodes(0.01, 1, 100, 10.0) + &episodes(0.01, 2, 200, 30.0)))?;
    q_grid(&run, &[0.02, 0.01])?;

    let files = plot_dir(&run, None)?;
    let names: Vec<_> = files.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(
        names,
        ["q_per_dt.png", "td_error_per_dt.png", "policy_gap_per_dt.png", "eval_per_dt.png", "q_grid.png"]
    );
    for f in &files {
        assert!(f.starts_with(run.join("figures")));
        assert_png(f);
    }

    // Elsewhere, and without the optional grid: that figure is skipped, not an error.
    std::fs::remove_file(run.join("q-grid.jsonl"))?;
    let out = tmp.path().join("elsewhere");
    let files = plot_dir(&run, Some(&out))?;
    assert_eq!(files.len(), 4);
    assert!(files.iter().all(|f| f.starts_with(&out)));
    Ok(())
}

#[test]
fn plot_dir_rejects_a_directory_without_metrics() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    match plot_dir(tmp.path(), None) {
        Err(AnalysisError::NotAnalysable(dir)) => assert_eq!(dir, tmp.path()),
        other => panic!("expected NotAnalysable, got {other:?}"),
    }
    Ok(())
}
