"""Tests of the pure-JAX point tasks (envs.point)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.point import PointPush, PointReach
from jaxher.testing import count_traces

POINT_ENVS = ("PointReach", "PointPush")


@pytest.mark.parametrize("name", POINT_ENVS)
def test_goal_env_interface(name):
    env = envs.make(name)
    assert name in envs.registered()
    n = 8
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), n))
    assert set(state.obs) == {"observation", "achieved_goal", "desired_goal"}
    assert state.obs["observation"].shape == (n, env.observation_size)
    assert state.obs["achieved_goal"].shape == (n, env.goal_size)
    assert state.obs["desired_goal"].shape == (n, env.goal_size)
    for x in state.obs.values():
        assert x.dtype == jnp.float32
    for x in (
        state.obs["achieved_goal"],
        state.obs["desired_goal"],
        state.obs["observation"][:, :2],
    ):
        assert float(jnp.abs(x).max()) <= env.config.box
    assert state.info["is_success"].dtype == jnp.float32
    np.testing.assert_array_equal(state.info["steps"], 0)
    step = jax.vmap(env.step)
    actions = jnp.ones((n, env.action_size))
    assert count_traces(step, (state, actions), (state, -actions)) == 1
    new = jax.jit(step)(state, actions)
    np.testing.assert_array_equal(new.info["steps"], 1)
    np.testing.assert_array_equal(new.done, 0.0)
    np.testing.assert_array_equal(new.obs["desired_goal"], state.obs["desired_goal"])
    np.testing.assert_array_equal(
        new.reward, env.compute_reward(new.obs["achieved_goal"], new.obs["desired_goal"])
    )
    np.testing.assert_array_equal(
        new.info["is_success"],
        env.compute_success(new.obs["achieved_goal"], new.obs["desired_goal"]),
    )


@pytest.mark.parametrize("dense", [False, True])
def test_reward_and_success_follow_gymnasium_robotics(dense):
    env = envs.make("PointReach", dense=dense)
    ag = jnp.array([[0.0, 0.0], [0.03, 0.04], [0.0, 0.049], [0.3, 0.4]])
    g = jnp.zeros((4, 2))
    d = np.array([0.0, 0.05, 0.049, 0.5])
    want = -d if dense else -(d > 0.05).astype(np.float32)
    np.testing.assert_allclose(env.compute_reward(ag, g), want, rtol=1e-6)
    np.testing.assert_array_equal(env.compute_success(ag, g), (d < 0.05).astype(np.float32))
    # broadcasting over leading dimensions, as relabelling uses it
    assert env.compute_reward(jnp.zeros((3, 5, 2)), jnp.ones((3, 5, 2))).shape == (3, 5)


def test_reach_moves_by_max_step_and_stays_in_the_box():
    env = envs.make("PointReach", max_step=0.3)
    state = env.reset(jax.random.key(1))
    p0 = np.asarray(state.obs["observation"])
    state = env.step(state, jnp.array([0.5, -0.2]))
    np.testing.assert_allclose(state.obs["observation"], p0 + np.array([0.15, -0.06]), rtol=1e-5)
    np.testing.assert_array_equal(state.obs["achieved_goal"], state.obs["observation"])
    for _ in range(10):  # out-of-range actions are clipped to [-1, 1]
        state = env.step(state, jnp.array([5.0, -5.0]))
    np.testing.assert_allclose(state.obs["observation"], [1.0, -1.0])


def test_reach_goals_are_rarely_hit_by_random_actions():
    env = envs.make("PointReach")
    n, T = 2000, env.episode_length

    @jax.jit
    def run(key):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, n))

        def step(state, k):
            state = jax.vmap(env.step)(state, jax.random.uniform(k, (n, 2), minval=-1, maxval=1))
            return state, state.info["is_success"]

        return jax.lax.scan(step, state, jax.random.split(k_act, T))[1]

    success = np.asarray(run(jax.random.key(0)))
    # the design of the demo: reward is rare without relabelling
    assert success[-1].mean() < 0.02 and success.max(0).mean() < 0.1


def test_push_moves_the_puck_only_on_contact():
    env = PointPush(PointPush.Config())
    state = env.reset(jax.random.key(0))
    state = state.replace(
        pipeline_state=state.pipeline_state._replace(
            agent=jnp.array([0.0, 0.0]), puck=jnp.array([0.3, 0.0])
        )
    )
    # 0.1 to the right: the agent (radius 0.05) is 0.2 from the puck (radius 0.1): no contact
    near = env.step(state, jnp.array([1.0, 0.0]))
    np.testing.assert_allclose(near.obs["achieved_goal"], [0.3, 0.0], atol=1e-6)
    # once more: the discs would overlap, the puck is pushed out to touch at 0.15
    pushed = env.step(near, jnp.array([1.0, 0.0]))
    np.testing.assert_allclose(pushed.obs["observation"][:2], [0.2, 0.0], atol=1e-6)
    np.testing.assert_allclose(pushed.obs["achieved_goal"], [0.35, 0.0], atol=1e-6)
    np.testing.assert_allclose(pushed.obs["observation"][4:], [0.15, 0.0], atol=1e-6)


def test_push_reset_keeps_goal_and_agent_away_from_the_puck():
    env = envs.make("PointPush")
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(2), 500))
    puck = np.asarray(state.obs["achieved_goal"])
    for other in (state.obs["desired_goal"], state.obs["observation"][:, :2]):
        assert np.linalg.norm(np.asarray(other) - puck, axis=-1).min() >= 0.3


def test_config_validation():
    with pytest.raises(ValueError, match=r"PointReach.max_step must be a number > 0, got -1"):
        PointReach.Config(max_step=-1)
    with pytest.raises(ValueError, match=r"PointReach.episode_length must be a positive int"):
        PointReach.Config(episode_length=2.5)
    with pytest.raises(ValueError, match=r"PointReach.dense must be a bool"):
        PointReach.Config(dense=1)
    with pytest.raises(ValueError, match=r"min_goal_distance 1.5 must be < box"):
        PointPush.Config(min_goal_distance=1.5)
    with pytest.raises(ValueError, match=r"unknown option.*'speed'.*allowed: box, dense"):
        envs.make("PointReach", speed=1.0)
