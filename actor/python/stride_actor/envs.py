"""Environments for Python actors: any Gymnasium env at a frame skip, with δt read
from the simulator.

- MuJoCo envs (Gymnasium's ``MujocoEnv``, Meta-World, FrankaKitchen) step the physics
  ``frame_skip`` times per control step; δt is ``model.opt.timestep × frame_skip`` read
  from the loaded model, never a constant.
- Other envs (e.g. ``Pendulum-v1``) get the action repeated ``frame_skip`` times with
  the rewards summed; δt is the env's own ``dt`` × ``frame_skip``. An env that exposes
  neither is refused (say its δt with ``dt_attr``).

Two of the paper's tasks have adapters, because their constructors do not take a
frame skip:

- ``door-open``: Meta-World's ``door-open-v3`` built through ``metaworld.MT1`` (each
  episode draws one of its 50 door positions from the actor's seed; Meta-World ignores
  ``reset(seed=…)``, so the adapter seeds ``env.seed`` and picks the task itself);
  ``max_path_length`` is raised to the episode length so Meta-World does not cut it.
- ``kitchen``: ``FrankaKitchen-v1`` (``gymnasium-robotics``); the frame skip is set on
  the inner robot env (its constructor checks ``render_fps`` against 40); the
  observation is the 59-float ``observation`` entry of its Dict observation.

Layout
------
- :class:`ActorEnv` — reset / step with flat float32 observations, ``dt``, ``env_id``.
- :func:`make_env` — by name.
"""

from __future__ import annotations

import numpy as np


class EnvError(ValueError):
    """The env cannot run as a stride actor (named field)."""


def _mujoco_model(env):
    for obj in (env, getattr(env, "robot_env", None)):
        if obj is not None and hasattr(obj, "model") and hasattr(obj.model, "opt") and hasattr(obj, "frame_skip"):
            return obj
    return None


class ActorEnv:
    """One environment at one control frequency."""

    def __init__(self, env_id: str, gym_env, frame_skip: int):
        self.env_id = env_id
        self.env = gym_env
        self.frame_skip = int(frame_skip)
        if self.frame_skip < 1:
            raise EnvError("frame_skip: must be ≥ 1")
        self.repeat = 1
        sim = _mujoco_model(gym_env.unwrapped)
        if sim is not None:
            sim.frame_skip = self.frame_skip
            self.dt = float(sim.model.opt.timestep) * self.frame_skip
            self._sim = sim
        else:
            base = getattr(gym_env.unwrapped, "dt", None)
            if base is None:
                raise EnvError(f"dt: {env_id} exposes no MuJoCo model and no `dt`; it cannot be tagged")
            self.repeat = self.frame_skip
            self.dt = float(base) * self.frame_skip
            self._sim = None
        space = gym_env.action_space
        self.act_low = np.asarray(space.low, dtype=np.float32).reshape(-1)
        self.act_high = np.asarray(space.high, dtype=np.float32).reshape(-1)
        self.act_dim = int(self.act_low.shape[0])
        obs_space = gym_env.observation_space
        if hasattr(obs_space, "spaces") and "observation" in obs_space.spaces:
            obs_space = obs_space.spaces["observation"]
        self.obs_dim = int(np.prod(obs_space.shape))

    def flatten(self, obs) -> np.ndarray:
        if isinstance(obs, dict):
            obs = obs["observation"]
        return np.asarray(obs, dtype=np.float32).reshape(-1)

    def reset(self, seed: int) -> np.ndarray:
        obs, _info = self.env.reset(seed=seed)
        return self.flatten(obs)

    def step(self, action: np.ndarray):
        """(obs, reward, terminated, info) after one control step of δt."""
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(self.act_dim), self.act_low, self.act_high)
        total = 0.0
        terminated = False
        for _ in range(self.repeat):
            obs, reward, terminated, _truncated, info = self.env.step(a)
            total += float(reward)
            if terminated:
                break
        return self.flatten(obs), total, bool(terminated), info

    def success(self, info: dict) -> float | None:
        """The step's success signal, where the task has one."""
        if "success" in info:
            return float(info["success"])
        if "episode_task_completions" in info:
            return float(len(info["episode_task_completions"]) > 0)
        return None


class DoorOpenEnv:
    """``door-open-v3`` through ``metaworld.MT1``: one of its 50 tasks per episode, or
    with ``fixed_task`` one task for every episode (MT1 built with that seed, its first
    task: the same door position for every actor and evaluator given the same value)."""

    NAME = "door-open-v3"

    def __init__(self, seed: int, max_steps: int, fixed_task: int | None = None):
        import metaworld

        self._fixed = fixed_task is not None
        self._mt1 = metaworld.MT1(self.NAME, seed=fixed_task if self._fixed else seed)
        self._env = self._mt1.train_classes[self.NAME]()
        self._env.set_task(self._mt1.train_tasks[0])
        self._env.max_path_length = max_steps
        self._rng = np.random.default_rng(seed)
        self.action_space = self._env.action_space
        self.observation_space = self._env.observation_space
        self.task_index = 0

    @property
    def unwrapped(self):
        return self._env

    def reset(self, seed: int | None = None):
        if not self._fixed:
            self.task_index = int(self._rng.integers(len(self._mt1.train_tasks)))
        self._env.set_task(self._mt1.train_tasks[self.task_index])
        if seed is not None:
            self._env.seed(seed)
        return self._env.reset()

    def step(self, action):
        return self._env.step(action)


def make_env(
    name: str,
    frame_skip: int,
    seed: int,
    episode_steps: int,
    kwargs: dict | None = None,
    fixed_task: int | None = None,
) -> ActorEnv:
    """``door-open``, ``kitchen`` or any registered Gymnasium id (``kwargs`` go to
    ``gymnasium.make``); ``fixed_task`` freezes door-open's task variant."""
    kwargs = dict(kwargs or {})
    # Checked before any env is built: Gymnasium would refuse a frame skip of 0
    # with an error about `max_episode_steps` instead.
    if int(frame_skip) < 1:
        raise EnvError(f"frame_skip: must be ≥ 1, got {frame_skip}")
    if name in ("door-open", "door-open-v3"):
        return ActorEnv("door-open", DoorOpenEnv(seed, episode_steps, fixed_task), frame_skip)
    if fixed_task is not None:
        raise EnvError(f"python.fixed_task: only door-open has task variants, not {name!r}")
    import gymnasium as gym

    if name in ("kitchen", "FrankaKitchen-v1"):
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        kwargs.setdefault("tasks_to_complete", ["microwave", "kettle", "light switch", "slide cabinet"])
        env = gym.make("FrankaKitchen-v1", max_episode_steps=episode_steps, **kwargs)
        return ActorEnv("kitchen", env, frame_skip)
    # Gymnasium's TimeLimit counts env steps, which are control steps for MuJoCo
    # envs and physics steps for action-repeated ones: room for the longer count;
    # the episode loop ends episodes at `episode_steps` control steps itself.
    env = gym.make(name, max_episode_steps=episode_steps * frame_skip, **kwargs)
    return ActorEnv(name, env, frame_skip)
