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

Every episode record (``stride_proto::episode_record``) says how to build the env
again: :meth:`ActorEnv.provenance` (the name, the versions of the packages that define
its dynamics, frame skip, the simulator's timestep) and :meth:`ActorEnv.task` (the
episode's task variant, e.g. door-open's MT1 task index and door position), which
:meth:`ActorEnv.reset` takes back for a re-simulation.

Layout
------
- :class:`ActorEnv` — reset / step with flat float32 observations, ``dt``, ``env_id``;
  ``provenance`` and ``task`` for the episode records.
- :func:`make_env` — by name.
- :func:`package_versions` — the installed versions of the packages an env depends on.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
from typing import Any

import numpy as np

# The packages whose versions define an env's dynamics (those installed are recorded).
DYNAMICS_PACKAGES = ("gymnasium", "mujoco", "metaworld", "gymnasium-robotics", "numpy")


def package_versions(names=DYNAMICS_PACKAGES) -> dict[str, str]:
    """``{package: version}`` of those of `names` that are installed."""
    found = {}
    for name in names:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            found[name] = importlib.metadata.version(name)
    return found


class EnvError(ValueError):
    """The env cannot run as a stride actor (named field)."""


def _mujoco_model(env):
    for obj in (env, getattr(env, "robot_env", None)):
        if obj is not None and hasattr(obj, "model") and hasattr(obj.model, "opt") and hasattr(obj, "frame_skip"):
            return obj
    return None


class ActorEnv:
    """One environment at one control frequency."""

    def __init__(self, env_id: str, gym_env, frame_skip: int, name: str | None = None, kwargs: dict | None = None):
        self.env_id = env_id
        # The env as its simulator names it (with its version), and what it was made with.
        self.name = name or env_id
        self.kwargs = dict(kwargs or {})
        self.env = gym_env
        self.frame_skip = int(frame_skip)
        if self.frame_skip < 1:
            raise EnvError("frame_skip: must be ≥ 1")
        self.repeat = 1
        sim = _mujoco_model(gym_env.unwrapped)
        if sim is not None:
            sim.frame_skip = self.frame_skip
            self.sim_timestep: float | None = float(sim.model.opt.timestep)
            self.dt = self.sim_timestep * self.frame_skip
            self._sim = sim
        else:
            base = getattr(gym_env.unwrapped, "dt", None)
            if base is None:
                raise EnvError(f"dt: {env_id} exposes no MuJoCo model and no `dt`; it cannot be tagged")
            self.repeat = self.frame_skip
            self.sim_timestep = float(base)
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

    def reset(self, seed: int, task: dict | None = None) -> np.ndarray:
        """Starts an episode from `seed`; `task` (a :meth:`task` of an earlier
        episode) puts back that episode's task variant."""
        if task is not None:
            restore = getattr(self.env, "restore_task", None)
            if restore is None:
                raise EnvError(f"episode.task: {self.env_id} has no task variants to restore")
            restore(task)
        obs, _info = self.env.reset(seed=seed)
        return self.flatten(obs)

    def task(self) -> dict | None:
        """The current episode's task variant (after :meth:`reset`), if the env has them."""
        record = getattr(self.env, "task_record", None)
        return record() if record is not None else None

    def provenance(self, max_episode_steps: int) -> dict[str, Any]:
        """``source.env`` of an episode record: enough to build this env again."""
        return {
            "env_id": self.env_id,
            "simulator": "gymnasium",
            "name": self.name,
            "packages": package_versions(),
            "kwargs": self.kwargs or None,
            "dt": self.dt,
            "frame_skip": self.frame_skip,
            "sim_timestep": self.sim_timestep,
            "max_episode_steps": int(max_episode_steps),
            "action_low": [float(v) for v in self.act_low],
            "action_high": [float(v) for v in self.act_high],
        }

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
        self._mt1_seed = fixed_task if fixed_task is not None else seed
        self._mt1 = metaworld.MT1(self.NAME, seed=self._mt1_seed)
        self._env = self._mt1.train_classes[self.NAME]()
        self._env.set_task(self._mt1.train_tasks[0])
        self._env.max_path_length = max_steps
        self._rng = np.random.default_rng(seed)
        self.action_space = self._env.action_space
        self.observation_space = self._env.observation_space
        self.task_index = 0
        self._restored: int | None = None

    @property
    def unwrapped(self):
        return self._env

    def task_record(self) -> dict:
        """The episode's task: MT1's seed and task index (which rebuild it), and the
        door's and goal's positions it placed (for people)."""

        def position(name: str) -> list[float] | None:
            value = getattr(self._env, name, None)
            return None if value is None else [float(v) for v in np.asarray(value).reshape(-1)]

        return {
            "mt1_seed": int(self._mt1_seed),
            "task_index": int(self.task_index),
            "fixed_task": self._fixed,
            "obj_init_pos": position("obj_init_pos"),
            "target_pos": position("_target_pos"),
        }

    def restore_task(self, task: dict) -> None:
        """The next reset uses `task`'s variant (a :meth:`task_record`)."""
        if int(task.get("mt1_seed", -1)) != int(self._mt1_seed):
            raise EnvError(
                f"episode.task.mt1_seed: {task.get('mt1_seed')} recorded, "
                f"this env's MT1 was built with {self._mt1_seed}"
            )
        index = int(task["task_index"])
        if not 0 <= index < len(self._mt1.train_tasks):
            raise EnvError(f"episode.task.task_index: {index} is not one of MT1's {len(self._mt1.train_tasks)} tasks")
        self._restored = index

    def reset(self, seed: int | None = None):
        if self._restored is not None:
            self.task_index, self._restored = self._restored, None
        elif not self._fixed:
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
        return ActorEnv("door-open", DoorOpenEnv(seed, episode_steps, fixed_task), frame_skip, DoorOpenEnv.NAME)
    if fixed_task is not None:
        raise EnvError(f"python.fixed_task: only door-open has task variants, not {name!r}")
    import gymnasium as gym

    if name in ("kitchen", "FrankaKitchen-v1"):
        import gymnasium_robotics
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_INDICES

        gym.register_envs(gymnasium_robotics)
        kwargs.setdefault("tasks_to_complete", ["microwave", "kettle", "light switch", "slide cabinet"])
        tasks = kwargs["tasks_to_complete"]
        if not isinstance(tasks, list) or not tasks:
            raise EnvError("python.env_kwargs.tasks_to_complete: a non-empty list of FrankaKitchen sub-tasks")
        for task in tasks:
            if task not in OBS_ELEMENT_INDICES:
                raise EnvError(
                    f"python.env_kwargs.tasks_to_complete: {task!r} is not a FrankaKitchen sub-task "
                    f"(one of {sorted(OBS_ELEMENT_INDICES)})"
                )
        env = gym.make("FrankaKitchen-v1", max_episode_steps=episode_steps, **kwargs)
        return ActorEnv("kitchen", env, frame_skip, "FrankaKitchen-v1", kwargs)
    # Gymnasium's TimeLimit counts env steps, which are control steps for MuJoCo
    # envs and physics steps for action-repeated ones: room for the longer count;
    # the episode loop ends episodes at `episode_steps` control steps itself.
    env = gym.make(name, max_episode_steps=episode_steps * frame_skip, **kwargs)
    return ActorEnv(name, env, frame_skip, name, kwargs)
