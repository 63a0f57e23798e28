//! Results of stride runs and experiments, computed from their JSONL metrics alone.
//!
//! The learner and evaluators write `learner-metrics.jsonl`, `eval-*.jsonl` and
//! `q-grid.jsonl`; an experiment adds `unit.json` per run and `reference.json`. This crate
//! turns them into the paper's Table 1 (normalized return, mean ± 95 % CI over seeds),
//! results.json, and the paper's figures as PNGs, so results can be regenerated at any
//! time without rerunning anything.
//!
//! ```no_run
//! let report = stride_analysis::write_experiment_report(std::path::Path::new("exp"))?;
//! assert!(report.results_md.ends_with("results.md"));
//! # Ok::<(), stride_analysis::AnalysisError>(())
//! ```
//!
//! # Layout
//! - `dt.rs`: δt as a map key that f32, f64 and string spellings agree on.
//! - `jsonl.rs`: tolerant JSONL reading (malformed lines skipped and counted).
//! - `unit.rs`, `reference.rs`: the experiment's JSON files (the metric lines are
//!   `stride_records::metric_lines`).
//! - `run.rs`: one run directory grouped into train series, evaluation points, Q-grids.
//! - `experiment.rs`: an experiment directory: reference plus units.
//! - `stats.rs`, `normalize.rs`: mean/std/CI and the normalized return.
//! - `results.rs`: final, end-of-training and over-training scores per method, seed
//!   and δt; `table.rs`: their markdown;
//!   `paper.rs`: the paper's numbers.
//! - `curves.rs`: learning curves over seeds; `figures/`: drawing; `plot.rs`: which
//!   figures a directory gets; `report.rs`: results.md + results.json + figures.
//! - `gridworld.rs`: value iteration on the chain of the paper's figures 2 and 4.
//! - `method.rs`: method display names and column order.

pub mod curves;
pub mod dt;
pub mod error;
pub mod experiment;
mod figures;
pub mod gridworld;
mod jsonl;
pub mod method;
pub mod normalize;
pub mod paper;
pub mod plot;
pub mod reference;
pub mod report;
pub mod results;
pub mod run;
pub mod stats;
mod table;
pub mod unit;

pub use dt::Dt;
pub use error::{AnalysisError, Result};
pub use experiment::{Experiment, Unit, load_experiment};
pub use plot::{plot_dir, plot_experiment, plot_run};
pub use report::{Report, write_experiment_report};
pub use results::{
    Cell, Comparison, ComparisonRow, ExperimentResults, LAST_EVALUATIONS, MethodResults, ScoreTable, SeedScore,
    analyse, analyse_experiment,
};
pub use run::{RunData, load_run};
pub use stats::Summary;
