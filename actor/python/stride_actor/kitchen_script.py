"""A scripted FrankaKitchen behaviour: the paper's four sub-tasks in the paper's order
(microwave → kettle → light switch → slide cabinet, D4RL's ``kitchen-complete``), or
any ordered subset of them.

Each sub-task is a short list of waypoints for the ``end_effector`` site — a position
(from the sub-task's object, read from the simulator when the sub-task starts), a hand
orientation and a gripper command — followed by damped least-squares inverse
kinematics (MuJoCo's ``mj_jacSite``) with a null-space pull towards the middle of the
joint ranges, turned into the env's joint-velocity action (the env targets
``q + 2·a·δt``, so ``a = Δq / (2 δt)``):

- **microwave**: grasp the door's handle from the front (the hand's rest orientation
  spreads the fingers across the vertical bar), then carry it round the door's hinge
  towards −0.8 rad, pulling slightly outwards so the fingers keep the bar, with the
  hand turning with the door (done at −0.45: gymnasium-robotics' 0.3 threshold on its
  −0.75 goal), release and back off;
- **kettle**: over the handle with the hand turned down and its fingers across the
  bar, down, grasp, lift 6 cm, carry it to 20 cm short of the goal burner (done
  within 0.3 of the goal; further on the arm is at full stretch), set down, release,
  lift;
- **light switch**: to the lever's right, then push it 14 cm to the left (the switch
  turns about its own hinge; done at −0.39 rad);
- **slide cabinet**: in front of the handle, just left of it, then 20 cm along +x
  (done once it has slid 7 cm).

Between sub-tasks the arm first returns to its rest posture in joint space: from
where the last sub-task left it, Cartesian moves can fold it into the counter or its
own mount. Speeds, waits and each waypoint's time limit are in seconds, so the motion
is the same at every frame skip. A waypoint not reached in its time is given up (the
data of a noisy script holds failures, as demonstrations do); a sub-task moves on when
its last waypoint is done. The paper's kitchen data (D4RL) cannot be downloaded here;
this is the behaviour stride records instead, with noise from
:class:`~stride_actor.behaviour.NoisyScripted`.

Layout
------
- :class:`Waypoint` — one target of the hand.
- :data:`SUB_TASKS` — the waypoint plan of each sub-task, by gymnasium-robotics' name.
- :class:`KitchenScript` — ``begin_episode``, ``get_action(obs)`` over a list of
  sub-tasks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

# How near a waypoint counts as reached (metres): contact points, and via points.
REACHED = 0.03
PASSED = 0.06
# ...and how near its orientation (radians): a grasp needs the fingers across the bar.
TURNED = 0.2
# ...and a joint-space move (radians, every joint).
JOINTS_REACHED = 0.1
DAMPING = 1e-2
# Speeds, per second so that the motion is the same at every frame skip (0.15 rad
# and 5 cm per step at the kitchen's default 0.08 s).
MAX_JOINT_SPEED = 1.875
# The Cartesian error fed to the IK per step is capped at this speed × δt: it keeps
# long moves straight.
MAX_CARTESIAN_SPEED = 0.625
ROTATION_GAIN = 0.5
POSTURE_GAIN = 0.05
OPEN, CLOSE = 1.0, -1.0


def _rotation(axis: tuple[float, float, float], degrees: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, dtype=float), np.radians(degrees))
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, quat)
    return out.reshape(3, 3)


def _offset(point: np.ndarray, dx: float, dy: float, dz: float) -> np.ndarray:
    return point + np.array([dx, dy, dz])


def _about_z(point: np.ndarray, pivot: np.ndarray, radians: float) -> np.ndarray:
    c, s = np.cos(radians), np.sin(radians)
    dx, dy = point[0] - pivot[0], point[1] - pivot[1]
    return np.array([pivot[0] + c * dx - s * dy, pivot[1] + s * dx + c * dy, point[2]])


@dataclass(frozen=True)
class Waypoint:
    """Where the hand goes (world frame), how it is turned (a world-frame rotation
    applied to its rest orientation), what the gripper does, how long it waits there
    once reached and how long it may take at most (seconds, so that the script is
    the same motion at every frame skip)."""

    position: np.ndarray
    turn: np.ndarray
    grip: float
    dwell: float = 0.0
    budget: float = 2.4
    tolerance: float = REACHED
    # A move in joint space instead (to the arm's rest posture between sub-tasks).
    joints: np.ndarray | None = None


PlanFn = Callable[[mujoco.MjModel, mujoco.MjData], list[Waypoint]]

_REST = np.eye(3)
_DOWN = _rotation((0, 0, 1), 90) @ _rotation((1, 0, 0), -90)


def _microwave(model: mujoco.MjModel, data: mujoco.MjData) -> list[Waypoint]:
    handle = data.site("microhandle_site").xpos.copy()
    hinge = data.joint("microwave").xanchor.copy()
    plan = [
        Waypoint(_offset(handle, 0.0, -0.12, 0.0), _REST, OPEN, tolerance=PASSED),
        Waypoint(_offset(handle, 0.0, -0.01, 0.0), _REST, OPEN, tolerance=0.045),
        Waypoint(_offset(handle, 0.0, -0.01, 0.0), _REST, CLOSE, dwell=0.32, tolerance=0.045),
    ]
    # Round the hinge, pulling slightly outwards so the closed fingers keep the bar
    # (on the handle's own radius they slip off it near −0.5 rad).
    for angle, reach in ((-0.2, 1.02), (-0.4, 1.05), (-0.6, 1.08), (-0.8, 1.10)):
        turn = _rotation((0, 0, 1), np.degrees(angle))
        point = _about_z(hinge + reach * (handle - hinge), hinge, angle)
        plan.append(Waypoint(point, turn, CLOSE, budget=0.64, tolerance=0.04))
    last = plan[-1]
    plan.append(Waypoint(last.position, last.turn, OPEN, dwell=0.32, budget=0.4))
    plan.append(Waypoint(_offset(last.position, 0.0, -0.08, 0.0), _REST, OPEN, budget=0.64, tolerance=PASSED))
    plan.append(Waypoint(_offset(last.position, 0.10, -0.08, 0.15), _REST, OPEN, budget=1.2, tolerance=PASSED))
    return plan


def _kettle(model: mujoco.MjModel, data: mujoco.MjData) -> list[Waypoint]:
    bar = data.site("kettle_site").xpos.copy()
    body = data.body("kettle").xpos.copy()
    # 20 cm short of the goal burner (gymnasium-robotics' kettle goal is the body's
    # position; done within 0.3 of its position and orientation): nearer the wall the
    # arm is at full stretch, and once the kettle has turned in the hand the open
    # fingers stay wedged on the bar, which the arm cannot lift off at that reach.
    goal = np.array([-0.23, 0.55, 1.62]) + (bar - body)
    return [
        Waypoint(_offset(bar, 0.0, 0.0, 0.22), _DOWN, OPEN, tolerance=PASSED),
        Waypoint(_offset(bar, 0.0, 0.0, 0.12), _DOWN, OPEN, tolerance=PASSED),
        Waypoint(_offset(bar, 0.0, 0.0, -0.01), _DOWN, OPEN),
        Waypoint(_offset(bar, 0.0, 0.0, -0.01), _DOWN, CLOSE, dwell=0.4),
        Waypoint(_offset(bar, 0.0, 0.0, 0.06), _DOWN, CLOSE, tolerance=0.04),
        Waypoint(_offset(goal, 0.0, 0.0, 0.06), _DOWN, CLOSE, budget=1.6, tolerance=PASSED),
        Waypoint(_offset(goal, 0.0, 0.0, 0.01), _DOWN, CLOSE, budget=0.8, tolerance=0.04),
        Waypoint(_offset(goal, 0.0, 0.0, 0.01), _DOWN, OPEN, dwell=0.32, budget=0.8, tolerance=0.04),
        Waypoint(_offset(goal, 0.0, 0.0, 0.10), _DOWN, OPEN, budget=1.2, tolerance=0.04),
    ]


def _light_switch(model: mujoco.MjModel, data: mujoco.MjData) -> list[Waypoint]:
    lever = data.site("light_site").xpos.copy()
    return [
        Waypoint(_offset(lever, 0.07, -0.12, 0.0), _REST, OPEN, budget=1.6, tolerance=PASSED),
        Waypoint(_offset(lever, 0.07, 0.05, 0.0), _REST, OPEN),
        Waypoint(_offset(lever, -0.14, 0.05, 0.0), _REST, OPEN, budget=1.6),
        Waypoint(_offset(lever, -0.14, -0.12, 0.0), _REST, OPEN, budget=0.8, tolerance=PASSED),
    ]


def _slide_cabinet(model: mujoco.MjModel, data: mujoco.MjData) -> list[Waypoint]:
    handle = data.site("slide_site").xpos.copy()
    return [
        Waypoint(_offset(handle, -0.10, -0.10, 0.0), _REST, OPEN, budget=1.2, tolerance=PASSED),
        Waypoint(_offset(handle, -0.06, 0.0, 0.0), _REST, OPEN),
        Waypoint(_offset(handle, 0.20, 0.0, 0.0), _REST, OPEN),
    ]


SUB_TASKS: dict[str, PlanFn] = {
    "microwave": _microwave,
    "kettle": _kettle,
    "light switch": _light_switch,
    "slide cabinet": _slide_cabinet,
}


class KitchenScript:
    """IK waypoints through ``tasks`` in order (default: the env's own
    ``tasks_to_complete``)."""

    def __init__(self, actor_env, tasks: list[str] | None = None):
        inner = actor_env.env.unwrapped
        robot = inner.robot_env
        self.robot = robot
        self.model, self.data = robot.model, robot.data
        # The env keeps its own list as a set (and empties it as sub-tasks finish), so
        # the order comes from the constructor's arguments.
        if tasks is None:
            tasks = list((getattr(actor_env, "kwargs", None) or {}).get("tasks_to_complete", SUB_TASKS))
        self.tasks = list(tasks)
        for task in self.tasks:
            if task not in SUB_TASKS:
                raise ValueError(
                    f"python.env_kwargs.tasks_to_complete: no scripted behaviour for {task!r} "
                    f"(scripted sub-tasks: {', '.join(SUB_TASKS)})"
                )
        self.ee = self.model.site("end_effector").id
        self.arm = [int(self.model.joint(f"robot:panda0_joint{i}").dofadr[0]) for i in range(1, 8)]
        self.arm_qpos = [int(self.model.joint(f"robot:panda0_joint{i}").qposadr[0]) for i in range(1, 8)]
        low, high = self.model.jnt_range[[self.model.joint(f"robot:panda0_joint{i}").id for i in range(1, 8)]].T
        self.mid, self.span = (low + high) / 2.0, high - low
        self.scratch = mujoco.MjData(self.model)
        self.rest: np.ndarray | None = None
        self.rest_joints: np.ndarray | None = None
        self.task_index = 0
        self.plan: list[Waypoint] = []
        self.waypoint = 0
        self.steps_on_waypoint = 0
        self.dwelt = 0

    @property
    def sub_task(self) -> str | None:
        """The sub-task being scripted, ``None`` once all are through."""
        return self.tasks[self.task_index] if self.task_index < len(self.tasks) else None

    def _fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.scratch.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.scratch)
        mujoco.mj_comPos(self.model, self.scratch)
        return self.scratch.site_xpos[self.ee].copy(), self.scratch.site_xmat[self.ee].reshape(3, 3).copy()

    def begin_episode(self) -> None:
        _, self.rest = self._fk(self.data.qpos)
        self.rest_joints = self.data.qpos[self.arm_qpos].copy()
        self.task_index = 0
        self._start_sub_task()

    def _start_sub_task(self) -> None:
        self.waypoint, self.steps_on_waypoint, self.dwelt = 0, 0, 0
        task = self.sub_task
        self.plan = SUB_TASKS[task](self.model, self.data) if task is not None else []
        if self.plan and self.task_index > 0:
            # Every sub-task's waypoints start from the rest posture: from wherever
            # the last one left the arm, Cartesian moves can fold it into the
            # counter or its own mount.
            assert self.rest_joints is not None
            self.plan.insert(0, Waypoint(np.zeros(3), _REST, OPEN, budget=1.6, joints=self.rest_joints))

    def _rotation_error(self, xmat: np.ndarray, target: Waypoint) -> np.ndarray:
        """The rotation (axis × angle, world frame) from the hand to the waypoint's."""
        assert self.rest is not None
        q_now, q_want, q_neg, q_err, rot = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(3)
        mujoco.mju_mat2Quat(q_now, xmat.reshape(9))
        mujoco.mju_mat2Quat(q_want, (target.turn @ self.rest).reshape(9))
        mujoco.mju_negQuat(q_neg, q_now)
        mujoco.mju_mulQuat(q_err, q_want, q_neg)
        mujoco.mju_quat2Vel(rot, q_err, 1.0)
        return rot

    def _advance(self, pos: np.ndarray, xmat: np.ndarray) -> None:
        """Moves past the current waypoint once it is reached (position and
        orientation) and dwelt on, or out of steps; past the sub-task after its last
        waypoint."""
        if not self.plan:
            return
        target = self.plan[self.waypoint]
        self.steps_on_waypoint += 1
        dt = self.robot.dt
        if target.joints is not None:
            reached = bool(np.max(np.abs(target.joints - self.data.qpos[self.arm_qpos])) < JOINTS_REACHED)
        else:
            reached = bool(
                np.linalg.norm(target.position - pos) < target.tolerance
                and np.linalg.norm(self._rotation_error(xmat, target)) < TURNED
            )
        if reached:
            self.dwelt += 1
        if not ((reached and self.dwelt * dt > target.dwell) or self.steps_on_waypoint * dt > target.budget):
            return
        self.waypoint, self.steps_on_waypoint, self.dwelt = self.waypoint + 1, 0, 0
        if self.waypoint == len(self.plan):
            self.task_index += 1
            self._start_sub_task()

    def get_action(self, obs) -> np.ndarray:
        if self.rest is None:
            self.begin_episode()
        assert self.rest is not None
        pos, xmat = self._fk(self.data.qpos)
        self._advance(pos, xmat)
        action = np.zeros(9, dtype=np.float32)
        if not self.plan:
            action[7:] = OPEN
            return action
        target = self.plan[self.waypoint]
        action[7:] = target.grip
        q_arm = self.data.qpos[self.arm_qpos]
        if target.joints is not None:
            step = MAX_JOINT_SPEED * self.robot.dt
            dq = np.clip(target.joints - q_arm, -step, step)
            action[:7] = dq / (2.0 * self.robot.dt)
            return np.clip(action, -1.0, 1.0)
        jp = np.zeros((3, self.model.nv))
        jr = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.scratch, jp, jr, self.ee)
        rot = self._rotation_error(xmat, target)
        reach = MAX_CARTESIAN_SPEED * self.robot.dt
        err = np.concatenate([np.clip(target.position - pos, -reach, reach), ROTATION_GAIN * rot])
        jac = np.vstack([jp[:, self.arm], jr[:, self.arm]])
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + DAMPING * np.eye(6))
        posture = POSTURE_GAIN * (self.mid - q_arm) / self.span
        dq = pinv @ err + (np.eye(7) - pinv @ jac) @ posture
        step = MAX_JOINT_SPEED * self.robot.dt
        dq = np.clip(dq, -step, step)
        action[:7] = dq / (2.0 * self.robot.dt)
        return np.clip(action, -1.0, 1.0)
