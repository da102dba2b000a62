"""Determinantal point processes in JAX: DTGSH trajectory diversity and exact k-DPP sampling.

Everything here is a pure function of arrays with static shapes: it runs under ``jax.jit``
and ``jax.vmap`` (batch with vmap; the maths is written per example), loops are
``lax.scan`` with fixed trip counts, randomness comes only from the PRNG key argument, and
the continuous quantities (log-determinants, ESPs, log-probabilities, trajectory diversity,
kernels) are differentiable. Integer sizes (``k``, ``window``, ``num_features``) and
tolerances (``rtol``, ``clip``) are static Python numbers, validated eagerly with a
``ValueError`` naming the bad value: under ``jax.jit`` pass them through
``static_argnames`` or close over them, e.g.
``jax.jit(sample_kdpp, static_argnames="k")``.

References:
  [DTGSH] T. Dai, H. Liu, K. Arulkumaran, G. Ren, A. A. Bharath. "Diversity-based
    Trajectory and Goal Selection with Hindsight Experience Replay." PRICAI 2021,
    Eq. 3-5 (trajectory diversity) and its k-DPP goal selection.
  [KT] A. Kulesza, B. Taskar. "Determinantal Point Processes for Machine Learning."
    Foundations and Trends in ML 5(2-3), 2012: Alg. 1 (DPP sampling), Alg. 8 (k-DPP
    sampling), Eq. 205 (elementary symmetric polynomial recursion), Sec. 3.3 (dual
    representation), Sec. 5.1 (k-DPPs, normaliser e_k).
  [HJ] R. A. Horn, C. R. Johnson. "Matrix Analysis", 2nd ed., Cambridge University Press,
    2013, Sec. 0.8.4 (Jacobi's identity: the minors of A^{-1} and the complementary minors
    of A).
  [Chen] L. Chen, G. Zhang, H. Zhou. "Fast Greedy MAP Inference for Determinantal Point
    Process to Improve Recommendation Diversity." NeurIPS 2018, Alg. 1.
  [GS] The chain-rule ("Gram-Schmidt") projection DPP sampler described by Gillenwater
    (PhD thesis, U. Pennsylvania, 2014) and used by DPPy's ``proj_dpp_sampler_eig_GS``
    (Gautier, Polito, Bardenet, Valko, JMLR 2019).
  [RFF] A. Rahimi, B. Recht. "Random Features for Large-Scale Kernel Machines." NeurIPS
    2007; the paired cos/sin form follows D. Sutherland, J. Schneider, "On the Error of
    Random Fourier Features", UAI 2015.

Numerical definition of the k-DPP samplers, where we deliberately differ from the DTGSH
reference code (a NumPy port of [KT, Alg. 8] whose linear-space ESPs underflow for RBF
spectra, making its eigenvector selection deterministic, and whose elimination step can
end a draw early, padded with uniform picks). A k-DPP needs ``k <= rank(L)``; RBF kernels on
clustered goals are numerically low rank (100 Fetch goals in a 0.3 m box with sigma 0.5
keep 11 to 13 eigenvalues above the default floor below, far fewer than the k = 64 that
DTGSH draws; ``benchmarks/dpp.py`` reports it). Every eigenvalue below
``floor = rtol * lambda_max`` (``lambda_max`` replaced by 1 when it is not positive) is
therefore raised to ``floor``: the samplers draw *exactly* from the k-DPP of

    L' = U diag(max(lambda, floor)) U^T,    0 <= L' - L <= rtol * lambda_max  (for PSD L),

which is well defined for every ``1 <= k <= m`` (the zero matrix gives uniform k-subsets,
duplicated items are allowed, never NaN, never a repeated index). The floor's default,
``100 * finfo(dtype).eps`` (1.19e-5 in float32), sits about 40x above the backward error
of a float32 ``eigh`` on such kernels (measured 2e-7 to 4e-7 of ``lambda_max``), so the
eigenvalues it replaces are numerical noise. ``kdpp_log_prob`` evaluates the same ``L'``.

Non-finite input: whether an array holds a NaN or an infinity depends on its values, so it
cannot raise under ``jax.jit``. The functions that return item indices (:func:`sample_kdpp`,
:func:`sample_kdpp_dual`, :func:`sample_kdpp_lowrank`, :func:`greedy_map_dpp`) return
all -1 (same shape and dtype) for a kernel or feature matrix with any non-finite entry,
and :func:`trajectory_diversity` returns NaN for a trajectory with any non-finite goal
coordinate, so that callers can detect it (``idx < 0``, ``jnp.isnan``); under ``jax.vmap``
only the offending examples are flagged. A mask cannot carry the flag: :func:`sample_dpp`
returns the empty mask there.
"""

from __future__ import annotations

import math
import numbers
import operator

import jax
import jax.numpy as jnp
from jax import lax

__all__ = [
    "DEFAULT_RTOL_EPS",
    "dpp_log_prob",
    "elementary_symmetric_log",
    "gram_det",
    "gram_log_det",
    "greedy_map_dpp",
    "kdpp_log_prob",
    "logdet_psd",
    "lowrank_certificate",
    "pairwise_sq_dists",
    "pivoted_cholesky",
    "rbf_kernel",
    "rbf_random_features",
    "sample_dpp",
    "sample_kdpp",
    "sample_kdpp_dual",
    "sample_kdpp_lowrank",
    "trajectory_diversity",
]

DEFAULT_RTOL_EPS = 100
"""``rtol=None`` means ``DEFAULT_RTOL_EPS * finfo(dtype).eps`` (1.19e-5 for float32)."""

# A chosen row whose residual squared norm is below this many machine epsilons carries no
# new direction (its vector is numerical noise); the chain rule and the greedy then skip
# the Gram-Schmidt update instead of dividing by ~0.
_RESIDUAL_EPS = 100

# Unroll factor of the sequential scans (ESP table, eigenvector walk, chain rule, greedy)
# off CPU. On a GPU the loop iterations dominate a k-DPP(64 of 100) draw and unrolling by 8
# more than halves it; on CPU unrolling makes it slower, so CPU scans are not unrolled.
_ACCELERATOR_UNROLL = 8

# Tests set this to trace the accelerator formulations (log-depth ESP table and walk) on
# CPU; read at trace time only.
_PARALLEL_EVERYWHERE = False


def _by_platform(*args, cpu, default):
    """``lax.platform_dependent``: ``cpu`` when lowered for a CPU, else ``default``."""
    if _PARALLEL_EVERYWHERE:
        return default(*args)
    return lax.platform_dependent(*args, cpu=cpu, default=default)


# --------------------------------------------------------------------------------------
# Validation helpers (eager, on static Python values and static shapes).
# --------------------------------------------------------------------------------------


def _check_int(name: str, value, lo: int, hi: int | None = None) -> int:
    """Returns ``value`` as an int in [lo, hi]; ValueError naming the value otherwise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(
            f"{name} must be a static Python int, got {value!r} of type {type(value).__name__}"
        )
    value = operator.index(value)
    if value < lo or (hi is not None and value > hi):
        allowed = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name} must be {allowed}, got {value}")
    return value


def _check_positive_real(name: str, value, upper: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a static Python real number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0 and (upper is None or value < upper)):
        allowed = "> 0" if upper is None else f"in (0, {upper})"
        raise ValueError(f"{name} must be finite and {allowed}, got {value!r}")
    return value


def _compute_dtype(dtype) -> jnp.dtype:
    # eigh / cholesky have no half-precision kernels; compute in at least float32.
    return jnp.promote_types(dtype, jnp.float32)


def _as_float_array(x, name: str, min_ndim: int) -> jax.Array:
    """Goals / points: any real dtype, promoted to a float compute dtype."""
    x = jnp.asarray(x)
    if x.ndim < min_ndim:
        raise ValueError(f"{name} must have ndim >= {min_ndim}, got shape {x.shape}")
    return x.astype(_compute_dtype(x.dtype))


def _as_kernel(L, name: str = "L") -> jax.Array:
    """A single (m, m) floating kernel, symmetrised (batch kernels with jax.vmap)."""
    L = jnp.asarray(L)
    if L.ndim != 2 or L.shape[0] != L.shape[1]:
        raise ValueError(
            f"{name} must be a square 2-D matrix of shape (m, m), got shape {L.shape}"
            " (batch kernels with jax.vmap)"
        )
    if L.shape[0] == 0:
        raise ValueError(f"{name} must have m >= 1 items, got shape {L.shape}")
    if not jnp.issubdtype(L.dtype, jnp.floating):
        raise ValueError(f"{name} must have a floating dtype, got {L.dtype}")
    L = L.astype(_compute_dtype(L.dtype))
    return 0.5 * (L + L.T)


def _all_finite(x: jax.Array) -> jax.Array:
    """Scalar bool: no entry of the (single-example) array is NaN or infinite."""
    return jnp.all(jnp.isfinite(x))


def _flag_non_finite(indices: jax.Array, finite: jax.Array) -> jax.Array:
    # -1 is no item's index, so a sample from a NaN/inf kernel cannot pass for a real one.
    return jnp.where(finite, indices, -1)


def _resolve_rtol(rtol, dtype) -> float:
    if rtol is None:
        return DEFAULT_RTOL_EPS * float(jnp.finfo(dtype).eps)
    return _check_positive_real("rtol", rtol, upper=1.0)


# --------------------------------------------------------------------------------------
# Determinants, in one place: Cholesky log-det for PSD matrices, Gram-Schmidt for Gram
# matrices of explicit vectors.
# --------------------------------------------------------------------------------------


def logdet_psd(a: jax.Array, *, jitter: float = 0.0) -> jax.Array:
    """log det(a + jitter I) of symmetric positive semi-definite matrices, via Cholesky.

    Cholesky is the cheapest stable factorisation for PSD matrices: log det = 2 sum_i
    log diag(chol)_i. Only the lower triangle is read (the input is symmetrised).

    Args:
      a: (..., n, n) symmetric PSD matrices; leading dimensions are batch dimensions.
      jitter: static ``>= 0`` added to the diagonal before factorising. The default 0
        gives the exact log-determinant; a positive jitter (e.g. ``1e-6 * trace(a) / n``)
        trades a bias of about ``n * jitter / lambda_min`` for a finite answer on singular
        matrices.

    Returns:
      (...,) log-determinants. ``-inf`` where ``a + jitter I`` is numerically singular
      (Cholesky breaks down), never NaN; gradients are finite wherever the value is.
    """
    a = jnp.asarray(a)
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ValueError(f"a must have shape (..., n, n), got shape {a.shape}")
    if not jnp.issubdtype(a.dtype, jnp.floating):
        raise ValueError(f"a must have a floating dtype, got {a.dtype}")
    if jitter != 0.0:
        jitter = _check_positive_real("jitter", jitter)
    a = a.astype(_compute_dtype(a.dtype))
    if jitter:
        a = a + jitter * jnp.eye(a.shape[-1], dtype=a.dtype)
    diag = jnp.diagonal(jnp.linalg.cholesky(a), axis1=-2, axis2=-1)
    ok = jnp.all(diag > 0, axis=-1)  # False on breakdown (NaN) too
    safe = jnp.where(ok[..., None], diag, 1.0)  # keeps the gradient finite on breakdown
    return jnp.where(ok, 2.0 * jnp.sum(jnp.log(safe), axis=-1), -jnp.inf)


def _gram_residual_sq_norms(x: jax.Array) -> jax.Array:
    """Squared norms of the Gram-Schmidt residuals of the rows of x: (..., b, d) -> (..., b).

    det(x x^T) = prod_i |r_i|^2 where r_i is row i minus its projection on rows < i. The
    residuals are formed from the vectors themselves (modified Gram-Schmidt), so a nearly
    singular Gram matrix keeps its relative accuracy, unlike det of the formed x x^T
    (whose entries near 1 cancel). Zero residuals are guarded so that gradients stay finite.
    """
    b = x.shape[-2]
    tiny = jnp.finfo(x.dtype).tiny
    later = jnp.arange(b)

    def step(rows, i):
        r_i = lax.dynamic_index_in_dim(rows, i, axis=-2, keepdims=False)  # (..., d)
        sq = jnp.sum(r_i * r_i, axis=-1)
        ok = sq > tiny
        q = r_i * jnp.where(ok, lax.rsqrt(jnp.where(ok, sq, 1.0)), 0.0)[..., None]
        coeff = jnp.einsum("...jd,...d->...j", rows, q) * (later > i)
        return rows - coeff[..., None] * q[..., None, :], sq

    _, sq = lax.scan(step, x, jnp.arange(b))
    return jnp.moveaxis(sq, 0, -1)


def gram_det(x: jax.Array) -> jax.Array:
    """det(x x^T) for b vectors in R^d stored as rows: (..., b, d) -> (...).

    This is the Gram determinant det(M^T M), M = x^T (d x b), that DTGSH [DTGSH, Eq. 3]
    computes per partial trajectory: the squared volume spanned by the b vectors. Computed
    as the product of squared Gram-Schmidt residual norms (never negative, no
    cancellation); exactly 0 when b > d. Differentiable, with gradient 0 (not NaN) at
    linearly dependent rows.
    """
    x = _as_float_array(x, "x", 2)
    b, d = x.shape[-2:]
    if b > d:  # b vectors in R^d with b > d are always linearly dependent
        return jnp.zeros(x.shape[:-2], x.dtype)
    return jnp.prod(_gram_residual_sq_norms(x), axis=-1)


def gram_log_det(x: jax.Array) -> jax.Array:
    """log det(x x^T) for rows x: (..., b, d) -> (...); ``-inf`` for dependent rows.

    Same Gram-Schmidt residuals as :func:`gram_det`. With x = B_S (rows of a feature
    matrix), this is log det(L_S) of the low-rank kernel L = B B^T [KT, Sec. 3.3].
    """
    x = _as_float_array(x, "x", 2)
    b, d = x.shape[-2:]
    if b > d:
        return jnp.full(x.shape[:-2], -jnp.inf, x.dtype)
    sq = _gram_residual_sq_norms(x)
    ok = jnp.all(sq > 0, axis=-1)
    safe = jnp.where(ok[..., None], sq, 1.0)
    return jnp.where(ok, jnp.sum(jnp.log(safe), axis=-1), -jnp.inf)


# --------------------------------------------------------------------------------------
# Trajectory diversity (DTGSH).
# --------------------------------------------------------------------------------------


def _normalise(g: jax.Array) -> tuple[jax.Array, jax.Array]:
    """g / |g| along the last axis with 0 for zero vectors; also returns the nonzero mask."""
    sq = jnp.sum(g * g, axis=-1, keepdims=True)
    nonzero = sq > 0
    inv = jnp.where(nonzero, lax.rsqrt(jnp.where(nonzero, sq, 1.0)), 0.0)
    return g * inv, nonzero[..., 0]


def trajectory_diversity(
    achieved_goals: jax.Array, window: int = 2, clip: float | None = None
) -> jax.Array:
    """DTGSH trajectory diversity [DTGSH, Eq. 3-5] of one or many trajectories.

    Each achieved goal is divided by its own L2 norm (raw coordinates, as the reference;
    a zero goal stays zero). Every run of b = ``window`` consecutive goals (stride 1,
    T + 2 - b windows) forms M (goal_dim x b) and contributes det(M^T M), the squared
    volume of its normalised goals, with negatives set to 0. The sum over windows is
    clipped to [0, clip] when ``clip`` is given (the reference uses 0.001 for Fetch).

    For b = 2 the determinant is 1 - (g_i . g_{i+1})^2, evaluated as (D/2)(2 - D/2) with
    D = |g_i - g_{i+1}|^2, which keeps its accuracy for nearly equal goals (the common
    case of an object at rest) where 1 - c^2 cancels. b = 1 gives 1 per nonzero goal;
    b >= 3 uses :func:`gram_det`; b > goal_dim gives 0.

    Args:
      achieved_goals: (..., T + 1, goal_dim) achieved goals; leading dimensions are batch
        dimensions (e.g. (num_episodes, T + 1, goal_dim)).
      window: static int b in [1, T + 1].
      clip: None or a static real > 0.

    Returns:
      (...,) diversities, differentiable in ``achieved_goals`` (finite gradients also for
      repeated or zero goals).

    Non-finite input: a trajectory with any NaN or infinite coordinate gets diversity NaN
    (whatever ``clip``), the others are unaffected; the masking that keeps zero goals
    harmless would otherwise score a NaN goal as a zero one.
    """
    g = _as_float_array(achieved_goals, "achieved_goals", 2)
    horizon_plus_one = g.shape[-2]
    window = _check_int("window", window, 1, horizon_plus_one)
    if clip is not None:
        clip = _check_positive_real("clip", clip)
    finite = jnp.all(jnp.isfinite(g), axis=(-2, -1))
    g, nonzero = _normalise(g)
    num_windows = horizon_plus_one + 1 - window
    if window == 1:
        det = nonzero.astype(g.dtype)
    elif window == 2:
        diff = g[..., 1:, :] - g[..., :-1, :]
        half_d = 0.5 * jnp.sum(diff * diff, axis=-1)
        both = nonzero[..., 1:] & nonzero[..., :-1]  # the closed form assumes unit vectors
        det = jnp.where(both, half_d * (2.0 - half_d), 0.0)
    else:
        windows = jnp.stack([g[..., i : i + num_windows, :] for i in range(window)], axis=-2)
        det = gram_det(windows)  # (..., num_windows)
    total = jnp.sum(jnp.maximum(det, 0.0), axis=-1)
    if clip is not None:
        total = jnp.minimum(total, clip)
    return jnp.where(finite, total, jnp.nan)


# --------------------------------------------------------------------------------------
# Kernels.
# --------------------------------------------------------------------------------------


def pairwise_sq_dists(x: jax.Array, y: jax.Array | None = None) -> jax.Array:
    """|x_i - y_j|^2 from explicit differences: (..., m, d), (..., n, d) -> (..., m, n).

    Differences rather than |x|^2 + |y|^2 - 2 x.y: exact zeros on the diagonal, never
    negative, and exactly symmetric when ``y`` is None. Memory is m n d, fine for the
    candidate sets (m ~ 100) this module is for.
    """
    x = _as_float_array(x, "x", 2)
    y = x if y is None else _as_float_array(y, "y", 2)
    if x.shape[-1] != y.shape[-1]:
        raise ValueError(f"x and y need the same last dimension, got {x.shape} and {y.shape}")
    diff = x[..., :, None, :] - y[..., None, :, :]
    return jnp.sum(diff * diff, axis=-1)


def rbf_kernel(x: jax.Array, sigma: float) -> jax.Array:
    """RBF (Gaussian) L-ensemble kernel of DTGSH: L_ij = exp(-|x_i - x_j|^2 / (2 sigma^2)).

    Args:
      x: (..., m, d) points (e.g. relabelled goals).
      sigma: bandwidth > 0 (DTGSH: 0.5 Fetch, 0.1 Hand); a static real, or an array
        (then not validated).

    Returns:
      (..., m, m) kernel, exactly symmetric with an exactly unit diagonal.
    """
    if isinstance(sigma, numbers.Real):
        sigma = _check_positive_real("sigma", sigma)
    return jnp.exp(pairwise_sq_dists(x) * (-0.5 / jnp.square(sigma)))


def rbf_random_features(key: jax.Array, x: jax.Array, sigma: float, num_features: int) -> jax.Array:
    """Random Fourier features B with B B^T ~= rbf_kernel(x, sigma) [RFF].

    B = sqrt(2 / D) [cos(x W), sin(x W)], W ~ N(0, sigma^-2) of shape (d, D / 2), so that
    E[B B^T] is the RBF kernel and the diagonal of B B^T is exactly 1 (the paired cos/sin
    form has lower variance than cos(x W + b) [Sutherland & Schneider 2015]). Feed B to
    :func:`sample_kdpp_dual` for an approximate RBF k-DPP whose eigen-decomposition is
    D x D instead of m x m; ``benchmarks/dpp.py`` reports its total-variation error.

    Args:
      key: PRNG key (the same key gives the same frequencies).
      x: (..., m, d) points; all leading entries share the frequencies.
      sigma: bandwidth > 0 (static real or array).
      num_features: static even int D >= 2.

    Returns:
      (..., m, D) features.
    """
    x = _as_float_array(x, "x", 2)
    num_features = _check_int("num_features", num_features, 2)
    if num_features % 2:
        raise ValueError(f"num_features must be even (cos/sin pairs), got {num_features}")
    if isinstance(sigma, numbers.Real):
        sigma = _check_positive_real("sigma", sigma)
    w = jax.random.normal(key, (x.shape[-1], num_features // 2), x.dtype) / sigma
    proj = x @ w
    scale = math.sqrt(2.0 / num_features)
    return scale * jnp.concatenate([jnp.cos(proj), jnp.sin(proj)], axis=-1)


# --------------------------------------------------------------------------------------
# Elementary symmetric polynomials, in log space.
# --------------------------------------------------------------------------------------


def _logaddexp(a: jax.Array, b: jax.Array) -> jax.Array:
    # jnp.logaddexp has a NaN gradient at (-inf, -inf), which the ESP table is full of.
    both = jnp.maximum(a, b) == -jnp.inf
    out = jnp.logaddexp(jnp.where(both, 0.0, a), jnp.where(both, 0.0, b))
    return jnp.where(both, -jnp.inf, out)


def _scan(step, init, xs):
    """lax.scan, unrolled by _ACCELERATOR_UNROLL except on CPU (chosen when lowering)."""
    return lax.platform_dependent(
        init,
        xs,
        cpu=lambda c, x: lax.scan(step, c, x),
        default=lambda c, x: lax.scan(step, c, x, unroll=_ACCELERATOR_UNROLL),
    )


def _esp_table(log_lam: jax.Array, log_init: jax.Array) -> jax.Array:
    """Prefix ESP table from an initial column: log_lam (n,), log_init (k+1,) -> (k+1, n+1).

    Column j holds log e_l of (the items behind log_init, lambda_1..lambda_j). On CPU the
    sequential recursion (:func:`_esp_table_scan`); elsewhere the log-depth prefix product
    (:func:`_esp_table_assoc`), which does ~k/2 times the arithmetic in O(log n) parallel
    rounds: on GPUs the n dependent steps, not the flops, are the cost.
    """
    return _by_platform(log_lam, log_init, cpu=_esp_table_scan, default=_esp_table_assoc)


def _esp_table_scan(log_lam: jax.Array, log_init: jax.Array) -> jax.Array:
    """:func:`_esp_table` by e_l^j = e_l^{j-1} + lambda_j e_{l-1}^{j-1} [KT, Eq. 205]."""
    neg_inf = jnp.full((1,), -jnp.inf, log_init.dtype)

    def step(col, log_lam_j):
        col = _logaddexp(col, log_lam_j + jnp.concatenate([neg_inf, col[:-1]]))
        return col, col

    _, cols = _scan(step, log_init, log_lam)
    return jnp.concatenate([log_init[:, None], cols.T], axis=1)


def _safe_logsumexp(x: jax.Array, axis: int) -> jax.Array:
    """logsumexp that returns -inf (with zero, not NaN, gradients) for all -inf slices."""
    top = jnp.max(x, axis=axis, keepdims=True)
    finite = jnp.isfinite(top)
    top = jnp.where(finite, top, 0.0)
    total = jnp.sum(jnp.exp(x - top), axis=axis, keepdims=True)
    ok = finite & (total > 0)
    out = jnp.where(ok, jnp.log(jnp.where(ok, total, 1.0)) + top, -jnp.inf)
    return jnp.squeeze(out, axis)


def _esp_table_assoc(log_lam: jax.Array, log_init: jax.Array) -> jax.Array:
    """:func:`_esp_table` as prefix products of the polynomials prod_j (1 + lambda_j x).

    e_0..e_k of a set are the coefficients of prod_j (1 + lambda_j x) up to x^k, and
    truncated polynomial multiplication is associative, so all prefixes come from one
    ``lax.associative_scan`` of log-coefficient vectors, combined by a log-space
    convolution (O(k^2) per combine, log2(n + 1) rounds).
    """
    k1 = log_init.shape[0]
    dtype = log_init.dtype
    factors = jnp.full((log_lam.shape[0], k1), -jnp.inf, dtype).at[:, 0].set(0.0)
    if k1 > 1:
        factors = factors.at[:, 1].set(log_lam)
    elems = jnp.concatenate([log_init[None], factors], axis=0)  # (n + 1, k + 1)
    deg = jnp.arange(k1)
    shift = deg[None, :] - deg[:, None]  # [i, l] = l - i
    valid = shift >= 0
    shift = jnp.maximum(shift, 0)

    def combine(a, b):  # (..., k + 1) each: coefficients of a(x) b(x) up to x^k
        b_shifted = jnp.where(valid, jnp.take(b, shift, axis=-1), -jnp.inf)  # (..., i, l)
        return _safe_logsumexp(a[..., :, None] + b_shifted, axis=-2)

    return lax.associative_scan(combine, elems).T


def _esp_init(k: int, dtype) -> jax.Array:
    """log of (e_0, .., e_k) of the empty set: (0, -inf, .., -inf)."""
    return jnp.full((k + 1,), -jnp.inf, dtype).at[0].set(0.0)


def elementary_symmetric_log(log_lambda: jax.Array, k: int) -> jax.Array:
    """Log elementary symmetric polynomials over all prefixes [KT, Eq. 205].

    E[l, n] = log e_l(lambda_1, ..., lambda_n), the table of Kulesza & Taskar's recursion
    e_l^n = e_l^{n-1} + lambda_n e_{l-1}^{n-1}, evaluated with logaddexp so that it neither
    underflows nor overflows: the reference's linear-space table underflows for RBF
    spectra (e_64 ~ 1e-11000), which silently makes its eigenvector selection
    deterministic. E[k, m] is the k-DPP normaliser log e_k(lambda).

    Args:
      log_lambda: (m,) log eigenvalues; ``-inf`` encodes a zero eigenvalue.
      k: static int >= 0, the largest order needed.

    Returns:
      (k + 1, m + 1) table with E[0, :] = 0 and E[l, n] = -inf where e_l^n = 0 (l > n).
      Differentiable in finite ``log_lambda``.
    """
    log_lambda = jnp.asarray(log_lambda)
    if log_lambda.ndim != 1:
        raise ValueError(f"log_lambda must be 1-D (m,), got shape {log_lambda.shape}")
    if not jnp.issubdtype(log_lambda.dtype, jnp.floating):
        raise ValueError(f"log_lambda must have a floating dtype, got {log_lambda.dtype}")
    k = _check_int("k", k, 0)
    log_lambda = log_lambda.astype(_compute_dtype(log_lambda.dtype))
    return _esp_table(log_lambda, _esp_init(k, log_lambda.dtype))


# --------------------------------------------------------------------------------------
# Shared sampling machinery: spectrum floor, eigenvector selection, projection chain rule.
# --------------------------------------------------------------------------------------


def _uniform(key, shape, dtype) -> jax.Array:
    """U(0, 1) without 0. Samplers draw all their randomness with one call: every
    ``jax.random`` call is a threefry graph, and under vmap several of them dominate the
    compile time."""
    return jax.random.uniform(key, shape, dtype, minval=jnp.finfo(dtype).tiny)


def _gumbel(u: jax.Array) -> jax.Array:
    return -jnp.log(-jnp.log(u))


def _normal(u: jax.Array) -> jax.Array:
    # As jax.random.normal: erf_inv on (-1, 1); 2u - 1 rounds to -1 for u < 2^-24.
    lowest = jnp.nextafter(jnp.asarray(-1.0, u.dtype), jnp.asarray(0.0, u.dtype))
    return math.sqrt(2.0) * lax.erf_inv(jnp.maximum(2.0 * u - 1.0, lowest))


def _spectral_floor(lam_max: jax.Array, rtol: float) -> jax.Array:
    scale = jnp.where(lam_max > 0, lam_max, 1.0)
    return rtol * scale


def _eigh_floored(L: jax.Array, rtol: float):
    """Eigen-decomposition of the kernel L' that the k-DPP functions use (module docs)."""
    lam, vecs = jnp.linalg.eigh(L)
    floor = _spectral_floor(lam[-1], rtol)
    return lam, jnp.maximum(lam, floor), vecs


def _dual_spectrum(B: jax.Array, rtol: float):
    """Floored spectrum of L = B B^T through its dual B^T B (r x r) [KT, Sec. 3.3].

    Returns the ascending dual eigenvalues and eigenvectors, floor = rtol * lambda_max,
    the mask of eigenvalues above it (at most m: rank B <= m, so only the top m count) and
    their logs (-inf elsewhere).
    """
    m, r = B.shape
    dual = B.T @ B
    lam, w = jnp.linalg.eigh(0.5 * (dual + dual.T))
    floor = _spectral_floor(lam[-1], rtol)
    resolved = (lam > floor) & (jnp.arange(r) >= r - m)
    log_lam = jnp.where(resolved, jnp.log(jnp.where(resolved, lam, 1.0)), -jnp.inf)
    return lam, w, floor, resolved, log_lam


def _log_binom(n, r) -> jax.Array:
    """log C(n, r) for 0 <= r <= n (arrays broadcast)."""
    return lax.lgamma(n + 1.0) - lax.lgamma(r + 1.0) - lax.lgamma(n - r + 1.0)


def _select_eigenvectors(
    u: jax.Array, log_lam: jax.Array, table: jax.Array, k: int, count: jax.Array | None = None
):
    """Eigenvector selection of [KT, Alg. 8], walking n = N..1 with a fixed trip count.

    Item n (of the prefix table's columns) is kept with probability
    lambda_n e_{r-1}^{n-1} / e_r^n, r the number still to pick. When r equals the number
    of nonzero items left, e_r^{n-1} = -inf and the log-probability is exactly 0, so the
    walk never ends with fewer than it can pick. Returns the (N,) keep mask and the count
    r left for the items behind the table's initial column (0 when that column is empty).
    ``u`` holds (N,) U(0, 1) draws; ``table`` has k + 1 rows (orders 0..k); the walk
    picks ``count`` items (traced, <= k; None: k).
    """
    log_u = jnp.log(u)
    prev = table[:, :-1].T  # (N, k + 1): prefix without item n
    cur = table[:, 1:].T  # (N, k + 1): prefix with item n

    def step(r, xs):
        log_lam_n, prev_n, cur_n, log_u_n = xs
        log_p = log_lam_n + prev_n[jnp.maximum(r - 1, 0)] - cur_n[r]
        take = (r > 0) & (log_u_n < log_p)
        return r - take.astype(r.dtype), take

    count = jnp.asarray(k if count is None else count, jnp.int32)
    xs = (log_lam[::-1], prev[::-1], cur[::-1], log_u)
    r_left, take = _by_platform(
        xs,
        count,
        cpu=lambda xs, count: _scan(step, count, xs),
        default=lambda xs, count: _walk_assoc(xs, k, count),
    )
    return take[::-1], r_left


def _walk_assoc(xs, k: int, count: jax.Array | None = None):
    """The eigenvector walk of :func:`_select_eigenvectors` in O(log N) parallel rounds.

    Step n maps the count still to pick, r in {0..k}, to r - take_n(r), and take_n(r)
    depends only on r and step n's inputs, so each step is a function on {0..k} (a
    (k + 1,) int table); composing tables is associative (``lax.associative_scan``), and
    the prefix compositions applied to the initial r = count (default k) give every
    step's count exactly as the sequential walk does (same comparisons, same inputs).
    """
    log_lam, prev, cur, log_u = xs  # (N,), (N, k + 1), (N, k + 1), (N,) in walk order
    r = jnp.arange(k + 1, dtype=jnp.int32)
    log_p = log_lam[:, None] + prev[:, jnp.maximum(r - 1, 0)] - cur  # (N, k + 1)
    take = (r > 0)[None, :] & (log_u[:, None] < log_p)
    tables = r[None, :] - take.astype(jnp.int32)  # (N, k + 1): r -> r after step n

    def compose(first, then):  # apply `first`, then `then`
        return jnp.take_along_axis(then, first, axis=-1)

    count = jnp.asarray(k if count is None else count, jnp.int32)
    prefix = lax.associative_scan(compose, tables)  # (N, k + 1)
    after = jnp.take(prefix, count, axis=1)  # (N,) r after each step
    before = jnp.concatenate([count[None], after[:-1]])
    return after[-1], before > after


def _chain_rule(u: jax.Array, v: jax.Array, size: jax.Array | None = None):
    """Projection DPP by the chain rule with on-the-fly Gram-Schmidt [GS].

    v (m, c) has orthonormal (or zero) columns spanning the projection kernel K = v v^T.
    Step s draws item i with probability proportional to its residual squared norm, the
    squared norm of row i minus its projection on the rows already drawn, by Gumbel-max
    over the clamped residuals with drawn items masked to -inf; then the residuals are
    updated with the new orthonormal direction. Every available item keeps a finite
    logit, so a fresh index is drawn even when all residuals are numerically 0.

    Args:
      u: (num_draws, m) U(0, 1) draws (Gumbel noise per step); num_draws is the static
        number of steps (k for a k-DPP, m for a DPP).
      v: (m, c) basis.
      size: optional traced number of valid draws (<= num_draws); later steps draw
        nothing. None means all num_draws are valid.

    Returns:
      (num_draws,) int32 indices in draw order and, when ``size`` is given, the (num_draws,)
      bool mask of valid draws.
    """
    m = v.shape[0]
    num_draws = u.shape[0]
    dtype = v.dtype
    tiny = jnp.finfo(dtype).tiny
    resid_tol = _RESIDUAL_EPS * jnp.finfo(dtype).eps
    items = jnp.arange(m)
    gumbel = _gumbel(u)

    def step(carry, xs):
        coeffs, resid, avail = carry
        s, gumbel_s = xs
        logits = jnp.where(avail, jnp.log(jnp.maximum(resid, tiny)), -jnp.inf)
        j = jnp.argmax(logits + gumbel_s).astype(jnp.int32)
        resid_j = resid[j]
        ok = resid_j > resid_tol
        # Coordinates of every row on the new direction (row j's residual, normalised).
        col = (v @ v[j] - coeffs @ coeffs[j]) * jnp.where(
            ok, lax.rsqrt(jnp.where(ok, resid_j, 1.0)), 0.0
        )
        active = True if size is None else s < size
        col = jnp.where(active, col, 0.0)
        coeffs = coeffs.at[:, s].set(col)
        resid = jnp.maximum(resid - col * col, 0.0)
        avail = avail & ~(active & (items == j))
        return (coeffs, resid, avail), (j if size is None else (j, active))

    init = (
        jnp.zeros((m, num_draws), dtype),
        jnp.maximum(jnp.sum(v * v, axis=1), 0.0),
        jnp.ones((m,), bool),
    )
    _, draws = _scan(step, init, (jnp.arange(num_draws), gumbel))
    return draws


# --------------------------------------------------------------------------------------
# Public samplers and probabilities.
# --------------------------------------------------------------------------------------


def _through_complement(m: int, k: int) -> bool:
    """Whether :func:`sample_kdpp` draws the m - k items left out instead of the k kept."""
    return 2 * k > m


def _complement(drawn: jax.Array, u: jax.Array, k: int) -> jax.Array:
    """The k items not in ``drawn`` ((m - k,) distinct indices), in the random order of
    ``u`` ((m,) U(0, 1) draws): a sort key of 2 puts the drawn items after all others."""
    return jnp.argsort(u.at[drawn].set(2.0))[:k].astype(jnp.int32)


def sample_kdpp(key: jax.Array, L: jax.Array, k: int, *, rtol: float | None = None) -> jax.Array:
    """Exact sample of the k-DPP with L-ensemble kernel L [KT, Alg. 8; GS].

    1. L = U diag(lambda) U^T by a symmetric eigensolver (L is symmetrised); eigenvalues
       below floor = rtol * lambda_max are raised to floor (module docs), which makes the
       sample exact for L' = U diag(max(lambda, floor)) U^T and defined for any k <= m.
    2. Log-space ESPs of the floored spectrum (:func:`elementary_symmetric_log`).
    3. Walk n = m..1 keeping eigenvector n with probability
       lambda_n e_{r-1}^{n-1} / e_r^n: exactly k eigenvectors V (m x k).
    4. Projection DPP on V by the Gram-Schmidt chain rule (fixed k steps, masks, no
       shrinking arrays). P(S) = det(L'_S) / e_k(lambda') [KT, Sec. 5.1].

    For k > m / 2 steps 2-4 draw the m - k items left out instead. L' is invertible (its
    spectrum is floored away from 0), and by Jacobi's complementary-minor identity
    det(L'_S) = det(L') det((L'^{-1})_{S^c}) [HJ, 0.8.4], so the complement S^c of a
    k-DPP(L') sample is an (m - k)-DPP sample of L'^{-1} = U diag(1 / lambda') U^T: the
    same eigenvectors with the log-eigenvalues negated. The ESP table, the walk and the
    chain rule then have m - k orders and steps instead of k (DTGSH's k-DPP(64 of 100):
    36); the distribution of S is unchanged.

    Cost: one m x m eigh, then O(m j) sequential work in the ESP scan and walk and
    O(m j^2) in the chain rule, j = min(k, m - k). For low-rank kernels see
    :func:`sample_kdpp_dual` and :func:`sample_kdpp_lowrank`.

    Args:
      key: PRNG key; the same key and kernel give the same sample.
      L: (m, m) symmetric PSD floating kernel (batch with jax.vmap).
      k: static int in [1, m].
      rtol: static relative eigenvalue floor in (0, 1); None -> 100 * finfo(dtype).eps.

    Returns:
      (k,) int32 distinct item indices in uniformly random order given the set: the
      chain rule's sequence of a projection DPP has probability det(K_x) / k!, symmetric
      in its order, and the complement path shuffles its k items.

    Non-finite input: an L with any NaN or infinite entry gives k times -1, for every key.
    """
    L = _as_kernel(L)
    m = L.shape[0]
    k = _check_int("k", k, 1, m)
    rtol = _resolve_rtol(rtol, L.dtype)
    out = _sample_kdpp(key, L, k, rtol, through_complement=_through_complement(m, k))
    return _flag_non_finite(out, _all_finite(L))


def _sample_kdpp(key, L, k: int, rtol: float, *, through_complement: bool) -> jax.Array:
    """:func:`sample_kdpp` on a checked kernel, through the complement or not (either is
    exact for any k; ``benchmarks/dpp.py`` times both)."""
    m = L.shape[0]
    _, lam, vecs = _eigh_floored(L, rtol)
    log_lam = jnp.log(lam)
    if not through_complement:
        u = _uniform(key, (k + 1, m), L.dtype)
        return _projection_kdpp(u, log_lam, vecs, k)
    u = _uniform(key, (m - k + 2, m), L.dtype)  # the last row orders the result
    left_out = _projection_kdpp(u[:-1], -log_lam, vecs, m - k)
    return _complement(left_out, u[-1], k)


def _projection_kdpp(u: jax.Array, log_lam: jax.Array, vecs: jax.Array, k: int) -> jax.Array:
    """Steps 2-4 of :func:`sample_kdpp`: k items of the k-DPP with eigenvectors ``vecs``
    ((m, m) columns) and log-eigenvalues ``log_lam`` ((m,)), from (k + 1, m) draws ``u``."""
    if k == 0:
        return jnp.zeros((0,), jnp.int32)
    table = _esp_table(log_lam, _esp_init(k, log_lam.dtype))
    keep, _ = _select_eigenvectors(u[0], log_lam, table, k)
    cols = jnp.nonzero(keep, size=k, fill_value=0)[0]  # exactly k are kept
    return _chain_rule(u[1:], vecs[:, cols])


def sample_kdpp_dual(
    key: jax.Array, B: jax.Array, k: int, *, rtol: float | None = None
) -> jax.Array:
    """Exact k-DPP sample for a low-rank kernel L = B B^T, via its dual [KT, Sec. 3.3].

    The nonzero spectrum of L (m x m) is that of the dual C = B^T B (r x r): with
    C = W diag(lambda) W^T, the eigenvectors of L are V = B W diag(lambda)^{-1/2}. Only
    the r x r ``eigh`` and an (m x k) QR are dense factorisations, against the m x m
    ``eigh`` of :func:`sample_kdpp`; the ESP scan and the eigenvector walk run over the
    r dual eigenvalues instead of m. The chain rule still takes k steps, and a batched QR
    is not cheap on GPU (slower than the m x m ``eigh`` it replaces at DTGSH's sizes), so
    the saving is largest on CPU and for r << k.

    The sample is drawn from exactly the same L' as ``sample_kdpp(key, B @ B.T, k)``
    (eigenvalues below floor = rtol * lambda_max raised to floor; module docs). L' has
    the dual eigenvalues above the floor, ``n_c = m - (their number)`` eigenvalues equal
    to the floor on the orthogonal complement, so k may exceed rank(B) (any k <= m):
    the ESPs start from the complement's closed form e_l = C(n_c, l) floor^l; the walk
    keeps dual eigenvectors as in [KT, Alg. 8] and leaves j picks to the complement;
    since the complement's eigenvalue is repeated, the k-DPP only depends on its span,
    and j Haar-random orthonormal directions of it (Gaussian vectors projected off the
    span of the resolved dual eigenvectors, then orthonormalised) are an exact stand-in
    for j of its eigenvectors. The
    projection DPP then runs on the (m x k) basis [V_kept, complement] by the same chain
    rule.

    With ``B = rbf_random_features(key, x, sigma, D)`` this is an approximate RBF k-DPP
    (``benchmarks/dpp.py`` measures its total-variation distance to the exact one).

    Args:
      key: PRNG key.
      B: (m, r) floating features, any r >= 1 (batch with jax.vmap).
      k: static int in [1, m].
      rtol: static relative eigenvalue floor in (0, 1); None -> 100 * finfo(dtype).eps.
        Dual eigenvectors with eigenvalues close to the floor have orthogonality errors
        of about eps * lambda_max / lambda (at most eps / rtol, 1e-2 for the float32
        default), which the final QR removes but which perturb their span accordingly.

    Returns:
      (k,) int32 distinct item indices, in the order drawn.

    Non-finite input: a B with any NaN or infinite entry gives k times -1, for every key.
    """
    B = jnp.asarray(B)
    if B.ndim != 2 or B.shape[0] == 0 or B.shape[1] == 0:
        raise ValueError(
            f"B must be a 2-D (m, r) feature matrix with m, r >= 1, got shape {B.shape}"
            " (batch with jax.vmap)"
        )
    if not jnp.issubdtype(B.dtype, jnp.floating):
        raise ValueError(f"B must have a floating dtype, got {B.dtype}")
    B = B.astype(_compute_dtype(B.dtype))
    m, r = B.shape
    k = _check_int("k", k, 1, m)
    rtol = _resolve_rtol(rtol, B.dtype)
    dtype = B.dtype

    lam, w, floor, resolved, log_lam = _dual_spectrum(B, rtol)
    n_c = m - jnp.sum(resolved)

    orders = jnp.arange(k + 1)
    log_binom = _log_binom(n_c, orders).astype(dtype)
    log_init = jnp.where(orders <= n_c, log_binom + orders * jnp.log(floor), -jnp.inf)
    log_init = log_init.at[0].set(0.0)
    table = _esp_table(log_lam, log_init)

    u = _uniform(key, (2 * k + 1, max(m, r)), dtype)
    keep, num_complement = _select_eigenvectors(u[0, :r], log_lam, table, k)

    scale = jnp.where(resolved, lax.rsqrt(jnp.where(resolved, lam, 1.0)), 0.0)
    v_resolved = (B @ w) * scale  # (m, r), zero columns where unresolved
    gauss = _normal(u[k + 1 :, :m].T)  # (m, k)
    for _ in range(2):  # project off span(v_resolved); twice for orthogonality to eps
        gauss = gauss - v_resolved @ (v_resolved.T @ gauss)
    num_kept = k - num_complement
    kept = jnp.nonzero(keep, size=k, fill_value=0)[0]
    slots = jnp.arange(k)
    cols = jnp.where(slots < num_kept, kept, r + slots - num_kept)
    basis, _ = jnp.linalg.qr(jnp.concatenate([v_resolved, gauss], axis=1)[:, cols])
    return _flag_non_finite(_chain_rule(u[1 : k + 1, :m], basis), _all_finite(B))


def sample_kdpp_lowrank(
    key: jax.Array, L: jax.Array, k: int, *, rank: int, rtol: float | None = None
) -> jax.Array:
    """k-DPP sample through a rank-``rank`` pivoted Cholesky of L, with no m x m ``eigh``.

    For kernels of low numerical rank (RBF kernels on clustered goals: 100 Fetch goals at
    sigma 0.5 keep 11 to 13 eigenvalues above the floor) the exact sampler spends its time
    on the m x m ``eigh`` and a k-step chain rule. This one works in ``rank`` dimensions:

    1. L = G G^T + E by :func:`pivoted_cholesky` (E PSD, ||E|| <= trace(E)); the small
       dual G^T G = W diag(mu) W^T by an r x r ``eigh``; floor = rtol * mu_max, and the
       dual eigenvalues at or below it are dropped (as :func:`sample_kdpp_dual` does).
    2. The draw is from the k-DPP of L~ = floor * I + A, A = sum over kept i of
       mu_i v_i v_i^T (v_i = G w_i / sqrt(mu_i)). Since
       det(floor I + A_S) = sum_{T subset S} floor^(k - |T|) det(A_T), a k-DPP of L~ is the
       mixture: draw j with probability proportional to
       floor^(k - j) C(m - j, k - j) e_j(mu); draw T from the j-DPP of A
       ([KT, Alg. 8] over the r dual eigenvalues, then the chain rule over at most r
       steps); add k - j items uniformly from the rest. Summing the joint probability over
       T gives P(S) = det(L~_S) / Z exactly.

    L~ - L = floor * I - E - D, where D (the dropped dual directions) has norm <= floor,
    so every eigenvalue of L~ - L lies in [-trace(E), floor]: when L's numerical rank is
    at most ``rank`` (trace(E) at the floor's level, which ``pivoted_cholesky`` reports)
    the sample is as exact as :func:`sample_kdpp`'s (whose L' - L lies in [0, floor]).
    When it is not, L~ is the Nystrom approximation of L on the pivots, off by trace(E):
    an approximate RBF k-DPP, like ``kernel="rff"``. Sequential depth: ``rank`` pivot
    steps and at most ``rank`` chain-rule steps, against k chain-rule steps plus the
    m x m ``eigh`` of :func:`sample_kdpp`.

    Args:
      key: PRNG key; the same key and kernel give the same sample.
      L: (m, m) symmetric PSD floating kernel (batch with jax.vmap).
      k: static int in [1, m].
      rank: static int in [1, m], columns of the pivoted Cholesky (the numerical rank it
        resolves).
      rtol: static relative floor in (0, 1); None -> 100 * finfo(dtype).eps.

    Returns:
      (k,) int32 distinct item indices: the j-DPP part (ascending), then the uniform
      completion (in random order).

    Non-finite input: an L with any NaN or infinite entry gives k times -1, for every key.
    """
    L = _as_kernel(L)
    m = L.shape[0]
    dtype = L.dtype
    k = _check_int("k", k, 1, m)
    rank = _check_int("rank", rank, 1, m)
    rtol = _resolve_rtol(rtol, dtype)
    num_orders = min(k, rank)  # |T| <= k, and A has rank <= rank

    g, _, _ = _pivoted_cholesky(L, rank, _pivot_tol(L, rtol))
    mu, w, floor, resolved, log_mu = _dual_spectrum(g, rtol)
    table = _esp_table(log_mu, _esp_init(num_orders, dtype))  # (num_orders + 1, rank + 1)

    u = _uniform(key, (rank + 3, max(m, num_orders + 1)), dtype)
    orders = jnp.arange(num_orders + 1)
    log_binom = _log_binom(m - orders, k - orders).astype(dtype)
    log_weight = (k - orders) * jnp.log(floor) + log_binom + table[:, rank]
    size = jnp.argmax(log_weight + _gumbel(u[0, : num_orders + 1])).astype(jnp.int32)
    keep, _ = _select_eigenvectors(u[1, :rank], log_mu, table, num_orders, size)

    scale = jnp.where(keep, lax.rsqrt(jnp.where(resolved, mu, 1.0)), 0.0)
    v = (g @ w) * scale  # (m, rank): A's kept eigenvectors, zero columns elsewhere
    # Cholesky QR: forming G^T G loses orthogonality of order eps * mu_max / mu (up to
    # eps / rtol) in the columns near the floor; v is that close to orthonormal, so the
    # rank x rank Cholesky of its Gram matrix is well conditioned and restores it.
    both = keep[:, None] & keep[None, :]
    gram = jnp.where(both, v.T @ v, jnp.eye(rank, dtype=dtype))
    chol = jnp.linalg.cholesky(gram)
    basis = jax.scipy.linalg.solve_triangular(chol, v.T, lower=True).T
    picked, valid = _chain_rule(u[2 : rank + 2, :m], basis, size)

    # Uniform completion: T's items outrank every U(0, 1) priority, so top_k returns T and
    # k - j of the others, uniformly.
    priority = u[rank + 2, :m].at[picked].max(jnp.where(valid, 2.0, 0.0))
    return _flag_non_finite(lax.top_k(priority, k)[1].astype(jnp.int32), _all_finite(L))


def sample_dpp(key: jax.Array, L: jax.Array) -> jax.Array:
    """Exact sample of the (variable-size) DPP with L-ensemble kernel L [KT, Alg. 1].

    Each eigenvector n is kept independently with probability lambda_n / (lambda_n + 1)
    (negative eigenvalues clamped to 0), then the projection DPP on the kept ones is
    sampled by the Gram-Schmidt chain rule with a fixed trip count of m and masking.
    P(S) = det(L_S) / det(L + I).

    Args:
      key: PRNG key.
      L: (m, m) symmetric PSD floating kernel (batch with jax.vmap).

    Returns:
      (m,) bool mask of the sampled subset (possibly empty).

    Non-finite input: an L with any NaN or infinite entry gives the empty mask for every
    key. A bool mask has no value outside the sample space, so unlike the index samplers
    this cannot be told from a genuine empty draw: check ``jnp.isfinite(L).all()`` where
    it matters.
    """
    L = _as_kernel(L)
    m = L.shape[0]
    lam, vecs = jnp.linalg.eigh(L)
    lam = jnp.maximum(lam, 0.0)
    u = _uniform(key, (m + 1, m), L.dtype)
    keep = u[0] * (1.0 + lam) < lam
    idx, valid = _chain_rule(u[1:], vecs * keep, jnp.sum(keep))
    mask = jnp.zeros((m,), jnp.int32).at[idx].add(valid.astype(jnp.int32)) > 0
    return mask & _all_finite(L)


def kdpp_log_prob(L: jax.Array, subset: jax.Array, *, rtol: float | None = None) -> jax.Array:
    """Exact log P(S) = log det(L'_S) - log e_k(lambda') under :func:`sample_kdpp`.

    L' is the floored kernel the samplers use (module docs; L' = L for kernels whose
    eigenvalues all exceed the floor); det via :func:`logdet_psd`, e_k via
    :func:`elementary_symmetric_log` [KT, Sec. 5.1].

    Args:
      L: (m, m) symmetric PSD floating kernel.
      subset: (k,) integer item indices, 1 <= k <= m; a repeated or out-of-range index
        has probability 0 (-inf).
      rtol: as in :func:`sample_kdpp`.

    Returns:
      Scalar log-probability; differentiable in L where finite.
    """
    L = _as_kernel(L)
    m = L.shape[0]
    subset = jnp.asarray(subset)
    if subset.ndim != 1 or not jnp.issubdtype(subset.dtype, jnp.integer):
        raise ValueError(
            f"subset must be a 1-D integer array (k,), got shape {subset.shape} and"
            f" dtype {subset.dtype}"
        )
    k = _check_int("len(subset)", subset.shape[0], 1, m)
    rtol = _resolve_rtol(rtol, L.dtype)
    lam, lam_floored, vecs = _eigh_floored(L, rtol)
    L = L + (vecs * (lam_floored - lam)) @ vecs.T  # = L where nothing was floored
    log_ek = _esp_table(jnp.log(lam_floored), _esp_init(k, L.dtype))[k, m]
    # Rounding can leave a repeated row's pivot slightly positive: decide it exactly.
    ordered = jnp.sort(subset)
    valid = jnp.all(ordered[1:] != ordered[:-1]) & (ordered[0] >= 0) & (ordered[-1] < m)
    safe = jnp.where(valid, subset, jnp.arange(k))
    return jnp.where(valid, logdet_psd(L[safe][:, safe]) - log_ek, -jnp.inf)


def dpp_log_prob(L: jax.Array, mask: jax.Array) -> jax.Array:
    """Exact log P(S) = log det(L_S) - log det(L + I) under :func:`sample_dpp` [KT, Sec. 2.2].

    det(L_S) is taken as the determinant of L with the rows and columns outside S
    replaced by those of the identity (same value, fixed shape); the empty set gives
    -log det(L + I).

    Args:
      L: (m, m) symmetric PSD floating kernel.
      mask: (m,) bool membership of S.

    Returns:
      Scalar log-probability (-inf for a singular L_S).
    """
    L = _as_kernel(L)
    m = L.shape[0]
    mask = jnp.asarray(mask)
    if mask.shape != (m,) or mask.dtype != jnp.bool_:
        raise ValueError(
            f"mask must be a bool array of shape ({m},), got shape {mask.shape} and"
            f" dtype {mask.dtype}"
        )
    eye = jnp.eye(m, dtype=L.dtype)
    l_subset = jnp.where(mask[:, None] & mask[None, :], L, eye)
    return logdet_psd(l_subset) - logdet_psd(L + eye)


def greedy_map_dpp(L: jax.Array, k: int, *, rtol: float | None = None) -> jax.Array:
    """Greedy MAP inference for the DPP, with incremental Cholesky [Chen, Alg. 1].

    Step s adds argmax_i det(L_{Y + i}), i.e. the item with the largest residual
    d_i^2 = L_ii - |c_i|^2 (its squared distance to span(Y) in feature space), and updates
    every residual with one new Cholesky column: e_i = (L_ji - <c_j, c_i>) / d_j,
    d_i^2 -= e_i^2. O(m k) per step, O(m k^2) in all.

    Unlike Chen et al. (who stop once d_j^2 < eps), exactly k items are returned: once
    no unchosen item has a residual above ``rtol * max_i L_ii`` (the kernel's numerical
    rank is exhausted), the remaining picks are the lowest-index unchosen items.

    Args:
      L: (m, m) symmetric PSD floating kernel (batch with jax.vmap).
      k: static int in [1, m].
      rtol: static relative residual tolerance in (0, 1); None -> 100 * finfo(dtype).eps.

    Returns:
      (k,) int32 distinct indices in greedy order.

    Non-finite input: an L with any NaN or infinite entry gives k times -1.
    """
    L = _as_kernel(L)
    m = L.shape[0]
    k = _check_int("k", k, 1, m)
    rtol = _resolve_rtol(rtol, L.dtype)
    return _flag_non_finite(_pivoted_cholesky(L, k, _pivot_tol(L, rtol))[2], _all_finite(L))


def _pivot_tol(L: jax.Array, rtol: float) -> jax.Array:
    return rtol * jnp.maximum(jnp.max(jnp.diagonal(L)), jnp.finfo(L.dtype).tiny)


def _pivoted_cholesky(L: jax.Array, rank: int, tol: jax.Array):
    """Greedy-pivoted partial Cholesky; returns (factor (m, rank), residual (m,), pivots).

    Step s pivots on the unchosen item with the largest residual diagonal and appends one
    column; once no residual exceeds ``tol`` the column is zero and the pivot is the
    lowest-index unchosen item. The same recursion is Chen et al.'s greedy MAP.
    """
    m = L.shape[0]
    items = jnp.arange(m)

    def step(carry, s):
        coeffs, resid, avail = carry
        gain = jnp.where(resid > tol, resid, 0.0)
        j = jnp.argmax(jnp.where(avail, gain, -jnp.inf)).astype(jnp.int32)
        ok = resid[j] > tol
        col = (L[j] - coeffs @ coeffs[j]) * jnp.where(
            ok, lax.rsqrt(jnp.where(ok, resid[j], 1.0)), 0.0
        )
        coeffs = coeffs.at[:, s].set(col)
        return (coeffs, resid - col * col, avail & (items != j)), j

    init = (jnp.zeros((m, rank), L.dtype), jnp.diagonal(L), jnp.ones((m,), bool))
    (coeffs, resid, _), idx = _scan(step, init, jnp.arange(rank))
    return coeffs, resid, idx


def pivoted_cholesky(
    L: jax.Array, rank: int, *, rtol: float | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Greedy-pivoted partial Cholesky factorisation L ~ G G^T of rank ``rank``.

    Step s pivots on the item with the largest residual diagonal and appends the
    corresponding column of the Cholesky factor (the recursion of [Chen, Alg. 1], which is
    also the Nystrom approximation on the pivot columns). E = L - G G^T is the Schur
    complement of the pivots, PSD for PSD L, so ``trace(E) = sum(residual)`` bounds its
    spectral norm: the factorisation certifies its own error. Pivots stop adding columns
    (zero columns, lowest-index unchosen pivots) once no residual exceeds
    ``rtol * max_i L_ii``.

    Args:
      L: (m, m) symmetric PSD floating kernel (batch with jax.vmap).
      rank: static int in [1, m], the number of columns.
      rtol: static relative residual tolerance in (0, 1); None -> 100 * finfo(dtype).eps.

    Returns:
      ``(G, residual, pivots)``: (m, rank) factor, (m,) residual diagonal of E (zero on
      the pivots), (rank,) int32 pivots in order.
    """
    L = _as_kernel(L)
    rank = _check_int("rank", rank, 1, L.shape[0])
    rtol = _resolve_rtol(rtol, L.dtype)
    return _pivoted_cholesky(L, rank, _pivot_tol(L, rtol))


def lowrank_certificate(L: jax.Array, rank: int, *, rtol: float | None = None) -> jax.Array:
    """trace(E) / floor of :func:`sample_kdpp_lowrank` on L: <= 1 certifies its draw.

    With L = G G^T + E the rank-``rank`` :func:`pivoted_cholesky` and
    floor = rtol * mu_max (mu_max the largest eigenvalue of G^T G, the floor the low-rank
    sampler uses), the kernel L~ it samples exactly differs from L by eigenvalues in
    [-trace(E), floor] (see :func:`sample_kdpp_lowrank`). A ratio <= 1 puts them in
    [-floor, floor]: the draw is as exact as :func:`sample_kdpp`'s, whose difference lies
    in [0, floor]. A larger ratio says how far the Nystrom approximation is off, in
    floors. Costs one pivoted Cholesky and one r x r ``eigh``: cheap enough to check
    candidate goals of a run, e.g. ``jax.vmap`` over DTGSH's groups.

    Args:
      L: (m, m) symmetric PSD floating kernel (batch with jax.vmap).
      rank: static int in [1, m], as passed to :func:`sample_kdpp_lowrank`.
      rtol: static relative floor in (0, 1), as passed there; None -> 100 * finfo(dtype).eps.

    Returns:
      Scalar trace(E) / floor >= 0 (rounding-sized, well below 1, when L's rank is at most
      ``rank``).
    """
    g, residual, _ = pivoted_cholesky(L, rank, rtol=rtol)
    floor = _dual_spectrum(g, _resolve_rtol(rtol, g.dtype))[2]
    # A residual diagonal is >= 0 in exact arithmetic; rounding leaves -eps-sized ones.
    return jnp.sum(jnp.maximum(residual, 0.0)) / floor
