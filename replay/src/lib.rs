//! The δt-aware replay service.
//!
//! # Layout
//! - [`config`] — [`ReplayConfig`] and its validation.
//! - [`validation`] — self-contained chunk checks.
//! - [`table`] — one (env, δt) table of whole episodes.
//! - [`store`] — all tables, sequence tracking, the single ingest path.
//! - [`horizon`] — n = N / δt, Bernoulli rounding, γ_δt.
//! - [`sample_spec`] — request validation and table selection.
//! - [`sampler`] — n-step windows built at request time.

pub mod config;
pub mod error;
pub mod horizon;
pub mod sample_spec;
pub mod sampler;
pub mod store;
pub mod table;
pub mod validation;

pub use config::ReplayConfig;
pub use error::{ReplayError, Result};
pub use sample_spec::{SampleLimits, SamplePlan, SampleSpec};
pub use sampler::{BatchBuffers, sample_into};
pub use store::{IngestOutcome, Origin, ReplayStore};
