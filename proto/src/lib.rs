//! Every wire contract of stride.
//!
//! Processes talk to each other only through the types defined here (and the
//! policy's safetensors format, owned by `stride-policy`), so that a change to
//! a contract is a change to this crate. What services run on (tokens, TLS,
//! serving, health, reflection, the metrics port) is `stride-service`; the
//! file records are `stride-records`.
//!
//! # Layout
//! - `proto/stride/v1/*.proto` — protobuf messages and gRPC services, compiled by
//!   `build.rs` with the vendored protoc; [`pb`] is the generated code and
//!   [`FILE_DESCRIPTOR_SET`] its descriptor (MCAP records it as the schema).
//! - [`chunk_layout`] — the `#[repr(C)]` iceoryx2 header of a trajectory chunk and
//!   the order of its f32 payload.
//! - [`chunk_view`] — a borrowed, layout-checked view of one chunk, built from
//!   shared memory or from a protobuf [`pb::Chunk`]; what the replay validates.
//! - [`dt`] — δt snapped to one resolution before it keys a table.
//! - [`chunk_channel`] — iceoryx2 service names and the zero-loss QoS that actors
//!   and the replay must agree on.
//! - [`tensor`] — dense f32 tensors in a [`pb::Tensor`].
//! - [`status`] — the one table that maps domain errors to `tonic::Status`.
//! - [`episode_record`], [`experiment_records`], [`metric_lines`] — the file
//!   records, owned by `stride-records` and re-exported here.
//! - [`sample_mode`] — [`SampleMode`], the one sample mode of configs, CLI and wire.
//! - [`table_key`] — [`table_key::TableKey`], the (env, δt) of a replay table.
//! - [`horizon`] — n = N / δt, Bernoulli rounding, γ_δt.
//! - [`sample_plan`] — a `SampleRequest` checked and resolved against table
//!   summaries: the one plan of a replay and of a learner over shards.
//! - [`replay_info`] — several shards' `Info` merged as one replay's.
//! - [`synthetic`] — valid chunks of a given shape for benchmarks.

pub mod chunk_channel;
pub mod chunk_layout;
pub mod chunk_view;
pub mod dt;
pub mod horizon;
pub mod replay_info;
pub mod sample_mode;
pub mod sample_plan;
pub mod status;
pub mod synthetic;
pub mod table_key;
pub mod tensor;

pub use prost;
/// The file records (`stride-records`), re-exported under their names here.
pub use stride_records::{episode_record, experiment_records, metric_lines};
pub use tonic;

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
pub use sample_mode::SampleMode;
pub use status::ServiceError;
