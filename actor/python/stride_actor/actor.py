"""The episode loop of a Python actor: step the env at its δt, publish every step,
write one line per episode.

The publisher (``stride_actor._native.Publisher``) cuts the steps into chunks of
``chunk_steps`` steps with the Rust actors' ``ChunkBuilder``; an episode's last step
is ``truncated`` when the episode ran its length, ``terminal`` when the env ended it,
and carries the observation after it. Episode lines are the
``{"kind":"episode"}`` records of ``stride_proto::metric_lines::EpisodeRecord``, plus
``success`` (mean over the steps) and ``max_success`` for tasks with a success
signal.

Each episode's first chunk carries the episode's record (the Rust
``stride_proto::episode_record::EpisodeRecord``, JSON): the actor's ``source`` and
the episode's reset seed, task variant and policy version, so a recording says how
to make every episode again (:mod:`stride_actor.resimulate`).

Layout
------
- :class:`Chunk` — what a publisher takes.
- :class:`ActorSettings` — what one actor runs.
- :func:`episode_seed`, :func:`episode_record` — an episode's reset and its record.
- :func:`run_actor` — the loop; returns per-episode results.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger("stride_actor")


@dataclass
class Chunk:
    """One chunk as ``stride_actor._native.Publisher.publish`` takes it as it is (the
    Rust ``ChunkView``; for tests that send chunks of their own, e.g. broken ones —
    actors publish ``step`` by ``step``): float32
    ``obs`` ``[steps, obs_dim]``, ``act`` ``[steps, act_dim]``, ``reward``
    ``[steps]``, and ``final_obs`` ``[obs_dim]`` when it ends the episode. The
    publisher adds the actor id and this process's incarnation."""

    sequence: int
    episode_id: int
    first_step: int
    env_id: str
    dt: float
    obs: np.ndarray
    act: np.ndarray
    reward: np.ndarray
    episode_start: bool
    terminal: bool = False
    truncated: bool = False
    final_obs: np.ndarray | None = None
    # The episode's record (JSON bytes), on the chunk that starts it; None: none.
    episode_record: bytes | None = None


@dataclass
class ActorSettings:
    actor_id: int
    env: str
    frame_skip: int
    seed: int
    episodes: int | None
    episode_seconds: float
    # Control steps per episode at every frame skip (the paper's door runs: 500);
    # None: `episode_seconds` of simulated time.
    episode_steps: int | None = None
    policy: str = "scripted"
    noise_std: float = 0.0
    epsilon: float = 0.0
    deterministic: bool = False
    chunk_steps: int = 64
    env_kwargs: dict = field(default_factory=dict)
    total_steps: int | None = None
    episodes_per_version: int | None = None
    # Index of the first episode (its reset seed is `episode_seed(seed, index)`), so a
    # fresh evaluator plays a long-running one's episodes first_episode, …; `episodes`
    # counts from it (the Rust ActorConfig's `first_episode`).
    first_episode: int = 0
    # One step per δt of wall-clock time, as a robot (and the Rust actors' `realtime`).
    realtime: bool = False
    # `source` of every episode record (stride, actor, env, behaviour, config);
    # None: episodes carry no record.
    source: dict | None = None


@dataclass
class EpisodeResult:
    episode: int
    steps: int
    episode_return: float
    success: float | None
    max_success: float | None
    policy_version: int | None
    policy_step: int | None
    complete: bool = True


STEP_ROUNDING_SLACK = 1e-9


def episode_steps(seconds: float, dt: float) -> int:
    """Steps of an episode of `seconds` at `dt`, the rule of the Rust actors
    (``actor/src/episode.rs``): the nearest whole number when `seconds / dt` is one up
    to rounding, else rounded up, so an episode lasts at least `seconds`."""
    if not (math.isfinite(seconds) and seconds > 0 and math.isfinite(dt) and dt > 0):
        raise ValueError(f"episode_seconds: {seconds} s at dt = {dt} s is not a positive length")
    exact = seconds / dt
    nearest = round(exact)
    steps = nearest if abs(exact - nearest) <= STEP_ROUNDING_SLACK * max(nearest, 1.0) else math.ceil(exact)
    return max(1, int(steps))


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of episode `episode` of an actor seeded `seed` (a fresh env
    replays the same episode from it)."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def episode_record(
    schema: str, source: dict, episode: int, seed: int, task: dict | None, policy_version: int | None
) -> str:
    """The record of one episode (field names exactly as the Rust ``EpisodeRecord``)."""
    return json.dumps(
        {
            "schema": schema,
            "source": source,
            "episode": {
                "index": episode,
                "seed": seed,
                "reset_state": None,
                "task": task,
                "policy_version": policy_version,
            },
        }
    )


def episode_line(actor_id: int, dt: float, r: EpisodeResult) -> str:
    """One ``EpisodeRecord`` line (field names exactly as the Rust type)."""
    record = {
        "kind": "episode",
        "actor_id": actor_id,
        "dt": dt,
        "episode": r.episode,
        "return": r.episode_return,
        "steps": r.steps,
        "policy_version": r.policy_version,
        "policy_step": r.policy_step,
        "time": time.time(),
    }
    if r.success is not None:
        record["success"] = r.success
        record["max_success"] = r.max_success
    return json.dumps(record)


def _wait_for_new_version(
    behaviour, played: dict, per_version: int, stop: threading.Event, actor_id: int, reported: set
) -> bool:
    """Evaluators: reports each version played `per_version` times to the
    learner (which may hold for it), then waits until the learner's latest
    version has fewer than `per_version` episodes played; False if stopped first."""
    for version, count in played.items():
        if count >= per_version and version not in reported:
            behaviour.policy.report_played(actor_id, version)
            reported.add(version)
    while not stop.is_set():
        latest = behaviour.policy.latest_version
        if latest is not None and played.get(latest, 0) < per_version:
            return True
        time.sleep(0.05)
    return False


def run_actor(
    settings: ActorSettings,
    env,
    behaviour,
    publisher,
    episodes_out=None,
    stop: threading.Event | None = None,
    record_schema: str = "stride.episode/1",
):
    """Plays episodes until the `episodes` or `total_steps` budget or `stop`,
    publishing every step; returns the results (the last one incomplete if stopped
    mid-episode: its steps are published, without an episode end)."""
    stop = stop or threading.Event()
    steps = settings.episode_steps or episode_steps(settings.episode_seconds, env.dt)
    per_version = settings.episodes_per_version if settings.policy == "learned" else None
    played: dict[int, int] = {}
    reported: set[int] = set()
    publisher.begin(env.env_id, env.dt, env.obs_dim, env.act_dim, settings.chunk_steps)
    total_steps = 0
    results = []
    episode = settings.first_episode
    while not stop.is_set():
        if settings.episodes is not None and episode - settings.first_episode >= settings.episodes:
            break
        if settings.total_steps is not None and total_steps >= settings.total_steps:
            break
        if per_version is not None and not _wait_for_new_version(
            behaviour, played, per_version, stop, settings.actor_id, reported
        ):
            break
        seed = episode_seed(settings.seed, episode)
        obs = env.reset(seed=seed)
        if behaviour.begin_episode() is False:
            break  # stopped while waiting for the learner's first policy
        if settings.source is not None:
            record = episode_record(record_schema, settings.source, episode, seed, env.task(), behaviour.version)
            publisher.set_episode_record(record)
        taken = 0
        total, successes, max_success = 0.0, [], None
        complete = False
        pace = time.monotonic()
        for t in range(steps):
            if settings.realtime:
                pace += env.dt
                time.sleep(max(0.0, pace - time.monotonic()))
            action = np.asarray(behaviour.act(obs), dtype=np.float32).reshape(env.act_dim)
            next_obs, reward, terminated, info = env.step(action)
            total += reward
            s = env.success(info)
            if s is not None:
                successes.append(s)
                max_success = s if max_success is None else max(max_success, s)
            last = terminated or t == steps - 1
            end = "terminal" if terminated else ("truncated" if last else None)
            # The publisher cuts the steps into chunks (Rust's ChunkBuilder).
            publisher.step(obs, action, reward, end, next_obs if end else None)
            taken += 1
            obs = next_obs
            if last:
                complete = True
                break
            if stop.is_set():
                # The unfinished episode's steps go out without an episode end.
                publisher.flush()
                break
        total_steps += taken
        result = EpisodeResult(
            episode=episode,
            steps=taken,
            episode_return=total,
            success=float(np.mean(successes)) if successes else None,
            max_success=max_success,
            policy_version=behaviour.version,
            policy_step=behaviour.step,
            complete=complete,
        )
        results.append(result)
        episode += 1
        if not complete:
            break
        if behaviour.version is not None:
            played[behaviour.version] = played.get(behaviour.version, 0) + 1
        if episodes_out is not None:
            episodes_out.write(episode_line(settings.actor_id, env.dt, result) + "\n")
            episodes_out.flush()
        log.info(
            "episode done actor_id=%d episode=%d steps=%d return=%.3f max_success=%s policy_version=%s",
            settings.actor_id,
            result.episode,
            result.steps,
            total,
            max_success,
            behaviour.version,
        )
    return results
