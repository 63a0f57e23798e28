"""Re-simulates recorded door-open episodes in a fresh Meta-World env and compares
every observation and reward with the recording. Input JSON (written by
tests/tests/python_actor.rs from the MCAP segments): {"seed", "frame_skip",
"episode_seconds", "episodes": [{"episode", "obs": [[...]], "act": [[...]],
"reward": [...], "final_obs": [...]}]}. Prints one JSON line with the largest
differences; exit 1 if any is non-zero."""

import json
import sys

import numpy as np

from stride_actor.actor import episode_seed, episode_steps
from stride_actor.envs import make_env

spec = json.load(open(sys.argv[1]))
probe = make_env("door-open", spec["frame_skip"], spec["seed"], 1)
steps = episode_steps(spec["episode_seconds"], probe.dt)
env = make_env("door-open", spec["frame_skip"], spec["seed"], steps)
worst_obs = worst_rew = 0.0
episodes = {e["episode"]: e for e in spec["episodes"]}
for k in range(max(episodes) + 1):
    obs = env.reset(seed=episode_seed(spec["seed"], k))
    rec = episodes.get(k)
    acts = rec["act"] if rec else None
    for t in range(steps):
        if rec is None:
            # An episode the test did not ask about still advances the task draw.
            break
        worst_obs = max(worst_obs, float(np.max(np.abs(obs - np.asarray(rec["obs"][t], dtype=np.float32)))))
        obs, reward, terminated, _ = env.step(np.asarray(acts[t], dtype=np.float32))
        worst_rew = max(worst_rew, abs(np.float32(reward) - np.float32(rec["reward"][t])))
        if terminated:
            break
    if rec is not None:
        worst_obs = max(worst_obs, float(np.max(np.abs(obs - np.asarray(rec["final_obs"], dtype=np.float32)))))
print(json.dumps({"max_obs_diff": worst_obs, "max_reward_diff": float(worst_rew)}))
sys.exit(0 if worst_obs == 0.0 and worst_rew == 0.0 else 1)
