"""``python -m stride_actor``: one Python actor, publishing to a replay over iceoryx2
(``--service-prefix``, same host) or gRPC ``Insert`` (``--replay http://host:port``, or
``https://host:port`` with ``--tls-ca`` for a TLS-only replay).

Settings come from flags, or from a stride actor config (``--config actor.toml``, the
TOML of ``stride_actor::ActorConfig`` with a ``[python]`` section — what ``stride
actor``, ``stride run`` and ``stride experiment`` pass). ``--describe`` prints the
env's δt (read from the simulator) and dims as JSON and exits.

Exit status: 0 when every chunk is confirmed by the replay (or nothing was to be
published), 1 when not (the log says how many are unconfirmed), 2 on a bad argument
or environment.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time

import numpy as np

from . import _native
from .actor import ActorSettings, episode_steps, run_actor
from .behaviour import make_behaviour
from .envs import EnvError, make_env

log = logging.getLogger("stride_actor")


def parse_args(argv=None) -> argparse.Namespace:
    # The Rust ActorConfig's defaults (one set for the flags and for --config).
    defaults = json.loads(_native.default_config())
    p = argparse.ArgumentParser(prog="python -m stride_actor", description=__doc__)
    p.add_argument("--config", help="a stride actor config (TOML) with a [python] section; replaces the flags below")
    p.add_argument("--describe", action="store_true", help="print {env_id, dt, obs_dim, act_dim} as JSON and exit")
    p.add_argument("--report-out", help="write the exit report (JSON) here")
    p.add_argument("--actor-id", type=int, help="stable id, unique among one replay's actors")
    p.add_argument("--env", help="door-open, kitchen, or any Gymnasium id (e.g. Pendulum-v1)")
    p.add_argument("--env-kwargs", default="{}", help="JSON object passed to gymnasium.make")
    p.add_argument(
        "--frame-skip", type=int, default=1, help="physics steps per control step; δt is read from the simulator"
    )
    p.add_argument("--seed", type=int)
    p.add_argument("--episodes", type=int, help="complete episodes to play (absent: until stopped)")
    p.add_argument(
        "--first-episode",
        type=int,
        default=0,
        help="index of the first episode (config: first_episode): a fresh evaluator plays a running one's episodes",
    )
    p.add_argument(
        "--episode-seconds",
        type=float,
        default=_native.DEFAULT_EPISODE_SECONDS,
        help="episode length in simulated seconds",
    )
    p.add_argument(
        "--episode-steps",
        type=int,
        help="episode length in control steps, the same at every frame skip (replaces --episode-seconds)",
    )
    p.add_argument(
        "--fixed-task",
        type=int,
        help="door-open: one door position for every episode, frozen by this seed (absent: one of 50 per episode)",
    )
    p.add_argument("--policy", choices=["scripted", "random", "learned"], default="scripted")
    p.add_argument("--noise-std", type=float, default=0.0, help="Gaussian action noise of the scripted policy")
    p.add_argument("--epsilon", type=float, default=0.0, help="probability of a uniform random action per step")
    p.add_argument("--deterministic", action="store_true", help="learned policy: tanh(mean), for evaluation")
    p.add_argument(
        "--episodes-per-version", type=int, help="learned policy: episodes per version, then wait for the next"
    )
    p.add_argument("--learner", help="learner address for --policy learned (http://host:port, https://host:port)")
    p.add_argument("--chunk-steps", type=int, default=defaults["chunk_steps"], help="steps per chunk")
    p.add_argument("--realtime", action="store_true", help="one step per δt of wall-clock time")
    p.add_argument("--service-prefix", help="iceoryx2 service prefix of a replay on this host")
    p.add_argument(
        "--replay", help="replay gRPC address for Insert (another host): http://host:port, https://host:port"
    )
    p.add_argument("--no-publish", action="store_true", help="play and report episodes only (an evaluator)")
    p.add_argument("--token-file", help="bearer token for Insert and WatchPolicy")
    p.add_argument(
        "--tls-ca",
        help="CA certificate (PEM) that https:// --replay and --learner addresses are verified against",
    )
    p.add_argument("--episodes-out", help="append one JSON line per episode here")
    p.add_argument(
        "--confirm-timeout",
        type=float,
        default=defaults["wait_for_replay_seconds"],
        help="seconds to wait for the replay (config: wait_for_replay_seconds): to subscribe, "
        "to confirm a full backlog, to confirm the last chunks",
    )
    p.add_argument("--log-format", choices=["text", "json"], default="text")
    return p.parse_args(argv)


def apply_config(args: argparse.Namespace) -> None:
    """Fills `args` from a stride ActorConfig TOML, parsed, defaulted and validated by
    Rust (``_native.load_config``: the fields of actor/src/config.rs, one set of
    defaults for ``stride actor`` and ``python -m stride_actor``)."""
    c = json.loads(_native.load_config(args.config))
    args.config_json = c
    py = c.get("python")
    if not py:
        raise EnvError("python: the config has no [python] section (a Rust actor config: run `stride actor`)")
    args.actor_id = c["actor_id"]
    args.seed = c["seed"]
    args.env = py["gym_id"]
    args.frame_skip = py["frame_skip"]
    args.env_kwargs = py["env_kwargs"] or "{}"
    args.noise_std = py["noise_std"]
    args.epsilon = py["epsilon"]
    args.fixed_task = py["fixed_task"]
    env = c["env"]
    args.episode_steps = env["episode_steps"]
    args.episode_seconds = env["episode_seconds"] or _native.DEFAULT_EPISODE_SECONDS
    args.episodes = c["episodes"]
    args.first_episode = c["first_episode"]
    args.total_steps = c["total_steps"]
    policy = c["policy"]
    args.policy = policy["kind"]
    args.learner = policy["learner"]
    args.deterministic = policy["deterministic"]
    args.episodes_per_version = policy["episodes_per_version"]
    args.chunk_steps = c["chunk_steps"]
    args.realtime = c["realtime"]
    args.replay = c["replay"]
    args.service_prefix = None if args.replay else c["service_prefix"]
    args.no_publish = not c["publish"]
    args.token_file = c["token_file"]
    args.tls_ca = c["tls_ca"]
    args.episodes_out = c["metrics_path"]
    args.confirm_timeout = float(c["wait_for_replay_seconds"])


class NullPublisher:
    """An evaluator's sink: nothing is published."""

    def begin(self, env_id: str, dt: float, obs_dim: int, act_dim: int, chunk_steps: int = 64) -> None:
        pass

    def step(self, obs, act, reward, end=None, final_obs=None) -> None:
        pass

    def flush(self) -> None:
        pass

    def set_episode_record(self, record: str) -> None:
        pass


def config_of_args(args: argparse.Namespace) -> dict:
    """The actor config a command line without ``--config`` amounts to (the fields
    of the Rust ``ActorConfig``; unset ones take its defaults)."""
    config = {
        "actor_id": args.actor_id,
        "seed": args.seed,
        "chunk_steps": args.chunk_steps,
        "episodes": args.episodes,
        "first_episode": args.first_episode,
        "realtime": args.realtime,
        "replay": args.replay,
        "service_prefix": args.service_prefix,
        "publish": not args.no_publish,
        "token_file": args.token_file,
        "tls_ca": args.tls_ca,
        "metrics_path": args.episodes_out,
        # One length: steps when given, else seconds (the Rust config takes one).
        "env": {"episode_steps": args.episode_steps}
        if args.episode_steps is not None
        else {"episode_seconds": args.episode_seconds},
        "policy": {
            "kind": args.policy,
            "learner": args.learner,
            "deterministic": args.deterministic,
            "episodes_per_version": args.episodes_per_version,
        },
        "python": {
            "gym_id": args.env,
            "frame_skip": args.frame_skip,
            "env_kwargs": args.env_kwargs,
            "noise_std": args.noise_std,
            "epsilon": args.epsilon,
            "fixed_task": args.fixed_task,
        },
    }

    def present(value):
        if isinstance(value, dict):
            return {k: present(v) for k, v in value.items() if v is not None}
        return value

    return present(config)


def record_source(args: argparse.Namespace, env, steps: int) -> dict:
    """``source`` of this actor's episode records (the Rust ``Source``)."""
    config = getattr(args, "config_json", None) or config_of_args(args)
    return {
        "stride_version": _native.STRIDE_VERSION,
        "stride_commit": _native.STRIDE_COMMIT,
        "actor_id": args.actor_id,
        "env": env.provenance(steps),
        "behaviour": {
            "kind": args.policy,
            "settings": {
                "noise_std": args.noise_std,
                "epsilon": args.epsilon,
                "deterministic": args.deterministic,
                "learner": args.learner,
            },
        },
        "actor_config": _native.config_toml(json.dumps(config)),
    }


def watch_parent(stop: threading.Event) -> None:
    """Stops the actor once the ``stride actor`` that started it is gone (``kill -9``
    leaves it no chance to forward a signal): its pid is in ``STRIDE_PARENT_PID``."""
    parent = os.environ.get("STRIDE_PARENT_PID")
    if not parent or not parent.isdigit():
        return

    def watch() -> None:
        while not stop.wait(0.5):
            if os.getppid() != int(parent):
                log.warning("the stride actor that started this one (pid %s) is gone; stopping", parent)
                stop.set()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv=None) -> int:
    args = parse_args(argv)
    args.total_steps = None
    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format='{"level":"%(levelname)s","target":"%(name)s","message":"%(message)s"}'
        if args.log_format == "json"
        else "%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        if args.config:
            apply_config(args)
        if args.env is None:
            raise EnvError("env: give --env or --config")
        env_kwargs = json.loads(args.env_kwargs)
        probe = make_env(args.env, args.frame_skip, args.seed or 0, 1, env_kwargs, args.fixed_task)
        if args.describe:
            print(
                json.dumps({"env_id": probe.env_id, "dt": probe.dt, "obs_dim": probe.obs_dim, "act_dim": probe.act_dim})
            )
            return 0
        if args.actor_id is None or args.seed is None:
            raise EnvError("actor_id, seed: required")
        if not args.no_publish and not (args.service_prefix or args.replay):
            raise EnvError("replay: give --service-prefix (iceoryx2) or --replay (Insert), or --no-publish")
        # The learner's address and the CA file are checked here, before any
        # stepping (exit 2); the replay's when its channel opens (exit 2 too).
        learner = args.learner if args.learner and args.policy == "learned" else None
        if learner is not None:
            _native.check_endpoint(learner, args.tls_ca)
        if args.episode_steps is not None and args.episode_steps < 1:
            raise EnvError(f"env.episode_steps: must be >= 1, got {args.episode_steps}")
        steps = args.episode_steps or episode_steps(args.episode_seconds, probe.dt)
        env = make_env(args.env, args.frame_skip, args.seed, steps, env_kwargs, args.fixed_task)
        source = record_source(args, env, steps)
    except (EnvError, ValueError, KeyError, _native.InvalidConfig) as e:
        log.error("%s", e)
        return 2

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    watch_parent(stop)
    settings = ActorSettings(
        actor_id=args.actor_id,
        env=args.env,
        frame_skip=args.frame_skip,
        seed=args.seed,
        episodes=args.episodes,
        first_episode=args.first_episode,
        episode_seconds=args.episode_seconds,
        episode_steps=args.episode_steps,
        policy=args.policy,
        noise_std=args.noise_std,
        epsilon=args.epsilon,
        deterministic=args.deterministic,
        chunk_steps=args.chunk_steps,
        env_kwargs=env_kwargs,
        total_steps=args.total_steps,
        episodes_per_version=args.episodes_per_version,
        realtime=args.realtime,
        source=source,
    )
    learned = None
    if settings.policy == "learned":
        if learner is None:
            log.error("policy.learner: a learned policy needs the learner's address")
            return 2
        learned = _native.LearnedPolicy.watch(args.learner, token_file=args.token_file, tls_ca=args.tls_ca)

        def interrupt_on_stop(policy: _native.LearnedPolicy = learned) -> None:
            stop.wait()
            policy.interrupt()

        threading.Thread(target=interrupt_on_stop, daemon=True).start()
    rng = np.random.default_rng(np.random.SeedSequence([settings.seed, 1]))
    behaviour = make_behaviour(
        settings.policy, env, rng, settings.noise_std, settings.epsilon, learned, settings.deterministic
    )
    log.info(
        "actor starting actor_id=%d env=%s frame_skip=%d dt=%s steps_per_episode=%d",
        settings.actor_id,
        env.env_id,
        settings.frame_skip,
        env.dt,
        steps,
    )
    episodes_out = open(args.episodes_out, "a") if args.episodes_out else None
    started = time.monotonic()
    confirmed, unconfirmed, chunks = True, 0, 0
    results = []
    try:
        if args.no_publish:
            results = run_actor(
                settings, env, behaviour, NullPublisher(), episodes_out, stop, _native.EPISODE_RECORD_SCHEMA
            )
        else:
            try:
                if args.service_prefix:
                    max_payload = settings.chunk_steps * (env.obs_dim + env.act_dim + 1) + env.obs_dim
                    publisher = _native.Publisher.shm(
                        settings.actor_id, args.service_prefix, max_payload, confirm_timeout=args.confirm_timeout
                    )
                else:
                    publisher = _native.Publisher.insert(
                        settings.actor_id,
                        args.replay,
                        token_file=args.token_file,
                        tls_ca=args.tls_ca,
                        confirm_timeout=args.confirm_timeout,
                    )
            except _native.InvalidConfig as e:
                log.error("%s", e)
                return 2

            # A stop (signal, parent gone) also ends a publish the replay holds back.
            def abort_on_stop(channel: _native.Publisher = publisher) -> None:
                stop.wait()
                channel.abort()

            threading.Thread(target=abort_on_stop, daemon=True).start()
            try:
                if not publisher.wait_for_replay(args.confirm_timeout):
                    return 1  # stopped before the replay subscribed
                try:
                    results = run_actor(
                        settings, env, behaviour, publisher, episodes_out, stop, _native.EPISODE_RECORD_SCHEMA
                    )
                except _native.Interrupted:
                    # Stopped while the replay held back: the kept chunks stay unconfirmed.
                    log.warning("stopped while waiting for the replay (actor_id=%d)", settings.actor_id)
                except _native.ActorError as e:
                    log.error("%s", e)
                    stop.set()
                try:
                    # After a stop the wait is short: the replay may be stopping too (S12).
                    confirmed = publisher.confirm(2.0 if stop.is_set() else args.confirm_timeout)
                except _native.ActorError as e:
                    log.error("%s", e)
                    confirmed = False
                chunks, unconfirmed = publisher.chunks, publisher.unconfirmed
            except _native.NoReplay as e:
                log.error("%s", e)
                return 1
            finally:
                publisher.close()
    finally:
        if learned is not None:
            learned.close()
        if episodes_out is not None:
            episodes_out.close()
    complete = [r for r in results if r.complete]
    report = {
        "actor_id": settings.actor_id,
        "dt": env.dt,
        "episodes": len(complete),
        "steps": sum(r.steps for r in results),
        "chunks": chunks,
        "mean_return": float(np.mean([r.episode_return for r in complete])) if complete else None,
        "confirmed": confirmed,
        "unconfirmed_chunks": unconfirmed,
        "interrupted": stop.is_set(),
        "seconds": time.monotonic() - started,
    }
    if args.report_out:
        with open(args.report_out, "w") as f:
            json.dump(report, f)
    log.info("actor done %s", json.dumps(report))
    return 0 if confirmed else 1


if __name__ == "__main__":
    sys.exit(main())
