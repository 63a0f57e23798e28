//! Publishes chunks zero-copy over iceoryx2 and wakes the replay: the
//! iceoryx2 transport of the sender core ([`crate::sender::Streaming`]), whose
//! rules (S1–S12) are `docs/PROTOCOL.md`.
//!
//! One actor owns one iceoryx2 node (`stride-actor-<id>`, signal handling off:
//! the binary owns signals), one publisher on the chunk service, one notifier
//! on the "chunks ready" event and one subscriber to the receipts, all opened
//! with the QoS of [`stride_proto::chunk_channel`].
//!
//! What is iceoryx2's, and so decided here rather than in the core:
//! - Back-pressure: the publisher uses `RetryUntilDelivered`, so a full
//!   subscriber queue blocks the actor instead of dropping a chunk. A
//!   back-pressure handler keeps the wait interruptible (the abort flag, see
//!   [`ChunkPublisher::abort_flag`]: the blocked send fails with
//!   [`ActorError::Interrupted`]), logs a send blocked for
//!   [`BLOCK_WARN_AFTER`] once, and gives up a send blocked for
//!   [`STALL_DISCARD`] (a dead replay's full queue): the chunk counts as not
//!   delivered and the core sends it again later.
//! - "Delivered": iceoryx2 drops a sample when the subscriber has not opened
//!   this publisher's connection yet and its queue is full (the send reports
//!   zero receivers). A send that reached no receiver while a subscriber
//!   exists is therefore repeated; with no subscriber at all it is not
//!   delivered.
//! - A restarted replay is a subscriber port that was not there at the
//!   previous publish (S7); a silent one (S5) may be dead, so its node is
//!   removed before the re-send (a killed replay's queue keeps taking chunks
//!   until then).
//! - Before the actor exits it waits for the receipt of its last chunk
//!   ([`ChunkPublisher::wait_for_receipt`], S12): iceoryx2 discards the
//!   samples of a publisher that goes away before the subscriber opened them.
//!
//! Notifications cost a syscall, so they are throttled to one per
//! `notify_interval`, except that a chunk ending an episode is always notified
//! and a pending notification is sent on [`ChunkPublisher::flush_notify`] and on
//! drop. The replay also wakes on a timeout, so throttling only adds latency.
//!
//! # Layout
//! - [`PublisherSettings`] — names, sizes, throttle.
//! - [`ChunkPublisher`] — `publish`, `publish_raw`, `wait_for_subscriber`,
//!   `wait_for_receipt`; carries out the core's plans.
//! - [`SubscriberWait`], [`PublisherStats`].
//! - `Ports` — the iceoryx2 ports and one delivery (private).
//! - `backpressure_handler` — the interruptible retry (private).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::*;
use stride_proto::chunk_channel::{
    AckService, ChannelNames, ChunkService, ReadyEvent, open_ack_service, open_chunk_service, open_ready_event,
};
use stride_proto::{ChunkAck, ChunkFlags, ChunkHeader, ChunkView};
use tracing::{debug, warn};

use crate::error::{ActorError, Result};
use crate::sender::{Held, Resend, Room, SendPlan, SenderRules, Streaming};

/// Default minimum gap between two "chunks ready" notifications.
pub const DEFAULT_NOTIFY_INTERVAL: Duration = Duration::from_millis(1);

/// Longest sleep between two checks while waiting for a subscriber.
const SUBSCRIBER_POLL: Duration = Duration::from_millis(5);
/// Pause between two checks while waiting for a receipt.
const RECEIPT_POLL: Duration = Duration::from_millis(1);
/// Pause before sending a chunk again that no subscriber took.
const RESEND_PAUSE: Duration = Duration::from_millis(1);
/// Warn on the first and then every this many resends.
const RESEND_WARN_EVERY: u64 = 1000;
/// A send blocked this long (a full queue nobody drains) is given up.
pub const STALL_DISCARD: Duration = Duration::from_secs(1);

/// A send blocked this long is logged (once per send): shorter blocks are the
/// normal rhythm of back-pressure from a busy replay.
pub const BLOCK_WARN_AFTER: Duration = Duration::from_millis(100);

/// How to open a [`ChunkPublisher`].
#[derive(Debug, Clone, PartialEq)]
pub struct PublisherSettings {
    /// Actor id; names the node `stride-actor-<id>` and appears in logs.
    pub actor_id: u32,
    /// Prefix of the iceoryx2 service names, e.g. `stride/default`.
    pub service_prefix: String,
    /// Largest payload (floats) expected, e.g. [`crate::ChunkBuilder::max_payload_len`];
    /// larger ones still work (the segment grows in powers of two).
    pub max_payload_len: usize,
    /// Minimum gap between notifications (episode ends are always notified).
    pub notify_interval: Duration,
}

/// Outcome of [`ChunkPublisher::wait_for_subscriber`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SubscriberWait {
    /// At least one subscriber is connected.
    Connected,
    /// Shutdown was requested while waiting.
    Shutdown,
}

/// Counters of a publisher, for the actor report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PublisherStats {
    /// Chunks sent.
    pub chunks_sent: u64,
    /// Chunks sent while no subscriber was connected (kept, sent again later).
    pub chunks_unreceived: u64,
    /// Chunks sent again (silence or a new replay, S5 and S7).
    pub resent_unconfirmed: u64,
    /// Sends given up after [`STALL_DISCARD`] (kept, sent again later).
    pub stalled_sends: u64,
    /// Chunks not confirmed by the replay (when the stats were taken).
    pub unconfirmed: u64,
    /// Sends repeated because a subscriber existed but took nothing (see [`ChunkPublisher::publish_raw`]).
    pub resends: u64,
    /// Notifications sent.
    pub notifications: u64,
}

/// A published chunk as the sender core holds it until a receipt covers it.
#[derive(Debug)]
struct ShmChunk {
    header: ChunkHeader,
    payload: Vec<f32>,
}

impl Held for ShmChunk {
    fn sequence(&self) -> u64 {
        self.header.sequence
    }
    fn ends_episode(&self) -> bool {
        ChunkFlags(self.header.flags).ends_episode()
    }
}

/// The iceoryx2 side of a publisher: ports, services and node (field order is
/// drop order), and what a delivery counts.
struct Ports {
    publisher: Publisher<ipc::Service, [f32], ChunkHeader>,
    notifier: Notifier<ipc::Service>,
    receipts: Subscriber<ipc::Service, ChunkAck, ()>,
    chunk_service: ChunkService,
    _ready_event: ReadyEvent,
    _ack_service: AckService,
    node: Node<ipc::Service>,
    actor_id: u32,
    abort: Arc<AtomicBool>,
    /// Sends the back-pressure handler gave up on.
    stalls: Arc<AtomicU64>,
    stats: PublisherStats,
}

impl Ports {
    /// Subscribers connected to the chunk service.
    fn subscriber_count(&self) -> usize {
        self.chunk_service.dynamic_config().number_of_subscribers()
    }

    /// Sends one chunk until a subscriber takes it; false if nobody did (no
    /// subscriber, or a send stalled on a queue nobody drains).
    fn deliver(&mut self, header: &ChunkHeader, payload: &[f32]) -> Result<bool> {
        let mut waiting_since: Option<Instant> = None;
        loop {
            let stalls = self.stalls.load(Ordering::Relaxed);
            let receivers = self.send_once(header, payload)?;
            if self.stalls.load(Ordering::Relaxed) != stalls {
                // Given up after a long block: most likely a dead replay's queue.
                self.stats.stalled_sends += 1;
                self.remove_dead_nodes();
                return Ok(false);
            }
            if receivers > 0 {
                return Ok(true);
            }
            if self.subscriber_count() == 0 {
                // Nobody to deliver to (the replay is gone): kept for re-sending.
                self.stats.chunks_unreceived += 1;
                debug!(actor_id = self.actor_id, seq = header.sequence, "chunk sent with no subscriber connected");
                return Ok(false);
            }
            // A subscriber exists but has not opened its end of the connection while the
            // queue is full, so iceoryx2 dropped the chunk instead of blocking. Nobody
            // received it, so sending it again cannot duplicate it: retry like back-pressure.
            if self.abort.load(Ordering::Relaxed) {
                return Err(ActorError::Interrupted);
            }
            let since = *waiting_since.get_or_insert_with(Instant::now);
            self.stats.resends += 1;
            if self.stats.resends % RESEND_WARN_EVERY == 1 {
                warn!(
                    actor_id = self.actor_id,
                    seq = header.sequence,
                    waited_ms = since.elapsed().as_millis(),
                    "replay subscribed but not receiving, actor waiting"
                );
            }
            std::thread::sleep(RESEND_PAUSE);
        }
    }

    /// Loans, fills and sends one sample; returns how many subscribers received it.
    fn send_once(&mut self, header: &ChunkHeader, payload: &[f32]) -> Result<usize> {
        let mut sample =
            self.publisher.loan_slice_uninit(payload.len()).map_err(|e| ActorError::transport("loan chunk", e))?;
        *sample.user_header_mut() = *header;
        let sample = sample.write_from_slice(payload);
        match sample.send() {
            Ok(receivers) => Ok(receivers),
            Err(SendError::UnableToDeliver) if self.abort.load(Ordering::Relaxed) => Err(ActorError::Interrupted),
            Err(e) => Err(ActorError::transport("send chunk", e)),
        }
    }

    /// Removes the resources of dead iceoryx2 nodes (a killed replay), so
    /// sends stop going to its queue and a restarted replay is reached.
    fn remove_dead_nodes(&self) {
        let cleanup = self.node.try_cleanup_dead_nodes();
        if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
            warn!(
                actor_id = self.actor_id,
                cleaned = cleanup.cleanups,
                failed = cleanup.failed_cleanups,
                "removed dead iceoryx2 nodes (a replay that stopped without closing)"
            );
        }
    }
}

/// An actor's connection to the replay: the iceoryx2 ports driven by the
/// sender core ([`Streaming`]).
pub struct ChunkPublisher {
    ports: Ports,
    core: Streaming<ShmChunk>,
    names: ChannelNames,
    scratch: Vec<f32>,
    notify_interval: Duration,
    last_notify: Option<Instant>,
    notify_pending: bool,
    /// Payload buffers of confirmed chunks, for reuse.
    spare: Vec<Vec<f32>>,
    /// The chunk service's subscriber ports at the last publish.
    known_subscribers: Vec<iceoryx2::identifiers::UniqueSubscriberId>,
    /// Keep chunks until confirmed (off only for a subscriber that sends no receipts).
    keep_unconfirmed: bool,
}

impl std::fmt::Debug for ChunkPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChunkPublisher")
            .field("names", &self.names)
            .field("actor_id", &self.ports.actor_id)
            .field("stats", &self.ports.stats)
            .finish_non_exhaustive()
    }
}

impl ChunkPublisher {
    /// Creates the node, opens (or creates) the chunk, ready and receipt services,
    /// and creates the ports.
    pub fn new(settings: &PublisherSettings) -> Result<Self> {
        let actor_id = settings.actor_id;
        let names = ChannelNames::new(&settings.service_prefix);
        let node_name =
            NodeName::new(&format!("stride-actor-{actor_id}")).map_err(|e| ActorError::transport("name node", e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| ActorError::transport("create node", e))?;
        let cleanup = node.try_cleanup_dead_nodes();
        if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
            debug!(
                actor_id,
                cleaned = cleanup.cleanups,
                failed = cleanup.failed_cleanups,
                "removed dead iceoryx2 nodes"
            );
        }
        let chunk_service = open_chunk_service(&node, &names)?;
        let ready_event = open_ready_event(&node, &names)?;
        let ack_service = open_ack_service(&node, &names)?;
        let receipts = ack_service
            .subscriber_builder()
            .create()
            .map_err(|e| ActorError::transport("create receipt subscriber", e))?;

        let abort = Arc::new(AtomicBool::new(false));
        let stalls = Arc::new(AtomicU64::new(0));
        let publisher = chunk_service
            .publisher_builder()
            .initial_max_slice_len(settings.max_payload_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(backpressure_handler(actor_id, Arc::clone(&abort), Arc::clone(&stalls)))
            .create()
            .map_err(|e| ActorError::transport("create publisher", e))?;
        let notifier =
            ready_event.notifier_builder().create().map_err(|e| ActorError::transport("create notifier", e))?;
        debug!(actor_id, service = %names.chunks, "chunk publisher ready");
        Ok(Self {
            ports: Ports {
                publisher,
                notifier,
                receipts,
                chunk_service,
                _ready_event: ready_event,
                _ack_service: ack_service,
                node,
                actor_id,
                abort,
                stalls,
                stats: PublisherStats::default(),
            },
            core: Streaming::new(actor_id, SenderRules::default(), Instant::now()),
            names,
            scratch: Vec::with_capacity(settings.max_payload_len),
            notify_interval: settings.notify_interval,
            last_notify: None,
            notify_pending: false,
            spare: Vec::new(),
            known_subscribers: Vec::new(),
            keep_unconfirmed: true,
        })
    }

    /// Off: keep no copy of published chunks, re-send nothing (for a
    /// subscriber that is not a replay and sends no receipts, as in a
    /// benchmark of bare iceoryx2); the zero-loss guarantee then ends at the
    /// subscriber's queue.
    pub fn set_keep_unconfirmed(&mut self, keep: bool) {
        self.keep_unconfirmed = keep;
    }

    /// How long publishing may wait for receipts when
    /// [`MAX_UNCONFIRMED`](crate::sender::MAX_UNCONFIRMED) chunks are
    /// unconfirmed before it fails (S4).
    pub fn set_confirm_timeout(&mut self, timeout: Duration) {
        let rules = SenderRules { confirm_timeout: timeout, ..*self.core.backlog().rules() };
        // Only before the first publish: the core starts empty.
        debug_assert!(self.core.backlog().is_empty());
        self.core = Streaming::new(self.ports.actor_id, rules, Instant::now());
    }

    /// The service names in use.
    pub fn names(&self) -> &ChannelNames {
        &self.names
    }

    /// Counters so far.
    pub fn stats(&self) -> PublisherStats {
        PublisherStats { unconfirmed: self.core.backlog().len() as u64, ..self.ports.stats }
    }

    /// Setting this flag makes a send blocked by back-pressure fail with
    /// [`ActorError::Interrupted`] (the handler runs on the sending thread, so
    /// another thread must set it).
    pub fn abort_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.ports.abort)
    }

    /// Subscribers connected to the chunk service (the replay, monitors).
    pub fn subscriber_count(&self) -> usize {
        self.ports.subscriber_count()
    }

    /// Blocks until a subscriber is connected, `shutdown` is set, or `timeout` passes
    /// (then [`ActorError::NoReplay`]), so that chunks are not published into the void.
    pub fn wait_for_subscriber(&self, timeout: Duration, shutdown: &AtomicBool) -> Result<SubscriberWait> {
        let start = Instant::now();
        loop {
            if self.subscriber_count() > 0 {
                return Ok(SubscriberWait::Connected);
            }
            if shutdown.load(Ordering::Relaxed) {
                return Ok(SubscriberWait::Shutdown);
            }
            let waited = start.elapsed();
            if waited >= timeout {
                return Err(ActorError::NoReplay { service: self.names.chunks.clone(), waited });
            }
            std::thread::sleep(SUBSCRIBER_POLL.min(timeout - waited));
        }
    }

    /// Publishes a chunk built by [`crate::ChunkBuilder`].
    pub fn publish(&mut self, chunk: &ChunkView<'_>) -> Result<()> {
        let header = chunk.header().ok_or_else(|| ActorError::EnvId(chunk.meta.env_id.clone()))?;
        let mut payload = std::mem::take(&mut self.scratch);
        chunk.write_payload(&mut payload);
        let sent = self.publish_raw(&header, &payload);
        self.scratch = payload;
        sent
    }

    /// Publishes `header` over `payload` as they are, without any layout check.
    ///
    /// Tests use it to send deliberately broken chunks (wrong dims, truncated
    /// payload, NaN) and check that the replay rejects them.
    ///
    /// Blocks while the replay's queue is full. iceoryx2 only blocks a sender
    /// for a subscriber that has opened its end of the connection (by
    /// receiving); for one that has subscribed but not received yet, it drops
    /// the sample once the queue is full. This method then sends the chunk again
    /// until someone takes it, so zero loss holds in that window too. With no
    /// subscriber at all (counted in [`PublisherStats::chunks_unreceived`]) or
    /// a send stalled on a queue nobody drains, the chunk is kept and sent
    /// again once the replay answers (see the module docs); every published
    /// chunk is kept until a receipt covers it.
    pub fn publish_raw(&mut self, header: &ChunkHeader, payload: &[f32]) -> Result<()> {
        if !self.keep_unconfirmed {
            self.ports.deliver(header, payload)?;
            self.ports.stats.chunks_sent += 1;
            return Ok(());
        }
        self.wait_for_room()?;
        // S7: a replay that subscribed since the last publish gets the backlog
        // first, in order.
        if self.subscribers_appeared() {
            let plan = self.core.peer_appeared();
            self.execute(plan)?;
        }
        let mut copy = self.spare.pop().unwrap_or_default();
        copy.clear();
        copy.extend_from_slice(payload);
        let plan = self.core.offer(ShmChunk { header: *header, payload: copy }, header.incarnation, Instant::now());
        self.execute(plan)?;
        self.ports.stats.chunks_sent += 1;
        // Keep the receipt queue drained (and its connection open): a queue
        // left full would make iceoryx2 drop the newest receipts.
        self.take_receipts()?;
        self.resend_if_silent()?;
        self.notify_pending = true;
        let due = self.last_notify.is_none_or(|at| at.elapsed() >= self.notify_interval);
        if due || ChunkFlags(header.flags).ends_episode() {
            self.notify()?;
        }
        Ok(())
    }

    /// Carries out the core's plan: sends the planned chunks in order until
    /// one is not delivered, and reports how far it got.
    fn execute(&mut self, plan: SendPlan) -> Result<()> {
        let SendPlan::Send { range, resend } = plan else { return Ok(()) };
        if let Some(why) = resend {
            if why == Resend::Silence {
                // The silent replay may be dead, its queue still taking chunks.
                self.ports.remove_dead_nodes();
            }
            if self.ports.subscriber_count() == 0 {
                self.core.delivered(range, 0);
                return Ok(());
            }
            warn!(
                actor_id = self.ports.actor_id,
                chunks = range.len(),
                first_sequence = self.core.backlog().get(range.start).map(Held::sequence),
                why = ?why,
                "sending the unconfirmed chunks again"
            );
        }
        let mut delivered = 0;
        let mut result = Ok(());
        for position in range.clone() {
            let Some(chunk) = self.core.backlog().get(position) else { break };
            match self.ports.deliver(&chunk.header, &chunk.payload) {
                Ok(true) => {
                    delivered += 1;
                    if resend.is_some() {
                        self.ports.stats.resent_unconfirmed += 1;
                    }
                }
                Ok(false) => break,
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        self.core.delivered(range, delivered);
        if resend.is_some() {
            self.notify()?;
        }
        result
    }

    /// Whether a subscriber port appeared since the last call; remembers the current ones.
    fn subscribers_appeared(&mut self) -> bool {
        let mut now = Vec::with_capacity(self.known_subscribers.len() + 1);
        self.ports.chunk_service.dynamic_config().list_subscribers(|details| {
            now.push(details.subscriber_id);
            CallbackProgression::Continue
        });
        let appeared = now.iter().any(|id| !self.known_subscribers.contains(id));
        self.known_subscribers = now;
        appeared
    }

    /// S5: sends every unconfirmed chunk again if no receipt came for
    /// [`RESEND_AFTER`](crate::sender::RESEND_AFTER).
    fn resend_if_silent(&mut self) -> Result<()> {
        let plan = self.core.poll(Instant::now());
        self.execute(plan)
    }

    /// S4: waits while the backlog is full; fails after the confirm timeout.
    fn wait_for_room(&mut self) -> Result<()> {
        loop {
            match self.core.room(Instant::now()) {
                Room::Yes => return Ok(()),
                Room::GiveUp { chunks, waited } => return Err(ActorError::Unconfirmed { chunks, waited }),
                Room::Wait => {}
            }
            self.take_receipts()?;
            self.resend_if_silent()?;
            if self.ports.abort.load(Ordering::Relaxed) {
                return Err(ActorError::Interrupted);
            }
            self.notify()?;
            std::thread::sleep(RECEIPT_POLL);
        }
    }

    /// Blocks until the replay's receipt covers the highest sequence published,
    /// `shutdown` is set, or `timeout` passes; returns whether it was confirmed.
    ///
    /// Call it before dropping the publisher: iceoryx2 discards the samples of a
    /// publisher that goes away before the subscriber opened them. Returns
    /// `true` at once if nothing was published.
    pub fn wait_for_receipt(&mut self, timeout: Duration, shutdown: &AtomicBool) -> Result<bool> {
        self.flush_notify()?;
        let Some(last) = self.core.backlog().last_sequence() else {
            return Ok(true);
        };
        let start = Instant::now();
        loop {
            self.take_receipts()?;
            match self.resend_if_silent() {
                // Stopping while the replay holds back: the chunks stay unconfirmed.
                Err(ActorError::Interrupted) => {
                    warn!(
                        actor_id = self.ports.actor_id,
                        unconfirmed_chunks = self.core.backlog().len(),
                        "stopped while re-sending"
                    );
                    return Ok(false);
                }
                other => other?,
            }
            if self.core.backlog().all_confirmed() {
                debug!(actor_id = self.ports.actor_id, seq = last, "replay confirmed the last chunk");
                return Ok(true);
            }
            let waited = start.elapsed();
            if shutdown.load(Ordering::Relaxed) || waited >= timeout {
                warn!(
                    actor_id = self.ports.actor_id,
                    last_sequence = last,
                    acknowledged = ?self.core.backlog().acknowledged(),
                    unconfirmed_chunks = self.core.backlog().len(),
                    waited_ms = waited.as_millis(),
                    "replay did not confirm the last chunks"
                );
                return Ok(false);
            }
            // Wake the replay: it re-sends every receipt when it finds nothing new.
            self.notify()?;
            std::thread::sleep(RECEIPT_POLL.min(timeout - waited));
        }
    }

    /// Highest sequence the replay has confirmed so far (reads pending receipts).
    pub fn acknowledged(&mut self) -> Result<Option<u64>> {
        self.take_receipts()?;
        Ok(self.core.backlog().acknowledged())
    }

    fn take_receipts(&mut self) -> Result<()> {
        while let Some(ack) = self.ports.receipts.receive().map_err(|e| ActorError::transport("receive receipt", e))? {
            let ack: &ChunkAck = ack.payload();
            let spare = &mut self.spare;
            self.core.receipt(ack.actor_id, ack.incarnation, ack.highest_sequence, Instant::now(), |chunk| {
                spare.push(chunk.payload);
            });
        }
        Ok(())
    }

    /// Sends a notification if a published chunk has not been notified yet.
    pub fn flush_notify(&mut self) -> Result<()> {
        if self.notify_pending { self.notify() } else { Ok(()) }
    }

    fn notify(&mut self) -> Result<()> {
        self.ports.notifier.notify().map_err(|e| ActorError::transport("notify", e))?;
        self.last_notify = Some(Instant::now());
        self.notify_pending = false;
        self.ports.stats.notifications += 1;
        Ok(())
    }
}

impl Drop for ChunkPublisher {
    fn drop(&mut self) {
        if let Err(e) = self.flush_notify() {
            warn!(actor_id = self.ports.actor_id, error = %e, "last notification failed");
        }
    }
}

/// Retries a blocked delivery until the abort flag is set or it has been
/// blocked for [`STALL_DISCARD`]; warns once per blocked send that lasts
/// [`BLOCK_WARN_AFTER`].
fn backpressure_handler(
    actor_id: u32,
    abort: Arc<AtomicBool>,
    stalls: Arc<AtomicU64>,
) -> impl Fn(&BackpressureInfo) -> BackpressureAction + Send + 'static {
    let warned = AtomicBool::new(false);
    move |info: &BackpressureInfo| {
        if abort.load(Ordering::Relaxed) {
            return BackpressureAction::DiscardDataAndFail;
        }
        if info.elapsed_time >= STALL_DISCARD {
            // Kept by the publisher and sent again once the replay answers.
            stalls.fetch_add(1, Ordering::Relaxed);
            return BackpressureAction::DiscardData;
        }
        if info.retries == 0 {
            warned.store(false, Ordering::Relaxed);
        }
        if info.elapsed_time >= BLOCK_WARN_AFTER && !warned.swap(true, Ordering::Relaxed) {
            warn!(
                actor_id,
                blocked_ms = info.elapsed_time.as_millis(),
                "replay queue full, actor waiting (back-pressure)"
            );
        }
        BackpressureAction::Retry
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(retries: u64, elapsed: Duration) -> BackpressureInfo {
        BackpressureInfo { service_id: 0, sender_port_id: 0, receiver_port_id: 0, retries, elapsed_time: elapsed }
    }

    #[test]
    fn backpressure_retries_until_aborted() {
        let abort = Arc::new(AtomicBool::new(false));
        let stalls = Arc::new(AtomicU64::new(0));
        let handler = backpressure_handler(3, Arc::clone(&abort), Arc::clone(&stalls));
        assert_eq!(handler(&info(0, Duration::ZERO)), BackpressureAction::Retry);
        assert_eq!(handler(&info(10_000, Duration::from_millis(500))), BackpressureAction::Retry);
        // Stalled: given up, counted, and the chunk is sent again later.
        assert_eq!(handler(&info(20_000, STALL_DISCARD)), BackpressureAction::DiscardData);
        assert_eq!(stalls.load(Ordering::Relaxed), 1);
        abort.store(true, Ordering::Relaxed);
        assert_eq!(handler(&info(10_001, Duration::from_millis(500))), BackpressureAction::DiscardDataAndFail);
    }
}
