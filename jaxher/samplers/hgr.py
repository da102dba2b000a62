"""HGR: hindsight goal ranking (Luu & Yoo, 2021), prioritised (state, future goal) pairs.

"Hindsight Goal Ranking on Replay Buffer for Sparse Reward Environments" (IEEE Access
2021), the authors' code thanhkaist/hindsight_goal_ranking ("the reference" below):

- within an episode every pair (state i in 0..T-1, future goal j in i+1..T) has a
  priority ``p_ij = |delta_ij|``; it is drawn with probability proportional to
  ``p_ij^alpha'`` among the episode's ``L = T (T + 1) / 2`` pairs;
- the episode's priority is the mean of its raw pair priorities, and episodes are drawn
  with probability proportional to ``mean^alpha`` (the reference's sum tree);
- new episodes get the current maximum priority on every pair (1 before any update);
  ``update`` writes ``|delta| + 1e-6`` for the batch's pairs and refreshes their
  episodes' means;
- importance weights ``w = (P_ep N)^-beta (P_pair L)^-beta'`` normalised by the batch
  maximum, N the number of stored episodes, beta annealed linearly from ``beta0`` to 1
  over ``beta_steps`` updates (``beta'`` the same annealed beta unless ``beta_pair`` is
  set).

With probability ``relabel_p = 1 - 1 / (1 + replay_k)`` the drawn pair's goal j replaces
the desired goal (the reference's ``future_p``); otherwise the transition i keeps its
episode's desired goal and its TD error does not update any pair (it measures no pair).
Strategies: ``"future"`` (the pairs are future goals by definition) or ``"none"``.

Memory: the pair priorities are a dense (E, T, T) float32 array (only j >= i of the goal
index j - 1 is used): 4 E T^2 bytes, e.g. 200 MB for the Fetch buffer (E = 20,000,
T = 50) and 400 MB for Hand (E = 10,000, T = 100). Each batch reads B T^2 priorities to
draw the pairs and to refresh the episode means.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxher import her
from jaxher.replay import BufferSpec, BufferState
from jaxher.samplers import _common
from jaxher.samplers.base import Sampler
from jaxher.samplers.per import annealed_beta
from jaxher.types import Batch, Episode

__all__ = ["TASK_DEFAULTS", "HGRConfig", "HGRState", "make_hgr_sampler", "options_for"]

STRATEGIES = ("future", "none")

# alpha / beta0 / alpha' of the reference's per-task table.
TASK_DEFAULTS: dict[str, dict[str, object]] = {
    "FetchPush": {"alpha": 0.8, "beta0": 0.5, "alpha_pair": 0.0},
    "HandManipulatePenRotate": {"alpha": 0.7, "beta0": 0.5, "alpha_pair": 0.7},
}


@dataclasses.dataclass(frozen=True)
class HGRConfig:
    """HGR hyperparameters (reference defaults for the tasks not in :data:`TASK_DEFAULTS`).

    Attributes:
      alpha: episode priority exponent.
      beta0: initial importance exponent, annealed linearly to 1.
      alpha_pair: pair (goal) priority exponent alpha'.
      beta_pair: pair importance exponent beta'; None: the annealed beta.
      beta_steps: updates over which beta reaches 1.
      eps: added to ``|delta|`` in updates (1e-6).
    """

    alpha: float = 0.6
    beta0: float = 0.4
    alpha_pair: float = 0.6
    beta_pair: float | None = None
    beta_steps: int = 100_000
    eps: float = 1e-6

    def __post_init__(self):
        o = "hgr"
        _common.check_real(o, "alpha", self.alpha, lo=0)
        _common.check_real(o, "beta0", self.beta0, lo=0, hi=1)
        _common.check_real(o, "alpha_pair", self.alpha_pair, lo=0)
        _common.check_real(o, "beta_pair", self.beta_pair, lo=0, hi=1, allow_none=True)
        _common.check_int(o, "beta_steps", self.beta_steps, lo=1)
        _common.check_real(o, "eps", self.eps, lo=0, lo_open=True)


def options_for(env_name: str) -> dict[str, object]:
    """The reference's HGR options for ``env_name`` (e.g. ``"FetchPush-v1"``), else {}."""
    return _common.options_for(TASK_DEFAULTS, env_name)


class HGRState(NamedTuple):
    """Pair and episode priorities."""

    pair_priority: jax.Array  # (capacity_episodes, T, T) float32, [e, i, j - 1], j > i
    episode_priority: jax.Array  # (capacity_episodes,) float32, mean of the valid pairs
    max_priority: jax.Array  # () float32, largest priority ever written
    num_updates: jax.Array  # () int32, gradient steps seen (anneals beta)


def pair_mask(horizon: int) -> jax.Array:
    """(T, T) bool, True where goal index j = column + 1 is a future goal of state i = row."""
    i = jnp.arange(horizon)
    return i[None, :] >= i[:, None]


def make_hgr_sampler(
    *,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
    strategy: str = "future",
    replay_k: float = 4.0,
    alpha: float = HGRConfig.alpha,
    beta0: float = HGRConfig.beta0,
    alpha_pair: float = HGRConfig.alpha_pair,
    beta_pair: float | None = HGRConfig.beta_pair,
    beta_steps: int = HGRConfig.beta_steps,
    eps: float = HGRConfig.eps,
) -> Sampler:
    """HGR sampler (see the module docstring); options are :class:`HGRConfig`'s fields.

    Raises:
      ValueError: for a bad option or a strategy other than ``future`` / ``none``.
    """
    cfg = HGRConfig(alpha, beta0, alpha_pair, beta_pair, beta_steps, eps)
    relabel_p = her.relabel_probability(strategy, replay_k)
    _common.check_choice("hgr", "strategy", strategy, STRATEGIES)

    def init(spec: BufferSpec) -> HGRState:
        E, T = spec.capacity_episodes, spec.episode_length
        return HGRState(
            pair_priority=jnp.zeros((E, T, T), jnp.float32),
            episode_priority=jnp.zeros((E,), jnp.float32),
            max_priority=jnp.ones((), jnp.float32),
            num_updates=jnp.zeros((), jnp.int32),
        )

    def on_add(
        state: HGRState, buffer: BufferState, slots: jax.Array, episodes: Episode
    ) -> HGRState:
        del buffer, episodes
        T = state.pair_priority.shape[1]
        rows = jnp.where(pair_mask(T), state.max_priority, 0.0)
        rows = jnp.broadcast_to(rows, (slots.shape[0], T, T))
        mean = jnp.broadcast_to(state.max_priority, slots.shape)
        return state._replace(
            pair_priority=state.pair_priority.at[slots].set(rows, mode="drop"),
            episode_priority=state.episode_priority.at[slots].set(mean, mode="drop"),
        )

    def sample(key: jax.Array, buffer: BufferState, state: HGRState, batch_size: int) -> Batch:
        eps_ = buffer.episodes
        T = state.pair_priority.shape[1]
        num_pairs = T * (T + 1) // 2
        k_ep, k_pair, k_goal = jax.random.split(key, 3)
        mask = _common.stored_mask(buffer)
        episode_idx, p_ep = _common.sample_proportional(
            k_ep, jnp.power(state.episode_priority, cfg.alpha), mask, (batch_size,)
        )
        valid = pair_mask(T).reshape(-1)

        def draw_pair(k, row):
            idx, p = _common.sample_proportional(
                k, jnp.power(row.reshape(-1), cfg.alpha_pair), valid, (1,)
            )
            return idx[0], p[0]

        flat, p_pair = jax.vmap(draw_pair)(
            jax.random.split(k_pair, batch_size), state.pair_priority[episode_idx]
        )
        t_idx, goal_t = flat // T, flat % T + 1
        relabelled = jax.random.uniform(k_goal, (batch_size,)) < relabel_p
        goal = her.GoalIndex(episode_idx, goal_t.astype(jnp.int32), relabelled)
        beta = annealed_beta(cfg.beta0, cfg.beta_steps, state.num_updates)
        beta_p = beta if cfg.beta_pair is None else cfg.beta_pair
        n = buffer.size.astype(jnp.float32)
        log_w = -beta * (jnp.log(n) + jnp.log(p_ep)) - beta_p * (
            jnp.log(float(num_pairs)) + jnp.log(p_pair)
        )
        weight = jnp.exp(log_w - log_w.max())
        return her.gather(eps_, episode_idx, t_idx, goal, compute_reward, weight)

    def update(state: HGRState, batch: Batch, td_error: jax.Array) -> HGRState:
        if td_error.shape != batch.t_idx.shape:
            raise ValueError(f"td_error has shape {td_error.shape}, expected {batch.t_idx.shape}")
        E, T = state.pair_priority.shape[:2]
        new = jnp.abs(td_error).astype(jnp.float32) + cfg.eps
        # only relabelled transitions measured a (state, future goal) pair
        rows = jnp.where(batch.relabelled, batch.episode_idx, E)
        pairs = state.pair_priority.at[rows, batch.t_idx, batch.goal_t_idx - 1].set(
            new, mode="drop"
        )
        mask = pair_mask(T)
        means = jnp.sum(pairs[batch.episode_idx] * mask, axis=(1, 2)) / mask.sum()
        return HGRState(
            pair_priority=pairs,
            episode_priority=state.episode_priority.at[rows].set(means, mode="drop"),
            max_priority=jnp.maximum(
                state.max_priority, jnp.max(jnp.where(batch.relabelled, new, 0.0))
            ),
            num_updates=state.num_updates + 1,
        )

    return Sampler(init=init, on_add=on_add, sample=sample, update=update)
