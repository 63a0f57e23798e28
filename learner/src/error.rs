//! Errors of the learner service.

/// Result alias for the learner.
pub type Result<T, E = LearnerError> = std::result::Result<T, E>;

/// What stops the learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The configuration is invalid; every problem is listed.
    #[error("invalid learner config: {}", .0.join("; "))]
    Config(Vec<String>),
    /// The service's front (listen rule, TLS, token file, operations ports) did not open.
    #[error(transparent)]
    Front(#[from] stride_service::FrontError),
    /// The replays cannot feed training (nothing to train on, the feed stopped).
    #[error("replay: {0}")]
    Replay(String),
    /// The sampling plan over the replays cannot be made (a field of the
    /// request, or tables of different widths).
    #[error("sampling plan: {0}")]
    Plan(#[source] stride_proto::ServiceError),
    /// A call to one replay failed; its error is the source.
    #[error("replay {address}: {what}: {source}")]
    ReplayCall {
        /// The replay's address.
        address: String,
        /// What was asked (`connect`, `Info`, `SampleStream`, a batch's decoding).
        what: &'static str,
        /// The transport's, the replay's or the decoder's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A batch or a policy could not be used.
    #[error(transparent)]
    Weights(#[from] stride_policy::weights::WeightsError),
    /// A listening socket could not be bound or read (the gRPC port, the
    /// metrics or health port).
    #[error("{what}: {source}")]
    Bind {
        /// Which socket.
        what: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The gRPC server failed while serving.
    #[error("grpc server: {0}")]
    Serve(#[source] stride_proto::tonic::transport::Error),
    /// The training task or thread ended without a result (it panicked or was cancelled).
    #[error("training task failed: {0}")]
    Training(#[source] tokio::task::JoinError),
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
