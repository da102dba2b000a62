"""On-device ring buffer of whole episodes.

The buffer stores :class:`jaxher.types.Episode` rows in preallocated arrays with a leading
``capacity_episodes`` axis. :func:`make_episode_buffer` returns pure functions: ``init``
allocates the state, ``add`` scatters a batch of episodes into it. Sampling is the job of
the samplers (:mod:`jaxher.samplers`), which read ``BufferState.episodes`` directly.

``add`` writes only the rows it is given (a scatter with ``mode="drop"``), so under a jit
that donates the state, or inside a ``lax.scan`` that carries it, XLA updates the buffer in
place instead of copying it.

Slots ``[0, size)`` always hold stored episodes: both replacement rules fill the buffer in
order until it is full.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp

from jaxher.types import Episode

__all__ = [
    "REPLACEMENTS",
    "BufferSpec",
    "BufferState",
    "EpisodeBuffer",
    "make_episode_buffer",
]

REPLACEMENTS = ("fifo", "random")


class BufferSpec(NamedTuple):
    """Static sizes of an episode buffer (Python ints)."""

    capacity_episodes: int
    episode_length: int  # T
    obs_size: int
    goal_size: int
    action_size: int


class BufferState(NamedTuple):
    """Contents of the buffer; rows ``[0, size)`` are valid."""

    episodes: Episode  # every field with leading axis capacity_episodes
    inserted: jax.Array  # (capacity_episodes,) int32, insertion number of each row, -1 if empty
    size: jax.Array  # () int32, number of valid rows
    total: jax.Array  # () int32, episodes ever stored (the next insertion number)


class AddFn(Protocol):
    def __call__(
        self,
        state: BufferState,
        episodes: Episode,
        key: jax.Array,
        valid: jax.Array | None = None,
    ) -> tuple[BufferState, jax.Array]: ...


class EpisodeBuffer(NamedTuple):
    """Pure functions of an episode buffer (see :func:`make_episode_buffer`)."""

    spec: BufferSpec
    init: Callable[[], BufferState]
    add: AddFn  # (state, episodes, key, valid=None) -> (state, slots)


def _episode_shapes(spec: BufferSpec, n: int) -> Episode:
    t = spec.episode_length
    return Episode(
        obs=(n, t + 1, spec.obs_size),
        achieved_goal=(n, t + 1, spec.goal_size),
        desired_goal=(n, spec.goal_size),
        action=(n, t, spec.action_size),
        success=(n,),
    )


def check_episodes(spec: BufferSpec, episodes: Episode) -> int:
    """Checks the static shapes of a batch of episodes; returns the batch size N.

    Raises:
      ValueError: naming the first field whose shape differs from the expected one.
    """
    if not isinstance(episodes, Episode):
        raise ValueError(f"expected a jaxher.types.Episode, got {type(episodes).__name__}")
    if episodes.success.ndim != 1:
        raise ValueError(f"episodes.success has shape {episodes.success.shape}, expected (N,)")
    n = episodes.success.shape[0]
    for name, want, x in zip(Episode._fields, _episode_shapes(spec, n), episodes, strict=True):
        if tuple(x.shape) != want:
            raise ValueError(f"episodes.{name} has shape {tuple(x.shape)}, expected {want}")
    return n


def make_episode_buffer(
    *,
    capacity: int,
    episode_length: int,
    obs_size: int,
    goal_size: int,
    action_size: int,
    replacement: str = "fifo",
) -> EpisodeBuffer:
    """Builds a ring buffer of whole episodes (the replay of Andrychowicz et al., 2017, Alg. 1).

    Args:
      capacity: size in *transitions*, as in the reference (``buffer_size`` 1e6); the buffer
        holds ``capacity // episode_length`` episodes.
      episode_length: T, transitions per episode.
      obs_size, goal_size, action_size: sizes of one observation, goal and action.
      replacement: what ``add`` overwrites once the buffer is full. ``"fifo"``: the oldest
        episodes. ``"random"``: uniformly random stored episodes, as the reference's
        ``ReplayBuffer._get_storage_idx``; unlike the reference (which draws with replacement,
        so two new episodes may land in one slot), the slots of one ``add`` are distinct so
        that each new episode is stored and samplers can score every returned slot.

    Returns:
      An :class:`EpisodeBuffer`. ``add(state, episodes, key, valid=None)`` stores the
      episodes whose ``valid`` flag is set (all when None) and returns the new state and the
      slot of each episode, ``capacity_episodes`` for the ones not stored. ``key`` is used by
      ``"random"`` replacement only.

    Raises:
      ValueError: for non-positive sizes, fewer than one episode of capacity or an unknown
        replacement rule.
    """
    for name, value in (
        ("capacity", capacity),
        ("episode_length", episode_length),
        ("obs_size", obs_size),
        ("goal_size", goal_size),
        ("action_size", action_size),
    ):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    if replacement not in REPLACEMENTS:
        raise ValueError(f"unknown replacement {replacement!r}; allowed: {', '.join(REPLACEMENTS)}")
    capacity_episodes = capacity // episode_length
    if capacity_episodes < 1:
        raise ValueError(
            f"capacity {capacity} transitions holds no episode of {episode_length} steps; "
            f"need capacity >= {episode_length}"
        )
    spec = BufferSpec(capacity_episodes, episode_length, obs_size, goal_size, action_size)

    def init() -> BufferState:
        shapes = _episode_shapes(spec, capacity_episodes)
        return BufferState(
            episodes=Episode(*(jnp.zeros(s, jnp.float32) for s in shapes)),
            inserted=jnp.full((capacity_episodes,), -1, jnp.int32),
            size=jnp.zeros((), jnp.int32),
            total=jnp.zeros((), jnp.int32),
        )

    def slots_for(state: BufferState, valid: jax.Array, key: jax.Array) -> jax.Array:
        n = valid.shape[0]
        rank = jnp.cumsum(valid.astype(jnp.int32)) - 1  # order among the valid episodes
        if replacement == "fifo":
            slots = (state.total + rank) % capacity_episodes
        else:
            position = state.size + rank  # where the episode goes while the buffer fills
            # n distinct stored rows in random order: unfilled rows get key 2 > any uniform,
            # so they come last. Overflowing episodes number at most n_valid <= size_old
            # whenever size_old + n_valid > capacity, so they only ever take stored rows.
            u = jax.random.uniform(key, (capacity_episodes,))
            u = jnp.where(jnp.arange(capacity_episodes) < state.size, u, 2.0)
            _, candidates = jax.lax.top_k(-u, n)
            overflow = jnp.clip(position - capacity_episodes, 0, n - 1)
            slots = jnp.where(position < capacity_episodes, position, candidates[overflow])
        return jnp.where(valid, slots, capacity_episodes).astype(jnp.int32)

    def add(
        state: BufferState,
        episodes: Episode,
        key: jax.Array,
        valid: jax.Array | None = None,
    ) -> tuple[BufferState, jax.Array]:
        n = check_episodes(spec, episodes)
        if n > capacity_episodes:
            raise ValueError(
                f"cannot add {n} episodes at once to a buffer of {capacity_episodes} episodes"
            )
        if valid is None:
            valid = jnp.ones((n,), bool)
        elif valid.shape != (n,):
            raise ValueError(f"valid has shape {valid.shape}, expected {(n,)}")
        valid = valid.astype(bool)
        slots = slots_for(state, valid, key)
        number = state.total + jnp.cumsum(valid.astype(jnp.int32)) - 1
        stored = jax.tree.map(
            lambda buf, x: buf.at[slots].set(x.astype(buf.dtype), mode="drop"),
            state.episodes,
            episodes,
        )
        n_valid = valid.sum(dtype=jnp.int32)
        return (
            BufferState(
                episodes=stored,
                inserted=state.inserted.at[slots].set(number, mode="drop"),
                size=jnp.minimum(state.size + n_valid, capacity_episodes),
                total=state.total + n_valid,
            ),
            slots,
        )

    return EpisodeBuffer(spec=spec, init=init, add=add)
