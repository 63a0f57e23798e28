"""pytest tests of the scripted FrankaKitchen behaviour: the paper's four sub-tasks
completed in the paper's order by the noise-free script, any ordered subset, the
same motion in seconds at both of the paper's frame skips, and a sub-task the script
cannot do refused naming the setting."""

from __future__ import annotations

import numpy as np
import pytest

from stride_actor.actor import episode_steps
from stride_actor.envs import EnvError, make_env
from stride_actor.kitchen_script import SUB_TASKS, KitchenScript

PAPER_ORDER = ["microwave", "kettle", "light switch", "slide cabinet"]


def completions(frame_skip: int, seconds: float, tasks: list[str] | None = None) -> dict[str, float]:
    """Seconds into the episode at which each sub-task was completed."""
    probe = make_env("kitchen", frame_skip, 0, 1)
    steps = episode_steps(seconds, probe.dt)
    env = make_env("kitchen", frame_skip, 0, steps, {"tasks_to_complete": tasks} if tasks else None)
    obs = env.reset(seed=0)
    script = KitchenScript(env)
    script.begin_episode()
    done: dict[str, float] = {}
    for t in range(steps):
        obs, _, terminated, info = env.step(script.get_action(obs))
        for task in info.get("step_task_completions", []):
            done[task] = (t + 1) * env.dt
        if terminated:
            break
    return done


def test_the_script_completes_the_four_sub_tasks_in_the_papers_order() -> None:
    assert list(SUB_TASKS) == PAPER_ORDER
    done = completions(40, 32.0)
    assert sorted(done, key=done.__getitem__) == PAPER_ORDER, done


def test_an_ordered_subset_is_scripted_in_its_own_order() -> None:
    done = completions(40, 16.0, ["light switch", "slide cabinet"])
    assert sorted(done, key=done.__getitem__) == ["light switch", "slide cabinet"], done


def test_the_motion_is_timed_in_seconds_at_both_frame_skips() -> None:
    fine, coarse = completions(30, 8.0, ["microwave"]), completions(40, 8.0, ["microwave"])
    assert "microwave" in fine and "microwave" in coarse
    assert abs(fine["microwave"] - coarse["microwave"]) < 1.0, (fine, coarse)


def test_a_sub_task_without_a_script_is_refused_naming_the_setting() -> None:
    env = make_env("kitchen", 40, 0, 10, {"tasks_to_complete": ["microwave", "hinge cabinet"]})
    with pytest.raises(ValueError, match=r"tasks_to_complete: no scripted behaviour for 'hinge cabinet'"):
        KitchenScript(env)


def test_the_action_stays_in_the_action_space() -> None:
    env = make_env("kitchen", 40, 0, 50)
    obs = env.reset(seed=0)
    script = KitchenScript(env)
    script.begin_episode()
    for _ in range(50):
        action = script.get_action(obs)
        assert action.shape == (9,) and np.all(np.abs(action) <= 1.0)
        obs, _, _, _ = env.step(action)


def test_the_kitchen_dt_is_the_models_and_a_frame_skip_it_cannot_take_is_refused() -> None:
    assert make_env("kitchen", 30, 0, 10).dt == pytest.approx(0.06, rel=1e-12)
    assert make_env("kitchen", 40, 0, 10).dt == pytest.approx(0.08, rel=1e-12)
    with pytest.raises(EnvError, match="frame_skip: must be ≥ 1"):
        make_env("kitchen", 0, 0, 10)
