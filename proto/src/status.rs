//! The one table that maps stride's domain errors to gRPC status codes.
//!
//! Services convert their typed errors into a [`ServiceError`]; this module alone
//! decides the [`tonic::Code`]. Messages name the offending request field so a
//! caller can fix the request without reading server logs.

use tonic::{Code, Status};

/// A failure a gRPC caller can act on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServiceError {
    /// The request itself is wrong; `field` names the request field.
    #[error("invalid `{field}`: {message}")]
    InvalidArgument {
        /// Request field at fault.
        field: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// The request is fine but the service is not ready for it (e.g. tables
    /// below their minimum size); retrying later may succeed.
    #[error("{0}")]
    FailedPrecondition(String),
    /// The deadline passed while waiting (rate limiter, minimum size).
    #[error("{0}")]
    DeadlineExceeded(String),
    /// The service is shutting down.
    #[error("{0}")]
    Unavailable(String),
    /// A bug or an I/O failure on the server.
    #[error("{0}")]
    Internal(String),
}

impl ServiceError {
    /// Shorthand for [`ServiceError::InvalidArgument`].
    pub fn invalid(field: &'static str, message: impl Into<String>) -> Self {
        Self::InvalidArgument { field, message: message.into() }
    }

    /// The gRPC code of this error (the mapping table).
    pub fn code(&self) -> Code {
        match self {
            ServiceError::InvalidArgument { .. } => Code::InvalidArgument,
            ServiceError::FailedPrecondition(_) => Code::FailedPrecondition,
            ServiceError::DeadlineExceeded(_) => Code::DeadlineExceeded,
            ServiceError::Unavailable(_) => Code::Unavailable,
            ServiceError::Internal(_) => Code::Internal,
        }
    }
}

impl From<ServiceError> for Status {
    fn from(err: ServiceError) -> Self {
        Status::new(err.code(), err.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_argument_names_the_field() {
        let status: Status = ServiceError::invalid("batch_size", "must be > 0").into();
        assert_eq!(status.code(), Code::InvalidArgument);
        assert!(status.message().contains("batch_size"));
    }
}
