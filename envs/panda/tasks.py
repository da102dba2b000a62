"""panda-gym 3.0.7's single-arm tasks (``panda_gym/envs/tasks``) on the MJX Panda
(:mod:`envs.panda.base`).

Every task starts the arm at :data:`envs.panda.base.NEUTRAL`, at rest, and runs 50 steps of
0.04 s (Stack 100), the time limits panda-gym registers. panda-gym ends an episode at the
first success (``terminated = is_success``); jaxher's episodes run their whole length and
report success at every step, so a policy scored at the last step must also stay at the
goal. Table top at ``z = 0``, the arm's base at ``(-0.6, 0, 0)``. Task vectors
(``reset(key, task)``) are the free parameters of panda-gym's reset; the default
distribution is panda-gym's.
"""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs.panda.base import PandaEnv, PandaObject, PandaScene
from envs.rotations import quat2mat

__all__ = ["PandaFlip", "PandaPickAndPlace", "PandaPush", "PandaReach", "PandaSlide", "PandaStack"]

_CUBE = 0.02  # half-size of panda-gym's 4 cm cubes


class PandaReach(PandaEnv):
    """Move the end effector to a goal (threshold 0.05 m), gripper blocked.

    Task vector ``(goal_x, goal_y, goal_z)`` in ``[-0.15, 0.15]^2 x [0, 0.3]`` (panda-gym's
    ``goal_range = 0.3``); the achieved goal is the end effector. Observation (6): its
    position and velocity.
    """

    scene: ClassVar[PandaScene] = PandaScene(1.1, -0.3, (), True, 0.05, 50)

    def _task_box(self):
        return (-0.15, -0.15, 0.0), (0.15, 0.15, 0.3), ("goal_x", "goal_y", "goal_z")

    def _start(self, task):
        return [], task


class PandaPush(PandaEnv):
    """Push a 4 cm cube (1 kg) to a goal on the table (threshold 0.05 m), gripper blocked.

    Task vector ``(object_x, object_y, goal_x, goal_y)``, each in ``[-0.15, 0.15]``; cube
    and goal centres at ``z = 0.02``. Observation (18): end effector (6), the cube's
    position, Euler angles, linear and angular velocity (12).
    """

    scene: ClassVar[PandaScene] = PandaScene(
        1.1, -0.3, (PandaObject("object", "box", _CUBE, 1.0, 0.5),), True, 0.05, 50
    )

    def _task_box(self):
        names = ("object_x", "object_y", "goal_x", "goal_y")
        return (-0.15,) * 4, (0.15,) * 4, names

    def _start(self, task):
        z = jnp.asarray(_CUBE)
        return [jnp.stack([task[0], task[1], z])], jnp.stack([task[2], task[3], z])


class PandaSlide(PandaEnv):
    """Slide a puck (radius 0.03 m, height 0.03 m, 1 kg, lateral friction 0.04) to a goal
    beyond the arm's reach (threshold 0.05 m), gripper blocked, on a 1.4 m table.

    Task vector ``(object_x, object_y, goal_x, goal_y)``: the puck in ``[-0.15, 0.15]^2``,
    the goal in ``[0.25, 0.55] x [-0.15, 0.15]`` (panda-gym's ``goal_x_offset = 0.4``);
    both at ``z = 0.03`` (panda-gym places the puck's centre one radius up: it settles
    0.015 m lower in the first steps).
    """

    scene: ClassVar[PandaScene] = PandaScene(
        1.4, -0.1, (PandaObject("object", "cylinder", 0.03, 1.0, 0.04),), True, 0.05, 50
    )

    def _task_box(self):
        names = ("object_x", "object_y", "goal_x", "goal_y")
        return (-0.15, -0.15, 0.25, -0.15), (0.15, 0.15, 0.55, 0.15), names

    def _start(self, task):
        z = jnp.asarray(0.03)
        return [jnp.stack([task[0], task[1], z])], jnp.stack([task[2], task[3], z])


class PandaPickAndPlace(PandaEnv):
    """Pick a 4 cm cube (1 kg) and put it at a goal on or above the table (threshold
    0.05 m), gripper free.

    Task vector ``(object_x, object_y, goal_x, goal_y, goal_z)``: the cube in
    ``[-0.15, 0.15]^2``, the goal in ``[-0.15, 0.15]^2 x [0.02, 0.22]``. panda-gym's own
    distribution puts 30 % of the goals on the table (``goal_z = 0.02``) and the rest
    uniform in height. Observation (19): end effector (6), finger opening (1), the cube (12).
    """

    scene: ClassVar[PandaScene] = PandaScene(
        1.1, -0.3, (PandaObject("object", "box", _CUBE, 1.0, 0.5),), False, 0.05, 50
    )

    def _task_box(self):
        names = ("object_x", "object_y", "goal_x", "goal_y", "goal_z")
        return (-0.15, -0.15, -0.15, -0.15, _CUBE), (0.15, 0.15, 0.15, 0.15, _CUBE + 0.2), names

    def _sample_task(self, rng):
        k1, k2 = jax.random.split(rng)
        task = self.task_space.uniform(k1, ())
        on_table = jax.random.uniform(k2) < 0.3
        return task.at[4].set(jnp.where(on_table, _CUBE, task[4]))

    def _start(self, task):
        return [jnp.stack([task[0], task[1], jnp.asarray(_CUBE)])], task[2:5]


class PandaStack(PandaEnv):
    """Stack two 4 cm cubes (2 kg and 1 kg) at a goal on the table (threshold 0.1 m on the
    6-d distance of both cubes' centres), gripper free, 100 steps.

    Task vector ``(object1_x, object1_y, object2_x, object2_y, goal_x, goal_y)``, each in
    ``[-0.15, 0.15]``. The first cube starts on the table, the second at ``z = 0.06`` (as
    panda-gym places it: it drops onto the table, or onto the first cube); the goal puts the
    first cube at ``(goal_x, goal_y, 0.02)`` and the second on top of it (``z = 0.06``).
    Observation (31): end effector (6), finger opening (1), each cube (12 each).
    """

    scene: ClassVar[PandaScene] = PandaScene(
        1.1,
        -0.3,
        (
            PandaObject("object1", "box", _CUBE, 2.0, 0.5),
            PandaObject("object2", "box", _CUBE, 1.0, 0.5),
        ),
        False,
        0.1,
        100,
    )

    def _task_box(self):
        names = ("object1_x", "object1_y", "object2_x", "object2_y", "goal_x", "goal_y")
        return (-0.15,) * 6, (0.15,) * 6, names

    def _start(self, task):
        low, high = jnp.asarray(_CUBE), jnp.asarray(3 * _CUBE)
        objects = [jnp.stack([task[0], task[1], low]), jnp.stack([task[2], task[3], high])]
        goal = jnp.stack([task[4], task[5], low, task[4], task[5], high])
        return objects, goal


_XYZW = (1, 2, 3, 0)  # MuJoCo's (w, x, y, z) to PyBullet's (x, y, z, w)
_WXYZ = (3, 0, 1, 2)  # and back


class PandaFlip(PandaEnv):
    """Turn a 4 cm cube (1 kg) to a goal orientation, gripper free (panda-gym's
    ``panda_gym/envs/tasks/flip.py``, ``Flip``, in ``PandaFlipEnv`` of
    ``panda_gym/envs/panda_tasks.py``).

    Goals are quaternions in PyBullet's order ``(x, y, z, w)``; the achieved goal is the
    cube's. The distance is panda-gym's ``utils.angle_distance``, ``1 - <q_a, q_d>^2`` (the
    squared sine of half the angle between the two rotations; ``q`` and ``-q`` alike),
    success below 0.2 (about 53 degrees), dense reward ``-d``. For a batch of pairs
    panda-gym's ``np.inner`` gives every pair's value (a matrix); here each pair's own (its
    diagonal).

    Task vector ``(object_x, object_y, goal_qx, goal_qy, goal_qz, goal_qw)``: the cube's
    centre at ``(object_x, object_y, 0.02)`` in ``[-0.15, 0.15]^2``, unrotated; the goal
    quaternion in ``[-1, 1]^4``, normalised (the zero vector: no rotation). panda-gym's own
    distribution: the goal uniform over rotations, either sign (scipy's ``Rotation.random``,
    a normalised 4-d normal). The translucent target cube stands at ``(0, 0, 0.06)`` turned
    to the goal. Observation (20): end effector (6), finger opening (1), the cube's
    position, quaternion ``(x, y, z, w)``, linear and angular velocity (13, world frame).
    """

    scene: ClassVar[PandaScene] = PandaScene(
        1.1, -0.3, (PandaObject("object", "box", _CUBE, 1.0, 0.5),), False, 0.2, 50
    )

    @property
    def observation_size(self) -> int:
        return 7 + 13

    @property
    def goal_size(self) -> int:
        return 4

    def _distance(self, achieved_goal, desired_goal):
        return 1.0 - jnp.sum(achieved_goal * desired_goal, axis=-1) ** 2

    def _quat(self, d: mjx.Data) -> jax.Array:
        qa, _ = self._objects[0]
        return d.qpos[qa + 3 : qa + 7]

    def _task_obs(self, d):
        qa, va = self._objects[0]
        quat = self._quat(d)
        return jnp.concatenate([
            d.qpos[qa : qa + 3], quat[jnp.array(_XYZW)], d.qvel[va : va + 3],
            quat2mat(quat) @ d.qvel[va + 3 : va + 6],  # MuJoCo's is in the body frame
        ])  # fmt: skip

    def _achieved(self, d):
        return self._quat(d)[jnp.array(_XYZW)]

    def _task_box(self):
        names = ("object_x", "object_y", "goal_qx", "goal_qy", "goal_qz", "goal_qw")
        return (-0.15, -0.15, -1.0, -1.0, -1.0, -1.0), (0.15, 0.15, 1.0, 1.0, 1.0, 1.0), names

    def _sample_task(self, rng):
        k1, k2 = jax.random.split(rng)
        xy = jax.random.uniform(k1, (2,), minval=-0.15, maxval=0.15)
        q = jax.random.normal(k2, (4,))
        return jnp.concatenate([xy, q / jnp.linalg.norm(q)])

    def _start(self, task):
        q = task[2:6]
        norm = jnp.linalg.norm(q)
        goal = jnp.where(norm > 1e-6, q / jnp.maximum(norm, 1e-6), jnp.array([0.0, 0.0, 0.0, 1.0]))
        return [jnp.stack([task[0], task[1], jnp.asarray(_CUBE)])], goal

    def _targets(self, d, goal):
        return {
            "mocap_pos": d.mocap_pos.at[0].set(jnp.array([0.0, 0.0, 3 * _CUBE])),
            "mocap_quat": d.mocap_quat.at[0].set(goal[jnp.array(_WXYZ)]),
        }
