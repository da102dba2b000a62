"""The part of a MuJoCo goal env that does not depend on the task: what the Fetch and Hand
ports share.

A port subclasses :class:`MjxGoalEnv`, builds its ``mujoco.MjModel`` in :meth:`_build_model`
and defines the task: ``_obs``, ``compute_reward`` / ``compute_success``, ``reset`` and a
``step`` that sets the controls, calls :meth:`MjxGoalEnv._substeps` and ends with
:meth:`MjxGoalEnv._transition`. The base puts the model on the device for the configured
MJX implementation (:mod:`envs.impl`: MJX's JAX code or MuJoCo Warp) and makes the data,
the fresh-episode state and the post-step state the same way for every port.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from envs import impl as mjx_impl
from envs.base import GoalEnv, State

__all__ = ["MjxGoalEnv"]


class MjxGoalEnv(GoalEnv):
    """A goal env on a MuJoCo model stepped by MJX, ``n_substeps`` physics steps an env step.

    ``State.pipeline_state`` is the ``mjx.Data``; ``obs["desired_goal"]`` carries the goal.
    The config needs the physics options (``n_substeps``, ``timestep``; :func:`envs.assets.
    check_physics_options`) and the implementation's (``impl``, ``naconmax``, ``njmax``;
    :func:`envs.impl.check_options`).

    Class attributes a port sets:
      PHYSICS: the named physics presets (``envs.make(name, physics=...)``).
      WARP_NJMAX: MuJoCo Warp's constraint rows per world when ``config.njmax`` is None.
      WARP_CONTACTS_PER_WORLD: contacts per world to budget in ``naconmax``
        (:func:`envs.impl.with_naconmax`).
    """

    PHYSICS: ClassVar[dict]
    WARP_NJMAX: ClassVar[int]
    WARP_CONTACTS_PER_WORLD: ClassVar[int]

    def __init__(self, config: Any):
        super().__init__(config)
        self.mj_model = self._build_model(config)
        self._impl_model = mjx_impl.impl_model(self.mj_model, config.impl)
        self.mjx_model = mjx.put_model(self._impl_model, impl=config.impl)
        self._dt = config.n_substeps * config.timestep

    @abc.abstractmethod
    def _build_model(self, config: Any) -> mujoco.MjModel:
        """The port's compiled model under ``config`` (called once, by ``__init__``)."""

    @abc.abstractmethod
    def _obs(self, d: mjx.Data, goal: jax.Array) -> dict:
        """The goal-observation dict of data ``d`` (kinematics up to date) and goal ``goal``."""

    @property
    def dt(self) -> float:
        """Seconds of simulated time an env step: ``n_substeps * timestep``."""
        return self._dt

    @property
    def backend(self) -> str:
        return "mjx" if self.config.impl == "jax" else "warp"

    def _check_action(self, action: jax.Array) -> jax.Array:
        # At trace time: one env's action, (action_size,); batches go through vmap.
        action = jnp.asarray(action)
        if action.shape != (self.action_size,):
            raise ValueError(f"action must have shape ({self.action_size},), got {action.shape}")
        return action

    def _kinematics(self, d: mjx.Data) -> mjx.Data:
        # The positions and Jacobian inputs the observations read: mj_forward's part that
        # they depend on (the dynamics are recomputed by the next mjx.step).
        return mjx_impl.forward_kinematics(self.mjx_model, d)

    def _substeps(self, d: mjx.Data) -> mjx.Data:
        """``n_substeps`` physics steps (``mjx.step``) from ``d``, controls as they are."""
        return jax.lax.fori_loop(
            0, self.config.n_substeps, lambda _, x: mjx.step(self.mjx_model, x), d
        )

    def _data_at(self, qpos: jax.Array, qvel: jax.Array) -> mjx.Data:
        """Fresh MJX data of the configured implementation with ``qpos`` and ``qvel`` written,
        nothing computed yet."""
        d = mjx_impl.make_data(self._impl_model, self.mjx_model, self.config, self.WARP_NJMAX)
        return d.replace(qpos=jnp.asarray(qpos, jnp.float32), qvel=jnp.asarray(qvel, jnp.float32))

    def init_data(self, qpos: jax.Array, qvel: jax.Array) -> mjx.Data:
        """MJX data at ``(qpos, qvel)`` with fresh kinematics (the reference's reset of the
        data and ``mj_forward``), for the configured implementation."""
        return self._kinematics(self._data_at(qpos, qvel))

    def state_from_data(self, d: mjx.Data, goal: jax.Array) -> State:
        """A fresh-episode State for data ``d`` (kinematics up to date) and ``goal``."""
        obs = self._obs(d, jnp.asarray(goal, jnp.float32))
        success = self.compute_success(obs["achieved_goal"], obs["desired_goal"])
        info = {
            "is_success": success,
            "steps": jnp.zeros((), jnp.int32),
            **mjx_impl.overflow_info(self.config.impl, d),
        }
        zero = jnp.zeros((), jnp.float32)
        return State(d, obs, zero, zero, {}, info)

    def state_at(self, qpos: jax.Array, qvel: jax.Array, goal: jax.Array) -> State:
        """A fresh-episode State at ``(qpos, qvel)`` with ``goal``: :meth:`init_data` then
        :meth:`state_from_data` (e.g. a reference env's state mapped onto the port by
        :func:`envs.assets.map_state`)."""
        return self.state_from_data(self.init_data(qpos, qvel), goal)

    def _transition(self, state: State, d: mjx.Data) -> State:
        """The State after the env step from ``state`` that ended in data ``d``: observation,
        reward and success for the episode's goal, the step counted."""
        goal = state.obs["desired_goal"]
        obs = self._obs(d, goal)
        reward = self.compute_reward(obs["achieved_goal"], goal)
        success = self.compute_success(obs["achieved_goal"], goal)
        info = {
            **state.info,
            "is_success": success,
            "steps": state.info["steps"] + 1,
            **mjx_impl.overflow_info(self.config.impl, d),
        }
        return state.replace(pipeline_state=d, obs=obs, reward=reward, info=info)
