//! Errors of the learner service.

/// Result alias for the learner.
pub type Result<T, E = LearnerError> = std::result::Result<T, E>;

/// What stops the learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The configuration is invalid; every problem is listed.
    #[error("invalid learner config: {}", .0.join("; "))]
    Config(Vec<String>),
    /// The replay could not be reached or refused the request.
    #[error("replay: {0}")]
    Replay(String),
    /// A batch or a policy could not be used.
    #[error(transparent)]
    Weights(#[from] stride_policy::weights::WeightsError),
    /// The gRPC server failed.
    #[error("grpc server: {0}")]
    Transport(String),
    /// A replay shard stayed unreachable past the learner's shard timeout.
    #[error("replay shard {shard} ({address}) lost for {waited:?}: {reason}")]
    ShardLost {
        /// Its index in the learner's `replay` list.
        shard: usize,
        /// Its address.
        address: String,
        /// The last error seen.
        reason: String,
        /// How long the learner waited for it.
        waited: std::time::Duration,
    },
}
