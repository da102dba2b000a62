"""DTGSH: diversity-based trajectory and goal selection (Dai et al., PRICAI 2021).

"Diversity-based Trajectory and Goal Selection with Hindsight Experience Replay", the
authors' code TianhongDai/div-hindsight ("the reference" below):

1. at insertion (``on_add``) each episode gets its trajectory diversity [DTGSH, Eq. 3-5]
   (:func:`jaxher.dpp.trajectory_diversity`, windows of b = 2 goals, clipped);
2. ``sample`` draws ``num_candidates`` (m) transitions per group: episode with
   probability ``d_i / sum_j d_j``, ``t`` uniform, goal relabelled with probability
   ``relabel_p`` (0.872 in the reference);
3. a k-DPP with the RBF kernel ``exp(-|g_i - g_j|^2 / (2 sigma^2))`` on the (relabelled)
   goals keeps ``k`` of the m candidates [DTGSH, Sec. 4.2]. A batch of B is ``B / k``
   independent k-DPP draws (the reference's one per worker), not one k-DPP of size B.

Differences from the reference, on purpose:

- a buffer whose stored diversities are all 0 samples episodes uniformly (the reference
  computes 0 / 0 = NaN probabilities);
- the k-DPP is the exact, log-space sampler of :func:`jaxher.dpp.sample_kdpp` (the
  reference's linear-space one underflows and pads with uniform picks);
- ``kernel="lowrank"`` draws through a rank-``rank`` pivoted Cholesky of the kernel
  (:func:`jaxher.dpp.sample_kdpp_lowrank`): as exact as ``"exact"`` where the kernel's
  numerical rank is at most ``rank`` (Fetch goals at sigma 0.5: 11 to 13 of 100), with
  no m x m ``eigh`` and ``rank`` instead of k sequential chain-rule steps; a Nystrom
  approximation otherwise. Its ``diagnose`` checks which on a fresh draw of candidates
  (:func:`lowrank_certificate`; the training loop logs it as ``sampler_dpp_certificate``);
- ``kernel="rff"`` offers a cheaper approximate RBF k-DPP through random Fourier features
  and the dual sampler :func:`jaxher.dpp.sample_kdpp_dual`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxher import dpp, her
from jaxher.replay import BufferSpec, BufferState
from jaxher.samplers import _common
from jaxher.samplers.base import Sampler
from jaxher.types import Batch, Episode

__all__ = [
    "GOAL_TYPES",
    "KERNELS",
    "TASK_DEFAULTS",
    "DTGSHConfig",
    "DTGSHState",
    "diversity",
    "lowrank_certificate",
    "make_dtgsh_sampler",
    "options_for",
    "select_goals",
]

GOAL_TYPES = ("full", "rotation")
KERNELS = ("exact", "lowrank", "rff")

# Per-task options of the reference runs (div-hindsight README / arguments): Hand rotation
# tasks use only the quaternion part of the goal, sigma 0.1 and no diversity clip.
TASK_DEFAULTS: dict[str, dict[str, object]] = {
    "FetchPush": {},
    "FetchPickAndPlace": {},
    "FetchSlide": {},
    "HandManipulateEggFull": {"sigma": 0.1, "clip": None},
    "HandManipulateBlockRotateXYZ": {"goal_type": "rotation", "sigma": 0.1, "clip": None},
    "HandManipulatePenRotate": {"goal_type": "rotation", "sigma": 0.1, "clip": None},
}


@dataclasses.dataclass(frozen=True)
class DTGSHConfig:
    """DTGSH hyperparameters (reference defaults, Fetch).

    Attributes:
      window: b, goals per partial trajectory (reference 2).
      goal_type: ``"full"`` goal or ``"rotation"`` (``ag[..., 3:]``, the quaternion of the
        Hand rotate tasks) for the diversity.
      clip: upper clip of the trajectory diversity (Fetch 0.001); None: unclipped (Hand).
      num_candidates: m, candidate transitions per k-DPP (reference 100).
      k: transitions kept per k-DPP (reference 64); the batch size must be a multiple.
      sigma: RBF kernel width (0.5 Fetch, 0.1 Hand).
      relabel_p: probability of a hindsight goal for a candidate (reference 0.872, its
        ``future_p`` setting); None: ``1 - 1 / (1 + replay_k)`` as the ``her`` sampler.
      kernel: ``"exact"`` (:func:`jaxher.dpp.sample_kdpp` on the m x m RBF kernel),
        ``"lowrank"`` (:func:`jaxher.dpp.sample_kdpp_lowrank`, rank ``rank``: exact up to
        the eigenvalue floor for kernels of numerical rank <= ``rank``) or ``"rff"``
        (random Fourier features + :func:`jaxher.dpp.sample_kdpp_dual`, an
        approximation of the RBF k-DPP).
      num_features: random features for ``kernel="rff"`` (even).
      rank: pivoted-Cholesky columns for ``kernel="lowrank"`` (<= num_candidates there).
        Whether a rank suffices depends on the goals' spread: on a sample of candidate
        goals, ``dpp.lowrank_certificate(dpp.rbf_kernel(goals, sigma), rank) <= 1`` means
        the draw is as exact as ``"exact"``'s (``benchmarks/dpp.py`` reports it for
        Fetch- and Hand-like goals).
    """

    window: int = 2
    goal_type: str = "full"
    clip: float | None = 0.001
    num_candidates: int = 100
    k: int = 64
    sigma: float = 0.5
    relabel_p: float | None = 0.872
    kernel: str = "exact"
    num_features: int = 64
    rank: int = 32

    def __post_init__(self):
        o = "dtgsh"
        _common.check_int(o, "window", self.window, lo=1)
        _common.check_choice(o, "goal_type", self.goal_type, GOAL_TYPES)
        _common.check_real(o, "clip", self.clip, lo=0, lo_open=True, allow_none=True)
        _common.check_int(o, "num_candidates", self.num_candidates, lo=1)
        _common.check_int(o, "k", self.k, lo=1)
        if self.k > self.num_candidates:
            raise ValueError(
                f"dtgsh.k must be <= num_candidates ({self.num_candidates}), got {self.k}"
            )
        _common.check_real(o, "sigma", self.sigma, lo=0, lo_open=True)
        _common.check_real(o, "relabel_p", self.relabel_p, lo=0, hi=1, allow_none=True)
        _common.check_choice(o, "kernel", self.kernel, KERNELS)
        _common.check_int(o, "num_features", self.num_features, lo=2)
        if self.num_features % 2:
            raise ValueError(f"dtgsh.num_features must be even, got {self.num_features}")
        _common.check_int(o, "rank", self.rank, lo=1)
        if self.kernel == "lowrank" and self.rank > self.num_candidates:
            raise ValueError(
                f"dtgsh.rank must be <= num_candidates ({self.num_candidates}), got {self.rank}"
            )


def options_for(env_name: str) -> dict[str, object]:
    """The reference's DTGSH options for ``env_name`` (e.g. ``"FetchPush-v1"``), else {}."""
    return _common.options_for(TASK_DEFAULTS, env_name)


class DTGSHState(NamedTuple):
    """Per-episode trajectory diversity, written once at insertion."""

    diversity: jax.Array  # (capacity_episodes,) float32, d_i of the episode in each slot
    num_updates: jax.Array  # () int32, gradient steps seen


def diversity(achieved_goal: jax.Array, config: DTGSHConfig) -> jax.Array:
    """Trajectory diversity [DTGSH, Eq. 3-5] of (E, T + 1, goal_size) achieved goals."""
    g = achieved_goal[..., 3:] if config.goal_type == "rotation" else achieved_goal
    return dpp.trajectory_diversity(g, window=config.window, clip=config.clip)


def select_goals(key: jax.Array, goals: jax.Array, config: DTGSHConfig) -> jax.Array:
    """Indices of ``config.k`` of the m candidate goals, a k-DPP draw [DTGSH, Sec. 4.2].

    Args:
      key: PRNG key.
      goals: (m, goal_size) relabelled goals of the candidates.
      config: the sampler's config (``k``, ``sigma``, ``kernel``, ``num_features``,
        ``rank``).

    Returns:
      (k,) int32 distinct indices into ``goals``; P(S) = det(L_S) / e_k(L) with
      ``L = rbf_kernel(goals, sigma)`` (exact kernel).
    """
    if config.kernel == "exact":
        return dpp.sample_kdpp(key, dpp.rbf_kernel(goals, config.sigma), config.k)
    if config.kernel == "lowrank":
        kernel = dpp.rbf_kernel(goals, config.sigma)
        return dpp.sample_kdpp_lowrank(key, kernel, config.k, rank=config.rank)
    k_feat, k_dpp = jax.random.split(key)
    features = dpp.rbf_random_features(k_feat, goals, config.sigma, config.num_features)
    return dpp.sample_kdpp_dual(k_dpp, features, config.k)


def lowrank_certificate(goals: jax.Array, config: DTGSHConfig) -> jax.Array:
    """trace(E) / floor of ``kernel="lowrank"``'s k-DPP on m candidate goals.

    :func:`jaxher.dpp.lowrank_certificate` of the RBF kernel :func:`select_goals` draws
    from, at ``config.rank``: <= 1 certifies that the low-rank draw is as exact as the
    exact kernel's (the derivation in :func:`jaxher.dpp.sample_kdpp_lowrank`); larger says
    by how many floors its Nystrom kernel is off. The sampler's ``diagnose`` reports the
    largest over a minibatch's groups, and the training loop logs it each epoch as
    ``sampler_dpp_certificate``.

    Args:
      goals: (m, goal_size) relabelled goals of the candidates.
      config: the sampler's config (``sigma``, ``rank``).

    Returns:
      Scalar ratio >= 0.
    """
    return dpp.lowrank_certificate(dpp.rbf_kernel(goals, config.sigma), config.rank)


def make_dtgsh_sampler(
    *,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
    strategy: str = "future",
    replay_k: float = 4.0,
    window: int = DTGSHConfig.window,
    goal_type: str = DTGSHConfig.goal_type,
    clip: float | None = DTGSHConfig.clip,
    num_candidates: int = DTGSHConfig.num_candidates,
    k: int = DTGSHConfig.k,
    sigma: float = DTGSHConfig.sigma,
    relabel_p: float | None = DTGSHConfig.relabel_p,
    kernel: str = DTGSHConfig.kernel,
    num_features: int = DTGSHConfig.num_features,
    rank: int = DTGSHConfig.rank,
) -> Sampler:
    """DTGSH sampler (see the module docstring); options are :class:`DTGSHConfig`'s fields.

    ``strategy`` is the relabelling strategy of the candidates (``none``: no relabelling,
    whatever ``relabel_p``); ``replay_k`` only matters with ``relabel_p=None``.

    Raises:
      ValueError: for a bad option (naming it and the allowed values). ``sample`` raises
        at trace time when ``batch_size`` is not a multiple of ``k``, or the goals are too
        short for ``goal_type="rotation"``.
    """
    cfg = DTGSHConfig(
        window=window,
        goal_type=goal_type,
        clip=clip,
        num_candidates=num_candidates,
        k=k,
        sigma=sigma,
        relabel_p=relabel_p,
        kernel=kernel,
        num_features=num_features,
        rank=rank,
    )
    default_p = her.relabel_probability(strategy, replay_k)
    p_relabel = default_p if cfg.relabel_p is None or strategy == "none" else cfg.relabel_p

    def check_goals(goal_size: int, horizon: int) -> None:
        if cfg.goal_type == "rotation" and goal_size <= 3:
            raise ValueError(
                f"dtgsh goal_type='rotation' needs goals longer than 3 (position + "
                f"quaternion), got goal_size {goal_size}; use goal_type='full'"
            )
        if cfg.window > horizon + 1:
            raise ValueError(f"dtgsh.window must be <= T + 1 = {horizon + 1}, got {cfg.window}")

    def init(spec: BufferSpec) -> DTGSHState:
        check_goals(spec.goal_size, spec.episode_length)
        return DTGSHState(
            diversity=jnp.zeros((spec.capacity_episodes,), jnp.float32),
            num_updates=jnp.zeros((), jnp.int32),
        )

    def on_add(
        state: DTGSHState, buffer: BufferState, slots: jax.Array, episodes: Episode
    ) -> DTGSHState:
        del buffer
        d = diversity(episodes.achieved_goal, cfg).astype(jnp.float32)
        return state._replace(diversity=state.diversity.at[slots].set(d, mode="drop"))

    def check_batch(batch_size: int) -> int:
        if batch_size % cfg.k:
            raise ValueError(
                f"dtgsh batch_size must be a multiple of k = {cfg.k} (one k-DPP per {cfg.k} "
                f"transitions), got {batch_size}"
            )
        return batch_size // cfg.k

    def candidates(key: jax.Array, buffer: BufferState, state: DTGSHState, groups: int):
        """``groups * m`` candidate transitions by diversity and their (relabelled) goals,
        and the key left for the k-DPPs (``sample`` and ``diagnose`` draw the same ones)."""
        eps = buffer.episodes
        T = eps.action.shape[1]
        check_goals(eps.achieved_goal.shape[-1], T)
        n = groups * cfg.num_candidates
        k_ep, k_t, k_rand, k_goal, k_dpp = jax.random.split(key, 5)
        mask = _common.stored_mask(buffer)
        episode_idx, _ = _common.sample_proportional(k_ep, state.diversity, mask, (n,))
        t_idx = jax.random.randint(k_t, (n,), 0, T, jnp.int32)
        random_idx, _ = _common.sample_proportional(k_rand, state.diversity, mask, (n,))
        goal = her.relabel(k_goal, strategy, p_relabel, episode_idx, t_idx, T, random_idx)
        goals = jnp.where(
            goal.relabelled[:, None],
            eps.achieved_goal[goal.episode_idx, goal.t_idx],
            eps.desired_goal[episode_idx],
        ).reshape(groups, cfg.num_candidates, -1)
        return episode_idx, t_idx, goal, goals, k_dpp

    def sample(key: jax.Array, buffer: BufferState, state: DTGSHState, batch_size: int) -> Batch:
        groups, m = check_batch(batch_size), cfg.num_candidates
        episode_idx, t_idx, goal, goals, k_dpp = candidates(key, buffer, state, groups)
        chosen = jax.vmap(lambda kk, g: select_goals(kk, g, cfg))(
            jax.random.split(k_dpp, groups), goals
        )  # (groups, k)
        # a group whose goal kernel is not finite gets -1s from the k-DPP: fall back to its
        # first k candidates (i.i.d. draws, so a uniform k-subset) rather than index with -1
        bad = chosen[:, :1] < 0
        chosen = jnp.where(bad, jnp.arange(cfg.k, dtype=chosen.dtype), chosen)
        flat = (chosen + m * jnp.arange(groups)[:, None]).reshape(-1)
        pick = lambda x: x[flat]
        return her.gather(
            buffer.episodes,
            pick(episode_idx),
            pick(t_idx),
            jax.tree.map(pick, goal),
            compute_reward,
        )

    def diagnose(
        key: jax.Array, buffer: BufferState, state: DTGSHState, batch_size: int
    ) -> dict[str, jax.Array]:
        if cfg.kernel != "lowrank":
            return {}
        goals = candidates(key, buffer, state, check_batch(batch_size))[3]
        return {"dpp_certificate": jax.vmap(lambda g: lowrank_certificate(g, cfg))(goals).max()}

    def update(state: DTGSHState, batch: Batch, td_error: jax.Array) -> DTGSHState:
        del batch, td_error
        return state._replace(num_updates=state.num_updates + 1)

    return Sampler(
        init=init,
        on_add=on_add,
        sample=sample,
        update=update,
        diagnose=diagnose,
        sample_ahead=_common.counter_sample_ahead(sample),
    )
