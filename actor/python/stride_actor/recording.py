"""Stride recordings read from Python: the episodes of MCAP files, chunks joined in
step order, with each episode's record (``stride_proto::episode_record``, the JSON of
its first chunk).

Every message of a stride recording is a ``stride.v1.Chunk`` (protobuf, its schema
embedded). The recorder writes each accepted chunk exactly once, so joining chunks by
(actor, incarnation, episode) in file order gives the episodes a replay would serve.

Layout
------
- :class:`Episode` — one episode: its record, its steps, how it ended.
- :func:`expand` — glob patterns to files.
- :func:`read_episodes` — the episodes of MCAP files.
"""

from __future__ import annotations

import glob
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from stride_actor.pb.stride.v1 import chunk_pb2

CHUNK_SCHEMA = "stride.v1.Chunk"


@dataclass
class Episode:
    """One recorded episode: the record of its first chunk and its steps."""

    actor_id: int
    incarnation: int
    episode: int
    record: dict | None = None
    obs_dim: int = 0
    act_dim: int = 0
    obs: list[np.ndarray] = field(default_factory=list)
    act: list[np.ndarray] = field(default_factory=list)
    reward: list[np.ndarray] = field(default_factory=list)
    final_obs: np.ndarray | None = None
    terminal: bool = False
    next_step: int = 0
    gap: bool = False
    env_id: str = ""
    dt: float = 0.0

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``obs [steps, obs_dim]``, ``act [steps, act_dim]``, ``reward [steps]``."""
        obs = np.concatenate(self.obs) if self.obs else np.zeros((0, self.obs_dim), np.float32)
        act = np.concatenate(self.act) if self.act else np.zeros((0, self.act_dim), np.float32)
        reward = np.concatenate(self.reward) if self.reward else np.zeros(0, np.float32)
        return obs, act, reward

    @property
    def ended(self) -> bool:
        """The episode ended (terminal or truncated) and all its chunks are here."""
        return self.final_obs is not None and not self.gap and self.record is not None


def expand(patterns: list[str]) -> list[Path]:
    paths: list[Path] = []
    for pattern in patterns:
        found = sorted(glob.glob(pattern, recursive=True))
        if not found:
            raise FileNotFoundError(f"{pattern}: no such file")
        paths.extend(Path(p) for p in found)
    return paths


def read_episodes(paths: list[Path]) -> list[Episode]:
    """Every episode in `paths` (in the order its first chunk appears)."""
    episodes: dict[tuple[int, int, int], Episode] = {}
    for path in paths:
        with open(path, "rb") as f:
            for schema, _channel, message in make_reader(f).iter_messages():
                if schema is None or schema.name != CHUNK_SCHEMA:
                    continue
                c = chunk_pb2.Chunk.FromString(message.data)
                key = (c.actor_id, c.incarnation, c.episode_id)
                e = episodes.setdefault(key, Episode(c.actor_id, c.incarnation, c.episode_id))
                if c.episode_start and c.episode_record:
                    e.record = json.loads(c.episode_record)
                if c.first_step != e.next_step:
                    e.gap = True
                e.obs_dim, e.act_dim, e.env_id, e.dt = c.obs_dim, c.act_dim, c.env_id, c.dt
                steps = c.step_count
                e.obs.append(np.asarray(c.obs, np.float32).reshape(steps, c.obs_dim))
                e.act.append(np.asarray(c.act, np.float32).reshape(steps, c.act_dim))
                e.reward.append(np.asarray(c.reward, np.float32))
                e.next_step = c.first_step + steps
                if c.terminal or c.truncated:
                    e.final_obs = np.asarray(c.final_obs, np.float32)
                    e.terminal = c.terminal
    return list(episodes.values())
