//! Ingest from iceoryx2: one thread drains the chunk subscriber whenever an
//! actor signals "chunks ready" (or after a short timeout, in case a throttled
//! notification was skipped), and offers every sample to the core.
//!
//! The sample is viewed in place in shared memory; only the store's column
//! `memcpy` copies it. Layout errors (a payload shorter than its header says)
//! are rejected here, before a view exists.
//!
//! After each drain the replay publishes a receipt ([`ChunkAck`]) per actor
//! for the chunks that are durable by then (recorded and flushed, see
//! [`crate::recorder`]); an actor keeps every chunk until a receipt covers it
//! and waits for the receipt of its last chunk before it exits, since
//! iceoryx2 drops samples that a subscriber has not yet opened when their
//! publisher goes away.
//!
//! # Layout
//! - [`ShmIngest`] — the thread handle; stops when the core's shutdown is set.
//! - `Receipts` — per-actor consumed sequence numbers and their publication.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::prelude::*;
use stride_proto::chunk_channel::{ChannelNames, open_ack_service, open_chunk_service, open_ready_event};
use stride_proto::{ChunkAck, ChunkView};
use tracing::{error, info, warn};

use crate::core::ReplayCore;
use crate::error::{ReplayError, Result};
use crate::store::Origin;
use crate::validation::Rejection;

/// The running iceoryx2 ingest thread.
#[derive(Debug)]
pub struct ShmIngest {
    thread: Option<JoinHandle<()>>,
}

impl ShmIngest {
    /// Opens the services (failing fast if iceoryx2 cannot) and starts draining.
    pub fn start(core: Arc<ReplayCore>, prefix: &str, wake: Duration) -> Result<Self> {
        let names = ChannelNames::new(prefix);
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
        let thread = std::thread::Builder::new()
            .name("shm-ingest".into())
            .spawn(move || {
                let setup = || -> Result<_> {
                    fn ipc<E: std::error::Error + Send + Sync + 'static>(
                        what: &'static str,
                    ) -> impl FnOnce(E) -> ReplayError {
                        move |e| ReplayError::Ipc { what, source: Box::new(e) }
                    }
                    let node = NodeBuilder::new()
                        .name(&NodeName::new("stride-replay").map_err(ipc("node name"))?)
                        .signal_handling_mode(SignalHandlingMode::Disabled)
                        .create::<ipc::Service>()
                        .map_err(ipc("node"))?;
                    let chunks = open_chunk_service(&node, &names).map_err(ipc("chunk service"))?;
                    let ready = open_ready_event(&node, &names).map_err(ipc("ready event"))?;
                    let subscriber = chunks.subscriber_builder().create().map_err(ipc("chunk subscriber"))?;
                    let listener = ready.listener_builder().create().map_err(ipc("ready listener"))?;
                    let acks = open_ack_service(&node, &names).map_err(ipc("receipt service"))?;
                    let ack_publisher = acks.publisher_builder().create().map_err(ipc("receipt publisher"))?;
                    Ok((node, chunks, ready, subscriber, listener, (acks, ack_publisher)))
                };
                match setup() {
                    Ok((_node, _chunks, _ready, subscriber, listener, (_acks, ack_publisher))) => {
                        let _ = ready_tx.send(Ok(()));
                        info!(service = %names.chunks, "iceoryx2 ingest ready");
                        let mut receipts = Receipts { publisher: ack_publisher, actors: HashMap::new() };
                        drain_loop(&core, &subscriber, &listener, &mut receipts, wake);
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                    }
                }
            })
            .map_err(|e| ReplayError::io("spawning the ingest thread", e))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self { thread: Some(thread) }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(_) => Err(ReplayError::IngestThread),
        }
    }

    /// Waits for the thread after the core's shutdown flag was set.
    pub fn join(mut self) {
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// How soon the ingest looks again for chunks that are waiting for their flush.
const RECEIPT_RECHECK: Duration = Duration::from_millis(2);

type Subscriber = iceoryx2::port::subscriber::Subscriber<ipc::Service, [f32], stride_proto::ChunkHeader>;
type Listener = iceoryx2::port::listener::Listener<ipc::Service>;
type AckPublisher = iceoryx2::port::publisher::Publisher<ipc::Service, ChunkAck, ()>;

/// Consumed chunks per actor, the durable ones among them, and the publisher
/// of their receipts.
struct Receipts {
    publisher: AckPublisher,
    actors: HashMap<u32, ActorReceipt>,
}

#[derive(Default)]
struct ActorReceipt {
    /// Consumed but not yet durable, in consumption order.
    pending: std::collections::VecDeque<Consumed>,
    /// Highest durable sequence of the newest incarnation, and that incarnation.
    confirmed: Option<Consumed>,
    /// Chunks of the actor that are durable.
    chunks: u64,
    /// Confirmed more since the last receipt.
    dirty: bool,
}

/// One consumed chunk of the actor's current incarnation.
#[derive(Debug, Clone, Copy)]
struct Consumed {
    ticket: u64,
    sequence: u64,
    /// The actor's restart count when it was consumed (orders incarnations).
    restarts: u64,
    /// The incarnation's id, echoed in the receipt.
    incarnation: u64,
}

impl Receipts {
    fn consumed(&mut self, actor_id: u32, chunk: Consumed) {
        self.actors.entry(actor_id).or_default().pending.push_back(chunk);
    }

    /// Sends the receipts that changed, or all of them with `resend_all` (an
    /// actor waiting for its last receipt may have missed one), confirming
    /// what is durable up to `durable` and, per actor, no further than
    /// `contiguous(actor)` (the sequence below which nothing is missing).
    fn publish(&mut self, resend_all: bool, durable: u64, contiguous: impl Fn(u32) -> Option<u64>) {
        for (&actor_id, actor) in &mut self.actors {
            while let Some(&chunk) = actor.pending.front()
                && chunk.ticket <= durable
            {
                actor.pending.pop_front();
                // A restarted actor counts from 0 again: its new incarnation starts over.
                actor.confirmed = match actor.confirmed {
                    Some(c) if c.restarts == chunk.restarts => {
                        Some(Consumed { sequence: c.sequence.max(chunk.sequence), ..c })
                    }
                    Some(c) if c.restarts > chunk.restarts => Some(c),
                    _ => Some(chunk),
                };
                actor.chunks += 1;
                actor.dirty = true;
            }
            let Some(confirmed) = actor.confirmed else { continue };
            if !actor.dirty && !resend_all {
                continue;
            }
            let highest = contiguous(actor_id).map_or(confirmed.sequence, |c| c.min(confirmed.sequence));
            let ack = ChunkAck {
                actor_id,
                reserved: 0,
                highest_sequence: highest,
                chunks: actor.chunks,
                incarnation: confirmed.incarnation,
            };
            match self.publisher.send_copy(ack) {
                Ok(_) => actor.dirty = false,
                Err(e) => warn!(actor_id, error = ?e, "receipt not sent"),
            }
        }
    }

    fn waiting_for_flush(&self) -> bool {
        self.actors.values().any(|a| !a.pending.is_empty())
    }
}

/// Chunks consumed between two receipt rounds inside one drain.
const RECEIPT_EVERY_CHUNKS: usize = 256;

/// Confirms what is durable and gap-free, per actor.
fn publish_receipts(core: &ReplayCore, receipts: &mut Receipts, resend_all: bool) {
    let durable = core.durable_through();
    let store = core.store.read();
    receipts.publish(resend_all, durable, |actor| store.progress(&Origin::Live, actor).map(|p| p.contiguous));
}

fn drain_loop(
    core: &ReplayCore,
    subscriber: &Subscriber,
    listener: &Listener,
    receipts: &mut Receipts,
    wake: Duration,
) {
    loop {
        // Read the flag before draining: chunks sent before shutdown are still stored.
        let stopping = core.shutdown.load(Ordering::Relaxed);
        let (completed, consumed) = drain(core, subscriber, receipts);
        // Nothing new: the wake-up came from a timeout or from an actor waiting
        // for its receipt, so send every receipt again.
        publish_receipts(core, receipts, consumed == 0);
        if !completed || stopping {
            return;
        }
        // Chunks waiting for their flush are confirmed soon: wake up early for them.
        let wait = if receipts.waiting_for_flush() { wake.min(RECEIPT_RECHECK) } else { wake };
        // Sleep until an actor signals, or `wait` passes; either way drain all.
        if let Err(e) = listener.timed_wait(|_| {}, wait) {
            error!(error = ?e, "iceoryx2 listener failed; falling back to polling");
            std::thread::sleep(wake);
        }
    }
}

/// Offers every queued sample. Returns false if a blocked insert was interrupted
/// by shutdown, and the number of samples consumed.
fn drain(core: &ReplayCore, subscriber: &Subscriber, receipts: &mut Receipts) -> (bool, usize) {
    let origin = Origin::Live;
    let mut consumed = 0;
    loop {
        let sample = match subscriber.receive() {
            Ok(Some(sample)) => sample,
            Ok(None) => return (true, consumed),
            Err(e) => {
                error!(error = ?e, "iceoryx2 receive failed");
                return (true, consumed);
            }
        };
        consumed += 1;
        let header = sample.user_header();
        let ticket = match ChunkView::from_shm(header, sample.payload()) {
            Ok(view) => match core.offer(&origin, &view, true) {
                Some(offered) => offered.ticket,
                None => return (false, consumed),
            },
            Err(layout) => {
                core.reject_unviewable(
                    &origin,
                    header.actor_id,
                    header.incarnation,
                    header.sequence,
                    &Rejection::from(layout),
                );
                0
            }
        };
        // Only chunks of the incarnation now current are confirmed: a fenced
        // (stale) process gets no receipt, and its sequences never count. A
        // refused first chunk (no actor state) is confirmed as handled.
        let progress = core.store.read().progress(&origin, header.actor_id);
        if progress.is_none_or(|p| p.incarnation == header.incarnation) {
            let restarts = progress.map_or(0, |p| p.restarts);
            let chunk = Consumed { ticket, sequence: header.sequence, restarts, incarnation: header.incarnation };
            receipts.consumed(header.actor_id, chunk);
        }
        // Under sustained load a drain may not end for long: confirm as it goes,
        // so actors never wait on receipts while the replay keeps up.
        if consumed.is_multiple_of(RECEIPT_EVERY_CHUNKS) {
            publish_receipts(core, receipts, false);
        }
    }
}
