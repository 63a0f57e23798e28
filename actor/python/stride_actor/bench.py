"""Publishing cost of a Python actor: control steps per second of the same env and
scripted behaviour (a) stepping only, (b) publishing every step to a replay over
iceoryx2, (c) over gRPC ``Insert``, measured in one run, alternated ``--rounds``
times (best of the rounds per mode). ``stride bench python-actor`` runs it against
a replay in its own process and prints the table; the JSON line on stdout is its
input.

Layout
------
- :func:`measure` — steps per second of one mode.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from ._native import Publisher
from .actor import ActorSettings, episode_steps, run_actor
from .behaviour import make_behaviour
from .envs import make_env


class _Stepping:
    """Stepping only: a publisher that publishes nothing."""

    def begin(self, env_id: str, dt: float, obs_dim: int, act_dim: int, chunk_steps: int = 64) -> None:
        pass

    def step(self, obs, act, reward, end=None, final_obs=None) -> None:
        pass

    def flush(self) -> None:
        pass


def measure(mode: str, args, actor_id: int) -> float:
    probe = make_env(args.env, args.frame_skip, 0, 1)
    steps = episode_steps(args.episode_seconds, probe.dt)
    env = make_env(args.env, args.frame_skip, actor_id, steps)
    behaviour = make_behaviour("scripted", env, np.random.default_rng(actor_id), 0.1, 0.0)
    settings = ActorSettings(
        actor_id=actor_id,
        env=args.env,
        frame_skip=args.frame_skip,
        seed=actor_id,
        episodes=args.episodes,
        episode_seconds=args.episode_seconds,
    )
    publisher: _Stepping | Publisher
    if mode == "step":
        publisher = _Stepping()
    elif mode == "iceoryx2":
        max_payload = 64 * (env.obs_dim + env.act_dim + 1) + env.obs_dim
        publisher = Publisher.shm(actor_id, args.service_prefix, max_payload)
        publisher.wait_for_replay(30.0)
    else:
        publisher = Publisher.insert(actor_id, args.replay)
    start = time.perf_counter()
    results = run_actor(settings, env, behaviour, publisher)
    if isinstance(publisher, Publisher):
        if not publisher.confirm(30.0):
            raise SystemExit(f"{mode}: the replay did not confirm every chunk")
        elapsed = time.perf_counter() - start
        publisher.close()
    else:
        elapsed = time.perf_counter() - start
    return sum(r.steps for r in results) / elapsed


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m stride_actor.bench", description=__doc__)
    p.add_argument("--env", default="door-open")
    p.add_argument("--frame-skip", type=int, default=5)
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--episode-seconds", type=float, default=5.0)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--service-prefix", required=True)
    p.add_argument("--replay", required=True)
    args = p.parse_args(argv)
    best = {"step": 0.0, "iceoryx2": 0.0, "insert": 0.0}
    actor_id = 700
    for _ in range(args.rounds):
        for mode in best:
            actor_id += 1
            best[mode] = max(best[mode], measure(mode, args, actor_id))
    probe = make_env(args.env, args.frame_skip, 0, 1)
    print(json.dumps({"env": probe.env_id, "frame_skip": args.frame_skip, "dt": probe.dt, "steps_per_second": best}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
