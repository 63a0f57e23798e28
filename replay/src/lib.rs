//! The δt-aware replay service.
//!
//! Chunks arrive over iceoryx2 ([`shm_ingest`]), gRPC `Insert` ([`grpc`]) or
//! from MCAP files ([`dataset`]); all take the one path in [`core`]: validate
//! ([`validation`]), store per (env, δt) table ([`store`], [`table`]), record
//! ([`recorder`]). Batches are built at request time ([`sample_spec`],
//! [`horizon`], [`sampler`]), so any n and γ can be served from the same data.
//!
//! # Layout
//! - [`config`] — [`ReplayConfig`] and its validation.
//! - [`validation`] — self-contained chunk checks.
//! - [`ingest_limits`] — bounds on chunks and on the state they may create.
//! - [`table`] — one (env, δt) table of whole episodes.
//! - [`store`] — all tables, sequence tracking, the single ingest path.
//! - [`horizon`] — n = N / δt, Bernoulli rounding, γ_δt.
//! - [`sample_spec`] — request validation and table selection.
//! - [`sampler`] — n-step windows built at request time.
//! - [`rate_limiter`] — min size and samples-per-insert.
//! - [`recorder`] / [`dataset`] — MCAP out and in.
//! - [`core`] — shared state; [`shm_ingest`] and [`grpc`] — the front ends.
//! - [`server`] — [`run`]: config to shutdown.

pub mod config;
pub mod core;
pub mod dataset;
pub mod error;
pub mod grpc;
pub mod horizon;
pub mod ingest_limits;
pub mod rate_limiter;
pub mod recorder;
pub mod sample_spec;
pub mod sampler;
pub mod server;
pub mod shm_ingest;
pub mod store;
pub mod table;
pub mod validation;

pub use config::ReplayConfig;
pub use error::{ReplayError, Result};
pub use sample_spec::{SampleLimits, SamplePlan, SampleSpec};
pub use sampler::{BatchBuffers, sample_into};
pub use server::{ReplayReport, run};
pub use store::{IngestOutcome, Origin, ReplayStore};
