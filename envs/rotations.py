"""Rotation conversions in ``jnp`` with the conventions of gymnasium-robotics ``utils.rotations``.

Quaternions are ``(w, x, y, z)``; Euler angles are the reference's static-axis ``(x, y, z)``
("sxyz" read in reverse, i.e. ``R = Rz(e2) @ Ry(e1) @ Rx(e0)``), so that observations built
from them (Fetch ``object_rot``) match the reference's numbers. Every function broadcasts
over leading dimensions and is jit/vmap safe.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "euler2mat",
    "euler2quat",
    "mat2euler",
    "quat2euler",
    "quat2mat",
    "quat_conjugate",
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
    cy = jnp.sqrt(mat[..., 2, 2] ** 2 + mat[..., 1, 2] ** 2)
    regular = cy > _EPS4
    ez = jnp.where(
        regular,
        -jnp.arctan2(mat[..., 0, 1], mat[..., 0, 0]),
        -jnp.arctan2(-mat[..., 1, 0], mat[..., 1, 1]),
    )
    ey = -jnp.arctan2(-mat[..., 0, 2], cy)
    ex = jnp.where(regular, -jnp.arctan2(mat[..., 1, 2], mat[..., 2, 2]), 0.0)
    return jnp.stack([ex, ey, ez], axis=-1)


def euler2mat(euler: jax.Array) -> jax.Array:
    """Euler angles ``(..., 3)`` to a rotation matrix ``(..., 3, 3)`` (reference ``euler2mat``)."""
    euler = jnp.asarray(euler)
    _check_last("euler", euler, (3,))
    ai, aj, ak = -euler[..., 2], -euler[..., 1], -euler[..., 0]
    si, sj, sk = jnp.sin(ai), jnp.sin(aj), jnp.sin(ak)
    ci, cj, ck = jnp.cos(ai), jnp.cos(aj), jnp.cos(ak)
    cc, cs, sc, ss = ci * ck, ci * sk, si * ck, si * sk
    rows = [
        [cj * ci, cj * si, -sj],
        [sj * cs - sc, sj * ss + cc, cj * sk],
        [sj * cc + ss, sj * sc - cs, cj * ck],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def euler2quat(euler: jax.Array) -> jax.Array:
    """Euler angles ``(..., 3)`` to a unit quaternion ``(..., 4)`` (reference ``euler2quat``)."""
    euler = jnp.asarray(euler)
    _check_last("euler", euler, (3,))
    ai, aj, ak = euler[..., 2] / 2, -euler[..., 1] / 2, euler[..., 0] / 2
    si, sj, sk = jnp.sin(ai), jnp.sin(aj), jnp.sin(ak)
    ci, cj, ck = jnp.cos(ai), jnp.cos(aj), jnp.cos(ak)
    cc, cs, sc, ss = ci * ck, ci * sk, si * ck, si * sk
    return jnp.stack(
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
