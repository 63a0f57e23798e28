"""Reference values for `actor/src/pendulum.rs`, computed with gymnasium's Pendulum-v1.

Regenerate (CPython 3.11, gymnasium 1.4.0, numpy 2.4.6 were used for the pasted values):

    python3 -m venv /tmp/gymvenv
    /tmp/gymvenv/bin/pip install gymnasium==1.4.0
    /tmp/gymvenv/bin/python actor/tests/reference/pendulum_reference.py

It prints Rust constants to paste into the tests at the bottom of pendulum.rs:
- STEP_CASES: one step from a set state, `(dt, theta, theta_dot, u, next_theta,
  next_theta_dot, gym_reward)`; gym_reward is gymnasium's dense reward (pre-step state).
- ROLLOUT: 200 steps at dt = 0.01 from (theta, theta_dot) = (2.5, -0.3) with
  u_k = 2.5 * sin(0.05 k) (clipped by the env at +-2), final state and summed reward.
"""

import math

import gymnasium
import numpy as np


def make_env(dt):
    env = gymnasium.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    env.dt = dt
    return env


def step_from(env, theta, theta_dot, u):
    env.state = np.array([theta, theta_dot], dtype=np.float64)
    _obs, reward, terminated, truncated, _ = env.step(np.array([u], dtype=np.float64))
    assert not terminated and not truncated
    th, thdot = env.state
    return float(th), float(thdot), float(reward)


CASES = [
    # dt, theta, theta_dot, u
    (0.05, 0.0, 0.0, 0.0),
    (0.05, math.pi, 0.0, 1.0),
    (0.05, 0.3, -0.7, 5.0),  # torque clipped to +2
    (0.02, -2.0, 1.5, -3.0),  # torque clipped to -2
    (0.02, 1.2, 7.9, 2.0),  # speed clipped to +8
    (0.01, -1.2, -7.95, -2.0),  # speed clipped to -8
    (0.01, 7.0, 0.4, 0.5),  # unwrapped theta > 2 pi
    (0.005, -4.0, -0.2, -0.25),  # unwrapped theta < -pi
    (0.005, 0.05, 0.3, 0.0),  # inside the sparse window
    (0.02, 3.0 * math.pi, 2.0, 1.0),  # theta = 3 pi: norm maps it to -pi
]


def main():
    print(f"// gymnasium {gymnasium.__version__}, numpy {np.__version__}")
    print("const STEP_CASES: [[f64; 7]; %d] = [" % len(CASES))
    for dt, th, thdot, u in CASES:
        env = make_env(dt)
        nth, nthdot, rew = step_from(env, th, thdot, u)
        vals = [dt, th, thdot, u, nth, nthdot, rew]
        print("    [" + ", ".join(repr(float(v)) for v in vals) + "],")
    print("];")

    env = make_env(0.01)
    env.state = np.array([2.5, -0.3], dtype=np.float64)
    total = 0.0
    for k in range(200):
        u = 2.5 * math.sin(0.05 * k)
        _obs, reward, _, _, _ = env.step(np.array([u], dtype=np.float64))
        total += float(reward)
    th, thdot = env.state
    print("// theta, theta_dot, summed dense reward after 200 steps")
    print(f"const ROLLOUT: [f64; 3] = [{float(th)!r}, {float(thdot)!r}, {total!r}];")


if __name__ == "__main__":
    main()
