"""Rotation conversions in ``jnp`` with the conventions of gymnasium-robotics ``utils.rotations``.

Quaternions are ``(w, x, y, z)``; Euler angles are the reference's static-axis ``(x, y, z)``
("sxyz" read in reverse, i.e. ``R = Rz(e2) @ Ry(e1) @ Rx(e0)``), so that observations built
from them (Fetch ``object_rot``) match the reference's numbers. Every function broadcasts
over leading dimensions and is jit/vmap safe.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "euler2mat",
    "euler2quat",
    "mat2euler",
    "parallel_quats",
    "quat2euler",
    "quat2mat",
    "quat_angle_diff",
    "quat_conjugate",
    "quat_from_angle_and_axis",
    "quat_mul",
]

# The reference's singularity threshold (4 float64 eps), kept for identical branching.
_EPS4 = float(np.finfo(np.float64).eps * 4.0)


def _check_last(name: str, x: jax.Array, shape: tuple[int, ...]) -> None:
    if x.shape[x.ndim - len(shape) :] != shape:
        raise ValueError(f"{name} must end with shape {shape}, got {x.shape}")


def mat2euler(mat: jax.Array) -> jax.Array:
    """Rotation matrix ``(..., 3, 3)`` to Euler angles ``(..., 3)`` (reference ``mat2euler``)."""
    mat = jnp.asarray(mat)
    _check_last("mat", mat, (3, 3))
    return _mat2euler(mat, jnp)


def _mat2euler(mat, xp):
    # ``xp`` is jnp or np: parallel_quats needs float64 to take the singular branch exactly.
    cy = xp.sqrt(mat[..., 2, 2] ** 2 + mat[..., 1, 2] ** 2)
    regular = cy > _EPS4
    ez = xp.where(
        regular,
        -xp.arctan2(mat[..., 0, 1], mat[..., 0, 0]),
        -xp.arctan2(-mat[..., 1, 0], mat[..., 1, 1]),
    )
    ey = -xp.arctan2(-mat[..., 0, 2], cy)
    ex = xp.where(regular, -xp.arctan2(mat[..., 1, 2], mat[..., 2, 2]), 0.0)
    return xp.stack([ex, ey, ez], axis=-1)


def euler2mat(euler: jax.Array) -> jax.Array:
    """Euler angles ``(..., 3)`` to a rotation matrix ``(..., 3, 3)`` (reference ``euler2mat``)."""
    euler = jnp.asarray(euler)
    _check_last("euler", euler, (3,))
    return _euler2mat(euler, jnp)


def _euler2mat(euler, xp):
    ai, aj, ak = -euler[..., 2], -euler[..., 1], -euler[..., 0]
    si, sj, sk = xp.sin(ai), xp.sin(aj), xp.sin(ak)
    ci, cj, ck = xp.cos(ai), xp.cos(aj), xp.cos(ak)
    cc, cs, sc, ss = ci * ck, ci * sk, si * ck, si * sk
    rows = [
        [cj * ci, cj * si, -sj],
        [sj * cs - sc, sj * ss + cc, cj * sk],
        [sj * cc + ss, sj * sc - cs, cj * ck],
    ]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def euler2quat(euler: jax.Array) -> jax.Array:
    """Euler angles ``(..., 3)`` to a unit quaternion ``(..., 4)`` (reference ``euler2quat``)."""
    euler = jnp.asarray(euler)
    _check_last("euler", euler, (3,))
    return _euler2quat(euler, jnp)


def _euler2quat(euler, xp):
    ai, aj, ak = euler[..., 2] / 2, -euler[..., 1] / 2, euler[..., 0] / 2
    si, sj, sk = xp.sin(ai), xp.sin(aj), xp.sin(ak)
    ci, cj, ck = xp.cos(ai), xp.cos(aj), xp.cos(ak)
    cc, cs, sc, ss = ci * ck, ci * sk, si * ck, si * sk
    return xp.stack(
        [cj * cc + sj * ss, cj * cs - sj * sc, -(cj * ss + sj * cc), cj * sc - sj * cs], axis=-1
    )


def quat2mat(quat: jax.Array) -> jax.Array:
    """Quaternion ``(..., 4)``, not necessarily unit, to a rotation matrix ``(..., 3, 3)``.

    A (near-)zero quaternion maps to the identity, as in the reference.
    """
    quat = jnp.asarray(quat)
    _check_last("quat", quat, (4,))
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    nq = jnp.sum(quat * quat, axis=-1)
    valid = nq > np.finfo(np.float64).eps
    s = 2.0 / jnp.where(valid, nq, 1.0)
    xs, ys, zs = x * s, y * s, z * s
    wx, wy, wz = w * xs, w * ys, w * zs
    xx, xy, xz = x * xs, x * ys, x * zs
    yy, yz, zz = y * ys, y * zs, z * zs
    rows = [
        [1.0 - (yy + zz), xy - wz, xz + wy],
        [xy + wz, 1.0 - (xx + zz), yz - wx],
        [xz - wy, yz + wx, 1.0 - (xx + yy)],
    ]
    mat = jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)
    return jnp.where(valid[..., None, None], mat, jnp.eye(3, dtype=mat.dtype))


def quat2euler(quat: jax.Array) -> jax.Array:
    """Quaternion ``(..., 4)`` to Euler angles ``(..., 3)``."""
    return mat2euler(quat2mat(quat))


def quat_conjugate(quat: jax.Array) -> jax.Array:
    """Conjugate ``(w, -x, -y, -z)`` of ``(..., 4)`` quaternions."""
    quat = jnp.asarray(quat)
    _check_last("quat", quat, (4,))
    return quat * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=quat.dtype)


def quat_mul(q0: jax.Array, q1: jax.Array) -> jax.Array:
    """Hamilton product ``q0 * q1`` of ``(..., 4)`` quaternions (broadcasting)."""
    q0, q1 = jnp.asarray(q0), jnp.asarray(q1)
    _check_last("q0", q0, (4,))
    _check_last("q1", q1, (4,))
    w0, x0, y0, z0 = (q0[..., i] for i in range(4))
    w1, x1, y1, z1 = (q1[..., i] for i in range(4))
    return jnp.stack(
        [
            w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
            w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
            w0 * y1 + y0 * w1 + z0 * x1 - x0 * z1,
            w0 * z1 + z0 * w1 + x0 * y1 - y0 * x1,
        ],
        axis=-1,
    )


def quat_from_angle_and_axis(angle: jax.Array, axis: jax.Array) -> jax.Array:
    """Unit quaternion ``(..., 4)`` of a rotation by ``angle`` about ``axis`` (not unit).

    The reference's ``manipulate.quat_from_angle_and_axis``: the axis is normalised, and so is
    the result; a negative angle gives ``w = cos(angle / 2) >= 0`` for ``|angle| <= pi``.
    """
    angle, axis = jnp.asarray(angle), jnp.asarray(axis)
    _check_last("axis", axis, (3,))
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    half = angle[..., None] / 2.0
    quat = jnp.concatenate([jnp.cos(half), jnp.sin(half) * axis], axis=-1)
    return quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)


def quat_angle_diff(quat_a: jax.Array, quat_b: jax.Array) -> jax.Array:
    """``2 arccos(clip((q_a * conj(q_b)).w, -1, 1))``, the Hand tasks' rotation distance.

    As in the reference there is no ``abs()``: ``q`` and ``-q`` (one rotation) are ``2 pi``
    apart, and the result lies in ``[0, 2 pi]``.
    """
    diff = quat_mul(quat_a, quat_conjugate(quat_b))
    return 2.0 * jnp.arccos(jnp.clip(diff[..., 0], -1.0, 1.0))


def parallel_quats() -> np.ndarray:
    """The 24 axis-aligned rotations as quaternions ``(24, 4)``, in the reference's order.

    Reproduces ``rotations.get_parallel_rotations`` (Euler angles in multiples of pi/2 made
    canonical by a matrix round trip, duplicates dropped) followed by ``euler2quat``, as the
    reference's ``parallel_quats``. Everything runs in float64 NumPy, as in the reference: at a
    pitch of pi/2 the singular branch is taken only when ``cy`` is float64 round-off.
    """
    mult90 = (0.0, np.pi / 2, -np.pi / 2, np.pi)
    found: list[np.ndarray] = []
    for euler in itertools.product(mult90, repeat=3):
        canonical = np.round(_mat2euler(_euler2mat(np.asarray(euler), np), np) / (np.pi / 2))
        if canonical[0] == -2:
            canonical[0] = 2
        if canonical[2] == -2:
            canonical[2] = 2
        canonical = canonical * (np.pi / 2)
        if all((canonical != rot).any() for rot in found):
            found.append(canonical)
    if len(found) != 24:
        raise AssertionError(f"expected 24 parallel rotations, found {len(found)}")
    # float64 like the reference, then float32: the zero components keep the reference's
    # round-off (e.g. w = 6.1e-17 = cos(pi / 2) > 0), which decides the sign of w of the
    # sampled goal quaternions (q and -q are 2 pi apart in the task's distance).
    return _euler2quat(np.stack(found), np).astype(np.float32)
