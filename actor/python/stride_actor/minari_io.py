"""stride recordings to Minari datasets and back (the ``minari`` package, its HDF5
format).

Export: one Minari dataset per (env, δt) table of the recordings, id
``NAME/<env>-dt<δt in µs>us-v0``, loadable by ``minari.load_dataset``. Its metadata's
``stride`` entry holds the env id, δt and the sources (each actor process's
``source`` of its episode records); each episode's metadata holds its stride episode
record (``stride_episode_record``) and its actor, incarnation and episode id, and its
``seed`` the reset seed. Only complete episodes are exported (an episode without its
end has no final observation, which Minari's layout needs).

Import: the episodes of a Minari dataset as stride chunks, written to stdout for
``stride import`` (each a 4-byte little-endian length, then a ``stride.v1.Chunk``):
it validates them with the replay's own rules and records them to MCAP. A dataset
stride exported comes back with its actors, incarnations, episode ids and records; any
other gets one actor (``--actor-id``) and records naming the dataset. Everything about
a dataset is checked before the first chunk is written; a dataset that cannot be
served (an unknown δt, a missing field, mismatched shapes, non-finite values) is
refused naming the dataset, the episode and the field, and nothing is written.

Layout
------
- :func:`export` — recordings to Minari datasets.
- :func:`import_chunks` — a Minari dataset to stride chunks.
- :func:`main` — ``python -m stride_actor.minari_io export|import``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import struct
import sys
import warnings
import zlib
from collections.abc import Iterator
from typing import Any

import numpy as np

from stride_actor.pb.stride.v1 import chunk_pb2
from stride_actor.recording import Episode, expand, read_episodes

log = logging.getLogger("stride_actor.minari_io")

# Chunk layout this module writes (the Rust CHUNK_SCHEMA_VERSION with episode records).
CHUNK_SCHEMA_VERSION = 3
EPISODE_RECORD_SCHEMA = "stride.episode/1"
CHUNK_STEPS = 64
ENV_ID_BYTES = 32
# Observation widths of the env ids stride's own envs record: a dataset served
# under one of these names must have its layout (FrankaKitchen: the robot's 9
# joint positions and 9 velocities, then the objects' 21 positions and 20
# velocities; door-open: Meta-World's 39; pendulum: cos θ, sin θ, θ̇).
KNOWN_OBS_DIMS = {"kitchen": 59, "door-open": 39, "pendulum": 3}


class DatasetError(ValueError):
    """A Minari dataset stride cannot serve (names the dataset, episode and field)."""


def dataset_id(name: str, env_id: str, dt: float) -> str:
    """The Minari id of the (env, δt) table: δt in whole microseconds (the replay's
    resolution), since Minari ids take no dots."""
    return f"{name}/{env_id}-dt{round(dt * 1e6)}us-v0"


def export(name: str, patterns: list[str]) -> list[str]:
    """Writes one Minari dataset per (env, δt) table of the recordings; their ids."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    episodes = read_episodes(expand(patterns))
    tables: dict[tuple[str, float], list[Episode]] = {}
    skipped = 0
    for e in episodes:
        if e.ended:
            tables.setdefault((e.env_id, e.dt), []).append(e)
        else:
            skipped += 1
    if skipped:
        log.warning("skipped %d episode(s) without an end, a record or all their chunks", skipped)
    if not tables:
        raise DatasetError(f"{' '.join(patterns)}: no complete episode to export")
    ids = []
    for (env_id, dt), table in sorted(tables.items()):
        first = table[0].record
        assert first is not None
        env = first["source"]["env"]
        low = np.asarray(env["action_low"], np.float32)
        high = np.asarray(env["action_high"], np.float32)
        buffers = []
        sources: dict[tuple[int, int], dict] = {}
        for e in table:
            assert e.record is not None and e.final_obs is not None
            obs, act, reward = e.arrays()
            steps = len(reward)
            terminations = np.zeros(steps, bool)
            truncations = np.zeros(steps, bool)
            if steps:
                terminations[-1] = e.terminal
                truncations[-1] = not e.terminal
            buffers.append(
                EpisodeBuffer(
                    seed=e.record["episode"]["seed"],
                    observations=np.concatenate([obs, e.final_obs[None, :]]),
                    actions=act,
                    rewards=reward,
                    terminations=terminations,
                    truncations=truncations,
                )
            )
            sources.setdefault((e.actor_id, e.incarnation), e.record["source"])
        packages = first["source"]["env"].get("packages", {})
        did = dataset_id(name, env_id, dt)
        with warnings.catch_warnings():
            # Minari asks for an author, an e-mail and an env spec; the provenance is
            # in the stride metadata instead (and a stride env has no Gymnasium spec).
            warnings.filterwarnings("ignore", category=UserWarning, module="minari")
            dataset = minari.create_dataset_from_buffers(
                did,
                buffers,
                observation_space=gym.spaces.Box(-np.inf, np.inf, (table[0].obs_dim,), np.float32),
                action_space=gym.spaces.Box(low, high, dtype=np.float32),
                algorithm_name="stride",
                code_permalink=f"stride {first['source']['stride_version']} ({first['source']['stride_commit']})",
                description=f"stride recording of {env_id} at dt {dt} s ({len(sources)} actor process(es))",
                requirements=[f"{k}=={v}" for k, v in sorted(packages.items())],
                data_format="hdf5",
            )
        dataset.storage.update_metadata(
            {
                "stride": {
                    "schema": "stride.minari/1",
                    "env_id": env_id,
                    "dt": dt,
                    "sources": [{"actor_id": a, "incarnation": str(i), "source": s} for (a, i), s in sources.items()],
                }
            }
        )
        dataset.storage.update_episode_metadata(
            [
                {
                    "stride_episode_record": json.dumps(e.record),
                    "stride_actor_id": e.actor_id,
                    "stride_incarnation": str(e.incarnation),
                    "stride_episode_id": e.episode,
                }
                for e in table
            ]
        )
        log.info("exported %s: %d episode(s), %d step(s)", did, len(buffers), sum(len(e.arrays()[2]) for e in table))
        ids.append(did)
    return ids


def _flat(values: Any, field: str, where: str) -> np.ndarray:
    """Observations or actions as float32 ``[n, dim]``; a Dict observation's
    ``observation`` entry (FrankaKitchen's layout)."""
    if isinstance(values, dict):
        if "observation" not in values:
            raise DatasetError(f"{where}: {field}: a dict without an `observation` entry ({sorted(values)})")
        values = values["observation"]
    try:
        array = np.asarray(values, np.float32)
    except (TypeError, ValueError) as err:
        raise DatasetError(f"{where}: {field}: not numbers ({err})") from err
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2:
        raise DatasetError(f"{where}: {field}: shape {array.shape}, expected [steps, dim]")
    if not np.isfinite(array).all():
        raise DatasetError(f"{where}: {field}: non-finite values")
    return array


def _episodes(dataset: Any, name: str) -> list[dict]:
    """Every episode of `dataset` checked: arrays, ends, metadata."""
    checked = []
    metadata = list(dataset.storage.get_episode_metadata(range(dataset.total_episodes)))
    for i, ep in enumerate(dataset.iterate_episodes()):
        where = f"minari dataset {name}: episode {ep.id}"
        for field in ("observations", "actions", "rewards", "terminations", "truncations"):
            if getattr(ep, field, None) is None:
                raise DatasetError(f"{where}: {field}: missing")
        obs = _flat(ep.observations, "observations", where)
        act = _flat(ep.actions, "actions", where)
        reward = np.asarray(ep.rewards, np.float32).reshape(-1)
        terminations = np.asarray(ep.terminations, bool).reshape(-1)
        truncations = np.asarray(ep.truncations, bool).reshape(-1)
        steps = len(act)
        if steps == 0:
            raise DatasetError(f"{where}: actions: an episode without steps")
        if len(obs) != steps + 1:
            raise DatasetError(f"{where}: observations: {len(obs)} rows for {steps} actions (expected {steps + 1})")
        for field, array in (("rewards", reward), ("terminations", terminations), ("truncations", truncations)):
            if len(array) != steps:
                raise DatasetError(f"{where}: {field}: {len(array)} values for {steps} actions")
        if not np.isfinite(reward).all():
            raise DatasetError(f"{where}: rewards: non-finite values")
        if terminations[:-1].any() or truncations[:-1].any():
            raise DatasetError(f"{where}: terminations: the episode ends before its last step")
        checked.append(
            {
                "obs": obs,
                "act": act,
                "reward": reward,
                "terminal": bool(terminations[-1]),
                "truncated": bool(truncations[-1]) or not bool(terminations[-1]),
                "seed": ep.seed if hasattr(ep, "seed") else None,
                "metadata": metadata[i] if i < len(metadata) else {},
            }
        )
    if not checked:
        raise DatasetError(f"minari dataset {name}: no episode")
    dims = {(e["obs"].shape[1], e["act"].shape[1]) for e in checked}
    if len(dims) != 1:
        raise DatasetError(f"minari dataset {name}: observations: episodes of different shapes {sorted(dims)}")
    return checked


def _dt(dataset: Any, name: str, given: float | None) -> float:
    """δt: given, or the dataset's stride metadata, or its env's ``dt``."""
    stride = dataset.storage.metadata.get("stride") or {}
    dt = given if given is not None else stride.get("dt")
    if dt is None and dataset.spec.env_spec is not None:
        try:
            dt = float(dataset.recover_environment().unwrapped.dt)
        except Exception as err:  # any env error: the env is not installed or not known here
            raise DatasetError(
                f"minari dataset {name}: env_spec: `{dataset.spec.env_spec.id}` cannot be made here ({err}); "
                "give its control period with --dt"
            ) from err
    if dt is None:
        raise DatasetError(f"minari dataset {name}: dt: no stride metadata and no env spec; give it with --dt")
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise DatasetError(f"minari dataset {name}: dt: {dt} is not a positive period in seconds")
    return float(dt)


def _bounds(dataset: Any, name: str, act_dim: int) -> tuple[list[float], list[float]]:
    space = dataset.action_space
    low = np.asarray(getattr(space, "low", []), np.float32).reshape(-1)
    high = np.asarray(getattr(space, "high", []), np.float32).reshape(-1)
    if low.shape != (act_dim,) or high.shape != (act_dim,) or not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise DatasetError(f"minari dataset {name}: action_space: not a bounded Box of {act_dim} dims ({space})")
    return [float(v) for v in low], [float(v) for v in high]


def import_chunks(name: str, dt: float | None, env_id: str | None, actor_id: int) -> Iterator[bytes]:
    """The chunks of Minari dataset `name` (encoded), every episode checked first."""
    import minari

    try:
        dataset = minari.load_dataset(name)
    except Exception as err:  # minari raises several types for a missing or unreadable dataset
        raise DatasetError(f"minari dataset {name}: cannot be loaded ({err})") from err
    stride = dataset.storage.metadata.get("stride") or {}
    spec = dataset.spec.env_spec
    env_id = env_id or stride.get("env_id") or (spec.id if spec is not None else None)
    if not env_id:
        raise DatasetError(f"minari dataset {name}: env_spec: the dataset names no env; give one with --env-id")
    if len(env_id.encode()) > ENV_ID_BYTES:
        raise DatasetError(f"minari dataset {name}: env_id: `{env_id}` is longer than {ENV_ID_BYTES} bytes")
    period = _dt(dataset, name, dt)
    episodes = _episodes(dataset, name)
    obs_dim, act_dim = episodes[0]["obs"].shape[1], episodes[0]["act"].shape[1]
    if env_id in KNOWN_OBS_DIMS and obs_dim != KNOWN_OBS_DIMS[env_id]:
        raise DatasetError(
            f"minari dataset {name}: observations: {obs_dim} floats, but `{env_id}` observations have "
            f"{KNOWN_OBS_DIMS[env_id]} (give another --env-id for another layout)"
        )
    low, high = _bounds(dataset, name, act_dim)
    # Another dataset's episodes: one actor, an incarnation named by the dataset.
    incarnation = (zlib.crc32(name.encode()) << 1) | 1
    source = {
        "stride_version": "import",
        "stride_commit": "unknown",
        "actor_id": actor_id,
        "env": {
            "env_id": env_id,
            "simulator": "minari",
            "name": spec.id if spec is not None else env_id,
            "packages": {"minari": minari.__version__},
            "kwargs": None,
            "dt": period,
            "frame_skip": None,
            "sim_timestep": None,
            "max_episode_steps": max(len(e["act"]) for e in episodes),
            "action_low": low,
            "action_high": high,
        },
        "behaviour": {"kind": "imported", "settings": {"dataset_id": name}},
        "actor_config": "",
    }
    sequences: dict[tuple[int, int], int] = {}
    for index, e in enumerate(episodes):
        meta = e["metadata"]
        if "stride_episode_record" in meta:
            # A dataset stride exported: its own actors, episodes and records.
            record = str(meta["stride_episode_record"])
            key = (int(meta["stride_actor_id"]), int(meta["stride_incarnation"]))
            episode_id = int(meta["stride_episode_id"])
        else:
            seed = e["seed"]
            record = json.dumps(
                {
                    "schema": EPISODE_RECORD_SCHEMA,
                    "source": source,
                    "episode": {
                        "index": index,
                        "seed": None if seed is None or int(seed) < 0 else int(seed),
                        "reset_state": None,
                        "task": None,
                        "policy_version": None,
                    },
                }
            )
            key, episode_id = (actor_id, incarnation), index
        steps = len(e["act"])
        for first in range(0, steps, CHUNK_STEPS):
            last = min(first + CHUNK_STEPS, steps)
            ends = last == steps
            sequence = sequences.get(key, 0)
            sequences[key] = sequence + 1
            chunk = chunk_pb2.Chunk(
                schema_version=CHUNK_SCHEMA_VERSION,
                actor_id=key[0],
                incarnation=key[1],
                sequence=sequence,
                episode_id=episode_id,
                first_step=first,
                env_id=env_id,
                dt=period,
                obs_dim=obs_dim,
                act_dim=act_dim,
                step_count=last - first,
                episode_start=first == 0,
                terminal=ends and e["terminal"],
                truncated=ends and not e["terminal"],
                obs=e["obs"][first:last].reshape(-1).tolist(),
                act=e["act"][first:last].reshape(-1).tolist(),
                reward=e["reward"][first:last].tolist(),
                final_obs=e["obs"][steps].tolist() if ends else [],
                episode_record=record.encode() if first == 0 else b"",
            )
            yield chunk.SerializeToString()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="recordings to Minari datasets (one per env and δt)")
    ex.add_argument("name", help="namespace of the datasets: NAME/<env>-dt<µs>us-v0")
    ex.add_argument("patterns", nargs="+", help="MCAP files or glob patterns")
    im = sub.add_parser("import", help="a Minari dataset as stride chunks on stdout (for `stride import`)")
    im.add_argument("name", help="the dataset id, as minari.load_dataset takes it")
    im.add_argument("--dt", type=float, help="control period, seconds (default: the dataset's)")
    im.add_argument("--env-id", help="the env id of the table (default: the dataset's)")
    im.add_argument("--actor-id", type=int, default=0, help="actor id of a dataset stride did not write")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        if args.command == "export":
            for did in export(args.name, args.patterns):
                print(did)
            return 0
        out = sys.stdout.buffer
        chunks = list(import_chunks(args.name, args.dt, args.env_id, args.actor_id))
        for data in chunks:
            out.write(struct.pack("<I", len(data)))
            out.write(data)
        out.flush()
        log.info("imported %s: %d chunk(s)", args.name, len(chunks))
        return 0
    except (DatasetError, FileNotFoundError) as err:
        log.error("%s", err)
        return 2


if __name__ == "__main__":
    sys.exit(main())
