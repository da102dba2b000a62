"""The uniform HER sampler of the reference (baselines ``her_sampler.py`` at b71152e)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax

from jaxher import her
from jaxher.replay import BufferState
from jaxher.samplers import _common
from jaxher.samplers.base import Sampler
from jaxher.types import Batch

__all__ = ["HerSamplerState", "make_her_sampler"]


class HerSamplerState(NamedTuple):
    """The uniform sampler keeps no scores; it counts its updates (gradient steps)."""

    num_updates: jax.Array  # () int32


def make_her_sampler(
    *,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
    strategy: str = "future",
    replay_k: float = 4.0,
) -> Sampler:
    """Uniform episodes among those stored, uniform ``t``, then hindsight relabelling.

    Andrychowicz et al. (2017), Alg. 1 with the strategies of Sec. 4.5; see
    :mod:`jaxher.her`. All importance weights are 1.

    Args:
      compute_reward: the env's ``compute_reward(achieved_goal, desired_goal)``.
      strategy: relabelling strategy, one of :data:`jaxher.her.STRATEGIES` (``none`` gives
        plain DDPG).
      replay_k: hindsight-to-original goal ratio; relabel probability ``1 - 1/(1 + k)``.

    Raises:
      ValueError: for an unknown strategy or a negative ``replay_k``.
    """
    relabel_p = her.relabel_probability(strategy, replay_k)

    def sample(
        key: jax.Array, buffer: BufferState, state: HerSamplerState, batch_size: int
    ) -> Batch:
        del state
        return her.sample_transitions(
            key, buffer.episodes, buffer.size, batch_size, strategy, relabel_p, compute_reward
        )

    def update(state: HerSamplerState, batch: Batch, td_error: jax.Array) -> HerSamplerState:
        del batch, td_error
        return HerSamplerState(num_updates=state.num_updates + 1)

    return Sampler(
        init=_common.update_counter_init(HerSamplerState),
        on_add=_common.keep_state_on_add,
        sample=sample,
        update=update,
        sample_ahead=_common.counter_sample_ahead(sample),
    )
