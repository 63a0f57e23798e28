//! The `stride` command line: runs the whole actor → replay → learner loop and
//! the paper's experiments from one config, starts each service on its own,
//! pulls batches, inspects datasets, redraws figures, runs the benchmarks.
//!
//! The binary (`main.rs`) needs [`cli`], [`logging`] and [`commands::dispatch`];
//! the tests read [`run_config`], [`experiment`], [`run_result`],
//! [`dataset_report`] and [`config_reference`]. Everything else is `pub(crate)`.
//!
//! # Layout
//! - [`cli`] — clap definitions; every option documented for `--help`.
//! - [`logging`] — tracing set-up (text or JSON).
//! - `shutdown` — SIGINT/SIGTERM as a flag and as a future.
//! - [`run_config`] — the TOML of a multi-process run, with the embedded default.
//! - `supervisor` — child processes of a run, killed when dropped.
//! - `launch` — starting services and actors, waiting for them, a learner
//!   with its evaluators (shared by `run` and `experiment`).
//! - `companion_ids` — ids and seeds of evaluators, random baselines, online actors.
//! - `run_loop` — the whole loop of `stride run`: collect, train with
//!   evaluators, compare, stop.
//! - `summary` — per-δt tables printed by `run`, `sample` and `inspect`.
//! - [`run_result`] — `result.json`: what a run with a learner measured.
//! - `q_grid` — Q over the pendulum's state space from a checkpoint.
//! - [`dataset_report`] — a dataset loaded through the replay's ingest, summarised.
//! - `output` — a command's output on stdout.
//! - `overrides` — `--set key=value` onto any config field.
//! - [`config_reference`] — docs/CONFIG.md, generated from the config types.
//! - [`experiment`] — `stride experiment`: dataset, grid of learners, scheduler.
//! - [`commands`] — one module per subcommand.

pub mod cli;
pub mod commands;
pub(crate) mod companion_ids;
pub mod config_reference;
pub mod dataset_report;
pub mod experiment;
pub(crate) mod launch;
pub mod logging;
pub(crate) mod output;
pub(crate) mod overrides;
pub(crate) mod q_grid;
pub mod run_config;
pub(crate) mod run_loop;
pub mod run_result;
pub(crate) mod shutdown;
pub(crate) mod summary;
pub(crate) mod supervisor;
