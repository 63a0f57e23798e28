//! What the learner reports to Prometheus: counters the training loop and the
//! batch feed update as they go, rendered at each scrape (`GET /metrics`,
//! served by `stride_service::ops_ports`).
//!
//! | metric | type | labels |
//! |---|---|---|
//! | `stride_learner_updates_total` | counter | |
//! | `stride_learner_policy_version` | gauge | |
//! | `stride_learner_updates_per_second` | gauge | (over the run so far) |
//! | `stride_learner_batch_wait_seconds_total` | counter | |
//! | `stride_learner_batch_rows_total` | counter | `shard`, `replay` |
//! | `stride_learner_shard_up` | gauge | `shard`, `replay` |
//! | `stride_learner_shard_losses_total` | counter | `shard`, `replay` (outages) |
//! | `stride_learner_hold_seconds_total` | counter | (held for evaluators) |
//! | `stride_learner_hold_timeouts_total` | counter | |
//! | `stride_learner_refused_played_reports_total` | counter | (`ReportPlayed` of an unpublished version) |
//!
//! # Layout
//! - [`LearnerStats`] — the shared counters.
//! - [`render`] — their OpenMetrics text, with the policy hub's refused reports.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;

/// Counters of one replay shard as the learner sees it.
#[derive(Debug)]
struct ShardStats {
    address: String,
    rows: AtomicU64,
    up: AtomicBool,
    losses: AtomicU64,
}

/// The learner's counters, shared by the training loop, the feed and `/metrics`.
#[derive(Debug)]
pub struct LearnerStats {
    updates: AtomicU64,
    policy_version: AtomicU64,
    /// f64 bits.
    updates_per_second: AtomicU64,
    batch_wait_nanos: AtomicU64,
    hold_nanos: AtomicU64,
    hold_timeouts: AtomicU64,
    shards: Vec<ShardStats>,
}

impl LearnerStats {
    /// Counters for the replay shards at `addresses` (the learner's `replay` list).
    pub fn new(addresses: &[String]) -> Self {
        Self {
            updates: AtomicU64::new(0),
            policy_version: AtomicU64::new(0),
            updates_per_second: AtomicU64::new(0f64.to_bits()),
            batch_wait_nanos: AtomicU64::new(0),
            hold_nanos: AtomicU64::new(0),
            hold_timeouts: AtomicU64::new(0),
            shards: addresses
                .iter()
                .map(|a| ShardStats {
                    address: a.clone(),
                    rows: AtomicU64::new(0),
                    up: AtomicBool::new(true),
                    losses: AtomicU64::new(0),
                })
                .collect(),
        }
    }

    /// After an update: the step reached and the rate so far.
    pub fn updated(&self, step: u64, updates_per_second: f64) {
        self.updates.store(step, Ordering::Relaxed);
        self.updates_per_second.store(updates_per_second.to_bits(), Ordering::Relaxed);
    }

    /// A version was published.
    pub fn published(&self, version: u64) {
        self.policy_version.store(version, Ordering::Relaxed);
    }

    /// The update thread waited this long for a batch.
    pub fn waited(&self, wait: std::time::Duration) {
        self.batch_wait_nanos.fetch_add(u64::try_from(wait.as_nanos()).unwrap_or(u64::MAX), Ordering::Relaxed);
    }

    /// Training held this long for evaluators; `timed_out` if it gave up.
    pub fn held(&self, hold: std::time::Duration, timed_out: bool) {
        self.hold_nanos.fetch_add(u64::try_from(hold.as_nanos()).unwrap_or(u64::MAX), Ordering::Relaxed);
        self.hold_timeouts.fetch_add(u64::from(timed_out), Ordering::Relaxed);
    }

    /// `rows` batch rows arrived from `shard`.
    pub fn count_rows(&self, shard: usize, rows: u64) {
        if let Some(s) = self.shards.get(shard) {
            s.rows.fetch_add(rows, Ordering::Relaxed);
        }
    }

    /// `shard`'s stream broke.
    pub fn shard_down(&self, shard: usize) {
        // Once per outage, however many of the shard's streams notice it.
        if let Some(s) = self.shards.get(shard)
            && s.up.swap(false, Ordering::Relaxed)
        {
            s.losses.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Outages of `shard` counted so far.
    pub fn shard_losses(&self, shard: usize) -> u64 {
        self.shards.get(shard).map_or(0, |s| s.losses.load(Ordering::Relaxed))
    }

    /// `shard`'s stream is open again.
    pub fn shard_up(&self, shard: usize) {
        if let Some(s) = self.shards.get(shard) {
            s.up.store(true, Ordering::Relaxed);
        }
    }

    /// The latest published version.
    pub fn policy_version(&self) -> u64 {
        self.policy_version.load(Ordering::Relaxed)
    }

    /// Batch rows received per shard so far, in `replay` order.
    pub fn rows_by_shard(&self) -> Vec<u64> {
        self.shards.iter().map(|s| s.rows.load(Ordering::Relaxed)).collect()
    }
}

type Labels = Vec<(&'static str, String)>;

/// The OpenMetrics text of `stats` and of `hub`'s refused reports.
pub fn render(stats: &LearnerStats, hub: &crate::policy_service::PolicyHub) -> String {
    let mut registry = Registry::with_prefix("stride_learner");
    let updates: Counter = Counter::default();
    updates.inc_by(stats.updates.load(Ordering::Relaxed));
    registry.register("updates", "CQL updates done", updates);
    let version: Gauge = Gauge::default();
    version.set(i64::try_from(stats.policy_version.load(Ordering::Relaxed)).unwrap_or(i64::MAX));
    registry.register("policy_version", "The latest published policy version", version);
    let rate: Gauge<f64, AtomicU64> = Gauge::default();
    rate.set(f64::from_bits(stats.updates_per_second.load(Ordering::Relaxed)));
    registry.register("updates_per_second", "Updates per second since training started", rate);
    let wait: Counter<f64, AtomicU64> = Counter::default();
    wait.inc_by(stats.batch_wait_nanos.load(Ordering::Relaxed) as f64 * 1e-9);
    registry.register("batch_wait_seconds", "Time the update thread waited for batches", wait);
    let hold: Counter<f64, AtomicU64> = Counter::default();
    hold.inc_by(stats.hold_nanos.load(Ordering::Relaxed) as f64 * 1e-9);
    registry.register("hold_seconds", "Time training held at publications for evaluators", hold);
    let hold_timeouts: Counter = Counter::default();
    hold_timeouts.inc_by(stats.hold_timeouts.load(Ordering::Relaxed));
    registry.register("hold_timeouts", "Holds that ended at the timeout without every report", hold_timeouts);
    let refused: Counter = Counter::default();
    refused.inc_by(hub.refused_reports());
    registry.register("refused_played_reports", "ReportPlayed calls refused: the version was not published", refused);
    let rows = Family::<Labels, Counter>::default();
    let up = Family::<Labels, Gauge>::default();
    let losses = Family::<Labels, Counter>::default();
    for (i, s) in stats.shards.iter().enumerate() {
        let labels = vec![("shard", i.to_string()), ("replay", s.address.clone())];
        rows.get_or_create(&labels).inc_by(s.rows.load(Ordering::Relaxed));
        up.get_or_create(&labels).set(i64::from(s.up.load(Ordering::Relaxed)));
        losses.get_or_create(&labels).inc_by(s.losses.load(Ordering::Relaxed));
    }
    registry.register("batch_rows", "Batch rows received, per replay shard", rows);
    registry.register("shard_up", "1 while the shard's sample stream is open", up);
    registry.register("shard_losses", "Times a shard's sample stream broke", losses);
    let mut out = String::new();
    // Writing into a String cannot fail.
    let _ = encode(&mut out, &registry);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_text_carries_every_counter_with_its_shard() {
        let stats = LearnerStats::new(&["http://a:1".into(), "http://b:1".into()]);
        stats.updated(40, 12.5);
        stats.published(3);
        stats.count_rows(1, 128);
        stats.shard_down(0);
        stats.waited(std::time::Duration::from_millis(1500));
        stats.held(std::time::Duration::from_millis(250), true);
        let hub = crate::policy_service::PolicyHub::default();
        assert!(hub.report_played(7, 0).is_err(), "nothing published yet");
        let text = render(&stats, &hub);
        for line in [
            "stride_learner_updates_total 40",
            "stride_learner_policy_version 3",
            "stride_learner_updates_per_second 12.5",
            "stride_learner_batch_wait_seconds_total 1.5",
            "stride_learner_hold_seconds_total 0.25",
            "stride_learner_hold_timeouts_total 1",
            "stride_learner_refused_played_reports_total 1",
            "stride_learner_batch_rows_total{shard=\"1\",replay=\"http://b:1\"} 128",
            "stride_learner_shard_up{shard=\"0\",replay=\"http://a:1\"} 0",
            "stride_learner_shard_losses_total{shard=\"0\",replay=\"http://a:1\"} 1",
        ] {
            assert!(text.lines().any(|l| l == line), "missing `{line}` in\n{text}");
        }
    }
}
