//! CQL with adaptive N-step returns: the numeric core of the learner.
//!
//! Everything is hand-fused f32 on row-major buffers over one GEMM kernel
//! (`matrixmultiply`, measured in `docs/BENCHMARKS.md`), with analytic
//! backward passes checked against finite differences in each module's tests.
//!
//! # Layout
//! - [`gemm`] — the one matrix-multiply entry point (transposes by strides).
//! - [`linear`] — a dense layer: forward, backward, parameter access.
//! - [`mlp`] — ReLU multi-layer perceptrons with activation caches.
//! - [`adam`] — the Adam optimiser over a layer's buffers.
//! - [`tanh_gaussian`] — the tanh-squashed Gaussian policy head.
//! - [`cql`] — one CQL(H) update: losses, gradients, optimiser and target steps.
//! - [`policy_weights`] — the policy as safetensors: export, import, act.
//! - [`checkpoint`] — save and resume everything a learner needs.
//! - [`batch_decode`] — replay batches to learner columns (action scale, δt feature).
//! - [`config`] — [`LearnerConfig`].
//! - [`policy_service`] — versions to subscribers; `Act`.
//! - [`trainer`] — stream batches, update, publish.
//! - [`server`] — [`run`]: serve policies and train until shutdown.

pub mod adam;
pub mod batch_decode;
pub mod checkpoint;
pub mod config;
pub mod cql;
pub mod error;
pub mod gemm;
pub mod linear;
pub mod mlp;
pub mod policy_service;
pub mod policy_weights;
pub mod server;
pub mod tanh_gaussian;
pub mod trainer;

pub use config::LearnerConfig;
pub use error::{LearnerError, Result};
pub use server::run;
