"""envs.rotations against gymnasium-robotics ``utils.rotations`` (the reference's own maths)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium_robotics.utils import rotations as ref

from envs import rotations
from jaxher.testing import count_traces

# float32 trigonometry: a few ulp of pi.
ATOL = 2e-6


def _random_quats(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _gimbal_mats() -> np.ndarray:
    # Pitch of exactly +-pi/2 takes the reference's singular branch (cy == 0).
    eulers = np.array([[0.3, np.pi / 2, -0.7], [-1.1, -np.pi / 2, 0.4], [0.0, 0.0, 0.0]])
    mats = ref.euler2mat(eulers)
    mats[:2, 2, 2] = mats[:2, 1, 2] = 0.0
    return mats


def test_mat2euler_matches_reference():
    mats = np.concatenate([ref.quat2mat(_random_quats(500, 0)), _gimbal_mats()])
    got = jax.jit(rotations.mat2euler)(jnp.asarray(mats, jnp.float32))
    np.testing.assert_allclose(np.asarray(got), ref.mat2euler(mats), atol=ATOL)


def test_euler_conversions_match_reference():
    eulers = np.random.default_rng(1).uniform(-np.pi, np.pi, size=(500, 3))
    e32 = jnp.asarray(eulers, jnp.float32)
    np.testing.assert_allclose(rotations.euler2mat(e32), ref.euler2mat(eulers), atol=ATOL)
    np.testing.assert_allclose(rotations.euler2quat(e32), ref.euler2quat(eulers), atol=ATOL)


def test_quat_functions_match_reference():
    q0, q1 = _random_quats(500, 2), _random_quats(500, 3)
    scaled = q0 * np.random.default_rng(4).uniform(0.5, 2.0, size=(500, 1))  # not unit
    q32 = jnp.asarray(scaled, jnp.float32)
    np.testing.assert_allclose(rotations.quat2mat(q32), ref.quat2mat(scaled), atol=ATOL)
    np.testing.assert_allclose(rotations.quat2euler(q32), ref.quat2euler(scaled), atol=1e-5)
    np.testing.assert_allclose(
        rotations.quat_mul(jnp.asarray(q0, jnp.float32), jnp.asarray(q1, jnp.float32)),
        ref.quat_mul(q0, q1),
        atol=ATOL,
    )
    np.testing.assert_allclose(
        rotations.quat_conjugate(jnp.asarray(q0, jnp.float32)),
        ref.quat_conjugate(q0.copy()),
        atol=0,
    )
    # Zero quaternion -> identity, as in the reference.
    np.testing.assert_array_equal(rotations.quat2mat(jnp.zeros(4)), np.eye(3))


def test_euler_roundtrip_and_no_retrace():
    q = jnp.asarray(_random_quats(64, 5), jnp.float32)
    mats = rotations.quat2mat(q)
    back = rotations.euler2mat(rotations.mat2euler(mats))
    np.testing.assert_allclose(back, mats, atol=1e-5)
    assert count_traces(rotations.mat2euler, (mats,), (mats * 0.5,)) == 1


@pytest.mark.parametrize(
    "fn,shape",
    [
        (rotations.mat2euler, (3, 4)),
        (rotations.euler2mat, (4,)),
        (rotations.quat2mat, (3,)),
    ],
)
def test_bad_shapes_raise(fn, shape):
    with pytest.raises(ValueError, match="must end with shape"):
        fn(jnp.zeros(shape))
