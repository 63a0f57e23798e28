//! Every figure an experiment or a single run can produce, and the directory detection
//! behind `stride plot <dir>`.
//!
//! A figure whose inputs are missing (no Q-grids, no train lines) is skipped with a
//! warning; only failures to draw or write are errors.

use std::path::{Path, PathBuf};

use stride_records::experiment_records::TaskScore;
use tracing::{info, warn};

use crate::curves;
use crate::dt::Dt;
use crate::error::{AnalysisError, Result};
use crate::experiment::{Experiment, is_experiment_dir, load_experiment};
use crate::figures::chain::draw_chain;
use crate::figures::heatmap::draw_q_grids;
use crate::figures::lines::{Legend, PERCENT, Panel, Series, draw_panels};
use crate::figures::{method_colour, series_colour};
use crate::method::display_name;
use crate::run::{RunData, is_run_dir, load_run};

/// Folder under an experiment or run directory where figures go by default.
pub const FIGURES_DIR: &str = "figures";

/// A figure of one per-δt series from the learner's train lines.
struct TrainFigure {
    file: &'static str,
    field: &'static str,
    title: &'static str,
    y_label: &'static str,
    pick: crate::run::PickSeries,
}

/// Mean Q (the paper's figure 5), squared TD error and |π(s) − a| per δt.
const TRAIN_FIGURES: [TrainFigure; 3] = [
    TrainFigure {
        file: "q_per_dt.png",
        field: "mean_q_per_dt",
        title: "Mean Q per δt during training",
        y_label: "mean Q over the batch",
        pick: |run| &run.mean_q,
    },
    TrainFigure {
        file: "td_error_per_dt.png",
        field: "td_error_per_dt",
        title: "Squared TD error per δt during training",
        y_label: "mean (Q - y)² over the batch",
        pick: |run| &run.td_error,
    },
    TrainFigure {
        file: "policy_gap_per_dt.png",
        field: "policy_gap_per_dt",
        title: "Policy gap |π(s) - a_data| per δt during training",
        y_label: "mean |π(s) - a| (policy units)",
        pick: |run| &run.policy_gap,
    },
];

/// Sweeps shown in the gridworld figure.
const CHAIN_SWEEPS: [usize; 4] = [1, 2, 3, 4];

/// Writes every figure `dir` supports: an experiment directory (`runs/*/unit.json`) or a
/// single run directory (`learner-metrics.jsonl` and/or `eval-*.jsonl`). Figures go to
/// `out`, by default `<dir>/figures`. Returns the files written.
pub fn plot_dir(dir: &Path, out: Option<&Path>) -> Result<Vec<PathBuf>> {
    let out = out.map_or_else(|| dir.join(FIGURES_DIR), Path::to_path_buf);
    if is_experiment_dir(dir) {
        let experiment = load_experiment(dir)?;
        return plot_experiment(&experiment, &out);
    }
    if is_run_dir(dir) {
        let run = load_run(dir, None)?;
        // A unit of an experiment, plotted alone, is scored as its experiment scores it.
        let score = crate::unit::load(dir).ok().and_then(|unit| unit.score);
        return plot_run(&run, score, &out);
    }
    Err(AnalysisError::NotAnalysable(dir.to_path_buf()))
}

fn create_dir(out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|e| AnalysisError::io("creating", out, e))
}

fn dt_series(curves: std::collections::BTreeMap<Dt, curves::Curve>) -> Vec<Series> {
    // Coarse first, matching the table.
    curves
        .into_iter()
        .rev()
        .enumerate()
        .map(|(i, (dt, curve))| Series { label: format!("δt = {dt}"), colour: series_colour(i), curve })
        .collect()
}

fn step_label(step_is_version: bool) -> String {
    if step_is_version { "policy version".to_string() } else { "update step".to_string() }
}

/// A score's figure title, axis label and short axis label.
fn score_labels(score: TaskScore) -> (&'static str, &'static str, &'static str) {
    match score {
        TaskScore::MaxSuccess => ("Max success", "max success (% of episodes)", "max success (%)"),
        TaskScore::SubTasks(_) => ("Sub-tasks completed", "sub-tasks completed (%)", "sub-tasks (%)"),
        TaskScore::NormalizedReturn => {
            ("Normalized return", "normalized return (% of episode upright)", "normalized return")
        }
    }
}

/// Writes the experiment figures into `out`.
pub fn plot_experiment(experiment: &Experiment, out: &Path) -> Result<Vec<PathBuf>> {
    create_dir(out)?;
    let mut written = Vec::new();
    let methods = experiment.methods();
    let step_is_version = experiment.units.iter().any(|u| u.data.step_is_version);
    let x_label = step_label(step_is_version);
    let seeds_note = "mean over seeds, band = 95 % CI";
    let (score_title, score_axis, score_short) = score_labels(experiment.score());

    // Paper figure 5 (mean Q per δt), then the two diagnostics beside it: one
    // panel per method, one line per δt.
    for figure in TRAIN_FIGURES {
        let panels: Vec<Panel> = methods
            .iter()
            .map(|m| Panel {
                title: display_name(m),
                x_label: x_label.clone(),
                y_label: figure.y_label.into(),
                series: dt_series(curves::train_series_per_dt(experiment, m, figure.pick)),
                legend: Legend::UpperLeft,
                bounds: None,
            })
            .filter(|p| !p.series.is_empty())
            .collect();
        if panels.is_empty() {
            warn!(dir = %experiment.dir.display(), field = figure.field, "not in any learner metrics: skipping {}", figure.file);
            continue;
        }
        let path = out.join(figure.file);
        draw_panels(&path, &format!("{} ({seeds_note})", figure.title), &panels)?;
        written.push(path);
    }

    // Paper figure 7: average-over-δt evaluation return, one line per method.
    let average: Vec<Series> = methods
        .iter()
        .enumerate()
        .map(|(i, m)| Series {
            label: display_name(m),
            colour: method_colour(m, i),
            curve: curves::eval_average(experiment, m),
        })
        .filter(|s| !s.curve.is_empty())
        .collect();
    if average.is_empty() {
        warn!(dir = %experiment.dir.display(), "no evaluation episodes: skipping evaluation figures");
    } else {
        let path = out.join("eval_average.png");
        let panel = Panel {
            title: format!("{score_title} averaged over δt ({seeds_note})"),
            x_label: x_label.clone(),
            y_label: score_axis.into(),
            series: average,
            legend: Legend::LowerRight,
            bounds: PERCENT,
        };
        draw_panels(&path, "Evaluation during training", &[panel])?;
        written.push(path);

        // Appendix: one panel per δt, a line per method.
        let per_method: Vec<_> = methods.iter().map(|m| curves::eval_per_dt(experiment, m)).collect();
        let panels: Vec<Panel> = experiment
            .dts()
            .into_iter()
            .map(|dt| Panel {
                title: format!("δt = {dt}"),
                x_label: x_label.clone(),
                y_label: score_short.into(),
                series: methods
                    .iter()
                    .zip(&per_method)
                    .enumerate()
                    .filter_map(|(i, (m, curves))| {
                        curves.get(&dt).map(|curve| Series {
                            label: display_name(m),
                            colour: method_colour(m, i),
                            curve: curve.clone(),
                        })
                    })
                    .collect(),
                legend: Legend::LowerRight,
                bounds: PERCENT,
            })
            .filter(|p| !p.series.is_empty())
            .collect();
        let path = out.join("eval_per_dt.png");
        draw_panels(&path, &format!("{score_title} during evaluation, per δt ({seeds_note})"), &panels)?;
        written.push(path);
    }

    // Appendix figure 9: Q over the state grid, from the lowest seed that has grids.
    for m in &methods {
        let units = curves::curve_units(experiment, m);
        let Some(seed) = units.iter().filter(|u| !u.data.q_grids.is_empty()).map(|u| u.spec.seed).min() else {
            warn!(method = %m, "no q-grid.jsonl: skipping its Q-grid figure");
            continue;
        };
        let mut grids: Vec<(String, &crate::run::QGrid)> = Vec::new();
        let mut seen: Vec<Dt> = Vec::new();
        for unit in units.iter().filter(|u| u.spec.seed == seed) {
            for (dt, grid) in unit.data.q_grids.iter().rev() {
                if seen.contains(dt) {
                    continue;
                }
                seen.push(*dt);
                let step = grid.step.map_or_else(String::new, |s| format!(", step {s}"));
                grids.push((format!("δt = {dt}{step}"), grid));
            }
        }
        let path = out.join(format!("q_grid_{}.png", file_safe(m)));
        draw_q_grids(&path, &format!("{}: Q(s, π(s)) at the end of training, seed {seed}", display_name(m)), &grids)?;
        written.push(path);
    }

    // Paper figures 2 and 4.
    let path = out.join("gridworld.png");
    draw_chain(&path, &CHAIN_SWEEPS)?;
    written.push(path);

    info!(dir = %out.display(), figures = written.len(), "experiment figures written");
    Ok(written)
}

/// Writes the figures of a single run into `out`; its evaluations are scored by
/// `score`, else as their episodes suggest (see [`curves::run_eval_per_dt`]).
pub fn plot_run(run: &RunData, score: Option<TaskScore>, out: &Path) -> Result<Vec<PathBuf>> {
    create_dir(out)?;
    let mut written = Vec::new();
    let x_label = step_label(run.step_is_version);
    for figure in TRAIN_FIGURES {
        let data = (figure.pick)(run);
        if data.is_empty() {
            warn!(dir = %run.dir.display(), field = figure.field, "not in learner metrics: skipping {}", figure.file);
            continue;
        }
        let series: Vec<Series> = dt_series(
            data.iter()
                .map(|(dt, points)| {
                    let curve = points.iter().map(|(step, v)| (*step, crate::stats::Summary::of(&[*v]))).collect();
                    (*dt, curve)
                })
                .collect(),
        );
        let panel = Panel {
            title: format!("{}, per δt", figure.y_label),
            x_label: "update step".into(),
            y_label: figure.y_label.into(),
            series,
            legend: Legend::UpperLeft,
            bounds: None,
        };
        let path = out.join(figure.file);
        draw_panels(&path, figure.title, &[panel])?;
        written.push(path);
    }
    if run.evals.is_empty() {
        warn!(dir = %run.dir.display(), "no evaluation episodes: skipping eval_per_dt.png");
    } else {
        let (curves, scored) = curves::run_eval_per_dt(run, score);
        let shown = score.unwrap_or_else(|| run.inferred_score());
        let (title, y_label, bounds) = if scored {
            let (title, axis, _) = score_labels(shown);
            (title, axis, PERCENT)
        } else {
            ("Episode return", "episode return", None)
        };
        let panel = Panel {
            title: format!("{title} per δt (mean over episodes, band = 95 % CI)"),
            x_label,
            y_label: y_label.into(),
            series: dt_series(curves),
            legend: Legend::LowerRight,
            bounds,
        };
        let path = out.join("eval_per_dt.png");
        draw_panels(&path, "Evaluation during training", &[panel])?;
        written.push(path);
    }
    if run.q_grids.is_empty() {
        warn!(dir = %run.dir.display(), "no q-grid.jsonl: skipping q_grid.png");
    } else {
        let grids: Vec<(String, &crate::run::QGrid)> = run
            .q_grids
            .iter()
            .rev()
            .map(|(dt, g)| (format!("δt = {dt}{}", g.step.map_or_else(String::new, |s| format!(", step {s}"))), g))
            .collect();
        let path = out.join("q_grid.png");
        draw_q_grids(&path, "Q(s, π(s)) over the state grid", &grids)?;
        written.push(path);
    }
    info!(dir = %out.display(), figures = written.len(), "run figures written");
    Ok(written)
}

/// Method names become file names; keep them to a portable alphabet.
fn file_safe(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' || c == '-' { c } else { '_' }).collect()
}
