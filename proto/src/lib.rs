//! Every wire contract of stride.
//!
//! Processes talk to each other only through the types defined here (and the
//! policy's safetensors format, owned by `stride-policy`), so that a change to
//! a contract is a change to this crate.
//!
//! # Layout
//! - `proto/stride/v1/*.proto` — protobuf messages and gRPC services, compiled by
//!   `build.rs` with the vendored protoc; [`pb`] is the generated code and
//!   [`FILE_DESCRIPTOR_SET`] its descriptor (MCAP records it as the schema).
//! - [`chunk_layout`] — the `#[repr(C)]` iceoryx2 header of a trajectory chunk and
//!   the order of its f32 payload.
//! - [`chunk_view`] — a borrowed, layout-checked view of one chunk, built from
//!   shared memory or from a protobuf [`pb::Chunk`]; what the replay validates.
//! - [`episode_record`] — what made an episode and how to make it again (JSON on
//!   its first chunk): the provenance every recording carries.
//! - [`dt`] — δt snapped to one resolution before it keys a table.
//! - [`experiment_records`] — `unit.json` and `reference.json`, written by deploy, read by analysis.
//! - [`chunk_channel`] — iceoryx2 service names and the zero-loss QoS that actors
//!   and the replay must agree on.
//! - [`tensor`] — dense f32 tensors in a [`pb::Tensor`].
//! - [`status`] — the one table that maps domain errors to `tonic::Status`.
//! - [`serving`] — how every stride gRPC server stops (bounded grace).
//! - [`reflection`] — gRPC server reflection, for `grpcurl list`.
//! - [`ops_ports`] — the plaintext Prometheus `/metrics` and health-only ports.
//! - [`auth`] — bearer tokens on writes and weights; where a service may listen.
//! - [`metric_lines`] — the JSONL metric records every process writes and the
//!   analysis reads.
//! - [`synthetic`] — valid chunks of a given shape for benchmarks.

pub mod auth;
pub mod chunk_channel;
pub mod chunk_layout;
pub mod chunk_view;
pub mod dt;
pub mod episode_record;
pub mod experiment_records;
pub mod metric_lines;
pub mod ops_ports;
pub mod reflection;
pub mod serving;
pub mod status;
pub mod synthetic;
pub mod tensor;

pub use prost;
pub use tonic;
pub use tonic_health;

/// Code generated from `proto/stride/v1/*.proto`.
#[allow(missing_docs, clippy::all)]
pub mod pb {
    tonic::include_proto!("stride.v1");
}

/// Binary `FileDescriptorSet` of every stride message (schema data for MCAP).
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/stride_descriptor.bin"));

/// Fully-qualified protobuf name of the chunk message (the MCAP schema name).
pub const CHUNK_MESSAGE_NAME: &str = "stride.v1.Chunk";

/// The largest gRPC message any stride service or client sends or accepts
/// (tonic's default is 4 MiB): a 65 536-row batch of a 39-float observation is
/// ~25 MB, a 256-256 policy's safetensors ~0.3 MB.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

pub use chunk_layout::{
    CHUNK_SCHEMA_VERSION, CHUNK_SCHEMA_VERSION_V1, CHUNK_SCHEMA_VERSION_V2, ChunkAck, ChunkFlags, ChunkHeader,
    MAX_EPISODE_RECORD_BYTES,
};
pub use chunk_view::{ChunkMeta, ChunkView, LayoutError};
pub use status::ServiceError;
