//! The state every replay front end shares: store, rate limiter, recorder.
//!
//! [`ReplayCore::offer`] is the one ingest path behind iceoryx2, gRPC `Insert`
//! and MCAP loading: validate and store under the write lock, then record the
//! accepted chunk, then tell waiting samplers. Rejections are counted by the
//! store and logged here, rate limited per reason so a misbehaving actor cannot
//! flood the log.
//!
//! Each offer also returns the recorder ticket after which the chunk may be
//! confirmed to its sender ([`Offered::ticket`]): its own for a stored chunk,
//! the last one issued for a duplicate or a rejected chunk (nothing of it will
//! be written, and anything it duplicates was queued earlier). Without a
//! recorder nothing is written and every ticket is 0, durable at once.
//!
//! # Layout
//! - [`ReplayCore`] — shared state and the ingest path.
//! - `RejectLog` — per-reason log rate limiting.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::time::{Duration, Instant};

use parking_lot::{Mutex, RwLock};
use stride_proto::ChunkView;
use tracing::{debug, warn};

use crate::rate_limiter::RateLimiter;
use crate::recorder::{DurableMark, Recorder};
use crate::store::{IngestOutcome, Origin, ReplayStore};
use crate::validation::Rejection;
use stride_proto::sample_plan::SampleLimits;

/// Minimum time between two log lines for the same rejection reason.
const REJECT_LOG_INTERVAL: Duration = Duration::from_secs(1);

/// Shared replay state.
#[derive(Debug)]
pub struct ReplayCore {
    /// Tables and counters.
    pub store: RwLock<ReplayStore>,
    /// Sample/insert balance and the data-arrived signal.
    pub limiter: RateLimiter,
    /// Request bounds.
    pub limits: SampleLimits,
    /// Rows served so far.
    pub samples_served: AtomicU64,
    /// Earlier runs whose recording was resumed at start.
    pub replay_restarts: AtomicU64,
    /// Chunks read back from those recordings.
    pub resumed_chunks: AtomicU64,
    /// Set when the service is stopping.
    pub shutdown: AtomicBool,
    recorder: Mutex<Option<Recorder>>,
    mark: Mutex<Option<std::sync::Arc<DurableMark>>>,
    reject_log: Mutex<HashMap<String, (Instant, u64)>>,
}

/// What became of one offered chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct Offered {
    /// Stored, duplicate or rejected.
    pub outcome: IngestOutcome,
    /// Confirm the chunk to its sender once this ticket is durable
    /// ([`ReplayCore::durable_through`]).
    pub ticket: u64,
}

impl ReplayCore {
    /// A core over an empty store.
    pub fn new(store: ReplayStore, limiter: RateLimiter, limits: SampleLimits) -> Self {
        Self {
            store: RwLock::new(store),
            limiter,
            limits,
            samples_served: AtomicU64::new(0),
            replay_restarts: AtomicU64::new(0),
            resumed_chunks: AtomicU64::new(0),
            shutdown: AtomicBool::new(false),
            recorder: Mutex::new(None),
            mark: Mutex::new(None),
            reject_log: Mutex::new(HashMap::new()),
        }
    }

    /// Installs the MCAP recorder; chunks offered with `record = true` go to it.
    pub fn set_recorder(&self, recorder: Recorder) {
        *self.mark.lock() = Some(recorder.mark());
        *self.recorder.lock() = Some(recorder);
    }

    /// Every ticket up to this one is in a flushed segment (all of them
    /// without a recorder).
    pub fn durable_through(&self) -> u64 {
        self.mark.lock().as_ref().map_or(u64::MAX, |m| m.flushed())
    }

    /// Waits until `ticket` is durable; false after `timeout`.
    pub fn wait_durable(&self, ticket: u64, timeout: Duration) -> bool {
        let mark = self.mark.lock().clone();
        mark.is_none_or(|m| m.wait(ticket, timeout))
    }

    /// Removes the recorder (to finish it at shutdown).
    pub fn take_recorder(&self) -> Option<Recorder> {
        self.recorder.lock().take()
    }

    /// Validates, stores and (if `record`) records one chunk. Blocks while the
    /// rate limiter holds inserts back; returns `None` if shutdown interrupted that.
    pub fn offer(&self, origin: &Origin, chunk: &ChunkView<'_>, record: bool) -> Option<Offered> {
        if !self.limiter.wait_to_insert(&self.shutdown) {
            return None;
        }
        // One δt per table and topic, whatever float noise the actor's δt carries.
        let snapped;
        let chunk = if stride_proto::dt::quantise_dt(chunk.meta.dt).to_bits() == chunk.meta.dt.to_bits() {
            chunk
        } else {
            let mut meta = chunk.meta.clone();
            meta.dt = stride_proto::dt::quantise_dt(meta.dt);
            snapped = ChunkView { meta, ..chunk.clone() };
            &snapped
        };
        // The recorder lock is held across store and queue, so tickets follow
        // store order and a duplicate's ticket covers its original.
        let recorder = self.recorder.lock();
        let outcome = self.store.write().ingest(origin, chunk);
        let mut ticket = recorder.as_ref().map_or(0, |r| r.mark().last_issued());
        match &outcome {
            IngestOutcome::Stored { transitions, gap, .. } => {
                if let Some((first, last)) = gap
                    && let Some(since_last) = self.may_log("sequence:gap")
                {
                    warn!(
                        since_last,
                        actor_id = chunk.meta.actor_id,
                        first_missing = first,
                        last_missing = last,
                        "sequence gap: chunks of this actor are missing (counted in Info; the actor re-sends unconfirmed ones)"
                    );
                }
                if record && let Some(recorder) = recorder.as_ref() {
                    match recorder.record(chunk.to_proto()) {
                        Ok(t) => ticket = t,
                        // Never confirmed: the sender keeps it and sends it again.
                        Err(e) => {
                            warn!(error = %e, "chunk stored but not recorded");
                            ticket = u64::MAX;
                        }
                    }
                }
                self.limiter.inserted(*transitions);
            }
            IngestOutcome::Duplicate => {
                debug!(actor_id = chunk.meta.actor_id, seq = chunk.meta.sequence, "duplicate chunk dropped");
            }
            IngestOutcome::Rejected(rejection) => {
                self.log_rejection(chunk.meta.actor_id, chunk.meta.sequence, rejection)
            }
        }
        Some(Offered { outcome, ticket })
    }

    /// The `Info` snapshot: tables, actors and rejections from the store, and
    /// the counters kept here (what `Info` answers and `/metrics` renders).
    pub fn info(&self) -> stride_proto::pb::ReplayInfo {
        let mut info = self.store.read().info();
        info.samples_served = self.samples_served.load(std::sync::atomic::Ordering::Relaxed);
        info.replay_restarts = self.replay_restarts.load(std::sync::atomic::Ordering::Relaxed);
        info.resumed_chunks = self.resumed_chunks.load(std::sync::atomic::Ordering::Relaxed);
        info.limits = Some(self.limits.into());
        info
    }

    /// Counts an `Insert` refused for a missing or wrong token (reason
    /// `token:unauthenticated`; nothing of it was read).
    pub fn count_unauthenticated(&self) {
        self.store.write().count_reason("token:unauthenticated");
    }

    /// Counts and logs a chunk refused before it could be viewed (its layout).
    pub fn reject_unviewable(
        &self,
        origin: &Origin,
        actor_id: u32,
        incarnation: u64,
        sequence: u64,
        rejection: &Rejection,
    ) {
        self.store.write().count_rejection(origin, actor_id, incarnation, sequence, rejection);
        self.log_rejection(actor_id, sequence, rejection);
    }

    /// Counts an event of kind `key`; `Some(events since the last line)` when
    /// a log line for it is due (at most one per [`REJECT_LOG_INTERVAL`]).
    fn may_log(&self, key: &str) -> Option<u64> {
        let mut log = self.reject_log.lock();
        let now = Instant::now();
        let entry = log.entry(key.to_owned()).or_insert((now - REJECT_LOG_INTERVAL, 0));
        entry.1 += 1;
        if now.duration_since(entry.0) < REJECT_LOG_INTERVAL {
            return None;
        }
        let since_last = entry.1;
        *entry = (now, 0);
        Some(since_last)
    }

    fn log_rejection(&self, actor_id: u32, seq: u64, rejection: &Rejection) {
        let reason = rejection.reason();
        if let Some(since_last) = self.may_log(&reason) {
            warn!(actor_id, seq, field = rejection.field, reason = %reason, since_last, detail = %rejection.detail, "chunk rejected");
        }
    }
}
