//! gRPC server reflection (`grpc.reflection.v1`) for the replay and the
//! learner, so that `grpcurl -plaintext host:port list` and `describe` work
//! without the `.proto` files: it serves stride's own descriptor set
//! ([`crate::FILE_DESCRIPTOR_SET`], the one MCAP records) and the health
//! service's. Reflection shows the schema only, never data, so it needs no
//! token.
//!
//! # Layout
//! - [`service`] — the reflection service to add to a server.

use tonic_reflection::server::v1::{ServerReflection, ServerReflectionServer};

/// The reflection service for stride's services and `grpc.health.v1`.
pub fn service() -> Result<ServerReflectionServer<impl ServerReflection>, tonic_reflection::server::Error> {
    tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(crate::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
}
