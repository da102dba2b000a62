"""Gymnasium adapters for jaxher goal envs: a ``VectorEnv`` over N envs and a single ``Env``.

Both expose the gymnasium-robotics goal-env interface: ``Dict`` observation spaces with keys
``observation``, ``achieved_goal``, ``desired_goal``; ``compute_reward(achieved_goal,
desired_goal, info)`` (NumPy in, NumPy out, vectorised); ``info["is_success"]`` (a float32
0.0 / 1.0, as gymnasium-robotics' own envs report it); episodes truncated after
``env.episode_length`` steps and never terminated.

The vector adapter runs ``jit(vmap(reset))`` and ``jit(vmap(step))`` on the default device and
autoresets in the same step (gymnasium's ``AutoresetMode.SAME_STEP``), with the ``infos`` of
gymnasium's ``SyncVectorEnv`` in that mode (see :class:`GymVectorGoalEnv`): a truncated env's
returned observation is already the next episode's first one, and the finished episode's last
observation and info are in ``infos["final_obs"]`` and ``infos["final_info"]``. Building
either adapter compiles nothing; the first ``reset`` / ``step`` does.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from envs.base import BATCHING, GoalEnv, default_batching, over_envs, select_envs

__all__ = ["GymGoalEnv", "GymVectorGoalEnv", "goal_observation_space"]


def goal_observation_space(env: GoalEnv) -> gymnasium.spaces.Dict:
    """The single-env ``Dict`` observation space of ``env`` (float32, unbounded)."""

    def box(n: int) -> gymnasium.spaces.Box:
        return gymnasium.spaces.Box(-np.inf, np.inf, (n,), np.float32)

    return gymnasium.spaces.Dict(
        {
            "observation": box(env.observation_size),
            "achieved_goal": box(env.goal_size),
            "desired_goal": box(env.goal_size),
        }
    )


def _action_space(env: GoalEnv) -> gymnasium.spaces.Box:
    return gymnasium.spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)


def _to_numpy(tree: Any) -> Any:
    return jax.tree.map(np.asarray, tree)


def _success(info: dict) -> np.ndarray:
    # float32 whatever the env computes it in: gymnasium-robotics reports np.float32.
    return np.asarray(info["is_success"], dtype=np.float32)


class GymVectorGoalEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` copies of a jaxher ``GoalEnv`` as one gymnasium ``VectorEnv``.

    ``reset`` and ``step`` return the ``infos`` that gymnasium's
    ``SyncVectorEnv(..., autoreset_mode=AutoresetMode.SAME_STEP)`` builds from N
    :class:`GymGoalEnv` (``VectorEnv._add_info``: each per-env key ``key`` batched into an
    (N,) array with a bool mask ``_key`` of the envs that reported it):

    - ``is_success``: (N,) float32, with ``_is_success`` all True. On a step where env i
      is truncated it is the *new* episode's initial value (the reset's info replaces the
      step's, as in ``SyncVectorEnv``); the finished episode's is in ``final_info``.
    - only on a step where some env is truncated: ``final_obs``, an (N,) object array
      holding the finished episodes' last observations (single-env ``Dict`` observations:
      a dict of (observation_size,) / (goal_size,) float32 arrays) and None elsewhere;
      ``final_info``, a dict of the finished episodes' last-step infos batched the same
      way (``{"is_success": (N,) float32, 0 where not finished, "_is_success": mask}``);
      ``_final_obs`` and ``_final_info``, (N,) bool, True exactly where ``truncated`` is.

    Rewards are float32 and ``terminated`` is always False.

    Args:
      env: the goal env (e.g. ``envs.make("FetchPush")``).
      num_envs: batch size N (>= 1).
      batching: ``"vmap"``, ``"map"`` or ``"auto"`` (``lax.map`` for MJX envs on a CPU,
        where vmapped MJX compiles for minutes; see :data:`envs.base.BATCHING`).
    """

    metadata: ClassVar[dict] = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, env: GoalEnv, num_envs: int, batching: str = "auto"):
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if batching not in ("auto", *BATCHING):
            raise ValueError(
                f"batching must be one of auto, {', '.join(BATCHING)}, got {batching!r}"
            )
        self.env = env
        self.num_envs = num_envs
        self.batching = default_batching(env) if batching == "auto" else batching
        self.single_observation_space = goal_observation_space(env)
        self.single_action_space = _action_space(env)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._reset = jax.jit(over_envs(env.reset, self.batching))
        self._step = jax.jit(self._step_and_autoreset)
        self._state = None
        self._key = jax.random.key(0)

    def _step_and_autoreset(self, state, action, keys):
        stepped = over_envs(self.env.step, self.batching)(state, action)
        truncated = stepped.info["steps"] >= self.env.episode_length
        fresh = over_envs(self.env.reset, self.batching)(keys)
        next_state = select_envs(truncated, fresh, stepped)  # MuJoCo Warp-safe (envs.impl)
        return next_state, stepped, truncated

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Resets every env; ``seed`` fixes the whole batch (same seed, same observations)."""
        if seed is not None:
            self._key = jax.random.key(seed)
        self._key, sub = jax.random.split(self._key)
        self._state = self._reset(jax.random.split(sub, self.num_envs))
        infos = {
            "is_success": _success(self._state.info),
            "_is_success": np.ones(self.num_envs, dtype=bool),
        }
        return _to_numpy(self._state.obs), infos

    def step(self, actions):
        """Steps every env; truncated ones restart in the same call (SAME_STEP autoreset)."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, dtype=np.float32)
        if actions.shape != self.action_space.shape:
            raise ValueError(
                f"actions must have shape {self.action_space.shape}, got {actions.shape}"
            )
        self._key, sub = jax.random.split(self._key)
        keys = jax.random.split(sub, self.num_envs)
        self._state, stepped, truncated = self._step(self._state, jnp.asarray(actions), keys)
        truncated = np.asarray(truncated)
        # After the autoreset: the new episodes' values where truncated, as SyncVectorEnv.
        infos = {
            "is_success": _success(self._state.info),
            "_is_success": np.ones(self.num_envs, dtype=bool),
        }
        if truncated.any():
            last_obs = _to_numpy(stepped.obs)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(truncated):
                final_obs[i] = {name: value[i] for name, value in last_obs.items()}
            final_success = np.where(truncated, _success(stepped.info), np.float32(0.0))
            infos["final_obs"], infos["_final_obs"] = final_obs, truncated.copy()
            infos["final_info"] = {"is_success": final_success, "_is_success": truncated.copy()}
            infos["_final_info"] = truncated.copy()
        return (
            _to_numpy(self._state.obs),
            np.asarray(stepped.reward),
            np.zeros(self.num_envs, dtype=bool),
            truncated,
            infos,
        )

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray:
        """gymnasium-robotics ``compute_reward`` (``info`` unused), broadcasting, NumPy."""
        return np.asarray(self.env.compute_reward(achieved_goal, desired_goal))


class GymGoalEnv(gymnasium.Env):
    """One jaxher ``GoalEnv`` as a gymnasium ``Env`` (jitted reset / step, no vmap).

    Truncates after ``env.episode_length`` steps (gymnasium's ``TimeLimit`` is not needed).
    """

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, env: GoalEnv):
        self.env = env
        self.observation_space = goal_observation_space(env)
        self.action_space = _action_space(env)
        self._reset = jax.jit(env.reset)
        self._step = jax.jit(env.step)
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # Keys come from gymnasium's seeded generator, so reset(seed=s) is reproducible.
        key = jax.random.key(int(self.np_random.integers(2**31)))
        self._state = self._reset(key)
        return _to_numpy(self._state.obs), {"is_success": _success(self._state.info)[()]}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {action.shape}"
            )
        self._state = self._step(self._state, jnp.asarray(action))
        truncated = int(self._state.info["steps"]) >= self.env.episode_length
        info = {"is_success": _success(self._state.info)[()]}
        return _to_numpy(self._state.obs), float(self._state.reward), False, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray:
        """gymnasium-robotics ``compute_reward`` (``info`` unused), broadcasting, NumPy."""
        return np.asarray(self.env.compute_reward(achieved_goal, desired_goal))
