"""Test chunks, written as stride's recorder writes them (``stride_mcap.write_segment``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import stride_mcap
from stride_actor.pb.stride.v1 import chunk_pb2


@dataclasses.dataclass
class C:
    """One chunk to write (arrays row-major; ``final_obs`` only on an episode end)."""

    actor_id: int
    sequence: int
    episode_id: int
    first_step: int
    obs: np.ndarray
    act: np.ndarray
    reward: np.ndarray
    env_id: str = "door-open"
    dt: float = 0.0125
    start: bool = False
    terminal: bool = False
    truncated: bool = False
    final_obs: np.ndarray | None = None
    incarnation: int = 1

    @property
    def episode_start(self) -> bool:
        return self.start

    def proto(self) -> chunk_pb2.Chunk:
        # The same conversion a Python actor's chunk gets (one builder for both).
        return stride_mcap.from_actor_chunk(self)


def write(path: Path, chunks: Sequence[C], run_id: str = "run-a", chunk_size: int = 1 << 20) -> Path:
    """One segment with `chunks` in order, as stride's recorder writes it."""
    stride_mcap.write_segment(path, [c.proto() for c in chunks], run_id, chunk_size)
    return path


def episode_chunks(
    actor_id: int,
    first_sequence: int,
    episode_id: int,
    obs: np.ndarray,
    act: np.ndarray,
    reward: np.ndarray,
    final_obs: np.ndarray,
    chunk_steps: int,
    dt: float,
    env_id: str = "door-open",
    terminal: bool = False,
) -> list[C]:
    """A whole episode cut into chunks as ``stride_actor.actor.run_actor`` cuts it."""
    out, steps = [], int(reward.shape[0])
    for i, lo in enumerate(range(0, steps, chunk_steps)):
        hi = min(lo + chunk_steps, steps)
        last = hi == steps
        out.append(
            C(
                actor_id,
                first_sequence + i,
                episode_id,
                lo,
                obs[lo:hi],
                act[lo:hi],
                reward[lo:hi],
                env_id=env_id,
                dt=dt,
                start=lo == 0,
                terminal=last and terminal,
                truncated=last and not terminal,
                final_obs=final_obs if last else None,
            )
        )
    return out
