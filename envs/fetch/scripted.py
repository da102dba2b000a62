"""Hand-written feedback controllers for FetchPush and FetchPickAndPlace.

Stateless functions of the goal-env observation dict (numpy), usable on gymnasium-robotics
and on the MJX port alike; they exist to compare closed-loop behaviour of the two
(:func:`reference_successes` / :func:`port_successes`: the parity test of the physics presets,
``tests/test_fetch.py``, and ``benchmarks/presets.py``, both judging by
:mod:`envs.fetch.parity`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["pick_and_place", "policy", "port_successes", "push", "reference_successes"]

_GAIN = 10.0  # action per metre of position error (an action of 1 moves 5 cm)
EPISODE_STEPS = 50  # the reference's time limit for these tasks


def _towards(grip: np.ndarray, target: np.ndarray, gripper: float) -> np.ndarray:
    return np.clip(np.append(_GAIN * (target - grip), gripper), -1.0, 1.0)


def push(obs: dict) -> np.ndarray:
    """Go behind the block (opposite the goal), lower, then push it along the goal direction."""
    o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
    grip, obj = o[:3], o[3:6]
    to_goal = goal[:2] - obj[:2]
    dist = np.linalg.norm(to_goal)
    u = to_goal / max(dist, 1e-6)
    rel = grip[:2] - obj[:2]
    along, across = rel @ u, rel @ np.array([-u[1], u[0]])
    behind = obj[:2] - 0.06 * u
    if along < -0.04 and abs(across) < 0.012:
        # In place: push, steering the block back onto the line to the goal.
        target_xy = grip[:2] + min(dist, 0.05) * u - 0.5 * across * np.array([-u[1], u[0]])
        return _towards(grip, np.append(target_xy, obj[2] - 0.01), 0.0)
    far = np.linalg.norm(grip[:2] - behind) > 0.02
    z = obj[2] + 0.06 if far and along > -0.05 else obj[2] - 0.01
    return _towards(grip, np.append(behind, z), 0.0)


def pick_and_place(obs: dict) -> np.ndarray:
    """Open above the block, descend, close, carry it to the goal."""
    o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
    grip, obj, width = o[:3], o[3:6], o[9] + o[10]
    rel = obj - grip
    holding = np.linalg.norm(rel) < 0.02 and width < 0.06
    if holding:
        return _towards(grip, goal, -1.0)
    if np.linalg.norm(rel[:2]) > 0.01:
        return _towards(grip, np.append(obj[:2], obj[2] + 0.06), 1.0)
    if rel[2] < -0.005:
        return _towards(grip, obj, 1.0)
    return np.array([0.0, 0.0, 0.0, -1.0])


def policy(name: str, obs: dict) -> np.ndarray:
    """The controller for env ``name`` (``FetchPush*`` or ``FetchPickAndPlace*``)."""
    if name.startswith("FetchPush"):
        return push(obs)
    if name.startswith("FetchPickAndPlace"):
        return pick_and_place(obs)
    raise ValueError(f"no scripted controller for {name!r}; have FetchPush, FetchPickAndPlace")


def reference_successes(name: str, seeds) -> list[int]:
    """The controller's success (0 / 1) in gymnasium-robotics' own env ``name`` (C MuJoCo, its
    physics), one :data:`EPISODE_STEPS`-step episode per reset seed."""
    from envs import reference

    env = reference.make_reference(name).unwrapped
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        info = {"is_success": 0.0}
        for _ in range(EPISODE_STEPS):
            obs, _, _, _, info = env.step(policy(name, obs))
        out.append(int(info["is_success"]))
    env.close()
    return out


def port_successes(name: str, reset, step, seeds) -> list[int]:
    """The controller's success (0 / 1) in a port of ``name``: ``reset(key)`` /
    ``step(state, action)`` (e.g. jitted ``env.reset`` / ``env.step``), one episode per seed
    (``jax.random.key(seed)``), the observation brought to the host for the controller."""
    import jax
    import jax.numpy as jnp

    out = []
    for seed in seeds:
        state = reset(jax.random.key(int(seed)))
        for _ in range(EPISODE_STEPS):
            action = policy(name, jax.tree.map(np.asarray, state.obs))
            state = step(state, jnp.asarray(action, jnp.float32))
        out.append(int(state.info["is_success"]))
    return out
