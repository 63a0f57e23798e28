//! The zero-loss sender, free of I/O: what an actor does with each chunk it
//! publishes, each receipt or reply, and each silence, whatever the transport.
//!
//! The rules are numbered in `docs/PROTOCOL.md` (S1–S12); each test below
//! breaks one and names it. Two transports drive this core:
//! - [`Streaming`] — iceoryx2 ([`crate::chunk_publisher`]): chunks go out one
//!   by one as they are offered, and receipts ([`stride_proto::ChunkAck`]) say
//!   which are durable;
//! - [`Batched`] — gRPC `Insert` ([`crate::insert_publisher`]): chunks go out in
//!   calls, one call at a time, and the call's reply says they are durable.
//!
//! Both keep every chunk in a [`Backlog`] until it is confirmed, which bounds
//! how many wait and when publishing gives up. Time is an argument (`now`),
//! never read here, so every rule is tested without sleeping; the transport
//! owns the clock, the sockets and the sleeping.
//!
//! # Layout
//! - [`SenderRules`] — limits and timers; the defaults are the protocol's.
//! - [`Held`] — what the core needs to know of a chunk.
//! - [`Backlog`] — held chunks, receipts, room and give-up ([`Room`]).
//! - [`Streaming`] — in-order delivery, recovery after a failed send, silence, a new peer.
//! - [`Batched`] — calls of at most `max_call_chunks`, back-off, final refusals.
//! - [`SendPlan`], [`Resend`], [`CallFailure`] — what the transport is told to do.

use std::collections::VecDeque;
use std::ops::Range;
use std::time::{Duration, Instant};

/// S4: chunks kept unconfirmed before publishing waits for confirmations.
pub const MAX_UNCONFIRMED: usize = 4096;
/// S5: no confirmation for this long while chunks wait: send them all again.
pub const RESEND_AFTER: Duration = Duration::from_secs(1);
/// S9: most chunks in one `Insert` call.
pub const MAX_CALL_CHUNKS: usize = 64;
/// S9: a partial `Insert` batch goes out after this long.
pub const BATCH_WAIT: Duration = Duration::from_millis(50);
/// S10: first pause after a failed call; doubles up to [`BACKOFF_MAX`].
pub const BACKOFF_START: Duration = Duration::from_millis(100);
/// S10: the longest pause between two failed calls.
pub const BACKOFF_MAX: Duration = Duration::from_secs(2);
/// S4: how long a full backlog may wait for confirmations before publishing fails.
pub const DEFAULT_CONFIRM_TIMEOUT: Duration = Duration::from_secs(30);

/// The limits and timers of the protocol (`docs/PROTOCOL.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SenderRules {
    /// S4: most chunks held unconfirmed.
    pub max_unconfirmed: usize,
    /// S4: how long a full backlog waits before publishing fails.
    pub confirm_timeout: Duration,
    /// S5 (streaming): silence that starts a re-send of the whole backlog.
    pub resend_after: Duration,
    /// S9 (batched): most chunks in one call.
    pub max_call_chunks: usize,
    /// S9 (batched): how long a partial batch waits.
    pub batch_wait: Duration,
    /// S10 (batched): first pause after a failed call.
    pub backoff_start: Duration,
    /// S10 (batched): longest pause after a failed call.
    pub backoff_max: Duration,
}

impl Default for SenderRules {
    fn default() -> Self {
        Self {
            max_unconfirmed: MAX_UNCONFIRMED,
            confirm_timeout: DEFAULT_CONFIRM_TIMEOUT,
            resend_after: RESEND_AFTER,
            max_call_chunks: MAX_CALL_CHUNKS,
            batch_wait: BATCH_WAIT,
            backoff_start: BACKOFF_START,
            backoff_max: BACKOFF_MAX,
        }
    }
}

/// What the core needs to know of a held chunk.
pub trait Held {
    /// Its sequence number (S1: one more than the previous chunk's of its incarnation).
    fn sequence(&self) -> u64;
    /// Whether it ends an episode (S9: an episode end sends the batch).
    fn ends_episode(&self) -> bool;
}

/// Whether another chunk may be offered now (S4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Room {
    /// Fewer than `max_unconfirmed` chunks wait.
    Yes,
    /// The backlog is full: take confirmations (and poll) before offering.
    Wait,
    /// The backlog has been full for `confirm_timeout`: publishing fails.
    GiveUp {
        /// Chunks unconfirmed.
        chunks: usize,
        /// How long the backlog was full.
        waited: Duration,
    },
}

/// Why a [`SendPlan`] sends chunks that were sent before.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resend {
    /// S5: no confirmation for `resend_after` (the replay may have died with them).
    Silence,
    /// S7: a replay appeared that holds none of them (a restart).
    PeerAppeared,
    /// S10: the previous call failed.
    Retry,
}

/// What the transport must do now.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SendPlan {
    /// Nothing to send.
    Idle,
    /// Send the held chunks at these backlog positions, oldest first, then
    /// report the outcome ([`Streaming::delivered`], or the call's reply).
    /// With a [`Resend`] the transport first drops what may be dead (iceoryx2:
    /// the dead nodes; `Insert`: the connection).
    Send {
        /// Positions in the backlog ([`Backlog::get`]).
        range: Range<usize>,
        /// Why chunks go out again, if they do.
        resend: Option<Resend>,
    },
}

/// How an `Insert` call failed (the transport maps its status codes, S10–S11).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CallFailure {
    /// The replay may come back (unavailable, restarting, not durable in time): retry.
    Transient,
    /// The replay refused the call itself (token, permission, a malformed call):
    /// sending it again cannot change that.
    Final,
}

/// The chunks no confirmation covers yet, oldest first, and the confirmations.
#[derive(Debug)]
pub struct Backlog<C> {
    rules: SenderRules,
    actor_id: u32,
    incarnation: Option<u64>,
    held: VecDeque<C>,
    acknowledged: Option<u64>,
    last_sequence: Option<u64>,
    full_since: Option<Instant>,
}

impl<C: Held> Backlog<C> {
    /// An empty backlog for `actor_id`'s chunks.
    pub fn new(actor_id: u32, rules: SenderRules) -> Self {
        Self {
            rules,
            actor_id,
            incarnation: None,
            held: VecDeque::new(),
            acknowledged: None,
            last_sequence: None,
            full_since: None,
        }
    }

    /// The rules in force.
    pub fn rules(&self) -> &SenderRules {
        &self.rules
    }

    /// Chunks held (unconfirmed).
    pub fn len(&self) -> usize {
        self.held.len()
    }

    /// Whether every chunk offered is confirmed.
    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }

    /// The held chunk at `position` (0: the oldest).
    pub fn get(&self, position: usize) -> Option<&C> {
        self.held.get(position)
    }

    /// The held chunks, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &C> {
        self.held.iter()
    }

    /// The highest sequence confirmed so far.
    pub fn acknowledged(&self) -> Option<u64> {
        self.acknowledged
    }

    /// The highest sequence offered so far.
    pub fn last_sequence(&self) -> Option<u64> {
        self.last_sequence
    }

    /// S12: whether everything offered is confirmed (true if nothing was offered).
    pub fn all_confirmed(&self) -> bool {
        self.last_sequence.is_none_or(|last| self.acknowledged.is_some_and(|acked| acked >= last))
    }

    /// S4: whether another chunk may be offered at `now`.
    pub fn room(&mut self, now: Instant) -> Room {
        if self.held.len() < self.rules.max_unconfirmed {
            self.full_since = None;
            return Room::Yes;
        }
        let since = *self.full_since.get_or_insert(now);
        let waited = now.saturating_duration_since(since);
        if waited >= self.rules.confirm_timeout { Room::GiveUp { chunks: self.held.len(), waited } } else { Room::Wait }
    }

    /// Holds `chunk` of `incarnation` (S3).
    fn push(&mut self, chunk: C, incarnation: u64) {
        self.incarnation = Some(incarnation);
        let sequence = chunk.sequence();
        self.last_sequence = Some(self.last_sequence.map_or(sequence, |s| s.max(sequence)));
        self.held.push_back(chunk);
    }

    /// S2: a receipt confirming every chunk up to `highest` of `actor_id`'s
    /// `incarnation`; receipts for another actor or incarnation are ignored
    /// (S8). The confirmed chunks go to `reuse`; returns how many.
    pub fn receipt(&mut self, actor_id: u32, incarnation: u64, highest: u64, reuse: impl FnMut(C)) -> usize {
        if actor_id != self.actor_id || self.incarnation.is_some_and(|own| own != incarnation) {
            return 0;
        }
        self.acknowledged = Some(self.acknowledged.map_or(highest, |a| a.max(highest)));
        self.release_through(highest, reuse)
    }

    /// Drops the held chunks up to `sequence` (confirmed), oldest first.
    fn release_through(&mut self, sequence: u64, mut reuse: impl FnMut(C)) -> usize {
        let mut released = 0;
        while self.held.front().is_some_and(|c| c.sequence() <= sequence) {
            if let Some(chunk) = self.held.pop_front() {
                reuse(chunk);
                released += 1;
            }
        }
        released
    }

    /// S10: the oldest `count` held chunks were confirmed by a call's reply.
    fn release_front(&mut self, count: usize, mut reuse: impl FnMut(C)) -> usize {
        let count = count.min(self.held.len());
        for chunk in self.held.drain(..count) {
            let sequence = chunk.sequence();
            self.acknowledged = Some(self.acknowledged.map_or(sequence, |a| a.max(sequence)));
            reuse(chunk);
        }
        count
    }
}

/// The iceoryx2 sender: every chunk is sent as it is offered, unless an
/// older one failed to arrive (S6); receipts confirm them (S2); silence (S5)
/// or a new replay (S7) sends the whole backlog again, in order.
#[derive(Debug)]
pub struct Streaming<C> {
    backlog: Backlog<C>,
    /// `held[..sent]` went into a replay's queue, in order.
    sent: usize,
    /// A send failed: newer chunks are held, not sent, until the whole
    /// backlog was delivered again in order.
    recovering: bool,
    /// When a receipt last confirmed something (or the backlog filled from empty).
    last_progress: Instant,
}

impl<C: Held> Streaming<C> {
    /// A sender for `actor_id` with nothing held at `now`.
    pub fn new(actor_id: u32, rules: SenderRules, now: Instant) -> Self {
        Self { backlog: Backlog::new(actor_id, rules), sent: 0, recovering: false, last_progress: now }
    }

    /// The held chunks.
    pub fn backlog(&self) -> &Backlog<C> {
        &self.backlog
    }

    /// S4: whether another chunk may be offered.
    pub fn room(&mut self, now: Instant) -> Room {
        self.backlog.room(now)
    }

    /// Whether newer chunks wait for the backlog's re-send (S6).
    pub fn recovering(&self) -> bool {
        self.recovering
    }

    /// S3, S6: holds `chunk` and sends it now, unless recovering. Check
    /// [`Self::room`] first: the backlog grows past its bound otherwise.
    pub fn offer(&mut self, chunk: C, incarnation: u64, now: Instant) -> SendPlan {
        if self.backlog.is_empty() {
            self.last_progress = now;
        }
        self.backlog.push(chunk, incarnation);
        if self.recovering {
            return SendPlan::Idle;
        }
        SendPlan::Send { range: self.sent..self.backlog.len(), resend: None }
    }

    /// The transport's outcome for a planned `range`: its first `delivered`
    /// chunks reached a replay's queue, in order. Report before taking receipts
    /// (positions shift when chunks are confirmed).
    pub fn delivered(&mut self, range: Range<usize>, delivered: usize) {
        self.sent = range.start + delivered.min(range.len());
        if delivered < range.len() {
            self.recovering = true;
        } else if range.end >= self.backlog.len() {
            self.recovering = false;
        }
    }

    /// S2, S8: a receipt; returns how many chunks it confirmed.
    pub fn receipt(
        &mut self,
        actor_id: u32,
        incarnation: u64,
        highest: u64,
        now: Instant,
        reuse: impl FnMut(C),
    ) -> usize {
        let released = self.backlog.receipt(actor_id, incarnation, highest, reuse);
        if released > 0 {
            self.sent = self.sent.saturating_sub(released);
            self.last_progress = now;
        }
        released
    }

    /// S5: the whole backlog again when nothing was confirmed for `resend_after`.
    pub fn poll(&mut self, now: Instant) -> SendPlan {
        if self.backlog.is_empty()
            || now.saturating_duration_since(self.last_progress) < self.backlog.rules.resend_after
        {
            return SendPlan::Idle;
        }
        self.last_progress = now;
        self.resend_all(Resend::Silence)
    }

    /// S7: a replay subscribed that was not there at the last offer: it gets
    /// the whole backlog, in order, before any newer chunk.
    pub fn peer_appeared(&mut self) -> SendPlan {
        if self.backlog.is_empty() {
            return SendPlan::Idle;
        }
        self.resend_all(Resend::PeerAppeared)
    }

    fn resend_all(&mut self, why: Resend) -> SendPlan {
        self.recovering = true;
        self.sent = 0;
        SendPlan::Send { range: 0..self.backlog.len(), resend: Some(why) }
    }
}

/// The `Insert` sender: chunks go out in calls of at most `max_call_chunks`,
/// oldest first, one call at a time (S9); a reply confirms its call (S2); a
/// failed call is retried with back-off (S10) unless the refusal is final (S11).
#[derive(Debug)]
pub struct Batched<C> {
    backlog: Backlog<C>,
    /// `held[..n]` are in the call in flight.
    in_flight: Option<usize>,
    /// When the oldest chunk no call carries was offered.
    oldest_unsent: Option<Instant>,
    /// A held chunk no call carries ends an episode.
    episode_end_unsent: bool,
    /// Send what is held without waiting for a full batch (S12).
    draining: bool,
    backoff: Duration,
    /// After a failed call: not before then.
    next_try: Option<Instant>,
    refused: bool,
}

impl<C: Held> Batched<C> {
    /// A sender for `actor_id` with nothing held.
    pub fn new(actor_id: u32, rules: SenderRules) -> Self {
        Self {
            backoff: rules.backoff_start,
            backlog: Backlog::new(actor_id, rules),
            in_flight: None,
            oldest_unsent: None,
            episode_end_unsent: false,
            draining: false,
            next_try: None,
            refused: false,
        }
    }

    /// The held chunks.
    pub fn backlog(&self) -> &Backlog<C> {
        &self.backlog
    }

    /// S4: whether another chunk may be offered.
    pub fn room(&mut self, now: Instant) -> Room {
        self.backlog.room(now)
    }

    /// Whether a call is in flight.
    pub fn in_flight(&self) -> bool {
        self.in_flight.is_some()
    }

    /// When the back-off after a failed call ends, if one runs.
    pub fn next_try(&self) -> Option<Instant> {
        self.next_try
    }

    /// S3, S9: holds `chunk`; a call starts if a batch is due.
    pub fn offer(&mut self, chunk: C, incarnation: u64, now: Instant) -> SendPlan {
        self.oldest_unsent.get_or_insert(now);
        self.episode_end_unsent |= chunk.ends_episode();
        self.backlog.push(chunk, incarnation);
        self.poll(now)
    }

    /// S12: from now on, send what is held without waiting for a full batch.
    pub fn drain(&mut self) {
        self.draining = true;
    }

    /// The call to start now, if any: none while one is in flight, during a
    /// back-off, after a final refusal, or before a batch is due.
    pub fn poll(&mut self, now: Instant) -> SendPlan {
        if self.refused || self.in_flight.is_some() || self.backlog.is_empty() {
            return SendPlan::Idle;
        }
        let retry = match self.next_try {
            Some(at) if now < at => return SendPlan::Idle,
            Some(_) => true,
            None => false,
        };
        let rules = self.backlog.rules;
        let due = retry
            || self.draining
            || self.episode_end_unsent
            || self.backlog.len() >= rules.max_call_chunks
            || self.oldest_unsent.is_some_and(|at| now.saturating_duration_since(at) >= rules.batch_wait);
        if !due {
            return SendPlan::Idle;
        }
        let count = self.backlog.len().min(rules.max_call_chunks);
        self.in_flight = Some(count);
        self.next_try = None;
        // What the call leaves behind waits for the next one.
        let rest = self.backlog.held.range(count..);
        self.episode_end_unsent = rest.clone().any(Held::ends_episode);
        self.oldest_unsent = (rest.len() > 0).then_some(now);
        SendPlan::Send { range: 0..count, resend: retry.then_some(Resend::Retry) }
    }

    /// S2: the call in flight was answered: its chunks are durable (or refused
    /// for their content, which the replay counts; sending them again cannot
    /// change that). Returns how many it confirmed.
    pub fn call_succeeded(&mut self, reuse: impl FnMut(C)) -> usize {
        let Some(count) = self.in_flight.take() else { return 0 };
        self.backoff = self.backlog.rules.backoff_start;
        self.backlog.release_front(count, reuse)
    }

    /// S10, S11: the call in flight failed at `now`. A transient failure keeps
    /// every chunk and retries after the back-off (doubling up to
    /// `backoff_max`); a final one stops sending. Returns the pause.
    pub fn call_failed(&mut self, failure: CallFailure, now: Instant) -> Option<Duration> {
        self.in_flight = None;
        if failure == CallFailure::Final {
            self.refused = true;
            return None;
        }
        let pause = self.backoff;
        self.next_try = Some(now + pause);
        self.backoff = (self.backoff * 2).min(self.backlog.rules.backoff_max);
        Some(pause)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chunk as the core sees it.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    struct Chunk {
        sequence: u64,
        ends: bool,
    }

    impl Held for Chunk {
        fn sequence(&self) -> u64 {
            self.sequence
        }
        fn ends_episode(&self) -> bool {
            self.ends
        }
    }

    const ACTOR: u32 = 7;
    const INCARNATION: u64 = 0xfeed;

    fn chunk(sequence: u64) -> Chunk {
        Chunk { sequence, ends: false }
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn send(range: Range<usize>) -> SendPlan {
        SendPlan::Send { range, resend: None }
    }

    fn streaming(t0: Instant) -> Streaming<Chunk> {
        Streaming::new(ACTOR, SenderRules::default(), t0)
    }

    /// Offers chunk `sequence` and reports the plan wholly delivered.
    fn offer_delivered(sender: &mut Streaming<Chunk>, sequence: u64, now: Instant) {
        let plan = sender.offer(chunk(sequence), INCARNATION, now);
        let SendPlan::Send { range, .. } = plan else { panic!("{plan:?}") };
        sender.delivered(range.clone(), range.len());
    }

    fn held(backlog: &Backlog<Chunk>) -> Vec<u64> {
        backlog.iter().map(|c| c.sequence).collect()
    }

    #[test]
    fn s2_a_receipt_confirms_every_chunk_up_to_its_sequence() {
        let t0 = Instant::now();
        let mut sender = streaming(t0);
        for s in 0..5 {
            offer_delivered(&mut sender, s, t0);
        }
        let mut reused = Vec::new();
        assert_eq!(sender.receipt(ACTOR, INCARNATION, 2, t0, |c| reused.push(c.sequence)), 3);
        assert_eq!(reused, [0, 1, 2], "the confirmed chunks come back for reuse, oldest first");
        assert_eq!(held(sender.backlog()), [3, 4]);
        assert!(!sender.backlog().all_confirmed());
        // A late receipt with a lower sequence confirms nothing new.
        assert_eq!(sender.receipt(ACTOR, INCARNATION, 1, t0, drop), 0);
        assert_eq!(sender.backlog().acknowledged(), Some(2));
        sender.receipt(ACTOR, INCARNATION, 4, t0, drop);
        assert!(sender.backlog().all_confirmed() && sender.backlog().is_empty());
    }

    #[test]
    fn s3_nothing_is_forgotten_before_it_is_confirmed() {
        let t0 = Instant::now();
        let mut sender = streaming(t0);
        for s in 0..3 {
            offer_delivered(&mut sender, s, t0);
        }
        // Delivered into a queue is not durable: all three stay held.
        assert_eq!(held(sender.backlog()), [0, 1, 2]);
        let mut batched = Batched::new(ACTOR, SenderRules::default());
        batched.offer(chunk(0), INCARNATION, t0);
        batched.call_failed(CallFailure::Transient, t0);
        assert_eq!(held(batched.backlog()), [0], "a failed call keeps its chunks");
    }

    #[test]
    fn s4_a_full_backlog_waits_then_gives_up_after_the_confirm_timeout() {
        let t0 = Instant::now();
        let rules = SenderRules { max_unconfirmed: 3, confirm_timeout: ms(500), ..SenderRules::default() };
        let mut sender = Streaming::new(ACTOR, rules, t0);
        for s in 0..3 {
            assert_eq!(sender.room(t0), Room::Yes);
            offer_delivered(&mut sender, s, t0);
        }
        assert_eq!(sender.room(t0), Room::Wait);
        assert_eq!(sender.room(t0 + ms(499)), Room::Wait);
        assert_eq!(sender.room(t0 + ms(500)), Room::GiveUp { chunks: 3, waited: ms(500) });
        // A confirmation makes room, and the wait starts again.
        sender.receipt(ACTOR, INCARNATION, 0, t0 + ms(600), drop);
        assert_eq!(sender.room(t0 + ms(600)), Room::Yes);
        offer_delivered(&mut sender, 3, t0 + ms(600));
        assert_eq!(sender.room(t0 + ms(1000)), Room::Wait, "the timeout counts from the backlog filling again");
    }

    #[test]
    fn s5_silence_sends_the_whole_backlog_again_in_order() {
        let t0 = Instant::now();
        let mut sender = streaming(t0);
        offer_delivered(&mut sender, 0, t0);
        offer_delivered(&mut sender, 1, t0 + ms(10));
        assert_eq!(sender.poll(t0 + ms(999)), SendPlan::Idle);
        let plan = sender.poll(t0 + ms(1000));
        assert_eq!(plan, SendPlan::Send { range: 0..2, resend: Some(Resend::Silence) });
        sender.delivered(0..2, 2);
        // The silence clock restarted: no second re-send at once.
        assert_eq!(sender.poll(t0 + ms(1500)), SendPlan::Idle);
        // A receipt is progress: the clock restarts from it.
        offer_delivered(&mut sender, 2, t0 + ms(1600));
        sender.receipt(ACTOR, INCARNATION, 0, t0 + ms(1900), drop);
        assert_eq!(sender.poll(t0 + ms(2800)), SendPlan::Idle);
        assert!(matches!(sender.poll(t0 + ms(2900)), SendPlan::Send { range, .. } if range == (0..2)));
        // Nothing held: silence is no reason to send.
        let mut idle = streaming(t0);
        assert_eq!(idle.poll(t0 + Duration::from_secs(60)), SendPlan::Idle);
    }

    #[test]
    fn s6_after_a_failed_send_newer_chunks_wait_for_the_backlog() {
        let t0 = Instant::now();
        let mut sender = streaming(t0);
        offer_delivered(&mut sender, 0, t0);
        // Chunk 1 reached no replay.
        assert_eq!(sender.offer(chunk(1), INCARNATION, t0), send(1..2));
        sender.delivered(1..2, 0);
        assert!(sender.recovering());
        // Chunk 2 must not overtake chunk 1: it is held, not sent.
        assert_eq!(sender.offer(chunk(2), INCARNATION, t0), SendPlan::Idle);
        // The re-send starts at the oldest unconfirmed chunk, and only a whole
        // delivery of the backlog ends recovery.
        let SendPlan::Send { range, .. } = sender.poll(t0 + ms(1000)) else { panic!("a re-send") };
        assert_eq!(range, 0..3);
        sender.delivered(range.clone(), 2);
        assert!(sender.recovering(), "chunk 2 still undelivered");
        let SendPlan::Send { range, .. } = sender.poll(t0 + ms(2000)) else { panic!("a re-send") };
        sender.delivered(range, 3);
        assert!(!sender.recovering());
        assert_eq!(sender.offer(chunk(3), INCARNATION, t0 + ms(2000)), send(3..4));
    }

    #[test]
    fn s7_a_new_replay_gets_the_backlog_before_any_newer_chunk() {
        let t0 = Instant::now();
        let mut sender = streaming(t0);
        offer_delivered(&mut sender, 0, t0);
        offer_delivered(&mut sender, 1, t0);
        sender.receipt(ACTOR, INCARNATION, 0, t0, drop);
        assert_eq!(sender.peer_appeared(), SendPlan::Send { range: 0..1, resend: Some(Resend::PeerAppeared) });
        sender.delivered(0..1, 1);
        // Then the newer chunk, right behind it.
        assert_eq!(sender.offer(chunk(2), INCARNATION, t0), send(1..2));
        let mut empty = streaming(t0);
        assert_eq!(empty.peer_appeared(), SendPlan::Idle, "nothing held, nothing to re-send");
    }

    #[test]
    fn s8_receipts_for_another_actor_or_incarnation_confirm_nothing() {
        let t0 = Instant::now();
        let mut sender = streaming(t0);
        offer_delivered(&mut sender, 0, t0);
        assert_eq!(sender.receipt(ACTOR + 1, INCARNATION, 5, t0, drop), 0, "another actor's receipt");
        assert_eq!(sender.receipt(ACTOR, INCARNATION + 1, 5, t0, drop), 0, "a previous process's receipt");
        assert_eq!(sender.backlog().acknowledged(), None);
        assert_eq!(held(sender.backlog()), [0]);
    }

    #[test]
    fn s9_calls_carry_at_most_max_call_chunks_oldest_first_one_at_a_time() {
        let t0 = Instant::now();
        let rules = SenderRules { max_call_chunks: 4, ..SenderRules::default() };
        let mut sender = Batched::new(ACTOR, rules);
        for s in 0..3 {
            assert_eq!(sender.offer(chunk(s), INCARNATION, t0), SendPlan::Idle, "a partial batch waits");
        }
        assert_eq!(sender.offer(chunk(3), INCARNATION, t0), send(0..4), "a full batch goes at once");
        for s in 4..10 {
            assert_eq!(sender.offer(chunk(s), INCARNATION, t0), SendPlan::Idle, "one call in flight at a time");
        }
        assert_eq!(sender.call_succeeded(drop), 4);
        assert_eq!(sender.poll(t0), send(0..4), "the next call takes the oldest held chunks");
        assert_eq!(held(sender.backlog())[..4], [4, 5, 6, 7]);
        sender.call_succeeded(drop);
        // Two left: a partial batch, sent after batch_wait.
        assert_eq!(sender.poll(t0 + ms(49)), SendPlan::Idle);
        assert_eq!(sender.poll(t0 + ms(50)), send(0..2));
        sender.call_succeeded(drop);
        assert!(sender.backlog().all_confirmed());
        // An episode end sends its batch at once.
        assert_eq!(sender.offer(chunk(10), INCARNATION, t0), SendPlan::Idle);
        assert_eq!(sender.offer(Chunk { sequence: 11, ends: true }, INCARNATION, t0), send(0..2));
    }

    #[test]
    fn s10_a_failed_call_is_retried_whole_after_a_doubling_back_off() {
        let t0 = Instant::now();
        let mut sender = Batched::new(ACTOR, SenderRules::default());
        sender.offer(chunk(0), INCARNATION, t0);
        sender.offer(Chunk { sequence: 1, ends: true }, INCARNATION, t0);
        let mut now = t0;
        for pause in [100, 200, 400, 800, 1600, 2000, 2000] {
            assert_eq!(sender.call_failed(CallFailure::Transient, now), Some(ms(pause)));
            assert_eq!(sender.poll(now + ms(pause - 1)), SendPlan::Idle, "waits out the back-off");
            now += ms(pause);
            assert_eq!(sender.poll(now), SendPlan::Send { range: 0..2, resend: Some(Resend::Retry) });
        }
        // A success resets the back-off.
        sender.call_succeeded(drop);
        sender.offer(Chunk { sequence: 2, ends: true }, INCARNATION, now);
        assert_eq!(sender.call_failed(CallFailure::Transient, now), Some(ms(100)));
    }

    #[test]
    fn s11_a_final_refusal_stops_sending_and_keeps_the_chunks() {
        let t0 = Instant::now();
        let mut sender = Batched::new(ACTOR, SenderRules::default());
        sender.offer(Chunk { sequence: 0, ends: true }, INCARNATION, t0);
        assert_eq!(sender.call_failed(CallFailure::Final, t0), None);
        assert_eq!(sender.poll(t0 + Duration::from_secs(10)), SendPlan::Idle);
        assert_eq!(held(sender.backlog()), [0], "unconfirmed, so reported as such");
    }

    #[test]
    fn s12_draining_sends_a_partial_batch_at_once_and_all_confirmed_says_when_done() {
        let t0 = Instant::now();
        let mut sender = Batched::new(ACTOR, SenderRules::default());
        assert!(sender.backlog().all_confirmed(), "nothing offered");
        sender.offer(chunk(0), INCARNATION, t0);
        assert_eq!(sender.poll(t0), SendPlan::Idle);
        sender.drain();
        assert_eq!(sender.poll(t0), send(0..1));
        assert!(!sender.backlog().all_confirmed());
        sender.call_succeeded(drop);
        assert!(sender.backlog().all_confirmed());
    }
}
