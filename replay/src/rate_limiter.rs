//! Reverb-style `SampleToInsertRatio` for online runs, and the "data arrived"
//! signal that sample requests wait on.
//!
//! With `spi` sampled rows per inserted transition, `diff = inserted·spi −
//! sampled` must stay within `[min_size·spi − error_buffer, min_size·spi +
//! error_buffer]`: a sampler that runs ahead waits for inserts, an inserter that
//! runs ahead blocks (and, through iceoryx2 back-pressure, slows the actors).
//! Without a configured ratio neither side ever waits on the other.
//!
//! # Layout
//! - [`RateLimiter`] — counters, the insert-side condvar and the sample-side notify.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use parking_lot::{Condvar, Mutex};
use tokio::sync::Notify;

use crate::config::RateLimitConfig;

#[derive(Debug, Default)]
struct Counts {
    inserted: f64,
    sampled: f64,
}

/// Shared between the ingest path and the sample handlers.
#[derive(Debug)]
pub struct RateLimiter {
    ratio: Option<RateLimitConfig>,
    min_size: f64,
    counts: Mutex<Counts>,
    insert_ready: Condvar,
    data_arrived: Notify,
}

impl RateLimiter {
    /// A limiter; `ratio: None` never blocks.
    pub fn new(ratio: Option<RateLimitConfig>, min_size: u64) -> Self {
        Self {
            ratio,
            min_size: min_size as f64,
            counts: Mutex::new(Counts::default()),
            insert_ready: Condvar::new(),
            data_arrived: Notify::new(),
        }
    }

    fn may_insert(&self, c: &Counts) -> bool {
        match &self.ratio {
            None => true,
            Some(r) => {
                c.inserted * r.samples_per_insert - c.sampled <= self.min_size * r.samples_per_insert + r.error_buffer
            }
        }
    }

    /// Blocks the ingest thread while inserting would run ahead of sampling.
    /// Returns false if `shutdown` was set while waiting.
    pub fn wait_to_insert(&self, shutdown: &AtomicBool) -> bool {
        if self.ratio.is_none() {
            return true;
        }
        let mut counts = self.counts.lock();
        while !self.may_insert(&counts) {
            if shutdown.load(Ordering::Relaxed) {
                return false;
            }
            self.insert_ready.wait_for(&mut counts, Duration::from_millis(50));
        }
        true
    }

    /// Records inserted transitions and wakes waiting samplers.
    pub fn inserted(&self, transitions: u64) {
        if self.ratio.is_some() {
            self.counts.lock().inserted += transitions as f64;
        }
        self.data_arrived.notify_waiters();
    }

    /// Takes `rows` from the sampling budget if the ratio allows it now.
    pub fn try_sample(&self, rows: usize) -> bool {
        if self.ratio.is_none() {
            return true;
        }
        let mut counts = self.counts.lock();
        let allowed = match &self.ratio {
            None => true,
            Some(r) => {
                counts.inserted >= self.min_size
                    && counts.inserted * r.samples_per_insert - counts.sampled - rows as f64
                        >= self.min_size * r.samples_per_insert - r.error_buffer
            }
        };
        if allowed {
            counts.sampled += rows as f64;
            drop(counts);
            self.insert_ready.notify_all();
        }
        allowed
    }

    /// Resolves at the next insert. Create it *before* checking a condition, so
    /// an insert between the check and the await is not missed.
    pub fn data_arrived(&self) -> tokio::sync::futures::Notified<'_> {
        self.data_arrived.notified()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratio_bounds_both_sides() {
        let limiter = RateLimiter::new(Some(RateLimitConfig { samples_per_insert: 2.0, error_buffer: 100.0 }), 50);
        let stop = AtomicBool::new(false);
        assert!(!limiter.try_sample(10), "below min size");
        limiter.inserted(50);
        assert!(limiter.try_sample(100), "error buffer allows 100 rows at min size");
        assert!(!limiter.try_sample(1));
        limiter.inserted(10);
        assert!(limiter.try_sample(20), "10 inserts buy 20 rows");
        assert!(!limiter.try_sample(1));
        // diff = 60·2 − 120 = 0 ≤ 200: inserting is allowed until diff passes 200.
        assert!(limiter.wait_to_insert(&stop));
        limiter.inserted(101);
        stop.store(true, Ordering::Relaxed);
        assert!(!limiter.wait_to_insert(&stop), "blocked inserter gives up on shutdown");
    }

    #[test]
    fn no_ratio_never_blocks() {
        let limiter = RateLimiter::new(None, 1_000);
        assert!(limiter.try_sample(1_000_000));
        assert!(limiter.wait_to_insert(&AtomicBool::new(false)));
    }
}
