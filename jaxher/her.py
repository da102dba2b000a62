"""Hindsight goal relabelling (Andrychowicz et al., 2017, "Hindsight Experience Replay").

Relabelling is split into two pure steps so that every sampler can reuse it:

1. :func:`relabel` decides, per transition ``(episode e, time t)``, whether the goal is
   replaced and by which achieved goal ``ag[e', t']`` (indices only);
2. :func:`gather` reads the transitions and goals from the stored episodes and recomputes
   the reward with the env's own ``compute_reward(ag[e, t + 1], g)``.

Strategies (HER paper, Sec. 4.5; ``future`` as in baselines ``her_sampler.py`` at b71152e):

- ``future``: ``t' = t + 1 + floor(U * (T - t))`` with ``U ~ U[0, 1)``, an index in
  ``t + 1 .. T`` of the same episode;
- ``final``: ``t' = T``, the episode's last achieved goal;
- ``episode``: ``t'`` uniform in ``0 .. T`` of the same episode;
- ``random``: a goal achieved anywhere in the buffer: ``e'`` uniform among the stored
  episodes (drawn by the caller), ``t'`` uniform in ``0 .. T``;
- ``none``: never relabel (plain DDPG).

Each transition is relabelled with probability ``1 - 1 / (1 + replay_k)`` (the reference's
``future_p``; 0.8 for ``replay_k = 4``), for every strategy but ``none``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxher.types import Batch, Episode

__all__ = [
    "STRATEGIES",
    "GoalIndex",
    "check_strategy",
    "gather",
    "relabel",
    "relabel_probability",
    "sample_transitions",
]

STRATEGIES = ("future", "final", "episode", "random", "none")


class GoalIndex(NamedTuple):
    """Where each transition's goal comes from."""

    episode_idx: jax.Array  # (B,) int32, episode of the goal (the transition's own if not random)
    t_idx: jax.Array  # (B,) int32, index in [0, T] of the achieved goal
    relabelled: jax.Array  # (B,) bool, False: keep the episode's desired goal


def check_strategy(strategy: str) -> str:
    """Returns ``strategy`` if it is known; raises ValueError listing the allowed ones."""
    if strategy not in STRATEGIES:
        raise ValueError(
            f"unknown relabelling strategy {strategy!r}; allowed: {', '.join(STRATEGIES)}"
        )
    return strategy


def relabel_probability(strategy: str, replay_k: float) -> float:
    """Probability of relabelling a transition: ``1 - 1 / (1 + replay_k)``, 0 for ``none``.

    Args:
      strategy: one of :data:`STRATEGIES`.
      replay_k: ratio of hindsight to original goals (HER paper, Sec. 4.5: k = 4).

    Raises:
      ValueError: for an unknown strategy or a negative ``replay_k``.
    """
    check_strategy(strategy)
    if isinstance(replay_k, bool) or not isinstance(replay_k, int | float) or replay_k < 0:
        raise ValueError(f"replay_k must be a number >= 0, got {replay_k!r}")
    if strategy == "none":
        return 0.0
    return 1.0 - 1.0 / (1.0 + replay_k)


def relabel(
    key: jax.Array,
    strategy: str,
    relabel_p: float | jax.Array,
    episode_idx: jax.Array,
    t_idx: jax.Array,
    episode_length: int,
    random_episode_idx: jax.Array | None = None,
) -> GoalIndex:
    """Chooses the hindsight goal of each transition (indices only).

    Args:
      key: PRNG key.
      strategy: one of :data:`STRATEGIES` (static).
      relabel_p: probability of replacing the goal (see :func:`relabel_probability`).
      episode_idx: (B,) int32 episodes of the transitions.
      t_idx: (B,) int32 time steps in ``[0, T - 1]``.
      episode_length: T (static).
      random_episode_idx: (B,) int32 episodes to take the goal from for ``random``,
        drawn by the caller from the episodes it samples from (ignored otherwise).

    Returns:
      A :class:`GoalIndex`. For ``future`` the goal index lies in ``t + 1 .. T``.
    """
    check_strategy(strategy)
    if episode_idx.shape != t_idx.shape or episode_idx.ndim != 1:
        raise ValueError(
            f"episode_idx and t_idx must both have shape (B,), got {episode_idx.shape} and "
            f"{t_idx.shape}"
        )
    if strategy == "random" and (
        random_episode_idx is None or random_episode_idx.shape != episode_idx.shape
    ):
        got = None if random_episode_idx is None else random_episode_idx.shape
        raise ValueError(
            f"strategy 'random' needs random_episode_idx of shape {episode_idx.shape}, got {got}"
        )
    shape = t_idx.shape
    k_her, k_t = jax.random.split(key)
    t_idx = t_idx.astype(jnp.int32)
    T = episode_length
    if strategy == "none":
        return GoalIndex(episode_idx, t_idx + 1, jnp.zeros(shape, bool))
    if strategy == "future":
        # floor(U (T - t)) is at most T - t - 1 in exact arithmetic; the minimum guards
        # against float32 rounding U (T - t) up to T - t.
        offset = jnp.floor(jax.random.uniform(k_t, shape) * (T - t_idx)).astype(jnp.int32)
        goal_t = t_idx + 1 + jnp.minimum(offset, T - t_idx - 1)
    elif strategy == "final":
        goal_t = jnp.full(shape, T, jnp.int32)
    else:  # episode, random
        goal_t = jax.random.randint(k_t, shape, 0, T + 1, jnp.int32)
    goal_episode = random_episode_idx if strategy == "random" else episode_idx
    relabelled = jax.random.uniform(k_her, shape) < relabel_p
    return GoalIndex(goal_episode.astype(jnp.int32), goal_t, relabelled)


def gather(
    episodes: Episode,
    episode_idx: jax.Array,
    t_idx: jax.Array,
    goal: GoalIndex,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
    weight: jax.Array | None = None,
) -> Batch:
    """Reads transitions ``(e, t)`` and their goals; recomputes the reward.

    The reward is ``compute_reward(ag[e, t + 1], g)`` (baselines ``her_sampler.py``), with
    ``g = ag[goal.episode_idx, goal.t_idx]`` where relabelled, else the desired goal.

    Args:
      episodes: stored episodes, leading axis E.
      episode_idx, t_idx: (B,) int32 transitions to read.
      goal: their goal indices, from :func:`relabel`.
      compute_reward: the env's vectorised ``compute_reward(achieved_goal, desired_goal)``.
      weight: (B,) importance weights; ones when None.

    Returns:
      The :class:`jaxher.types.Batch`.
    """
    desired = jnp.where(
        goal.relabelled[:, None],
        episodes.achieved_goal[goal.episode_idx, goal.t_idx],
        episodes.desired_goal[episode_idx],
    )
    next_ag = episodes.achieved_goal[episode_idx, t_idx + 1]
    if weight is None:
        weight = jnp.ones(t_idx.shape, jnp.float32)
    return Batch(
        obs=episodes.obs[episode_idx, t_idx],
        achieved_goal=episodes.achieved_goal[episode_idx, t_idx],
        desired_goal=desired,
        action=episodes.action[episode_idx, t_idx],
        reward=compute_reward(next_ag, desired).astype(jnp.float32),
        next_obs=episodes.obs[episode_idx, t_idx + 1],
        next_achieved_goal=next_ag,
        weight=weight,
        episode_idx=episode_idx.astype(jnp.int32),
        t_idx=t_idx.astype(jnp.int32),
        goal_episode_idx=goal.episode_idx,
        goal_t_idx=goal.t_idx,
        relabelled=goal.relabelled,
    )


def sample_transitions(
    key: jax.Array,
    episodes: Episode,
    num_episodes: jax.Array | int,
    batch_size: int,
    strategy: str,
    relabel_p: float,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
) -> Batch:
    """Uniform HER sample: episodes uniform in ``[0, num_episodes)``, ``t ~ U{0..T-1}``.

    This is the reference's ``sample_her_transitions`` (baselines ``her_sampler.py``): used
    by the ``her`` sampler on the buffer and by the learner on each new batch of episodes
    to update the normaliser.
    """
    T = episodes.action.shape[1]
    k_ep, k_t, k_rand, k_goal = jax.random.split(key, 4)
    episode_idx = jax.random.randint(k_ep, (batch_size,), 0, num_episodes, jnp.int32)
    t_idx = jax.random.randint(k_t, (batch_size,), 0, T, jnp.int32)
    random_idx = jax.random.randint(k_rand, (batch_size,), 0, num_episodes, jnp.int32)
    goal = relabel(k_goal, strategy, relabel_p, episode_idx, t_idx, T, random_idx)
    return gather(episodes, episode_idx, t_idx, goal, compute_reward)
