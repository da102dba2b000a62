"""DDPG losses and updates as configured by HER (baselines ``her/ddpg.py`` at b71152e).

Lillicrap et al. (2016), "Continuous control with deep reinforcement learning", Alg. 1,
with the HER paper's settings (Andrychowicz et al., 2017, App. A):

- target ``y = clip(r + gamma Q'(o', g, pi'(o', g)), -1 / (1 - gamma), 0)``, no done mask
  (goal tasks only time out), ``gamma = 1 - 1/T``;
- critic loss ``mean(w (y - Q(o, g, u)) ** 2)`` (``w`` = importance weights, 1 for HER);
- actor loss ``-mean Q(o, g, pi(o, g)) + action_l2 mean((pi(o, g) / max_u) ** 2)``;
- both gradients from the same pre-update parameters, then one Adam step each (the
  reference computes ``Q_grad`` and ``pi_grad`` in one ``sess.run`` before applying them);
- target networks ``polyak``-averaged once per cycle, after the cycle's gradient steps.

Data-parallel shards (``axis_name``): each shard computes the gradients of its part of the
batch, which are ``pmean``-ed over the shards before the Adam steps. With equal shard batches
the mean of the shards' mean losses is the global batch's mean loss, so this is the gradient
step of one batch of all shards' transitions, and every shard applies the same update to its
replicated parameters. The reported losses and ``q_mean`` are ``pmean``-ed too; ``td_error``
stays the shard's own (its sampler's priorities).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxher.config import DDPGConfig
from jaxher.networks import Networks
from jaxher.normalizer import InputNormalizer, InputStats
from jaxher.types import Batch

__all__ = [
    "DDPG",
    "LearnerState",
    "UpdateInfo",
    "actor_loss",
    "critic_loss",
    "make_ddpg",
    "polyak_update",
    "q_target",
]

Params = Any


class LearnerState(NamedTuple):
    """Online and target networks and their optimiser states."""

    actor: Params  # flax params of pi
    critic: Params  # flax params of Q
    target_actor: Params  # pi', same structure as actor
    target_critic: Params  # Q', same structure as critic
    actor_opt: optax.OptState  # Adam state of actor
    critic_opt: optax.OptState  # Adam state of critic


class UpdateInfo(NamedTuple):
    """Diagnostics of one gradient step."""

    critic_loss: jax.Array  # () float32
    actor_loss: jax.Array  # () float32
    q_mean: jax.Array  # () float32, mean Q(o, g, pi(o, g)) over the batch
    td_error: jax.Array  # (B,) float32, y - Q(o, g, u), for prioritised samplers


def q_target(reward: jax.Array, next_q: jax.Array, gamma: float, clip_return: float) -> jax.Array:
    """``clip(r + gamma Q'(o', g, pi'(o', g)), -clip_return, 0)`` (HER paper, App. A).

    The upper bound 0 holds because rewards are in {-1, 0} (``clip_pos_returns``).
    """
    return jnp.clip(reward + gamma * next_q, -clip_return, 0.0)


def critic_loss(q: jax.Array, target: jax.Array, weight: jax.Array) -> jax.Array:
    """Importance-weighted mean squared TD error ``mean(w (y - Q) ** 2)``."""
    return jnp.mean(weight * jnp.square(target - q))


def actor_loss(q_pi: jax.Array, pi: jax.Array, max_u: float, action_l2: float) -> jax.Array:
    """``-mean Q(o, g, pi) + action_l2 mean((pi / max_u) ** 2)`` (baselines ``ddpg.py``)."""
    return -jnp.mean(q_pi) + action_l2 * jnp.mean(jnp.square(pi / max_u))


def polyak_update(target: Params, online: Params, polyak: float) -> Params:
    """``target <- polyak target + (1 - polyak) online``, leaf by leaf."""
    return jax.tree.map(lambda t, o: polyak * t + (1.0 - polyak) * o, target, online)


class DDPG(NamedTuple):
    """Pure functions of the learner (see :func:`make_ddpg`)."""

    init: Callable[[jax.Array], LearnerState]
    update: Callable[[LearnerState, InputStats, Batch], tuple[LearnerState, UpdateInfo]]
    update_targets: Callable[[LearnerState], LearnerState]
    policy: Callable[[Params, InputStats, jax.Array, jax.Array], jax.Array]  # (pi, stats, o, g)


def make_ddpg(
    networks: Networks,
    normalizer: InputNormalizer,
    cfg: DDPGConfig,
    *,
    gamma: float,
    clip_return: float,
    axis_name: Any = None,
) -> DDPG:
    """Builds the DDPG learner.

    Args:
      networks: actor and critic (:func:`jaxher.networks.make_networks`).
      normalizer: observation and goal normaliser; its statistics are an argument of
        ``update`` and ``policy``, updated by the caller.
      cfg: learning rates, Adam moments, ``polyak``, ``action_l2``, ``max_u``.
      gamma: discount (``1 - 1/T``, from :func:`jaxher.config.derive`).
      clip_return: bound of the Q target (``1 / (1 - gamma)``).
      axis_name: named axis (or tuple of them) of data-parallel shards whose gradients and
        losses ``update`` averages (call it under ``vmap``/``shard_map`` binding the name);
        None: no collectives.

    Returns:
      A :class:`DDPG`: ``init(key)``, ``update(state, stats, batch) -> (state, info)`` (one
      gradient step of actor and critic), ``update_targets(state)`` and
      ``policy(actor_params, stats, obs, goal)`` (the deterministic action).
    """

    def adam(lr: float) -> optax.GradientTransformation:
        return optax.adam(lr, b1=cfg.adam_b1, b2=cfg.adam_b2, eps=cfg.adam_eps)

    actor_tx, critic_tx = adam(cfg.lr_actor), adam(cfg.lr_critic)

    def pmean(x):
        return x if axis_name is None else jax.lax.pmean(x, axis_name)

    def init(key: jax.Array) -> LearnerState:
        actor, critic = networks.init(key)
        return LearnerState(
            actor=actor,
            critic=critic,
            target_actor=actor,
            target_critic=critic,
            actor_opt=actor_tx.init(actor),
            critic_opt=critic_tx.init(critic),
        )

    def policy(actor: Params, stats: InputStats, obs: jax.Array, goal: jax.Array) -> jax.Array:
        o, g = normalizer.normalize(stats, obs, goal)
        return networks.actor(actor, o, g)

    def update(
        state: LearnerState, stats: InputStats, batch: Batch
    ) -> tuple[LearnerState, UpdateInfo]:
        o, g = normalizer.normalize(stats, batch.obs, batch.desired_goal)
        o2, _ = normalizer.normalize(stats, batch.next_obs, batch.desired_goal)
        next_q = networks.critic(
            state.target_critic, o2, g, networks.actor(state.target_actor, o2, g)
        )
        target = jax.lax.stop_gradient(q_target(batch.reward, next_q, gamma, clip_return))

        def critic_objective(params):
            q = networks.critic(params, o, g, batch.action)
            return critic_loss(q, target, batch.weight), q

        def actor_objective(params):
            pi = networks.actor(params, o, g)
            q_pi = networks.critic(state.critic, o, g, pi)
            return actor_loss(q_pi, pi, cfg.max_u, cfg.action_l2), q_pi

        (c_loss, q), c_grad = jax.value_and_grad(critic_objective, has_aux=True)(state.critic)
        (a_loss, q_pi), a_grad = jax.value_and_grad(actor_objective, has_aux=True)(state.actor)
        c_grad, a_grad, c_loss, a_loss, q_pi_mean = pmean(
            (c_grad, a_grad, c_loss, a_loss, jnp.mean(q_pi))
        )
        c_step, critic_opt = critic_tx.update(c_grad, state.critic_opt, state.critic)
        a_step, actor_opt = actor_tx.update(a_grad, state.actor_opt, state.actor)
        new_state = state._replace(
            actor=optax.apply_updates(state.actor, a_step),
            critic=optax.apply_updates(state.critic, c_step),
            actor_opt=actor_opt,
            critic_opt=critic_opt,
        )
        info = UpdateInfo(
            critic_loss=c_loss, actor_loss=a_loss, q_mean=q_pi_mean, td_error=target - q
        )
        return new_state, info

    def update_targets(state: LearnerState) -> LearnerState:
        return state._replace(
            target_actor=polyak_update(state.target_actor, state.actor, cfg.polyak),
            target_critic=polyak_update(state.target_critic, state.critic, cfg.polyak),
        )

    return DDPG(init=init, update=update, update_targets=update_targets, policy=policy)
