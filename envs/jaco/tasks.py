"""The goal-based Jaco tasks: reach, pick, place and their composite, pick and place.

Every task starts the arm at :data:`envs.jaco.base.HOME_QPOS` (grip site at
``(0.45, 0, 0.15)``, hand pointing down, at rest) and runs ``episode_length`` (50) steps of
0.04 s. Task vectors (``reset(key, task)``) are the free parameters of the reset; the
default distribution is uniform in their box. Thresholds: Reach 0.08 m and Pick 0.01 m
(the goal-based Jaco tasks this port follows); Place and PickAndPlace, for which they give
none, 0.05 m (the Fetch tasks' threshold).
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp
import mujoco
import numpy as np

from envs.jaco.base import (
    BALL_RADIUS,
    FINGER_JOINTS,
    TARGET_HALF,
    JacoEnv,
    JacoTask,
)

__all__ = ["JacoPick", "JacoPickAndPlace", "JacoPlace", "JacoReach", "settle_grasp"]

_TABLE_Z = BALL_RADIUS  # a ball resting on the table
_ON_TARGET = 2 * TARGET_HALF[2] + BALL_RADIUS  # a ball resting on the target box
_PARKED = (0.0, -0.8, -0.5)  # the target box out of the scene (tasks without one)
GRASPED_AT = (0.452, 0.003, 0.135)
"""Where the ball is put between the open fingers before :func:`settle_grasp` closes them."""


class JacoReach(JacoEnv):
    """Move the grip site to a target box placed at random (threshold 0.08 m).

    Task vector ``(goal_x, goal_y, goal_z)`` in ``[0.25, 0.65] x [-0.3, 0.3] x [0.05,
    0.4]``; the achieved goal is the grip site; the box (visual only) marks the goal.
    """

    task: ClassVar[JacoTask] = JacoTask(False, False, False, 0.08)

    def _task_box(self):
        return (0.25, -0.3, 0.05), (0.65, 0.3, 0.4), ("goal_x", "goal_y", "goal_z")

    def _start(self, task):
        return jnp.asarray(self._home), task, task


class JacoPick(JacoEnv):
    """Lift a ball from the table to a goal above it (threshold 0.01 m).

    Task vector ``(object_x, object_y, goal_z)``: the ball at rest on the table at
    ``(object_x, object_y)`` in ``[0.3, 0.6] x [-0.2, 0.2]``, the goal right above it at
    ``goal_z`` in ``[0.045, 0.25]``: from two thresholds above the resting ball (no goal is
    met at the start) up, as FetchPickAndPlace's goals rise from the table. The low goals
    make a small lift a success, which HER's relabelling builds on (Andrychowicz et al.,
    2017; goals 7.5 cm and more above the ball were never reached: docs/results.md). The
    achieved goal is the ball's centre.
    """

    task: ClassVar[JacoTask] = JacoTask(True, False, False, 0.01)

    def _task_box(self):
        low_z = _TABLE_Z + 2 * self.task.distance_threshold
        return (0.3, -0.2, low_z), (0.6, 0.2, 0.25), ("object_x", "object_y", "goal_z")

    def _start(self, task):
        qpos = _with_ball(self, jnp.asarray(self._home), task[0], task[1], _TABLE_Z)
        goal = jnp.stack([task[0], task[1], task[2]])
        return qpos, goal, goal


class JacoPlace(JacoEnv):
    """Put a ball, held in the hand at the start, on a target box (threshold 0.05 m).

    The episode starts from :func:`settle_grasp`'s state (the fingers closed on the ball
    under :data:`~envs.jaco.base.FINGER_TORQUE`; the ball stays only while the policy keeps
    closing them). Task vector ``(goal_x, goal_y)``: the box's centre in ``[0.3, 0.6] x
    [-0.3, 0.3]``; the goal is the centre of a ball resting on its top.
    """

    task: ClassVar[JacoTask] = JacoTask(True, True, True, 0.05)

    def _task_box(self):
        return (0.3, -0.3), (0.6, 0.3), ("goal_x", "goal_y")

    def _home_qpos(self):
        return settle_grasp(self.mj_model, super()._home_qpos())

    def _start(self, task):
        box = jnp.stack([task[0], task[1], jnp.asarray(TARGET_HALF[2])])
        goal = jnp.stack([task[0], task[1], jnp.asarray(_ON_TARGET)])
        return jnp.asarray(self._home), box, goal


class JacoPickAndPlace(JacoEnv):
    """Pick a ball from the table and put it on a target box (threshold 0.05 m): the
    composite of :class:`JacoPick` and :class:`JacoPlace`.

    Task vector ``(object_x, object_y, goal_x, goal_y)``: the ball at rest in ``[0.3, 0.6]
    x [-0.25, -0.05]``, the box's centre in ``[0.3, 0.6] x [0.1, 0.3]`` (disjoint ranges:
    the ball never starts on or under the box); the goal is a ball resting on its top.
    """

    task: ClassVar[JacoTask] = JacoTask(True, True, False, 0.05)

    def _task_box(self):
        names = ("object_x", "object_y", "goal_x", "goal_y")
        return (0.3, -0.25, 0.3, 0.1), (0.6, -0.05, 0.6, 0.3), names

    def _start(self, task):
        qpos = _with_ball(self, jnp.asarray(self._home), task[0], task[1], _TABLE_Z)
        box = jnp.stack([task[2], task[3], jnp.asarray(TARGET_HALF[2])])
        goal = jnp.stack([task[2], task[3], jnp.asarray(_ON_TARGET)])
        return qpos, box, goal


def _with_ball(env: JacoEnv, qpos, x, y, z):
    i = env._obj_q
    return qpos.at[i : i + 7].set(jnp.stack([x, y, jnp.asarray(z), 1.0, 0.0, 0.0, 0.0]))


def settle_grasp(model: mujoco.MjModel, home: np.ndarray) -> np.ndarray:
    """The qpos of the ball held in the closed hand, from C MuJoCo (float64, deterministic):
    the ball at :data:`GRASPED_AT` between the open fingers, weightless while the fingers
    close under full torque for 1.6 s, then under gravity for 1.6 s more.

    Raises:
      RuntimeError: if the ball is not held at the end (a changed model).
    """
    data = mujoco.MjData(model)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "object")
    adr = model.jnt_qposadr[joint]
    data.qpos[:] = home
    data.qpos[adr : adr + 7] = (*GRASPED_AT, 1.0, 0.0, 0.0, 0.0)
    fingers = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in FINGER_JOINTS]
    saved = model.body_gravcomp[body]
    try:
        model.body_gravcomp[body] = 1.0
        data.ctrl[fingers] = model.actuator_ctrlrange[fingers, 1]
        mujoco.mj_step(model, data, nstep=800)
        model.body_gravcomp[body] = saved
        mujoco.mj_step(model, data, nstep=800)
    finally:
        model.body_gravcomp[body] = saved
    if data.qpos[adr + 2] < 0.08:
        raise RuntimeError(f"the settled grasp dropped the ball (z = {data.qpos[adr + 2]:.3f})")
    return data.qpos.copy()
