//! stride's file records: every JSON record that one process writes and
//! another reads, as the one type that owns it.
//!
//! Kept apart from the wire contracts (`stride-proto`: protobuf, the iceoryx2
//! chunk layout) and the service runtime (`stride-service`: TLS, tokens,
//! serving), so a reader of results — `stride-analysis` — builds with serde
//! alone. `stride-proto` re-exports these modules under the same names.
//!
//! # Layout
//! - [`dt`] — [`dt::Dt`], δt as a value: one resolution, equality and display.
//! - [`metric_lines`] — the JSONL metric records every process writes and the
//!   analysis reads.
//! - [`experiment_records`] — `unit.json` and `reference.json`, written by deploy, read by analysis.
//! - [`episode_record`] — what made an episode and how to make it again (JSON on
//!   its first chunk): the provenance every recording carries.

pub mod dt;
pub mod episode_record;
pub mod experiment_records;
pub mod metric_lines;
