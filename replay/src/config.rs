//! Replay configuration: a serde struct with defaults, unknown fields refused,
//! and a validate step that reports every problem at once.
//!
//! # Layout
//! - [`ReplayConfig`] — the whole service.
//! - [`RecordConfig`] — MCAP recording of accepted chunks.
//! - [`RateLimitConfig`] — optional samples-per-insert limiter for online runs.
//! - [`IngestLimits`] (in [`crate::ingest_limits`]) — the `[limits]` table.

use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::ingest_limits::IngestLimits;

/// Everything the replay service needs to start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// gRPC listen address; port 0 picks a free port.
    pub listen: String,
    /// Prefix of the iceoryx2 service names actors publish to.
    pub service_prefix: String,
    /// Take chunks from iceoryx2 (off for a pure offline dataset server).
    pub ingest_shm: bool,
    /// Transitions kept per (env, δt) table; the oldest whole episodes are evicted first.
    pub capacity_per_table: u64,
    /// Transitions a table needs before it is sampled.
    pub min_size: u64,
    /// Largest batch a request may ask for.
    pub max_batch_size: u32,
    /// Largest n-step window a request may need (n = N / δt beyond this is refused).
    pub max_n: u32,
    /// Batches kept in flight per `SampleStream` when the request does not say.
    pub default_prefetch: u32,
    /// MCAP datasets (glob patterns) loaded before serving.
    pub load: Vec<String>,
    /// Skip (with a warning) a `load` file that is not a stride recording
    /// instead of refusing to start.
    pub skip_bad_files: bool,
    /// MCAP recording; absent means accepted chunks are not recorded.
    pub record: Option<RecordConfig>,
    /// Samples-per-insert limiter; absent means sampling and inserting never block
    /// each other (offline datasets).
    pub rate_limit: Option<RateLimitConfig>,
    /// How long the iceoryx2 ingest sleeps when no "chunks ready" event arrives.
    pub ingest_wake_ms: u64,
    /// Bounds on chunks and on the tables, actors and episodes they create.
    pub limits: IngestLimits,
    /// A file holding the bearer token that `Sample`, `SampleStream` and
    /// `Info` require (the write token is accepted too), for learners and
    /// readers that must not write. Health and reflection stay open.
    pub read_token_file: Option<PathBuf>,
    /// Token (`Insert`; without `read_token_file` the reads too), TLS and the
    /// metrics and health ports: the keys every stride service takes.
    #[serde(flatten)]
    pub serving: stride_service::ServingConfig,
}

/// Rolling MCAP segments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Directory for segment files (created if missing).
    pub dir: PathBuf,
    /// A new segment starts once the current one holds this many bytes.
    pub segment_bytes: u64,
    /// Chunk compression inside MCAP: "zstd", "lz4" or "none".
    pub compression: String,
    /// While chunks keep arriving, the open MCAP chunk is closed and flushed
    /// to the OS at least this often (it is flushed at once whenever the
    /// queue runs empty); receipts wait for that flush.
    pub flush_ms: u64,
    /// Also `fsync` the segment at every flush, so acknowledged chunks
    /// survive a machine crash, not only a replay crash.
    pub fsync: bool,
    /// At start, read back every segment already in `dir` as live data (the
    /// tables and every actor's sequence state come back, so re-sent chunks
    /// are recognised as duplicates), then record on into new segments. For
    /// restarting a replay after a crash; off, an existing `dir` is only
    /// added to.
    pub resume: bool,
}

/// Reverb-style `SampleToInsertRatio`: keeps sampled rows per inserted
/// transition near `samples_per_insert`, blocking the faster side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RateLimitConfig {
    /// Target sampled rows per inserted transition.
    pub samples_per_insert: f64,
    /// Allowed deviation, in sampled rows, before a side blocks.
    pub error_buffer: f64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:50051".into(),
            service_prefix: "stride/default".into(),
            ingest_shm: true,
            capacity_per_table: 2_000_000,
            min_size: 256,
            max_batch_size: 65_536,
            max_n: 256,
            default_prefetch: 4,
            load: Vec::new(),
            skip_bad_files: false,
            record: None,
            rate_limit: None,
            ingest_wake_ms: 20,
            limits: IngestLimits::default(),
            read_token_file: None,
            serving: stride_service::ServingConfig::default(),
        }
    }
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("data"),
            segment_bytes: 256 << 20,
            compression: "zstd".into(),
            flush_ms: 20,
            fsync: false,
            resume: false,
        }
    }
}

impl Default for RateLimitConfig {
    fn default() -> Self {
        Self { samples_per_insert: 8.0, error_buffer: 4096.0 }
    }
}

impl ReplayConfig {
    /// Every problem with this config, each naming its field.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut problems = Vec::new();
        if self.listen.parse::<std::net::SocketAddr>().is_err() {
            problems.push(format!("listen: `{}` is not an ip:port address", self.listen));
        }
        problems.extend(self.serving.problems());
        if self.service_prefix.is_empty() {
            problems.push("service_prefix: must not be empty".into());
        }
        if self.capacity_per_table == 0 {
            problems.push("capacity_per_table: must be > 0".into());
        }
        if self.max_batch_size == 0 {
            problems.push("max_batch_size: must be > 0".into());
        }
        if self.max_n == 0 {
            problems.push("max_n: must be > 0".into());
        }
        if self.default_prefetch == 0 {
            problems.push("default_prefetch: must be > 0".into());
        }
        problems.extend(self.limits.problems());
        if let Some(record) = &self.record {
            if record.segment_bytes < 4096 {
                problems.push("record.segment_bytes: must be at least 4096".into());
            }
            if !matches!(record.compression.as_str(), "zstd" | "lz4" | "none") {
                problems.push(format!("record.compression: `{}` is not zstd, lz4 or none", record.compression));
            }
        }
        if let Some(limit) = &self.rate_limit {
            if !(limit.samples_per_insert.is_finite() && limit.samples_per_insert > 0.0) {
                problems.push("rate_limit.samples_per_insert: must be finite and > 0".into());
            }
            if !(limit.error_buffer.is_finite() && limit.error_buffer >= f64::from(self.max_batch_size.min(1 << 20))) {
                problems.push(format!(
                    "rate_limit.error_buffer: must be finite and at least max_batch_size ({}), or a full batch could never be sampled",
                    self.max_batch_size
                ));
            }
        }
        if problems.is_empty() { Ok(()) } else { Err(problems) }
    }

    /// [`Self::ingest_wake_ms`] as a duration.
    pub fn ingest_wake(&self) -> Duration {
        Duration::from_millis(self.ingest_wake_ms.max(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_unknown_fields_refused() {
        ReplayConfig::default().validate().expect("defaults valid");
        let parsed: ReplayConfig = toml::from_str("min_size = 10\n[record]\ndir = \"x\"\n").expect("parses");
        assert_eq!(parsed.min_size, 10);
        assert_eq!(parsed.record.as_ref().map(|r| r.compression.as_str()), Some("zstd"));
        assert!(toml::from_str::<ReplayConfig>("min_sise = 10").is_err());
    }

    #[test]
    fn validate_reports_every_problem() {
        let config = ReplayConfig {
            listen: "nowhere".into(),
            max_batch_size: 0,
            max_n: 0,
            rate_limit: Some(RateLimitConfig { samples_per_insert: -1.0, error_buffer: 1.0 }),
            ..ReplayConfig::default()
        };
        let problems = config.validate().unwrap_err();
        assert_eq!(problems.len(), 4, "{problems:?}");
        assert!(problems.iter().any(|p| p.starts_with("listen")));
    }
}
