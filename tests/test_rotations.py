"""envs.rotations against gymnasium-robotics ``utils.rotations`` (the reference's own maths)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium_robotics.envs.shadow_dexterous_hand import manipulate as ref_manipulate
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


def test_hand_quaternion_helpers_match_reference():
    rng = np.random.default_rng(6)
    angles = rng.uniform(-np.pi, np.pi, size=300)
    axes = rng.uniform(-1.0, 1.0, size=(300, 3))
    want = np.stack(
        [
            ref_manipulate.quat_from_angle_and_axis(a, x.copy())
            for a, x in zip(angles, axes, strict=True)
        ]
    )
    got = rotations.quat_from_angle_and_axis(
        jnp.asarray(angles, jnp.float32), jnp.asarray(axes, jnp.float32)
    )
    np.testing.assert_allclose(got, want, atol=ATOL)
    # The reference's rotation distance, no abs(): q and -q are 2 pi apart.
    q0, q1 = _random_quats(500, 7), _random_quats(500, 8)
    q1[:5] = q0[:5]
    q1[5:10] = -q0[5:10]
    diff = ref.quat_mul(q0, ref.quat_conjugate(q1.copy()))
    want = 2 * np.arccos(np.clip(diff[..., 0], -1.0, 1.0))
    got = rotations.quat_angle_diff(jnp.asarray(q0, jnp.float32), jnp.asarray(q1, jnp.float32))
    far = np.abs(want) > 1e-2  # arccos near w = 1 loses float32 precision (~5e-4 rad)
    np.testing.assert_allclose(np.asarray(got)[far], want[far], atol=1e-5)
    np.testing.assert_allclose(np.asarray(got)[:5], 0.0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(got)[5:10], 2 * np.pi, atol=1e-3)


def test_parallel_quats_match_reference():
    want = np.stack([ref.euler2quat(r) for r in ref.get_parallel_rotations()])
    # Exactly the reference's values rounded to float32, round-off zeros and their signs
    # included: they decide the sign of w of the Parallel goals.
    np.testing.assert_array_equal(rotations.parallel_quats(), want.astype(np.float32))
