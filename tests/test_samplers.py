"""Tests of the prioritised / selective replay samplers (jaxher.samplers.*).

Each sampler's distribution is checked against what it should be (NumPy or enumeration),
with a G-test at level ALPHA and a power check showing that a deliberately wrong
implementation is rejected by the same test on the same draws.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import envs
from jaxher import samplers
from jaxher.replay import make_episode_buffer
from jaxher.samplers import dtgsh
from jaxher.testing import TraceCounter, count_traces
from jaxher.types import Episode

ALPHA = 0.001  # significance level of the statistical tests
T = 5
E = 8  # buffer capacity in episodes
ENV = envs.make("PointReach", episode_length=T)
RNG = np.random.default_rng(0)


def gtest(counts, probs):
    """p-value of the G-test of ``counts`` against ``probs`` (categories with p > 0)."""
    counts, probs = np.asarray(counts, float), np.asarray(probs, float)
    assert counts[probs == 0].sum() == 0, "a category of probability 0 was drawn"
    keep = probs > 0
    expected = probs[keep] / probs[keep].sum() * counts.sum()
    return stats.power_divergence(counts[keep], expected, lambda_="log-likelihood").pvalue


def make_episodes(ag, goal_size=2):
    """Episodes with the given (N, T + 1, goal_size) achieved goals; other fields random."""
    ag = np.asarray(ag, np.float32)
    n = ag.shape[0]
    return Episode(
        obs=jnp.asarray(RNG.normal(size=(n, T + 1, 2)), jnp.float32),
        achieved_goal=jnp.asarray(ag),
        desired_goal=jnp.asarray(RNG.normal(size=(n, goal_size)), jnp.float32),
        action=jnp.asarray(RNG.normal(size=(n, T, 2)), jnp.float32),
        success=jnp.zeros((n,), jnp.float32),
    )


def fill(sampler, episodes, goal_size=2, capacity=E):
    """A buffer holding ``episodes`` and the sampler state after on_add."""
    buf = make_episode_buffer(
        capacity=capacity * T, episode_length=T, obs_size=2, goal_size=goal_size, action_size=2
    )
    state, slots = buf.add(buf.init(), episodes, jax.random.key(0))
    s_state = sampler.on_add(sampler.init(buf.spec), state, slots, episodes)
    return buf, state, s_state


def turning_goals(angles):
    """(N, T + 1, 2) unit-circle goals turning by ``angles[n]`` radians per step."""
    steps = np.arange(T + 1)
    th = np.asarray(angles)[:, None] * steps[None, :] + 0.3
    return np.stack([np.cos(th), np.sin(th)], -1) * (1.0 + 0.1 * steps[None, :, None])


# --- shared behaviour ---------------------------------------------------------------------
def test_samplers_are_usable_outside_the_learner():
    """A user builds a buffer, inserts episodes and draws batches with any sampler."""
    buf = make_episode_buffer(
        capacity=4 * T, episode_length=T, obs_size=2, goal_size=2, action_size=2
    )
    sampler = samplers.make("dtgsh", compute_reward=ENV.compute_reward, num_candidates=8, k=4)
    state, s_state = buf.init(), sampler.init(buf.spec)
    for i in range(3):
        eps = make_episodes(turning_goals(RNG.uniform(0.1, 1.0, 2)))
        state, slots = buf.add(state, eps, jax.random.key(i))
        s_state = sampler.on_add(s_state, state, slots, eps)
    batch = jax.jit(sampler.sample, static_argnums=3)(jax.random.key(9), state, s_state, 8)
    assert batch.obs.shape == (8, 2) and batch.weight.shape == (8,)
    s_state = sampler.update(s_state, batch, jnp.zeros(8))
    assert int(state.size) == 4 and int(s_state.num_updates) == 1


SMALL = {"dtgsh": {"num_candidates": 8, "k": 4}, "cher": {"num_candidates": 8, "k": 4}}


@pytest.mark.parametrize("name", ["her", "dtgsh", "hebp", "per", "hgr", "cher"])
def test_sampler_step_is_traced_once_and_state_is_arrays(name):
    """A training loop's round trip: the states one step returns go into the next without a
    retrace (a dtype, weak type or structure that drifts would retrace here)."""
    sampler = samplers.make(name, compute_reward=ENV.compute_reward, **SMALL.get(name, {}))
    buf, state, s_state = fill(sampler, make_episodes(turning_goals([0.1, 0.3, 0.5])))
    new = make_episodes(turning_goals([0.2, 0.4]))

    def step(key, b_state, smp_state):
        b_state, slots = buf.add(b_state, new, key)
        smp_state = sampler.on_add(smp_state, b_state, slots, new)
        batch = sampler.sample(key, b_state, smp_state, 8)
        return b_state, sampler.update(smp_state, batch, batch.reward), batch

    counter = TraceCounter(step)
    jitted = jax.jit(counter)
    b1, out, batch = jitted(jax.random.key(0), state, s_state)
    b2, out2, _ = jitted(jax.random.key(1), b1, out)
    jax.block_until_ready(out2)
    assert counter.count == 1
    for before, after in ((state, b2), (s_state, out2)):
        assert jax.tree.structure(after) == jax.tree.structure(before)
        for x, y in zip(jax.tree.leaves(before), jax.tree.leaves(after), strict=True):
            assert isinstance(y, jax.Array) and (y.dtype, y.shape) == (x.dtype, x.shape)
    assert np.isfinite(np.asarray(batch.weight)).all() and (np.asarray(batch.weight) <= 1).all()
    assert int(out.num_updates) == 1 and int(out2.num_updates) == 2
    assert int(b2.size) == int(state.size) + 2 * 2
    assert np.asarray(batch.episode_idx).max() < 5, "only stored episodes are drawn"


# --- DTGSH --------------------------------------------------------------------------------
def _diversity_np(ag, clip=None):
    g = ag / np.linalg.norm(ag, axis=-1, keepdims=True)
    win = np.stack([g[:, :-1], g[:, 1:]], -1)  # (N, T, d, 2)
    det = np.linalg.det(np.einsum("ntdi,ntdj->ntij", win, win))
    total = np.maximum(det, 0).sum(-1)
    return total if clip is None else np.minimum(total, clip)


@pytest.mark.parametrize("name", samplers.registered())
def test_sample_ahead_draws_the_batches_of_the_next_steps(name):
    """``sample_ahead(keys)`` stacks exactly what ``sample(keys[i])`` returns after i
    updates (CHER's lambda, here fast-growing, makes its draws depend on the step count);
    samplers whose update reads the TD errors have none."""
    cher = {"lambda_rate": 30.0, "num_evals": None}
    options = {**SMALL.get(name, {}), **(cher if name == "cher" else {})}
    sampler = samplers.make(name, compute_reward=ENV.compute_reward, **options)
    assert samplers.can_sample_ahead(name) == (sampler.sample_ahead is not None)
    if name in ("per", "hgr"):
        assert sampler.sample_ahead is None
        return
    _, state, s_state = fill(sampler, make_episodes(turning_goals([0.1, 0.3, 0.5, 0.7])))
    keys = jax.random.split(jax.random.key(3), 3)
    ahead = jax.jit(sampler.sample_ahead, static_argnums=3)(keys, state, s_state, 8)
    one = jax.jit(sampler.sample, static_argnums=3)
    first = s_state
    for i, key in enumerate(keys):
        want = one(key, state, s_state, 8)
        for got, exp in zip(jax.tree.leaves(ahead), jax.tree.leaves(want), strict=True):
            np.testing.assert_array_equal(np.asarray(got)[i], np.asarray(exp))
        s_state = sampler.update(s_state, want, jnp.ones(8))
    if name == "cher":  # the check above can tell a counter left behind
        stale = one(keys[-1], state, first, 8)
        assert not np.array_equal(np.asarray(stale.t_idx), np.asarray(ahead.t_idx[-1]))


def test_dtgsh_diversity_is_computed_at_insertion():
    ag = turning_goals([0.0, 0.05, 0.2, 0.5, 1.0])
    sampler = samplers.make("dtgsh", compute_reward=ENV.compute_reward, clip=None)
    _, _, s_state = fill(sampler, make_episodes(ag))
    np.testing.assert_allclose(s_state.diversity[:5], _diversity_np(ag), rtol=1e-4, atol=1e-7)
    np.testing.assert_array_equal(s_state.diversity[5:], 0.0)
    clipped = samplers.make("dtgsh", compute_reward=ENV.compute_reward)  # Fetch clip 0.001
    _, _, c_state = fill(clipped, make_episodes(ag))
    np.testing.assert_allclose(
        c_state.diversity[:5], _diversity_np(ag, 0.001), rtol=1e-4, atol=1e-7
    )


# k = m keeps every candidate, so batch episodes are the candidates' (drawn by diversity).
DTGSH_ALL = dict(num_candidates=8, k=8, clip=None)
DTGSH_BATCH = 4096


@pytest.fixture(scope="module")
def dtgsh_all():
    sampler = samplers.make("dtgsh", compute_reward=ENV.compute_reward, **DTGSH_ALL)
    return sampler, jax.jit(sampler.sample, static_argnums=3)


def test_dtgsh_episode_frequencies_are_proportional_to_diversity(dtgsh_all):
    sampler, sample = dtgsh_all
    ag = turning_goals([0.0, 0.1, 0.2, 0.4, 0.6, 0.9])  # the first has zero diversity
    _, state, s_state = fill(sampler, make_episodes(ag))
    batch = sample(jax.random.key(1), state, s_state, DTGSH_BATCH)
    counts = np.bincount(np.asarray(batch.episode_idx), minlength=E)
    d = _diversity_np(ag)
    probs = np.concatenate([d, np.zeros(E - len(d))])
    assert gtest(counts, probs) > ALPHA
    # power checks: uniform over stored episodes, and d^2, are rejected
    assert gtest(counts[1:6], np.ones(5)) < ALPHA
    assert gtest(counts, probs**2) < ALPHA
    t = np.asarray(batch.t_idx)
    assert gtest(np.bincount(t, minlength=T), np.ones(T)) > ALPHA


def test_dtgsh_zero_diversity_everywhere_falls_back_to_uniform(dtgsh_all):
    sampler, sample = dtgsh_all
    ag = np.ones((6, T + 1, 2))  # goals at rest: every window has det 0
    _, state, s_state = fill(sampler, make_episodes(ag))
    assert float(s_state.diversity.sum()) == 0.0
    batch = sample(jax.random.key(2), state, s_state, DTGSH_BATCH)
    assert np.isfinite(np.asarray(batch.reward)).all()
    counts = np.bincount(np.asarray(batch.episode_idx), minlength=E)
    assert gtest(counts, [1, 1, 1, 1, 1, 1, 0, 0]) > ALPHA
    assert gtest(counts, [2, 1, 1, 1, 1, 1, 0, 0]) < ALPHA  # power check


def _kdpp_probs(goals, sigma, k):
    L = np.exp(-((goals[:, None] - goals[None]) ** 2).sum(-1) / (2 * sigma**2))
    subsets = list(itertools.combinations(range(len(goals)), k))
    det = np.array([np.linalg.det(L[np.ix_(s, s)]) for s in subsets])
    return subsets, det / det.sum()


def test_dtgsh_goal_subsets_follow_the_rbf_k_dpp():
    m, k, sigma, n = 6, 2, 0.5, 6000
    goals = np.array([[0, 0], [0.1, 0], [0.5, 0.5], [0.55, 0.5], [1, 0], [0.3, 0.9]], np.float32)
    cfg = dtgsh.DTGSHConfig(num_candidates=m, k=k, sigma=sigma)
    draw = jax.jit(jax.vmap(lambda key: dtgsh.select_goals(key, jnp.asarray(goals), cfg)))
    picks = np.sort(np.asarray(draw(jax.random.split(jax.random.key(3), n))), axis=1)
    subsets, probs = _kdpp_probs(goals.astype(float), sigma, k)
    index = {s: i for i, s in enumerate(subsets)}
    counts = np.bincount([index[tuple(p)] for p in picks], minlength=len(subsets))
    assert gtest(counts, probs) > ALPHA
    assert gtest(counts, np.ones(len(subsets))) < ALPHA  # power check: uniform subsets
    _, wide = _kdpp_probs(goals.astype(float), 2 * sigma, k)
    assert gtest(counts, wide) < ALPHA  # power check: a kernel twice as wide


def assert_no_repeated_candidate(batch, groups: int, k: int) -> None:
    """Each group of k transitions holds k distinct candidates (a k-DPP never repeats one)."""
    candidates = np.stack(
        [
            np.asarray(batch.episode_idx),
            np.asarray(batch.t_idx),
            np.asarray(batch.goal_t_idx),
            np.asarray(batch.relabelled),
        ],
        1,
    )
    for group in np.split(candidates, groups):
        assert len({tuple(r) for r in group}) == k, "a k-DPP never repeats a candidate"


def test_dtgsh_batch_is_groups_of_k_dpp_selected_candidates():
    sampler = samplers.make(
        "dtgsh", compute_reward=ENV.compute_reward, num_candidates=8, k=4, clip=None
    )
    ag = turning_goals([0.1, 0.2, 0.4, 0.6])
    _, state, s_state = fill(sampler, make_episodes(ag))
    sample = lambda key, b, s: sampler.sample(key, b, s, 8)
    assert (
        count_traces(
            sample, (jax.random.key(0), state, s_state), (jax.random.key(1), state, s_state)
        )
        == 1
    )
    batch = jax.jit(sample)(jax.random.key(0), state, s_state)
    eps = jax.device_get(state.episodes)
    e, t = np.asarray(batch.episode_idx), np.asarray(batch.t_idx)
    np.testing.assert_array_equal(batch.obs, eps.obs[e, t])
    relab = np.asarray(batch.relabelled)
    want = np.where(
        relab[:, None],
        eps.achieved_goal[batch.goal_episode_idx, batch.goal_t_idx],
        eps.desired_goal[e],
    )
    np.testing.assert_array_equal(batch.desired_goal, want)
    np.testing.assert_array_equal(batch.weight, 1.0)
    assert_no_repeated_candidate(batch, groups=2, k=4)
    with pytest.raises(ValueError, match=r"batch_size must be a multiple of k = 4.*got 6"):
        sampler.sample(jax.random.key(0), state, s_state, 6)
    rff = samplers.make(
        "dtgsh",
        compute_reward=ENV.compute_reward,
        num_candidates=8,
        k=4,
        kernel="rff",
        num_features=16,
    )
    b = jax.jit(rff.sample, static_argnums=3)(jax.random.key(0), state, s_state, 8)
    assert b.obs.shape == (8, 2) and np.isfinite(np.asarray(b.reward)).all()
    lowrank = samplers.make(
        "dtgsh", compute_reward=ENV.compute_reward, num_candidates=8, k=4, kernel="lowrank", rank=3
    )
    b = jax.jit(lowrank.sample, static_argnums=3)(jax.random.key(0), state, s_state, 8)
    assert_no_repeated_candidate(b, groups=2, k=4)


def test_dtgsh_lowrank_diagnose_certifies_the_rank_of_the_candidates_goals():
    """Every goal (achieved and desired) is one of 3 points 10 sigma apart, so each group's
    RBF kernel has rank <= 3: rank 3 is certified (<= 1), rank 2 leaves a whole point's
    items in the residual (trace(E) >= 1 against a floor of 1e-5 x the largest eigenvalue)."""
    points = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]], np.float32)
    pick = np.random.default_rng(1).integers(3, size=(E, T + 2))
    episodes = make_episodes(points[pick[:, : T + 1]])._replace(
        desired_goal=jnp.asarray(points[pick[:, T + 1]])
    )
    options = dict(num_candidates=24, k=4, clip=None, sigma=0.5, kernel="lowrank")
    make = lambda **kw: samplers.make("dtgsh", compute_reward=ENV.compute_reward, **kw)
    _, state, s_state = fill(make(**options, rank=3), episodes)
    keys = [(jax.random.key(i), state, s_state) for i in range(2)]
    for rank, certified in ((3, True), (2, False)):
        sampler = make(**options, rank=rank)
        diagnose = lambda key, b, s, sampler=sampler: sampler.diagnose(key, b, s, 16)
        assert count_traces(diagnose, *keys) == 1
        for call in keys:
            (name, value), *others = jax.jit(diagnose)(*call).items()
            assert name == "dpp_certificate" and not others and value.shape == ()
            assert (float(value) <= 1) == certified, (rank, float(value))
    with pytest.raises(ValueError, match=r"batch_size must be a multiple of k = 4.*got 6"):
        make(**options, rank=3).diagnose(jax.random.key(0), state, s_state, 6)


@pytest.mark.parametrize("name", [*samplers.registered(), "dtgsh-rff"])
def test_samplers_without_an_approximation_to_check_diagnose_nothing(name):
    options = {"dtgsh-rff": {**SMALL["dtgsh"], "kernel": "rff", "num_features": 16}}
    sampler = samplers.make(
        name.split("-")[0],
        compute_reward=ENV.compute_reward,
        **options.get(name, SMALL.get(name, {})),
    )
    _, state, s_state = fill(sampler, make_episodes(turning_goals([0.1, 0.3])))
    assert sampler.diagnose(jax.random.key(0), state, s_state, 8) == {}


def test_dtgsh_relabel_probability_option():
    sampler = samplers.make("dtgsh", compute_reward=ENV.compute_reward, **DTGSH_ALL)
    _, state, s_state = fill(sampler, make_episodes(turning_goals([0.2, 0.4])))
    batch = jax.jit(sampler.sample, static_argnums=3)(jax.random.key(4), state, s_state, 4096)
    n = int(np.asarray(batch.relabelled).sum())
    assert stats.binomtest(n, 4096, 0.872).pvalue > ALPHA
    assert stats.binomtest(n, 4096, 0.8).pvalue < ALPHA  # power check: the her default


def test_dtgsh_config_validation_and_task_table():
    assert dtgsh.DTGSHConfig() == dtgsh.DTGSHConfig(
        window=2,
        goal_type="full",
        clip=0.001,
        num_candidates=100,
        k=64,
        sigma=0.5,
        relabel_p=0.872,
        kernel="exact",
    )
    for bad, msg in [
        ({"goal_type": "quat"}, r"dtgsh.goal_type must be one of 'full', 'rotation', got 'quat'"),
        ({"k": 101}, r"dtgsh.k must be <= num_candidates \(100\), got 101"),
        ({"sigma": 0.0}, r"dtgsh.sigma must be a number in \(0, inf\]"),
        ({"clip": -1.0}, r"dtgsh.clip must be .* or None, got -1.0"),
        ({"kernel": "nystrom"}, r"dtgsh.kernel must be one of 'exact', 'lowrank', 'rff'"),
        ({"kernel": "lowrank", "rank": 101}, r"dtgsh.rank must be <= num_candidates \(100\)"),
        ({"rank": 0}, r"dtgsh.rank must be .*got 0"),
        ({"relabel_p": 1.5}, r"dtgsh.relabel_p must be a number in \[0, 1\]"),
    ]:
        with pytest.raises(ValueError, match=msg):
            samplers.make("dtgsh", compute_reward=ENV.compute_reward, **bad)
    opts = dtgsh.options_for("HandManipulateBlockRotateXYZ-v0")
    assert opts == {"goal_type": "rotation", "sigma": 0.1, "clip": None}
    assert dtgsh.options_for("FetchPush-v1") == {} and dtgsh.options_for("PointReach") == {}
    samplers.make("dtgsh", compute_reward=ENV.compute_reward, **opts)
    rot = samplers.make("dtgsh", compute_reward=ENV.compute_reward, goal_type="rotation")
    with pytest.raises(ValueError, match=r"goal_type='rotation' needs goals longer than 3"):
        rot.init(
            make_episode_buffer(
                capacity=10, episode_length=5, obs_size=2, goal_size=2, action_size=2
            ).spec
        )


# --- HEBP ---------------------------------------------------------------------------------
def _energy_np(ag, clip, euler=None, dt=0.04, g=9.81):
    ag = np.asarray(ag, np.float64)
    ke = 0.5 * (((ag[:, 1:, :3] - ag[:, :-1, :3]) / dt) ** 2).sum(-1)
    pe = g * (ag[:, 1:, 2] - ag[:, :1, 2]) if ag.shape[-1] > 2 else 0.0
    e = ke + pe
    if euler is not None:
        e = e + 0.5 * (((euler[:, 1:] - euler[:, :-1]) / dt) ** 2).sum(-1)
    inc = np.concatenate([e[:, :1], np.diff(e, axis=1)], axis=1)
    return np.clip(inc, 0, clip).sum(1)


def test_hebp_energy_matches_numpy_on_hand_made_trajectories():
    from envs import rotations
    from jaxher.samplers import hebp

    steps = np.linspace(0, 1, T + 1)[None, :, None]
    fetch = np.concatenate(
        [
            np.zeros((1, T + 1, 3)),  # at rest: 0
            np.array([0, 0, 0.01])[None, None] * steps * T,  # rising 1 cm per step
            np.array([0.001, 0.0, 0.0])[None, None] * steps * T,  # sliding, slow
            1.0 + 0.05 * RNG.normal(size=(3, T + 1, 3)),  # jittery: clipped increments
        ]
    )
    got = hebp.trajectory_energy(jnp.asarray(fetch, jnp.float32), hebp.HEBPConfig())
    want = _energy_np(fetch, 0.5)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    assert want[0] == 0 and (want[3:] > 0).all() and want[1] > want[2] > 0
    # rising 1 cm per step: dE_1 = KE + g dz, then g dz per step
    np.testing.assert_allclose(want[1], 0.5 * 0.25**2 + T * 9.81 * 0.01)
    # 2-D goals: kinetic only
    flat = fetch[3:, :, :2]
    got2 = hebp.trajectory_energy(jnp.asarray(flat, jnp.float32), hebp.HEBPConfig())
    np.testing.assert_allclose(got2, _energy_np(flat, 0.5), rtol=1e-4)
    # Hand: position + quaternion, rotational energy of the (unwrapped) Euler angles
    q = RNG.normal(size=(4, T + 1, 4))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    hand = np.concatenate([1.0 + 0.01 * RNG.normal(size=(4, T + 1, 3)), q], -1).astype(np.float32)
    euler = np.asarray(rotations.quat2euler(jnp.asarray(hand[..., 3:])), np.float64)
    cfg = hebp.HEBPConfig(**hebp.options_for("HandManipulatePenRotate-v0"))
    got3 = hebp.trajectory_energy(jnp.asarray(hand), cfg)
    np.testing.assert_allclose(got3, _energy_np(hand, 2.5, euler), rtol=1e-4)
    assert not np.allclose(got3, _energy_np(hand, 2.5))  # the rotational term matters


def test_hebp_samples_episodes_by_energy_power():
    from jaxher.samplers import hebp

    sampler = samplers.make("hebp", compute_reward=ENV.compute_reward)
    steps = np.arange(T + 1)[None, :, None]
    speeds = np.array([0.0, 0.004, 0.008, 0.012, 0.016, 0.02])  # m / step along x
    ag = np.concatenate([speeds[:, None, None] * steps, np.zeros((6, T + 1, 1))], -1)
    _, state, s_state = fill(sampler, make_episodes(ag))
    energy = np.asarray(s_state.energy[:6], np.float64)
    np.testing.assert_allclose(energy, _energy_np(ag, 0.5), rtol=1e-4)
    batch = jax.jit(sampler.sample, static_argnums=3)(jax.random.key(5), state, s_state, 16384)
    counts = np.bincount(np.asarray(batch.episode_idx), minlength=E)
    probs = np.concatenate([energy ** (1 / 1.01), np.zeros(E - 6)])
    assert counts[0] == 0, "zero energy, never drawn"
    assert gtest(counts, probs) > ALPHA
    assert gtest(counts[1:6], np.ones(5)) < ALPHA  # power check: uniform
    assert gtest(counts[1:6], np.arange(1, 6)) < ALPHA  # power check: rank based
    # the exponent itself: temperature 0.49 gives E^2, told apart from E^1
    hot = samplers.make("hebp", compute_reward=ENV.compute_reward, temperature=0.49)
    _, h_state, h_s = fill(hot, make_episodes(ag))
    h_batch = jax.jit(hot.sample, static_argnums=3)(jax.random.key(7), h_state, h_s, 16384)
    h_counts = np.bincount(np.asarray(h_batch.episode_idx), minlength=E)
    assert gtest(h_counts[1:6], energy[1:6] ** 2) > ALPHA
    assert gtest(h_counts[1:6], energy[1:6]) < ALPHA  # power check: exponent 1
    assert np.asarray(batch.relabelled).mean() == pytest.approx(0.8, abs=0.02)
    fut = np.asarray(batch.relabelled)
    assert (np.asarray(batch.goal_t_idx)[fut] > np.asarray(batch.t_idx)[fut]).all()
    # all energies 0: uniform over the stored episodes
    _, state0, s0 = fill(sampler, make_episodes(np.ones((3, T + 1, 2))))
    b0 = jax.jit(sampler.sample, static_argnums=3)(jax.random.key(6), state0, s0, 16384)
    c0 = np.bincount(np.asarray(b0.episode_idx), minlength=E)
    assert gtest(c0, [1, 1, 1, 0, 0, 0, 0, 0]) > ALPHA
    assert gtest(c0, [1.2, 1, 1, 0, 0, 0, 0, 0]) < ALPHA  # power check
    with pytest.raises(ValueError, match=r"hebp.clip_energy must be a number in \(0, inf\]"):
        samplers.make("hebp", compute_reward=ENV.compute_reward, clip_energy=0)
    with pytest.raises(ValueError, match=r"hebp.rotational must be one of False, True"):
        samplers.make("hebp", compute_reward=ENV.compute_reward, rotational="yes")
    rot = samplers.make("hebp", compute_reward=ENV.compute_reward, rotational=True)
    with pytest.raises(ValueError, match=r"needs position \+ quaternion goals"):
        fill(rot, make_episodes(ag))
    assert hebp.options_for("FetchPush-v1") == {}


# --- PER ----------------------------------------------------------------------------------
def _td_batch(sampler, state, s_state, e, t):
    """A batch whose transitions are (e, t): sample, then overwrite the indices."""
    batch = sampler.sample(jax.random.key(0), state, s_state, len(e))
    return batch._replace(episode_idx=jnp.asarray(e, jnp.int32), t_idx=jnp.asarray(t, jnp.int32))


def test_per_priorities_sampling_and_importance_weights():
    from jaxher.samplers import per

    sampler = samplers.make("per", compute_reward=ENV.compute_reward, beta_steps=10)
    _, state, s_state = fill(sampler, make_episodes(RNG.normal(size=(3, T + 1, 2))))
    np.testing.assert_array_equal(s_state.priority[:3], 1.0)  # max priority 1 at first
    np.testing.assert_array_equal(s_state.priority[3:], 0.0)
    e, t = np.repeat(np.arange(3), T), np.tile(np.arange(T), 3)
    td = RNG.uniform(-2, 2, size=3 * T).astype(np.float32)
    td[4] = 0.0
    update = jax.jit(sampler.update)
    s_state = update(s_state, _td_batch(sampler, state, s_state, e, t), jnp.asarray(td))
    want_p = np.abs(td) + 1e-6
    np.testing.assert_allclose(s_state.priority[:3].reshape(-1), want_p, rtol=1e-6)
    assert float(s_state.max_priority) == pytest.approx(want_p.max())
    assert int(s_state.num_updates) == 1
    # a new episode gets the max priority
    eps2 = make_episodes(RNG.normal(size=(1, T + 1, 2)))
    buf = make_episode_buffer(
        capacity=E * T, episode_length=T, obs_size=2, goal_size=2, action_size=2
    )
    state2, slots = buf.add(state, eps2, jax.random.key(1))
    s2 = sampler.on_add(s_state, state2, slots, eps2)
    np.testing.assert_allclose(s2.priority[3], want_p.max())
    # sampling frequencies and weights
    sample = lambda k, b, s: sampler.sample(k, b, s, 16384)
    assert (
        count_traces(
            sample, (jax.random.key(1), state, s_state), (jax.random.key(2), state, s_state)
        )
        == 1
    )
    batch = jax.jit(sample)(jax.random.key(1), state, s_state)
    flat = np.asarray(batch.episode_idx) * T + np.asarray(batch.t_idx)
    counts = np.bincount(flat, minlength=3 * T)
    probs = want_p**0.6
    assert gtest(counts, probs) > ALPHA
    assert gtest(counts, want_p) < ALPHA  # power check: alpha forgotten (alpha = 1)
    P = probs / probs.sum()
    beta = 0.4 + 0.6 * 1 / 10
    w = (3 * T * P[flat]) ** -beta
    np.testing.assert_allclose(batch.weight, w / w.max(), rtol=1e-4)
    assert float(per.annealed_beta(0.4, 10, jnp.asarray(25))) == 1.0
    # beta reaches 1 after beta_steps updates
    for _ in range(10):
        s_state = update(s_state, _td_batch(sampler, state, s_state, e, t), jnp.asarray(td))
    b1 = jax.jit(sample)(jax.random.key(3), state, s_state)
    f1 = np.asarray(b1.episode_idx) * T + np.asarray(b1.t_idx)
    w1 = 1.0 / (3 * T * P[f1])
    np.testing.assert_allclose(b1.weight, w1 / w1.max(), rtol=1e-4)
    fut = np.asarray(batch.relabelled)
    assert (np.asarray(batch.goal_t_idx)[fut] > np.asarray(batch.t_idx)[fut]).all()
    for bad, msg in [
        ({"alpha": -1.0}, r"per.alpha must be a number in \[0, inf\]"),
        ({"beta0": 2.0}, r"per.beta0 must be a number in \[0, 1\]"),
        ({"beta_steps": 0}, r"per.beta_steps must be an int >= 1, got 0"),
    ]:
        with pytest.raises(ValueError, match=msg):
            samplers.make("per", compute_reward=ENV.compute_reward, **bad)


# --- HGR ----------------------------------------------------------------------------------
def test_hgr_pair_and_episode_priorities_sampling_and_weights():
    from jaxher.samplers import hgr

    sampler = samplers.make("hgr", compute_reward=ENV.compute_reward, beta_steps=4)
    _, state, s_state = fill(sampler, make_episodes(RNG.normal(size=(3, T + 1, 2))))
    mask = np.triu(np.ones((T, T), bool))
    np.testing.assert_array_equal(s_state.pair_priority[:3], np.broadcast_to(mask, (3, T, T)))
    np.testing.assert_array_equal(s_state.episode_priority[:4], [1, 1, 1, 0])
    # one update touching every pair (e, i, j > i) of the 3 episodes
    e, i, jm1 = np.nonzero(np.broadcast_to(mask, (3, T, T)))
    td = (RNG.uniform(-1, 1, size=e.size) * np.array([0.1, 1.0, 4.0])[e]).astype(np.float32)
    base = sampler.sample(jax.random.key(0), state, s_state, e.size)
    batch = base._replace(
        episode_idx=jnp.asarray(e, jnp.int32),
        t_idx=jnp.asarray(i, jnp.int32),
        goal_t_idx=jnp.asarray(jm1 + 1, jnp.int32),
        relabelled=jnp.ones(e.size, bool),
    )
    update = jax.jit(sampler.update)
    s_state = update(s_state, batch, jnp.asarray(td))
    raw = np.zeros((3, T, T))
    raw[e, i, jm1] = np.abs(td) + 1e-6
    np.testing.assert_allclose(s_state.pair_priority[:3], raw, rtol=1e-6)
    mean = raw.sum((1, 2)) / mask.sum()
    np.testing.assert_allclose(s_state.episode_priority[:3], mean, rtol=1e-5)
    # non-relabelled transitions leave the priorities alone
    s_same = update(s_state, batch._replace(relabelled=jnp.zeros(e.size, bool)), jnp.asarray(td))
    np.testing.assert_array_equal(s_same.pair_priority, s_state.pair_priority)
    # draws: episode by mean^alpha, pair by raw^alpha'
    sample = lambda k, b, s: sampler.sample(k, b, s, 16384)
    assert (
        count_traces(
            sample, (jax.random.key(1), state, s_state), (jax.random.key(2), state, s_state)
        )
        == 1
    )
    b = jax.jit(sample)(jax.random.key(1), state, s_state)
    be, bi, bj = (np.asarray(x) for x in (b.episode_idx, b.t_idx, b.goal_t_idx))
    assert (bj > bi).all() and (bj <= T).all()
    p_ep = mean**0.6 / (mean**0.6).sum()
    p_pair = raw**0.6 / (raw**0.6).sum((1, 2), keepdims=True)
    probs = p_ep[:, None, None] * p_pair
    counts = np.bincount((be * T + bi) * T + bj - 1, minlength=3 * T * T)
    assert gtest(counts, probs.reshape(-1)) > ALPHA
    wrong = p_ep[:, None, None] * raw / raw.sum((1, 2), keepdims=True)  # alpha' = 1
    assert gtest(counts, wrong.reshape(-1)) < ALPHA  # power check
    no_alpha = (mean / mean.sum())[:, None, None] * p_pair  # episode exponent forgotten
    assert gtest(counts, no_alpha.reshape(-1)) < ALPHA  # power check
    beta = 0.4 + 0.6 * 1 / 4
    w = (p_ep[be] * 3) ** -beta * (p_pair[be, bi, bj - 1] * mask.sum()) ** -beta
    np.testing.assert_allclose(b.weight, w / w.max(), rtol=1e-4)
    assert stats.binomtest(int(np.asarray(b.relabelled).sum()), 16384, 0.8).pvalue > ALPHA
    # max priority for new entries
    assert float(s_state.max_priority) == pytest.approx(raw.max())
    assert hgr.options_for("FetchPush-v1") == {"alpha": 0.8, "beta0": 0.5, "alpha_pair": 0.0}
    samplers.make("hgr", compute_reward=ENV.compute_reward, **hgr.options_for("FetchPush"))
    with pytest.raises(
        ValueError,
        match=r"hgr.strategy must be one of 'future', 'none', got "
        r"'final'",
    ):
        samplers.make("hgr", compute_reward=ENV.compute_reward, strategy="final")
    with pytest.raises(ValueError, match=r"hgr.alpha_pair must be a number in \[0, inf\]"):
        samplers.make("hgr", compute_reward=ENV.compute_reward, alpha_pair=float("nan"))


# --- CHER ---------------------------------------------------------------------------------
def _similarity_np(goals):
    m = len(goals)
    d = np.linalg.norm(goals[:, None] - goals[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    nn = d.argmin(1)
    dist = d[np.arange(m), nn]
    a = np.zeros((m, m))
    a[np.arange(m), nn] = np.exp(-(dist**2) / dist.mean() ** 2)
    s = (a + a.T) / 2
    np.fill_diagonal(s, 1.0)
    return s


def _cher_scores(goals, ag, lam, chosen):
    """Brute force: F(A + c) - F(A) - lam |g_c - ag_c| for every c, F evaluated from scratch."""
    s = _similarity_np(goals)
    F = lambda idx: s[:, list(idx)].max(1).sum() if idx else 0.0
    prox = np.linalg.norm(goals - ag, axis=-1)
    return np.array([F([*chosen, c]) - F(chosen) - lam * prox[c] for c in range(len(goals))])


def test_cher_greedy_matches_brute_force_objective():
    from jaxher.samplers import cher

    m, k, lam = 10, 6, 0.7
    goals = RNG.uniform(0, 1, (m, 2)).astype(np.float32)
    ag = (goals + 0.3 * RNG.normal(size=(m, 2))).astype(np.float32)
    np.testing.assert_allclose(
        cher.similarity(jnp.asarray(goals)), _similarity_np(goals), rtol=1e-5, atol=1e-6
    )
    chosen = np.asarray(
        jax.jit(cher.greedy_select, static_argnums=(4, 5))(
            jax.random.key(0), jnp.asarray(goals), jnp.asarray(ag), lam, k, None
        )
    )
    for step in range(k):  # each pick maximises the objective among the remaining ones
        scores = _cher_scores(goals, ag, lam, list(chosen[:step]))
        scores[chosen[:step]] = -np.inf
        assert chosen[step] == scores.argmax(), (step, chosen, scores)
    sel = np.zeros(m, bool)
    sel[chosen] = True
    s = _similarity_np(goals)
    np.testing.assert_allclose(
        cher.facility_location(jnp.asarray(s), jnp.asarray(sel)),
        s[:, chosen].max(1).sum(),
        rtol=1e-5,
    )


def test_cher_few_random_evaluations_pick_the_best_of_them():
    """num_evals = 2: the first pick is the best of 2 uniformly random distinct candidates."""
    from jaxher.samplers import cher

    m, lam, n = 8, 0.5, 8000
    goals = jnp.asarray(RNG.uniform(0, 1, (m, 2)), jnp.float32)
    ag = jnp.asarray(RNG.uniform(0, 1, (m, 2)), jnp.float32)
    draw = jax.jit(jax.vmap(lambda kk: cher.greedy_select(kk, goals, ag, lam, 3, 2)))
    picks = np.asarray(draw(jax.random.split(jax.random.key(7), n)))
    assert all(len(set(p)) == 3 for p in picks)
    scores = _cher_scores(np.asarray(goals), np.asarray(ag), lam, [])
    rank = np.argsort(np.argsort(scores))  # number of candidates scoring lower
    counts = np.bincount(picks[:, 0], minlength=m)
    assert gtest(counts, rank / (m * (m - 1) / 2)) > ALPHA
    assert gtest(counts, np.ones(m)) < ALPHA  # power check: no evaluation (uniform)
    assert gtest(counts, rank**2) < ALPHA  # power check: best of 3


def test_cher_sampler_groups_schedule_and_config():
    from jaxher.samplers import cher

    sampler = samplers.make(
        "cher",
        compute_reward=ENV.compute_reward,
        num_candidates=8,
        k=4,
        lambda_rate=0.5,
        lambda_period=3,
    )
    _, state, s_state = fill(sampler, make_episodes(RNG.normal(size=(4, T + 1, 2))))
    sample = lambda kk, b, s: sampler.sample(kk, b, s, 8)
    assert (
        count_traces(
            sample, (jax.random.key(0), state, s_state), (jax.random.key(1), state, s_state)
        )
        == 1
    )
    batch = jax.jit(sample)(jax.random.key(0), state, s_state)
    e, t = np.asarray(batch.episode_idx), np.asarray(batch.t_idx)
    for group in np.split(np.stack([e, t, batch.goal_t_idx, batch.relabelled], 1), 2):
        assert len({tuple(r) for r in group}) == 4
    np.testing.assert_array_equal(batch.weight, 1.0)
    update = jax.jit(sampler.update)
    for want in (1, 2, 3):
        s_state = update(s_state, batch, jnp.zeros(8))
        assert int(s_state.num_updates) == want
    with pytest.raises(ValueError, match=r"cher batch_size must be a multiple of k = 4.*got 6"):
        sampler.sample(jax.random.key(0), state, s_state, 6)
    for bad, msg in [
        ({"k": 200}, r"cher.k must be <= num_candidates \(128\), got 200"),
        ({"num_evals": 0}, r"cher.num_evals must be an int >= 1 or None, got 0"),
        ({"lambda_period": 1.5}, r"cher.lambda_period must be an int >= 1"),
    ]:
        with pytest.raises(ValueError, match=msg):
            samplers.make("cher", compute_reward=ENV.compute_reward, **bad)
    assert cher.CHERConfig() == cher.CHERConfig(128, 64, 3, 1e-4, 2000)
    cfg = cher.CHERConfig(lambda_rate=0.5, lambda_period=3)
    lam = [float(cher.proximity_weight(jnp.asarray(s), cfg)) for s in range(5)]
    np.testing.assert_allclose(lam, [1, 1.5, 2.25, 1, 1.5], rtol=1e-6)
    no_reset = cher.CHERConfig(lambda_period=None)
    assert float(cher.proximity_weight(jnp.asarray(10_000), no_reset)) == pytest.approx(
        1.0001**10_000, rel=1e-4
    )


# --- learning -----------------------------------------------------------------------------
# 2 short epochs (10 cycles of 40 steps of 128) on PointReach, two seeds in one vmapped
# program: HER-style samplers reach ~0.5 test success, plain DDPG ~0. DTGSH runs with
# smaller k-DPPs (16 of 24) to keep the test fast on a CPU; the default sizes are
# exercised by benchmarks/samplers.py.
LEARN = {
    "ddpg.hidden_sizes": (64, 64),
    "train.n_test_episodes": 50,
    "train.epochs": 2,
    "train.cycles_per_epoch": 10,
    "train.batch_size": 128,
}
LEARN_OPTIONS = {
    "dtgsh": (("num_candidates", 24), ("k", 16)),
    "dtgsh-lowrank": (("num_candidates", 24), ("k", 16), ("kernel", "lowrank"), ("rank", 8)),
}


def _final_success(sampler, strategy="future"):
    from jaxher.config import Config, with_overrides
    from jaxher.train import make_train

    cfg = with_overrides(
        Config(),
        {
            **LEARN,
            "replay.strategy": strategy,
            "train.sampler": sampler.split("-")[0],
            "train.sampler_options": LEARN_OPTIONS.get(sampler, ()),
        },
    )
    keys = jax.random.split(jax.random.key(0), 2)
    _, metrics = jax.jit(jax.vmap(make_train(cfg).train))(keys)
    return np.asarray(metrics["test_success_rate"][:, -1])


@pytest.fixture(scope="module")
def no_her_success():
    return _final_success("her", strategy="none")


@pytest.mark.parametrize("sampler", ["her", "dtgsh", "dtgsh-lowrank", "hebp", "per", "hgr", "cher"])
def test_every_sampler_learns_point_reach_better_than_no_her(sampler, no_her_success):
    final = _final_success(sampler)
    assert final.min() >= no_her_success.max(), (final, no_her_success)
    assert final.mean() >= no_her_success.mean() + 0.2, (final, no_her_success)


def test_task_options_are_the_reference_tables_and_names_are_checked():
    assert samplers.task_options("dtgsh", "HandManipulateBlockRotateXYZ-v0") == {
        "goal_type": "rotation",
        "sigma": 0.1,
        "clip": None,
    }
    assert samplers.task_options("hgr", "FetchPush") == {
        "alpha": 0.8,
        "beta0": 0.5,
        "alpha_pair": 0.0,
    }
    assert samplers.task_options("her", "FetchPush") == {}
    with pytest.raises(ValueError, match="unknown sampler 'nope'; allowed: cher, dtgsh"):
        samplers.task_options("nope", "FetchPush")


_WITHOUT_SIMULATORS = """
from jaxher.testing import refuse_imports

refuse_imports(
    {"brax", "envs", "gymnasium", "gymnasium_robotics", "mujoco", "mujoco_warp", "warp"},
    "imported by the learner's pieces",
)
import jax
import jax.numpy as jnp

from jaxher import dpp, samplers
from jaxher.config import DDPGConfig, ReplayConfig
from jaxher.ddpg import make_ddpg
from jaxher.networks import make_networks
from jaxher.normalizer import make_input_normalizer
from jaxher.replay import make_episode_buffer

reward = lambda ag, g, info=None: -(jnp.linalg.norm(ag - g, axis=-1) > 0.05).astype(jnp.float32)
for name in samplers.registered():
    samplers.make(name, compute_reward=reward)
nets = make_networks(4, 2, 2, hidden_sizes=(8,))
make_ddpg(nets, make_input_normalizer(4, 2), DDPGConfig(), gamma=0.98, clip_return=50.0)
make_episode_buffer(capacity=10, episode_length=5, obs_size=4, goal_size=2, action_size=2)
ReplayConfig()
print(float(dpp.logdet_psd(jnp.eye(3))))
"""


def test_samplers_and_learner_pieces_import_without_the_simulators():
    """Other JAX code (and the GPU image, which lacks MuJoCo and brax) imports the samplers,
    the DPP toolkit, DDPG, replay and their configs with the env stack refused."""
    import os
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _WITHOUT_SIMULATORS],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "0.0"
