//! Learning curves for the figures: per-seed series reduced to mean ± 95 % CI per step.
//!
//! A method's curves use its complete units, like the table, so figures and table agree;
//! a method with no complete unit yet is drawn from all its units, so plotting a running
//! experiment still shows its progress. Seeds are aligned on update steps: a step's point
//! summarises the seeds that have it.

use std::collections::BTreeMap;

use crate::dt::Dt;
use crate::experiment::{Experiment, Unit};
use crate::run::{EvalPoint, RunData};
use crate::stats::{self, Summary};
use stride_records::experiment_records::TaskScore;

/// A curve: (update step, summary over seeds or episodes) in step order.
pub type Curve = Vec<(u64, Summary)>;

/// Step → value for one seed.
type SeedSeries = BTreeMap<u64, f64>;

/// Summarises per-seed series at every step any of them has.
fn over_seeds<'a>(seeds: impl IntoIterator<Item = &'a SeedSeries>) -> Curve {
    let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for series in seeds {
        for (step, value) in series {
            at.entry(*step).or_default().push(*value);
        }
    }
    at.into_iter().map(|(step, values)| (step, Summary::of(&values))).collect()
}

/// Mean normalized return of each evaluation point of `unit` at `dt`.
fn normalized_series(experiment: &Experiment, unit: &Unit, dt: Dt) -> Option<SeedSeries> {
    let points = unit.data.evals.get(&dt)?;
    let series = points
        .iter()
        .filter_map(|p| {
            let normalized = p.scores(experiment.score(), experiment.episode_seconds(unit, p.episode_seconds))?;
            Some((p.step, stats::mean(&normalized)))
        })
        .collect();
    Some(series)
}

/// The units a method's curves are drawn from: its complete ones, or all while none is.
pub fn curve_units<'a>(experiment: &'a Experiment, method: &'a str) -> Vec<&'a Unit> {
    let complete: Vec<&Unit> = experiment.units_of(method).filter(|u| u.spec.complete).collect();
    if complete.is_empty() { experiment.units_of(method).collect() } else { complete }
}

/// δt → seed → series of one method, the first unit winning where two overlap.
fn per_dt_per_seed(experiment: &Experiment, method: &str) -> BTreeMap<Dt, BTreeMap<u64, SeedSeries>> {
    let mut out: BTreeMap<Dt, BTreeMap<u64, SeedSeries>> = BTreeMap::new();
    for unit in curve_units(experiment, method) {
        for dt in unit.scored_dts() {
            let Some(series) = normalized_series(experiment, unit, dt) else { continue };
            out.entry(dt).or_default().entry(unit.spec.seed).or_insert(series);
        }
    }
    out
}

/// Normalized evaluation return per δt for `method`, mean ± CI over seeds.
pub fn eval_per_dt(experiment: &Experiment, method: &str) -> BTreeMap<Dt, Curve> {
    per_dt_per_seed(experiment, method).into_iter().map(|(dt, seeds)| (dt, over_seeds(seeds.values()))).collect()
}

/// The average over δt of the normalized evaluation return for `method`: each seed's mean
/// over δt at steps where it has every δt, then mean ± CI over seeds.
pub fn eval_average(experiment: &Experiment, method: &str) -> Curve {
    let per_dt = per_dt_per_seed(experiment, method);
    let n_dts = per_dt.len();
    let mut per_seed: BTreeMap<u64, BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    for seeds in per_dt.values() {
        for (seed, series) in seeds {
            for (step, value) in series {
                per_seed.entry(*seed).or_default().entry(*step).or_default().push(*value);
            }
        }
    }
    let averaged: Vec<SeedSeries> = per_seed
        .into_values()
        .map(|steps| {
            steps.into_iter().filter(|(_, v)| v.len() == n_dts).map(|(step, v)| (step, stats::mean(&v))).collect()
        })
        .collect();
    over_seeds(&averaged)
}

/// Mean Q per δt over training for `method`, mean ± CI over seeds.
pub fn q_per_dt(experiment: &Experiment, method: &str) -> BTreeMap<Dt, Curve> {
    train_series_per_dt(experiment, method, |run| &run.mean_q)
}

/// One per-δt series of the learner's train lines (`pick`: mean Q, TD error,
/// policy gap) over training for `method`, mean ± CI over seeds.
pub fn train_series_per_dt(experiment: &Experiment, method: &str, pick: crate::run::PickSeries) -> BTreeMap<Dt, Curve> {
    let mut per_dt: BTreeMap<Dt, BTreeMap<u64, SeedSeries>> = BTreeMap::new();
    for unit in curve_units(experiment, method) {
        for (dt, series) in pick(&unit.data) {
            per_dt.entry(*dt).or_default().entry(unit.spec.seed).or_insert_with(|| series.iter().copied().collect());
        }
    }
    per_dt.into_iter().map(|(dt, seeds)| (dt, over_seeds(seeds.values()))).collect()
}

/// Episode length of a single run at `dt`, from its episodes (`steps × δt`).
pub fn run_episode_seconds(points: &[EvalPoint]) -> Option<f64> {
    points.iter().filter_map(|p| p.episode_seconds).reduce(f64::max)
}

/// Evaluation score per δt of a single run, mean ± CI over each point's episodes: by
/// `score` (the run's `unit.json` says it, where it has one), else as the run's
/// episodes suggest ([`RunData::inferred_score`]). A point that cannot be scored (the
/// normalized return with no episode length) shows its raw return; the flag is true
/// where every point was scored.
pub fn run_eval_per_dt(run: &RunData, score: Option<TaskScore>) -> (BTreeMap<Dt, Curve>, bool) {
    let score = score.unwrap_or_else(|| run.inferred_score());
    let mut scored_all = true;
    let curves = run
        .evals
        .iter()
        .map(|(dt, points)| {
            let seconds = run_episode_seconds(points);
            let curve = points
                .iter()
                .map(|p| {
                    let scores = p.scores(score, seconds);
                    scored_all &= scores.is_some();
                    (p.step, Summary::of(&scores.unwrap_or_else(|| p.returns.clone())))
                })
                .collect();
            (*dt, curve)
        })
        .collect();
    (curves, scored_all)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_align_on_steps() {
        let a: SeedSeries = [(0, 1.0), (10, 3.0)].into_iter().collect();
        let b: SeedSeries = [(10, 5.0), (20, 7.0)].into_iter().collect();
        let curve = over_seeds([&a, &b]);
        assert_eq!(curve.iter().map(|(s, _)| *s).collect::<Vec<_>>(), vec![0, 10, 20]);
        assert_eq!(curve[1].1.mean, 4.0);
        assert_eq!(curve[1].1.n, 2);
        assert_eq!(curve[2].1.n, 1);
    }

    /// A kitchen unit plotted alone: its episodes carry a success signal (the env's
    /// "all sub-tasks done"), yet it is scored by sub-tasks completed when its
    /// `unit.json` says so; without that, max success is inferred.
    #[test]
    fn a_single_run_is_scored_as_its_unit_says() {
        let point = EvalPoint {
            step: 2000,
            returns: vec![1.0, 2.0, 3.0],
            episode_seconds: Some(32.0),
            max_success: vec![Some(0.0), Some(0.0), Some(1.0)],
        };
        let run = RunData { evals: [(Dt::new(0.08), vec![point])].into_iter().collect(), ..RunData::default() };
        let mean = |score| {
            let (curves, scored) = run_eval_per_dt(&run, score);
            assert!(scored);
            curves[&Dt::new(0.08)][0].1.mean
        };
        assert!((mean(Some(TaskScore::SubTasks(4))) - 50.0).abs() < 1e-9);
        assert!((mean(None) - 100.0 / 3.0).abs() < 1e-9);
        assert!((mean(Some(TaskScore::MaxSuccess)) - 100.0 / 3.0).abs() < 1e-9);
    }

    /// Without a unit.json, one point with a success signal and one without are
    /// both scored by normalized return (the rule that fits every point), not
    /// each by its own signal under one axis label.
    #[test]
    fn a_run_without_a_unit_is_scored_by_one_rule_for_every_point() {
        let point = |step, max_success: Vec<Option<f64>>| EvalPoint {
            step,
            returns: vec![500.0, 700.0],
            episode_seconds: Some(10.0),
            max_success,
        };
        let mixed = vec![point(0, vec![Some(1.0), Some(1.0)]), point(1000, vec![None, None])];
        let run = RunData { evals: [(Dt::new(0.02), mixed)].into_iter().collect(), ..RunData::default() };
        assert_eq!(run.inferred_score(), TaskScore::NormalizedReturn);
        let (curves, scored) = run_eval_per_dt(&run, None);
        assert!(scored);
        let want = crate::normalize::normalized_return(600.0, 10.0);
        for (_, s) in &curves[&Dt::new(0.02)] {
            assert!((s.mean - want).abs() < 1e-9, "{} != {want}", s.mean);
        }
        let all = RunData {
            evals: [(Dt::new(0.02), vec![point(0, vec![Some(1.0), Some(0.0)])])].into_iter().collect(),
            ..RunData::default()
        };
        assert_eq!(all.inferred_score(), TaskScore::MaxSuccess);
    }
}
