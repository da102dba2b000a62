"""Tests of the on-device episode buffer (jaxher.replay)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxher.replay import make_episode_buffer
from jaxher.testing import count_traces
from jaxher.types import Episode

T, OBS, GOAL, ACT = 4, 3, 2, 2
ALPHA = 0.001  # significance level of the statistical tests


def make(capacity_episodes, replacement="fifo"):
    return make_episode_buffer(
        capacity=capacity_episodes * T + T - 1,  # rounds down to capacity_episodes
        episode_length=T,
        obs_size=OBS,
        goal_size=GOAL,
        action_size=ACT,
        replacement=replacement,
    )


def episodes(ids):
    """Episodes whose every entry equals their id (so rows identify their episode)."""
    ids = jnp.asarray(ids, jnp.float32)
    fill = lambda *shape: jnp.broadcast_to(ids.reshape(-1, *[1] * len(shape)), (len(ids), *shape))
    return Episode(
        obs=fill(T + 1, OBS),
        achieved_goal=fill(T + 1, GOAL),
        desired_goal=fill(GOAL),
        action=fill(T, ACT),
        success=ids,
    )


def stored_ids(state):
    """Id of the episode in each row, checking every field of the row agrees."""
    ids = np.asarray(state.episodes.success)
    for x in state.episodes:
        x = np.asarray(x).reshape(len(ids), -1)
        np.testing.assert_array_equal(x, np.broadcast_to(ids[:, None], x.shape))
    return ids


def test_init_shapes_and_capacity_in_transitions():
    buf = make_episode_buffer(
        capacity=1_000_000, episode_length=50, obs_size=25, goal_size=3, action_size=4
    )
    assert buf.spec.capacity_episodes == 20_000
    state = jax.eval_shape(buf.init)
    assert state.episodes.obs.shape == (20_000, 51, 25)
    assert state.episodes.achieved_goal.shape == (20_000, 51, 3)
    assert state.episodes.desired_goal.shape == (20_000, 3)
    assert state.episodes.action.shape == (20_000, 50, 4)
    assert state.episodes.success.shape == (20_000,)
    assert state.inserted.dtype == jnp.int32 and state.size.shape == ()


def test_fifo_wraps_around_in_order():
    buf = make(5)
    add = jax.jit(buf.add)
    state = buf.init()
    key = jax.random.key(0)
    expected_slots = []
    for start in range(0, 8, 2):
        state, slots = add(state, episodes([start + 1, start + 2]), key)
        expected_slots.append(slots)
    np.testing.assert_array_equal(np.concatenate(expected_slots), np.arange(8) % 5)
    # ids 1..8 written in order into slots 0..4, 0..2: the 5 newest survive
    np.testing.assert_array_equal(stored_ids(state), [6, 7, 8, 4, 5])
    np.testing.assert_array_equal(state.inserted, [5, 6, 7, 3, 4])
    assert int(state.size) == 5 and int(state.total) == 8


@pytest.mark.parametrize("replacement", ["fifo", "random"])
def test_add_changes_only_the_returned_slots(replacement):
    buf = make(6, replacement)
    add = jax.jit(buf.add)
    state = buf.init()
    for i, key in enumerate(jax.random.split(jax.random.key(1), 5)):
        before = stored_ids(state)
        new_ids = [10 * i + 1, 10 * i + 2, 10 * i + 3]
        state, slots = add(state, episodes(new_ids), key)
        slots = np.asarray(slots)
        assert len(set(slots.tolist())) == 3, "slots of one add must be distinct"
        after = stored_ids(state)
        np.testing.assert_array_equal(after[slots], new_ids)
        untouched = np.setdiff1d(np.arange(6), slots)
        np.testing.assert_array_equal(after[untouched], before[untouched])


def test_random_replacement_fills_in_order_then_replaces_stored_rows():
    buf = make(5, "random")
    add = jax.jit(buf.add)
    state = buf.init()
    state, slots = add(state, episodes([1, 2, 3, 4]), jax.random.key(0))
    np.testing.assert_array_equal(slots, [0, 1, 2, 3])
    # one row left: the first new episode takes it, the other two replace stored rows
    state, slots = add(state, episodes([5, 6, 7]), jax.random.key(1))
    assert int(slots[0]) == 4
    assert set(np.asarray(slots[1:]).tolist()) <= {0, 1, 2, 3}
    assert int(state.size) == 5 and int(state.total) == 7
    assert (np.asarray(state.inserted) >= 0).all(), "every row holds a stored episode"
    np.testing.assert_array_equal(np.sort(stored_ids(state))[-3:], [5, 6, 7])


def _uniformity_pvalue(slots, capacity):
    counts = np.bincount(slots, minlength=capacity)
    return stats.chisquare(counts).pvalue


def test_random_replacement_is_uniform_over_slots():
    capacity = 8
    buf = make(capacity, "random")

    def run(key):
        state = buf.add(buf.init(), episodes(np.arange(capacity)), key)[0]

        def body(state, k):
            state, slots = buf.add(state, episodes([99.0]), k)
            return state, slots[0]

        return jax.lax.scan(body, state, jax.random.split(key, 4000))[1]

    slots = np.asarray(jax.jit(run)(jax.random.key(3)))
    assert _uniformity_pvalue(slots, capacity) > ALPHA
    # power check: an off-by-one rule that never replaces the last row is rejected
    wrong = np.random.default_rng(0).integers(0, capacity - 1, slots.shape)
    assert _uniformity_pvalue(wrong, capacity) < ALPHA


@pytest.mark.parametrize("replacement", ["fifo", "random"])
def test_masked_episodes_are_not_stored(replacement):
    buf = make(4, replacement)
    state = buf.init()
    valid = jnp.array([True, False, True])
    state, slots = buf.add(state, episodes([1, 2, 3]), jax.random.key(0), valid)
    np.testing.assert_array_equal(slots, [0, 4, 1])  # 4 = capacity_episodes: dropped
    np.testing.assert_array_equal(stored_ids(state), [1, 3, 0, 0])
    np.testing.assert_array_equal(state.inserted, [0, 1, -1, -1])
    assert int(state.size) == 2 and int(state.total) == 2


def test_nan_in_masked_episode_never_reaches_the_buffer():
    buf = make(3)
    bad = episodes([1, 2])._replace(obs=episodes([1, 2]).obs.at[1].set(jnp.nan))
    state, _ = buf.add(buf.init(), bad, jax.random.key(0), jnp.array([True, False]))
    assert np.isfinite(np.asarray(state.episodes.obs)).all()


def test_add_is_traced_once():
    buf = make(5, "random")
    state = buf.init()
    calls = [
        (state, episodes([1, 2]), jax.random.key(0), jnp.array([True, True])),
        (state, episodes([3, 4]), jax.random.key(1), jnp.array([True, False])),
    ]
    assert count_traces(buf.add, *calls) == 1


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="replacement 'lifo'; allowed: fifo, random"):
        make(3, "lifo")
    with pytest.raises(ValueError, match="holds no episode"):
        make_episode_buffer(capacity=3, episode_length=4, obs_size=1, goal_size=1, action_size=1)
    with pytest.raises(ValueError, match="obs_size must be a positive int"):
        make_episode_buffer(capacity=30, episode_length=4, obs_size=0, goal_size=1, action_size=1)
    buf = make(3)
    wrong = episodes([1, 2])._replace(action=jnp.zeros((2, T + 1, ACT)))
    with pytest.raises(ValueError, match=r"episodes.action has shape \(2, 5, 2\), expected"):
        buf.add(buf.init(), wrong, jax.random.key(0))
    with pytest.raises(ValueError, match="cannot add 4 episodes at once"):
        buf.add(buf.init(), episodes([1, 2, 3, 4]), jax.random.key(0))
    with pytest.raises(ValueError, match="valid has shape"):
        buf.add(buf.init(), episodes([1, 2]), jax.random.key(0), jnp.ones(3, bool))
