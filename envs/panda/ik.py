"""Forward kinematics and PyBullet's damped-least-squares inverse kinematics of a serial arm,
in JAX.

panda-gym turns an end-effector displacement into joint targets with PyBullet's
``calculateInverseKinematics`` (target position and orientation, no null space), which runs
Bullet's ``IKTrajectoryHelper`` with the method ``IK2_VEL_DLS_WITH_ORIENTATION``
(``examples/SharedMemory/PhysicsServerCommandProcessor.cpp`` and ``BussIK/Jacobian.cpp``,
``CalcDeltaThetasDLS2``). One iteration at joint angles ``q``:

.. math::

    e = \\begin{pmatrix} p^* - p(q) \\\\ \\theta\\,\\hat n \\end{pmatrix}, \\qquad
    \\Delta q = (J^\\top J + \\lambda I)^{-1} J^\\top e, \\qquad
    \\Delta q \\leftarrow \\Delta q \\cdot \\min(1, \\tfrac{\\pi/4}{\\max_i |\\Delta q_i|})

with ``J`` the stacked linear and angular Jacobian of the end-effector frame (world frame),
``theta n`` the axis-angle of ``q* q(q)^-1`` (angle in ``(-pi, pi]``), ``lambda = 0.5``
(Bullet's default joint damping, added to the diagonal unsquared) and the step clamped to
45 degrees. Up to 20 iterations; an iteration runs only while the position residual
measured before the previous one exceeded ``1e-4`` m (Bullet checks the residual of the
angles it is about to step from, so the step after the first small residual is still taken).
On the Panda description this matches ``pybullet.calculateInverseKinematics`` to 1e-9 rad
(``tests/test_panda.py``).

The chain is read from a compiled ``mujoco.MjModel`` (:func:`chain`): every body from the
first child of the world to the end-effector body, with its fixed offset and, for a body
on a hinge joint, the joint's axis. Prismatic joints off the chain (the Panda's fingers)
do not move the end effector, so they add zero columns that leave the arm's step unchanged.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.rotations import quat2mat, quat_conjugate, quat_from_angle_and_axis, quat_mul

__all__ = ["Chain", "axis_angle_error", "chain", "dls_ik", "forward", "jacobians"]

DAMPING = 0.5
"""Bullet's default IK joint damping (``joint_damping.resize(numDofs, 0.5)``)."""
MAX_STEP = np.pi / 4
"""Bullet's ``MaxAngleDLS``: the largest joint change of one DLS iteration (rad)."""
ITERATIONS = 20
RESIDUAL = 1e-4


class Chain(NamedTuple):
    """A serial chain from the world to an end-effector body (``n`` bodies, ``k`` hinges)."""

    pos: jax.Array  # (n, 3) each body's offset in its parent's frame
    quat: jax.Array  # (n, 4) each body's rotation in its parent's frame (w, x, y, z)
    axis: jax.Array  # (n, 3) the hinge axis in the body's frame; zeros for a fixed body
    joint: np.ndarray  # (n,) int: the index into q of the body's hinge, -1 for none

    # A Chain is a constant of the program that uses it (closed over, as an env holds it):
    # ``joint`` is read at trace time to unroll the chain.


def chain(m: mujoco.MjModel, body: str) -> Chain:
    """The chain of ``m`` from the world to ``body``.

    Raises:
      ValueError: if a body on the chain has a joint other than one hinge at its origin.
    """
    bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
    if bid < 0:
        raise ValueError(f"no body {body!r} in the model")
    bodies = []
    while bid != 0:
        bodies.append(bid)
        bid = int(m.body_parentid[bid])
    bodies.reverse()
    pos, quat, axis, joint = [], [], [], []
    hinges = 0
    for b in bodies:
        pos.append(m.body_pos[b])
        quat.append(m.body_quat[b])
        n = int(m.body_jntnum[b])
        if n == 0:
            axis.append(np.zeros(3))
            joint.append(-1)
            continue
        j = int(m.body_jntadr[b])
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)
        if n != 1 or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or np.any(m.jnt_pos[j] != 0):
            raise ValueError(f"body {name!r} on the chain needs one hinge at its origin")
        axis.append(m.jnt_axis[j])
        joint.append(hinges)
        hinges += 1
    f32 = lambda x: jnp.asarray(np.array(x), jnp.float32)
    return Chain(f32(pos), f32(quat), f32(axis), np.asarray(joint, np.int32))


def jacobians(c: Chain, q: jax.Array, base: jax.Array | None = None):
    """The end effector's pose and Jacobians at joint angles ``q`` (k,).

    Args:
      c: the chain (:func:`chain`).
      q: the hinge angles in chain order.
      base: the world position of the chain's root frame, default its model position.

    Returns:
      ``(pos (3,), quat (4,) w-first, jac_lin (3, k), jac_ang (3, k))``, world frame.
    """
    k = q.shape[0]
    p = jnp.zeros(3)
    r = jnp.array([1.0, 0.0, 0.0, 0.0])
    origins, axes = [], []
    for i in range(c.pos.shape[0]):  # static length: unrolled at trace time
        offset = c.pos[i] if (i > 0 or base is None) else jnp.asarray(base, jnp.float32)
        p = p + quat2mat(r) @ offset
        r = quat_mul(r, c.quat[i])
        ji = int(c.joint[i])
        if ji >= 0:
            origins.append(p)
            axes.append(quat2mat(r) @ c.axis[i])
            r = quat_mul(r, quat_from_angle_and_axis(q[ji], c.axis[i]))
    world_axes = jnp.stack(axes, axis=1)  # (3, k)
    lever = p[:, None] - jnp.stack(origins, axis=1)  # (3, k)
    jac_lin = jnp.cross(world_axes.T, lever.T).T
    assert world_axes.shape[1] == k, (world_axes.shape, k)
    return p, r, jac_lin, world_axes


def forward(c: Chain, q: jax.Array, base: jax.Array | None = None):
    """``(pos (3,), quat (4,) w-first)`` of the end effector at ``q``."""
    p, r, _, _ = jacobians(c, q, base)
    return p, r


def axis_angle_error(target: jax.Array, current: jax.Array) -> jax.Array:
    """``theta n`` of ``target * current^-1`` (quaternions w-first), angle in ``(-pi, pi]``:
    Bullet's orientation error (``deltaQ.getAngle()`` wrapped, times the unit axis)."""
    dq = quat_mul(target, quat_conjugate(current))
    dq = jnp.where(dq[0] < 0, -dq, dq)  # angle 2 acos(w) > pi wraps to the other sign
    s = jnp.linalg.norm(dq[1:])
    angle = 2.0 * jnp.arctan2(s, dq[0])
    return jnp.where(s > 1e-12, angle * dq[1:] / jnp.maximum(s, 1e-12), jnp.zeros(3))


def dls_ik(
    c: Chain,
    q: jax.Array,
    target_pos: jax.Array,
    target_quat: jax.Array,
    base: jax.Array | None = None,
    iterations: int = ITERATIONS,
    damping: float = DAMPING,
    residual: float = RESIDUAL,
) -> jax.Array:
    """Joint angles (k,) that bring the end effector from ``q`` towards the target pose:
    PyBullet's ``calculateInverseKinematics`` with a target orientation (module docstring).

    Args:
      c: the chain; q: the current hinge angles (k,).
      target_pos: (3,) world position; target_quat: (4,) world orientation, w first.
      base: the chain root's world position (default the model's).
      iterations, damping, residual: Bullet's defaults (20, 0.5, 1e-4 m).
    """
    target_pos = jnp.asarray(target_pos, jnp.float32)
    target_quat = jnp.asarray(target_quat, jnp.float32)
    k = q.shape[0]

    def body(_, carry):
        q, go = carry
        p, r, jl, ja = jacobians(c, q, base)
        e = jnp.concatenate([target_pos - p, axis_angle_error(target_quat, r)])
        jac = jnp.concatenate([jl, ja], axis=0)
        dq = jnp.linalg.solve(jac.T @ jac + damping * jnp.eye(k), jac.T @ e)
        big = jnp.max(jnp.abs(dq))
        dq = dq * jnp.minimum(1.0, MAX_STEP / jnp.maximum(big, 1e-12))
        q = jnp.where(go, q + dq, q)
        return q, go & (jnp.linalg.norm(target_pos - p) > residual)

    q, _ = jax.lax.fori_loop(0, iterations, body, (jnp.asarray(q, jnp.float32), jnp.bool_(True)))
    return q
