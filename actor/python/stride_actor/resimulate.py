"""Re-simulates the Python actors' episodes of stride recordings from the files alone.

Each episode's first chunk carries its record (``stride_proto::episode_record``): the
actor config as it ran, the env's name, frame skip and package versions, and the
episode's reset seed and task variant. This module builds the env again from the
record, resets it with that seed and task, plays the recorded actions, and compares
the observations and rewards with the recorded ones, bit for bit.
``stride resimulate`` runs it for the ``gymnasium`` episodes of the files it is given
(stride's own envs it re-simulates in Rust); run alone::

    python -m stride_actor.resimulate 'data/**/*.mcap' [--json checks.json]

One JSON object per episode is written with ``--json``: the fields of the Rust
``stride_actor::resimulate::EpisodeCheck``, exactly.

Layout
------
- :func:`build_env` — the env of an episode record.
- :func:`resimulate` — one episode played again.
- :func:`main` — the command line.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tomllib
from typing import Any

import numpy as np

from stride_actor.envs import make_env
from stride_actor.recording import Episode, expand, read_episodes

log = logging.getLogger("stride_actor.resimulate")


def check(e: Episode, **fields: Any) -> dict:
    """An ``EpisodeCheck`` of `e` (the Rust type's fields)."""
    base = {
        "actor_id": e.actor_id,
        "incarnation": e.incarnation,
        "episode": e.episode,
        "steps": 0,
        "max_obs_diff": 0.0,
        "max_reward_diff": 0.0,
        "differing_values": 0,
        "end_matches": False,
        "error": None,
    }
    base.update(fields)
    return base


def build_env(record: dict):
    """The env of `record`, built as its actor built it."""
    source = record["source"]
    config = tomllib.loads(source["actor_config"])
    py = config.get("python")
    if py is None:
        raise ValueError("source.actor_config: no [python] section (not a Python actor's episode)")
    kwargs = json.loads(py.get("env_kwargs") or "{}")
    steps = int(source["env"]["max_episode_steps"])
    env = make_env(py["gym_id"], int(py.get("frame_skip", 1)), int(config["seed"]), steps, kwargs, py.get("fixed_task"))
    if env.dt != source["env"]["dt"]:
        raise ValueError(f"source.env.dt: {source['env']['dt']} recorded, the env built now has {env.dt}")
    return env


def resimulate(e: Episode) -> dict:
    """Plays `e` again from its record; the ``EpisodeCheck``."""
    if e.record is None:
        return check(e, error="episode_record: the episode's first chunk has no record (or is not in these files)")
    if e.gap:
        return check(e, error="the episode's chunks are not contiguous in these files")
    try:
        env = build_env(e.record)
    except (ValueError, KeyError, tomllib.TOMLDecodeError) as err:
        return check(e, error=str(err))
    obs, act, reward = e.arrays()
    start = e.record["episode"]
    again = env.reset(seed=start["seed"], task=start.get("task"))
    max_obs, max_reward, differing = 0.0, 0.0, 0

    def compare_obs(recorded: np.ndarray, now: np.ndarray) -> None:
        nonlocal max_obs, differing
        unequal = recorded.view(np.uint32) != now.view(np.uint32)
        if unequal.any():
            differing += int(unequal.sum())
            max_obs = max(max_obs, float(np.max(np.abs(recorded - now))))

    if len(reward):
        compare_obs(obs[0], again)
    terminal = False
    for t in range(len(reward)):
        again, r, terminal, _info = env.step(act[t])
        r32 = np.float32(r)
        if r32.view(np.uint32) != reward[t].view(np.uint32):
            differing += 1
            max_reward = max(max_reward, float(abs(reward[t] - r32)))
        recorded_next = obs[t + 1] if t + 1 < len(reward) else e.final_obs
        if recorded_next is not None:
            compare_obs(recorded_next, again)
        if terminal and t + 1 < len(reward):
            break
    return check(
        e,
        steps=len(reward),
        max_obs_diff=max_obs,
        max_reward_diff=max_reward,
        differing_values=differing,
        end_matches=bool(terminal == e.terminal),
    )


def is_python_episode(e: Episode) -> bool:
    return e.record is None or e.record["source"]["env"]["simulator"] == "gymnasium"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("patterns", nargs="+", help="MCAP files or glob patterns")
    p.add_argument("--json", help="write one EpisodeCheck per line here")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        episodes = [e for e in read_episodes(expand(args.patterns)) if is_python_episode(e)]
    except FileNotFoundError as err:
        log.error("%s", err)
        return 2
    checks = []
    for e in episodes:
        c = resimulate(e)
        checks.append(c)
        log.info(
            "episode actor_id=%d episode=%d steps=%d differing=%d max_obs_diff=%g max_reward_diff=%g error=%s",
            c["actor_id"],
            c["episode"],
            c["steps"],
            c["differing_values"],
            c["max_obs_diff"],
            c["max_reward_diff"],
            c["error"],
        )
    if args.json:
        with open(args.json, "w") as f:
            for c in checks:
                f.write(json.dumps(c) + "\n")
    exact = sum(1 for c in checks if c["error"] is None and c["differing_values"] == 0 and c["end_matches"])
    log.info("re-simulated %d episode(s): %d bit for bit", len(checks), exact)
    return 0 if exact == len(checks) else 1


if __name__ == "__main__":
    sys.exit(main())
