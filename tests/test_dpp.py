"""Tests of jaxher.dpp against brute force, NumPy float64 and exact distributions.

Statistical tests: G-test of sampled k-subset frequencies against the exact k-DPP
probabilities det(L'_S) / e_k (enumerated in float64), cells with expected count < 5
pooled, alpha = 1e-3, fixed seeds. ``test_gtest_rejects_wrong_samplers`` shows the same
test rejects uniform, quality-only and greedy samplers and a k-DPP of a mildly wrong kernel.
Compiled shapes are few and shared (module-level jitted functions) to keep compiles low.
"""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxher import dpp
from jaxher.testing import TraceCounter, count_traces

ALPHA = 1e-3
NUM_SAMPLES = 30_000
RTOL32 = dpp.DEFAULT_RTOL_EPS * float(np.finfo(np.float32).eps)


# ------------------------------------------------------------------------------------
# float64 references
# ------------------------------------------------------------------------------------


def floored_kernel(L: np.ndarray, rtol: float = RTOL32) -> np.ndarray:
    """The kernel L' the samplers are exact for: eigenvalues raised to rtol * lambda_max."""
    L = 0.5 * (L + L.T)
    lam, vecs = np.linalg.eigh(L)
    floor = rtol * (lam[-1] if lam[-1] > 0 else 1.0)
    return (vecs * np.maximum(lam, floor)) @ vecs.T


def kdpp_exact(L: np.ndarray, k: int, rtol: float = RTOL32):
    """All k-subsets (as bit codes) and their exact k-DPP probabilities under L'."""
    lf = floored_kernel(np.asarray(L, np.float64), rtol)
    subsets = list(itertools.combinations(range(lf.shape[0]), k))
    dets = np.array([np.linalg.det(lf[np.ix_(s, s)]) for s in subsets])
    codes = np.array([sum(1 << i for i in s) for s in subsets])
    return codes, dets / dets.sum()


def dpp_exact(L: np.ndarray):
    """All subsets (bit codes) and their DPP probabilities det(L_S) / det(L + I)."""
    L = np.asarray(L, np.float64)
    m = L.shape[0]
    codes = np.arange(2**m)
    dets = []
    for code in codes:
        s = [i for i in range(m) if code >> i & 1]
        dets.append(np.linalg.det(L[np.ix_(s, s)]) if s else 1.0)
    return codes, np.array(dets) / np.linalg.det(L + np.eye(m))


def subset_codes(samples: np.ndarray) -> np.ndarray:
    samples = np.asarray(samples, np.int64)
    return np.sum(np.left_shift(1, samples), axis=-1)


def g_test_pvalue(sample_codes: np.ndarray, codes: np.ndarray, probs: np.ndarray) -> float:
    """G-test p-value of observed subset codes against exact cell probabilities.

    Cells (ascending expected count) are pooled until every pooled cell expects >= 5. A
    code outside ``codes`` (a repeated index, a wrong size) gives p = 0.
    """
    position = {int(c): i for i, c in enumerate(codes)}
    if any(int(c) not in position for c in np.unique(sample_codes)):
        return 0.0
    counts = np.bincount([position[int(c)] for c in sample_codes], minlength=len(codes))
    expected = probs * len(sample_codes)
    order = np.argsort(expected)
    obs_cells, exp_cells, acc_o, acc_e = [], [], 0.0, 0.0
    for i in order:
        acc_o += counts[i]
        acc_e += expected[i]
        if acc_e >= 5.0:
            obs_cells.append(acc_o)
            exp_cells.append(acc_e)
            acc_o = acc_e = 0.0
    if acc_e > 0 or acc_o > 0:  # leftover tail joins the last (largest) cell
        obs_cells[-1] += acc_o
        exp_cells[-1] += acc_e
    obs, exp = np.array(obs_cells), np.array(exp_cells)
    nz = obs > 0
    g = 2.0 * np.sum(obs[nz] * np.log(obs[nz] / exp[nz]))
    return float(stats.chi2.sf(g, len(obs) - 1))


def random_psd(seed: int, m: int, rank: int | None = None, scale: float = 1.0) -> np.ndarray:
    x = np.random.default_rng(seed).normal(size=(m, rank or m)) * scale
    return x @ x.T / (rank or m)


def rbf_np(x: np.ndarray, sigma: float) -> np.ndarray:
    d2 = np.sum((x[:, None] - x[None]) ** 2, axis=-1)
    return np.exp(-d2 / (2 * sigma**2))


def near_singular_rbf(m: int = 6) -> np.ndarray:
    """Close points, wide sigma: relative spectrum 1, 9e-4, 3e-4, 1e-4, 4e-7, 8e-8."""
    x = np.random.default_rng(3).uniform(0.0, 0.1, (m, 3))
    return rbf_np(x, 1.0)


def with_duplicate(L: np.ndarray, src: int, dst: int) -> np.ndarray:
    """Item dst becomes an exact copy of item src (rank drops by one)."""
    idx = np.arange(L.shape[0])
    idx[dst] = src
    return L[np.ix_(idx, idx)]


def keys(seed: int, n: int = NUM_SAMPLES) -> jax.Array:
    return jax.random.split(jax.random.key(seed), n)


# ------------------------------------------------------------------------------------
# Shared compiled functions (one compile per shape).
# ------------------------------------------------------------------------------------

# Each is wrapped in a TraceCounter so that test_jit_no_retrace can check, without new
# compiles, that fresh values of an already compiled shape do not retrace.
COUNTERS = {
    "sample_kdpp": TraceCounter(
        lambda ks, L, k: jax.vmap(lambda key: dpp.sample_kdpp(key, L, k))(ks)
    ),
    "sample_kdpp_dual": TraceCounter(
        lambda ks, B, k: jax.vmap(lambda key: dpp.sample_kdpp_dual(key, B, k))(ks)
    ),
    "sample_kdpp_lowrank": TraceCounter(
        lambda ks, L, k, rank: jax.vmap(lambda key: dpp.sample_kdpp_lowrank(key, L, k, rank=rank))(
            ks
        )
    ),
    "pivoted_cholesky": TraceCounter(dpp.pivoted_cholesky),
    "lowrank_certificate": TraceCounter(dpp.lowrank_certificate),
    "sample_dpp": TraceCounter(lambda ks, L: jax.vmap(lambda key: dpp.sample_dpp(key, L))(ks)),
    "kdpp_log_prob": TraceCounter(jax.vmap(dpp.kdpp_log_prob, in_axes=(None, 0))),
    "dpp_log_prob": TraceCounter(jax.vmap(dpp.dpp_log_prob, in_axes=(None, 0))),
    "greedy_map_dpp": TraceCounter(dpp.greedy_map_dpp),
    "trajectory_diversity": TraceCounter(dpp.trajectory_diversity),
    "trajectory_diversity_grad": TraceCounter(
        jax.grad(lambda x, window: jnp.sum(dpp.trajectory_diversity(x, window)))
    ),
}
sample_kdpp_many = jax.jit(COUNTERS["sample_kdpp"], static_argnums=2)
sample_dual_many = jax.jit(COUNTERS["sample_kdpp_dual"], static_argnums=2)
sample_lowrank_many = jax.jit(COUNTERS["sample_kdpp_lowrank"], static_argnums=(2, 3))
pivoted = jax.jit(COUNTERS["pivoted_cholesky"], static_argnums=1)
certificate = jax.jit(COUNTERS["lowrank_certificate"], static_argnums=1)
sample_dpp_many = jax.jit(COUNTERS["sample_dpp"])
kdpp_log_prob_all = jax.jit(COUNTERS["kdpp_log_prob"])
dpp_log_prob_all = jax.jit(COUNTERS["dpp_log_prob"])
greedy = jax.jit(COUNTERS["greedy_map_dpp"], static_argnums=1)
diversity = jax.jit(COUNTERS["trajectory_diversity"], static_argnums=(1, 2))
diversity_grad = jax.jit(COUNTERS["trajectory_diversity_grad"], static_argnums=1)


def assert_kdpp_matches(samples, L, k, rtol=RTOL32):
    samples = np.asarray(samples)
    assert samples.dtype == np.int32 and samples.shape == (NUM_SAMPLES, k)
    assert np.all(np.sort(samples, axis=1)[:, 1:] != np.sort(samples, axis=1)[:, :-1])
    codes, probs = kdpp_exact(L, k, rtol)
    p = g_test_pvalue(subset_codes(samples), codes, probs)
    assert p > ALPHA, f"G-test p-value {p:.2e} <= {ALPHA}"


# ------------------------------------------------------------------------------------
# Exact distribution of the k-DPP samplers.
# ------------------------------------------------------------------------------------

KDPP_CASES = {
    "random_psd_a": (random_psd(0, 6), 3),
    "random_psd_b": (random_psd(1, 6, scale=2.0), 3),
    "random_psd_m8_k2": (random_psd(2, 8), 2),
    "random_psd_m7_k4": (random_psd(3, 7), 4),
    "near_singular_rbf": (near_singular_rbf(), 3),
    "near_singular_rbf_k_above_rank": (near_singular_rbf(), 5),
    "duplicate_item": (with_duplicate(random_psd(4, 6), 1, 4), 3),
    "rank2_k3": (random_psd(5, 6, rank=2), 3),
    "all_ones_uniform": (np.ones((6, 6)), 3),
    "zero_uniform": (np.zeros((6, 6)), 3),
    # k > m / 2: sample_kdpp draws the m - k items left out (as random_psd_m7_k4 and
    # near_singular_rbf_k_above_rank do).
    "random_psd_m6_k5": (random_psd(6, 6, scale=1.5), 5),
    "rank2_k4": (random_psd(5, 6, rank=2), 4),
}


@pytest.mark.parametrize("name", list(KDPP_CASES))
def test_sample_kdpp_exact_distribution(name):
    L, k = KDPP_CASES[name]
    samples = sample_kdpp_many(keys(10), jnp.asarray(L, jnp.float32), k)
    assert_kdpp_matches(samples, L, k)


@pytest.mark.parametrize(
    "name,through_complement", [("random_psd_a", True), ("random_psd_m7_k4", False)]
)
def test_sample_kdpp_both_paths_exact(name, through_complement):
    # sample_kdpp takes the complement path for k > m / 2 only (fewer steps); either path is
    # exact for any k, and benchmarks/dpp.py times the one not taken beside it.
    L, k = KDPP_CASES[name]
    rtol = dpp._resolve_rtol(None, jnp.float32)
    many = jax.jit(
        jax.vmap(
            lambda key, L: dpp._sample_kdpp(key, L, k, rtol, through_complement=through_complement),
            (0, None),
        )
    )
    assert_kdpp_matches(many(keys(15), jnp.asarray(L, jnp.float32)), L, k)


def test_sample_kdpp_k_equals_m_is_every_item():
    samples = np.asarray(sample_kdpp_many(keys(13, 64), jnp.asarray(random_psd(7, 5)), 5))
    np.testing.assert_array_equal(np.sort(samples, axis=1), np.tile(np.arange(5), (64, 1)))
    assert len({tuple(row) for row in samples}) > 1  # in random order


@pytest.mark.parametrize("name", ["random_psd_a", "random_psd_m6_k5"])
def test_sample_kdpp_order_is_exchangeable(name):
    # Both paths return the set in uniformly random order: the chain rule's sequence of a
    # projection DPP has probability det(K_x) / k!, symmetric in its order, and the
    # complement path shuffles. So the first two positions (i, j) are an ordered pair of
    # the set drawn uniformly: P = P(i, j in S) / (k (k - 1)).
    L, k = KDPP_CASES[name]
    samples = np.asarray(sample_kdpp_many(keys(14), jnp.asarray(L, jnp.float32), k))
    codes, probs = kdpp_exact(L, k)
    m = L.shape[0]
    pair_probs = np.zeros((m, m))
    for code, p in zip(codes, probs, strict=True):
        items = [i for i in range(m) if code >> i & 1]
        for i, j in itertools.permutations(items, 2):
            pair_probs[i, j] += p / (k * (k - 1))
    cells = [(i, j) for i in range(m) for j in range(m) if i != j]
    pair_codes = samples[:, 0] * m + samples[:, 1]
    p = g_test_pvalue(
        pair_codes,
        np.array([i * m + j for i, j in cells]),
        np.array([pair_probs[c] for c in cells]),
    )
    assert p > ALPHA, f"G-test p-value {p:.2e} <= {ALPHA}"


@pytest.fixture
def parallel_formulation(monkeypatch):
    """Traces the accelerator branch (log-depth ESP table and walk) on this CPU."""
    monkeypatch.setattr(dpp, "_PARALLEL_EVERYWHERE", True)


@pytest.mark.parametrize("name", ["random_psd_m7_k4", "near_singular_rbf_k_above_rank", "rank2_k3"])
def test_sample_kdpp_parallel_formulation_exact_distribution(name, parallel_formulation):
    L, k = KDPP_CASES[name]
    many = jax.jit(jax.vmap(dpp.sample_kdpp, (0, None, None)), static_argnums=2)
    assert_kdpp_matches(many(keys(10), jnp.asarray(L, jnp.float32), k), L, k)


def test_parallel_esp_table_and_walk_match_sequential():
    rng = np.random.default_rng(3)
    for m, k in [(1, 1), (7, 3), (30, 10), (100, 64)]:
        log_lam = jnp.asarray(np.log(rng.uniform(1e-6, 3.0, m)), jnp.float32)
        log_lam = log_lam.at[0].set(-jnp.inf)  # a zero eigenvalue
        init = dpp._esp_init(k, jnp.float32)
        seq = np.asarray(jax.jit(dpp._esp_table_scan)(log_lam, init))
        par = np.asarray(jax.jit(dpp._esp_table_assoc)(log_lam, init))
        np.testing.assert_array_equal(np.isneginf(par), np.isneginf(seq))
        finite = np.isfinite(seq)
        np.testing.assert_allclose(par[finite], seq[finite], rtol=2e-5, atol=2e-5)
        # The walk: identical decisions on identical inputs (the sequential table feeds both).
        table = jnp.asarray(seq)
        prev, cur = table[:, :-1].T, table[:, 1:].T
        for seed in range(5):
            log_u = jnp.log(jax.random.uniform(jax.random.key(seed), (m,), minval=1e-30))
            xs = (log_lam[::-1], prev[::-1], cur[::-1], log_u)

            def step(r, x):
                log_lam_n, prev_n, cur_n, log_u_n = x
                log_p = log_lam_n + prev_n[jnp.maximum(r - 1, 0)] - cur_n[r]
                take = (r > 0) & (log_u_n < log_p)
                return r - take.astype(r.dtype), take

            want_r, want_take = jax.lax.scan(step, jnp.int32(k), xs)
            got_r, got_take = jax.jit(dpp._walk_assoc, static_argnums=1)(xs, k)
            np.testing.assert_array_equal(np.asarray(got_take), np.asarray(want_take))
            assert int(got_r) == int(want_r) == (0 if m > k else 1)  # m == k: item 0 is 0


def test_parallel_esp_table_grad_finite():
    grad = jax.grad(lambda x: dpp._esp_table_assoc(x, dpp._esp_init(4, jnp.float32))[4, -1])(
        jnp.zeros(6)
    )
    np.testing.assert_allclose(np.asarray(grad), np.full(6, 4 / 6), rtol=1e-5)


def test_all_ones_and_zero_kernels_are_uniform():
    # Exchangeable kernels: the k-DPP of the floored kernel is uniform over k-subsets.
    _, probs = kdpp_exact(np.ones((6, 6)), 3)
    np.testing.assert_allclose(probs, np.full(20, 1 / 20), rtol=1e-9)
    _, probs = kdpp_exact(np.zeros((6, 6)), 3)
    np.testing.assert_allclose(probs, np.full(20, 1 / 20), rtol=1e-9)


@pytest.mark.parametrize(
    "name,rank,k",
    [("k_below_rank", 4, 3), ("k_above_rank", 2, 3)],
)
def test_sample_kdpp_dual_exact_distribution(name, rank, k):
    b = np.random.default_rng(6).normal(size=(6, rank))
    samples = sample_dual_many(keys(11), jnp.asarray(b, jnp.float32), k)
    assert_kdpp_matches(samples, b @ b.T, k)


def lowrank_kernel(L: np.ndarray, rank: int, rtol: float = RTOL32) -> np.ndarray:
    """float64 L~ = floor I + A that sample_kdpp_lowrank draws from (its docstring).

    Built from the float32 factor that :func:`jaxher.dpp.pivoted_cholesky` returns (the
    pivots are discrete, so the same factor the sampler uses), with the dual eigenvalues
    at or below the floor dropped.
    """
    g = np.asarray(pivoted(jnp.asarray(L, jnp.float32), rank)[0], np.float64)
    mu, w = np.linalg.eigh(g.T @ g)
    floor = rtol * (mu[-1] if mu[-1] > 0 else 1.0)
    v = g @ w[:, mu > floor] / np.sqrt(mu[mu > floor])
    return floor * np.eye(L.shape[0]) + (v * mu[mu > floor]) @ v.T


# Full-rank factors (rank = m, or the kernel's rank): the target is the k-DPP of L itself.
LOWRANK_EXACT_CASES = {
    "random_psd_a": ("random_psd_a", 6),
    "random_psd_m7_k4": ("random_psd_m7_k4", 7),
    "near_singular_rbf_k_above_rank": ("near_singular_rbf_k_above_rank", 6),
    "duplicate_item": ("duplicate_item", 6),
    "rank2_k3_rank2": ("rank2_k3", 2),
    "all_ones_rank1": ("all_ones_uniform", 1),
    "zero_uniform": ("zero_uniform", 3),
}


@pytest.mark.parametrize("name", list(LOWRANK_EXACT_CASES))
def test_sample_kdpp_lowrank_exact_distribution(name):
    case, rank = LOWRANK_EXACT_CASES[name]
    L, k = KDPP_CASES[case]
    samples = sample_lowrank_many(keys(12), jnp.asarray(L, jnp.float32), k, rank)
    assert_kdpp_matches(samples, L, k)


@pytest.mark.parametrize("case,rank", [("random_psd_a", 3), ("near_singular_rbf", 3)])
def test_sample_kdpp_lowrank_below_rank_is_the_nystrom_kdpp(case, rank):
    # rank below L's numerical rank: the draw is exact for L~ (pivoted Nystrom + floor),
    # and measurably not for L.
    L, k = KDPP_CASES[case]
    samples = sample_lowrank_many(keys(13), jnp.asarray(L, jnp.float32), k, rank)
    assert_kdpp_matches(samples, lowrank_kernel(L, rank), k)
    codes, probs = kdpp_exact(L, k)
    assert g_test_pvalue(subset_codes(np.asarray(samples)), codes, probs) < ALPHA


def test_sample_kdpp_lowrank_parallel_formulation(parallel_formulation):
    # The walk from a traced count through the log-depth formulation (off-CPU branch).
    L, k = KDPP_CASES["random_psd_m7_k4"]
    many = jax.jit(jax.vmap(lambda key, L: dpp.sample_kdpp_lowrank(key, L, k, rank=7), (0, None)))
    assert_kdpp_matches(many(keys(14), jnp.asarray(L, jnp.float32)), L, k)


def test_walk_from_traced_count_matches_sequential():
    # _select_eigenvectors(count=c) picks exactly c, and both formulations agree.
    lam = jnp.asarray(np.random.default_rng(1).uniform(0.1, 2.0, 9), jnp.float32)
    table = dpp.elementary_symmetric_log(jnp.log(lam), 5)
    u = jax.random.uniform(jax.random.key(3), (64, 9), minval=1e-30)
    xs = (jnp.log(lam)[::-1], table[:, :-1].T[::-1], table[:, 1:].T[::-1])
    seq = jax.vmap(lambda uu, c: dpp._select_eigenvectors(uu, jnp.log(lam), table, 5, c), (0, None))
    par = jax.vmap(lambda uu, c: dpp._walk_assoc((*xs, jnp.log(uu)), 5, c), (0, None))
    for count in range(6):
        take, left = seq(u, jnp.int32(count))
        np.testing.assert_array_equal(np.asarray(take).sum(axis=1), count)
        np.testing.assert_array_equal(left, 0)
        par_left, par_take = par(u, jnp.int32(count))
        np.testing.assert_array_equal(np.asarray(par_take)[:, ::-1], take)
        np.testing.assert_array_equal(par_left, left)


def pivoted_cholesky_np(L: np.ndarray, rank: int, tol: float):
    """float64 greedy-pivoted partial Cholesky, the textbook loop."""
    m = L.shape[0]
    g = np.zeros((m, rank))
    resid = np.diag(L).astype(np.float64).copy()
    pivots, avail = [], np.ones(m, bool)
    for s in range(rank):
        gain = np.where(avail & (resid > tol), resid, 0.0)
        j = int(np.argmax(np.where(avail, gain, -np.inf)))
        if resid[j] > tol:
            g[:, s] = (L[j] - g @ g[j]) / np.sqrt(resid[j])
        resid = resid - g[:, s] ** 2
        avail[j] = False
        pivots.append(j)
    return g, resid, pivots


@pytest.mark.parametrize("rank", [2, 4, 6])
def test_pivoted_cholesky_matches_numpy_and_certifies_its_error(rank):
    L = random_psd(60, 6, rank=4)
    g, resid, pivots = pivoted(jnp.asarray(L, jnp.float32), rank)
    tol = RTOL32 * np.max(np.diag(L))
    g_np, resid_np, pivots_np = pivoted_cholesky_np(L, rank, tol)
    assert np.asarray(pivots).tolist() == pivots_np and pivots.dtype == jnp.int32
    np.testing.assert_allclose(g, g_np, atol=1e-5)
    np.testing.assert_allclose(resid, resid_np, atol=1e-5)
    error = L - np.asarray(g, np.float64) @ np.asarray(g, np.float64).T
    np.testing.assert_allclose(np.diag(error), resid, atol=1e-5)
    # E is the Schur complement: PSD, so trace(E) bounds its norm.
    assert np.linalg.eigvalsh(error).min() > -1e-5
    assert np.linalg.norm(error, 2) <= np.sum(np.asarray(resid, np.float64)) + 1e-5
    if rank >= 4:  # L's rank is 4: the factor is exact, later columns are zero
        assert np.abs(error).max() < 1e-5
        np.testing.assert_array_equal(np.asarray(g)[:, 4:], 0.0)


@pytest.mark.parametrize("rank", [2, 3, 4, 6])
def test_lowrank_certificate_is_the_error_trace_over_the_samplers_floor(rank):
    L = random_psd(60, 6, rank=4)
    g_np, resid_np, _ = pivoted_cholesky_np(L, rank, RTOL32 * np.max(np.diag(L)))
    floor = RTOL32 * np.linalg.eigvalsh(g_np.T @ g_np)[-1]
    cert = float(certificate(jnp.asarray(L, jnp.float32), rank))
    if rank < 4:  # below L's rank: many floors off
        np.testing.assert_allclose(cert, np.sum(resid_np) / floor, rtol=1e-3)
        assert cert > 1e3
    else:  # float32 rounding of an exact factor, well under one floor
        assert 0.0 <= cert < 0.1


@pytest.mark.parametrize(
    "case,rank,certified",
    [(case, rank, True) for case, rank in LOWRANK_EXACT_CASES.values()]
    + [("random_psd_a", 3, False), ("near_singular_rbf", 3, False)],
)
def test_lowrank_certificate_separates_the_exact_cases_from_the_nystrom_ones(case, rank, certified):
    # The cases the G-tests above find exact for L (certified) and those they find drawn
    # from the Nystrom kernel instead.
    L = jnp.asarray(KDPP_CASES[case][0], jnp.float32)
    assert (float(certificate(L, rank)) <= 1.0) == certified


def test_gtest_rejects_wrong_samplers():
    L, k = KDPP_CASES["random_psd_a"][0], 3
    codes, probs = kdpp_exact(L, k)
    rng = np.random.default_rng(0)
    # Uniform k-subsets.
    uniform = np.argsort(rng.random((NUM_SAMPLES, 6)), axis=1)[:, :k]
    assert g_test_pvalue(subset_codes(uniform), codes, probs) < ALPHA
    # Quality only: k items without replacement proportional to diag(L) (Gumbel top-k).
    scores = np.log(np.diag(L)) + rng.gumbel(size=(NUM_SAMPLES, 6))
    quality = np.argsort(-scores, axis=1)[:, :k]
    assert g_test_pvalue(subset_codes(quality), codes, probs) < ALPHA
    # Greedy MAP (deterministic).
    top = np.asarray(greedy(jnp.asarray(L, jnp.float32), 6))[:k]  # greedy prefixes are greedy
    top = np.tile(top, (NUM_SAMPLES, 1))
    assert g_test_pvalue(subset_codes(top), codes, probs) < ALPHA
    # An exact k-DPP of a mildly wrong kernel (item 0's quality scaled by 1.25).
    scale = np.ones(6)
    scale[0] = 1.25
    wrong = sample_kdpp_many(keys(12), jnp.asarray(L * np.outer(scale, scale), jnp.float32), k)
    assert g_test_pvalue(subset_codes(np.asarray(wrong)), codes, probs) < ALPHA
    # ...while the right sampler passes with the same keys.
    right = sample_kdpp_many(keys(12), jnp.asarray(L, jnp.float32), k)
    assert g_test_pvalue(subset_codes(np.asarray(right)), codes, probs) > ALPHA


def test_sample_dpp_exact_distribution():
    L = random_psd(7, 5, scale=1.2)
    masks = np.asarray(sample_dpp_many(keys(13), jnp.asarray(L, jnp.float32)))
    assert masks.shape == (NUM_SAMPLES, 5) and masks.dtype == np.bool_
    sample_codes = masks.astype(np.int64) @ (1 << np.arange(5))
    codes, probs = dpp_exact(L)
    np.testing.assert_allclose(probs.sum(), 1.0, rtol=1e-9)
    assert np.any(sample_codes == 0)  # the empty set occurs
    assert g_test_pvalue(sample_codes, codes, probs) > ALPHA
    # The same test rejects a sampler of the wrong DPP (kernel scaled by 1.3).
    wrong = np.asarray(sample_dpp_many(keys(13), jnp.asarray(1.3 * L, jnp.float32)))
    assert g_test_pvalue(wrong.astype(np.int64) @ (1 << np.arange(5)), codes, probs) < ALPHA


# ------------------------------------------------------------------------------------
# Probabilities and ESPs.
# ------------------------------------------------------------------------------------


# float32 against float64 brute force: ~1e-6 relative on the well-conditioned kernels, 1.6e-3
# on the near-singular RBF (its small eigenvalues lose digits), each with ~6x room.
@pytest.mark.parametrize(
    ("name", "rtol"),
    [("random_psd_a", 1e-5), ("near_singular_rbf", 1e-2), ("duplicate_item", 1e-5)],
)
def test_kdpp_log_prob_matches_exact_and_sums_to_one(name, rtol):
    L, k = KDPP_CASES[name]
    subsets = np.array(list(itertools.combinations(range(6), k)), np.int32)
    log_p = np.asarray(kdpp_log_prob_all(jnp.asarray(L, jnp.float32), jnp.asarray(subsets)))
    assert np.all(np.isfinite(log_p))
    np.testing.assert_allclose(np.exp(log_p).sum(), 1.0, rtol=2e-4)
    _, probs = kdpp_exact(L, k)
    np.testing.assert_allclose(np.exp(log_p), probs, rtol=rtol, atol=1e-7)


def test_kdpp_log_prob_repeated_index_and_grad():
    L_np = KDPP_CASES["random_psd_a"][0]
    L = jnp.asarray(L_np, jnp.float32)
    assert dpp.kdpp_log_prob(L, jnp.array([1, 1, 2])) == -jnp.inf
    subset = jnp.array([0, 2, 4])
    grad = jax.jit(jax.grad(dpp.kdpp_log_prob))(L, subset)
    assert np.all(np.isfinite(np.asarray(grad)))
    # Directional derivative against central differences in float64 NumPy.
    direction = random_psd(8, 6)

    def log_prob_np(a):
        lam = np.linalg.eigvalsh(a)
        s = np.asarray(subset)
        e3 = sum(np.prod(c) for c in itertools.combinations(lam, 3))
        return np.log(np.linalg.det(a[np.ix_(s, s)])) - np.log(e3)

    h = 1e-5
    fd = (log_prob_np(L_np + h * direction) - log_prob_np(L_np - h * direction)) / (2 * h)
    np.testing.assert_allclose(np.sum(np.asarray(grad) * direction), fd, rtol=1e-2)


def test_dpp_log_prob_sums_to_one():
    L = random_psd(7, 5, scale=1.2)
    masks = (np.arange(32)[:, None] >> np.arange(5)) & 1
    log_p = np.asarray(dpp_log_prob_all(jnp.asarray(L, jnp.float32), jnp.asarray(masks, bool)))
    _, probs = dpp_exact(L)
    np.testing.assert_allclose(np.exp(log_p), probs, rtol=1e-3)
    np.testing.assert_allclose(np.exp(log_p).sum(), 1.0, rtol=1e-5)


def brute_force_esp(lam: np.ndarray, k: int) -> np.ndarray:
    m = len(lam)
    table = np.zeros((k + 1, m + 1))
    for n in range(m + 1):
        for order in range(k + 1):
            table[order, n] = sum(np.prod(c) for c in itertools.combinations(lam[:n], order))
    return table


def test_elementary_symmetric_log_brute_force():
    lam = np.random.default_rng(0).uniform(0.1, 3.0, 6)
    table = np.asarray(dpp.elementary_symmetric_log(jnp.log(jnp.asarray(lam, jnp.float32)), 4))
    expected = brute_force_esp(lam, 4)
    assert table.shape == (5, 7)
    assert np.all(table[0] == 0.0)
    assert np.all(np.isneginf(table[expected == 0]))
    np.testing.assert_allclose(np.exp(table[expected > 0]), expected[expected > 0], rtol=1e-5)


def test_elementary_symmetric_log_linear_recursion_and_underflow():
    lam = np.random.default_rng(1).uniform(0.1, 2.0, 30)
    linear = np.zeros((11, 31))
    linear[0] = 1.0
    for n in range(1, 31):
        linear[1:, n] = linear[1:, n - 1] + lam[n - 1] * linear[:-1, n - 1]
    log_lam = jnp.log(jnp.asarray(lam, jnp.float32))
    table = np.asarray(dpp.elementary_symmetric_log(log_lam, 10))
    ok = linear > 0
    np.testing.assert_allclose(table[ok], np.log(linear[ok]), atol=2e-5 * 30)
    # Scaling every lambda by c = 1e-30 multiplies e_l by c^l (1e-300: zero in float32
    # linear space); the log-space table stays exact.
    shift = math.log(1e-30)
    scaled = np.asarray(dpp.elementary_symmetric_log(log_lam + shift, 10))
    expected = table + np.arange(11)[:, None] * shift
    np.testing.assert_allclose(scaled[ok], expected[ok], atol=1e-3, rtol=1e-6)


def test_elementary_symmetric_log_grad_finite():
    grad = jax.grad(lambda x: dpp.elementary_symmetric_log(x, 4)[4, -1])(jnp.zeros(6))
    # d log e_4 / d log lambda_i = P(i in S) under the uniform 4-of-6 k-DPP = 4 / 6.
    np.testing.assert_allclose(np.asarray(grad), np.full(6, 4 / 6), rtol=1e-5)


# ------------------------------------------------------------------------------------
# Rank-deficient kernels, realistic shapes, determinism, batching, tracing.
# ------------------------------------------------------------------------------------


# All (6, 2) so that the dual sampler compiles once for them.
FEATURES = {
    "zero": np.zeros((6, 2)),
    "ones": np.stack([np.ones(6), np.zeros(6)], axis=1),  # all-ones kernel
    "duplicates": np.random.default_rng(9).normal(size=(6, 2))[[0, 0, 2, 2, 4, 5]],
    "rank1": np.random.default_rng(10).normal(size=(6, 1)) * np.array([1.0, 0.0]),
}


@pytest.mark.parametrize("name", list(FEATURES))
def test_rank_deficient_kernels_give_distinct_indices(name):
    b = FEATURES[name]
    L = jnp.asarray(b @ b.T, jnp.float32)
    B = jnp.asarray(b, jnp.float32)
    lowrank = lambda ks, L, k: sample_lowrank_many(ks, L, k, 3)
    for sampler, arg in ((sample_kdpp_many, L), (sample_dual_many, B), (lowrank, L)):
        out = np.asarray(sampler(keys(20), arg, 3))
        assert out.min() >= 0 and out.max() < 6
        assert np.all(np.diff(np.sort(out, axis=1), axis=1) > 0)
        # k = m: every item, in some order.
        out = np.asarray(sampler(keys(21), arg, 6))
        np.testing.assert_array_equal(np.sort(out, axis=1), np.tile(np.arange(6), (len(out), 1)))
    assert sorted(np.asarray(greedy(L, 6)).tolist()) == list(range(6))
    assert np.isfinite(float(dpp.kdpp_log_prob(L, jnp.array([0, 2, 4]))))


def test_chain_rule_never_repeats_when_residuals_vanish():
    # A degenerate basis (all-zero, or rank 1 for 3 draws): every residual is ~0 after at
    # most one draw, and the chain rule must still return fresh indices.
    u = jax.random.uniform(jax.random.key(0), (256, 3, 6), minval=1e-30)
    rank1 = jnp.tile(jnp.asarray(np.random.default_rng(0).normal(size=(6, 1))), (1, 3))
    for basis in (jnp.zeros((6, 3)), rank1 / jnp.linalg.norm(rank1[:, 0])):
        out = np.asarray(jax.jit(jax.vmap(dpp._chain_rule, (0, None)))(u, basis))
        assert np.all(np.diff(np.sort(out, axis=1), axis=1) > 0)


def test_sample_dpp_extreme_kernels():
    ks = keys(22)
    assert not np.any(np.asarray(sample_dpp_many(ks, jnp.zeros((5, 5)))))
    assert np.all(np.asarray(sample_dpp_many(ks, 1e9 * jnp.eye(5))))


def test_greedy_rank_exhausted_picks_lowest_unchosen():
    assert np.asarray(greedy(jnp.ones((6, 6)), 6)).tolist() == list(range(6))
    assert np.asarray(greedy(jnp.zeros((6, 6)), 6)).tolist() == list(range(6))


def brute_force_greedy(L: np.ndarray, k: int) -> list[int]:
    chosen: list[int] = []
    for _ in range(k):
        rest = [i for i in range(L.shape[0]) if i not in chosen]
        dets = [np.linalg.det(L[np.ix_([*chosen, i], [*chosen, i])]) for i in rest]
        chosen.append(rest[int(np.argmax(dets))])
    return chosen


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_greedy_map_matches_brute_force(seed):
    L = random_psd(30 + seed, 8)
    out = np.asarray(greedy(jnp.asarray(L, jnp.float32), 5))
    assert out.dtype == np.int32
    assert out.tolist() == brute_force_greedy(L, 5)


def test_greedy_map_duplicates_follow_brute_force_until_rank():
    b = np.random.default_rng(9).normal(size=(6, 6))[[0, 0, 2, 2, 4, 5]]  # rank 4
    L = b @ b.T
    out = np.asarray(greedy(jnp.asarray(L, jnp.float32), 6)).tolist()
    assert out[:4] == brute_force_greedy(L, 4)
    assert sorted(out) == list(range(6))


@pytest.mark.slow
def test_realistic_dtgsh_shapes():
    # 4 independent k-DPP(64 of 100) on Fetch-like goals (0.3 m box, sigma 0.5): far above
    # the kernel's numerical rank, so the eigenvalue floor decides most picks.
    goals = jax.random.uniform(jax.random.key(0), (4, 100, 3), maxval=0.3)
    kernels = dpp.rbf_kernel(goals, 0.5)
    ks = jax.random.split(jax.random.key(1), 4)
    exact = np.asarray(jax.jit(jax.vmap(lambda key, L: dpp.sample_kdpp(key, L, 64)))(ks, kernels))
    features = jax.vmap(lambda g: dpp.rbf_random_features(jax.random.key(2), g, 0.5, 32))(goals)
    dual = np.asarray(
        jax.jit(jax.vmap(lambda key, B: dpp.sample_kdpp_dual(key, B, 64)))(ks, features)
    )
    lowrank = np.asarray(
        jax.jit(jax.vmap(lambda key, L: dpp.sample_kdpp_lowrank(key, L, 64, rank=32)))(ks, kernels)
    )
    # The certificate: rank 32 resolves these kernels to below the floor (L~ within
    # [-floor, floor] of L).
    assert np.all(np.asarray(jax.vmap(lambda L: dpp.lowrank_certificate(L, 32))(kernels)) <= 1)
    for out in (exact, dual, lowrank):
        assert out.shape == (4, 64)
        assert np.all(np.diff(np.sort(out, axis=1), axis=1) > 0)
        assert out.min() >= 0 and out.max() < 100


def test_determinism_and_key_dependence():
    L = jnp.asarray(KDPP_CASES["random_psd_a"][0], jnp.float32)
    ks = keys(30)
    a = np.asarray(sample_kdpp_many(ks, L, 3))
    b = np.asarray(sample_kdpp_many(ks, L, 3))
    np.testing.assert_array_equal(a, b)
    assert len({tuple(sorted(row)) for row in a}) > 5


def test_vmap_over_kernels_matches_single_kernels():
    kernels = jnp.asarray(np.stack([random_psd(40 + i, 6) for i in range(4)]), jnp.float32)
    ks = keys(3)
    batched = jax.jit(jax.vmap(lambda key, L: dpp.sample_kdpp(key, L, 3)))(ks[:4], kernels)
    assert batched.shape == (4, 3)
    for i in range(4):
        np.testing.assert_array_equal(batched[i], sample_kdpp_many(ks, kernels[i], 3)[i])


def test_jit_no_retrace():
    rng = np.random.default_rng(0)
    la, lb = (jnp.asarray(random_psd(50 + i, 6), jnp.float32) for i in range(2))
    ba, bb = la[:, :2], lb[:, :2]
    ga, gb = (jnp.asarray(rng.normal(size=(4, 11, 3)), jnp.float32) for _ in range(2))
    subsets = jnp.asarray(list(itertools.combinations(range(6), 3)), jnp.int32)
    masks = jnp.asarray(rng.random((32, 5)) < 0.5)
    shared = [
        ("sample_kdpp", lambda L, seed: sample_kdpp_many(keys(seed), L, 3), la, lb),
        ("sample_kdpp_dual", lambda B, seed: sample_dual_many(keys(seed), B, 3), ba, bb),
        ("sample_kdpp_lowrank", lambda L, s: sample_lowrank_many(keys(s), L, 3, 3), la, lb),
        ("pivoted_cholesky", lambda L, seed: pivoted(L + seed, 4), la, lb),
        ("lowrank_certificate", lambda L, seed: certificate(L + seed, 4), la, lb),
        ("sample_dpp", lambda L, seed: sample_dpp_many(keys(seed), L[:5, :5]), la, lb),
        ("greedy_map_dpp", lambda L, seed: greedy(L + seed, 6), la, lb),
        ("kdpp_log_prob", lambda L, seed: kdpp_log_prob_all(L, subsets), la, lb),
        ("dpp_log_prob", lambda L, seed: dpp_log_prob_all(L[:5, :5], masks), la, lb),
        ("trajectory_diversity", lambda g, seed: diversity(g + seed, 2, None), ga, gb),
        ("trajectory_diversity_grad", lambda g, seed: diversity_grad(g + seed, 3), ga, gb),
    ]
    for name, call, a, b in shared:
        before = COUNTERS[name].count
        jax.block_until_ready((call(a, 1), call(b, 2)))
        assert COUNTERS[name].count - before <= 1, name  # at most the first compile
    key_a, key_b = jax.random.key(0), jax.random.key(1)
    fresh = [
        (lambda x: dpp.elementary_symmetric_log(x, 3), (la[0],), (lb[0],)),
        (lambda x: dpp.rbf_kernel(x, 0.5), (ga[0],), (gb[0],)),
        (lambda key, x: dpp.rbf_random_features(key, x, 0.5, 8), (key_a, ga[0]), (key_b, gb[0])),
        (dpp.logdet_psd, (la,), (lb,)),
        (dpp.gram_log_det, (ga[0, :3],), (gb[0, :3],)),
    ]
    for fn, call_a, call_b in fresh:
        assert count_traces(fn, call_a, call_b) == 1


# ------------------------------------------------------------------------------------
# Non-finite input: flagged outputs (-1 indices, empty masks, NaN diversities).
# ------------------------------------------------------------------------------------

NON_FINITE = pytest.mark.parametrize("value", [np.nan, np.inf], ids=["nan", "inf"])


def poisoned(x: np.ndarray, value: float, entry: tuple[int, ...]) -> jax.Array:
    """float32 copy of x with one entry replaced by ``value``."""
    x = np.array(x, np.float32)
    x[entry] = value
    return jnp.asarray(x)


@NON_FINITE
@pytest.mark.parametrize("entry", [(1, 4), (2, 2)], ids=["off_diagonal", "diagonal"])
def test_index_samplers_return_minus_one_for_non_finite_kernels(value, entry):
    # The shapes of the compiled functions above; every key gets the flag, not a subset.
    L = poisoned(KDPP_CASES["random_psd_a"][0], value, entry)
    B = poisoned(FEATURES["duplicates"], value, (entry[0], entry[1] % 2))
    ks = keys(40)
    outs = {
        "sample_kdpp": (sample_kdpp_many(ks, L, 3), (NUM_SAMPLES, 3)),
        "sample_kdpp through the complement": (sample_kdpp_many(ks, L, 5), (NUM_SAMPLES, 5)),
        "sample_kdpp_dual": (sample_dual_many(ks, B, 3), (NUM_SAMPLES, 3)),
        "sample_kdpp_lowrank": (sample_lowrank_many(ks, L, 3, 3), (NUM_SAMPLES, 3)),
        "greedy_map_dpp": (greedy(L, 6), (6,)),
    }
    for name, (out, shape) in outs.items():
        out = np.asarray(out)
        assert out.dtype == np.int32 and out.shape == shape, name
        np.testing.assert_array_equal(out, -1, err_msg=name)


@NON_FINITE
def test_sample_dpp_returns_the_empty_mask_for_non_finite_kernels(value):
    L = poisoned(random_psd(7, 5, scale=1.2), value, (0, 3))
    masks = np.asarray(sample_dpp_many(keys(41), L))
    assert masks.shape == (NUM_SAMPLES, 5) and masks.dtype == np.bool_
    assert not masks.any()


BATCHED_SAMPLERS = {
    "sample_kdpp": jax.jit(jax.vmap(lambda key, L: dpp.sample_kdpp(key, L, 3))),
    "sample_kdpp_dual": jax.jit(jax.vmap(lambda key, L: dpp.sample_kdpp_dual(key, L[:, :2], 3))),
    "sample_kdpp_lowrank": jax.jit(
        jax.vmap(lambda key, L: dpp.sample_kdpp_lowrank(key, L, 3, rank=3))
    ),
    "greedy_map_dpp": jax.jit(jax.vmap(lambda key, L: dpp.greedy_map_dpp(L, 3))),
    "sample_dpp": jax.jit(jax.vmap(dpp.sample_dpp)),
}


@pytest.mark.parametrize("name", list(BATCHED_SAMPLERS))
def test_vmap_flags_only_the_non_finite_kernels(name):
    sampler = BATCHED_SAMPLERS[name]
    kernels = np.stack([random_psd(70 + i, 6) for i in range(4)]).astype(np.float32)
    ks = keys(42, 4)
    clean = np.asarray(sampler(ks, jnp.asarray(kernels)))
    if name == "sample_dpp":
        flag = False
        assert clean.any(axis=1).all()  # no clean draw looks like the flag
    else:
        flag = -1
        assert clean.min() >= 0
    for value, bad in ((np.nan, 2), (np.inf, 0)):
        batch = kernels.copy()
        batch[bad, 3, 1] = value  # sample_kdpp_dual's features are the first 2 columns
        out = np.asarray(sampler(ks, jnp.asarray(batch)))
        assert out.shape == clean.shape and out.dtype == clean.dtype
        np.testing.assert_array_equal(out[bad], flag)
        others = np.arange(4) != bad
        np.testing.assert_array_equal(out[others], clean[others])


@NON_FINITE
@pytest.mark.parametrize("window", [1, 2, 3])
@pytest.mark.parametrize("clip", [None, 0.001])
def test_trajectory_diversity_is_nan_for_non_finite_trajectories(value, window, clip):
    # Windows 1 and 2 mask zero goals: without the flag a NaN goal scores as a zero one.
    ag = trajectories()
    bad = ag.copy()
    bad[1, 5, 2] = value
    bad[3, 0, 0] = value
    got = np.asarray(diversity(jnp.asarray(bad, jnp.float32), window, clip))
    assert got.shape == (4,)
    assert np.isnan(got[[1, 3]]).all()
    expected = diversity_np(ag, window, clip)
    np.testing.assert_allclose(got[[0, 2]], expected[[0, 2]], rtol=1e-4, atol=1e-7)


def test_trajectory_diversity_under_vmap_flags_only_the_non_finite_trajectory():
    ag = trajectories()
    ag[2, 7, 1] = np.inf
    got = np.asarray(jax.jit(jax.vmap(dpp.trajectory_diversity))(jnp.asarray(ag, jnp.float32)))
    assert np.isnan(got[2]) and np.isfinite(got[[0, 1, 3]]).all()
    np.testing.assert_allclose(got[[0, 1, 3]], diversity_np(ag[[0, 1, 3]], 2), rtol=1e-4)


# ------------------------------------------------------------------------------------
# Trajectory diversity.
# ------------------------------------------------------------------------------------


def diversity_np(ag: np.ndarray, window: int, clip: float | None = None) -> np.ndarray:
    """The reference: normalise, det(M^T M) per window by np.linalg.det, clamp, sum, clip."""
    ag = np.asarray(ag, np.float64)
    norms = np.linalg.norm(ag, axis=-1, keepdims=True)
    g = np.divide(ag, norms, out=np.zeros_like(ag), where=norms > 0)
    out = np.zeros(g.shape[:-2])
    for idx in np.ndindex(*g.shape[:-2]):
        total = 0.0
        for t in range(g.shape[-2] + 1 - window):
            m = g[idx][t : t + window].T  # (goal_dim, b)
            total += max(np.linalg.det(m.T @ m), 0.0)
        out[idx] = total if clip is None else min(total, clip)
    return out


def trajectories(goal_dim: int = 3) -> np.ndarray:
    """(4, 11, goal_dim): random, at rest (repeated goals), with a zero goal, jittered."""
    rng = np.random.default_rng(0)
    ag = rng.normal(size=(4, 11, goal_dim))
    ag[1, 3:8] = ag[1, 3]  # object at rest
    ag[2, 5] = 0.0  # zero goal vector
    ag[3] = ag[3, 0] + 1e-3 * rng.normal(size=(11, goal_dim))  # nearly equal goals
    return ag


@pytest.mark.parametrize("goal_dim", [3, 4])
@pytest.mark.parametrize("window", [1, 2, 3, 4])
def test_trajectory_diversity_matches_numpy(window, goal_dim):
    ag = trajectories(goal_dim)
    got = np.asarray(diversity(jnp.asarray(ag, jnp.float32), window, None))
    np.testing.assert_allclose(got, diversity_np(ag, window), rtol=1e-4, atol=1e-5)


def test_trajectory_diversity_clip_and_batch_shapes():
    ag = trajectories()
    got = np.asarray(diversity(jnp.asarray(ag, jnp.float32), 2, 0.001))
    np.testing.assert_allclose(got, diversity_np(ag, 2, clip=0.001), rtol=1e-4, atol=1e-7)
    assert got[0] == np.float32(0.001)
    batched = np.tile(ag, (2, 3, 1, 1, 1)).reshape(2, 3, 4, 11, 3)
    out = dpp.trajectory_diversity(jnp.asarray(batched, jnp.float32), 3)
    assert out.shape == (2, 3, 4)
    np.testing.assert_allclose(out, np.broadcast_to(diversity_np(ag, 3), (2, 3, 4)), rtol=1e-4)
    assert dpp.trajectory_diversity(jnp.asarray(ag[0], jnp.float32)).shape == ()


def test_trajectory_diversity_closed_form_matches_generic_path():
    ag = jnp.asarray(trajectories(), jnp.float32)
    norms = jnp.linalg.norm(ag, axis=-1, keepdims=True)
    g = jnp.where(norms > 0, ag / jnp.where(norms > 0, norms, 1.0), 0.0)
    windows = jnp.stack([g[:, :-1], g[:, 1:]], axis=-2)  # (4, 10, 2, 3)
    generic = jnp.sum(dpp.gram_det(windows), axis=-1)
    closed = dpp.trajectory_diversity(ag, 2)
    np.testing.assert_allclose(closed, generic, rtol=1e-4, atol=1e-6)
    # Nearly equal goals (det ~ 1e-7 per window): both keep their relative accuracy.
    exact = diversity_np(np.asarray(trajectories()), 2)[3]
    np.testing.assert_allclose(closed[3], exact, rtol=1e-2)
    np.testing.assert_allclose(generic[3], exact, rtol=1e-2)


@pytest.mark.parametrize("window", [1, 2, 3])
def test_trajectory_diversity_grad_finite_and_correct(window):
    ag = trajectories()
    grad = np.asarray(diversity_grad(jnp.asarray(ag, jnp.float32), window))
    assert np.all(np.isfinite(grad))
    # Directional derivative of the random trajectory against float64 central differences.
    direction = np.random.default_rng(1).normal(size=ag.shape)
    direction[1:] = 0.0
    h = 1e-5
    fd = diversity_np(ag + h * direction, window) - diversity_np(ag - h * direction, window)
    fd = np.sum(fd) / (2 * h)
    np.testing.assert_allclose(np.sum(grad * direction), fd, rtol=2e-3, atol=1e-4)


# ------------------------------------------------------------------------------------
# Determinant helpers and kernels.
# ------------------------------------------------------------------------------------


def test_logdet_psd():
    mats = np.stack([random_psd(60, 5), random_psd(61, 5, scale=3.0)])
    got = np.asarray(dpp.logdet_psd(jnp.asarray(mats, jnp.float32)))
    np.testing.assert_allclose(got, np.linalg.slogdet(mats)[1], rtol=1e-4)
    singular = jnp.asarray(random_psd(62, 5, rank=2), jnp.float32)
    assert float(dpp.logdet_psd(jnp.zeros((5, 5)))) == -np.inf
    assert np.isfinite(float(dpp.logdet_psd(singular, jitter=1e-3)))
    np.testing.assert_allclose(dpp.logdet_psd(jnp.zeros((5, 5)), jitter=0.1), 5 * np.log(0.1))
    grad = np.asarray(jax.grad(dpp.logdet_psd)(jnp.asarray(mats[0], jnp.float32)))
    np.testing.assert_allclose(grad, np.linalg.inv(mats[0]), rtol=1e-3, atol=1e-4)


def test_gram_det_and_log_det():
    x = np.random.default_rng(2).normal(size=(2, 3, 5))
    gram = np.einsum("bid,bjd->bij", x, x)
    got = np.asarray(dpp.gram_det(jnp.asarray(x, jnp.float32)))
    np.testing.assert_allclose(got, np.linalg.det(gram), rtol=1e-4)
    got_log = np.asarray(dpp.gram_log_det(jnp.asarray(x, jnp.float32)))
    np.testing.assert_allclose(got_log, np.linalg.slogdet(gram)[1], rtol=1e-4)
    dependent = jnp.asarray(np.stack([x[0, 0], 2 * x[0, 0], x[0, 1]]), jnp.float32)
    assert float(dpp.gram_det(dependent)) == pytest.approx(0.0, abs=1e-5)
    assert np.all(np.isfinite(np.asarray(jax.grad(dpp.gram_det)(dependent))))
    wide = jnp.ones((4, 3))  # 4 vectors in R^3
    assert float(dpp.gram_det(wide)) == 0.0 and float(dpp.gram_log_det(wide)) == -np.inf


def test_rbf_kernel_and_sq_dists():
    x = np.random.default_rng(3).normal(size=(7, 3))
    d2 = np.asarray(dpp.pairwise_sq_dists(jnp.asarray(x, jnp.float32)))
    np.testing.assert_allclose(d2, np.sum((x[:, None] - x[None]) ** 2, -1), rtol=1e-5, atol=1e-6)
    L = np.asarray(dpp.rbf_kernel(jnp.asarray(x, jnp.float32), 0.7))
    np.testing.assert_allclose(L, rbf_np(x, 0.7), rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(L, L.T)
    np.testing.assert_array_equal(np.diag(L), np.ones(7))
    assert dpp.rbf_kernel(jnp.zeros((2, 5, 3)), 1.0).shape == (2, 5, 5)
    assert np.all(np.isfinite(np.asarray(jax.grad(lambda z: dpp.rbf_kernel(z, 0.7).sum())(x))))


def test_rbf_random_features_approximate_the_kernel():
    x = jnp.asarray(np.random.default_rng(4).uniform(0, 0.3, (20, 3)), jnp.float32)
    exact = np.asarray(dpp.rbf_kernel(x, 0.1))
    errors = []
    for d in (64, 4096):
        b = np.asarray(dpp.rbf_random_features(jax.random.key(5), x, 0.1, d))
        assert b.shape == (20, d)
        np.testing.assert_allclose(np.sum(b * b, axis=1), 1.0, rtol=1e-5)
        errors.append(np.abs(b @ b.T - exact).max())
    # Monte Carlo error ~ D^-1/2: 8x smaller at 64x the features (allow a factor 2).
    assert errors[1] < errors[0] / 4 and errors[1] < 0.06


# ------------------------------------------------------------------------------------
# Bad inputs.
# ------------------------------------------------------------------------------------

KEY = jax.random.key(0)
L6 = jnp.eye(6)
AG = jnp.ones((11, 3))

BAD_INPUTS = {
    "non_square": (lambda: dpp.sample_kdpp(KEY, jnp.ones((3, 4)), 2), r"\(3, 4\)"),
    "one_d": (lambda: dpp.sample_kdpp(KEY, jnp.ones(3), 2), r"\(3,\)"),
    "batched_needs_vmap": (lambda: dpp.sample_kdpp(KEY, jnp.ones((2, 3, 3)), 2), r"\(2, 3, 3\)"),
    "int_kernel": (lambda: dpp.sample_kdpp(KEY, jnp.eye(3, dtype=jnp.int32), 2), "int32"),
    "k_zero": (lambda: dpp.sample_kdpp(KEY, L6, 0), "got 0"),
    "k_negative": (lambda: dpp.sample_kdpp(KEY, L6, -2), "got -2"),
    "k_above_m": (lambda: dpp.sample_kdpp(KEY, L6, 7), "got 7"),
    "k_float": (lambda: dpp.sample_kdpp(KEY, L6, 2.0), "2.0"),
    "k_bool": (lambda: dpp.sample_kdpp(KEY, L6, True), "True"),
    "k_traced": (lambda: jax.jit(dpp.sample_kdpp)(KEY, L6, 2), "k must be a static Python int"),
    "rtol_zero": (lambda: dpp.sample_kdpp(KEY, L6, 2, rtol=0.0), "rtol.*0.0"),
    "rtol_one": (lambda: dpp.sample_kdpp(KEY, L6, 2, rtol=1.0), "rtol.*1.0"),
    "dual_one_d": (lambda: dpp.sample_kdpp_dual(KEY, jnp.ones(6), 2), r"\(6,\)"),
    "dual_k_above_m": (lambda: dpp.sample_kdpp_dual(KEY, jnp.ones((6, 2)), 7), "got 7"),
    "lowrank_rank_zero": (lambda: dpp.sample_kdpp_lowrank(KEY, L6, 2, rank=0), "rank.*got 0"),
    "lowrank_rank_above_m": (lambda: dpp.sample_kdpp_lowrank(KEY, L6, 2, rank=7), "got 7"),
    "lowrank_k_above_m": (lambda: dpp.sample_kdpp_lowrank(KEY, L6, 7, rank=2), "got 7"),
    "pivoted_rank_float": (lambda: dpp.pivoted_cholesky(L6, 2.5), "2.5"),
    "certificate_rank_above_m": (lambda: dpp.lowrank_certificate(L6, 7), "got 7"),
    "certificate_rtol_one": (lambda: dpp.lowrank_certificate(L6, 2, rtol=1.0), "rtol.*1.0"),
    "dpp_non_square": (lambda: dpp.sample_dpp(KEY, jnp.ones((3, 4))), r"\(3, 4\)"),
    "greedy_k_above_m": (lambda: dpp.greedy_map_dpp(L6, 9), "got 9"),
    "greedy_k_zero": (lambda: dpp.greedy_map_dpp(L6, 0), "got 0"),
    "log_prob_2d_subset": (lambda: dpp.kdpp_log_prob(L6, jnp.zeros((2, 2), int)), r"\(2, 2\)"),
    "log_prob_float_subset": (lambda: dpp.kdpp_log_prob(L6, jnp.zeros(2)), "float32"),
    "log_prob_k_above_m": (lambda: dpp.kdpp_log_prob(L6, jnp.zeros(7, int)), "got 7"),
    "dpp_log_prob_mask": (lambda: dpp.dpp_log_prob(L6, jnp.ones(5, bool)), r"\(5,\)"),
    "esp_2d": (lambda: dpp.elementary_symmetric_log(L6, 2), r"\(6, 6\)"),
    "esp_k_negative": (lambda: dpp.elementary_symmetric_log(jnp.zeros(3), -1), "got -1"),
    "window_zero": (lambda: dpp.trajectory_diversity(AG, 0), "got 0"),
    "window_above": (lambda: dpp.trajectory_diversity(AG, 12), "got 12"),
    "window_float": (lambda: dpp.trajectory_diversity(AG, 1.5), "1.5"),
    "clip_zero": (lambda: dpp.trajectory_diversity(AG, 2, clip=0.0), "0.0"),
    "clip_negative": (lambda: dpp.trajectory_diversity(AG, 2, clip=-1), "-1"),
    "clip_nan": (lambda: dpp.trajectory_diversity(AG, 2, clip=float("nan")), "nan"),
    "goals_one_d": (lambda: dpp.trajectory_diversity(jnp.ones(5)), r"\(5,\)"),
    "sigma_zero": (lambda: dpp.rbf_kernel(AG, 0.0), "sigma.*0.0"),
    "odd_features": (lambda: dpp.rbf_random_features(KEY, AG, 0.5, 3), "got 3"),
    "logdet_non_square": (lambda: dpp.logdet_psd(jnp.ones((2, 3))), r"\(2, 3\)"),
    "logdet_jitter": (lambda: dpp.logdet_psd(L6, jitter=-1.0), "-1.0"),
}


@pytest.mark.parametrize("name", list(BAD_INPUTS))
def test_bad_inputs_raise_value_error(name):
    fn, match = BAD_INPUTS[name]
    with pytest.raises(ValueError, match=match):
        fn()
