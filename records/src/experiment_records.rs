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

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// File name of a unit's record inside `runs/<unit>/`.
pub const UNIT_FILE: &str = "unit.json";
/// File name of the reference scores in an experiment directory.
pub const REFERENCE_FILE: &str = "reference.json";
/// [`ReferenceRecord::score`] of tasks scored by max success.
pub const MAX_SUCCESS_SCORE: &str = "max_success";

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
    /// [`MAX_SUCCESS_SCORE`] when the scores are each episode's max success;
    /// absent: undiscounted returns.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<String>,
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
    }
}
