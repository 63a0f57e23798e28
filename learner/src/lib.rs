//! The learner: CQL with adaptive N-step returns, trained from streamed replay
//! batches, publishing versioned policies and answering `Act`.
//!
//! The networks, their forward and backward passes and the policy's file format
//! are `stride_policy`'s; this crate owns what only training needs: the
//! optimiser, the CQL losses and their gradients, checkpoints and the service.
//!
//! # Layout
//! - [`adam`] — the Adam optimiser over a layer's buffers.
//! - [`cql`] — one CQL(H) update: losses, gradients, optimiser and target steps.
//! - [`second_core`] — the worker thread that runs half of an update's independent work.
//! - [`checkpoint`] — save and resume everything a learner needs.
//! - [`batch_decode`] — replay batches to learner columns (action scale, δt feature).
//! - [`config`] — [`LearnerConfig`].
//! - [`policy_service`] — versions to subscribers; `Act`.
//! - [`shards`] — batches from one replay or from every shard of a sharded one.
//! - [`metrics`] — [`metrics::LearnerStats`] and their Prometheus text.
//! - [`trainer`] — stream batches, update, publish.
//! - [`server`] — [`run`]: serve policies and train until shutdown.

pub mod adam;
pub mod batch_decode;
pub mod checkpoint;
pub mod config;
pub mod cql;
pub mod error;
pub mod metrics;
pub mod policy_service;
pub mod second_core;
pub mod server;
pub mod shards;
pub mod trainer;

pub use config::LearnerConfig;
pub use error::{LearnerError, Result};
pub use server::run;
