//! The δt-aware replay service.
//!
//! Chunks arrive over iceoryx2 (`shm_ingest`), gRPC `Insert` (`grpc`) or
//! from MCAP files ([`dataset`]); all take the one path in `core`: validate
//! (`validation`), store per (env, δt) table ([`ReplayStore`], [`table`]),
//! record ([`recorder`]). Batches are built at request time (the plan of
//! `stride_proto::sample_plan`, then `sampler`), so any n and γ can be served
//! from the same data.
//!
//! The public surface is what other crates use: [`run`] with its
//! [`ReplayConfig`], reading and writing datasets ([`dataset`], [`recorder`]),
//! and the store with its sampler ([`ReplayStore`], [`SampleSpec`],
//! [`sample_into`]) for `stride inspect`, offline tools and the reference tests.
//!
//! # Layout
//! - [`config`] — [`ReplayConfig`], [`RecordConfig`] and their validation.
//! - `validation` — self-contained chunk checks.
//! - [`ingest_limits`] — bounds on chunks and on the state they may create.
//! - [`table`] — one (env, δt) table of whole episodes.
//! - `store` — [`ReplayStore`]: all tables, sequence tracking, the single ingest path.
//! - [`SampleSpec`] and its plan are `stride_proto::sample_plan`'s (the
//!   learner plans over shards with the same code); re-exported here.
//! - `sampler` — [`sample_into`]: n-step windows built at request time.
//! - `rate_limiter` — min size and samples-per-insert.
//! - [`recorder`] / [`dataset`] — MCAP out and in.
//! - [`segment_repair`] — segments cut by a crash finished into valid MCAP files.
//! - `core` — shared state; `shm_ingest` and `grpc` — the front ends.
//! - [`metrics`] — the Prometheus `/metrics` endpoint (`metrics_listen`).
//! - `server` — [`run`]: config to shutdown.

pub mod config;
mod core;
pub mod dataset;
pub mod error;
mod grpc;
pub mod ingest_limits;
pub mod metrics;
mod rate_limiter;
pub mod recorder;
mod sampler;
pub mod segment_repair;
mod server;
mod shm_ingest;
mod store;
pub mod table;
mod validation;

pub use config::{RecordConfig, ReplayConfig};
pub use error::{ReplayError, Result};
pub use sampler::{BatchBuffers, sample_into};
pub use server::{ReplayReport, run};
pub use store::{IngestOutcome, Origin, Progress, ReplayStore};
pub use stride_proto::sample_plan::{PlanError, SampleLimits, SamplePlan, SampleSpec};
