"""Tests of hindsight relabelling (jaxher.her) and the uniform HER sampler."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import envs
from jaxher import her, samplers
from jaxher.replay import make_episode_buffer
from jaxher.testing import count_traces
from jaxher.types import Episode

ALPHA = 0.001  # significance level of the statistical tests
T = 10
ENV = envs.make("PointReach", episode_length=T)


def test_relabel_probability_is_future_p():
    assert her.relabel_probability("future", 4) == pytest.approx(0.8)
    assert her.relabel_probability("final", 1) == pytest.approx(0.5)
    assert her.relabel_probability("none", 4) == 0.0
    with pytest.raises(
        ValueError,
        match=r"unknown relabelling strategy 'futur'; allowed: future, final, episode, random, "
        r"none",
    ):
        her.relabel_probability("futur", 4)
    with pytest.raises(ValueError, match=r"replay_k must be a number >= 0"):
        her.relabel_probability("future", -1)


def _relabel(strategy, n=20_000, p=0.8, seed=0):
    key = jax.random.key(seed)
    t = jax.random.randint(jax.random.fold_in(key, 1), (n,), 0, T)
    e = jnp.arange(n) % 7
    r = (jnp.arange(n) * 3) % 11
    fn = jax.jit(her.relabel, static_argnums=(1, 5))
    return key, t, e, r, fn(key, strategy, p, e, t, T, r)


def test_future_index_matches_the_reference_formula():
    key, t, e, _, goal = _relabel("future")
    # the reference: future_t = t + 1 + int(U * (T - t)), U from the relabel's own key
    _, k_t = jax.random.split(key)
    u = np.asarray(jax.random.uniform(k_t, t.shape), np.float64)
    t = np.asarray(t)
    np.testing.assert_array_equal(goal.t_idx, t + 1 + (u * (T - t)).astype(int))
    np.testing.assert_array_equal(goal.episode_idx, e)


def test_future_index_covers_exactly_t_plus_1_to_T_uniformly():
    _, t, _, _, goal = _relabel("future", n=60_000)
    t, g = np.asarray(t), np.asarray(goal.t_idx)
    for s in range(T):
        sel = g[t == s]
        assert sel.min() == s + 1 and sel.max() == T
    # uniform over t+1..T for t = 2: chi-square; an off-by-one range (t..T-1) is rejected
    sel = g[t == 2]
    counts = np.bincount(sel - 3, minlength=T - 2)
    assert stats.chisquare(counts).pvalue > ALPHA
    wrong = np.bincount(np.clip(sel - 3, 0, T - 4), minlength=T - 2)
    assert stats.chisquare(wrong).pvalue < ALPHA


def test_relabelled_fraction_is_future_p():
    _, _, _, _, goal = _relabel("future", n=20_000, p=0.8)
    k = int(np.asarray(goal.relabelled).sum())
    assert stats.binomtest(k, 20_000, 0.8).pvalue > ALPHA
    # power check: the same draws are inconsistent with 0.75 (e.g. 1 - 1/k for k = 4)
    assert stats.binomtest(k, 20_000, 0.75).pvalue < ALPHA


def test_final_episode_random_none_semantics():
    _, t, e, r, final = _relabel("final")
    np.testing.assert_array_equal(final.t_idx, T)
    np.testing.assert_array_equal(final.episode_idx, e)

    _, t, e, r, episode = _relabel("episode")
    np.testing.assert_array_equal(episode.episode_idx, e)
    counts = np.bincount(np.asarray(episode.t_idx), minlength=T + 1)
    assert len(counts) == T + 1 and stats.chisquare(counts).pvalue > ALPHA
    # power check: a rule that never picks the reset state (1..T) is rejected
    shifted = np.bincount(np.maximum(np.asarray(episode.t_idx), 1), minlength=T + 1)
    assert stats.chisquare(shifted).pvalue < ALPHA

    _, t, e, r, rand = _relabel("random")
    np.testing.assert_array_equal(rand.episode_idx, r)
    assert np.asarray(rand.t_idx).min() == 0 and np.asarray(rand.t_idx).max() == T

    _, t, e, r, none = _relabel("none", p=1.0)
    assert not np.asarray(none.relabelled).any()

    with pytest.raises(ValueError, match=r"'random' needs random_episode_idx"):
        her.relabel(jax.random.key(0), "random", 0.8, e, t, T)


def _episodes(n, seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *s: jnp.asarray(rng.uniform(-1, 1, s), jnp.float32)
    return Episode(f(n, T + 1, 2), f(n, T + 1, 2), f(n, 2), f(n, T, 2), jnp.zeros(n))


def test_gather_reads_transitions_and_recomputes_rewards():
    eps = _episodes(5)
    e = jnp.array([0, 1, 2, 3, 4, 4])
    t = jnp.array([0, 3, 9, 5, 2, 2])
    goal = her.GoalIndex(
        episode_idx=jnp.array([0, 1, 0, 3, 4, 4]),
        t_idx=jnp.array([1, 7, 10, 6, 3, 3]),
        relabelled=jnp.array([True, True, True, False, True, False]),
    )
    b = her.gather(eps, e, t, goal, ENV.compute_reward)
    o, ag, g, u = (
        np.asarray(x) for x in (eps.obs, eps.achieved_goal, eps.desired_goal, eps.action)
    )
    e, t = np.asarray(e), np.asarray(t)
    want_g = np.where(
        np.asarray(goal.relabelled)[:, None],
        ag[np.asarray(goal.episode_idx), np.asarray(goal.t_idx)],
        g[e],
    )
    np.testing.assert_array_equal(b.obs, o[e, t])
    np.testing.assert_array_equal(b.next_obs, o[e, t + 1])
    np.testing.assert_array_equal(b.achieved_goal, ag[e, t])
    np.testing.assert_array_equal(b.next_achieved_goal, ag[e, t + 1])
    np.testing.assert_array_equal(b.action, u[e, t])
    np.testing.assert_array_equal(b.desired_goal, want_g)
    d = np.linalg.norm(ag[e, t + 1] - want_g, axis=-1)
    np.testing.assert_array_equal(b.reward, -(d > ENV.config.distance_threshold).astype(float))
    # a goal achieved at t + 1 is reached: reward 0 (rows 0 and 4)
    np.testing.assert_array_equal(np.asarray(b.reward)[[0, 4]], 0.0)
    np.testing.assert_array_equal(b.weight, 1.0)


def test_reward_comes_from_the_env_compute_reward():
    eps = _episodes(3)
    dense = envs.make("PointReach", episode_length=T, dense=True)
    batch = her.sample_transitions(
        jax.random.key(0), eps, 3, 64, "future", 0.8, dense.compute_reward
    )
    d = np.linalg.norm(np.asarray(batch.next_achieved_goal - batch.desired_goal), axis=-1)
    np.testing.assert_allclose(batch.reward, -d, rtol=1e-6)


def _sampler_setup(strategy="future", stored=3):
    buf = make_episode_buffer(
        capacity=8 * T, episode_length=T, obs_size=2, goal_size=2, action_size=2
    )
    state, slots = buf.add(buf.init(), _episodes(stored), jax.random.key(0))
    sampler = samplers.make("her", compute_reward=ENV.compute_reward, strategy=strategy)
    s_state = sampler.on_add(sampler.init(buf.spec), state, slots, _episodes(stored))
    return buf, state, sampler, s_state


@pytest.mark.parametrize("strategy", her.STRATEGIES)
def test_her_sampler_draws_only_stored_episodes(strategy):
    _, state, sampler, s_state = _sampler_setup(strategy, stored=3)
    batch = jax.jit(sampler.sample, static_argnums=3)(jax.random.key(1), state, s_state, 4096)
    assert batch.obs.shape == (4096, 2) and batch.reward.shape == (4096,)
    np.testing.assert_array_equal(np.unique(batch.episode_idx), [0, 1, 2])
    assert np.asarray(batch.goal_episode_idx).max() < 3
    assert np.asarray(batch.t_idx).min() == 0 and np.asarray(batch.t_idx).max() == T - 1
    np.testing.assert_array_equal(batch.weight, 1.0)
    if strategy == "none":
        np.testing.assert_array_equal(
            batch.desired_goal, np.asarray(state.episodes.desired_goal)[batch.episode_idx]
        )


def test_her_sampler_is_traced_once_and_counts_updates():
    _, state, sampler, s_state = _sampler_setup()
    sample = lambda k, b, s: sampler.sample(k, b, s, 32)
    assert (
        count_traces(
            sample, (jax.random.key(0), state, s_state), (jax.random.key(1), state, s_state)
        )
        == 1
    )
    batch = sample(jax.random.key(0), state, s_state)
    s_state = sampler.update(s_state, batch, jnp.zeros(32))
    assert int(s_state.num_updates) == 1


def test_sampler_registry_rejects_unknown_names_and_options():
    assert samplers.registered() == ("cher", "dtgsh", "hebp", "her", "hgr", "per")
    with pytest.raises(
        ValueError, match=r"unknown sampler 'ddpg'; allowed: cher, dtgsh, hebp, her, hgr, per"
    ):
        samplers.make("ddpg", compute_reward=ENV.compute_reward)
    with pytest.raises(ValueError, match=r"unknown option.*'k'.*allowed: compute_reward"):
        samplers.make("her", compute_reward=ENV.compute_reward, k=4)
    with pytest.raises(ValueError, match=r"unknown relabelling strategy"):
        samplers.make("her", compute_reward=ENV.compute_reward, strategy="later")
