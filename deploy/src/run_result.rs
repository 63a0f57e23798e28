//! `result.json`: what a `stride run` with a learner measured, per δt, as
//! numbers (the table the run prints is drawn from it).
//!
//! # Layout
//! - [`RunResult`] — the file's contents; [`RunResult::to_table`] — the printed table.
//! - [`MeanReturn`] — a mean episode return and the episodes behind it.
//! - [`RUN_RESULT_FILE`] — the file name in the run directory.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};

/// The file name in the run directory.
pub const RUN_RESULT_FILE: &str = "result.json";

/// A mean undiscounted episode return and the number of episodes it is over
/// (`mean` is `null` when there were none), and for tasks with a success
/// signal (Meta-World, FrankaKitchen) the fraction of episodes that
/// succeeded at some step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeanReturn {
    /// Mean return.
    pub mean: Option<f64>,
    /// Episodes averaged.
    pub episodes: usize,
    /// Mean of the episodes' max success (`null` for tasks without one).
    #[serde(default)]
    pub max_success: Option<f64>,
}

impl MeanReturn {
    /// The mean of `returns`.
    pub fn of(returns: &[f64]) -> Self {
        let n = returns.len();
        Self { mean: mean(returns), episodes: n, max_success: None }
    }

    /// The mean of `returns`, and of `max_success` where every episode has one.
    pub fn with_success(returns: &[f64], max_success: &[Option<f64>]) -> Self {
        let success: Option<Vec<f64>> = max_success.iter().copied().collect();
        Self { max_success: success.as_deref().and_then(mean), ..Self::of(returns) }
    }
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// One δt of the comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DtResult {
    /// Control interval (seconds).
    pub dt: f64,
    /// The behaviour policy: the dataset's episodes, or the collection actor's.
    pub behaviour: MeanReturn,
    /// The uniform random policy.
    pub random: MeanReturn,
    /// The final learned policy, deterministic.
    pub learned: MeanReturn,
}

/// What a run with a learner measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunResult {
    /// Episode length in seconds, if the environment has a time limit.
    pub episode_seconds: Option<f64>,
    /// The final policy version the `learned` column played.
    pub final_version: u64,
    /// What trained it, e.g. `CQL adaptive` or `BC` (files from before this
    /// field read as CQL adaptive, the only learner `stride run` had then).
    #[serde(default = "default_method")]
    pub method: String,
    /// Per δt, in the order of the config's actors.
    pub per_dt: Vec<DtResult>,
}

fn default_method() -> String {
    "CQL adaptive".into()
}

impl RunResult {
    /// The column name of a learner: `BC`, or `CQL <sampler mode>`.
    pub fn method_of(learner: &stride_learner::LearnerConfig) -> String {
        match learner.objective {
            stride_learner::config::Objective::Bc => "BC".into(),
            stride_learner::config::Objective::Cql => format!("CQL {}", learner.sampler.mode.name().replace('_', "-")),
        }
    }

    /// Writes `result.json` into `run_dir`.
    pub fn write(&self, run_dir: &Path) -> anyhow::Result<()> {
        let path = run_dir.join(RUN_RESULT_FILE);
        std::fs::write(&path, serde_json::to_string_pretty(self)?)
            .with_context(|| format!("writing {}", path.display()))
    }

    /// Reads `result.json` from `run_dir`.
    pub fn read(run_dir: &Path) -> anyhow::Result<Self> {
        let path = run_dir.join(RUN_RESULT_FILE);
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    /// The table `stride run` prints.
    pub fn to_table(&self, run_dir: &Path) -> String {
        let cell = |m: &MeanReturn| m.mean.unwrap_or(f64::NAN);
        let mut table = String::new();
        let with_success =
            self.per_dt.iter().any(|r| r.learned.max_success.is_some() || r.behaviour.max_success.is_some());
        if with_success {
            let pct = |m: &MeanReturn| m.max_success.map_or_else(|| "-".to_string(), |s| format!("{:.0} %", 100.0 * s));
            let _ = writeln!(table, "\nepisodes that succeeded at some step (max success), mean return in brackets");
            let _ = writeln!(
                table,
                "{:>8} {:>24} {:>24} {:>24}",
                "dt [s]",
                "behaviour",
                "random",
                format!("{} v{}", self.method, self.final_version)
            );
            for row in &self.per_dt {
                let col = |m: &MeanReturn| format!("{} ({:.1}, {} ep)", pct(m), cell(m), m.episodes);
                let _ = writeln!(
                    table,
                    "{:>8} {:>24} {:>24} {:>24}",
                    row.dt,
                    col(&row.behaviour),
                    col(&row.random),
                    col(&row.learned)
                );
            }
            let _ = writeln!(table, "numbers: {}/{RUN_RESULT_FILE}", run_dir.display());
            return table;
        }
        let _ = writeln!(
            table,
            "\nundiscounted return per episode ({} s episodes, sparse reward 100·δt inside the upright window), mean over episodes",
            self.episode_seconds.unwrap_or(f64::NAN)
        );
        let _ = writeln!(
            table,
            "{:>8} {:>22} {:>14} {:>26}",
            "dt [s]",
            "behaviour (dataset)",
            "random",
            format!("{} v{}", self.method, self.final_version)
        );
        for row in &self.per_dt {
            let _ = writeln!(
                table,
                "{:>8} {:>14.1} ({:>3} ep) {:>7.1} ({} ep) {:>18.1} ({} ep)",
                row.dt,
                cell(&row.behaviour),
                row.behaviour.episodes,
                cell(&row.random),
                row.random.episodes,
                cell(&row.learned),
                row.learned.episodes
            );
        }
        let _ = writeln!(
            table,
            "metrics: {}/learner-metrics.jsonl, {}/eval-*.jsonl; numbers: {}/{RUN_RESULT_FILE}",
            run_dir.display(),
            run_dir.display(),
            run_dir.display()
        );
        table
    }
}
