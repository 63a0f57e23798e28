//! `reference.json`: returns of reference policies per δt, the scale's anchors.
//!
//! `behaviour` is the dataset's own episodes, `scripted` the noise-free swing-up
//! controller (near the ceiling), `random` uniform random torques (the floor). Every key
//! is optional; a missing file only loses those columns. The file's type is
//! [`stride_records::experiment_records::ReferenceRecord`], the one `stride experiment` writes.

use std::collections::BTreeMap;
use std::path::Path;

use stride_records::experiment_records::{ReferenceRecord, TaskScore};

use crate::dt::Dt;
use crate::error::{AnalysisError, Result};

pub use stride_records::experiment_records::REFERENCE_FILE;

/// Reference policies in the order the table shows them; others follow by name.
pub const POLICY_ORDER: [&str; 3] = ["behaviour", "scripted", "random"];

/// The parsed reference file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reference {
    /// Episode length in seconds used to collect the returns.
    pub episode_seconds: Option<f64>,
    /// The experiment's δts.
    pub dts: Vec<Dt>,
    /// Policy name → δt → undiscounted episode returns (or, with
    /// [`TaskScore::MaxSuccess`], each episode's max success), policies in table order.
    pub policies: Vec<(String, BTreeMap<Dt, Vec<f64>>)>,
    /// How the task is scored, where the file says (older files: only max success).
    pub score: Option<TaskScore>,
}

impl Reference {
    /// Reads `dir/reference.json`; `Ok(None)` if there is none.
    pub fn load(dir: &Path) -> Result<Option<Self>> {
        let path = dir.join(REFERENCE_FILE);
        if !path.is_file() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|e| AnalysisError::io("reading", &path, e))?;
        let raw: ReferenceRecord =
            serde_json::from_str(&text).map_err(|source| AnalysisError::Json { path, source })?;
        let mut policies: Vec<(String, BTreeMap<Dt, Vec<f64>>)> = raw
            .policies
            .into_iter()
            .map(|(name, per_dt)| {
                let per_dt =
                    per_dt.into_iter().filter_map(|(key, returns)| Some((Dt::parse(&key)?, returns))).collect();
                (name, per_dt)
            })
            .collect();
        policies.sort_by_key(|(name, _)| {
            (POLICY_ORDER.iter().position(|p| p == name).unwrap_or(POLICY_ORDER.len()), name.clone())
        });
        Ok(Some(Self {
            score: raw.score,
            episode_seconds: raw.episode_seconds,
            dts: raw.dts.into_iter().map(Dt::new).collect(),
            policies,
        }))
    }
}
