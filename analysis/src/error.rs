//! The one error type of the crate: what can stop an analysis or a figure.
//!
//! Missing optional inputs and malformed JSONL lines are not errors (they are logged and
//! counted); these variants are the failures a caller has to act on.

use std::path::PathBuf;

/// Everything that can make an analysis or a figure fail.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    /// A file or folder could not be read or written.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was being done ("reading", "writing", "creating").
        action: &'static str,
        /// The file or folder involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON document (not a JSONL line: those are skipped) could not be parsed.
    #[error("parsing {path}: {source}")]
    Json {
        /// The file that failed to parse.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },
    /// The folder holds neither an experiment (`runs/*/unit.json`) nor a run's metrics.
    #[error(
        "{0} is neither an experiment directory (runs/*/unit.json) nor a run directory \
         (learner-metrics.jsonl or eval-*.jsonl)"
    )]
    NotAnalysable(PathBuf),
    /// Plotters failed while drawing a figure.
    #[error("drawing {path}: {message}")]
    Draw {
        /// The figure being drawn.
        path: PathBuf,
        /// Plotters' error, as text because its error type borrows the backend.
        message: String,
    },
    /// The rendered pixels could not be encoded as PNG.
    #[error("encoding {path}: {source}")]
    Png {
        /// The figure being written.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: png::EncodingError,
    },
}

/// Result alias for this crate.
pub type Result<T, E = AnalysisError> = std::result::Result<T, E>;

impl AnalysisError {
    /// Wraps an I/O error with what was being done to which path.
    pub(crate) fn io(action: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { action, path: path.into(), source }
    }
}
