//! The experiment's final-performance numbers, the paper's Table 1 computed from metrics.
//!
//! The score of a (method, seed, δt) is the mean normalized return over the episodes of
//! the last evaluation point (highest step) of that seed's unit at that δt. Beside it, the
//! end of training: the mean over the last [`LAST_EVALUATIONS`] evaluation points (the
//! paper's "5 seeds with 5 evaluations from each run"), which a policy that flickers
//! between versions, as CQL's do on door-open, cannot turn into 0 or 100 by the luck of
//! one point; and the learning speed, the mean over every point. A table cell is
//! the mean ± 95 % CI of those scores over seeds. The average row first averages each
//! seed over δt (a seed missing a δt stays out of it), then summarises over seeds, so its
//! interval reflects seed-to-seed variation of the average, as in the paper. Only units
//! marked complete are scored.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;
use stride_records::experiment_records::TaskScore;
use tracing::warn;

use crate::dt::Dt;
use crate::error::Result;
use crate::experiment::{Experiment, Unit, load_experiment};
use crate::method;
use crate::normalize::{normalized_return, sub_tasks_score};
use crate::run::EvalPoint;
use crate::stats::{self, Summary};

/// Evaluation points at the end of training that [`MethodResults::end_of_training`]
/// averages: the paper's "5 evaluations from each run" (text line 235).
pub const LAST_EVALUATIONS: usize = 5;

/// The final score of one seed at one δt.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedScore {
    /// The seed.
    pub seed: u64,
    /// Mean normalized return of the final evaluation point.
    pub score: f64,
    /// Update step of that evaluation point.
    pub step: u64,
    /// Episodes in it.
    pub episodes: usize,
    /// The unit it came from.
    pub unit: String,
}

/// One cell of the table: a method at a δt.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cell {
    /// The δt.
    pub dt: Dt,
    /// Mean ± CI over seeds.
    pub summary: Summary,
    /// The per-seed scores behind it.
    pub scores: Vec<SeedScore>,
}

/// A method's column.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodResults {
    /// Method key (`adaptive`).
    pub method: String,
    /// Display name (`Adaptive N-step`).
    pub display_name: String,
    /// Seeds with at least one score.
    pub seeds: Vec<u64>,
    /// One cell per δt of the experiment, coarse first.
    pub per_dt: Vec<Cell>,
    /// Per-seed averages over δt.
    pub average_scores: Vec<(u64, f64)>,
    /// Mean ± CI over seeds of those averages.
    pub average: Summary,
    /// Distinct update steps of the final evaluation points.
    pub final_steps: Vec<u64>,
    /// Distinct episode counts of the final evaluation points.
    pub eval_episodes: Vec<usize>,
    /// End of training: per seed and δt the mean score over the last
    /// [`LAST_EVALUATIONS`] evaluation points (fewer where the unit has fewer),
    /// then mean ± CI over seeds like the final scores.
    pub end_of_training: ScoreTable,
    /// Learning speed: per seed and δt the mean normalized return over every
    /// evaluation point of training (the area under figure 7's curve over its
    /// length), then mean ± CI over seeds like the final scores.
    pub over_training: ScoreTable,
}

/// A method's scores of one kind (end of training, learning speed) per δt and on average.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScoreTable {
    /// One cell per δt, coarse first.
    pub per_dt: Vec<Cell>,
    /// Mean ± CI over seeds of each seed's mean over δt.
    pub average: Summary,
}

impl MethodResults {
    /// The cell at `dt`.
    pub fn at(&self, dt: Dt) -> Option<&Cell> {
        self.per_dt.iter().find(|c| c.dt == dt)
    }
}

/// A reference policy's normalized returns.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReferenceResults {
    /// Policy name (`behaviour`, `scripted`, `random`).
    pub policy: String,
    /// Mean ± CI over episodes, per δt (n = episodes, not seeds).
    pub per_dt: Vec<(Dt, Summary)>,
    /// Mean over δt of the per-δt means; NaN if a δt is missing.
    pub average: f64,
}

/// One row of a pairwise comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ComparisonRow {
    /// The δt, or `None` for the average row.
    pub dt: Option<Dt>,
    /// Mean of the method expected to be better.
    pub better_mean: f64,
    /// Mean of the other.
    pub worse_mean: f64,
    /// `better_mean > worse_mean` (false if either is missing).
    pub holds: bool,
    /// The 95 % intervals do not overlap (false where an interval is unknown).
    pub separated: bool,
    /// better − worse per seed, over the seeds both methods have: seed k of
    /// every method uses the same seed and the same evaluation start states,
    /// so the paired difference is the sharper test.
    pub paired_difference: Summary,
}

/// Whether one method beats another at every δt and on average.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    /// Method expected to be better.
    pub better: String,
    /// Method expected to be worse.
    pub worse: String,
    /// One row per δt, then the average.
    pub rows: Vec<ComparisonRow>,
}

impl Comparison {
    /// True if the ordering holds in every row.
    pub fn holds_everywhere(&self) -> bool {
        !self.rows.is_empty() && self.rows.iter().all(|r| r.holds)
    }
}

/// Everything the table and results.json say about an experiment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExperimentResults {
    /// The experiment directory.
    pub dir: PathBuf,
    /// Episode length T used for normalization, if one was known experiment-wide.
    pub episode_seconds: Option<f64>,
    /// The table's δt rows, coarse first.
    pub dts: Vec<Dt>,
    /// One column per method, in paper order.
    pub methods: Vec<MethodResults>,
    /// Reference policies, in table order.
    pub references: Vec<ReferenceResults>,
    /// Units left out because they were not marked complete.
    pub incomplete_runs: usize,
    /// Units left out because their unit.json could not be read.
    pub unreadable_runs: usize,
    /// Malformed metrics lines skipped in scored units.
    pub malformed_lines: usize,
    /// Complete units that have fewer evaluation points at some δt than their
    /// schedule gives (`updates / eval_every + 1`): an evaluator that started
    /// late or fell behind missed versions, so their learning speed averages
    /// fewer points. One line per unit and δt, e.g. `max_n-s0 at δt 0.025: 1 of 21`.
    pub missing_evaluations: Vec<String>,
    /// Distinct planned update counts of the scored units.
    pub updates: Vec<u64>,
    /// Adaptive N-step versus naive mixing, when both are present.
    pub adaptive_vs_naive: Option<Comparison>,
    /// How the scores are made (the paper's metric of the task).
    pub score: TaskScore,
}

impl ExperimentResults {
    /// The column of `method`.
    pub fn method(&self, method: &str) -> Option<&MethodResults> {
        self.methods.iter().find(|m| m.method == method)
    }

    /// Compares the means of `better` and `worse` per δt and on average; `None` unless
    /// both methods are present.
    pub fn compare(&self, better: &str, worse: &str) -> Option<Comparison> {
        let (b, w) = (self.method(better)?, self.method(worse)?);
        let paired = |bs: &[(u64, f64)], ws: &[(u64, f64)]| {
            let diffs: Vec<f64> =
                bs.iter().filter_map(|(seed, x)| ws.iter().find(|(s, _)| s == seed).map(|(_, y)| x - y)).collect();
            Summary::of(&diffs)
        };
        let row = |dt: Option<Dt>, bs: Summary, ws: Summary, paired_difference: Summary| {
            let holds = bs.mean > ws.mean;
            ComparisonRow {
                dt,
                better_mean: bs.mean,
                worse_mean: ws.mean,
                holds,
                separated: holds && bs.mean - bs.ci95 > ws.mean + ws.ci95,
                paired_difference,
            }
        };
        let empty = Summary::of(&[]);
        let seed_scores =
            |c: Option<&Cell>| c.map(|c| c.scores.iter().map(|s| (s.seed, s.score)).collect()).unwrap_or_default();
        let mut rows: Vec<ComparisonRow> = self
            .dts
            .iter()
            .map(|dt| {
                let summary = |m: &MethodResults| m.at(*dt).map_or(empty, |c| c.summary);
                let (bs, ws): (Vec<_>, Vec<_>) = (seed_scores(b.at(*dt)), seed_scores(w.at(*dt)));
                row(Some(*dt), summary(b), summary(w), paired(&bs, &ws))
            })
            .collect();
        rows.push(row(None, b.average, w.average, paired(&b.average_scores, &w.average_scores)));
        Some(Comparison { better: better.to_string(), worse: worse.to_string(), rows })
    }
}

/// Reads and analyses an experiment directory.
pub fn analyse_experiment(dir: &Path) -> Result<ExperimentResults> {
    Ok(analyse(&load_experiment(dir)?))
}

/// The final score of `unit` at `dt`, if it evaluated there.
fn unit_score(experiment: &Experiment, unit: &Unit, dt: Dt) -> Option<SeedScore> {
    let point = unit.data.final_eval(dt)?;
    let seconds = experiment.episode_seconds(unit, point.episode_seconds);
    let Some(normalized) = point.scores(experiment.score(), seconds) else {
        warn!(unit = %unit.name, %dt, "episode length or success signal unknown: cannot score the episodes");
        return None;
    };
    Some(SeedScore {
        seed: unit.spec.seed,
        score: stats::mean(&normalized),
        step: point.step,
        episodes: point.returns.len(),
        unit: unit.name.clone(),
    })
}

/// The mean score of `unit` at `dt` over its last [`LAST_EVALUATIONS`] evaluation points.
fn unit_end_of_training(experiment: &Experiment, unit: &Unit, dt: Dt) -> Option<SeedScore> {
    let points = unit.data.evals.get(&dt)?;
    mean_over_points(experiment, unit, &points[points.len().saturating_sub(LAST_EVALUATIONS)..])
}

/// The mean normalized return of `unit` at `dt` over all its evaluation points.
fn unit_over_training(experiment: &Experiment, unit: &Unit, dt: Dt) -> Option<SeedScore> {
    mean_over_points(experiment, unit, unit.data.evals.get(&dt)?)
}

/// The mean over `points` (in step order) of each point's mean score, dated by the last.
fn mean_over_points(experiment: &Experiment, unit: &Unit, points: &[EvalPoint]) -> Option<SeedScore> {
    let last = points.last()?;
    let means: Vec<f64> = points
        .iter()
        .filter_map(|p| {
            let normalized = p.scores(experiment.score(), experiment.episode_seconds(unit, p.episode_seconds))?;
            (!normalized.is_empty()).then(|| stats::mean(&normalized))
        })
        .collect();
    (!means.is_empty()).then(|| SeedScore {
        seed: unit.spec.seed,
        score: stats::mean(&means),
        step: last.step,
        episodes: points.iter().map(|p| p.returns.len()).sum(),
        unit: unit.name.clone(),
    })
}

type Scorer = fn(&Experiment, &Unit, Dt) -> Option<SeedScore>;

/// Per-δt cells of `scorer`'s per-seed scores, each seed's average over δt, and their summary.
fn score_cells(
    experiment: &Experiment,
    method_key: &str,
    dts: &[Dt],
    scorer: Scorer,
) -> (Vec<Cell>, Vec<(u64, f64)>, Summary) {
    // δt → seed → score; the first unit (in name order) wins if two claim the same cell.
    let mut by_dt: BTreeMap<Dt, BTreeMap<u64, SeedScore>> = BTreeMap::new();
    for unit in experiment.units_of(method_key).filter(|u| u.spec.complete) {
        for dt in unit.scored_dts() {
            let Some(score) = scorer(experiment, unit, dt) else { continue };
            let cell = by_dt.entry(dt).or_default();
            if let Some(kept) = cell.get(&score.seed) {
                warn!(method = method_key, seed = score.seed, %dt, kept = %kept.unit, ignored = %score.unit,
                    "two units score the same seed and δt; keeping the first");
                continue;
            }
            cell.insert(score.seed, score);
        }
    }
    let per_dt: Vec<Cell> = dts
        .iter()
        .map(|dt| {
            let scores: Vec<SeedScore> = by_dt.get(dt).map(|m| m.values().cloned().collect()).unwrap_or_default();
            let values: Vec<f64> = scores.iter().map(|s| s.score).collect();
            Cell { dt: *dt, summary: Summary::of(&values), scores }
        })
        .collect();
    let seeds = seeds_of(&per_dt);
    let average_scores: Vec<(u64, f64)> = seeds
        .iter()
        .filter_map(|seed| {
            let per_seed: Option<Vec<f64>> =
                per_dt.iter().map(|c| c.scores.iter().find(|s| s.seed == *seed).map(|s| s.score)).collect();
            per_seed.filter(|v| !v.is_empty()).map(|v| (*seed, stats::mean(&v)))
        })
        .collect();
    let averages: Vec<f64> = average_scores.iter().map(|(_, a)| *a).collect();
    let average = Summary::of(&averages);
    (per_dt, average_scores, average)
}

fn seeds_of(per_dt: &[Cell]) -> Vec<u64> {
    let mut seeds: Vec<u64> = per_dt.iter().flat_map(|c| c.scores.iter().map(|s| s.seed)).collect();
    seeds.sort_unstable();
    seeds.dedup();
    seeds
}

fn analyse_method(experiment: &Experiment, method_key: &str, dts: &[Dt]) -> MethodResults {
    let (per_dt, average_scores, average) = score_cells(experiment, method_key, dts, unit_score);
    let table = |scorer| {
        let (per_dt, _, average) = score_cells(experiment, method_key, dts, scorer);
        ScoreTable { per_dt, average }
    };
    let seeds = seeds_of(&per_dt);
    let mut final_steps: Vec<u64> = per_dt.iter().flat_map(|c| c.scores.iter().map(|s| s.step)).collect();
    final_steps.sort_unstable();
    final_steps.dedup();
    let mut eval_episodes: Vec<usize> = per_dt.iter().flat_map(|c| c.scores.iter().map(|s| s.episodes)).collect();
    eval_episodes.sort_unstable();
    eval_episodes.dedup();
    MethodResults {
        method: method_key.to_string(),
        display_name: method::display_name(method_key),
        seeds,
        per_dt,
        average,
        average_scores,
        final_steps,
        eval_episodes,
        end_of_training: table(unit_end_of_training),
        over_training: table(unit_over_training),
    }
}

fn analyse_references(experiment: &Experiment, dts: &[Dt]) -> Vec<ReferenceResults> {
    let Some(reference) = &experiment.reference else { return Vec::new() };
    let seconds = reference.episode_seconds.or_else(|| experiment.units.iter().find_map(|u| u.spec.episode_seconds));
    let task_score = experiment.score();
    let score = |r: f64| match (task_score, seconds) {
        // The file holds each episode's max success in [0, 1].
        (TaskScore::MaxSuccess, _) => Some(100.0 * r),
        (TaskScore::SubTasks(n), _) => Some(sub_tasks_score(r, n)),
        (TaskScore::NormalizedReturn, Some(t)) => Some(normalized_return(r, t)),
        (TaskScore::NormalizedReturn, None) => None,
    };
    if task_score == TaskScore::NormalizedReturn && seconds.is_none() {
        warn!("reference.json has no episode_seconds: reference policies left out");
        return Vec::new();
    }
    reference
        .policies
        .iter()
        .map(|(policy, per_dt)| {
            let per_dt: Vec<(Dt, Summary)> = dts
                .iter()
                .map(|dt| {
                    let normalized: Vec<f64> =
                        per_dt.get(dt).map(|rs| rs.iter().filter_map(|r| score(*r)).collect()).unwrap_or_default();
                    (*dt, Summary::of(&normalized))
                })
                .collect();
            let means: Vec<f64> = per_dt.iter().map(|(_, s)| s.mean).collect();
            ReferenceResults { policy: policy.clone(), average: stats::mean(&means), per_dt }
        })
        .collect()
}

/// `unit`'s δts with fewer evaluation points than its schedule gives (see
/// [`ExperimentResults::missing_evaluations`]); none where the schedule is unknown.
fn missing_evaluations(unit: &Unit) -> Vec<String> {
    let (updates, every) = (unit.spec.updates, unit.spec.eval_every);
    if updates == 0 || every == 0 {
        return Vec::new();
    }
    let planned = updates / every + 1;
    unit.spec
        .eval_dts
        .iter()
        .filter_map(|&dt| {
            let seen = unit.data.evals.get(&Dt::new(dt)).map_or(0, Vec::len) as u64;
            (seen < planned).then(|| format!("{} at δt {}: {seen} of {planned}", unit.name, Dt::new(dt)))
        })
        .collect()
}

/// Computes the results of a loaded experiment.
pub fn analyse(experiment: &Experiment) -> ExperimentResults {
    let dts = experiment.dts();
    let methods: Vec<MethodResults> =
        experiment.methods().iter().map(|m| analyse_method(experiment, m, &dts)).collect();
    let complete = || experiment.units.iter().filter(|u| u.spec.complete);
    let mut updates: Vec<u64> = complete().map(|u| u.spec.updates).filter(|&n| n > 0).collect();
    updates.sort_unstable();
    updates.dedup();
    let mut results = ExperimentResults {
        dir: experiment.dir.clone(),
        episode_seconds: experiment
            .reference
            .as_ref()
            .and_then(|r| r.episode_seconds)
            .or_else(|| experiment.units.iter().find_map(|u| u.spec.episode_seconds)),
        references: analyse_references(experiment, &dts),
        dts,
        methods,
        incomplete_runs: experiment.units.iter().filter(|u| !u.spec.complete).count(),
        unreadable_runs: experiment.unreadable_units,
        malformed_lines: complete().map(|u| u.data.malformed_lines).sum(),
        missing_evaluations: complete().flat_map(missing_evaluations).collect(),
        updates,
        adaptive_vs_naive: None,
        score: experiment.score(),
    };
    results.adaptive_vs_naive = results.compare("adaptive", "naive");
    results
}
