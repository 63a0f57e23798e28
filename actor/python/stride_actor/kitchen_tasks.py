"""Which FrankaKitchen sub-tasks a recorded episode completed, read from its
observations, and a per-δt report of a kitchen recording.

A kitchen episode's return counts completed sub-tasks but not which ones. The
59-float observation holds the objects' joint positions (robot qpos 9, robot qvel 9,
then the objects' qpos), so a sub-task is complete at a step where gymnasium-robotics'
own test holds: ``‖qpos[OBS_ELEMENT_INDICES[task]] − OBS_ELEMENT_GOALS[task]‖ < 0.3``.
The observation carries the env's small object noise (``object_noise_ratio``), so a
step within that noise of the threshold can read either way.

Run in the project venv on a recording (``stride experiment kitchen`` writes
``experiments/kitchen/dataset/data/*.mcap``)::

    actor/python/.venv/bin/python -m stride_actor.kitchen_tasks 'experiments/kitchen/dataset/data/*.mcap'

Layout
------
- :func:`completed_sub_tasks` — the sub-tasks completed at some step of an episode.
- :func:`report` — per δt: episodes, mean return, the share completing each sub-task.
"""

from __future__ import annotations

import sys

import numpy as np

from stride_actor.recording import expand, read_episodes

# The objects' qpos start at observation index 18; qpos index j (j ≥ 9) is at j + 9.
OBJECT_QPOS_OFFSET = 9
OBS_DIM = 59


def _goals() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], float]:
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import (
        BONUS_THRESH,
        OBS_ELEMENT_GOALS,
        OBS_ELEMENT_INDICES,
    )

    return OBS_ELEMENT_INDICES, OBS_ELEMENT_GOALS, float(BONUS_THRESH)


def completed_sub_tasks(observations: np.ndarray) -> set[str]:
    """The sub-tasks complete at some row of ``observations`` ``[steps, 59]``."""
    obs = np.asarray(observations, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != OBS_DIM:
        raise ValueError(f"observations: {obs.shape}, but kitchen observations are [steps, {OBS_DIM}]")
    indices, goals, threshold = _goals()
    done = set()
    for task, index in indices.items():
        distance = np.linalg.norm(obs[:, np.asarray(index) + OBJECT_QPOS_OFFSET] - goals[task], axis=1)
        if np.any(distance < threshold):
            done.add(task)
    return done


def report(patterns: list[str], tasks: list[str]) -> str:
    """A markdown table per δt of the kitchen episodes in ``patterns``."""
    rows: dict[float, list[tuple[float, set[str]]]] = {}
    for episode in read_episodes(expand(patterns)):
        if episode.env_id != "kitchen" or not episode.ended:
            continue
        obs, _, reward = episode.arrays()
        assert episode.final_obs is not None
        steps = np.vstack([obs, episode.final_obs.reshape(1, -1)])
        rows.setdefault(episode.dt, []).append((float(reward.sum()), completed_sub_tasks(steps)))
    lines = [
        "| δt | episodes | mean return | " + " | ".join(tasks) + " |",
        "|---|---|---|" + "---|" * len(tasks),
    ]
    for dt in sorted(rows, reverse=True):
        episodes = rows[dt]
        shares = [100.0 * np.mean([task in done for _, done in episodes]) for task in tasks]
        mean_return = np.mean([r for r, _ in episodes])
        cells = " | ".join(f"{s:.0f} %" for s in shares)
        lines.append(f"| {dt:g} | {len(episodes)} | {mean_return:.2f} | {cells} |")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python -m stride_actor.kitchen_tasks <recording.mcap or glob> ...")
    print(report(sys.argv[1:], ["microwave", "kettle", "light switch", "slide cabinet"]))
