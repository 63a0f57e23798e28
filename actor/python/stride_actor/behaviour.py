"""Behaviour policies of Python actors: what chooses the action at each step.

- ``random``: uniform over the env's action box.
- ``scripted``: the task's own scripted expert with noise. Door-open uses
  Meta-World's ``SawyerDoorOpenV3Policy`` (it edits its input, so it gets a copy);
  the noise is Gaussian with std ``noise_std`` (in action units, clipped to the box)
  plus, with probability ``epsilon`` per step, a uniform random action instead.
  FrankaKitchen uses :class:`~stride_actor.kitchen_script.KitchenScript`.
- ``learned``: the learner's latest policy (``WatchPolicy``), stochastic for data,
  deterministic (``tanh(mean)``) for evaluation.

Layout
------
- :class:`Behaviour` — ``act(obs) → action``, ``version``.
- :func:`make_behaviour` — by kind.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .envs import ActorEnv

if TYPE_CHECKING:
    from ._native import LearnedPolicy


class Behaviour:
    """Chooses actions; ``version``/``step`` name the learned policy that did (else None)."""

    version: int | None = None
    step: int | None = None

    def begin_episode(self) -> None:
        """Called before each episode."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class RandomBehaviour(Behaviour):
    def __init__(self, env: ActorEnv, rng: np.random.Generator):
        self.env, self.rng = env, rng

    def act(self, obs):
        return self.rng.uniform(self.env.act_low, self.env.act_high).astype(np.float32)


class NoisyScripted(Behaviour):
    """A scripted expert with Gaussian noise and ε-random steps."""

    def __init__(self, env: ActorEnv, expert, rng: np.random.Generator, noise_std: float, epsilon: float):
        self.env, self.expert, self.rng = env, expert, rng
        self.noise_std, self.epsilon = float(noise_std), float(epsilon)

    def begin_episode(self):
        if hasattr(self.expert, "begin_episode"):
            self.expert.begin_episode()

    def act(self, obs):
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            return self.rng.uniform(self.env.act_low, self.env.act_high).astype(np.float32)
        a = np.asarray(self.expert.get_action(obs.copy()), dtype=np.float32)
        if self.noise_std > 0:
            a = a + self.rng.normal(0.0, self.noise_std, size=a.shape).astype(np.float32)
        return np.clip(a, self.env.act_low, self.env.act_high)


class LearnedBehaviour(Behaviour):
    """A learned policy (``stride_actor._native.LearnedPolicy``: the learner's newest
    version, or a file), acting through the Rust forward pass; one version per
    episode, so an episode line names one version."""

    def __init__(self, env: ActorEnv, policy: LearnedPolicy, rng: np.random.Generator, deterministic: bool):
        self.env, self.policy, self.rng, self.deterministic = env, policy, rng, deterministic

    def begin_episode(self):
        """False when the actor was stopped before the first version arrived."""
        if self.policy.latest_version is None and not self.policy.wait_first(60.0):
            return False
        self.policy.begin_episode()
        self.version, self.step = self.policy.version, self.policy.step
        return True

    def act(self, obs):
        eps = None if self.deterministic else self.rng.standard_normal(self.env.act_dim).astype(np.float32)
        return np.asarray(self.policy.act(obs, self.env.dt, self.deterministic, eps), dtype=np.float32)


def make_behaviour(kind: str, env: ActorEnv, rng, noise_std=0.0, epsilon=0.0, policy=None, deterministic=False):
    if kind == "random":
        return RandomBehaviour(env, rng)
    if kind == "scripted":
        if env.env_id == "door-open":
            from metaworld.policies import SawyerDoorOpenV3Policy

            return NoisyScripted(env, SawyerDoorOpenV3Policy(), rng, noise_std, epsilon)
        if env.env_id == "kitchen":
            from .kitchen_script import KitchenScript

            return NoisyScripted(env, KitchenScript(env), rng, noise_std, epsilon)
        raise ValueError(f"policy: no scripted behaviour for {env.env_id!r} (use random or learned)")
    if kind == "learned":
        if policy is None:
            raise ValueError("learner: a learned behaviour needs --learner")
        return LearnedBehaviour(env, policy, rng, deterministic)
    raise ValueError(f"policy: unknown kind {kind!r} (scripted, random, learned)")
