//! gRPC server reflection (`grpc.reflection.v1`) for the replay and the
//! learner, so that `grpcurl -plaintext host:port list` and `describe` work
//! without the `.proto` files: it serves stride's own descriptor set
//! ([`stride_proto::FILE_DESCRIPTOR_SET`], the one MCAP records) and the health
//! service's. Each port lists only what it serves: its own stride service,
//! `grpc.health.v1.Health` and reflection itself (the descriptor set holds
//! every stride service; describing a message type works for all of them).
//! Reflection shows the schema only, never data, so it needs no token.
//!
//! # Layout
//! - [`service`] — the reflection service for one port's services.
//! - [`REPLAY_SERVICE`], [`POLICY_SERVICE`] — the fully qualified names.

use tonic_reflection::server::v1::{ServerReflection, ServerReflectionServer};

/// The replay's gRPC service.
pub const REPLAY_SERVICE: &str = "stride.v1.ReplayService";
/// The learner's gRPC service.
pub const POLICY_SERVICE: &str = "stride.v1.PolicyService";

/// The reflection service of a port serving `served` (plus health and reflection).
pub fn service(served: &str) -> Result<ServerReflectionServer<impl ServerReflection>, tonic_reflection::server::Error> {
    tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(stride_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .with_service_name(served)
        .with_service_name("grpc.health.v1.Health")
        .with_service_name("grpc.reflection.v1.ServerReflection")
        .build_v1()
}
