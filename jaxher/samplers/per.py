"""PER: proportional prioritised replay (Schaul et al., ICLR 2016) over HER transitions.

"Prioritized Experience Replay", Sec. 3.3 (proportional variant) and 3.4 (importance
sampling), applied to the transitions of the episode buffer:

- one priority ``p_i`` per stored transition slot ``(episode, t)``; new transitions get
  the current maximum priority (1 before any update);
- ``P(i) = p_i^alpha / sum_k p_k^alpha`` [PER, Eq. 1]; the goal of the drawn transition
  is then relabelled with the configured strategy, as the ``her`` sampler;
- importance weights ``w_i = (N P(i))^-beta / max_j w_j`` over the batch [PER, Sec. 3.4],
  N the number of stored transitions; beta annealed linearly from ``beta0`` to 1 over
  ``beta_steps`` sampler steps, counted in ``update`` (the learner calls it once per
  ``sample``; a user who samples without updating keeps beta fixed);
- ``update`` sets the priorities of the batch's transitions to ``|td| + eps``.

The priority belongs to the transition slot, not to the (transition, goal) pair: every
relabelled goal of a transition shares its priority, as in the usual PER + HER
combinations. Draws use the inverse CDF over the E * T priorities (``cumsum`` +
``searchsorted``, :func:`jaxher.samplers._common.sample_proportional`) instead of a sum
tree: exact, O(E T) parallel work per batch and O(B) scatter per update. Duplicate
transitions in a batch write one of their TD errors (the scatter's choice).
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
from jaxher.types import Batch, Episode

__all__ = ["TASK_DEFAULTS", "PERConfig", "PERState", "make_per_sampler", "options_for"]

TASK_DEFAULTS: dict[str, dict[str, object]] = {}  # PER has no per-task settings


@dataclasses.dataclass(frozen=True)
class PERConfig:
    """PER hyperparameters (Schaul et al. 2016, proportional variant: alpha 0.6, beta0 0.4).

    Attributes:
      alpha: priority exponent, 0 gives uniform sampling.
      beta0: initial importance-sampling exponent, annealed linearly to 1.
      beta_steps: sampler steps (``update`` calls) over which beta reaches 1.
      eps: added to ``|td|`` so that no transition gets priority 0.
    """

    alpha: float = 0.6
    beta0: float = 0.4
    beta_steps: int = 100_000
    eps: float = 1e-6

    def __post_init__(self):
        _common.check_real("per", "alpha", self.alpha, lo=0)
        _common.check_real("per", "beta0", self.beta0, lo=0, hi=1)
        _common.check_int("per", "beta_steps", self.beta_steps, lo=1)
        _common.check_real("per", "eps", self.eps, lo=0, lo_open=True)


def options_for(env_name: str) -> dict[str, object]:
    """PER options for ``env_name``: always {} (no per-task table)."""
    return _common.options_for(TASK_DEFAULTS, env_name)


class PERState(NamedTuple):
    """Transition priorities and the annealing counter."""

    priority: jax.Array  # (capacity_episodes, T) float32, p_i (raw, before the exponent)
    max_priority: jax.Array  # () float32, largest priority ever written
    num_updates: jax.Array  # () int32, gradient steps seen (anneals beta)


def annealed_beta(beta0: float, beta_steps: int, num_updates: jax.Array) -> jax.Array:
    """Linear schedule ``beta0 + (1 - beta0) min(1, num_updates / beta_steps)``."""
    frac = jnp.minimum(num_updates.astype(jnp.float32) / beta_steps, 1.0)
    return beta0 + (1.0 - beta0) * frac


def make_per_sampler(
    *,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
    strategy: str = "future",
    replay_k: float = 4.0,
    alpha: float = PERConfig.alpha,
    beta0: float = PERConfig.beta0,
    beta_steps: int = PERConfig.beta_steps,
    eps: float = PERConfig.eps,
) -> Sampler:
    """PER sampler (see the module docstring); options are :class:`PERConfig`'s fields."""
    cfg = PERConfig(alpha, beta0, beta_steps, eps)
    relabel_p = her.relabel_probability(strategy, replay_k)

    def init(spec: BufferSpec) -> PERState:
        return PERState(
            priority=jnp.zeros((spec.capacity_episodes, spec.episode_length), jnp.float32),
            max_priority=jnp.ones((), jnp.float32),
            num_updates=jnp.zeros((), jnp.int32),
        )

    def on_add(
        state: PERState, buffer: BufferState, slots: jax.Array, episodes: Episode
    ) -> PERState:
        del buffer, episodes
        rows = jnp.broadcast_to(state.max_priority, (slots.shape[0], state.priority.shape[1]))
        return state._replace(priority=state.priority.at[slots].set(rows, mode="drop"))

    def sample(key: jax.Array, buffer: BufferState, state: PERState, batch_size: int) -> Batch:
        eps = buffer.episodes
        T = state.priority.shape[1]
        k_idx, k_rand, k_goal = jax.random.split(key, 3)
        mask = jnp.repeat(_common.stored_mask(buffer), T)
        flat, prob = _common.sample_proportional(
            k_idx, jnp.power(state.priority.reshape(-1), cfg.alpha), mask, (batch_size,)
        )
        episode_idx, t_idx = flat // T, flat % T
        random_idx = jax.random.randint(k_rand, (batch_size,), 0, buffer.size, jnp.int32)
        goal = her.relabel(k_goal, strategy, relabel_p, episode_idx, t_idx, T, random_idx)
        beta = annealed_beta(cfg.beta0, cfg.beta_steps, state.num_updates)
        n = (buffer.size * T).astype(jnp.float32)
        # log space: (N P)^-beta over- / underflows for tiny P and large N otherwise
        log_w = -beta * (jnp.log(n) + jnp.log(prob))
        weight = jnp.exp(log_w - log_w.max())
        return her.gather(eps, episode_idx, t_idx, goal, compute_reward, weight)

    def update(state: PERState, batch: Batch, td_error: jax.Array) -> PERState:
        if td_error.shape != batch.t_idx.shape:
            raise ValueError(f"td_error has shape {td_error.shape}, expected {batch.t_idx.shape}")
        new = jnp.abs(td_error).astype(jnp.float32) + cfg.eps
        return PERState(
            priority=state.priority.at[batch.episode_idx, batch.t_idx].set(new),
            max_priority=jnp.maximum(state.max_priority, new.max()),
            num_updates=state.num_updates + 1,
        )

    return Sampler(init=init, on_add=on_add, sample=sample, update=update)
