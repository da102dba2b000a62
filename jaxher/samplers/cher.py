"""CHER: curriculum-guided hindsight experience replay (Fang et al., NeurIPS 2019).

"Curriculum-guided Hindsight Experience Replay", the authors' code mengf1/CHER ("the
reference" below). Per group of ``k`` transitions of a batch:

1. ``num_candidates`` (m = 128) transitions are drawn as by the ``her`` sampler (uniform
   episode and t, goal relabelled with probability ``1 - 1 / (1 + replay_k)``, 0.8);
2. similarity on the 1-nearest-neighbour graph of the candidates' (relabelled) goals:
   each goal i is linked to its Euclidean nearest neighbour nn(i) with weight
   ``exp(-d_i^2 / mean(d)^2)``, ``d_i = |g_i - g_nn(i)|``; the graph is symmetrised,
   ``S = (A + A^T) / 2``, and every goal is fully similar to itself (``S_ii = 1``);
3. diversity is the facility-location function ``F(A) = sum_i max_{a in A} S_ia``
   [CHER, Eq. 5]; proximity of candidate c is ``|g_c - ag_c|`` (goal to the achieved
   goal at its step);
4. greedy selection of ``k`` (64) candidates: at each step ``num_evals`` (3) random
   remaining candidates are evaluated and the one maximising
   ``F(A + c) - F(A) - lambda |g_c - ag_c|`` is added [CHER, Eq. 6 and Alg. 1], with
   ``lambda = (1 + lambda_rate)^s``.

Differences from the reference, on purpose:

- the reference updates the coverage vector ``max_{a in A} S_ia`` with *every evaluated*
  candidate inside its candidate loop, so later candidates are scored against a set that
  already contains earlier non-chosen ones; here the coverage changes only with the
  chosen candidate (the greedy rule of the paper);
- the schedule step s is the sampler's update counter modulo ``lambda_period``; the
  reference resets s every epoch (50 cycles x 40 steps = 2000 gradient steps, the
  default period); None never resets it;
- ``S_ii = 1`` (the facility-location convention: a selected goal covers itself);
  ``num_evals=None`` evaluates every remaining candidate (deterministic greedy).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxher import dpp, her
from jaxher.replay import BufferState
from jaxher.samplers import _common
from jaxher.samplers.base import Sampler
from jaxher.types import Batch

__all__ = [
    "TASK_DEFAULTS",
    "CHERConfig",
    "CHERState",
    "facility_location",
    "greedy_select",
    "make_cher_sampler",
    "options_for",
    "proximity_weight",
    "similarity",
]

TASK_DEFAULTS: dict[str, dict[str, object]] = {}  # the reference uses one setting


@dataclasses.dataclass(frozen=True)
class CHERConfig:
    """CHER hyperparameters (reference defaults).

    Attributes:
      num_candidates: m, HER candidates per group (128).
      k: transitions selected per group (64); the batch size must be a multiple.
      num_evals: random remaining candidates evaluated per greedy step (3); None: all.
      lambda_rate: lambda = (1 + lambda_rate)^step (1e-4).
      lambda_period: the step counter restarts every ``lambda_period`` updates (2000,
        the reference's reset every epoch); None: never.
    """

    num_candidates: int = 128
    k: int = 64
    num_evals: int | None = 3
    lambda_rate: float = 1e-4
    lambda_period: int | None = 2000

    def __post_init__(self):
        o = "cher"
        _common.check_int(o, "num_candidates", self.num_candidates, lo=1)
        _common.check_int(o, "k", self.k, lo=1)
        if self.k > self.num_candidates:
            raise ValueError(
                f"cher.k must be <= num_candidates ({self.num_candidates}), got {self.k}"
            )
        _common.check_int(o, "num_evals", self.num_evals, lo=1, allow_none=True)
        _common.check_real(o, "lambda_rate", self.lambda_rate, lo=0)
        _common.check_int(o, "lambda_period", self.lambda_period, lo=1, allow_none=True)


def options_for(env_name: str) -> dict[str, object]:
    """CHER options for ``env_name``: always {} (the reference has no per-task table)."""
    return _common.options_for(TASK_DEFAULTS, env_name)


class CHERState(NamedTuple):
    """The proximity schedule's step counter."""

    num_updates: jax.Array  # () int32, gradient steps seen (lambda's exponent)


def proximity_weight(num_updates: jax.Array, config: CHERConfig) -> jax.Array:
    """lambda = (1 + lambda_rate)^s, s = num_updates (modulo ``lambda_period`` if set)."""
    s = num_updates if config.lambda_period is None else num_updates % config.lambda_period
    # exp(s log1p(rate)) with log1p in double: float32 (1 + 1e-4) alone is off by 1e-7
    return jnp.exp(jnp.asarray(s, jnp.float32) * math.log1p(config.lambda_rate))


def similarity(goals: jax.Array) -> jax.Array:
    """(m, m) symmetrised 1-nearest-neighbour similarity of (m, d) goals, unit diagonal.

    ``mean(d)`` is over the m nearest-neighbour distances; when all goals coincide
    (``mean(d) = 0``) every link has similarity 1.
    """
    m = goals.shape[0]
    eye = jnp.eye(m, dtype=bool)
    d2 = jnp.where(eye, jnp.inf, dpp.pairwise_sq_dists(goals))
    nn = jnp.argmin(d2, axis=1)
    nn_d2 = d2[jnp.arange(m), nn]
    scale = jnp.square(jnp.mean(jnp.sqrt(nn_d2)))
    sim = jnp.where(scale > 0, jnp.exp(-nn_d2 / jnp.where(scale > 0, scale, 1.0)), 1.0)
    a = jnp.zeros((m, m), goals.dtype).at[jnp.arange(m), nn].set(sim)
    return jnp.where(eye, 1.0, 0.5 * (a + a.T))


def facility_location(sim: jax.Array, selected: jax.Array) -> jax.Array:
    """F(A) = sum_i max_{a in A} S_ia for a (m,) bool mask A (0 for the empty set)."""
    return jnp.sum(jnp.max(jnp.where(selected[None, :], sim, 0.0), axis=1))


def greedy_select(
    key: jax.Array,
    goals: jax.Array,
    achieved_goals: jax.Array,
    lam: jax.Array | float,
    k: int,
    num_evals: int | None,
) -> jax.Array:
    """CHER's greedy curriculum selection of ``k`` of m candidates [CHER, Alg. 1].

    Args:
      key: PRNG key (which candidates are evaluated at each step).
      goals: (m, d) relabelled goals.
      achieved_goals: (m, d) achieved goals at the candidates' steps.
      lam: proximity weight lambda.
      k: static number of candidates to select.
      num_evals: static number of random remaining candidates evaluated per step; None
        (or >= m) evaluates all remaining ones.

    Returns:
      (k,) int32 distinct indices in the order chosen.
    """
    m = goals.shape[0]
    sim = similarity(goals)
    proximity = jnp.linalg.norm(goals - achieved_goals, axis=-1)
    evaluate_all = num_evals is None or num_evals >= m

    def step(carry, kk):
        cover, selected = carry
        gain = jnp.sum(jnp.maximum(sim - cover[:, None], 0.0), axis=0)  # F(A + c) - F(A)
        score = gain - lam * proximity
        if evaluate_all:
            evaluated = ~selected
        else:
            u = jnp.where(selected, -1.0, jax.random.uniform(kk, (m,)))
            _, idx = jax.lax.top_k(u, num_evals)
            evaluated = jnp.zeros((m,), bool).at[idx].set(True) & ~selected
        choice = jnp.argmax(jnp.where(evaluated, score, -jnp.inf))
        return (jnp.maximum(cover, sim[:, choice]), selected.at[choice].set(True)), choice

    init = (jnp.zeros((m,), sim.dtype), jnp.zeros((m,), bool))
    _, chosen = jax.lax.scan(step, init, jax.random.split(key, k))
    return chosen.astype(jnp.int32)


def make_cher_sampler(
    *,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
    strategy: str = "future",
    replay_k: float = 4.0,
    num_candidates: int = CHERConfig.num_candidates,
    k: int = CHERConfig.k,
    num_evals: int | None = CHERConfig.num_evals,
    lambda_rate: float = CHERConfig.lambda_rate,
    lambda_period: int | None = CHERConfig.lambda_period,
) -> Sampler:
    """CHER sampler (see the module docstring); options are :class:`CHERConfig`'s fields.

    Raises:
      ValueError: for a bad option; ``sample`` at trace time when ``batch_size`` is not a
        multiple of ``k``.
    """
    cfg = CHERConfig(num_candidates, k, num_evals, lambda_rate, lambda_period)
    relabel_p = her.relabel_probability(strategy, replay_k)

    def sample(key: jax.Array, buffer: BufferState, state: CHERState, batch_size: int) -> Batch:
        if batch_size % cfg.k:
            raise ValueError(
                f"cher batch_size must be a multiple of k = {cfg.k} (one greedy selection "
                f"per {cfg.k} transitions), got {batch_size}"
            )
        eps = buffer.episodes
        T = eps.action.shape[1]
        groups, m = batch_size // cfg.k, cfg.num_candidates
        k_ep, k_t, k_rand, k_goal, k_sel = jax.random.split(key, 5)
        n = groups * m
        episode_idx = jax.random.randint(k_ep, (n,), 0, buffer.size, jnp.int32)
        t_idx = jax.random.randint(k_t, (n,), 0, T, jnp.int32)
        random_idx = jax.random.randint(k_rand, (n,), 0, buffer.size, jnp.int32)
        goal = her.relabel(k_goal, strategy, relabel_p, episode_idx, t_idx, T, random_idx)
        goals = jnp.where(
            goal.relabelled[:, None],
            eps.achieved_goal[goal.episode_idx, goal.t_idx],
            eps.desired_goal[episode_idx],
        ).reshape(groups, m, -1)
        achieved = eps.achieved_goal[episode_idx, t_idx].reshape(groups, m, -1)
        weight = proximity_weight(state.num_updates, cfg)
        chosen = jax.vmap(lambda kk, g, a: greedy_select(kk, g, a, weight, cfg.k, cfg.num_evals))(
            jax.random.split(k_sel, groups), goals, achieved
        )
        flat = (chosen + m * jnp.arange(groups)[:, None]).reshape(-1)
        pick = lambda x: x[flat]
        return her.gather(
            eps, pick(episode_idx), pick(t_idx), jax.tree.map(pick, goal), compute_reward
        )

    def update(state: CHERState, batch: Batch, td_error: jax.Array) -> CHERState:
        del batch, td_error
        return CHERState(num_updates=state.num_updates + 1)

    return Sampler(
        init=_common.update_counter_init(CHERState),
        on_add=_common.keep_state_on_add,
        sample=sample,
        update=update,
        sample_ahead=_common.counter_sample_ahead(sample),
    )
