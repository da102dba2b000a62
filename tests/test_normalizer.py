"""Tests of the reference normaliser (jaxher.normalizer) against NumPy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxher.normalizer import make_input_normalizer, make_normalizer
from jaxher.testing import count_traces


class NumpyReference:
    """baselines her/normalizer.py semantics in float64: sums, count starting at 1."""

    def __init__(self, size, eps=0.01, clip_range=5.0, clip_raw=200.0):
        self.sum, self.sumsq, self.count = np.zeros(size), np.zeros(size), 1.0
        self.eps, self.clip_range, self.clip_raw = eps, clip_range, clip_raw

    def update(self, x):
        x = np.clip(np.asarray(x, np.float64), -self.clip_raw, self.clip_raw)
        self.sum += x.sum(0)
        self.sumsq += np.square(x).sum(0)
        self.count += x.shape[0]

    def mean_std(self):
        mean = self.sum / self.count
        var = self.sumsq / self.count - np.square(mean)
        return mean, np.sqrt(np.maximum(self.eps**2, var))

    def normalize(self, x):
        mean, std = self.mean_std()
        x = np.clip(np.asarray(x, np.float64), -self.clip_raw, self.clip_raw)
        return np.clip((x - mean) / std, -self.clip_range, self.clip_range)


def test_matches_numpy_reference_over_many_updates():
    rng = np.random.default_rng(0)
    norm = make_normalizer(3)
    update = jax.jit(norm.update)
    ref = NumpyReference(3)
    stats = norm.init()
    for i in range(20):
        # large offsets and a small spread: where float32 running sums lose the variance
        x = rng.normal([100.0, -3.0, 0.0], [0.05, 2.0, 1.0], (50 + i, 3)).astype(np.float32)
        stats = update(stats, jnp.asarray(x))
        ref.update(x)
    mean, std = ref.mean_std()
    assert float(stats.count) == ref.count
    np.testing.assert_allclose(stats.mean, mean, rtol=1e-6)
    np.testing.assert_allclose(norm.std(stats), std, rtol=1e-4)
    probe = rng.normal([100.0, -3.0, 0.0], [0.2, 20.0, 1.0], (64, 3)).astype(np.float32)
    np.testing.assert_allclose(norm.normalize(stats, probe), ref.normalize(probe), atol=1e-3)


def test_count_starts_at_one_and_std_floor_is_eps():
    norm = make_normalizer(2)
    stats = norm.init()
    assert float(stats.count) == 1.0
    np.testing.assert_allclose(norm.std(stats), [0.01, 0.01], rtol=1e-6)
    stats = norm.update(stats, jnp.full((9, 2), 3.0))
    # ten samples, one of them the phantom zero: mean 2.7, var 0.81
    np.testing.assert_allclose(stats.mean, [2.7, 2.7], rtol=1e-6)
    np.testing.assert_allclose(norm.std(stats), [0.9, 0.9], rtol=1e-5)
    constant = norm.update(norm.init(), jnp.zeros((5, 2)))
    np.testing.assert_allclose(norm.std(constant), [0.01, 0.01], rtol=1e-6)


def test_clipping_of_raw_and_normalised_values():
    norm = make_normalizer(1)
    ref = NumpyReference(1)
    x = np.array([[1e6], [-1e6], [1.0], [0.0]], np.float32)
    stats = norm.update(norm.init(), jnp.asarray(x))
    ref.update(x)
    np.testing.assert_allclose(stats.mean, ref.mean_std()[0], rtol=1e-6)
    np.testing.assert_allclose(norm.std(stats), ref.mean_std()[1], rtol=1e-5)
    out = np.asarray(norm.normalize(stats, jnp.array([[1e9], [-1e9], [150.0]])))
    np.testing.assert_allclose(out, ref.normalize([[1e9], [-1e9], [150.0]]), rtol=1e-5)
    assert np.abs(out).max() <= 5.0


def test_weights_mask_rows_even_if_nan():
    norm = make_normalizer(2)
    x = jnp.array([[1.0, 2.0], [jnp.nan, jnp.inf], [3.0, 4.0]])
    masked = norm.update(norm.init(), x, jnp.array([1.0, 0.0, 1.0]))
    kept = norm.update(norm.init(), x[jnp.array([0, 2])])
    for a, b in zip(masked, kept, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6)


def test_input_normalizer_keeps_separate_statistics():
    norm = make_input_normalizer(3, 2)
    stats = norm.update(norm.init(), jnp.ones((4, 3)), jnp.full((4, 2), -2.0))
    np.testing.assert_allclose(stats.obs.mean, 0.8)
    np.testing.assert_allclose(stats.goal.mean, -1.6)
    o, g = norm.normalize(stats, jnp.ones((3,)), jnp.zeros((2,)))
    # count 5 (the reference's prior 1 + 4): obs std sqrt(4/5 - 0.8^2) = 0.4, goal's
    # sqrt(16/5 - 1.6^2) = 0.8; each input normalised by its own statistics
    np.testing.assert_allclose(o, np.full(3, (1 - 0.8) / 0.4), rtol=1e-5)
    np.testing.assert_allclose(g, np.full(2, (0 + 1.6) / 0.8), rtol=1e-5)


def test_traced_once_and_shape_errors():
    norm = make_normalizer(2)
    calls = [(norm.init(), jnp.ones((4, 2))), (norm.init(), jnp.zeros((4, 2)))]
    assert count_traces(norm.update, *calls) == 1
    with pytest.raises(ValueError, match=r"x has shape \(4, 3\), expected \(N, 2\)"):
        norm.update(norm.init(), jnp.ones((4, 3)))
    with pytest.raises(ValueError, match="weight has shape"):
        norm.update(norm.init(), jnp.ones((4, 2)), jnp.ones(3))
    with pytest.raises(ValueError, match=r"expected \(\.\.\., 2\)"):
        norm.normalize(norm.init(), jnp.ones((4, 3)))
    with pytest.raises(ValueError, match="eps must be > 0"):
        make_normalizer(2, eps=0.0)
