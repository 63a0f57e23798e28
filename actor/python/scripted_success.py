"""Max success of the scripted behaviours per frame skip and noise level, and the
time to success: the numbers of docs/PYTHON_ACTORS.md. Run in the project venv:

    actor/python/.venv/bin/python actor/python/scripted_success.py door-open
    actor/python/.venv/bin/python actor/python/scripted_success.py kitchen
"""

import sys
import time

import numpy as np

from stride_actor.actor import episode_seed, episode_steps
from stride_actor.behaviour import make_behaviour
from stride_actor.envs import make_env

TASKS = {
    # env: (frame skips, (noise_std, epsilon) levels, episodes, seconds, env seed)
    "door-open": ([1, 2, 5, 10], [(0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (1.0, 0.2), (2.0, 0.0)], 8, 5.0, 7),
    "kitchen": ([30, 40], [(0.0, 0.0), (0.1, 0.0), (0.3, 0.1)], 3, 32.0, 0),
}

task = sys.argv[1] if len(sys.argv) > 1 else "door-open"
frame_skips, levels, episodes, seconds, seed = TASKS[task]
for noise, eps in levels:
    cells = []
    for fs in frame_skips:
        probe = make_env(task, fs, seed, 1)
        steps = episode_steps(seconds, probe.dt)
        env = make_env(task, fs, seed, steps)
        behaviour = make_behaviour("scripted", env, np.random.default_rng(1), noise, eps)
        successes, first, returns, started, stepped = [], [], [], time.perf_counter(), 0
        for ep in range(episodes):
            obs = env.reset(seed=episode_seed(seed, ep))
            behaviour.begin_episode()
            best, at, ret = 0.0, None, 0.0
            for t in range(steps):
                obs, reward, terminated, info = env.step(behaviour.act(obs))
                ret += reward
                stepped += 1
                s = env.success(info) or 0.0
                if s > 0 and at is None:
                    at = (t + 1) * env.dt
                best = max(best, s)
                if terminated:
                    break
            successes.append(best)
            returns.append(ret)
            if at is not None:
                first.append(at)
        ms = 1e3 * (time.perf_counter() - started) / max(stepped, 1)
        span = f"{min(first):.1f}-{max(first):.1f} s" if first else "never"
        # FrankaKitchen's return is the number of sub-tasks completed (the paper's metric).
        extra = f", mean return {np.mean(returns):.2f}" if task == "kitchen" else ""
        cells.append(f"fs {fs}: {100 * np.mean(successes):.0f} %{extra} (first success {span}; {ms:.2f} ms/step)")
    print(f"noise_std {noise}, epsilon {eps}: " + "; ".join(cells), flush=True)
