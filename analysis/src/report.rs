//! The experiment report `stride experiment` leaves behind: results.md, results.json and
//! the figures, written together from one reading of the metrics.

use std::path::{Path, PathBuf};

use crate::error::{AnalysisError, Result};
use crate::experiment::load_experiment;
use crate::plot::{FIGURES_DIR, plot_experiment};
use crate::results::{ExperimentResults, analyse};

/// Name of the markdown table written into an experiment directory.
pub const RESULTS_MD: &str = "results.md";
/// Name of the JSON results written into an experiment directory.
pub const RESULTS_JSON: &str = "results.json";

/// What [`write_experiment_report`] wrote.
#[derive(Debug, Clone)]
pub struct Report {
    /// The analysed numbers.
    pub results: ExperimentResults,
    /// The markdown, as written to `results_md`.
    pub markdown: String,
    /// Path of results.md.
    pub results_md: PathBuf,
    /// Path of results.json.
    pub results_json: PathBuf,
    /// Every figure written.
    pub figures: Vec<PathBuf>,
}

fn write(path: &Path, contents: &str) -> Result<()> {
    std::fs::write(path, contents).map_err(|e| AnalysisError::io("writing", path, e))
}

/// Analyses the experiment in `dir` and writes `results.md`, `results.json` and every
/// figure under `figures/`.
pub fn write_experiment_report(dir: &Path) -> Result<Report> {
    let experiment = load_experiment(dir)?;
    let results = analyse(&experiment);
    let markdown = results.to_markdown();
    let results_md = dir.join(RESULTS_MD);
    write(&results_md, &markdown)?;
    let results_json = dir.join(RESULTS_JSON);
    let json = serde_json::to_string_pretty(&results)
        .map_err(|source| AnalysisError::Json { path: results_json.clone(), source })?;
    write(&results_json, &(json + "\n"))?;
    let figures = plot_experiment(&experiment, &dir.join(FIGURES_DIR))?;
    Ok(Report { results, markdown, results_md, results_json, figures })
}
