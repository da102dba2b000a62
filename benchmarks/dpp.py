"""Benchmark of jaxher.dpp on the default JAX device, against a NumPy port of the reference.

    python benchmarks/dpp.py [--out benchmarks/results] [--quick]
    PYTHONPATH=. python benchmarks/dpp.py          # from a checkout without pip install

Measures, in one run on ``jax.devices()[0]``:
  (a) exact k-DPP(64 of 100) samples/s on RBF kernels of realistic goals (Fetch-like: 3-d
      object positions in a 0.3 m box, sigma 0.5; Hand-like: 4-d unit quaternions,
      sigma 0.1), kernel construction included, vmapped over batches of candidate sets;
  (b) one DTGSH minibatch's goal selection (4 independent k-DPP(64 of 100), kernel
      construction included) as a ratio to one DDPG gradient step of batch 256 (actor and
      critic 3 x 256 ReLU MLPs, obs 25 + goal 3 -> action 4, Adam; built inline below), both
      per jitted call and amortised inside one jitted lax.scan; beside it the same
      selection by ``sample_kdpp``'s k-step direct path (the default for k > m / 2 draws
      the m - k items left out) and with ``AHEAD`` minibatches' selections in one call
      (the learner's ``train.sample_ahead``), per minibatch; then each stage alone;
  (c) trajectory_diversity of 20,000 episodes x 51 goals x 3 dims;
  (d) the same with a NumPy port of the reference algorithm (Kulesza & Taskar Alg. 8 with
      linear-space ESPs and per-step orthonormalisation, one Python loop per sample;
      trajectory diversity with np.linalg.det per window), and the speed-ups;
  (e) the dual sampler on random Fourier features (``sample_kdpp_dual`` of
      ``rbf_random_features``) next to the exact one, and its total-variation distance to
      the exact RBF k-DPP on ground sets small enough to enumerate;
  (f) the low-rank sampler (``sample_kdpp_lowrank``: pivoted Cholesky of rank r, no m x m
      ``eigh``) for one DTGSH minibatch, per call and amortised, as a ratio to the DDPG
      step, with its certificate trace(E) / floor per goal type (<= 1: the draw is as
      exact as ``sample_kdpp``'s; above: a Nystrom approximation).
Writes ``<out>/dpp-<device>.json`` (raw numbers and metadata) and ``<out>/dpp-<device>.md``
after each part (``SECTIONS``), so a call that times out keeps the parts it finished.
"""

from __future__ import annotations

import argparse
import itertools
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # checkout root

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from scipy.spatial.distance import pdist, squareform

from benchmarks import _common
from jaxher import dpp

NUM_CANDIDATES = 100  # m: candidate transitions per DTGSH draw
NUM_SELECTED = 64  # k: goals kept per draw
AHEAD = 40  # minibatches drawn at once in the "ahead" rows (the learner's train.sample_ahead)
DRAWS_PER_MINIBATCH = 4  # batch 256 = 4 independent k-DPP(64 of 100)
LOWRANK_STAGES_RANK = 24  # the rank whose pieces the stage breakdown times
GOALS = {  # name: (goal_dim, sigma)
    "fetch": (3, 0.5),
    "hand": (4, 0.1),
}


def make_goals(rng: np.random.Generator, kind: str, shape: tuple[int, ...]) -> np.ndarray:
    """Fetch-like object positions in a 0.3 m box, or Hand-like random unit quaternions."""
    if kind == "fetch":
        return rng.uniform(0.0, 0.3, (*shape, 3)).astype(np.float32) + np.float32([1.15, 0.6, 0.42])
    q = rng.normal(size=(*shape, 4))
    return (q / np.linalg.norm(q, axis=-1, keepdims=True)).astype(np.float32)


def make_trajectories(rng: np.random.Generator, episodes: int, length: int) -> np.ndarray:
    """Fetch-like achieved-goal trajectories: the object rests 70% of the steps, else moves
    by N(0, (1 cm)^2) per axis, from a start in the 0.3 m box (raw world coordinates)."""
    start = make_goals(rng, "fetch", (episodes, 1))
    steps = rng.normal(0.0, 0.01, (episodes, length - 1, 3)) * (
        rng.random((episodes, length - 1, 1)) < 0.3
    )
    path = np.concatenate([np.zeros((episodes, 1, 3)), np.cumsum(steps, axis=1)], axis=1)
    return (start + path).astype(np.float32)


# --------------------------------------------------------------------------------------
# NumPy port of the reference algorithm (for the speed-up; not used by the library).
# --------------------------------------------------------------------------------------


def np_rbf(x: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-(squareform(pdist(x, "euclidean")) ** 2) / (2.0 * sigma**2))


def np_esp_linear(lam: np.ndarray, k: int) -> np.ndarray:
    """e_l over prefixes in linear space with Python loops, as the reference computes them."""
    n = len(lam)
    table = np.zeros((k + 1, n + 1))
    table[0, :] = 1.0
    for order in range(1, k + 1):
        for j in range(1, n + 1):
            table[order, j] = table[order, j - 1] + lam[j - 1] * table[order - 1, j - 1]
    return table


def np_sample_kdpp(L: np.ndarray, k: int, rng: np.random.Generator):
    """Kulesza & Taskar Alg. 8 as in the reference: general eig, linear-space ESPs, then
    Alg. 1's loop (draw by squared row norms, eliminate one column, re-orthonormalise).

    Returns the sorted items and whether the ESP table underflowed (e_k(lambda) == 0, which
    makes the eigenvector selection deterministic)."""
    lam, vecs = np.linalg.eig(L)
    lam, vecs = lam.real, vecs.real
    table = np_esp_linear(lam, k)
    underflow = bool(table[k, -1] == 0.0)
    chosen, remaining = [], k
    for n in range(len(lam), 0, -1):
        if remaining == 0:
            break
        if n == remaining:
            p = 1.0
        else:  # the reference's guard against 0 / 0 once the table has underflowed
            p = lam[n - 1] * table[remaining - 1, n - 1] / (table[remaining, n] + 1e-100)
        if rng.random() < p:
            chosen.append(n - 1)
            remaining -= 1
    v = vecs[:, chosen]
    items = []
    while v.shape[1] > 0:
        weights = np.sum(v**2, axis=1)
        i = int(np.searchsorted(np.cumsum(weights / weights.sum()), rng.random()))
        i = min(i, len(weights) - 1)
        items.append(i)
        j = int(np.argmax(np.abs(v[i])))
        v = v - np.outer(v[:, j], v[i] / v[i, j])
        v = np.delete(v, j, axis=1)
        if v.shape[1]:
            v = scipy.linalg.orth(v)  # drops numerically null directions (ends early)
    return np.array(sorted(items)), underflow


def np_trajectory_diversity(ag: np.ndarray, clip: float) -> np.ndarray:
    """The reference's diversity: normalise, 2x2 Gram determinant per window, clamp, sum."""
    traj = ag / np.linalg.norm(ag, axis=2, keepdims=True)
    dets = []
    for i in range(traj.shape[1] - 1):
        window = traj[:, i : i + 2, :]
        dets.append(np.linalg.det(np.einsum("ijk,ilk->ijl", window, window)))
    dets = np.array(dets)
    dets[dets < 0] = 0
    return np.clip(dets.sum(0), 0, clip)


# --------------------------------------------------------------------------------------
# An inline DDPG step (the reference's networks and losses), the unit of comparison.
# --------------------------------------------------------------------------------------


def make_ddpg_step(batch_size: int = 256, obs_dim: int = 25, goal_dim: int = 3, act_dim: int = 4):
    import flax.linen as nn
    import optax

    gamma, max_u, action_l2 = 1.0 - 1.0 / 50, 1.0, 1.0
    clip_return = 1.0 / (1.0 - gamma)

    class MLP(nn.Module):
        out: int

        @nn.compact
        def __call__(self, x):
            for _ in range(3):
                x = nn.relu(nn.Dense(256)(x))
            return nn.Dense(self.out)(x)

    actor_net, critic_net = MLP(act_dim), MLP(1)
    obs_mean, obs_std = jnp.zeros(obs_dim + goal_dim), jnp.ones(obs_dim + goal_dim)

    def norm(o, g):
        return jnp.clip((jnp.concatenate([o, g], -1) - obs_mean) / obs_std, -5.0, 5.0)

    def actor(p, o, g):
        return max_u * jnp.tanh(actor_net.apply(p, norm(o, g)))

    def critic(p, o, g, u):
        return critic_net.apply(p, jnp.concatenate([norm(o, g), u / max_u], -1))[..., 0]

    opt = optax.adam(1e-3)

    def init(key):
        ka, kc = jax.random.split(key)
        actor_p = actor_net.init(ka, jnp.zeros((1, obs_dim + goal_dim)))
        critic_p = critic_net.init(kc, jnp.zeros((1, obs_dim + goal_dim + act_dim)))
        return (actor_p, critic_p, actor_p, critic_p, opt.init(actor_p), opt.init(critic_p))

    def step(state, batch):
        actor_p, critic_p, actor_t, critic_t, actor_o, critic_o = state
        o, g, u, r, o2 = batch
        target = r + gamma * critic(critic_t, o2, g, actor(actor_t, o2, g))
        target = jax.lax.stop_gradient(jnp.clip(target, -clip_return, 0.0))

        def critic_loss(p):
            return jnp.mean((critic(p, o, g, u) - target) ** 2)

        def actor_loss(p):
            pi = actor(p, o, g)
            return -jnp.mean(critic(critic_p, o, g, pi)) + action_l2 * jnp.mean((pi / max_u) ** 2)

        critic_updates, critic_o = opt.update(jax.grad(critic_loss)(critic_p), critic_o)
        actor_updates, actor_o = opt.update(jax.grad(actor_loss)(actor_p), actor_o)
        return (
            optax.apply_updates(actor_p, actor_updates),
            optax.apply_updates(critic_p, critic_updates),
            actor_t,
            critic_t,
            actor_o,
            critic_o,
        )

    def make_batch(key):
        ks = jax.random.split(key, 5)
        return (
            jax.random.normal(ks[0], (batch_size, obs_dim)),
            jax.random.normal(ks[1], (batch_size, goal_dim)),
            jax.random.uniform(ks[2], (batch_size, act_dim), minval=-1.0, maxval=1.0),
            -jnp.round(jax.random.uniform(ks[3], (batch_size,))),
            jax.random.normal(ks[4], (batch_size, obs_dim)),
        )

    return init, step, make_batch


# --------------------------------------------------------------------------------------
# Measurements.
# --------------------------------------------------------------------------------------


def kdpp_fn(sigma: float):
    def one(key, goals):
        return dpp.sample_kdpp(key, dpp.rbf_kernel(goals, sigma), NUM_SELECTED)

    return jax.vmap(one)


def kdpp_direct_fn(sigma: float):
    """``kdpp_fn`` with k = 64 walk and chain-rule steps (no complement path): the sampler
    as it was, timed beside it."""
    rtol = dpp._resolve_rtol(None, jnp.float32)

    def one(key, goals):
        L = dpp.rbf_kernel(goals, sigma)
        return dpp._sample_kdpp(key, L, NUM_SELECTED, rtol, through_complement=False)

    return jax.vmap(one)


def lowrank_fn(sigma: float, rank: int):
    def one(key, goals):
        return dpp.sample_kdpp_lowrank(key, dpp.rbf_kernel(goals, sigma), NUM_SELECTED, rank=rank)

    return jax.vmap(one)


def lowrank_certificate(goals: np.ndarray, sigma: float, rank: int) -> list[float]:
    """:func:`jaxher.dpp.lowrank_certificate` (trace(E) / the low-rank sampler's floor) of
    each candidate set's RBF kernel."""
    L = dpp.rbf_kernel(jnp.asarray(goals), sigma)
    ratio = jax.vmap(lambda x: dpp.lowrank_certificate(x, rank))(L)
    return [float(v) for v in np.asarray(ratio)]


def dual_fn(sigma: float, num_features: int):
    def one(key, goals):
        key_features, key_sample = jax.random.split(key)
        features = dpp.rbf_random_features(key_features, goals, sigma, num_features)
        return dpp.sample_kdpp_dual(key_sample, features, NUM_SELECTED)

    return jax.jit(jax.vmap(one))


def time_selection(
    one, rng, kind: str, inner: int, budget: float, seed: int, ddpg: dict, ahead: int = 1
) -> dict:
    """One DTGSH minibatch's goal selection ``one`` (vmapped over its 4 draws), per separate
    jitted call and amortised in a scan of ``inner`` calls (keys from ``seed``), each as a
    ratio to the DDPG step timed the same way (``ddpg``: ``ddpg_step_call``,
    ``ddpg_step_amortised_s``). With ``ahead > 1`` each call draws ``ahead`` minibatches'
    selections at once (``one`` vmapped again, as the learner's ``train.sample_ahead``
    does) and the times are per minibatch."""
    batched = jax.vmap(one) if ahead > 1 else one
    draws = (ahead, DRAWS_PER_MINIBATCH) if ahead > 1 else (DRAWS_PER_MINIBATCH,)
    call_inputs = candidate_inputs(rng, kind, draws, 3)
    call = _common.time_call(jax.jit(batched), call_inputs, budget_s=budget)
    call = _common.per_unit(call, ahead)
    scan_inputs = candidate_inputs(rng, kind, (inner, *draws), 1, seed=seed)
    scan = _common.time_call(scanned(batched), scan_inputs, budget_s=budget, min_repeats=3)
    amortised = scan["median_s"] / inner / ahead
    return {
        "minibatches_per_call": ahead,
        "selection_call": call,
        "selection_amortised_s": amortised,
        "ratio_call": call["median_s"] / ddpg["ddpg_step_call"]["median_s"],
        "ratio_amortised": amortised / ddpg["ddpg_step_amortised_s"],
    }


def scanned(fn):
    """fn(key, goals) under one jitted lax.scan over stacked inputs: amortised device cost."""

    def run(keys, goals):
        return jax.lax.scan(lambda c, xs: (c, fn(*xs)), 0, (keys, goals))[1]

    return jax.jit(run)


def candidate_inputs(rng, kind, batch, count, seed: int = 1000):
    """``count`` distinct (keys, goals) argument tuples for a batch of candidate sets
    (``batch``: an int or a shape; keys from ``seed + i``)."""
    shape = (batch,) if isinstance(batch, int) else tuple(batch)
    out = []
    for i in range(count):
        keys = jax.random.split(jax.random.key(seed + i), shape)
        goals = jnp.asarray(make_goals(rng, kind, (*shape, NUM_CANDIDATES)))
        out.append((keys, goals))
    return out


def stage_breakdown(rng, inner: int, budget: float) -> dict:
    """Amortised cost of each stage of one DTGSH minibatch's 4 x k-DPP (fetch goals).

    The stages are the private pieces :func:`jaxher.dpp.sample_kdpp` (and, prefixed
    ``lowrank:``, :func:`jaxher.dpp.sample_kdpp_lowrank`) compose, each timed alone on the
    outputs of the previous ones, vmapped over the 4 kernels and scanned ``inner`` times
    in one jitted call.
    """
    sigma = GOALS["fetch"][1]
    rtol = dpp._resolve_rtol(None, jnp.float32)
    goals = jnp.asarray(make_goals(rng, "fetch", (inner, DRAWS_PER_MINIBATCH, NUM_CANDIDATES)))
    keys = jax.random.split(jax.random.key(9), (inner, DRAWS_PER_MINIBATCH))
    # sample_kdpp draws the m - k = 36 items left out (k > m / 2); the direct path's k = 64
    # orders and steps are timed beside them.
    k = NUM_SELECTED
    j = NUM_CANDIDATES - k if dpp._through_complement(NUM_CANDIDATES, k) else k

    L = jax.vmap(jax.vmap(lambda g: dpp.rbf_kernel(g, sigma)))(goals)
    _, lam, vecs = jax.vmap(jax.vmap(lambda x: dpp._eigh_floored(x, rtol)))(L)
    log_lam = jnp.log(lam) if j == k else -jnp.log(lam)
    table = jax.vmap(jax.vmap(lambda x: dpp._esp_table(x, dpp._esp_init(j, x.dtype))))(log_lam)
    u = jax.vmap(jax.vmap(lambda key: dpp._uniform(key, (k + 2, NUM_CANDIDATES), jnp.float32)))(
        keys
    )
    r = LOWRANK_STAGES_RANK
    pivot = lambda x: dpp._pivoted_cholesky(x, r, dpp._pivot_tol(x, rtol))[0]
    factor = jax.vmap(jax.vmap(pivot))(L)
    dual = jnp.einsum("...mi,...mj->...ij", factor, factor)

    stages = {
        "rbf_kernel": (lambda g: dpp.rbf_kernel(g, sigma), (goals,)),
        "eigh": (lambda x: dpp._eigh_floored(x, rtol)[1:], (L,)),
        **(
            {}  # cuSOLVER's Jacobi eigensolver: a candidate replacement, GPU only
            if jax.default_backend() == "cpu"
            else {
                "eigh (jacobi)": (
                    lambda x: jax.lax.linalg.eigh(
                        x, implementation=jax.lax.linalg.EighImplementation.JACOBI
                    ),
                    (L,),
                )
            }
        ),
        f"esp_table ({j} orders)": (
            lambda x: dpp._esp_table(x, dpp._esp_init(j, x.dtype)),
            (log_lam,),
        ),
        f"walk ({j} picks)": (
            lambda uu, x, t: dpp._select_eigenvectors(uu[0], x, t, j)[0],
            (u, log_lam, table),
        ),
        f"chain_rule ({j} steps)": (
            lambda uu, v: dpp._chain_rule(uu[1 : j + 1], v[:, :j]),
            (u, vecs),
        ),
        **(
            {
                "complement (shuffle)": (
                    lambda uu, v: dpp._complement(jnp.arange(j, dtype=jnp.int32), uu[-1], k),
                    (u, vecs),
                ),
                f"direct: esp_table ({k} orders)": (
                    lambda x: dpp._esp_table(x, dpp._esp_init(k, x.dtype)),
                    (log_lam,),
                ),
                f"direct: chain_rule ({k} steps)": (
                    lambda uu, v: dpp._chain_rule(uu[1 : k + 1], v[:, :k]),
                    (u, vecs),
                ),
            }
            if j != k
            else {}
        ),
        # The pieces of sample_kdpp_lowrank at rank r (its r x r eigh on a dual of the size
        # it sees, its chain rule over r steps).
        f"lowrank: pivoted_cholesky (r = {r})": (pivot, (L,)),
        f"lowrank: eigh ({r} x {r})": (lambda d: jnp.linalg.eigh(d), (dual,)),
        f"lowrank: chain_rule ({r} steps)": (
            lambda uu, v: dpp._chain_rule(uu[1 : r + 1], v[:, -r:]),
            (u, vecs),
        ),
    }
    out = {}
    for name, (fn, args) in stages.items():
        batched = jax.vmap(fn)

        def run(*xs, batched=batched):
            return jax.lax.scan(lambda c, x: (c, batched(*x)), 0, xs)[1]

        timing = _common.time_call(jax.jit(run), [args], budget_s=budget, min_repeats=3)
        out[name] = {**timing, "amortised_s": timing["median_s"] / inner}
    return out


def numerical_rank(goals: np.ndarray, sigma: float) -> list[int]:
    """Eigenvalues above the samplers' default floor, per candidate set (float32 eigh)."""
    lam = np.asarray(jnp.linalg.eigvalsh(dpp.rbf_kernel(jnp.asarray(goals), sigma)))
    rtol = dpp.DEFAULT_RTOL_EPS * float(np.finfo(np.float32).eps)
    return [int(np.sum(row > rtol * row[-1])) for row in lam]


def kdpp_probs_np(L: np.ndarray, k: int, rtol: float) -> np.ndarray:
    """Exact k-DPP probabilities of every k-subset (lexicographic) under the floored L."""
    lam, vecs = np.linalg.eigh(0.5 * (L + L.T))
    floor = rtol * (lam[-1] if lam[-1] > 0 else 1.0)
    lf = (vecs * np.maximum(lam, floor)) @ vecs.T
    subsets = np.array(list(itertools.combinations(range(L.shape[0]), k)))
    dets = np.linalg.det(lf[subsets[:, :, None], subsets[:, None, :]])
    dets = np.maximum(dets, 0.0)
    return dets / dets.sum()


def rff_tv(kind: str, m: int, k: int, features: list[int], draws: int, seed: int = 0):
    """TV distance between the exact RBF k-DPP and the random-features one, enumerated."""
    sigma = GOALS[kind][1]
    rng = np.random.default_rng(seed)
    goals = make_goals(rng, kind, (m,)).astype(np.float64)
    d2 = np.sum((goals[:, None] - goals[None]) ** 2, axis=-1)
    rtol = dpp.DEFAULT_RTOL_EPS * float(np.finfo(np.float32).eps)
    exact = kdpp_probs_np(np.exp(-d2 / (2 * sigma**2)), k, rtol)
    features_fn = jax.jit(
        jax.vmap(lambda key, x, d: dpp.rbf_random_features(key, x, sigma, d), (0, None, None)),
        static_argnums=2,
    )
    rows = []
    for d in features:
        b = np.asarray(
            features_fn(jax.random.split(jax.random.key(seed), draws), jnp.asarray(goals), d),
            np.float64,
        )
        probs = np.stack([kdpp_probs_np(bi @ bi.T, k, rtol) for bi in b])
        tv_each = 0.5 * np.abs(probs - exact).sum(axis=1)
        rows.append(
            {
                "num_features": d,
                "tv_fixed_features_mean": float(tv_each.mean()),
                "tv_fixed_features_p90": float(np.quantile(tv_each, 0.9)),
                "tv_fresh_features": float(0.5 * np.abs(probs.mean(0) - exact).sum()),
            }
        )
    return {"kind": kind, "m": m, "k": k, "sigma": sigma, "draws": draws, "rows": rows}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    parser.add_argument("--quick", action="store_true", help="few sizes and repeats (smoke run)")
    args = parser.parse_args(argv)
    quick = args.quick
    t_start = time.perf_counter()
    rng = np.random.default_rng(0)
    budget = 0.3 if quick else 1.0
    batch_sizes = (1, 4) if quick else (1, 4, 64, 256)
    feature_counts = (16, 64) if quick else (16, 32, 64, 128)
    inner = 5 if quick else 20  # iterations inside one jitted scan
    info = _common.device_info()
    print(f"device: {info['device_kind']} ({info['platform']}); quick={quick}", flush=True)
    results: dict = {"m": NUM_CANDIDATES, "k": NUM_SELECTED}

    def save():  # after each part: a call that times out keeps the parts it finished
        payload = _common.metadata(benchmark="dpp", quick=quick, results=results)
        return _common.write_results(args.out, "dpp", payload, to_markdown(payload))

    # (a) exact k-DPP throughput, and the numerical rank that explains its behaviour.
    results["exact_kdpp"] = []
    for kind, (_, sigma) in GOALS.items():
        fn = jax.jit(kdpp_fn(sigma))
        for batch in batch_sizes:
            timing = _common.time_call(
                fn, candidate_inputs(rng, kind, batch, 3), budget_s=budget, min_repeats=3
            )
            row = {"goals": kind, "sigma": sigma, "batch": batch, **timing}
            row["samples_per_s"] = batch / timing["median_s"]
            results["exact_kdpp"].append(row)
            print(
                f"  exact k-DPP {kind:5s} batch {batch:4d}: {_common.fmt_time(timing['median_s'])}"
            )
    results["numerical_rank"] = {
        kind: numerical_rank(make_goals(rng, kind, (8, NUM_CANDIDATES)), sigma)
        for kind, (_, sigma) in GOALS.items()
    }
    save()

    # (b) one DTGSH minibatch (4 x k-DPP) vs one DDPG step, per call and amortised in a scan.
    init, step, make_batch = make_ddpg_step()
    state = init(jax.random.key(0))
    step_jit = jax.jit(step)
    batches = [make_batch(jax.random.key(i)) for i in range(3)]
    ddpg_call = _common.time_call(lambda b: step_jit(state, b), [(b,) for b in batches])
    stacked = jax.vmap(make_batch)(jax.random.split(jax.random.key(7), inner))
    ddpg_scan_fn = jax.jit(lambda s, bs: jax.lax.scan(lambda c, b: (step(c, b), None), s, bs)[0])
    ddpg_scan = _common.time_call(lambda bs: ddpg_scan_fn(state, bs), [(stacked,)])
    minibatch = {
        "ddpg_step_call": ddpg_call,
        "ddpg_step_amortised_s": ddpg_scan["median_s"] / inner,
    }
    minibatch["direct"], minibatch["ahead"] = {}, {}
    for kind, (_, sigma) in GOALS.items():
        minibatch[kind] = time_selection(kdpp_fn(sigma), rng, kind, inner, budget, 5, minibatch)
        direct = time_selection(kdpp_direct_fn(sigma), rng, kind, inner, budget, 5, minibatch)
        minibatch["direct"][kind] = direct
        minibatch["ahead"][kind] = time_selection(
            kdpp_fn(sigma), rng, kind, max(1, inner // 4), budget, 5, minibatch, ahead=AHEAD
        )
        print(
            f"  DTGSH selection {kind}: {minibatch[kind]['ratio_call']:.2f}x a DDPG step per call,"
            f" {minibatch[kind]['ratio_amortised']:.2f}x amortised (k-step direct path:"
            f" {direct['ratio_call']:.2f}x, {direct['ratio_amortised']:.2f}x; {AHEAD} minibatches"
            f" at once: {minibatch['ahead'][kind]['ratio_call']:.2f}x,"
            f" {minibatch['ahead'][kind]['ratio_amortised']:.2f}x)"
        )
    minibatch["stages"] = stage_breakdown(rng, inner, budget)
    print(
        "  stages (amortised, 4 kernels): "
        + ", ".join(
            f"{k} {_common.fmt_time(v['amortised_s'])}" for k, v in minibatch["stages"].items()
        )
    )
    results["minibatch"] = minibatch
    save()

    # (c) + (d) trajectory diversity, JAX vs the NumPy reference.
    num_episodes = 2_000 if quick else 20_000
    ag = make_trajectories(rng, num_episodes, 51)
    ag_list = [(jnp.asarray(ag + np.float32(0.01 * i)),) for i in range(3)]
    div_fn = jax.jit(lambda x: dpp.trajectory_diversity(x, 2, 0.001))
    div_jax = _common.time_call(div_fn, ag_list, budget_s=budget)
    div_np = _common.time_python(lambda: np_trajectory_diversity(ag, 0.001), 3 if quick else 5)
    # Same values as the reference formula evaluated in float64 (the reference's float32
    # 2 x 2 determinants lose most digits of these ~1e-5 window values).
    np.testing.assert_allclose(
        np.asarray(div_fn(jnp.asarray(ag))),
        np_trajectory_diversity(ag.astype(np.float64), 0.001),
        rtol=1e-3,
        atol=1e-9,
    )
    results["trajectory_diversity"] = {
        "episodes": num_episodes,
        "goals_per_episode": 51,
        "goal_dim": 3,
        "jax": div_jax,
        "numpy_reference": div_np,
        "speedup": div_np["median_s"] / div_jax["median_s"],
    }
    print(f"  trajectory diversity: {results['trajectory_diversity']['speedup']:.1f}x NumPy")
    save()

    # (d) NumPy reference k-DPP: one Python loop per sample, kernel construction included.
    reference = {}
    for kind, (_, sigma) in GOALS.items():
        count = 2 if quick else 12
        goal_sets = make_goals(rng, kind, (count, NUM_CANDIDATES)).astype(np.float64)
        np_rng = np.random.default_rng(1)
        sizes, underflows, times = [], [], []
        for goals in goal_sets:
            t0 = time.perf_counter()
            items, underflow = np_sample_kdpp(np_rbf(goals, sigma), NUM_SELECTED, np_rng)
            times.append(time.perf_counter() - t0)
            sizes.append(len(items))
            underflows.append(underflow)
        per_sample = float(np.median(times))
        jax_minibatch = minibatch[kind]["selection_call"]["median_s"]
        reference[kind] = {
            "per_sample_median_s": per_sample,
            "samples": count,
            "returned_sizes": sizes,  # < 64 where the reference's orth step ended early
            "esp_underflow": underflows,  # e_64 == 0 in float64 linear space
            "minibatch_s": DRAWS_PER_MINIBATCH * per_sample,
            "speedup_minibatch": DRAWS_PER_MINIBATCH * per_sample / jax_minibatch,
        }
        print(f"  NumPy reference k-DPP {kind}: {_common.fmt_time(per_sample)} per sample")
    results["numpy_reference_kdpp"] = reference
    save()

    # (e) dual sampler on random Fourier features, next to the exact sampler.
    results["dual_rff"] = []
    for kind, (_, sigma) in GOALS.items():
        for batch in (DRAWS_PER_MINIBATCH,) if quick else (DRAWS_PER_MINIBATCH, 256):
            exact_s = next(
                r["median_s"]
                for r in results["exact_kdpp"]
                if r["goals"] == kind and r["batch"] == batch
            )
            for d in feature_counts:
                timing = _common.time_call(
                    dual_fn(sigma, d), candidate_inputs(rng, kind, batch, 3), budget_s=budget
                )
                results["dual_rff"].append(
                    {
                        "goals": kind,
                        "batch": batch,
                        "num_features": d,
                        **timing,
                        "speedup_vs_exact": exact_s / timing["median_s"],
                    }
                )
                print(
                    f"  dual RFF {kind} batch {batch} D={d}: {_common.fmt_time(timing['median_s'])}"
                )
    draws = 20 if quick else 200
    tv_features = [16, 64] if quick else [16, 64, 256, 1024]
    results["rff_tv"] = [
        rff_tv(kind, m, k, tv_features, draws)
        for kind in GOALS
        for m, k in ((8, 3),) + (() if quick else ((10, 5),))
    ]
    save()

    # (f) the low-rank sampler for one minibatch, against the same DDPG step.
    results["lowrank"] = []
    for kind, (_, sigma) in GOALS.items():
        for rank in (16,) if quick else (16, 24, 32):
            timing = time_selection(lowrank_fn(sigma, rank), rng, kind, inner, budget, 6, minibatch)
            cert = lowrank_certificate(make_goals(rng, kind, (8, NUM_CANDIDATES)), sigma, rank)
            results["lowrank"].append(
                {
                    "goals": kind,
                    "rank": rank,
                    **timing,
                    "speedup_vs_exact_amortised": minibatch[kind]["selection_amortised_s"]
                    / timing["selection_amortised_s"],
                    "trace_error_over_floor": cert,
                }
            )
            print(
                f"  low-rank {kind} r={rank}: {timing['ratio_amortised']:.2f}x"
                f" a DDPG step amortised; trace(E)/floor max {max(cert):.2g}"
            )
    results["total_runtime_s"] = time.perf_counter() - t_start
    json_path, md_path = save()
    print(f"wrote {json_path} and {md_path} in {results['total_runtime_s']:.0f} s")


SECTIONS = (
    ("exact_kdpp", "(a) exact k-DPP"),
    ("minibatch", "(b) DTGSH minibatch"),
    ("trajectory_diversity", "(c) trajectory diversity"),
    ("numpy_reference_kdpp", "(d) NumPy reference"),
    ("rff_tv", "(e) random features"),
    ("lowrank", "(f) low-rank"),
)
"""The parts of a run, in order, by the results key that completes each."""


def to_markdown(payload: dict) -> str:
    res, dev, ver = payload["results"], payload["device"], payload["versions"]
    ft = _common.fmt_time
    lines = [
        f"# jaxher.dpp benchmark on {dev['device_kind']} ({dev['platform']})",
        "",
        f"`{payload['command']}` on {payload['date']}"
        + (" (**--quick**: smoke-run sizes)" if payload["quick"] else ""),
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in ver.items() if v) + ".",
        f"m = {res['m']} candidates, k = {res['k']} selected; times are medians of"
        " block_until_ready'd jitted calls (fresh inputs per call, compile excluded).",
        "",
    ]
    if "total_runtime_s" not in res:
        done = [name for key, name in SECTIONS if key in res]
        lines += [
            f"**Partial**: the run stopped after {len(done)} of {len(SECTIONS)} parts"
            + (f" (done: {', '.join(done)})." if done else "."),
            "",
        ]
    if "exact_kdpp" not in res:
        return "\n".join(lines)
    lines += [
        "## (a) Exact k-DPP(64 of 100), RBF kernel construction included",
        "",
        _common.markdown_table(
            ["goals", "sigma", "batch", "time / call", "samples / s"],
            [
                [r["goals"], r["sigma"], r["batch"], ft(r["median_s"]), f"{r['samples_per_s']:.1f}"]
                for r in res["exact_kdpp"]
            ],
        ),
        "",
        "Eigenvalues above the default floor (1.19e-5 lambda_max) for 8 candidate sets: "
        + "; ".join(f"{k}: {v}" for k, v in res["numerical_rank"].items())
        + ". Where this is below k = 64, the floor decides the rest of the draw (see"
        " jaxher/dpp.py).",
        "",
    ]
    if "minibatch" not in res:
        return "\n".join(lines)
    lines += [
        "## (b) One DTGSH minibatch (4 x k-DPP(64 of 100)) vs one DDPG step (batch 256)",
        "",
    ]
    mb = res["minibatch"]
    rows = [
        [
            "DDPG step",
            ft(mb["ddpg_step_call"]["median_s"]),
            ft(mb["ddpg_step_amortised_s"]),
            "1",
            "1",
        ]
    ]
    for kind in GOALS:
        named = [(f"4 x k-DPP, {kind}", mb[kind])]
        if "direct" in mb:  # runs before the complement path have no such row
            named.append((f"4 x k-DPP, {kind}, direct ({res['k']} steps)", mb["direct"][kind]))
        if "ahead" in mb:
            r = mb["ahead"][kind]
            named.append((f"4 x k-DPP, {kind}, {r['minibatches_per_call']} minibatches a call", r))
        for name, r in named:
            rows.append(
                [
                    name,
                    ft(r["selection_call"]["median_s"]),
                    ft(r["selection_amortised_s"]),
                    f"{r['ratio_call']:.2f}",
                    f"{r['ratio_amortised']:.2f}",
                ]
            )
    lines += [
        _common.markdown_table(
            ["work", "per call", "amortised in a scan", "ratio (call)", "ratio (amortised)"], rows
        ),
        "",
        "'direct': sample_kdpp's k-step path, which the complement path (m - k = 36 steps,"
        " the default for k > m / 2) replaced. 'N minibatches a call': N minibatches'"
        " selections drawn in one call, as the learner's train.sample_ahead = N does; times"
        " per minibatch.",
        "",
    ]
    if "stages" in mb:
        ddpg = mb["ddpg_step_amortised_s"]
        lines += [
            "Stages of the fetch selection, each timed alone (4 kernels, amortised in a scan;"
            " the ESP table and the walk run the log-depth formulation off CPU):",
            "",
            _common.markdown_table(
                ["stage", "amortised", "x DDPG step"],
                [
                    [name, ft(v["amortised_s"]), f"{v['amortised_s'] / ddpg:.2f}"]
                    for name, v in mb["stages"].items()
                ],
            ),
            "",
        ]
    if "trajectory_diversity" not in res:
        return "\n".join(lines)
    lines += [
        "## (c, d) Trajectory diversity and the NumPy reference",
        "",
    ]
    td = res["trajectory_diversity"]
    rows = [
        [
            f"trajectory diversity, {td['episodes']} x {td['goals_per_episode']} x 3",
            ft(td["jax"]["median_s"]),
            ft(td["numpy_reference"]["median_s"]),
            f"{td['speedup']:.1f}x",
        ]
    ]
    for kind in GOALS if "numpy_reference_kdpp" in res else ():
        r = res["numpy_reference_kdpp"][kind]
        rows.append(
            [
                f"4 x k-DPP(64 of 100), {kind}",
                ft(mb[kind]["selection_call"]["median_s"]),
                ft(r["minibatch_s"]),
                f"{r['speedup_minibatch']:.1f}x",
            ]
        )
    lines += [
        _common.markdown_table(["work", "jaxher (JAX)", "NumPy reference", "speed-up"], rows),
        "",
    ]
    if "numpy_reference_kdpp" not in res:
        return "\n".join(lines)
    lines += [
        "NumPy reference port, per goal type: sizes returned (k = 64 asked; the reference"
        " code pads a short draw with uniform picks) and how many of its float64 linear-space"
        " ESP tables underflowed to e_64 = 0 (which makes its eigenvector selection"
        " deterministic): "
        + "; ".join(
            f"{k}: sizes {sorted(set(v['returned_sizes']))},"
            f" {sum(v['esp_underflow'])} of {v['samples']} underflowed"
            for k, v in res["numpy_reference_kdpp"].items()
        )
        + ".",
        "",
    ]
    if "rff_tv" not in res:  # written with dual_rff
        return "\n".join(lines)
    lines += [
        "## (e) Dual sampler on random Fourier features",
        "",
        _common.markdown_table(
            ["goals", "batch", "features D", "time / call", "speed-up vs exact"],
            [
                [
                    r["goals"],
                    r["batch"],
                    r["num_features"],
                    ft(r["median_s"]),
                    f"{r['speedup_vs_exact']:.2f}x",
                ]
                for r in res["dual_rff"]
            ],
        ),
        "",
        "Total-variation distance between the exact RBF k-DPP and the random-features k-DPP,"
        " by enumeration of all k-subsets (no sampling noise). 'fixed' = one feature draw"
        " reused for every sample (mean and 90th percentile over draws); 'fresh' = new"
        " features per sample (the mixture), estimated by averaging the"
        f" {res['rff_tv'][0]['draws']} draws, so it includes their Monte Carlo error and"
        " overstates the mixture's TV somewhat.",
        "",
    ]
    rows = []
    for block in res["rff_tv"]:
        for r in block["rows"]:
            rows.append(
                [
                    block["kind"],
                    f"{block['k']} of {block['m']}",
                    r["num_features"],
                    f"{r['tv_fixed_features_mean']:.3f}",
                    f"{r['tv_fixed_features_p90']:.3f}",
                    f"{r['tv_fresh_features']:.3f}",
                ]
            )
    lines += [
        _common.markdown_table(
            ["goals", "k of m", "features D", "TV fixed (mean)", "TV fixed (p90)", "TV fresh"],
            rows,
        ),
        "",
    ]
    if "lowrank" in res:
        lines += [
            "## (f) Low-rank sampler: pivoted Cholesky of rank r (one DTGSH minibatch)",
            "",
            "trace(E) / floor over 8 candidate sets (`dpp.lowrank_certificate`), E = L - G G^T"
            " and floor = rtol x the largest eigenvalue of G^T G, the sampler's own floor:"
            " at most 1 means the"
            " draw is as exact as the exact sampler's (its kernel within [-trace(E), floor]"
            " of L); above 1 it is a Nystrom approximation of the RBF k-DPP.",
            "",
            _common.markdown_table(
                [
                    "goals",
                    "rank r",
                    "per call",
                    "amortised",
                    "ratio to DDPG (amortised)",
                    "vs exact (amortised)",
                    "trace(E) / floor (max)",
                ],
                [
                    [
                        r["goals"],
                        r["rank"],
                        ft(r["selection_call"]["median_s"]),
                        ft(r["selection_amortised_s"]),
                        f"{r['ratio_amortised']:.2f}",
                        f"{r['speedup_vs_exact_amortised']:.2f}x",
                        f"{max(r['trace_error_over_floor']):.2g}",
                    ]
                    for r in res["lowrank"]
                ],
            ),
            "",
        ]
    if "total_runtime_s" in res:
        lines.append(f"Total benchmark runtime {res['total_runtime_s']:.0f} s.")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
