"""Actor and critic of the reference DDPG (baselines ``her/actor_critic.py``, ``util.nn``).

Both are ``len(hidden_sizes)`` ReLU layers (reference: 3 x 256) with Glorot-uniform kernels
and zero biases (the reference's ``xavier_initializer``). The actor outputs
``max_u * tanh(.)``; the critic reads ``[o_norm, g_norm, u / max_u]`` and outputs one value.
Inputs are normalised by the caller (:mod:`jaxher.normalizer`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = ["Actor", "Critic", "Networks", "make_networks"]

Params = Any  # flax parameter dict


class _MLP(nn.Module):
    hidden_sizes: Sequence[int]
    out_size: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        dense = lambda n: nn.Dense(n, kernel_init=nn.initializers.xavier_uniform())
        for n in self.hidden_sizes:
            x = nn.relu(dense(n)(x))
        return dense(self.out_size)(x)


class Actor(nn.Module):
    """pi(o, g) = max_u * tanh(MLP([o_norm, g_norm]))."""

    hidden_sizes: Sequence[int]
    action_size: int
    max_u: float

    @nn.compact
    def __call__(self, obs: jax.Array, goal: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, goal], axis=-1)
        return self.max_u * jnp.tanh(_MLP(self.hidden_sizes, self.action_size)(x))


class Critic(nn.Module):
    """Q(o, g, u) = MLP([o_norm, g_norm, u / max_u]), one value per example."""

    hidden_sizes: Sequence[int]
    max_u: float

    @nn.compact
    def __call__(self, obs: jax.Array, goal: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, goal, action / self.max_u], axis=-1)
        return _MLP(self.hidden_sizes, 1)(x)[..., 0]


class Networks(NamedTuple):
    """Pure functions of the actor and critic (see :func:`make_networks`)."""

    init: Callable[[jax.Array], tuple[Params, Params]]  # key -> (actor, critic) params
    actor: Callable[[Params, jax.Array, jax.Array], jax.Array]  # (p, o_n, g_n) -> u (..., a)
    critic: Callable[[Params, jax.Array, jax.Array, jax.Array], jax.Array]  # -> q (...,)


def make_networks(
    obs_size: int,
    goal_size: int,
    action_size: int,
    *,
    hidden_sizes: Sequence[int] = (256, 256, 256),
    max_u: float = 1.0,
) -> Networks:
    """Builds the actor and critic of Lillicrap et al. (2016) as configured by HER.

    Args:
      obs_size, goal_size, action_size: input and action sizes.
      hidden_sizes: widths of the hidden ReLU layers of both networks.
      max_u: action bound; actions lie in ``[-max_u, max_u]``.
    """
    hidden_sizes = tuple(hidden_sizes)
    if not hidden_sizes or any(
        not isinstance(n, int) or isinstance(n, bool) or n < 1 for n in hidden_sizes
    ):
        raise ValueError(f"hidden_sizes must be positive ints, got {hidden_sizes!r}")
    actor = Actor(hidden_sizes, action_size, float(max_u))
    critic = Critic(hidden_sizes, float(max_u))

    def init(key: jax.Array) -> tuple[Params, Params]:
        k_actor, k_critic = jax.random.split(key)
        o = jnp.zeros((1, obs_size), jnp.float32)
        g = jnp.zeros((1, goal_size), jnp.float32)
        u = jnp.zeros((1, action_size), jnp.float32)
        return actor.init(k_actor, o, g), critic.init(k_critic, o, g, u)

    return Networks(init=init, actor=actor.apply, critic=critic.apply)
