"""Publishes chunks zero-copy over iceoryx2 to a replay on the same host, with the
zero-loss protocol of the Rust actors (``actor/src/chunk_publisher.rs``).

The services are opened with exactly the QoS of ``stride_proto::chunk_channel``
(iceoryx2 refuses a service whose settings differ from its creator's): many
publishers, subscriber buffer 64, no history, safe overflow off; receipts on their
own service; a "chunks ready" event that wakes the replay.

The protocol, as in Rust:

- every chunk is kept until a replay receipt (``ChunkAck``) for this actor covers
  its sequence; at most :data:`MAX_UNCONFIRMED` wait, beyond that publishing waits
  for receipts (back-pressure);
- a send that reached no subscriber while one exists (its queue is full) is sent
  again after :data:`RESEND_PAUSE`; a send that finds no room for
  :data:`STALL_DISCARD` (a killed replay's queue) is given up: dead nodes are
  removed and the chunk stays kept;
- no receipt for :data:`RESEND_AFTER` while chunks wait: dead nodes are removed and
  every unconfirmed chunk is sent again in order (a restarted replay drops those it
  holds as duplicates); newer chunks are only kept, not sent, until that backlog is
  delivered, so the replay never sees a chunk before an older one;
- "delivered" only means a queue took the chunk, and a killed replay's queue keeps
  taking them until its node is removed, so silence starts that recovery too, and a
  replay node that was not alive at the previous publish (a restarted replay, which
  holds none of the unconfirmed chunks) gets the whole backlog, in order, before
  any newer chunk. (The Rust actor watches the chunk service's subscriber ports;
  the Python binding lists only their number, so this one watches the alive nodes
  named :data:`REPLAY_NODE_NAME`; another replay starting on the host makes it
  re-send its backlog too, which its own replay drops as duplicates.)
- :meth:`ShmPublisher.wait_for_receipt` before exit: iceoryx2 drops the samples a
  subscriber never opened once their publisher is gone.

One difference, because of the Python binding: iceoryx2 0.10's Python API has
``BackpressureStrategy.RetryUntilDelivered`` but no back-pressure *handler* (the Rust
actor's interruptible, time-bounded retry inside ``send``). Blocking inside ``send``
with no way out would hang the actor forever on a killed replay's full queue, so
this publisher uses ``DiscardData`` — ``send`` then returns 0 receivers when the
queue is full, nothing is lost — and does the bounded, interruptible retry itself.

Layout
------
- :class:`ChannelNames` — service names under one prefix.
- :class:`ShmPublisher` — ``publish``, ``wait_for_subscriber``, ``wait_for_receipt``.
- :class:`PublisherStats` — counters.
"""

from __future__ import annotations

import collections
import ctypes
import logging
import os
import threading
import time
from dataclasses import dataclass

import iceoryx2 as iox2
import numpy as np

from .chunk_layout import PROCESS_INCARNATION, ChunkAck, ChunkHeader, Chunk

log = logging.getLogger("stride_actor.shm")

# QoS of stride_proto::chunk_channel: keep in step with proto/src/chunk_channel.rs.
MAX_PUBLISHERS = 64
MAX_SUBSCRIBERS = 4
SUBSCRIBER_BUFFER = 64
MAX_NODES = MAX_PUBLISHERS + MAX_SUBSCRIBERS + 8
ACK_BUFFER = 8

MAX_UNCONFIRMED = 4096
RESEND_AFTER = 1.0
#: The iceoryx2 node name of a stride replay (``replay/src/shm_ingest.rs``).
REPLAY_NODE_NAME = "stride-replay"
#: Longest time between two listings of the iceoryx2 nodes, seconds.
NODE_RELIST = 0.1
STALL_DISCARD = 1.0
RESEND_PAUSE = 0.001
RECEIPT_POLL = 0.001
DEFAULT_CONFIRM_TIMEOUT = 30.0
NOTIFY_INTERVAL = 0.001


class ActorInterrupted(Exception):
    """Publishing was stopped by the actor's stop flag."""


class Unconfirmed(Exception):
    """Too many chunks waited for receipts for too long."""


@dataclass(frozen=True)
class ChannelNames:
    """Service names of one stride data plane (``stride_proto::ChannelNames``)."""

    chunks: str
    ready: str
    acks: str

    @classmethod
    def new(cls, prefix: str) -> "ChannelNames":
        return cls(f"{prefix}/chunks", f"{prefix}/chunks_ready", f"{prefix}/chunk_acks")


@dataclass
class PublisherStats:
    chunks_sent: int = 0
    chunks_unreceived: int = 0
    stalled_sends: int = 0
    resends: int = 0
    resent_unconfirmed: int = 0
    notifications: int = 0


class ShmPublisher:
    """One actor's iceoryx2 connection to the replay."""

    def __init__(self, actor_id: int, service_prefix: str, max_payload_len: int, stop: threading.Event | None = None):
        self.actor_id = actor_id
        self.names = ChannelNames.new(service_prefix)
        self.stop = stop or threading.Event()
        self.stats = PublisherStats()
        self.confirm_timeout = DEFAULT_CONFIRM_TIMEOUT
        iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
        self._node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(f"stride-actor-{actor_id}"))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        self._remove_dead_nodes()
        self._chunks = (
            self._node.service_builder(iox2.ServiceName.new(self.names.chunks))
            .publish_subscribe(iox2.Slice[ctypes.c_float])
            .user_header(ChunkHeader)
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
            .history_size(0)
            .enable_safe_overflow(False)
            .open_or_create()
        )
        ready = (
            self._node.service_builder(iox2.ServiceName.new(self.names.ready))
            .event()
            .max_notifiers(MAX_PUBLISHERS)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
        )
        acks = (
            self._node.service_builder(iox2.ServiceName.new(self.names.acks))
            .publish_subscribe(ChunkAck)
            .max_publishers(MAX_SUBSCRIBERS)
            .max_subscribers(MAX_PUBLISHERS)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(ACK_BUFFER)
            .history_size(0)
            .enable_safe_overflow(True)
            .open_or_create()
        )
        self._ready, self._acks = ready, acks
        self._receipts = acks.subscriber_builder().create()
        self._publisher = (
            self._chunks.publisher_builder()
            .initial_max_slice_len(max(1, max_payload_len))
            .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
            .backpressure_strategy(iox2.BackpressureStrategy.DiscardData)
            .create()
        )
        self._notifier = ready.notifier_builder().create()
        self._unconfirmed: collections.deque[tuple[ChunkHeader, np.ndarray]] = collections.deque()
        self._last_sequence: int | None = None
        self.acknowledged: int | None = None
        self._last_progress = time.monotonic()
        self._last_notify = 0.0
        self._notify_pending = False
        self._recovering = False
        self._known_replays: set[int] = set()
        # Listing the nodes costs about half a millisecond; the node directory's
        # mtime (a stat) says when a listing can have changed. Its resolution is
        # coarse and a node's files appear one after the other, so the nodes are
        # listed again at least every NODE_RELIST seconds, and whenever the
        # subscriber count rises.
        self._nodes_dir = self._node.config.global_cfg.node_dir.to_string()
        self._nodes_dir_mtime: int | None = None
        self._listed_at = 0.0
        self._subscribers_seen = 0

    @property
    def unconfirmed(self) -> int:
        """Chunks kept until a receipt covers them."""
        return len(self._unconfirmed)

    # -- connections -------------------------------------------------------------

    def subscriber_count(self) -> int:
        return int(self._chunks.dynamic_config.number_of_subscribers)

    def wait_for_subscriber(self, timeout: float) -> bool:
        """Waits until a replay subscribes; False on timeout or stop."""
        deadline = time.monotonic() + timeout
        while self.subscriber_count() == 0:
            if self.stop.is_set() or time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def _replay_nodes(self) -> set[int]:
        """Ids of the alive iceoryx2 nodes named like a replay."""
        try:
            states = iox2.Node.list(iox2.ServiceType.Ipc, self._node.config)
        except Exception:  # a listing that fails changes nothing
            return self._known_replays
        ids = set()
        for state in states:
            if isinstance(state, iox2.NodeState.Alive):
                view = state._0
                if view.details is not None and view.details.name.as_str() == REPLAY_NODE_NAME:
                    ids.add(view.id.value)
        return ids

    def _replay_appeared(self) -> bool:
        """Whether a replay node appeared since the last call; remembers the current ones."""
        try:
            mtime: int | None = os.stat(self._nodes_dir).st_mtime_ns
        except OSError:
            mtime = None
        subscribers = self.subscriber_count()
        rose = subscribers > self._subscribers_seen
        self._subscribers_seen = subscribers
        at = time.monotonic()
        if mtime is not None and mtime == self._nodes_dir_mtime and not rose and at - self._listed_at < NODE_RELIST:
            return False
        self._nodes_dir_mtime, self._listed_at = mtime, at
        now = self._replay_nodes()
        appeared = bool(now - self._known_replays)
        self._known_replays = now
        return appeared

    def _remove_dead_nodes(self) -> None:
        state = self._node.try_cleanup_dead_nodes()
        cleaned = getattr(state, "cleanups", 0)
        if cleaned:
            log.warning("removed dead iceoryx2 nodes (a replay that stopped without closing): %s", cleaned)

    # -- publishing --------------------------------------------------------------

    def publish(self, chunk: Chunk) -> None:
        """Sends `chunk` (kept until a receipt covers it)."""
        self.publish_raw(chunk.header(), chunk.payload())

    def publish_raw(self, header: ChunkHeader, payload: np.ndarray) -> None:
        """Sends a header and payload as given: tests use it for deliberately broken chunks."""
        payload = np.ascontiguousarray(payload, dtype=np.float32)
        self._wait_for_room()
        # A replay that started since the last publish gets the backlog first, in order.
        if self._replay_appeared() and self._unconfirmed:
            self._recovering = True
            self._resend_unconfirmed()
        if not self._recovering and not self._deliver(header, payload):
            self._recovering = True
        if not self._unconfirmed:
            self._last_progress = time.monotonic()
        self._unconfirmed.append((header, payload))
        self.stats.chunks_sent += 1
        seq = int(header.sequence)
        self._last_sequence = seq if self._last_sequence is None else max(self._last_sequence, seq)
        self._take_receipts()
        self._resend_if_silent()
        self._notify_pending = True
        if time.monotonic() - self._last_notify >= NOTIFY_INTERVAL or header.flags & 6:
            self._notify()

    def _send_once(self, header: ChunkHeader, payload: np.ndarray) -> int:
        sample = self._publisher.loan_slice_uninit(int(payload.shape[0]))
        ctypes.memmove(sample.user_header_ptr, ctypes.addressof(header), ctypes.sizeof(ChunkHeader))
        if payload.shape[0]:
            ctypes.memmove(sample.payload_ptr, payload.ctypes.data, payload.nbytes)
        return int(sample.assume_init().send())

    def _deliver(self, header: ChunkHeader, payload: np.ndarray) -> bool:
        """Sends until a subscriber takes it; False if nobody did (none connected, or
        a queue nobody drains for STALL_DISCARD)."""
        since = None
        while True:
            if self._send_once(header, payload) > 0:
                return True
            if self.subscriber_count() == 0:
                self.stats.chunks_unreceived += 1
                return False
            # A full queue: iceoryx2 discarded the sample (DiscardData), so sending it
            # again cannot duplicate it. This is the back-pressure wait.
            if self.stop.is_set():
                raise ActorInterrupted()
            now = time.monotonic()
            since = since or now
            if now - since >= STALL_DISCARD:
                self.stats.stalled_sends += 1
                self._remove_dead_nodes()
                return False
            self.stats.resends += 1
            if self.stats.resends % 1000 == 1:
                log.warning(
                    "replay subscribed but not receiving, actor waiting (actor_id=%d seq=%d)",
                    self.actor_id,
                    header.sequence,
                )
            time.sleep(RESEND_PAUSE)

    def _resend_if_silent(self) -> None:
        if not self._unconfirmed or time.monotonic() - self._last_progress < RESEND_AFTER:
            return
        self._last_progress = time.monotonic()
        # Chunks a queue took may have died with the replay: newer ones are only
        # kept until the backlog has been re-sent, in order.
        self._recovering = True
        self._remove_dead_nodes()
        self._resend_unconfirmed()

    def _resend_unconfirmed(self) -> None:
        """Sends every unconfirmed chunk again, oldest first (nothing without a
        subscriber); recovery ends once the whole backlog was delivered."""
        if self.subscriber_count() == 0:
            return
        log.warning(
            "no receipt for a while; sending the unconfirmed chunks again (actor_id=%d chunks=%d first=%d)",
            self.actor_id,
            len(self._unconfirmed),
            self._unconfirmed[0][0].sequence,
        )
        delivered_all = True
        for header, payload in list(self._unconfirmed):
            if not self._deliver(header, payload):
                delivered_all = False
                break
            self.stats.resent_unconfirmed += 1
        self._recovering = not delivered_all
        self._notify()

    def _wait_for_room(self) -> None:
        start = time.monotonic()
        while len(self._unconfirmed) >= MAX_UNCONFIRMED:
            self._take_receipts()
            self._resend_if_silent()
            if self.stop.is_set():
                raise ActorInterrupted()
            if time.monotonic() - start >= self.confirm_timeout:
                raise Unconfirmed(f"{len(self._unconfirmed)} chunks unconfirmed after {self.confirm_timeout:.0f} s")
            self._notify()
            time.sleep(RECEIPT_POLL)

    def _take_receipts(self) -> None:
        while True:
            sample = self._receipts.receive()
            if sample is None:
                break
            ack = sample.payload().contents
            # Receipts for another process that used this actor id are not ours.
            if ack.actor_id == self.actor_id and int(ack.incarnation) == PROCESS_INCARNATION:
                seq = int(ack.highest_sequence)
                self.acknowledged = seq if self.acknowledged is None else max(self.acknowledged, seq)
            sample.delete()
        if self.acknowledged is None:
            return
        while self._unconfirmed and self._unconfirmed[0][0].sequence <= self.acknowledged:
            self._unconfirmed.popleft()
            self._last_progress = time.monotonic()

    def wait_for_receipt(self, timeout: float) -> bool:
        """Blocks until the replay's receipt covers the last chunk published; False on
        timeout (the chunks stay unconfirmed). A stopped actor still gets its `timeout`
        (the caller gives a short one after a stop)."""
        self.flush_notify()
        if self._last_sequence is None:
            return True
        start = time.monotonic()
        while True:
            self._take_receipts()
            try:
                self._resend_if_silent()
            except ActorInterrupted:
                log.warning("stopped while re-sending (actor_id=%d unconfirmed=%d)", self.actor_id, len(self._unconfirmed))
                return False
            if self.acknowledged is not None and self.acknowledged >= self._last_sequence:
                return True
            waited = time.monotonic() - start
            if waited >= timeout:
                log.warning(
                    "replay did not confirm the last chunks (actor_id=%d last=%d acknowledged=%s unconfirmed=%d)",
                    self.actor_id,
                    self._last_sequence,
                    self.acknowledged,
                    len(self._unconfirmed),
                )
                return False
            # Wake the replay: it re-sends every receipt when it finds nothing new.
            self._notify()
            time.sleep(RECEIPT_POLL)

    def flush_notify(self) -> None:
        if self._notify_pending:
            self._notify()

    def _notify(self) -> None:
        self._notifier.notify()
        self._last_notify = time.monotonic()
        self._notify_pending = False
        self.stats.notifications += 1

    def close(self) -> None:
        self.flush_notify()
        for port in (self._publisher, self._notifier, self._receipts):
            port.delete()
