"""envs.gym adapters: on a tiny pure-JAX goal env (cheap compiles) and on FetchReach."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs import GoalEnv, State, goal_obs
from envs.gym import GymGoalEnv, GymVectorGoalEnv


class _Point(GoalEnv):
    """A 2-d point moved by the action; goal: reach a random point within 0.05."""

    @dataclasses.dataclass(frozen=True)
    class Config:
        length: int = 5

    observation_size, goal_size, action_size = 2, 2, 2

    @property
    def episode_length(self) -> int:
        return self.config.length

    def compute_reward(self, achieved_goal, desired_goal):
        d = jnp.linalg.norm(jnp.asarray(achieved_goal) - jnp.asarray(desired_goal), axis=-1)
        return -(d > 0.05).astype(jnp.float32)

    def compute_success(self, achieved_goal, desired_goal):
        return 1.0 + self.compute_reward(achieved_goal, desired_goal)

    def reset(self, rng):
        goal = jax.random.uniform(rng, (2,))
        pos = jnp.zeros(2)
        info = {"is_success": self.compute_success(pos, goal), "steps": jnp.zeros((), jnp.int32)}
        zero = jnp.zeros(())
        return State(None, goal_obs(pos, pos, goal), zero, zero, {}, info)

    def step(self, state, action):
        pos = state.obs["observation"] + 0.1 * jnp.clip(action, -1, 1)
        goal = state.obs["desired_goal"]
        info = {"is_success": self.compute_success(pos, goal), "steps": state.info["steps"] + 1}
        return state.replace(
            obs=goal_obs(pos, pos, goal), reward=self.compute_reward(pos, goal), info=info
        )


def test_single_env_passes_gymnasium_checker():
    env = GymGoalEnv(_Point(_Point.Config()))
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs["desired_goal"], again["desired_goal"])
    truncated = False
    for t in range(5):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated and truncated == (t == 4)
        assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        assert obs in env.observation_space


def test_vector_env_spaces_autoreset_and_reward():
    vec = GymVectorGoalEnv(_Point(_Point.Config()), num_envs=3)
    obs, info = vec.reset(seed=0)
    assert obs in vec.observation_space and info["is_success"].shape == (3,)
    assert obs["observation"].shape == (3, 2) and obs["observation"].dtype == np.float32
    same, _ = vec.reset(seed=0)
    np.testing.assert_array_equal(obs["desired_goal"], same["desired_goal"])
    first_goal = same["desired_goal"]
    for t in range(5):
        actions = np.ones((3, 2), np.float32)
        obs, rewards, terms, truncs, infos = vec.step(actions)
        assert rewards.shape == (3,) and not terms.any()
        assert truncs.all() == (t == 4)
    # Autoreset in the same step: a fresh episode (position 0, new goal), final obs kept.
    assert infos["_final_obs"].all()
    np.testing.assert_allclose(infos["final_obs"]["observation"], 0.5, atol=1e-6)
    np.testing.assert_array_equal(obs["observation"], 0.0)
    assert not np.array_equal(obs["desired_goal"], first_goal)
    # compute_reward: NumPy, broadcast over any batch shape.
    ag = np.random.default_rng(0).uniform(size=(4, 5, 2))
    r = vec.compute_reward(ag, ag + 0.1, {})
    assert r.shape == (4, 5) and np.all(r == -1)
    assert vec._step._cache_size() == 1  # no retrace across steps


def test_vector_env_by_lax_map_equals_vmap():
    runs = {}
    for batching in ("vmap", "map"):
        vec = GymVectorGoalEnv(_Point(_Point.Config()), num_envs=3, batching=batching)
        assert vec.batching == batching
        out = [vec.reset(seed=1)[0]]
        for _ in range(6):  # crosses the autoreset at step 5
            out.append(vec.step(np.full((3, 2), 0.7, np.float32))[0])
        runs[batching] = out
    for a, b in zip(runs["vmap"], runs["map"], strict=True):
        for key in a:
            np.testing.assert_allclose(a[key], b[key], rtol=1e-6)
    assert GymVectorGoalEnv(_Point(_Point.Config()), num_envs=2).batching == "vmap"


def test_vector_env_bad_input_raises():
    with pytest.raises(ValueError, match="num_envs"):
        GymVectorGoalEnv(_Point(_Point.Config()), num_envs=0)
    with pytest.raises(ValueError, match="batching must be one of auto, vmap, map, got 'pmap'"):
        GymVectorGoalEnv(_Point(_Point.Config()), num_envs=2, batching="pmap")
    vec = GymVectorGoalEnv(_Point(_Point.Config()), num_envs=2)
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((2, 2)))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="actions must have shape"):
        vec.step(np.zeros((3, 2)))


def test_fetch_reach_through_the_single_env_adapter_passes_gymnasium_checker():
    """The MJX port behind the adapter: gymnasium's checker, goal-env spaces, reward API."""
    import envs

    env = GymGoalEnv(envs.make("FetchReach"))
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs["observation"].shape == (10,) and obs["desired_goal"].shape == (3,)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs in env.observation_space and not terminated and not truncated
    assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert GymVectorGoalEnv(env.env, num_envs=2).batching == (
        "map" if jax.default_backend() == "cpu" else "vmap"
    )


@pytest.mark.slow  # two more MJX compiles; the adapter's MJX path is FetchReach's test in CI
def test_hand_reach_through_the_single_env_adapter_passes_gymnasium_checker():
    """A Shadow Hand port behind the adapter: 20-d actions, 63-d observation, 15-d goals."""
    import envs

    env = GymGoalEnv(envs.make("HandReach"))
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs["observation"].shape == (63,) and obs["desired_goal"].shape == (15,)
    assert env.action_space.shape == (20,)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs in env.observation_space and not terminated and not truncated
    assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert info["is_success"] in (0.0, 1.0)
