//! Errors of the replay library.
//!
//! Sampling and request errors convert into [`stride_proto::ServiceError`], which
//! owns the mapping to gRPC codes; ingest rejections are not errors (they are
//! counted outcomes, see [`crate::validation`]).

use stride_proto::ServiceError;

/// Result alias for the replay library.
pub type Result<T, E = ReplayError> = std::result::Result<T, E>;

/// What can go wrong in the replay outside a single request.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The configuration is invalid; every problem is listed.
    #[error("invalid replay config: {}", .0.join("; "))]
    Config(Vec<String>),
    /// The service's front (listen rule, TLS, token file, operations ports) did not open.
    #[error(transparent)]
    Front(#[from] stride_service::FrontError),
    /// iceoryx2 could not be set up.
    #[error("iceoryx2: {what}: {source}")]
    Ipc {
        /// What was being set up.
        what: &'static str,
        /// iceoryx2's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The iceoryx2 ingest thread ended before it was ready.
    #[error("the iceoryx2 ingest thread ended during its setup")]
    IngestThread,
    /// Reading or writing an MCAP dataset failed.
    #[error("mcap {path}: {message}")]
    Mcap {
        /// File concerned.
        path: String,
        /// What failed.
        message: String,
    },
    /// A dataset glob matched nothing or was malformed.
    #[error("dataset pattern `{pattern}`: {message}")]
    Dataset {
        /// The pattern.
        pattern: String,
        /// What is wrong.
        message: String,
    },
    /// Filesystem error.
    #[error("{context}: {source}")]
    Io {
        /// What was being done.
        context: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The gRPC server failed while serving.
    #[error("grpc server: {0}")]
    Serve(#[source] stride_proto::tonic::transport::Error),
    /// A background task (dataset loader, resume loader, recorder) ended
    /// without a result: it panicked or was cancelled.
    #[error("{task} failed: {source}")]
    Task {
        /// Which task.
        task: &'static str,
        /// Its end.
        #[source]
        source: tokio::task::JoinError,
    },
    /// A request-level failure.
    #[error(transparent)]
    Service(#[from] ServiceError),
}

impl ReplayError {
    /// Wraps an I/O error with what was being done.
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        Self::Io { context: context.into(), source }
    }
}
