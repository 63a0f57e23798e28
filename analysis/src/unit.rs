//! `unit.json`: what one run of an experiment was (method, seed, δt filter,
//! length). The type is [`stride_records::experiment_records::UnitRecord`], the
//! one `stride experiment` writes.

use std::path::Path;

pub use stride_records::experiment_records::{UNIT_FILE, UnitRecord as UnitSpec};

use crate::error::{AnalysisError, Result};

/// Reads `dir/unit.json`.
pub fn load(dir: &Path) -> Result<UnitSpec> {
    let path = dir.join(UNIT_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| AnalysisError::io("reading", &path, e))?;
    serde_json::from_str(&text).map_err(|source| AnalysisError::Json { path, source })
}
