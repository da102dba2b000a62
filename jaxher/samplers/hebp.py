"""HEBP: energy-based hindsight experience prioritisation (Zhao & Tresp, CoRL 2018).

"Energy-Based Hindsight Experience Prioritization", the authors' code
ruizhaogit/EnergyBasedPrioritization ("the reference" below). At insertion each episode gets
its trajectory energy:

- per step (dt = 0.04, g = 9.81, m = 1): potential ``PE_t = g (z_t - z_0)`` with z the
  height coordinate of the achieved goal, kinetic ``KE_t = 0.5 |(p_t - p_{t-1}) / dt|^2``
  of its position ``p = ag[..., :3]``, and for the Hand tasks (``rotational=True``, goals
  position + quaternion) rotational ``RE_t = 0.5 |(e_t - e_{t-1}) / dt|^2`` of the Euler
  angles of the goal quaternion, *not* wrapped, as the reference (a rotation through
  +-pi shows up as a spike, which the increment clip bounds);
- ``E_t = PE_t + KE_t (+ RE_t)`` for t = 1..T; increments ``dE_1 = E_1``,
  ``dE_t = E_t - E_{t-1}``, each clipped to [0, clip_energy]; the trajectory energy is
  their sum [HEBP, Eq. 4-6].

``sample`` draws episodes with probability proportional to ``E^(1 / (temperature + 0.01))``
(the reference's ``np.power(energy, 1 / (temperature + 1e-2))`` with temperature 1, i.e.
``E^(1 / 1.01)``, not rank based), ``t`` uniform and goals relabelled with the configured
strategy ("future" by default). A buffer whose energies are all 0 is sampled uniformly.
Goals with no height coordinate (fewer than 3 entries, e.g. the 2-D point tasks) have no
potential energy.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxher import her
from jaxher.replay import BufferSpec, BufferState
from jaxher.samplers import _common
from jaxher.samplers.base import Sampler
from jaxher.types import Batch, Episode

__all__ = [
    "TASK_DEFAULTS",
    "HEBPConfig",
    "HEBPState",
    "make_hebp_sampler",
    "options_for",
    "trajectory_energy",
]

TASK_DEFAULTS: dict[str, dict[str, object]] = {
    "FetchPush": {},
    "FetchPickAndPlace": {},
    "FetchSlide": {},
    "HandManipulateEggFull": {"rotational": True, "clip_energy": 2.5},
    "HandManipulateEggRotate": {"rotational": True, "clip_energy": 2.5},
    "HandManipulateBlockFull": {"rotational": True, "clip_energy": 2.5},
    "HandManipulateBlockRotateXYZ": {"rotational": True, "clip_energy": 2.5},
    "HandManipulatePenRotate": {"rotational": True, "clip_energy": 2.5},
    "HandManipulatePenFull": {"rotational": True, "clip_energy": 2.5},
}


@dataclasses.dataclass(frozen=True)
class HEBPConfig:
    """HEBP hyperparameters (reference defaults, Fetch).

    Attributes:
      clip_energy: upper clip of each energy increment (0.5 Fetch, 2.5 Hand).
      temperature: sampling exponent is ``1 / (temperature + 0.01)`` (reference 1).
      dt: time step of the finite differences (reference 0.04 s).
      gravity: g of the potential energy (9.81).
      height_axis: goal coordinate used as height z (2); goals no longer than it have no
        potential energy.
      rotational: add the rotational energy of the goal quaternion ``ag[..., 3:7]``
        (Hand tasks).
    """

    clip_energy: float = 0.5
    temperature: float = 1.0
    dt: float = 0.04
    gravity: float = 9.81
    height_axis: int = 2
    rotational: bool = False

    def __post_init__(self):
        o = "hebp"
        _common.check_real(o, "clip_energy", self.clip_energy, lo=0, lo_open=True)
        _common.check_real(o, "temperature", self.temperature, lo=-0.01, lo_open=True)
        _common.check_real(o, "dt", self.dt, lo=0, lo_open=True)
        _common.check_real(o, "gravity", self.gravity, lo=0)
        _common.check_int(o, "height_axis", self.height_axis, lo=0)
        _common.check_choice(o, "rotational", self.rotational, (False, True))


def options_for(env_name: str) -> dict[str, object]:
    """The reference's HEBP options for ``env_name`` (e.g. ``"HandManipulatePenRotate-v0"``)."""
    return _common.options_for(TASK_DEFAULTS, env_name)


class HEBPState(NamedTuple):
    """Per-episode trajectory energy, written once at insertion."""

    energy: jax.Array  # (capacity_episodes,) float32, trajectory energy of each slot
    num_updates: jax.Array  # () int32, gradient steps seen


def _quat2euler(quat: jax.Array) -> jax.Array:
    from envs import rotations  # deferred: only the Hand tasks need it

    return rotations.quat2euler(quat)


def trajectory_energy(achieved_goal: jax.Array, config: HEBPConfig) -> jax.Array:
    """Trajectory energy [HEBP, Eq. 4-6] of (..., T + 1, goal_size) achieved goals.

    Returns:
      (...,) float32 energies, sums of T increments clipped to [0, clip_energy].
    """
    ag = jnp.asarray(achieved_goal, jnp.float32)
    position = ag[..., :3]
    velocity = jnp.diff(position, axis=-2) / config.dt
    energy = 0.5 * jnp.sum(velocity**2, axis=-1)  # (..., T), KE_1..KE_T
    if ag.shape[-1] > config.height_axis:
        z = ag[..., config.height_axis]
        energy = energy + config.gravity * (z[..., 1:] - z[..., :1])
    if config.rotational:
        euler = _quat2euler(ag[..., 3:7])
        angular = jnp.diff(euler, axis=-2) / config.dt
        energy = energy + 0.5 * jnp.sum(angular**2, axis=-1)
    increments = jnp.concatenate([energy[..., :1], jnp.diff(energy, axis=-1)], axis=-1)
    return jnp.sum(jnp.clip(increments, 0.0, config.clip_energy), axis=-1)


def make_hebp_sampler(
    *,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
    strategy: str = "future",
    replay_k: float = 4.0,
    clip_energy: float = HEBPConfig.clip_energy,
    temperature: float = HEBPConfig.temperature,
    dt: float = HEBPConfig.dt,
    gravity: float = HEBPConfig.gravity,
    height_axis: int = HEBPConfig.height_axis,
    rotational: bool = HEBPConfig.rotational,
) -> Sampler:
    """HEBP sampler (see the module docstring); options are :class:`HEBPConfig`'s fields.

    Raises:
      ValueError: for a bad option; ``init`` for ``rotational=True`` with goals that are
        not position + quaternion (7 entries).
    """
    cfg = HEBPConfig(clip_energy, temperature, dt, gravity, height_axis, rotational)
    relabel_p = her.relabel_probability(strategy, replay_k)
    exponent = 1.0 / (cfg.temperature + 0.01)

    def init(spec: BufferSpec) -> HEBPState:
        if cfg.rotational and spec.goal_size != 7:
            raise ValueError(
                f"hebp rotational=True needs position + quaternion goals (goal_size 7), "
                f"got goal_size {spec.goal_size}"
            )
        return HEBPState(
            energy=jnp.zeros((spec.capacity_episodes,), jnp.float32),
            num_updates=jnp.zeros((), jnp.int32),
        )

    def on_add(
        state: HEBPState, buffer: BufferState, slots: jax.Array, episodes: Episode
    ) -> HEBPState:
        del buffer
        e = trajectory_energy(episodes.achieved_goal, cfg)
        return state._replace(energy=state.energy.at[slots].set(e, mode="drop"))

    def sample(key: jax.Array, buffer: BufferState, state: HEBPState, batch_size: int) -> Batch:
        eps = buffer.episodes
        T = eps.action.shape[1]
        k_ep, k_t, k_rand, k_goal = jax.random.split(key, 4)
        mask = _common.stored_mask(buffer)
        priority = jnp.power(state.energy, exponent)
        episode_idx, _ = _common.sample_proportional(k_ep, priority, mask, (batch_size,))
        t_idx = jax.random.randint(k_t, (batch_size,), 0, T, jnp.int32)
        random_idx = jax.random.randint(k_rand, (batch_size,), 0, buffer.size, jnp.int32)
        goal = her.relabel(k_goal, strategy, relabel_p, episode_idx, t_idx, T, random_idx)
        return her.gather(eps, episode_idx, t_idx, goal, compute_reward)

    def update(state: HEBPState, batch: Batch, td_error: jax.Array) -> HEBPState:
        del batch, td_error
        return state._replace(num_updates=state.num_updates + 1)

    return Sampler(
        init=init,
        on_add=on_add,
        sample=sample,
        update=update,
        sample_ahead=_common.counter_sample_ahead(sample),
    )
