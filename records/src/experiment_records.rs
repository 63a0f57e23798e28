//! The files `stride experiment` writes for the analysis, each with one typed
//! owner: `stride-deploy` writes these types and `stride-analysis` reads them,
//! so the two cannot drift apart.
//!
//! Readers accept older files: every field a file might lack has a serde default.
//!
//! # Layout
//! - [`UnitRecord`], [`UNIT_FILE`] — `runs/<unit>/unit.json`: one training run.
//! - [`ReferenceRecord`], [`REFERENCE_FILE`] — `reference.json`: reference
//!   policies' scores per δt.
//! - [`TaskScore`] — how a task's evaluation episodes are scored (the paper's
//!   metric of each task).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// File name of a unit's record inside `runs/<unit>/`.
pub const UNIT_FILE: &str = "unit.json";
/// File name of the reference scores in an experiment directory.
pub const REFERENCE_FILE: &str = "reference.json";

/// How a task's evaluation episodes are scored: the paper's metric of each task, on a
/// 0–100 scale. In TOML and JSON: `"max_success"`, `"normalized_return"` or
/// `{ sub_tasks = 4 }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum TaskScore {
    /// `100 × max success`: the percentage of episodes that succeeded at some step
    /// (Meta-World door-open).
    MaxSuccess,
    /// `100 × return / (100 · T)`: the percentage of the episode spent upright
    /// (pendulum, reward 100 per upright second).
    NormalizedReturn,
    /// `100 × return / n`: the percentage of the episode's `n` sub-tasks completed
    /// (FrankaKitchen, reward 1 per completed sub-task).
    SubTasks(u32),
}

impl TaskScore {
    /// Whether the scored values are each episode's max success (else returns).
    pub fn is_max_success(self) -> bool {
        self == Self::MaxSuccess
    }
}

impl std::fmt::Display for TaskScore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::MaxSuccess => f.write_str("max success (% of episodes)"),
            Self::NormalizedReturn => f.write_str("normalized return"),
            Self::SubTasks(n) => write!(f, "sub-tasks completed (% of {n})"),
        }
    }
}

/// `unit.json`: one training run of an experiment (method × seed × δt filter).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitRecord {
    /// Training method (`naive`, `adaptive`, `max_n`, `individual`, `bc`, or another name).
    pub method: String,
    /// Learner seed; the unit of replication for confidence intervals.
    pub seed: u64,
    /// The one δt of individual training, else `None`.
    #[serde(default)]
    pub dt_filter: Option<f64>,
    /// The δts the unit is evaluated at.
    #[serde(default)]
    pub eval_dts: Vec<f64>,
    /// Update budget (0: unknown, in files that lack it).
    #[serde(default)]
    pub updates: u64,
    /// Updates between evaluations, which turn policy versions into steps (0: unknown).
    #[serde(default)]
    pub eval_every: u64,
    /// Evaluation episode length in seconds (absent when counted in steps).
    #[serde(default)]
    pub episode_seconds: Option<f64>,
    /// True once training and the last evaluation finished; unfinished units
    /// stay out of the tables.
    #[serde(default)]
    pub complete: bool,
    /// Wall-clock seconds the unit took.
    #[serde(default)]
    pub seconds: f64,
    /// How its evaluation episodes are scored (absent in older files: inferred from
    /// the episodes, max success where they carry it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<TaskScore>,
}

/// `reference.json`: scores of reference policies per δt, the anchors of a
/// results table: `behaviour` (the dataset's own episodes), `scripted` (the
/// task's noise-free controller), `random` (uniform random actions).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ReferenceRecord {
    /// Episode length in seconds the episodes were played for (absent: in steps).
    #[serde(default)]
    pub episode_seconds: Option<f64>,
    /// The experiment's δts.
    #[serde(default)]
    pub dts: Vec<f64>,
    /// Policy name → δt (as written by `f64`'s `Display`) → one score per episode.
    #[serde(default)]
    pub policies: BTreeMap<String, BTreeMap<String, Vec<f64>>>,
    /// How the task is scored: with [`TaskScore::MaxSuccess`] the values are each
    /// episode's max success, otherwise undiscounted returns (also when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<TaskScore>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_older_unit_file_without_the_newer_fields_still_reads() {
        let unit: UnitRecord = serde_json::from_str(r#"{"method": "naive", "seed": 2}"#).expect("reads");
        assert_eq!((unit.updates, unit.eval_every, unit.complete), (0, 0, false));
        let reference: ReferenceRecord = serde_json::from_str("{}").expect("reads");
        assert_eq!(reference, ReferenceRecord::default());
        let written = serde_json::to_string(&reference).expect("writes");
        assert!(!written.contains("score"), "no score key for returns: {written}");
        assert_eq!(unit.score, None);
    }

    #[test]
    fn a_score_reads_as_older_files_wrote_it_and_as_specs_write_it() {
        // The string older reference files carry for max success.
        let reference: ReferenceRecord = serde_json::from_str(r#"{"score": "max_success"}"#).expect("reads");
        assert_eq!(reference.score, Some(TaskScore::MaxSuccess));
        #[derive(Deserialize)]
        struct Spec {
            score: TaskScore,
        }
        let kitchen: Spec = toml::from_str("score = { sub_tasks = 4 }").expect("toml");
        assert_eq!(kitchen.score, TaskScore::SubTasks(4));
        let json = serde_json::to_string(&TaskScore::SubTasks(4)).expect("json");
        assert_eq!(serde_json::from_str::<TaskScore>(&json).expect("round trip"), TaskScore::SubTasks(4));
        assert!(toml::from_str::<Spec>(r#"score = "success""#).is_err(), "an unknown score is refused");
    }
}
