"""A scripted FrankaKitchen behaviour that completes one sub-task, the slide cabinet:
damped least-squares inverse kinematics on the ``end_effector`` site (MuJoCo's
``mj_jacSite``) through three waypoints — in front of the handle, just left of it,
then 20 cm along +x — holding the hand's initial orientation, turned into the env's
joint-velocity action (the env targets ``q + 2·a·δt``, so ``a = Δq / (2 δt)``). The
cabinet counts as done once it has slid 7 cm (gymnasium-robotics' 0.3 threshold on
its 0.37 m goal). The paper's kitchen data (D4RL) cannot be downloaded here; this is
the behaviour stride records instead, with noise from
:class:`~stride_actor.behaviour.NoisyScripted`.

Layout
------
- :class:`SlideCabinetScript` — ``begin_episode``, ``get_action(obs)``.
"""

from __future__ import annotations

import mujoco
import numpy as np

# Waypoints relative to the handle site (metres, world frame): approach from the
# robot's side, line up left of the handle, push along +x (the slide's axis).
WAYPOINTS = np.array([[-0.10, -0.10, 0.0], [-0.06, 0.0, 0.0], [0.20, 0.0, 0.0]])
REACHED = 0.02
DAMPING = 1e-2
MAX_JOINT_STEP = 0.15


class SlideCabinetScript:
    """IK waypoints to slide the cabinet open."""

    def __init__(self, actor_env):
        robot = actor_env.env.unwrapped.robot_env
        self.robot = robot
        self.model, self.data = robot.model, robot.data
        self.ee = self.model.site("end_effector").id
        self.arm = [int(self.model.joint(f"robot:panda0_joint{i}").dofadr[0]) for i in range(1, 8)]
        self.scratch = mujoco.MjData(self.model)
        self.phase = 0
        self.handle = None
        self.hold = None

    def _fk(self, q):
        self.scratch.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.scratch)
        mujoco.mj_comPos(self.model, self.scratch)
        return self.scratch.site_xpos[self.ee].copy(), self.scratch.site_xmat[self.ee].copy()

    def begin_episode(self):
        self.phase = 0
        self.handle = self.data.site("slide_site").xpos.copy()
        _, self.hold = self._fk(self.data.qpos)

    def get_action(self, obs):
        if self.handle is None:
            self.begin_episode()
        pos, xmat = self._fk(self.data.qpos)
        target = self.handle + WAYPOINTS[self.phase]
        if np.linalg.norm(target - pos) < REACHED and self.phase + 1 < len(WAYPOINTS):
            self.phase += 1
            target = self.handle + WAYPOINTS[self.phase]
        jp = np.zeros((3, self.model.nv))
        jr = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.scratch, jp, jr, self.ee)
        q_now, q_hold, q_neg, q_err, rot = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(3)
        mujoco.mju_mat2Quat(q_now, xmat)
        mujoco.mju_mat2Quat(q_hold, self.hold)
        mujoco.mju_negQuat(q_neg, q_now)
        mujoco.mju_mulQuat(q_err, q_hold, q_neg)
        mujoco.mju_quat2Vel(rot, q_err, 1.0)
        err = np.concatenate([target - pos, rot])
        jac = np.vstack([jp[:, self.arm], jr[:, self.arm]])
        dq = jac.T @ np.linalg.solve(jac @ jac.T + DAMPING * np.eye(6), err)
        dq = np.clip(dq, -MAX_JOINT_STEP, MAX_JOINT_STEP)
        action = np.zeros(9, dtype=np.float32)
        action[:7] = dq / (2.0 * self.robot.dt)
        action[7:] = 1.0
        return np.clip(action, -1.0, 1.0)
