//! Publishes chunks to a replay on another host over gRPC `Insert`, with the
//! same guarantee as the iceoryx2 path: nothing the replay has not made
//! durable is forgotten.
//!
//! Chunks are kept until an `Insert` reply covers them (the replay answers
//! only once every chunk of the call is durable). They go out in calls of up
//! to [`BATCH_CHUNKS`] chunks, at an episode end, or after [`BATCH_WAIT`];
//! a failed call (replay down, restarting, or not durable in time) is retried
//! with the whole unconfirmed backlog after a back-off of 100 ms doubling to
//! 2 s, reconnecting each time; a restarted replay (`--resume`) drops the
//! chunks it already holds as duplicates. While [`MAX_UNCONFIRMED`] chunks
//! wait, publishing blocks (back-pressure), and fails after the confirm
//! timeout naming how many chunks are unconfirmed.
//!
//! # Layout
//! - [`InsertPublisher`] — the backlog, the calls and the retries.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use stride_proto::ChunkView;
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};
use stride_proto::tonic::transport::{Channel, Endpoint};
use tracing::{debug, warn};

use crate::chunk_publisher::MAX_UNCONFIRMED;
use crate::error::{ActorError, Result};

/// Most chunks in one `Insert` call.
pub const BATCH_CHUNKS: usize = 64;
/// A partial batch is sent after this long.
pub const BATCH_WAIT: Duration = Duration::from_millis(50);
/// First and largest pause between two failed calls.
const BACKOFF_START: Duration = Duration::from_millis(100);
const BACKOFF_MAX: Duration = Duration::from_secs(2);
/// Bound on one `Insert` call (the replay itself waits up to 10 s for durability).
const CALL_TIMEOUT: Duration = Duration::from_secs(15);

/// Counters of an [`InsertPublisher`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InsertStats {
    /// Chunks handed to the publisher.
    pub chunks: u64,
    /// `Insert` calls that succeeded.
    pub calls: u64,
    /// Calls that failed and were retried.
    pub failed_calls: u64,
    /// Chunks not confirmed (when the stats were taken).
    pub unconfirmed: u64,
}

/// An actor's connection to a remote replay.
#[derive(Debug)]
pub struct InsertPublisher {
    addr: String,
    endpoint: Endpoint,
    runtime: tokio::runtime::Runtime,
    client: Option<ReplayServiceClient<Channel>>,
    backlog: Vec<pb::Chunk>,
    oldest: Option<Instant>,
    backoff: Duration,
    next_try: Instant,
    abort: Arc<AtomicBool>,
    confirm_timeout: Duration,
    stats: InsertStats,
    token: Option<stride_proto::auth::BearerToken>,
}

impl InsertPublisher {
    /// A publisher to the replay at `addr` (`http://host:port`); connects lazily.
    pub fn new(
        addr: &str,
        confirm_timeout: Duration,
        token: Option<stride_proto::auth::BearerToken>,
        tls_ca: Option<&std::path::Path>,
    ) -> Result<Self> {
        let endpoint = stride_proto::auth::client_endpoint(addr, tls_ca)
            .map_err(|e| ActorError::InvalidConfig { problems: vec![format!("replay: {e}")] })?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| ActorError::transport("start the gRPC runtime", e))?;
        Ok(Self {
            addr: addr.to_owned(),
            endpoint,
            runtime,
            client: None,
            backlog: Vec::new(),
            oldest: None,
            backoff: BACKOFF_START,
            next_try: Instant::now(),
            abort: Arc::new(AtomicBool::new(false)),
            confirm_timeout,
            stats: InsertStats::default(),
            token,
        })
    }

    /// Set to stop waiting: a blocked publish returns [`ActorError::Interrupted`].
    pub fn abort_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.abort)
    }

    /// Counters so far.
    pub fn stats(&self) -> InsertStats {
        InsertStats { unconfirmed: self.backlog.len() as u64, ..self.stats }
    }

    /// Keeps `chunk` and sends the backlog when a batch is due.
    pub fn publish(&mut self, chunk: &ChunkView<'_>) -> Result<()> {
        let start = Instant::now();
        while self.backlog.len() >= MAX_UNCONFIRMED {
            self.try_send()?;
            self.check_wait(start)?;
        }
        self.oldest.get_or_insert_with(Instant::now);
        self.backlog.push(chunk.to_proto());
        self.stats.chunks += 1;
        let due = self.backlog.len() >= BATCH_CHUNKS
            || chunk.meta.flags.ends_episode()
            || self.oldest.is_some_and(|t| t.elapsed() >= BATCH_WAIT);
        if due {
            self.try_send()?;
        }
        Ok(())
    }

    /// Sends until every kept chunk is confirmed; `Ok(false)` if `timeout`
    /// passes or `shutdown` is set first.
    pub fn flush(&mut self, timeout: Duration, shutdown: &AtomicBool) -> Result<bool> {
        let start = Instant::now();
        while !self.backlog.is_empty() {
            match self.try_send() {
                Err(ActorError::Interrupted) => return Ok(false),
                other => other?,
            }
            if self.backlog.is_empty() {
                break;
            }
            if shutdown.load(Ordering::Relaxed) || start.elapsed() >= timeout {
                warn!(replay = %self.addr, unconfirmed_chunks = self.backlog.len(), "replay did not confirm the last chunks");
                return Ok(false);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(true)
    }

    fn check_wait(&self, start: Instant) -> Result<()> {
        if self.abort.load(Ordering::Relaxed) {
            return Err(ActorError::Interrupted);
        }
        if start.elapsed() >= self.confirm_timeout {
            return Err(ActorError::Unconfirmed { chunks: self.backlog.len(), waited: start.elapsed() });
        }
        std::thread::sleep(Duration::from_millis(10));
        Ok(())
    }

    /// One `Insert` of the whole backlog, unless a back-off is running.
    fn try_send(&mut self) -> Result<()> {
        if self.backlog.is_empty() || Instant::now() < self.next_try {
            return Ok(());
        }
        if self.abort.load(Ordering::Relaxed) {
            return Err(ActorError::Interrupted);
        }
        let chunks = self.backlog.clone();
        let sent = chunks.len();
        let endpoint = self.endpoint.clone();
        let mut client = self.client.take();
        let mut request = stride_proto::tonic::Request::new(tokio_stream::iter(chunks));
        if let Some(token) = &self.token {
            token.attach(&mut request);
        }
        let outcome = self.runtime.block_on(async {
            if client.is_none() {
                let channel = endpoint
                    .connect_timeout(Duration::from_secs(2))
                    .connect()
                    .await
                    .map_err(|e| format!("connect: {e}"))?;
                client = Some(ReplayServiceClient::new(channel).max_encoding_message_size(64 << 20));
            }
            let c = client.as_mut().expect("connected above");
            match tokio::time::timeout(CALL_TIMEOUT, c.insert(request)).await {
                Ok(Ok(reply)) => Ok(reply.into_inner()),
                Ok(Err(status)) => Err(format!("insert: {status}")),
                Err(_) => Err(format!("insert: no reply within {CALL_TIMEOUT:?}")),
            }
        });
        match outcome {
            Ok(ack) => {
                self.client = client;
                // Every chunk of the call is durable (or refused for its content, counted there).
                self.backlog.drain(..sent);
                self.oldest = (!self.backlog.is_empty()).then(Instant::now);
                self.backoff = BACKOFF_START;
                self.stats.calls += 1;
                if ack.rejected > 0 {
                    warn!(replay = %self.addr, rejected = ack.rejected, first_error = %ack.first_error, "replay refused chunks");
                }
                debug!(accepted = ack.accepted, duplicates = ack.duplicates, "insert confirmed");
            }
            Err(e) => {
                // Drop the connection: the replay may come back on the same address.
                self.stats.failed_calls += 1;
                warn!(replay = %self.addr, error = %e, unconfirmed_chunks = self.backlog.len(), retry_in_ms = self.backoff.as_millis(), "insert failed; the chunks are kept and sent again");
                self.next_try = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
            }
        }
        Ok(())
    }
}
