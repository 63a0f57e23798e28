"""Writes MCAP segments as stride's recorder does (``replay/src/recorder.rs``), for
tests and for recording a dataset from Python actors without the stride binary.

Layout of a segment: header (profile ``""``, library ``stride …``), the schema
``stride.v1.Chunk`` (encoding ``protobuf``, data a binary FileDescriptorSet), a
``stride`` metadata record with the run id, one channel per (env, δt) table with
topic ``/stride/<env>/dt_<δt>`` (δt printed as Rust prints an f64) and metadata
``run_id``, ``env_id``, ``dt``, then one message per chunk (message sequence = the
chunk's, as ``u32``) in zstd-compressed MCAP chunks.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2
from mcap.writer import CompressionType, Writer

import offline_peers
from stride_actor.pb.stride.v1 import chunk_pb2


def descriptor_set() -> bytes:
    """The chunk message's FileDescriptorSet (the recorder's holds every stride
    file; readers need only this one)."""
    fds = descriptor_pb2.FileDescriptorSet()
    chunk_pb2.DESCRIPTOR.CopyToProto(fds.file.add())
    return fds.SerializeToString()


def from_actor_chunk(c: Any) -> chunk_pb2.Chunk:
    """A chunk with the fields of ``stride_actor.actor.Chunk`` plus ``actor_id`` and ``incarnation`` as the
    protobuf the replay records."""
    obs = np.asarray(c.obs, np.float32)
    act = np.asarray(c.act, np.float32)
    steps = int(np.asarray(c.reward).shape[0])
    final = np.zeros(0, np.float32) if c.final_obs is None else np.asarray(c.final_obs, np.float32).reshape(-1)
    obs_dim = int(obs.shape[1]) if steps else int(final.size)
    return chunk_pb2.Chunk(
        schema_version=2,
        incarnation=c.incarnation,
        actor_id=c.actor_id,
        sequence=c.sequence,
        episode_id=c.episode_id,
        first_step=c.first_step,
        env_id=c.env_id,
        dt=c.dt,
        obs_dim=obs_dim,
        act_dim=int(act.shape[1]) if act.ndim == 2 else int(act.size // max(steps, 1)),
        step_count=steps,
        episode_start=bool(c.episode_start),
        terminal=bool(c.terminal),
        truncated=bool(c.truncated),
        obs=obs.reshape(-1).tolist(),
        act=act.reshape(-1).tolist(),
        reward=np.asarray(c.reward, np.float32).reshape(-1).tolist(),
        final_obs=final.tolist(),
    )


def write_segment(
    path: Path,
    chunks: Iterable[chunk_pb2.Chunk],
    run_id: str,
    chunk_size: int = 1 << 20,
    library: str = "stride 0.1.0 (bench/peers/stride_mcap.py)",
) -> int:
    """Writes one segment holding `chunks` in order; returns the message count."""
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with path.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="", library=library)
        schema = w.register_schema(offline_peers.CHUNK_MESSAGE_NAME, "protobuf", descriptor_set())
        w.add_metadata("stride", {"run_id": run_id})
        channels: dict[tuple[str, float], int] = {}
        for c in chunks:
            key = (c.env_id, c.dt)
            if key not in channels:
                dt = offline_peers.rust_float(c.dt)
                meta = {"run_id": run_id, "env_id": c.env_id, "dt": dt}
                channels[key] = w.register_channel(f"/stride/{c.env_id}/dt_{dt}", "protobuf", schema, meta)
            now = time.time_ns()
            w.add_message(
                channels[key],
                log_time=now,
                data=c.SerializeToString(),
                publish_time=now,
                sequence=c.sequence & 0xFFFFFFFF,
            )
            n += 1
        w.finish()
    return n
