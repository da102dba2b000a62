"""Helpers shared by the prioritised samplers: validation, proportional draws, task tables.

Proportional draws use the inverse CDF (``cumsum`` + ``searchsorted``) rather than a sum
tree: it is exact up to float32 rounding of the running sum, costs O(N) parallel work plus
O(B log N) for the search per batch, has no sequential tree walk (which under XLA would be
``log N`` dependent gathers) and no tree to keep consistent under duplicate scatter
updates. On an accelerator the O(N) scan over N = 1e6 priorities is a few microseconds.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from jaxher.replay import BufferState

__all__ = [
    "check_choice",
    "check_int",
    "check_real",
    "keep_state_on_add",
    "options_for",
    "sample_proportional",
    "stored_mask",
    "update_counter_init",
]


def check_real(
    owner: str,
    name: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    allow_none: bool = False,
) -> None:
    """Raises ValueError unless ``value`` is a finite real in the stated interval."""
    if value is None and allow_none:
        return
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    allowed = (
        f"a number in {left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
    )
    if allow_none:
        allowed += " or None"
    ok = (
        isinstance(value, numbers.Real)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and (lo is None or (value > lo if lo_open else value >= lo))
        and (hi is None or (value < hi if hi_open else value <= hi))
    )
    if not ok:
        raise ValueError(f"{owner}.{name} must be {allowed}, got {value!r}")


def check_int(owner: str, name: str, value: Any, *, lo: int, allow_none: bool = False) -> None:
    """Raises ValueError unless ``value`` is a Python int >= ``lo`` (or None if allowed)."""
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        extra = " or None" if allow_none else ""
        raise ValueError(f"{owner}.{name} must be an int >= {lo}{extra}, got {value!r}")


def check_choice(owner: str, name: str, value: Any, allowed: Sequence[Any]) -> None:
    """Raises ValueError unless ``value`` is one of ``allowed``, of the same type (``1`` is
    not ``True``)."""
    if not any(type(value) is type(a) and value == a for a in allowed):
        raise ValueError(
            f"{owner}.{name} must be one of {', '.join(map(repr, allowed))}, got {value!r}"
        )


def stored_mask(buffer: BufferState) -> jax.Array:
    """(capacity_episodes,) bool, True for the stored rows ``[0, size)``."""
    return jnp.arange(buffer.inserted.shape[0]) < buffer.size


def sample_proportional(
    key: jax.Array, weights: jax.Array, mask: jax.Array, shape: tuple[int, ...]
) -> tuple[jax.Array, jax.Array]:
    """Draws indices with probability ``weights[i] / sum(weights[mask])``, with replacement.

    Entries outside ``mask`` are never drawn. When no masked entry has a positive, finite
    weight (e.g. every stored trajectory has zero diversity, where the DTGSH reference
    divides 0 by 0), the draw is uniform over ``mask`` instead. An empty mask gives index 0.

    Args:
      key: PRNG key.
      weights: (N,) non-negative weights.
      mask: (N,) bool, the drawable entries.
      shape: static shape of the draw.

    Returns:
      ``(idx, prob)``: int32 indices of ``shape`` and their probabilities (float32), the
      ones actually used (after the uniform fallback).
    """
    w = jnp.where(mask & jnp.isfinite(weights), jnp.maximum(weights, 0.0), 0.0)
    w = w.astype(jnp.float32)
    total = w.sum()
    w = jnp.where(total > 0, w, mask.astype(jnp.float32))
    cdf = jnp.cumsum(w)
    total = cdf[-1]
    u = jax.random.uniform(key, shape) * total
    # side="right": u in [cdf[i-1], cdf[i]) -> i; zero-weight entries have empty intervals.
    idx = jnp.searchsorted(cdf, u, side="right")
    idx = jnp.minimum(idx, w.shape[0] - 1)
    # float rounding can land on a trailing zero-weight entry: step back to the last
    # positive one (its cdf equals the total).
    last = jnp.argmax(cdf >= total)
    idx = jnp.where(w[idx] > 0, idx, last).astype(jnp.int32)
    prob = w[idx] / jnp.maximum(total, jnp.finfo(jnp.float32).tiny)
    return idx, prob


def options_for(table: Mapping[str, Mapping[str, Any]], env_name: str) -> dict[str, Any]:
    """Sampler options of ``table`` for an env name (``"FetchPush-v1"`` -> ``"FetchPush"``).

    The version suffix is ignored; unknown tasks get ``{}`` (the sampler's defaults).
    """
    if not isinstance(env_name, str):
        raise ValueError(f"env_name must be a str, got {env_name!r}")
    base = env_name.split("-v")[0] if "-v" in env_name else env_name
    return dict(table.get(base, {}))


def counter_sample_ahead(sample):
    """``Sampler.sample_ahead`` of a sampler whose ``update`` only adds 1 to
    ``num_updates``: step i's batch is ``sample`` with the counter i steps on.

    Args:
      sample: the sampler's ``sample(key, buffer_state, sampler_state, batch_size)``.

    Returns:
      ``sample_ahead(keys, buffer_state, sampler_state, batch_size)``: keys (C,), the
      batches stacked on a leading (C,) axis (vmapped; the buffer and every other field
      of the state are shared, not copied).
    """

    def sample_ahead(keys, buffer: BufferState, state, batch_size: int):
        steps = state.num_updates + jnp.arange(keys.shape[0], dtype=state.num_updates.dtype)

        def one(key, num_updates):
            return sample(key, buffer, state._replace(num_updates=num_updates), batch_size)

        return jax.vmap(one)(keys, steps)

    return sample_ahead


def update_counter_init(state_cls):
    """``init`` of a sampler whose only state is its update counter ``num_updates``."""

    def init(spec):
        del spec
        return state_cls(num_updates=jnp.zeros((), jnp.int32))

    return init


def keep_state_on_add(state, buffer: BufferState, slots: jax.Array, episodes):
    """``on_add`` of a sampler whose state does not depend on the stored episodes."""
    del buffer, slots, episodes
    return state
