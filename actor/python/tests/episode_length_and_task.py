"""Checks two episode settings of the Python actors, without a replay (nothing is
published): ``episode_steps`` gives the same number of control steps at every frame
skip, and door-open's ``fixed_task`` freezes the door position for every episode and
every actor seed given the same value (one of 50 positions per episode without it).
Prints ``ok`` and exits 0, or fails with an assertion naming what differed."""

import threading

import numpy as np

from stride_actor.__main__ import NullPublisher
from stride_actor.actor import ActorSettings, run_actor
from stride_actor.behaviour import make_behaviour
from stride_actor.envs import EnvError, make_env


def episode_lengths(frame_skip: int, steps: int) -> list[int]:
    env = make_env("door-open", frame_skip, 3, steps)
    settings = ActorSettings(
        actor_id=0,
        env="door-open",
        frame_skip=frame_skip,
        seed=3,
        episodes=2,
        episode_seconds=99.0,
        episode_steps=steps,
    )
    behaviour = make_behaviour("random", env, np.random.default_rng(0), 0.0, 0.0, None, False)
    results = run_actor(settings, env, behaviour, NullPublisher(), stop=threading.Event())
    return [r.steps for r in results]


def door_positions(actor_seed: int, fixed_task: int | None, episodes: int = 4) -> list[np.ndarray]:
    env = make_env("door-open", 5, actor_seed, 10, fixed_task=fixed_task)
    out = []
    for episode in range(episodes):
        env.reset(seed=1000 + episode)
        out.append(np.array(env.env.unwrapped._target_pos, dtype=np.float64))
    return out


for fs in (1, 5):
    got = episode_lengths(fs, 7)
    assert got == [7, 7], f"frame skip {fs}: episode_steps 7 gave {got}"

fixed_a = door_positions(1, fixed_task=11)
fixed_b = door_positions(2, fixed_task=11)
assert all(np.array_equal(p, fixed_a[0]) for p in fixed_a + fixed_b), f"fixed task moved: {fixed_a} {fixed_b}"
other = door_positions(1, fixed_task=12)
assert not np.array_equal(other[0], fixed_a[0]), "another fixed_task seed gives another door position"
free = door_positions(1, fixed_task=None)
assert len({tuple(p) for p in free}) > 1, f"without fixed_task every episode drew the same door: {free}"
try:
    make_env("Pendulum-v1", 1, 0, 10, fixed_task=1)
    raise AssertionError("fixed_task on a Gymnasium env was accepted")
except EnvError as e:
    assert "fixed_task" in str(e), e
print("ok")
