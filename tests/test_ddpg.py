"""Tests of the DDPG losses and updates (jaxher.ddpg) against hand computations."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxher.config import DDPGConfig
from jaxher.ddpg import make_ddpg, polyak_update, q_target
from jaxher.networks import make_networks
from jaxher.normalizer import make_input_normalizer
from jaxher.testing import count_traces
from jaxher.types import Batch

OBS, GOAL, ACT, B = 3, 2, 2, 16
GAMMA, CLIP = 0.9, 10.0
CFG = DDPGConfig(hidden_sizes=(5, 4), max_u=2.0, action_l2=0.5, lr_actor=1e-3, lr_critic=3e-3)


def test_q_target_is_clipped_to_minus_clip_return_and_zero():
    r = jnp.array([0.0, -1.0, -1.0, 0.0, -1.0])
    next_q = jnp.array([0.5, -3.0, -20.0, -1.0, 2.0])
    # r + 0.9 q = [0.45, -3.7, -19, -0.9, 0.8]
    np.testing.assert_allclose(q_target(r, next_q, GAMMA, CLIP), [0.0, -3.7, -10.0, -0.9, 0.0])


def test_polyak_update():
    target = {"w": jnp.array([1.0, 2.0]), "b": jnp.array(4.0)}
    online = {"w": jnp.array([3.0, 0.0]), "b": jnp.array(0.0)}
    out = polyak_update(target, online, 0.95)
    np.testing.assert_allclose(out["w"], [1.1, 1.9], rtol=1e-6)
    np.testing.assert_allclose(out["b"], 3.8, rtol=1e-6)


def _mlp(params, x):
    """Hand-written forward pass of the flax MLP (jnp, float32)."""
    layers = params["params"]["_MLP_0"]
    n = len(layers)
    for i in range(n):
        x = x @ layers[f"Dense_{i}"]["kernel"] + layers[f"Dense_{i}"]["bias"]
        if i < n - 1:
            x = jnp.where(x > 0, x, 0.0)  # ReLU with derivative 0 at 0, as jax.nn.relu
    return x


def _pi(params, o, g):
    return CFG.max_u * jnp.tanh(_mlp(params, jnp.concatenate([o, g], -1)))


def _q(params, o, g, u):
    return _mlp(params, jnp.concatenate([o, g, u / CFG.max_u], -1))[:, 0]


NETWORKS = make_networks(OBS, GOAL, ACT, hidden_sizes=CFG.hidden_sizes, max_u=CFG.max_u)
NORMALIZER = make_input_normalizer(OBS, GOAL)
DDPG = make_ddpg(NETWORKS, NORMALIZER, CFG, gamma=GAMMA, clip_return=CLIP)


@jax.jit
def _init(key, obs, goal):
    state = DDPG.init(key)
    # targets differ from the online networks, so that the test tells them apart
    k1, k2 = jax.random.split(jax.random.fold_in(key, 1))
    jitter = lambda p, k: jax.tree.map(lambda x: x + 0.3 * jax.random.normal(k, x.shape), p)
    state = state._replace(
        target_actor=jitter(state.actor, k1), target_critic=jitter(state.critic, k2)
    )
    return state, NORMALIZER.update(NORMALIZER.init(), obs, goal)


def _setup(seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *s, scale=1.0: jnp.asarray(rng.normal(0, scale, s), jnp.float32)
    state, stats = _init(jax.random.key(seed), f(64, OBS, scale=2.0) + 1.0, f(64, GOAL))
    batch = Batch(
        obs=f(B, OBS),
        achieved_goal=f(B, GOAL),
        desired_goal=f(B, GOAL),
        action=jnp.clip(f(B, ACT), -2, 2),
        reward=-jnp.asarray(rng.integers(0, 2, B), jnp.float32),
        next_obs=f(B, OBS),
        next_achieved_goal=f(B, GOAL),
        weight=jnp.asarray(rng.uniform(0.5, 1.5, B), jnp.float32),
        episode_idx=jnp.zeros(B, jnp.int32),
        t_idx=jnp.zeros(B, jnp.int32),
        goal_episode_idx=jnp.zeros(B, jnp.int32),
        goal_t_idx=jnp.ones(B, jnp.int32),
        relabelled=jnp.zeros(B, bool),
    )
    return DDPG, NORMALIZER, state, stats, batch


UPDATE = jax.jit(DDPG.update)


@functools.partial(jax.jit, static_argnums=1)
def _hand_losses(state, normalizer, stats, batch, actor=None, critic=None):
    actor = state.actor if actor is None else actor
    critic = state.critic if critic is None else critic
    o, g = normalizer.normalize(stats, batch.obs, batch.desired_goal)
    o2, _ = normalizer.normalize(stats, batch.next_obs, batch.desired_goal)
    next_q = _q(state.target_critic, o2, g, _pi(state.target_actor, o2, g))
    y = jnp.clip(batch.reward + GAMMA * next_q, -CLIP, 0.0)
    q = _q(critic, o, g, batch.action)
    c_loss = jnp.mean(batch.weight * (y - q) ** 2)
    pi = _pi(actor, o, g)
    # the actor is trained through the *current* (pre-update) critic
    a_loss = -jnp.mean(_q(state.critic, o, g, pi)) + CFG.action_l2 * jnp.mean((pi / 2.0) ** 2)
    return c_loss, a_loss, y - q


def test_losses_and_td_error_match_hand_computation():
    _, normalizer, state, stats, batch = _setup()
    _, info = UPDATE(state, stats, batch)
    c_loss, a_loss, td = _hand_losses(state, normalizer, stats, batch)
    np.testing.assert_allclose(info.critic_loss, c_loss, rtol=1e-5)
    np.testing.assert_allclose(info.actor_loss, a_loss, rtol=1e-5)
    np.testing.assert_allclose(info.td_error, td, rtol=1e-5, atol=1e-6)
    assert float(c_loss) > 0 and np.isfinite(float(a_loss))


def test_first_step_is_adam_on_the_hand_gradients():
    _, normalizer, state, stats, batch = _setup(seed=3)
    new, _ = UPDATE(state, stats, batch)
    g_critic = jax.grad(lambda c: _hand_losses(state, normalizer, stats, batch, critic=c)[0])(
        state.critic
    )
    g_actor = jax.grad(lambda a: _hand_losses(state, normalizer, stats, batch, actor=a)[1])(
        state.actor
    )
    # Adam's first step with bias correction: -lr * g / (|g| + eps)
    adam_step = lambda g, lr: jax.tree.map(lambda x: -lr * x / (jnp.abs(x) + 1e-8), g)
    for new_p, old_p, grad, lr in (
        (new.critic, state.critic, g_critic, CFG.lr_critic),
        (new.actor, state.actor, g_actor, CFG.lr_actor),
    ):
        delta = jax.tree.map(jnp.subtract, new_p, old_p)
        for d, want in zip(
            jax.tree.leaves(delta), jax.tree.leaves(adam_step(grad, lr)), strict=True
        ):
            np.testing.assert_allclose(d, want, atol=2e-6)
    # targets move only in update_targets
    for a, b in zip(
        jax.tree.leaves(new.target_critic), jax.tree.leaves(state.target_critic), strict=True
    ):
        np.testing.assert_array_equal(a, b)


def test_update_targets_polyak_averages_once():
    ddpg, _, state, stats, batch = _setup()
    new, _ = UPDATE(state, stats, batch)
    updated = jax.jit(ddpg.update_targets)(new)
    for target, online in (("target_actor", "actor"), ("target_critic", "critic")):
        ts, os_ = jax.tree.leaves(getattr(new, target)), jax.tree.leaves(getattr(new, online))
        # informative: the update moved the online nets away from their targets
        assert any(not np.allclose(t, o) for t, o in zip(ts, os_, strict=True)), online
        for t, o, u in zip(ts, os_, jax.tree.leaves(getattr(updated, target)), strict=True):
            np.testing.assert_allclose(u, 0.95 * t + 0.05 * o, rtol=1e-6, atol=1e-7)
    for a, b in zip(jax.tree.leaves(updated.critic), jax.tree.leaves(new.critic), strict=True):
        np.testing.assert_array_equal(a, b)


def test_policy_is_bounded_and_update_traced_once():
    ddpg, _, state, stats, batch = _setup()
    u = ddpg.policy(state.actor, stats, batch.obs * 100, batch.desired_goal)
    assert u.shape == (B, ACT) and float(jnp.abs(u).max()) <= CFG.max_u
    other = batch._replace(reward=jnp.zeros(B))
    assert count_traces(ddpg.update, (state, stats, batch), (state, stats, other)) == 1
