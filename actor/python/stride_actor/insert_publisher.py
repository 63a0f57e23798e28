"""Publishes chunks to a replay on another host over gRPC ``Insert``, with the same
guarantee as the iceoryx2 path and as the Rust ``InsertPublisher``
(``actor/src/insert_publisher.rs``): nothing the replay has not made durable is
forgotten.

Chunks are kept until an ``Insert`` reply covers them (the replay answers only once
every chunk of the call is durable). A call starts when :data:`BATCH_CHUNKS` chunks
wait, at an episode end, or after :data:`BATCH_WAIT`, and runs in the background
while the actor steps on (one call at a time, so chunks arrive in order); a failed
call (replay down, restarting, not durable in time) is retried with the whole
unconfirmed backlog after a back-off of 100 ms doubling to 2 s, on a fresh channel; a
restarted replay (``--resume``) drops the chunks it already holds as duplicates.
``https://`` addresses speak TLS, verified against ``tls_ca`` (:mod:`stride_actor.channel`).

Chunks are encoded once, when published (:func:`encode`): the scalar fields by
protobuf, the four float arrays appended as packed fields straight from the arrays'
bytes (protobuf's wire format for ``repeated float`` is the little-endian floats
themselves), because converting them to Python floats for protobuf cost up to 30 %
of a door-open step (docs/BENCHMARKS.md). The call sends those bytes as they are.

Layout
------
- :class:`InsertPublisher` — the backlog, the calls and the retries.
- :func:`encode` — a :class:`~stride_actor.chunk_layout.Chunk` as ``stride.v1.Chunk`` bytes.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import grpc
import numpy as np

from .channel import Endpoint
from .chunk_layout import CHUNK_SCHEMA_VERSION, Chunk
from .pb.stride.v1 import chunk_pb2, replay_pb2

log = logging.getLogger("stride_actor.insert")

BATCH_CHUNKS = 64
BATCH_WAIT = 0.05
BACKOFF_START = 0.1
BACKOFF_MAX = 2.0
CALL_TIMEOUT = 15.0
MAX_UNCONFIRMED = 4096
MAX_CALL_CHUNKS = 64  # S9 in docs/PROTOCOL.md


INSERT_METHOD = "/stride.v1.ReplayService/Insert"
# Field numbers of the float arrays in proto/proto/stride/v1/chunk.proto.
OBS, ACT, REWARD, FINAL_OBS = 14, 15, 16, 17


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte = n & 0x7F
        n >>= 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _packed_floats(field: int, values: np.ndarray) -> bytes:
    """A packed ``repeated float`` field: tag (wire type 2), byte length, the floats."""
    data = np.ascontiguousarray(values, dtype="<f4").tobytes()
    if not data:
        return b""
    return _varint(field << 3 | 2) + _varint(len(data)) + data


def encode(chunk: Chunk) -> bytes:
    """The wire bytes of `chunk` as ``stride.v1.Chunk``."""
    head = chunk_pb2.Chunk(
        schema_version=CHUNK_SCHEMA_VERSION,
        actor_id=chunk.actor_id,
        incarnation=chunk.incarnation,
        sequence=chunk.sequence,
        episode_id=chunk.episode_id,
        first_step=chunk.first_step,
        env_id=chunk.env_id,
        dt=chunk.dt,
        obs_dim=chunk.obs_dim,
        act_dim=chunk.act_dim,
        step_count=chunk.step_count,
        episode_start=chunk.episode_start,
        terminal=chunk.terminal,
        truncated=chunk.truncated,
    )
    parts = [
        head.SerializeToString(),
        _packed_floats(OBS, chunk.obs),
        _packed_floats(ACT, chunk.act),
        _packed_floats(REWARD, chunk.reward),
    ]
    if chunk.final_obs is not None and (chunk.terminal or chunk.truncated):
        parts.append(_packed_floats(FINAL_OBS, chunk.final_obs))
    return b"".join(parts)


@dataclass
class InsertStats:
    chunks: int = 0
    calls: int = 0
    failed_calls: int = 0
    accepted: int = 0
    duplicates: int = 0
    rejected: int = 0


class InsertRejected(Exception):
    """The replay refused chunks (bad input): they are not stored and not retried."""


class InsertPublisher:
    """One actor's connection to a remote replay: ``http://host:port`` (or ``host:port``),
    or ``https://host:port`` verified against the PEM CA ``tls_ca`` (see
    :class:`~stride_actor.channel.Endpoint`, which a bad address or CA raises from)."""

    def __init__(
        self,
        addr: str | Endpoint,
        token: str | None = None,
        stop: threading.Event | None = None,
        tls_ca: str | None = None,
    ):
        self.endpoint = addr if isinstance(addr, Endpoint) else Endpoint(addr, tls_ca)
        self.metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self.stop = stop or threading.Event()
        self.stats = InsertStats()
        self.last_error = ""
        self._backlog: list[bytes] = []
        self._oldest: float | None = None
        self._backoff = BACKOFF_START
        self._next_try = 0.0
        self._channel: grpc.Channel | None = None
        self._stub = None
        self._inflight = None

    @property
    def unconfirmed(self) -> int:
        """Chunks no Insert reply has covered yet."""
        return len(self._backlog)

    def publish(self, chunk: Chunk) -> None:
        """Queues `chunk`; starts a call with the backlog when it is full, at an episode
        end, or after BATCH_WAIT, unless one is in flight. Blocks (retrying) while
        MAX_UNCONFIRMED chunks wait."""
        # The oldest chunk no call carries yet: a call in flight took the ones before it.
        if self._oldest is None:
            self._oldest = time.monotonic()
        self._backlog.append(encode(chunk))
        self.stats.chunks += 1
        self._poll(block=False)
        due = len(self._backlog) >= BATCH_CHUNKS or chunk.terminal or chunk.truncated
        due = due or (self._oldest is not None and time.monotonic() - self._oldest >= BATCH_WAIT)
        if due:
            self._start_call()
        while len(self._backlog) >= MAX_UNCONFIRMED and not self.stop.is_set():
            self._start_call()
            self._poll(block=True)

    def flush(self, timeout: float) -> bool:
        """Sends until the replay confirmed every chunk; False on timeout. A stopped
        actor still gets its `timeout` (the caller gives a short one after a stop)."""
        deadline = time.monotonic() + timeout
        while self._backlog:
            if time.monotonic() >= deadline:
                log.warning("replay did not confirm %d chunks: %s", len(self._backlog), self.last_error)
                return False
            self._start_call()
            self._poll(block=True)
        return True

    def _connect(self):
        if self._stub is None:
            self._channel = self.endpoint.channel()
            # The requests are already encoded: sent as they are.
            self._stub = self._channel.stream_unary(
                INSERT_METHOD,
                request_serializer=lambda data: data,
                response_deserializer=replay_pb2.InsertAck.FromString,
            )
        return self._stub

    def _start_call(self) -> None:
        """One call at a time, in the background (the replay answers once the chunks
        are durable, and stepping goes on meanwhile); chunks stay in the backlog until
        its reply covers them, so a failed call sends them again, in order."""
        if self._inflight is not None or not self._backlog:
            return
        wait = self._next_try - time.monotonic()
        if wait > 0:
            time.sleep(min(wait, 0.05))
            return
        part = self._backlog[:MAX_CALL_CHUNKS]
        future = self._connect().future(iter(part), timeout=CALL_TIMEOUT, metadata=self.metadata)
        self._inflight = (future, len(part))
        self._oldest = None

    def _poll(self, block: bool) -> None:
        """Takes the in-flight call's reply if it has come (waits briefly with `block`)."""
        if self._inflight is None:
            return
        future, count = self._inflight
        if not future.done():
            if not block:
                return
            try:
                future.result(timeout=0.05)
            except grpc.FutureTimeoutError:
                return
            except grpc.RpcError:
                pass
        self._inflight = None
        try:
            ack = future.result()
        except grpc.RpcError as e:
            code = e.code() if hasattr(e, "code") else None
            self.stats.failed_calls += 1
            self.last_error = f"{code}: {self.endpoint.explain(e.details() if hasattr(e, 'details') else str(e))}"
            if code in (grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.PERMISSION_DENIED):
                raise InsertRejected(self.last_error) from e
            log.warning("Insert failed, retrying the %d unconfirmed chunks: %s", len(self._backlog), self.last_error)
            self._next_try = time.monotonic() + self._backoff
            self._backoff = min(self._backoff * 2, BACKOFF_MAX)
            if self._channel is not None:
                self._channel.close()
            self._channel, self._stub = None, None
            return
        self.stats.calls += 1
        self.stats.accepted += ack.accepted
        self.stats.duplicates += ack.duplicates
        self.stats.rejected += ack.rejected
        del self._backlog[:count]
        self._backoff = BACKOFF_START
        if ack.rejected:
            # Refused chunks are counted by the replay and never stored; sending them
            # again cannot change that.
            log.warning("replay rejected %d chunks: %s", ack.rejected, ack.first_error)
            self.last_error = ack.first_error

    def close(self) -> None:
        if self._channel is not None:
            self._channel.close()
