"""The shared-memory layout of one trajectory chunk, as ``stride_proto::chunk_layout``
defines it in Rust (``proto/src/chunk_layout.rs`` is the owner; this module mirrors it
and ``tests/tests/python_actor.rs`` checks both agree on the wire).

An iceoryx2 sample is a :class:`ChunkHeader` (the service's user header) over an
``f32`` slice payload of column blocks::

    obs       step_count × obs_dim
    act       step_count × act_dim
    reward    step_count
    final_obs obs_dim            only when flags has TERMINAL or TRUNCATED

Layout
------
- :class:`ChunkHeader`, :class:`ChunkAck` — ``ctypes`` mirrors of the Rust ``#[repr(C)]``
  structs, with the iceoryx2 type names the Rust side registers.
- :class:`Chunk` — one chunk in numpy arrays, with :meth:`Chunk.payload` and
  :meth:`Chunk.header`.
- :data:`CHUNK_SCHEMA_VERSION`, :data:`ENV_ID_BYTES`, flag bits.
- :data:`PROCESS_INCARNATION` — this process's id in every chunk (schema 2).
"""

from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass

import numpy as np

CHUNK_SCHEMA_VERSION = 2
ENV_ID_BYTES = 32

# Random and non-zero, drawn once per process: the replay tells a re-sent chunk
# (same incarnation) from a restarted actor's (new incarnation) by it.
PROCESS_INCARNATION = int.from_bytes(os.urandom(8), "little") or 1

EPISODE_START = 1
TERMINAL = 2
TRUNCATED = 4


class ChunkHeader(ctypes.Structure):
    """``stride.v2.ChunkHeader``: 96 bytes, 8-byte aligned."""

    _fields_ = [
        ("schema_version", ctypes.c_uint32),
        ("actor_id", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("episode_id", ctypes.c_uint64),
        ("first_step", ctypes.c_uint64),
        ("dt", ctypes.c_double),
        ("env_id", ctypes.c_uint8 * ENV_ID_BYTES),
        ("obs_dim", ctypes.c_uint32),
        ("act_dim", ctypes.c_uint32),
        ("step_count", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("incarnation", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The name iceoryx2 compares with the Rust ``#[type_name]``."""
        return "stride.v2.ChunkHeader"


class ChunkAck(ctypes.Structure):
    """``stride.v2.ChunkAck``: the replay's receipt for one actor (incarnation)."""

    _fields_ = [
        ("actor_id", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("highest_sequence", ctypes.c_uint64),
        ("chunks", ctypes.c_uint64),
        ("incarnation", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The name iceoryx2 compares with the Rust ``#[type_name]``."""
        return "stride.v2.ChunkAck"


assert ctypes.sizeof(ChunkHeader) == 96, "layout change: bump CHUNK_SCHEMA_VERSION on both sides"
assert ctypes.sizeof(ChunkAck) == 32


def encode_env_id(name: str) -> bytes:
    """The header's zero-padded UTF-8 environment name; ``ValueError`` if it does not fit."""
    raw = name.encode("utf-8")
    if len(raw) > ENV_ID_BYTES or b"\0" in raw:
        raise ValueError(f"env_id: {name!r} must be at most {ENV_ID_BYTES} UTF-8 bytes without NUL")
    return raw.ljust(ENV_ID_BYTES, b"\0")


@dataclass
class Chunk:
    """A run of consecutive steps of one episode from one actor (``stride.v1.Chunk``)."""

    actor_id: int
    sequence: int
    episode_id: int
    first_step: int
    env_id: str
    dt: float
    obs: np.ndarray  # [steps, obs_dim] float32
    act: np.ndarray  # [steps, act_dim] float32
    reward: np.ndarray  # [steps] float32
    episode_start: bool
    terminal: bool = False
    truncated: bool = False
    final_obs: np.ndarray | None = None  # [obs_dim] when terminal or truncated
    incarnation: int = PROCESS_INCARNATION

    @property
    def step_count(self) -> int:
        return int(self.reward.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.obs.shape[1]) if self.obs.ndim == 2 else 0

    @property
    def act_dim(self) -> int:
        return int(self.act.shape[1]) if self.act.ndim == 2 else 0

    @property
    def flags(self) -> int:
        return (EPISODE_START if self.episode_start else 0) | (TERMINAL if self.terminal else 0) | (
            TRUNCATED if self.truncated else 0
        )

    def header(self) -> ChunkHeader:
        """The iceoryx2 user header of this chunk."""
        h = ChunkHeader()
        h.schema_version = CHUNK_SCHEMA_VERSION
        h.actor_id = self.actor_id
        h.sequence = self.sequence
        h.episode_id = self.episode_id
        h.first_step = self.first_step
        h.dt = self.dt
        ctypes.memmove(h.env_id, encode_env_id(self.env_id), ENV_ID_BYTES)
        h.obs_dim = self.obs_dim
        h.act_dim = self.act_dim
        h.step_count = self.step_count
        h.flags = self.flags
        h.incarnation = self.incarnation
        return h

    def payload(self) -> np.ndarray:
        """The column blocks as one contiguous float32 array."""
        parts = [self.obs.reshape(-1), self.act.reshape(-1), self.reward.reshape(-1)]
        if self.terminal or self.truncated:
            if self.final_obs is None:
                raise ValueError("final_obs: required when the chunk ends its episode")
            parts.append(self.final_obs.reshape(-1))
        return np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)
