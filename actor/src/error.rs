//! The one error type of the actor crate.
//!
//! Every fallible function of the crate returns [`Result`]. Variants are grouped
//! by failure area so that the binary can map them to exit codes and a test can
//! match on the area without parsing messages. iceoryx2 errors are carried as
//! their `Debug` text: their types are generic over the service and do not all
//! implement `std::error::Error`, and the actor only reports them.
//!
//! # Layout
//! - [`ActorError`] — configuration, trajectory data, iceoryx2 transport, replay
//!   availability, shutdown during back-pressure, missing learner.
//! - [`Result`] — the alias every module uses.

use std::time::Duration;

use stride_proto::LayoutError;
use stride_proto::chunk_channel::ChannelError;

/// Everything that can go wrong in an actor.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// A Python actor could not be started, or failed (the message says which).
    #[error("python actor: {0}")]
    Python(String),

    /// The configuration has problems; all of them are listed.
    #[error("invalid actor config: {}", problems.join("; "))]
    InvalidConfig {
        /// One line per problem, naming the field.
        problems: Vec<String>,
    },

    /// A buffer handed to an environment, policy or chunk builder has the wrong length.
    #[error("`{what}`: expected {expected} floats, got {actual}")]
    Dimension {
        /// Which buffer.
        what: &'static str,
        /// Length the environment spec implies.
        expected: usize,
        /// Length received.
        actual: usize,
    },

    /// An action or observation contains NaN or infinity.
    #[error("`{what}` is not finite")]
    NonFinite {
        /// Which buffer.
        what: &'static str,
    },

    /// The environment name does not fit the chunk header.
    #[error("environment id `{0}` does not fit the chunk header (at most 32 UTF-8 bytes, no NUL)")]
    EnvId(String),

    /// A chunk does not match its own header.
    #[error("chunk layout: {0}")]
    Layout(#[from] LayoutError),
    /// An episode record that cannot be sent (too long, or a value it cannot hold).
    #[error(transparent)]
    EpisodeRecord(#[from] stride_proto::episode_record::RecordError),

    /// The iceoryx2 chunk or ready services could not be opened.
    #[error(transparent)]
    Channel(#[from] ChannelError),

    /// iceoryx2 failed to create the node, a port, or to loan, send or notify.
    #[error("iceoryx2 {operation} failed: {source}")]
    Transport {
        /// What was attempted, e.g. `create publisher`.
        operation: &'static str,
        /// iceoryx2's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },

    /// No replay subscriber connected within the configured wait.
    #[error("no replay subscribed to `{service}` within {waited:?}")]
    NoReplay {
        /// The chunk service name.
        service: String,
        /// How long the actor waited.
        waited: Duration,
    },

    /// Shutdown was requested while a send waited on a replay that applied
    /// back-pressure; the chunk being sent was not delivered.
    #[error("publishing interrupted by shutdown while the replay applied back-pressure")]
    Interrupted,

    /// The thread that forwards shutdown to a blocked publisher could not start.
    #[error("cannot start the shutdown watcher thread: {0}")]
    Thread(#[source] std::io::Error),

    /// The policy kind `learned` was requested but no learner supplies weights.
    #[error("policy kind `learned` needs a learner that supplies policy weights; none is connected")]
    NeedsLearner,

    /// The replay refused an `Insert` call for good (a token, a permission, a
    /// TLS certificate, a malformed call): retrying cannot change it.
    #[error("the replay at {replay} refused the chunks: {reason}")]
    Refused {
        /// The replay's address.
        replay: String,
        /// Its status, or the TLS failure.
        reason: String,
    },
    /// The replay confirmed none of the oldest chunks for too long.
    #[error("the replay confirmed none of {chunks} chunks for {:.0} s; they are not known to be stored", waited.as_secs_f64())]
    Unconfirmed {
        /// Chunks not confirmed.
        chunks: usize,
        /// How long publishing waited.
        waited: Duration,
    },

    /// A learned policy's learner stopped answering before it sent a first version.
    #[error(
        "the learner at {learner} has not answered for {:.0} s ({reason}); no policy version to act with",
        silent.as_secs_f64()
    )]
    LearnerUnreachable {
        /// The learner's address.
        learner: String,
        /// How long it has been silent.
        silent: Duration,
        /// The last failure (connect, health check, stream).
        reason: String,
    },

    /// The learned policy refused the observation (or its weights are unusable).
    #[error("learned policy: {0}")]
    Policy(String),
}

impl ActorError {
    /// Wraps an iceoryx2 error of any type, keeping it as the source.
    pub(crate) fn transport(operation: &'static str, err: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Transport { operation, source: Box::new(err) }
    }

    /// Checks a buffer length, the most common input check of the crate.
    pub(crate) fn check_len(what: &'static str, expected: usize, actual: usize) -> Result<()> {
        if expected == actual { Ok(()) } else { Err(Self::Dimension { what, expected, actual }) }
    }
}

/// Result of every fallible actor function.
pub type Result<T, E = ActorError> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_error_lists_every_problem() {
        let err = ActorError::InvalidConfig { problems: vec!["env.dt: must be > 0".into(), "seed: missing".into()] };
        let text = err.to_string();
        assert!(text.contains("env.dt: must be > 0") && text.contains("seed: missing"), "{text}");
    }

    #[test]
    fn check_len_names_the_buffer() {
        assert!(ActorError::check_len("action", 1, 1).is_ok());
        let err = ActorError::check_len("action", 1, 2).unwrap_err();
        assert_eq!(err.to_string(), "`action`: expected 1 floats, got 2");
    }
}
