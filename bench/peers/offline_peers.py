"""A peer and a floor for stride's offline learner on the same data: d3rlpy 2.8.1's
continuous CQL and behaviour cloning trained on a stride MCAP dataset and evaluated on
the episodes stride's evaluators play.

1. **Data.** The MCAP files ``stride run`` / ``stride experiment`` record (one channel
   per (env, δt) table, one protobuf ``stride.v1.Chunk`` per accepted chunk) are read
   with the ``mcap`` package, in file-name order and in file order within a file, and
   the chunks are put together into episodes by the rules of stride's replay
   (``replay/src/store.rs``, ``table.rs``, ``validation.rs``): the same validation, the
   same de-duplication by (recording, actor, sequence), an episode continues only with
   the next step of the same actor's same episode, an episode whose end never came is
   kept open (its last step has no next state) or, when the actor moved on, cut at its
   last stored state (truncated), ``terminal`` means no bootstrap, ``truncated``
   bootstraps from ``final_obs``.
2. **Training.** One-step batches drawn as the replay's ``one_step`` sampler draws them
   (the batch split equally over the selected δts, starts uniform over each table's
   transitions), actions divided by ``action_scale`` and clipped to ±0.999 (stride's
   ``batch_decode.rs``), rewards ``reward_scale · r + reward_bias``, γ per δt
   ``γ^(δt / coarsest δt)`` (``discount_scaling = "per_dt"``, stride's default) through
   d3rlpy's ``intervals``; each batch goes to ``algo.update`` directly (what
   ``fit()`` calls per step).
3. **Evaluation.** Deterministic actions (``action_scale · tanh(mean)``) on the
   environments of ``stride_actor.envs.make_env`` with stride's reset seeds
   (``stride_actor.actor.episode_seed``), one evaluator env per δt kept across
   evaluations as stride's evaluator process is, at update 0 (stride's version 0) and
   every ``--eval-every`` updates. Score: max success (percent of episodes with
   ``info["success"]`` at some step) where the task has a success signal, and the mean
   undiscounted return; per algorithm also their end of training, the mean over the
   last ``LAST_EVALUATIONS`` evaluations (stride's results.md has the same column).

Run (see bench/peers/README.md, "Offline peers"):

    bash bench/peers/setup.sh
    bench/peers/.venv/bin/python bench/peers/offline_peers.py \\
        'experiments/door-open/dataset/data/*.mcap' --out door-open-peers.json
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import glob as globlib
import io
import json
import math
import os
import platform
import sys
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
ACTOR_PYTHON = REPO / "actor" / "python"
if str(ACTOR_PYTHON) not in sys.path:
    # stride_actor is read from this checkout (its envs, seeds and generated pb classes).
    sys.path.insert(0, str(ACTOR_PYTHON))

from stride_actor.pb.stride.v1 import chunk_pb2  # noqa: E402

# --- stride's constants -------------------------------------------------------------

CHUNK_SCHEMA_VERSIONS = (1, 2, 3)  # proto/src/chunk_layout.rs: 2 adds `incarnation`, 3 `episode_record`
CHUNK_MESSAGE_NAME = "stride.v1.Chunk"
MCAP_MAGIC = b"\x89MCAP0\r\n"
ACTION_CLIP = 0.999  # learner/src/batch_decode.rs
MAX_GAPS_REMEMBERED = 64  # replay/src/store.rs
DEFAULT_CAPACITY_PER_TABLE = 2_000_000  # replay/src/config.rs
MAX_EPISODE_STEPS = 1_000_000  # replay/src/ingest_limits.rs
MIN_DT, MAX_DT = 1e-5, 60.0
MAX_OBS_DIM, MAX_ACT_DIM, MAX_CHUNK_STEPS = 16_384, 1_024, 8_192
EVALUATOR_ACTOR_ID = 1000  # deploy/src/experiment/unit_run.rs: evaluator i is actor 1000 + i

OPEN, TERMINAL, TRUNCATED = "open", "terminal", "truncated"


class DatasetError(ValueError):
    """A file that is not a stride recording, or a dataset that cannot be used."""


# --- episodes, tables, store (the replay's ingest rules) ----------------------------


@dataclasses.dataclass
class ChunkData:
    """A ``stride.v1.Chunk`` with its arrays as float32 numpy (decoded once)."""

    schema_version: int
    actor_id: int
    sequence: int
    episode_id: int
    first_step: int
    env_id: str
    dt: float
    obs_dim: int
    act_dim: int
    step_count: int
    episode_start: bool
    terminal: bool
    truncated: bool
    obs: np.ndarray
    act: np.ndarray
    reward: np.ndarray
    final_obs: np.ndarray
    incarnation: int = 0
    episode_record: bytes = b""

    @classmethod
    def from_proto(cls, c: chunk_pb2.Chunk) -> ChunkData:
        def arr(values: Any) -> np.ndarray:
            return np.array(values, dtype=np.float32).reshape(-1)

        return cls(
            c.schema_version,
            c.actor_id,
            c.sequence,
            c.episode_id,
            c.first_step,
            c.env_id,
            c.dt,
            c.obs_dim,
            c.act_dim,
            c.step_count,
            c.episode_start,
            c.terminal,
            c.truncated,
            arr(c.obs),
            arr(c.act),
            arr(c.reward),
            arr(c.final_obs),
            c.incarnation,
            bytes(c.episode_record),
        )

    @property
    def ends(self) -> bool:
        return self.terminal or self.truncated


@dataclasses.dataclass
class Episode:
    """One stored episode: ``obs`` holds ``steps + 1`` states once ended, ``steps``
    while open (the last state's action has no next state yet)."""

    uid: int
    actor_id: int
    episode_id: int
    first_step: int
    obs: list[np.ndarray]
    act: list[np.ndarray]
    reward: list[np.ndarray]
    steps: int = 0
    end: str = OPEN

    def transitions(self) -> int:
        return max(self.steps - 1, 0) if self.end == OPEN else self.steps

    def arrays(self, obs_dim: int, act_dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs = np.concatenate(self.obs).reshape(-1, obs_dim) if self.obs else np.zeros((0, obs_dim), np.float32)
        act = np.concatenate(self.act).reshape(-1, act_dim) if self.act else np.zeros((0, act_dim), np.float32)
        rew = np.concatenate(self.reward) if self.reward else np.zeros(0, np.float32)
        return obs, act, rew

    def undiscounted_return(self) -> float:
        return float(sum(float(np.sum(r, dtype=np.float64)) for r in self.reward))


class Table:
    """Episodes of one (env, δt), oldest first, FIFO eviction of whole episodes."""

    def __init__(self, env_id: str, dt: float, obs_dim: int, act_dim: int, capacity: int):
        self.env_id, self.dt, self.obs_dim, self.act_dim, self.capacity = env_id, dt, obs_dim, act_dim, capacity
        self.episodes: collections.OrderedDict[int, Episode] = collections.OrderedDict()
        self.transitions = 0
        self.evicted_episodes = 0

    @property
    def topic(self) -> str:
        return f"/stride/{self.env_id}/dt_{rust_float(self.dt)}"

    def complete_episodes(self) -> int:
        return sum(1 for e in self.episodes.values() if e.end != OPEN)

    def open_episode(self, uid: int, chunk: ChunkData) -> None:
        self.episodes[uid] = Episode(uid, chunk.actor_id, chunk.episode_id, chunk.first_step, [], [], [])
        self.append(uid, chunk)

    def append(self, uid: int, chunk: ChunkData) -> None:
        e = self.episodes[uid]
        before = e.transitions()
        if chunk.step_count:
            e.obs.append(chunk.obs)
            e.act.append(chunk.act)
            e.reward.append(chunk.reward)
        e.steps += chunk.step_count
        if chunk.ends:
            e.obs.append(chunk.final_obs)
            e.end = TERMINAL if chunk.terminal else TRUNCATED
        self.transitions += e.transitions() - before

    def abandon(self, uid: int) -> None:
        """An open episode whose end will never come: its last stored state becomes
        the final state of a truncated episode (``Table::abandon``)."""
        e = self.episodes[uid]
        before = e.transitions()
        if e.steps < 2:
            del self.episodes[uid]
            self.transitions -= before
            return
        obs, act, rew = e.arrays(self.obs_dim, self.act_dim)
        e.obs, e.act, e.reward = [obs.reshape(-1)], [act[:-1].reshape(-1)], [rew[:-1]]
        e.steps -= 1
        e.end = TRUNCATED
        self.transitions += e.transitions() - before

    def evict_to_capacity(self) -> None:
        while self.transitions > self.capacity and len(self.episodes) > 1:
            _, oldest = self.episodes.popitem(last=False)
            self.transitions -= oldest.transitions()
            self.evicted_episodes += 1


@dataclasses.dataclass
class ActorState:
    highest_sequence: int = 0
    first_sequence: int = 0
    missing: collections.deque[tuple[int, int]] = dataclasses.field(default_factory=collections.deque)
    chunks: int = 0
    gaps: int = 0
    restarts: int = 0
    incarnation: int = 0
    retired: collections.deque[int] = dataclasses.field(default_factory=lambda: collections.deque(maxlen=16))
    # (table key, uid, episode id, next step) of the episode this actor is writing.
    open: tuple[tuple[str, int], int, int, int] | None = None


def _push_missing(missing: collections.deque[tuple[int, int]], lo: int, hi: int) -> None:
    missing.append((lo, hi))
    if len(missing) > MAX_GAPS_REMEMBERED:
        missing.popleft()


def _remove_missing(missing: collections.deque[tuple[int, int]], seq: int) -> None:
    for i, (lo, hi) in enumerate(missing):
        if lo <= seq <= hi:
            if lo == hi:
                del missing[i]
            elif seq == lo:
                missing[i] = (seq + 1, hi)
            elif seq == hi:
                missing[i] = (lo, seq - 1)
            else:
                missing[i] = (lo, seq - 1)
                missing.insert(i + 1, (seq + 1, hi))
            return


def validate(chunk: ChunkData) -> str | None:
    """The replay's reason (``field:kind``) for refusing a chunk, or None
    (``ChunkView::from_proto``, ``validate_chunk``, ``IngestLimits::check``)."""
    ends = chunk.ends
    steps, od, ad = chunk.step_count, chunk.obs_dim, chunk.act_dim
    for field, expected, actual in (
        ("obs", steps * od, len(chunk.obs)),
        ("act", steps * ad, len(chunk.act)),
        ("reward", steps, len(chunk.reward)),
        ("final_obs", od if ends else 0, len(chunk.final_obs)),
    ):
        if expected != actual:
            return f"{field}:length"
    if chunk.schema_version not in CHUNK_SCHEMA_VERSIONS:
        return "schema_version:unsupported"
    if chunk.schema_version >= 2 and chunk.incarnation == 0:
        return "incarnation:zero"
    if chunk.schema_version == 1 and chunk.incarnation != 0:
        return "incarnation:in_schema_1"
    if chunk.episode_record:
        # replay/src/validation.rs; the record's typed parse is stride_proto's
        # (EpisodeRecord::parse), here only that it is a JSON object.
        if chunk.schema_version <= 2:
            return "episode_record:before_schema_3"
        if not chunk.episode_start:
            return "episode_record:not_episode_start"
        try:
            if not isinstance(json.loads(chunk.episode_record), dict):
                return "episode_record:invalid"
        except ValueError:
            return "episode_record:invalid"
    if chunk.terminal and chunk.truncated:
        return "flags:terminal_and_truncated"
    if not chunk.env_id:
        return "env_id:empty"
    if not math.isfinite(chunk.dt):
        return "dt:non_finite"
    if chunk.dt <= 0:
        return "dt:not_positive"
    if od == 0:
        return "obs_dim:zero"
    if ad == 0:
        return "act_dim:zero"
    if steps == 0 and not ends:
        return "step_count:zero"
    for field, values in (
        ("obs", chunk.obs),
        ("act", chunk.act),
        ("reward", chunk.reward),
        ("final_obs", chunk.final_obs),
    ):
        if not np.isfinite(values).all():
            return f"{field}:non_finite"
    if len(chunk.env_id.encode()) > 128:
        return "env_id:too_long"
    env_bad = _env_id_problem(chunk.env_id)
    if env_bad is not None:
        return env_bad
    if not (MIN_DT <= chunk.dt <= MAX_DT):
        return "dt:out_of_range"
    if od > MAX_OBS_DIM:
        return "obs_dim:too_large"
    if ad > MAX_ACT_DIM:
        return "act_dim:too_large"
    if steps > MAX_CHUNK_STEPS:
        return "step_count:too_large"
    return None


def _env_id_problem(env_id: str) -> str | None:
    """``check_env_id``: ASCII letters, digits and ``_ - . /``, starting with a letter
    or digit, no empty, ``.`` or ``..`` path segment."""
    if not all(ch.isascii() and (ch.isalnum() or ch in "_-./") for ch in env_id):
        return "env_id:bad_character"
    if not env_id[0].isalnum():
        return "env_id:bad_character"
    if any(seg in ("", ".", "..") for seg in env_id.split("/")):
        return "env_id:bad_path"
    return None


class Store:
    """Tables by (env, δt) and per-(origin, actor) sequence state: ``ReplayStore::ingest``."""

    def __init__(self, capacity_per_table: int = DEFAULT_CAPACITY_PER_TABLE):
        self.capacity = capacity_per_table
        self.episode_cut = min(MAX_EPISODE_STEPS, max(capacity_per_table // 2, 1))
        self.tables: dict[tuple[str, int], Table] = {}
        self.actors: dict[tuple[str, int], ActorState] = {}
        self.rejected: collections.Counter[str] = collections.Counter()
        self.accepted_chunks = 0
        self.duplicate_chunks = 0
        self.next_uid = 0

    @staticmethod
    def key(chunk: ChunkData) -> tuple[str, int]:
        # Same table: same env and bit-identical δt (TableKey::matches).
        return chunk.env_id, int(np.float64(chunk.dt).view(np.uint64))

    def ingest(self, origin: str, chunk: ChunkData) -> str:
        """``stored``, ``duplicate`` or the rejection reason."""
        reason = self._try_ingest(origin, chunk)
        if reason in ("stored", "duplicate"):
            return reason
        self.rejected[reason] += 1
        if not reason.startswith(("sequence:", "incarnation:")):
            self._rejected_in_sequence(origin, chunk.actor_id, chunk.incarnation, chunk.sequence)
        return reason

    def _rejected_in_sequence(self, origin: str, actor_id: int, incarnation: int, seq: int) -> None:
        a = self.actors.get((origin, actor_id))
        if a is None or a.chunks == 0 or a.incarnation != incarnation or seq < a.first_sequence:
            return
        if seq > a.highest_sequence:
            if seq > a.highest_sequence + 1:
                a.gaps += 1
                _push_missing(a.missing, a.highest_sequence + 1, seq - 1)
            a.highest_sequence = seq
        else:
            _remove_missing(a.missing, seq)

    def _try_ingest(self, origin: str, chunk: ChunkData) -> str:
        bad = validate(chunk)
        if bad is not None:
            return bad
        key = self.key(chunk)
        table = self.tables.get(key)
        if table is not None and table.obs_dim != chunk.obs_dim:
            return "obs_dim:mismatch"
        if table is not None and table.act_dim != chunk.act_dim:
            return "act_dim:mismatch"
        seq, start = chunk.sequence, chunk.episode_start
        actor = self.actors.get((origin, chunk.actor_id))
        fills_gap = False
        ends = chunk.ends
        restarted = False
        if actor is not None and actor.chunks > 0:
            inc = chunk.incarnation
            if inc != 0 and inc in actor.retired:
                return "incarnation:fenced"
            if inc != 0 or actor.incarnation != 0:
                restarted = inc != actor.incarnation
            else:
                restarted = seq == 0 and start and actor.highest_sequence > 0
            if seq == actor.highest_sequence and not restarted:
                self.duplicate_chunks += 1
                return "duplicate"
            if seq < actor.highest_sequence and not restarted:
                if seq < actor.first_sequence:
                    return "sequence:out_of_order"
                if not any(lo <= seq <= hi for lo, hi in actor.missing):
                    self.duplicate_chunks += 1
                    return "duplicate"
                fills_gap = True
        if table is None:
            table = self.tables[key] = Table(chunk.env_id, chunk.dt, chunk.obs_dim, chunk.act_dim, self.capacity)
        actor = self.actors.setdefault((origin, chunk.actor_id), ActorState())
        if fills_gap:
            # A piece of its own: the actor's open episode has moved on.
            _remove_missing(actor.missing, seq)
            actor.chunks += 1
            self.accepted_chunks += 1
            uid = self._uid()
            table.open_episode(uid, chunk)
            if not ends and uid in table.episodes:
                table.abandon(uid)
            table.evict_to_capacity()
            return "stored"
        if actor.chunks == 0 or restarted:
            if actor.chunks > 0:
                actor.restarts += 1
                if actor.incarnation != 0:
                    actor.retired.append(actor.incarnation)
            actor.incarnation = chunk.incarnation
            actor.first_sequence = seq
            actor.highest_sequence = seq
            actor.missing.clear()
        if actor.chunks > 0 and seq > actor.highest_sequence + 1:
            actor.gaps += 1
            _push_missing(actor.missing, actor.highest_sequence + 1, seq - 1)
        actor.highest_sequence = seq
        actor.chunks += 1
        self.accepted_chunks += 1
        o = actor.open
        continues = (
            o is not None and not start and o[0] == key and o[2] == chunk.episode_id and o[3] == chunk.first_step
        )
        if continues and o is not None and o[1] in table.episodes and table.episodes[o[1]].steps < self.episode_cut:
            table.append(o[1], chunk)
            uid = o[1]
        else:
            # A new episode, or one whose start (or middle) never arrived.
            if o is not None:
                stale = self.tables[o[0]]
                if o[1] in stale.episodes:
                    stale.abandon(o[1])
            uid = self._uid()
            table.open_episode(uid, chunk)
        actor.open = (key, uid, chunk.episode_id, chunk.first_step + chunk.step_count)
        if ends:
            actor.open = None
        table.evict_to_capacity()
        return "stored"

    def _uid(self) -> int:
        self.next_uid += 1
        return self.next_uid - 1


def rust_float(x: float) -> str:
    """How Rust's ``Display`` prints an f64 (shortest round trip, no exponent): the
    topic ``/stride/door-open/dt_0.0125`` and channel ``dt`` metadata."""
    s = repr(float(x))
    if "e" in s or "E" in s:
        s = np.format_float_positional(x, unique=True, trim="-")
    return s[:-2] if s.endswith(".0") else s


# --- reading MCAP --------------------------------------------------------------------


@dataclasses.dataclass
class LoadStats:
    files: int = 0
    chunks: int = 0
    undecodable: int = 0
    damaged_files: int = 0
    skipped_files: int = 0


def expand_patterns(patterns: Sequence[str]) -> list[Path]:
    """Glob patterns to a sorted, de-duplicated file list; a pattern matching no
    file is an error (``replay/src/dataset.rs::expand_patterns``)."""
    files: set[Path] = set()
    for pattern in patterns:
        found = [Path(p) for p in globlib.glob(pattern) if Path(p).is_file()]
        if not found:
            raise DatasetError(f"{pattern}: matches no file")
        files.update(found)
    return sorted(files, key=lambda p: str(p))


def iter_chunks(path: Path, stats: LoadStats) -> Iterator[tuple[str, ChunkData]]:
    """(origin, chunk) for every chunk message of one file, in file order; a file
    cut short (a killed recorder) is read up to its last whole record."""
    from mcap.records import Channel, Footer, Header, Message, Schema
    from mcap.stream_reader import StreamReader

    data = path.read_bytes()
    if not data:
        raise DatasetError(f"{path}: empty file, not an MCAP recording")
    if not data.startswith(MCAP_MAGIC):
        raise DatasetError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
    stats.files += 1
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}  # id -> (schema name, origin)
    library, footer, chunks, other = "", False, 0, set()
    records = StreamReader(io.BytesIO(data), skip_magic=False, validate_crcs=True).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            break
        except Exception as e:  # noqa: BLE001 - any broken tail: keep what came before
            if not footer:
                print(
                    f"offline_peers: {path} ends early ({type(e).__name__}: {e}); kept {chunks} chunks", file=sys.stderr
                )
                stats.damaged_files += 1
            break
        if isinstance(record, Header):
            library = record.library
        elif isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            origin = record.metadata.get("run_id") or path.stem
            channels[record.id] = (schemas.get(record.schema_id, ""), origin)
        elif isinstance(record, Footer):
            footer = True
        elif isinstance(record, Message):
            schema, origin = channels.get(record.channel_id, ("", path.stem))
            if schema != CHUNK_MESSAGE_NAME:
                other.add(schema)
                continue
            chunks += 1
            try:
                chunk = chunk_pb2.Chunk.FromString(record.data)
            except Exception:  # noqa: BLE001 - protobuf's DecodeError
                stats.undecodable += 1
                continue
            stats.chunks += 1
            yield origin, ChunkData.from_proto(chunk)
    if chunks == 0 and not library.startswith("stride"):
        stats.files -= 1
        what = f"messages of {', '.join(sorted(other))}" if other else "no message at all"
        raise DatasetError(
            f"{path}: not a stride recording: no {CHUNK_MESSAGE_NAME} message ({what}; written by `{library}`)"
        )


def load(
    patterns: Sequence[str],
    skip_bad: bool = False,
    capacity: int = DEFAULT_CAPACITY_PER_TABLE,
    minari_ids: Sequence[str] = (),
) -> tuple[Store, LoadStats, list[Path]]:
    """Every chunk of every file matching `patterns`, and of every Minari dataset in
    `minari_ids` (as ``stride import --minari`` reads them:
    ``stride_actor.minari_io``), through the replay's ingest."""
    store, stats = Store(capacity), LoadStats()
    if minari_ids:
        from stride_actor.minari_io import DatasetError as MinariError
        from stride_actor.minari_io import import_chunks

        for dataset in minari_ids:
            try:
                for data in import_chunks(dataset, None, None, 0):
                    store.ingest(f"minari:{dataset}", ChunkData.from_proto(chunk_pb2.Chunk.FromString(data)))
                    stats.chunks += 1
            except MinariError as e:
                raise SystemExit(str(e)) from e
    files = expand_patterns(patterns) if patterns else []
    for path in files:
        try:
            for origin, chunk in iter_chunks(path, stats):
                store.ingest(origin, chunk)
        except DatasetError as e:
            if not skip_bad:
                raise
            print(f"offline_peers: skipping {e}", file=sys.stderr)
            stats.skipped_files += 1
    return store, stats, files


# --- transitions and batches ----------------------------------------------------------


@dataclasses.dataclass
class Transitions:
    """Every sampleable one-step transition of one table (episode order)."""

    env_id: str
    dt: float
    obs: np.ndarray
    act: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminal: np.ndarray

    def __len__(self) -> int:
        return int(self.reward.shape[0])


def table_transitions(table: Table) -> Transitions:
    obs_l, act_l, rew_l, nxt_l, term_l = [], [], [], [], []
    for e in table.episodes.values():
        n = e.transitions()
        if n == 0:
            continue
        obs, act, rew = e.arrays(table.obs_dim, table.act_dim)
        obs_l.append(obs[:n])
        nxt_l.append(obs[1 : n + 1])
        act_l.append(act[:n])
        rew_l.append(rew[:n])
        term = np.zeros(n, np.float32)
        if e.end == TERMINAL:
            term[-1] = 1.0  # the window reaches the terminal state: no bootstrap
        term_l.append(term)
    od, ad = table.obs_dim, table.act_dim

    def cat(parts: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
        return np.concatenate(parts).astype(np.float32) if parts else np.zeros(shape, np.float32)

    return Transitions(
        table.env_id,
        table.dt,
        cat(obs_l, (0, od)),
        cat(act_l, (0, ad)),
        cat(rew_l, (0,)),
        cat(nxt_l, (0, od)),
        cat(term_l, (0,)),
    )


@dataclasses.dataclass
class TrainData:
    """The selected tables in the learner's units: scaled actions, shaped rewards,
    γ exponent per δt, optional δt feature."""

    tables: list[Transitions]
    intervals: list[float]  # γ_δt = γ ** interval
    dt_feature: dict[float, float] | None
    action_scale: float

    def features(self, obs: np.ndarray, dt: float) -> np.ndarray:
        if self.dt_feature is None:
            return obs
        col = np.full((obs.shape[0], 1), self.dt_feature[dt], np.float32)
        return np.concatenate([obs, col], axis=1)


def prepare(
    tables: list[Transitions],
    reference_dt: float,
    action_scale: float,
    reward_scale: float,
    reward_bias: float,
    per_dt: bool,
    dt_conditioning: bool,
) -> TrainData:
    out = []
    for t in tables:
        act = np.clip(t.act / np.float32(action_scale), -ACTION_CLIP, ACTION_CLIP).astype(np.float32)
        rew = (np.float32(reward_scale) * t.reward + np.float32(reward_bias)).astype(np.float32)
        out.append(dataclasses.replace(t, act=act, reward=rew))
    intervals = [t.dt / reference_dt if per_dt else 1.0 for t in tables]
    feature = None
    if dt_conditioning and len(tables) > 1:
        dts = [t.dt for t in tables]
        mean = sum(dts) / len(dts)
        std = math.sqrt(sum((d - mean) ** 2 for d in dts) / len(dts)) or 1.0
        feature = {d: (d - mean) / std for d in dts}
    return TrainData(out, intervals, feature, action_scale)


class Sampler:
    """The replay's one-step batches: ``B // k`` rows per table, the remainder to
    distinct tables chosen at random, starts uniform over each table's transitions."""

    def __init__(self, data: TrainData, batch_size: int, seed: int):
        self.data, self.batch_size = data, batch_size
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))

    def rows(self) -> list[int]:
        k = len(self.data.tables)
        rows = [self.batch_size // k] * k
        for i in self.rng.permutation(k)[: self.batch_size % k]:
            rows[int(i)] += 1
        return rows

    def sample(self) -> Any:
        from d3rlpy.dataset import TransitionMiniBatch

        parts: dict[str, list[np.ndarray]] = collections.defaultdict(list)
        for t, interval, n in zip(self.data.tables, self.data.intervals, self.rows(), strict=True):
            idx = self.rng.integers(0, len(t), size=n)
            parts["obs"].append(self.data.features(t.obs[idx], t.dt))
            parts["act"].append(t.act[idx])
            parts["rew"].append(t.reward[idx, None])
            parts["next"].append(self.data.features(t.next_obs[idx], t.dt))
            parts["term"].append(t.terminal[idx, None])
            parts["int"].append(np.full((n, 1), interval, np.float32))
        act = np.concatenate(parts["act"])
        return TransitionMiniBatch(
            observations=np.concatenate(parts["obs"]),
            actions=act,
            rewards=np.concatenate(parts["rew"]),
            next_observations=np.concatenate(parts["next"]),
            next_actions=np.zeros_like(act),  # read by neither CQL nor BC
            terminals=np.concatenate(parts["term"]),
            intervals=np.concatenate(parts["int"]),
            transitions=[],
        )


# --- d3rlpy algorithms --------------------------------------------------------------


@dataclasses.dataclass
class Settings:
    hidden: list[int]
    batch_size: int
    updates: int
    q_lr: float
    policy_lr: float
    alpha_lr: float | None
    bc_warmup_updates: int
    policy_mse_weight: float
    cql_weight: float
    gamma: float
    seed: int
    reward_scale: float
    reward_bias: float
    action_scale: float
    discount_scaling: str
    dt_conditioning: bool
    eval_every: int
    eval_episodes: int
    threads: int
    capacity_per_table: int


def make_algo(name: str, s: Settings, obs_dim: int, act_dim: int) -> Any:
    """d3rlpy 2.8.1 CQL or BC, built for these shapes with the seed set first."""
    import d3rlpy
    from d3rlpy.algos import BCConfig, CQLConfig
    from d3rlpy.models.encoders import VectorEncoderFactory

    d3rlpy.seed(s.seed)
    encoder = VectorEncoderFactory(hidden_units=list(s.hidden))  # ReLU MLP, as stride
    config: Any
    if name == "cql":
        # Fixed regulariser weight (no Lagrange: alpha_learning_rate 0 keeps
        # alpha' = initial_alpha = 1, so the weight is conservative_weight, as
        # stride's `cql_weight`); alpha_threshold 0 so the reported conservative
        # loss is weight * (logsumexp - Q(s, a)) like stride's `cql_loss`
        # (a constant shift, no effect on gradients). 10 actions per set (random,
        # pi(s), pi(s')), two critics, Polyak tau 5e-3, tanh-Gaussian policy,
        # entropy temperature learned from 1.0 with target -|A|.
        config = CQLConfig(
            batch_size=s.batch_size,
            gamma=s.gamma,
            actor_learning_rate=s.policy_lr,
            critic_learning_rate=s.q_lr,
            temp_learning_rate=s.alpha_lr if s.alpha_lr is not None else s.policy_lr,
            alpha_learning_rate=0.0,
            initial_alpha=1.0,
            alpha_threshold=0.0,
            conservative_weight=s.cql_weight,
            n_action_samples=10,
            n_critics=2,
            tau=5e-3,
            initial_temperature=1.0,
            soft_q_backup=False,
            max_q_backup=False,
            actor_encoder_factory=encoder,
            critic_encoder_factory=encoder,
        )
    elif name == "bc":
        # Deterministic policy tanh(f(s)) regressed onto the data action by mean
        # squared error: stride's `objective = "bc"` (policy_lr, Adam).
        config = BCConfig(
            batch_size=s.batch_size, learning_rate=s.policy_lr, policy_type="deterministic", encoder_factory=encoder
        )
    else:
        raise ValueError(f"--algos: unknown algorithm {name!r} (cql, bc)")
    algo = config.create(device="cpu:0")
    algo.create_impl((obs_dim,), act_dim)
    if name == "cql" and (s.bc_warmup_updates > 0 or s.policy_mse_weight > 0):
        with_bc_warmup(algo.impl, s.bc_warmup_updates, s.policy_mse_weight)
    return algo


def with_bc_warmup(impl: Any, updates: int, mse_weight: float = 0.0) -> None:
    """stride's `bc_warmup_updates` and `policy_mse_weight` on a d3rlpy CQL.
    The warm-up is the original CQL code's `bc_steps`: for the first `updates`
    updates the actor's loss is mean(α·log π(ã|s) − log π(a|s)), the data
    action's likelihood with the entropy term kept (the critics and the
    temperature train as usual), then SAC's loss. After it, `mse_weight` > 0
    adds w · mean((ã − a)²) over rows and action dimensions (the public code's
    `mse_loss`), ã a reparameterised draw of the policy. d3rlpy has neither
    option, so the impl's actor loss is wrapped."""
    import dataclasses

    from d3rlpy.models.torch import build_squashed_gaussian_distribution, get_parameter

    step = {"now": 0}
    inner_update, actor_loss = impl.inner_update, impl.compute_actor_loss

    def counted_update(batch: Any, grad_step: int) -> Any:
        step["now"] = grad_step
        return inner_update(batch, grad_step)

    def warm_actor_loss(batch: Any, action: Any, *rest: Any) -> Any:
        loss = actor_loss(batch, action, *rest)  # its temperature step included
        if step["now"] >= updates:
            if mse_weight <= 0:
                return loss
            sampled, _ = build_squashed_gaussian_distribution(action).sample_with_log_prob()
            mse = ((sampled - batch.actions) ** 2).mean()
            return dataclasses.replace(loss, actor_loss=loss.actor_loss + mse_weight * mse)
        dist = build_squashed_gaussian_distribution(action)
        _, log_prob = dist.sample_with_log_prob()
        temp = get_parameter(impl._modules.log_temp).exp()
        bc = (temp * log_prob - dist.log_prob(batch.actions)).mean()
        return dataclasses.replace(loss, actor_loss=bc)

    impl.inner_update = counted_update
    impl.compute_actor_loss = warm_actor_loss


def mean_q_on_data(algo: Any, data: TrainData) -> dict[str, dict[str, float]]:
    """Per δt, mean over every transition of Q₁(s, a) (stride's ``mean_q`` is the
    first critic's on the batch) and of min(Q₁, Q₂)(s, a)."""
    import torch

    impl = algo.impl
    out: dict[str, dict[str, float]] = {}
    with torch.no_grad():
        for t in data.tables:
            q1_sum, qmin_sum = 0.0, 0.0
            for lo in range(0, len(t), 8192):
                obs = torch.from_numpy(data.features(t.obs[lo : lo + 8192], t.dt))
                act = torch.from_numpy(t.act[lo : lo + 8192])
                qs = torch.stack([q(obs, act).q_value.reshape(-1) for q in impl.q_function])
                q1_sum += float(qs[0].sum())
                qmin_sum += float(qs.min(dim=0).values.sum())
            n = max(len(t), 1)
            out[rust_float(t.dt)] = {"q1": q1_sum / n, "min_q": qmin_sum / n}
    return out


# --- evaluation ---------------------------------------------------------------------


@dataclasses.dataclass
class EvalSpec:
    """How stride's evaluator at one δt is built."""

    dt: float
    gym_id: str
    frame_skip: int
    seed: int
    episode_steps: int
    env_kwargs: dict[str, Any]
    fixed_task: int | None
    sources: dict[str, str]
    # A Rust env (the experiment actor's `[env]` table, e.g. pendulum): played by
    # stride's own evaluator (`stride actor --weights`) with the peer's policy.
    rust_env: dict[str, Any] | None = None


class Evaluator:
    """One evaluator env for one δt, kept across evaluations (stride's evaluator
    process keeps its env and its episode counter across policy versions)."""

    def __init__(self, spec: EvalSpec):
        from stride_actor.envs import make_env

        self.spec = spec
        extra = {} if spec.fixed_task is None else {"fixed_task": spec.fixed_task}
        self.env = make_env(spec.gym_id, spec.frame_skip, spec.seed, spec.episode_steps, spec.env_kwargs, **extra)
        if abs(self.env.dt - spec.dt) > 1e-9 * spec.dt:
            raise DatasetError(
                f"{spec.gym_id} at frame skip {spec.frame_skip} has δt {self.env.dt}, the data's is {spec.dt}: "
                "pass the dataset's --frame-skip"
            )
        self.episode = 0

    def play(self, act: Callable[[np.ndarray], np.ndarray], episodes: int) -> list[dict[str, Any]]:
        """``stride_actor.actor.run_actor``'s loop for a deterministic learned behaviour."""
        from stride_actor.actor import episode_seed

        env, out = self.env, []
        for _ in range(episodes):
            obs = env.reset(seed=episode_seed(self.spec.seed, self.episode))
            total, max_success, steps = 0.0, None, 0
            for t in range(self.spec.episode_steps):
                action = np.asarray(act(obs), dtype=np.float32).reshape(env.act_dim)
                obs, reward, terminated, info = env.step(action)
                total += reward
                steps = t + 1
                s = env.success(info)
                if s is not None:
                    max_success = s if max_success is None else max(max_success, s)
                if terminated:
                    break
            out.append({"episode": self.episode, "return": total, "steps": steps, "max_success": max_success})
            self.episode += 1
        return out


class StrideEvaluator:
    """One δt of a Rust env, played by stride's own evaluator: the peer's policy is
    written in stride's policy format and `stride actor --weights` plays it with the
    experiment evaluator's actor id, seed, episode length and reward."""

    def __init__(self, spec: EvalSpec, stride_bin: Path, workdir: Path, index: int):
        self.spec, self.stride_bin, self.workdir, self.index = spec, stride_bin, workdir, index
        self.episode = 0

    def play_weights(self, policy: bytes, episodes: int) -> list[dict[str, Any]]:
        import subprocess

        tag = f"{self.index}-{self.episode}"
        weights = self.workdir / f"policy-{tag}.safetensors"
        weights.write_bytes(policy)
        metrics = self.workdir / f"eval-{tag}.jsonl"
        env = dict(self.spec.rust_env or {})
        env["dt"] = self.spec.dt
        lines = [
            f"actor_id = {EVALUATOR_ACTOR_ID + self.index}",
            f"seed = {self.spec.seed}",
            f"episodes = {episodes}",
            # The episodes stride's evaluator plays at this point of training (it keeps
            # one counter across versions; its deterministic policy draws no random
            # numbers, so a fresh actor reaches the same start states by skipping).
            f"first_episode = {self.episode}",
            "publish = false",
            f"metrics_path = {json.dumps(str(metrics))}",
            "[env]",
            *(f"{k} = {json.dumps(v)}" for k, v in env.items() if not isinstance(v, dict)),
            *(
                f"{k} = {{ " + ", ".join(f"{ik} = {json.dumps(iv)}" for ik, iv in v.items()) + " }"
                for k, v in env.items()
                if isinstance(v, dict)
            ),
            "[policy]",
            'kind = "learned"',
            f"weights = {json.dumps(str(weights))}",
            "deterministic = true",
        ]
        config = self.workdir / f"eval-{tag}.toml"
        config.write_text("\n".join(lines) + "\n")
        done = subprocess.run(
            [str(self.stride_bin), "actor", "--config", str(config)], capture_output=True, text=True, check=False
        )
        if done.returncode != 0:
            raise SystemExit(f"stride actor (evaluator at δt {self.spec.dt}) failed:\n{done.stderr[-2000:]}")
        records = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
        # Each evaluation is a fresh `stride actor` that starts at this evaluator's
        # episode counter (`first_episode`), as stride's own evaluators continue
        # theirs across versions; the indices recorded are the ones it played.
        out = [
            {"episode": int(r["episode"]), "return": float(r["return"]), "steps": int(r["steps"]), "max_success": None}
            for r in records
            if r.get("kind", "episode") == "episode"
        ]
        self.episode += episodes
        return out


def stride_policy(algo: Any, name: str, data: TrainData, obs_dim: int, act_dim: int, step: int) -> bytes:
    """The algo's policy in stride's format (`policy/src/format.rs`): the encoder's
    linear layers, then one layer giving [mean | raw log-std] (CQL: `_mu` and
    `_logstd`; deterministic BC: `_fc` and zeros), log-std multiplier 1 and offset 0
    (d3rlpy clamps the raw log-std itself; deterministic actions use the mean only)."""
    import torch
    from safetensors.numpy import save

    module = algo.impl._modules.policy if name == "cql" else algo.impl._modules.imitator
    linears = [m for m in module._encoder._layers if isinstance(m, torch.nn.Linear)]
    tensors: dict[str, np.ndarray] = {}

    def put(i: int, weight: np.ndarray, bias: np.ndarray) -> None:
        tensors[f"policy.layers.{i}.kernel"] = np.ascontiguousarray(weight.T, dtype=np.float32)
        tensors[f"policy.layers.{i}.bias"] = np.ascontiguousarray(bias, dtype=np.float32)

    with torch.no_grad():
        for i, layer in enumerate(linears):
            put(i, layer.weight.numpy(), layer.bias.numpy())
        if name == "cql":
            w = np.concatenate([module._mu.weight.numpy(), module._logstd.weight.numpy()])
            b = np.concatenate([module._mu.bias.numpy(), module._logstd.bias.numpy()])
        else:
            w = np.concatenate([module._fc.weight.numpy(), np.zeros_like(module._fc.weight.numpy())])
            b = np.concatenate([module._fc.bias.numpy(), np.zeros_like(module._fc.bias.numpy())])
        put(len(linears), w, b)
    tensors["policy.log_std_multiplier"] = np.ones(1, np.float32)
    tensors["policy.log_std_offset"] = np.zeros(1, np.float32)
    meta = {
        "format": "stride-tanh-gaussian-v1",
        "obs_dim": str(obs_dim),
        "act_dim": str(act_dim),
        "layers": str(len(linears) + 1),
        "action_scale": repr(float(data.action_scale)),
        "version": str(step),
        "step": str(step),
    }
    if data.dt_feature is not None:
        values = sorted(data.dt_feature)
        mean = float(np.mean(values))
        std = float(np.std(values)) or 1.0
        meta.update({"dt_values": ",".join(rust_float(v) for v in values), "dt_mean": repr(mean), "dt_std": repr(std)})
    return bytes(save(tensors, metadata=meta))


LAST_EVALUATIONS = 5
"""Evaluations averaged at the end of training: stride_analysis's ``LAST_EVALUATIONS``,
the paper's "5 evaluations from each run"."""


def end_of_training(evaluations: list[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Per δt, the mean max success and mean return over the last ``LAST_EVALUATIONS``
    evaluations (fewer where there are fewer); max success is None unless every one
    of those points has it."""
    last = evaluations[-LAST_EVALUATIONS:]
    out: dict[str, dict[str, float | None]] = {}
    for dt in last[0]["per_dt"] if last else []:
        points = [e["per_dt"][dt] for e in last]
        succ = [p["max_success"] for p in points]
        out[dt] = {
            "evaluations": len(points),
            "max_success": float(np.mean(succ)) if all(x is not None for x in succ) else None,
            "mean_return": float(np.mean([p["mean_return"] for p in points])),
        }
    return out


def summarise(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    returns = [e["return"] for e in episodes]
    succ = [e["max_success"] for e in episodes if e["max_success"] is not None]
    return {
        "episodes": len(episodes),
        "first_episode": episodes[0]["episode"] if episodes else None,
        "mean_return": float(np.mean(returns)) if returns else None,
        "max_success": 100.0 * float(np.mean(succ)) if succ and len(succ) == len(episodes) else None,
        "returns": returns,
    }


def policy_fn(algo: Any, data: TrainData, dt: float) -> Callable[[np.ndarray], np.ndarray]:
    scale = np.float32(data.action_scale)

    def act(obs: np.ndarray) -> np.ndarray:
        x = data.features(np.asarray(obs, np.float32).reshape(1, -1), dt)
        return np.asarray(scale * algo.predict(x)[0], np.float32)  # scale · tanh(mean)

    return act


# --- configuration from the dataset's experiment --------------------------------------


def find_experiment(files: Sequence[Path]) -> Path | None:
    """``experiment.toml`` of ``stride experiment`` above the dataset
    (``<dir>/dataset/data/*.mcap``)."""
    if not files:
        return None
    here = files[0].resolve().parent
    for d in (here, *here.parents[:3]):
        if (d / "experiment.toml").is_file():
            return d / "experiment.toml"
    return None


def experiment_actor_at(experiment: dict[str, Any], dt: float) -> dict[str, Any] | None:
    for actor in experiment.get("dataset", {}).get("actors", []):
        if abs(float(actor.get("env", {}).get("dt", -1.0)) - dt) < 1e-12:
            return dict(actor)
    return None


def parse_list(text: str | None, kind: Callable[[str], Any]) -> list[Any]:
    return [kind(x) for x in text.split(",") if x.strip()] if text else []


def per_dt(values: list[Any], dts: list[float], flag: str) -> list[Any] | None:
    """One value for every δt, or one per δt (coarsest first)."""
    if not values:
        return None
    if len(values) == 1:
        return values * len(dts)
    if len(values) != len(dts):
        raise SystemExit(f"{flag}: give one value or one per evaluated δt ({len(dts)}: {dts}), not {len(values)}")
    return values


def episode_steps_for(seconds: float, dt: float) -> int:
    from stride_actor.actor import episode_steps

    return int(episode_steps(seconds, dt))


def base_dt(gym_id: str, env_kwargs: dict[str, Any], fixed_task: int | None) -> float:
    from stride_actor.envs import make_env

    extra = {} if fixed_task is None else {"fixed_task": fixed_task}
    return float(make_env(gym_id, 1, 0, 1, env_kwargs, **extra).dt)


def eval_specs(
    args: argparse.Namespace,
    store: Store,
    eval_dts: list[float],
    train_dts: list[float],
    env_id: str,
    experiment: dict[str, Any] | None,
) -> list[EvalSpec]:
    """How stride's evaluators at `eval_dts` are built: each field from its flag, else
    the experiment's dataset actor at that δt, else what the data and simulator say."""
    exp_dts = sorted(
        {float(a.get("env", {}).get("dt", 0.0)) for a in (experiment or {}).get("dataset", {}).get("actors", [])},
        reverse=True,
    )
    seeds = per_dt(parse_list(args.eval_seed, int), eval_dts, "--eval-seed")
    skips = per_dt(parse_list(args.frame_skip, int), eval_dts, "--frame-skip")
    specs = []
    for i, dt in enumerate(eval_dts):
        src: dict[str, str] = {}
        actor = experiment_actor_at(experiment, dt) if experiment else None
        py = (actor or {}).get("python") or {}
        env_cfg = (actor or {}).get("env") or {}
        if args.gym_id:
            gym_id, src["gym_id"] = args.gym_id, "flag"
        elif py.get("gym_id"):
            gym_id, src["gym_id"] = py["gym_id"], "experiment.toml"
        elif actor is not None:
            gym_id, src["gym_id"] = str(env_cfg.get("name", "pendulum")), "experiment.toml (a Rust env)"
        else:
            gym_id, src["gym_id"] = env_id, "dataset env_id"
        if args.env_kwargs is not None:
            kwargs, src["env_kwargs"] = json.loads(args.env_kwargs), "flag"
        else:
            kwargs, src["env_kwargs"] = json.loads(py.get("env_kwargs") or "{}"), "experiment.toml" if py else "default"
        if args.fixed_task is not None:
            fixed, src["fixed_task"] = args.fixed_task, "flag"
        else:
            fixed, src["fixed_task"] = py.get("fixed_task"), "experiment.toml" if py else "default"
        if skips is not None:
            fs, src["frame_skip"] = skips[i], "flag"
        elif py.get("frame_skip"):
            fs, src["frame_skip"] = int(py["frame_skip"]), "experiment.toml"
        elif actor is not None and not py:
            fs, src["frame_skip"] = 1, "a Rust env steps at its δt"
        else:
            base = base_dt(gym_id, kwargs, fixed)
            fs, src["frame_skip"] = round(dt / base), f"δt / simulator timestep {base}"
        if args.episode_steps is not None:
            steps, src["episode_steps"] = args.episode_steps, "flag"
        elif args.episode_seconds is not None:
            steps, src["episode_steps"] = episode_steps_for(args.episode_seconds, dt), "flag --episode-seconds"
        elif env_cfg.get("episode_steps") is not None:
            steps, src["episode_steps"] = int(env_cfg["episode_steps"]), "experiment.toml"
        elif env_cfg.get("episode_seconds") is not None:
            steps = episode_steps_for(float(env_cfg["episode_seconds"]), dt)
            src["episode_steps"] = f"experiment.toml episode_seconds {env_cfg['episode_seconds']}"
        else:
            table = store.tables[(env_id, int(np.float64(dt).view(np.uint64)))]
            lengths = [e.steps for e in table.episodes.values() if e.end == TRUNCATED]
            if not lengths:
                raise SystemExit(
                    f"δt {dt}: no time-limited episode in the data to take the length from; pass --episode-steps"
                )
            steps, src["episode_steps"] = max(lengths), "longest truncated episode in the data"
        if seeds is not None:
            seed, src["seed"] = seeds[i], "flag"
        elif actor is not None:
            # deploy/src/experiment/unit_run.rs + launch.rs::evaluator: evaluator i of
            # a unit is actor 1000 + i with seed = the dataset actor's seed + 1000 + i,
            # i the δt's index in the unit's eval δts: every δt of the spec, coarsest
            # first, for the mixed methods; the one δt (i = 0) for individual training.
            j = 0 if len(train_dts) == 1 else next(k for k, d in enumerate(exp_dts) if abs(d - dt) < 1e-12)
            seed = int(actor["seed"]) + EVALUATOR_ACTOR_ID + j
            src["seed"] = f"experiment.toml: dataset actor seed {actor['seed']} + {EVALUATOR_ACTOR_ID} + {j}"
        else:
            raise SystemExit(
                "--eval-seed: no experiment.toml found beside the dataset to derive stride's evaluator seeds; "
                "pass --eval-seed (one, or one per δt coarsest first) or --eval-episodes 0"
            )
        rust_env = dict(env_cfg) if actor is not None and not py and not args.gym_id else None
        specs.append(EvalSpec(dt, gym_id, fs, seed, steps, kwargs, fixed, src, rust_env))
    return specs


# --- the run --------------------------------------------------------------------------


def versions() -> dict[str, str]:
    """Installed versions of everything that shapes a result."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("d3rlpy", "torch", "numpy", "gymnasium", "metaworld", "mujoco", "mcap", "protobuf"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    import torch

    out["torch"] = str(torch.__version__)  # with the wheel's tag: +cpu or +cu124
    return out


def resolve(args: argparse.Namespace, learner: dict[str, Any], spec: dict[str, Any]) -> tuple[Settings, dict[str, str]]:
    """Each setting from its flag, else the experiment's learner config, else the default."""
    sampler = learner.get("sampler", {})
    table: list[tuple[str, Any, Any, Any]] = [
        # (name, flag value, experiment value, default)
        ("hidden", parse_list(args.hidden, int) or None, learner.get("hidden"), [64, 64]),
        ("batch_size", args.batch_size, learner.get("batch_size"), 256),
        ("updates", args.updates, spec.get("updates"), 15000),
        ("q_lr", args.q_lr, learner.get("q_lr"), 3e-4),
        ("policy_lr", args.policy_lr, learner.get("policy_lr"), 3e-5),
        ("alpha_lr", args.alpha_lr, learner.get("alpha_lr"), None),
        ("bc_warmup_updates", args.bc_warmup_updates, learner.get("bc_warmup_updates"), 0),
        ("policy_mse_weight", args.policy_mse_weight, learner.get("policy_mse_weight"), 0.0),
        ("cql_weight", args.cql_weight, learner.get("cql_weight"), 5.0),
        ("gamma", args.gamma, sampler.get("gamma"), 0.99),
        ("seed", args.seed, None, 0),
        ("reward_scale", args.reward_scale, learner.get("reward_scale"), 1.0),
        ("reward_bias", args.reward_bias, learner.get("reward_bias"), 0.0),
        ("action_scale", args.action_scale, learner.get("action_scale"), None),
        ("discount_scaling", args.discount_scaling, sampler.get("discount_scaling"), "per_dt"),
        ("dt_conditioning", args.dt_conditioning, learner.get("dt_conditioning"), False),
        ("eval_every", args.eval_every, spec.get("eval_every"), 1500),
        ("eval_episodes", args.eval_episodes, spec.get("eval_episodes"), 5),
        ("threads", args.threads, None, 1),
        (
            "capacity_per_table",
            args.capacity_per_table,
            spec.get("replay", {}).get("capacity_per_table"),
            DEFAULT_CAPACITY_PER_TABLE,
        ),
    ]
    values, sources = {}, {}
    for name, flag, exp, default in table:
        if flag is not None:
            values[name], sources[name] = flag, "flag"
        elif exp is not None:
            values[name], sources[name] = exp, "experiment.toml"
        else:
            values[name], sources[name] = default, "default"
    return Settings(**values), sources


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description="d3rlpy CQL and BC on a stride MCAP dataset, evaluated on stride's evaluator episodes.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("datasets", nargs="*", help="MCAP files or glob patterns (quote them)")
    p.add_argument(
        "--minari",
        action="append",
        default=[],
        metavar="DATASET_ID",
        help="a Minari dataset (minari.load_dataset id; e.g. one `stride export --minari` wrote), repeatable",
    )
    p.add_argument("--out", required=True, help="JSON result file")
    p.add_argument("--algos", default="cql,bc", help="cql, bc or both")
    p.add_argument("--env-id", help="the dataset env to train on (default: its only one)")
    p.add_argument("--dts", help="train on these δts (comma list; default: every δt of the env = naive mixing)")
    p.add_argument("--eval-dts", help="evaluate at these δts (default: the trained ones)")
    p.add_argument("--experiment", help="experiment.toml (default: found above the dataset files); 'none' to ignore")
    g = p.add_argument_group("learner settings (stride's names; default: the experiment's learner config, else below)")
    g.add_argument("--hidden", help="hidden widths [64,64]")
    g.add_argument("--batch-size", type=int, help="[256]")
    g.add_argument("--updates", type=int, help="[15000]")
    g.add_argument("--q-lr", type=float, help="[3e-4]")
    g.add_argument("--policy-lr", type=float, help="[3e-5]; BC's learning rate too")
    g.add_argument("--alpha-lr", type=float, help="entropy temperature learning rate [policy-lr]")
    g.add_argument(
        "--bc-warmup-updates",
        type=int,
        help="CQL only: the first this many updates train the policy on the data action's likelihood [0]",
    )
    g.add_argument(
        "--policy-mse-weight",
        type=float,
        help="CQL only: w · mean((ã − a)²) added to the actor's loss after the warm-up [0]",
    )
    g.add_argument("--cql-weight", type=float, help="[5]")
    g.add_argument("--gamma", type=float, help="per step of the coarsest δt with per_dt scaling [0.99]")
    g.add_argument("--seed", type=int, help="[0]")
    g.add_argument("--reward-scale", type=float, help="[1]")
    g.add_argument("--reward-bias", type=float, help="[0]")
    g.add_argument("--action-scale", type=float, help="[door-open 1, pendulum 2, else 1]")
    g.add_argument("--discount-scaling", choices=["per_dt", "constant"], help="[per_dt]")
    g.add_argument(
        "--dt-conditioning",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="append (δt − mean)/std to observations when training on several δts [off]",
    )
    g.add_argument("--capacity-per-table", type=int, help=f"replay table capacity [{DEFAULT_CAPACITY_PER_TABLE}]")
    e = p.add_argument_group("evaluation (default: the experiment's evaluators)")
    e.add_argument("--eval-every", type=int, help="[1500]")
    e.add_argument("--eval-episodes", type=int, help="episodes per δt per evaluation; 0: none [5]")
    e.add_argument("--eval-seed", help="evaluator seed, one or one per evaluated δt (coarsest first)")
    e.add_argument("--gym-id", help="door-open, kitchen or a Gymnasium id [the experiment's, else the env_id]")
    e.add_argument("--frame-skip", help="one, or one per evaluated δt [the experiment's, else δt / timestep]")
    e.add_argument("--episode-steps", type=int, help="[the experiment's, else the data's longest episode]")
    e.add_argument("--episode-seconds", type=float, help="episode length in simulated seconds instead")
    e.add_argument("--env-kwargs", help="JSON object for gymnasium.make")
    e.add_argument("--fixed-task", type=int, help="door-open: one door position frozen by this seed")
    p.add_argument("--threads", type=int, help="torch threads [1]")
    p.add_argument("--skip-bad", action="store_true", help="skip files that are not stride recordings")
    p.add_argument("--log-every", type=int, default=500, help="updates between progress lines on stderr")
    p.add_argument(
        "--stride-bin",
        default=str(REPO / "target" / "debug" / "stride"),
        help="the stride binary whose evaluator plays Rust envs (pendulum) [target/debug/stride]",
    )
    return p


def run(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = build_parser().parse_args(argv)
    if not args.datasets and not args.minari:
        raise SystemExit("datasets: give MCAP files or patterns, or --minari DATASET_ID")
    started = time.perf_counter()
    store, stats, files = load(
        args.datasets, args.skip_bad, args.capacity_per_table or DEFAULT_CAPACITY_PER_TABLE, args.minari
    )
    if not store.tables:
        raise SystemExit("the dataset holds no table")
    exp_path = (
        None if args.experiment == "none" else Path(args.experiment) if args.experiment else find_experiment(files)
    )
    experiment: dict[str, Any] | None = tomllib.loads(exp_path.read_text()) if exp_path else None
    settings, sources = resolve(args, (experiment or {}).get("learner", {}), experiment or {})
    if settings.capacity_per_table != store.capacity:
        store, stats, files = load(args.datasets, args.skip_bad, settings.capacity_per_table, args.minari)

    envs = sorted({t.env_id for t in store.tables.values()})
    env_id = args.env_id or (envs[0] if len(envs) == 1 else None)
    if env_id not in envs:
        raise SystemExit(f"--env-id: choose one of {envs}")
    env_tables = sorted((t for t in store.tables.values() if t.env_id == env_id), key=lambda t: -t.dt)
    reference_dt = env_tables[0].dt  # γ is per step of the env's coarsest table, whatever is selected
    wanted = parse_list(args.dts, float)
    chosen = [t for t in env_tables if not wanted or any(abs(t.dt - w) <= 1e-9 * t.dt for w in wanted)]
    if not chosen or (wanted and len(chosen) != len(wanted)):
        raise SystemExit(f"--dts: the dataset's δts are {[t.dt for t in env_tables]}")
    if settings.action_scale is None:
        settings.action_scale, sources["action_scale"] = (2.0 if env_id == "pendulum" else 1.0), "default for env"
    eval_wanted = parse_list(args.eval_dts, float)
    eval_dts = (
        [t.dt for t in env_tables if any(abs(t.dt - w) <= 1e-9 * t.dt for w in eval_wanted)]
        if eval_wanted
        else [t.dt for t in chosen]
    )

    import torch

    torch.set_num_threads(settings.threads)
    with contextlib.suppress(RuntimeError):  # already set in this process
        torch.set_num_interop_threads(settings.threads)

    data = prepare(
        [table_transitions(t) for t in chosen],
        reference_dt,
        settings.action_scale,
        settings.reward_scale,
        settings.reward_bias,
        settings.discount_scaling == "per_dt",
        bool(settings.dt_conditioning),
    )
    obs_dim = chosen[0].obs_dim + (1 if data.dt_feature is not None else 0)
    act_dim = chosen[0].act_dim
    specs = (
        eval_specs(args, store, eval_dts, [t.dt for t in chosen], env_id, experiment)
        if settings.eval_episodes > 0
        else []
    )
    if data.dt_feature is not None and any(dt not in data.dt_feature for dt in eval_dts):
        raise SystemExit("--eval-dts: a δt-conditioned policy is evaluated only at its training δts")

    result: dict[str, Any] = {
        "kind": "offline_peers",
        "versions": versions(),
        "settings": dataclasses.asdict(settings),
        "setting_sources": sources,
        "experiment": str(exp_path) if exp_path else None,
        "dataset": {
            "patterns": list(args.datasets),
            "minari": list(args.minari),
            "files": [str(f) for f in files],
            "load": dataclasses.asdict(stats),
            "accepted_chunks": store.accepted_chunks,
            "duplicate_chunks": store.duplicate_chunks,
            "rejected": dict(store.rejected),
            "tables": [
                {
                    "topic": t.topic,
                    "env_id": t.env_id,
                    "dt": t.dt,
                    "obs_dim": t.obs_dim,
                    "act_dim": t.act_dim,
                    "episodes": len(t.episodes),
                    "complete_episodes": t.complete_episodes(),
                    "transitions": t.transitions,
                    "evicted_episodes": t.evicted_episodes,
                    "return_mean": float(
                        np.mean([e.undiscounted_return() for e in t.episodes.values() if e.end != OPEN])
                    )
                    if t.complete_episodes()
                    else None,
                }
                for t in sorted(store.tables.values(), key=lambda t: (t.env_id, -t.dt))
            ],
        },
        "train": {
            "env_id": env_id,
            "dts": [t.dt for t in chosen],
            "reference_dt": reference_dt,
            "gamma_per_dt": {rust_float(t.dt): settings.gamma**i for t, i in zip(chosen, data.intervals, strict=True)},
            "dt_feature": {rust_float(k): v for k, v in data.dt_feature.items()} if data.dt_feature else None,
            "sampling": "one_step, equal rows per δt, uniform starts",
        },
        "eval": [dataclasses.asdict(s) for s in specs],
        "algos": {},
    }
    for name in parse_list(args.algos, str):
        result["algos"][name] = train_one(
            name,
            settings,
            data,
            specs,
            obs_dim,
            act_dim,
            args.log_every,
            Path(args.stride_bin),
            Path(args.out + ".eval"),
        )
    result["wall_seconds"] = time.perf_counter() - started
    Path(args.out).write_text(json.dumps(jsonable(result), indent=1, allow_nan=False) + "\n")
    print(summary_line(result))
    return result


def train_one(
    name: str,
    s: Settings,
    data: TrainData,
    specs: list[EvalSpec],
    obs_dim: int,
    act_dim: int,
    log_every: int,
    stride_bin: Path,
    workdir: Path,
) -> dict[str, Any]:
    algo = make_algo(name, s, obs_dim, act_dim)
    sampler = Sampler(data, s.batch_size, s.seed)
    raw_obs_dim = obs_dim - (1 if data.dt_feature is not None else 0)
    evaluators: list[Evaluator | StrideEvaluator] = [
        StrideEvaluator(spec, stride_bin, workdir / name, i) if spec.rust_env is not None else Evaluator(spec)
        for i, spec in enumerate(specs)
    ]
    (workdir / name).mkdir(parents=True, exist_ok=True)
    evaluations: list[dict[str, Any]] = []
    eval_s = 0.0
    recent: collections.deque[dict[str, float]] = collections.deque(maxlen=100)

    def evaluate(step: int) -> None:
        nonlocal eval_s
        if not evaluators:
            return
        t0 = time.perf_counter()
        per_dt_out = {}
        for ev in evaluators:
            if isinstance(ev, StrideEvaluator):
                policy = stride_policy(algo, name, data, raw_obs_dim, act_dim, step)
                played = ev.play_weights(policy, s.eval_episodes)
            else:
                played = ev.play(policy_fn(algo, data, ev.spec.dt), s.eval_episodes)
            per_dt_out[rust_float(ev.spec.dt)] = summarise(played)
        eval_s += time.perf_counter() - t0
        scores = [v["max_success"] for v in per_dt_out.values()]
        line = {
            "step": step,
            "per_dt": per_dt_out,
            "average_max_success": float(np.mean(scores)) if all(x is not None for x in scores) else None,
            "average_return": float(np.mean([v["mean_return"] for v in per_dt_out.values()])),
        }
        evaluations.append(line)
        print(
            f"offline_peers: {name} step {step}: " + ", ".join(f"δt {k}: {_score(v)}" for k, v in per_dt_out.items()),
            file=sys.stderr,
        )

    evaluate(0)  # stride's version 0, the untrained policy, is evaluated first
    metrics: dict[str, float] = {}
    t0, eval_before = time.perf_counter(), eval_s
    for step in range(1, s.updates + 1):
        metrics = {k: float(v) for k, v in algo.update(sampler.sample()).items()}
        recent.append(metrics)
        if log_every and step % log_every == 0:
            rate = step / (time.perf_counter() - t0 - (eval_s - eval_before))
            print(
                f"offline_peers: {name} {step}/{s.updates} {rate:.1f} updates/s "
                + " ".join(f"{k}={v:.4g}" for k, v in metrics.items()),
                file=sys.stderr,
            )
        if step % s.eval_every == 0 or step == s.updates:
            evaluate(step)
    train_s = time.perf_counter() - t0 - (eval_s - eval_before)
    finite = all(math.isfinite(v) for v in metrics.values())
    out: dict[str, Any] = {
        "final_losses": metrics,
        "mean_losses_last_100": {k: float(np.mean([m[k] for m in recent])) for k in metrics},
        "losses_finite": finite,
        "evaluations": evaluations,
        "end_of_training": end_of_training(evaluations),
        "train_seconds": train_s,
        "eval_seconds": eval_s,
        "updates_per_second": s.updates / train_s if train_s > 0 else None,
    }
    if name == "cql":
        out["mean_q_on_data"] = mean_q_on_data(algo, data)
    return out


def jsonable(x: Any) -> Any:
    """numpy scalars to Python, non-finite floats to null (as stride's metrics lines)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _score(v: dict[str, Any]) -> str:
    if v["max_success"] is not None:
        return f"{v['max_success']:.0f} % ({v['mean_return']:.1f})"
    return f"{v['mean_return']:.1f}"


def summary_line(r: dict[str, Any]) -> str:
    parts = [f"offline_peers: {r['train']['env_id']} δt {','.join(rust_float(d) for d in r['train']['dts'])}"]
    for name, a in r["algos"].items():
        text = f"{name.upper()} {r['settings']['updates']} updates ({a['updates_per_second'] or 0:.0f}/s)"
        if a["evaluations"]:
            last = a["evaluations"][-1]
            text += " final " + "/".join(_score(v) for v in last["per_dt"].values())
            text += f" last {LAST_EVALUATIONS} " + "/".join(_score(v) for v in a["end_of_training"].values())
        if "mean_q_on_data" in a:
            text += " Q " + "/".join(f"{v['q1']:.1f}" for v in a["mean_q_on_data"].values())
        parts.append(text)
    parts.append(f"{r['wall_seconds']:.0f} s")
    return " | ".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    result = run(argv)
    return 0 if all(a["losses_finite"] for a in result["algos"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
