"""envs.gym adapters: on a tiny pure-JAX goal env (cheap compiles) and on FetchReach."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import envs
from envs import GoalEnv, State, goal_obs
from envs.gym import GymGoalEnv, GymVectorGoalEnv
from envs.point import PointReach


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
    final = np.stack([o["observation"] for o in infos["final_obs"]])
    np.testing.assert_allclose(final, 0.5, atol=1e-6)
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


def sync_vector_env(env: GoalEnv, num_envs: int) -> SyncVectorEnv:
    """gymnasium's own vector env over ``num_envs`` single-env adapters, SAME_STEP autoreset."""
    return SyncVectorEnv(
        [lambda: GymGoalEnv(env) for _ in range(num_envs)],
        autoreset_mode=AutoresetMode.SAME_STEP,
    )


def assert_same_info_structure(ours: dict, theirs: dict) -> None:
    """Same keys, equal ``_key`` masks, equal dtypes and shapes; ``final_obs`` entries None
    in the same places and dicts with the same arrays' keys, dtypes and shapes elsewhere."""
    assert sorted(ours) == sorted(theirs)
    for key, want in theirs.items():
        got = ours[key]
        if isinstance(want, dict):
            assert_same_info_structure(got, want)
            continue
        assert got.dtype == want.dtype and got.shape == want.shape, key
        if key.startswith("_"):
            np.testing.assert_array_equal(got, want, err_msg=key)
        if key == "final_obs":
            for g, w in zip(got, want, strict=True):
                assert (g is None) == (w is None)
                if w is not None:
                    assert list(g) == list(w)
                    assert all(g[n].dtype == w[n].dtype and g[n].shape == w[n].shape for n in w)


def test_vector_env_infos_follow_sync_vector_env_on_point_reach():
    # Both reset with different randomness (own key chain vs. per-env seeded generators),
    # so the goals differ; a step of 2 drives each coordinate onto the wall its action
    # points at, so every final position is determined by the actions alone.
    env = envs.make("PointReach", episode_length=5, max_step=2.0)
    ours, theirs = GymVectorGoalEnv(env, num_envs=3), sync_vector_env(env, 3)
    (obs_o, info_o), (obs_t, info_t) = ours.reset(seed=0), theirs.reset(seed=0)
    assert_same_info_structure(info_o, info_t)
    assert info_o["is_success"].dtype == np.float32 and info_o["_is_success"].all()
    actions = np.array([[1, 1], [-1, 1], [1, -1]], np.float32)
    success = lambda o: np.linalg.norm(o["achieved_goal"] - o["desired_goal"], axis=-1) < 0.05
    for t in range(7):
        goal_o, goal_t = obs_o["desired_goal"], obs_t["desired_goal"]
        obs_o, _, term_o, trunc_o, info_o = ours.step(actions)
        obs_t, _, term_t, trunc_t, info_t = theirs.step(actions)
        np.testing.assert_array_equal(trunc_o, trunc_t)
        np.testing.assert_array_equal(term_o, term_t)
        assert trunc_o.all() == (t == 4) and not term_o.any()
        assert_same_info_structure(info_o, info_t)
        for obs, info in ((obs_o, info_o), (obs_t, info_t)):
            # Top level: the returned (after a truncation: the new episode's) state.
            np.testing.assert_array_equal(info["is_success"], success(obs))
        if t != 4:
            assert "final_obs" not in info_o
            np.testing.assert_array_equal(obs_o["observation"], actions)
            np.testing.assert_array_equal(obs_t["observation"], actions)
            continue
        assert info_o["_final_obs"].all() and info_o["final_info"]["_is_success"].all()
        for info, goal in ((info_o, goal_o), (info_t, goal_t)):
            final = {n: np.stack([o[n] for o in info["final_obs"]]) for n in info["final_obs"][0]}
            np.testing.assert_array_equal(final["observation"], actions)
            np.testing.assert_array_equal(final["achieved_goal"], actions)
            np.testing.assert_array_equal(final["desired_goal"], goal)  # the finished episode's
            np.testing.assert_array_equal(info["final_info"]["is_success"], success(final))


class _StopAtGoal(PointReach):
    """PointReach from one fixed start (reset ignores its key, so both adapters see the same
    episodes) that reaches its time limit as soon as it reaches the goal: envs steered at
    different speeds finish on different steps."""

    def reset(self, rng):
        del rng
        return super().reset(jax.random.key(1))  # start 0.87 from the goal

    def step(self, state, action):
        out = super().step(state, action)
        steps = jnp.where(out.info["is_success"] > 0, self.episode_length, out.info["steps"])
        return out.replace(info={**out.info, "steps": steps})


def test_vector_env_infos_equal_sync_vector_env_when_some_envs_finish():
    env = _StopAtGoal(PointReach.Config(episode_length=7))
    ours, theirs = GymVectorGoalEnv(env, num_envs=3), sync_vector_env(env, 3)
    (obs, info_o), (obs_t, info_t) = ours.reset(seed=0), theirs.reset(seed=0)
    assert_same_info_structure(info_o, info_t)
    # Full speed (at the goal in 2 steps), half speed (6), away from the goal (the limit, 7).
    speed = np.array([1.0, 0.5, -1.0], np.float32)[:, None]
    finished = []
    for _ in range(16):
        toward = np.clip((obs["desired_goal"] - obs["observation"]) / 0.3, -1.0, 1.0)
        actions = (speed * toward).astype(np.float32)
        obs, rew_o, _, trunc_o, info_o = ours.step(actions)
        obs_t, rew_t, _, trunc_t, info_t = theirs.step(actions)
        np.testing.assert_array_equal(trunc_o, trunc_t)
        np.testing.assert_allclose(rew_o, rew_t)
        for name in obs:
            np.testing.assert_allclose(obs[name], obs_t[name], rtol=1e-6, atol=1e-7)
        assert_same_info_structure(info_o, info_t)
        np.testing.assert_array_equal(info_o["is_success"], info_t["is_success"])
        if "final_obs" in info_t:
            np.testing.assert_array_equal(info_o["_final_obs"], trunc_o)
            np.testing.assert_array_equal(
                info_o["final_info"]["is_success"], info_t["final_info"]["is_success"]
            )
            for got, want in zip(info_o["final_obs"], info_t["final_obs"], strict=True):
                for name in want or {}:
                    np.testing.assert_allclose(got[name], want[name], rtol=1e-6, atol=1e-7)
        if trunc_o[0]:  # SAME_STEP: the finished episode succeeded, the new one starts away
            assert info_o["final_info"]["is_success"][0] == 1.0 and info_o["is_success"][0] == 0.0
        finished.append(trunc_o.copy())
    finished = np.array(finished)
    # Episodes ended at steps 2, 4, .. / 6, 12 / 7, 14: partial masks (two envs at once on
    # steps 6, 12 and 14), and steps without final_obs in between.
    np.testing.assert_array_equal(np.flatnonzero(finished[:, 0]) + 1, np.arange(2, 17, 2))
    np.testing.assert_array_equal(np.flatnonzero(finished[:, 1]) + 1, [6, 12])
    np.testing.assert_array_equal(np.flatnonzero(finished[:, 2]) + 1, [7, 14])


def test_fetch_reach_through_the_single_env_adapter_passes_gymnasium_checker():
    """The MJX port behind the adapter: gymnasium's checker, goal-env spaces, reward API."""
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
    env = GymGoalEnv(envs.make("HandReach"))
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs["observation"].shape == (63,) and obs["desired_goal"].shape == (15,)
    assert env.action_space.shape == (20,)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs in env.observation_space and not terminated and not truncated
    assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert info["is_success"] in (0.0, 1.0)
