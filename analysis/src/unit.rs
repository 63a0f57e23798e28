//! `unit.json`: what one run of an experiment was (method, seed, δt filter, length).

use std::path::Path;

use serde::Deserialize;

use crate::error::{AnalysisError, Result};

/// File name of a unit's description inside `runs/<unit>/`.
pub const UNIT_FILE: &str = "unit.json";

/// One training run of an experiment, as `stride experiment` describes it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct UnitSpec {
    /// Training method (`naive`, `adaptive`, `max_n`, `individual`, or another name).
    pub method: String,
    /// Random seed; the unit of replication for confidence intervals.
    pub seed: u64,
    /// The only δt this unit trained on (individual training), else `None`.
    #[serde(default)]
    pub dt_filter: Option<f64>,
    /// The δts this unit was evaluated at.
    #[serde(default)]
    pub eval_dts: Vec<f64>,
    /// Planned number of updates.
    #[serde(default)]
    pub updates: Option<u64>,
    /// Updates between evaluations; turns policy versions into steps.
    #[serde(default)]
    pub eval_every: Option<u64>,
    /// Evaluation episode length in seconds, the normalization's T.
    #[serde(default)]
    pub episode_seconds: Option<f64>,
    /// Whether the unit finished; unfinished units stay out of the table.
    #[serde(default)]
    pub complete: bool,
}

impl UnitSpec {
    /// Reads `dir/unit.json`.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(UNIT_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| AnalysisError::io("reading", &path, e))?;
        serde_json::from_str(&text).map_err(|source| AnalysisError::Json { path, source })
    }
}
