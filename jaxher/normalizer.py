"""Running mean / std input normaliser of the reference (baselines ``her/normalizer.py``).

The reference keeps a running sum, sum of squares and count, the count starting at 1 (so
its statistics include a phantom all-zero sample), and normalises as::

    mean = sum / count
    std = sqrt(max(eps ** 2, sumsq / count - mean ** 2))
    normalize(x) = clip((clip(x, -clip_raw, clip_raw) - mean) / std, -clip_range, clip_range)

with ``eps = 0.01``, ``clip_range = 5`` and raw values clipped to ``clip_raw = 200``
(``clip_obs``) before both the update and the normalisation.

We store the same statistics as ``(count, mean, m2)`` and merge batches with Chan et al.'s
parallel formula, which is algebraically identical to the running sums (with the same
phantom sample) but does not lose the variance to cancellation in float32 when the count
grows large.

Data-parallel shards (``axis_name``): each shard holds a part of every update's batch; the
batch's count, sum and sum of squared deviations are ``psum``-ed over the shards (in two
passes, the deviations taken from the global batch mean), so that every shard merges the
same global batch moments into the same replicated statistics.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "InputNormalizer",
    "InputStats",
    "Normalizer",
    "RunningStats",
    "make_input_normalizer",
    "make_normalizer",
]


AxisName = Hashable | tuple[Hashable, ...] | None  # named axes of collectives, None: none


class RunningStats(NamedTuple):
    """Running statistics of a vector input."""

    count: jax.Array  # () float32, number of samples, starting at 1 (the reference's)
    mean: jax.Array  # (size,) float32
    m2: jax.Array  # (size,) float32, sum of squared deviations from the mean


class Normalizer(NamedTuple):
    """Pure functions of one normaliser (see :func:`make_normalizer`)."""

    init: Callable[[], RunningStats]
    update: Callable[..., RunningStats]  # (stats, x (N, size), weight (N,) | None) -> stats
    normalize: Callable[[RunningStats, jax.Array], jax.Array]  # (stats, x (..., size))
    std: Callable[[RunningStats], jax.Array]  # (stats) -> (size,)


def _psum(x: jax.Array, axis_name: AxisName) -> jax.Array:
    return x if axis_name is None else jax.lax.psum(x, axis_name)


def make_normalizer(
    size: int,
    *,
    eps: float = 0.01,
    clip_range: float = 5.0,
    clip_raw: float = 200.0,
    axis_name: AxisName = None,
) -> Normalizer:
    """Builds the reference normaliser for vectors of ``size`` entries.

    Args:
      size: length of the normalised vectors.
      eps: floor of the standard deviation (reference ``norm_eps`` 0.01).
      clip_range: bound of the normalised values (reference ``norm_clip`` 5).
      clip_raw: bound of raw values, applied before update and normalisation (reference
        ``clip_obs`` 200).
      axis_name: named axis (or tuple of them) of data-parallel shards: ``update`` then
        combines the batches of all shards (call it under ``vmap``/``shard_map`` binding the
        name); None: no collectives.

    Returns:
      A :class:`Normalizer`. ``update(stats, x, weight=None)`` adds the rows of ``x``
      (N, size), each counted ``weight`` times (use 0/1 weights to mask rows out; masked
      rows may hold NaN).
    """
    if not isinstance(size, int) or isinstance(size, bool) or size < 1:
        raise ValueError(f"size must be a positive int, got {size!r}")
    for name, value in (("eps", eps), ("clip_range", clip_range), ("clip_raw", clip_raw)):
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")

    def init() -> RunningStats:
        return RunningStats(
            count=jnp.ones((), jnp.float32),
            mean=jnp.zeros((size,), jnp.float32),
            m2=jnp.zeros((size,), jnp.float32),
        )

    def update(stats: RunningStats, x: jax.Array, weight: jax.Array | None = None) -> RunningStats:
        if x.ndim != 2 or x.shape[1] != size:
            raise ValueError(f"x has shape {x.shape}, expected (N, {size})")
        if weight is None:
            weight = jnp.ones(x.shape[:1], jnp.float32)
        elif weight.shape != x.shape[:1]:
            raise ValueError(f"weight has shape {weight.shape}, expected {x.shape[:1]}")
        weight = weight.astype(jnp.float32)
        # where, not multiply: masked rows may be NaN and 0 * NaN is NaN
        x = jnp.where(weight[:, None] > 0, jnp.clip(x, -clip_raw, clip_raw), 0.0)
        n_b = _psum(weight.sum(), axis_name)
        mean_b = _psum((weight[:, None] * x).sum(0), axis_name) / jnp.maximum(n_b, 1e-12)
        m2_b = _psum((weight[:, None] * jnp.square(x - mean_b)).sum(0), axis_name)
        n = stats.count + n_b
        delta = mean_b - stats.mean
        # Chan, Golub & LeVeque (1979), Eq. 2.1b: exact merge of two sample moments
        return RunningStats(
            count=n,
            mean=stats.mean + delta * (n_b / n),
            m2=stats.m2 + m2_b + jnp.square(delta) * (stats.count * n_b / n),
        )

    def std(stats: RunningStats) -> jax.Array:
        var = jnp.maximum(stats.m2 / stats.count, 0.0)
        return jnp.sqrt(jnp.maximum(eps**2, var))

    def normalize(stats: RunningStats, x: jax.Array) -> jax.Array:
        if x.shape[-1:] != (size,):
            raise ValueError(f"x has shape {x.shape}, expected (..., {size})")
        x = jnp.clip(x, -clip_raw, clip_raw)
        return jnp.clip((x - stats.mean) / std(stats), -clip_range, clip_range)

    return Normalizer(init=init, update=update, normalize=normalize, std=std)


class InputStats(NamedTuple):
    """Statistics of the two inputs of the actor and critic."""

    obs: RunningStats  # of obs["observation"]
    goal: RunningStats  # of the (relabelled) goals


class InputNormalizer(NamedTuple):
    """Observation and goal normalisers (see :func:`make_input_normalizer`)."""

    init: Callable[[], InputStats]
    update: Callable[..., InputStats]  # (stats, obs (N, o), goal (N, g), weight (N,) | None)
    normalize: Callable[[InputStats, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]


def make_input_normalizer(
    obs_size: int,
    goal_size: int,
    *,
    eps: float = 0.01,
    clip_range: float = 5.0,
    clip_raw: float = 200.0,
    axis_name: AxisName = None,
) -> InputNormalizer:
    """Separate observation and goal normalisers, as the reference's ``o_stats``/``g_stats``.

    ``axis_name``: see :func:`make_normalizer`.
    """
    kw = dict(eps=eps, clip_range=clip_range, clip_raw=clip_raw, axis_name=axis_name)
    obs_norm = make_normalizer(obs_size, **kw)
    goal_norm = make_normalizer(goal_size, **kw)

    def init() -> InputStats:
        return InputStats(obs=obs_norm.init(), goal=goal_norm.init())

    def update(
        stats: InputStats, obs: jax.Array, goal: jax.Array, weight: jax.Array | None = None
    ) -> InputStats:
        return InputStats(
            obs=obs_norm.update(stats.obs, obs, weight),
            goal=goal_norm.update(stats.goal, goal, weight),
        )

    def normalize(stats: InputStats, obs: jax.Array, goal: jax.Array):
        return obs_norm.normalize(stats.obs, obs), goal_norm.normalize(stats.goal, goal)

    return InputNormalizer(init=init, update=update, normalize=normalize)
