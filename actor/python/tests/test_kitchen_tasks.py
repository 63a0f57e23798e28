"""pytest tests of reading completed FrankaKitchen sub-tasks from observations: they
agree with the env's own completion record on a scripted episode, and an observation
of another layout is refused naming the field."""

from __future__ import annotations

import numpy as np
import pytest

from stride_actor.envs import make_env
from stride_actor.kitchen_script import KitchenScript
from stride_actor.kitchen_tasks import completed_sub_tasks


def test_the_observations_say_what_the_env_says_was_completed() -> None:
    env = make_env("kitchen", 40, 0, 200, {"tasks_to_complete": ["microwave", "kettle"]})
    obs = env.reset(seed=0)
    script = KitchenScript(env)
    script.begin_episode()
    rows, by_env = [obs], set()
    for _ in range(200):
        obs, _, terminated, info = env.step(script.get_action(obs))
        rows.append(obs)
        by_env |= set(info.get("step_task_completions", []))
        if terminated:
            break
    assert by_env == {"microwave", "kettle"}
    assert completed_sub_tasks(np.asarray(rows)) == by_env
    assert completed_sub_tasks(np.asarray(rows[:1])) == set(), "nothing is done at the start"


def test_observations_of_another_layout_are_refused() -> None:
    with pytest.raises(ValueError, match=r"observations: \(3, 39\), but kitchen observations are \[steps, 59\]"):
        completed_sub_tasks(np.zeros((3, 39)))
