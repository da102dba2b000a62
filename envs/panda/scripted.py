"""Hand-written feedback controllers for PandaReach, PandaPush and PandaPickAndPlace.

Stateless functions of the goal-env observation dict (numpy), ``"ee"`` control, usable on
panda-gym 3.0.7 (PyBullet) and on the MJX port alike: the observation is panda-gym's
(``panda_gym.envs.robots.panda.Panda.get_obs`` then the task's ``get_obs``): the end
effector's position and velocity, the finger opening when the gripper is free, then the
object's position, Euler angles and velocities. They exist to compare the closed-loop
behaviour of the two (:func:`reference_successes` / :func:`port_successes`, the slow test
``tests/test_panda_scripted.py::test_scripted_success_matches_reference``, its result
``benchmarks/results/scripted-panda-cpu.md``), judged by the chi-square two-proportion test
of :func:`envs.fetch.parity.success_p_value`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

__all__ = [
    "EPISODE_STEPS",
    "TASKS",
    "pick_and_place",
    "policy",
    "port_successes",
    "push",
    "reach",
    "reference_successes",
]

_GAIN = 7.0  # action per metre of position error (an action of 1 moves the target 5 cm)
EPISODE_STEPS = 50  # panda-gym's time limit for these tasks
TASKS = ("PandaReach", "PandaPush", "PandaPickAndPlace")


def _towards(ee: np.ndarray, target: np.ndarray, *gripper: float) -> np.ndarray:
    return np.clip(np.append(_GAIN * (target - ee), gripper), -1.0, 1.0)


def reach(obs: dict) -> np.ndarray:
    """Move the end effector straight to the goal (action ``(3,)``)."""
    ee = np.asarray(obs["observation"])[:3]
    return _towards(ee, np.asarray(obs["desired_goal"]))


def push(obs: dict) -> np.ndarray:
    """Go behind the cube (opposite the goal) above it, lower, then push it along the goal
    direction, steering it back onto the line to the goal (action ``(3,)``)."""
    o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
    ee, obj = o[:3], o[6:9]
    to_goal = goal[:2] - obj[:2]
    dist = np.linalg.norm(to_goal)
    u = to_goal / max(dist, 1e-6)
    side = np.array([-u[1], u[0]])
    rel = ee[:2] - obj[:2]
    along, across = rel @ u, rel @ side
    behind = obj[:2] - 0.08 * u
    if along < -0.03 and abs(across) < 0.02:
        # In place: push, steering the cube back onto the line to the goal.
        target_xy = ee[:2] + min(dist, 0.05) * u - 0.5 * across * side
        return _towards(ee, np.append(target_xy, obj[2]))
    far = np.linalg.norm(ee[:2] - behind) > 0.025
    z = obj[2] + 0.05 if far and along > -0.075 else obj[2]
    return _towards(ee, np.append(behind, z))


def pick_and_place(obs: dict) -> np.ndarray:
    """Open above the cube, descend, close, carry it to the goal (action ``(4,)``)."""
    o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
    ee, width, obj = o[:3], o[6], o[7:10]
    rel = obj - ee
    holding = np.linalg.norm(rel) < 0.02 and width < 0.045
    if holding:
        return _towards(ee, goal, -1.0)
    if np.linalg.norm(rel[:2]) > 0.01:
        return _towards(ee, np.append(obj[:2], obj[2] + 0.05), 1.0)
    if rel[2] < -0.005:
        return _towards(ee, obj, 1.0)
    return np.array([0.0, 0.0, 0.0, -1.0])


_POLICIES = {"PandaReach": reach, "PandaPush": push, "PandaPickAndPlace": pick_and_place}


def policy(name: str) -> Callable[[dict], np.ndarray]:
    """The controller of env ``name`` (``PandaReach``, ``PandaPush``, ``PandaPickAndPlace``,
    or their ``Dense`` variants).

    Raises:
      ValueError: for any other name.
    """
    base = name.removesuffix("Dense")
    if base not in _POLICIES:
        raise ValueError(f"no scripted controller for {name!r}; have {', '.join(TASKS)}")
    return _POLICIES[base]


def reference_successes(name: str, seeds: Sequence[int]) -> np.ndarray:
    """The controller's success in panda-gym's own env (PyBullet, its physics).

    panda-gym's first-success termination is not applied, as in the port: success is
    ``info["is_success"]`` after the last step.

    Args:
      name: ``PandaReach``, ``PandaPush`` or ``PandaPickAndPlace`` (or ``Dense``): the env
        ``{name}-v3`` of ``gymnasium.make``.
      seeds: one :data:`EPISODE_STEPS`-step episode per ``env.reset(seed=...)``.

    Returns:
      int array (len(seeds),) of 0 / 1.
    """
    import gymnasium as gym
    import panda_gym  # noqa: F401  (registers the envs)

    act = policy(name)
    env = gym.make(f"{name}-v3").unwrapped
    out = []
    try:
        for seed in seeds:
            obs, _ = env.reset(seed=int(seed))
            info = {"is_success": False}
            for _ in range(EPISODE_STEPS):
                obs, _, _, _, info = env.step(act(obs).astype(np.float32))
            out.append(int(info["is_success"]))
    finally:
        env.close()
    return np.array(out)


def port_successes(name: str, seeds: Sequence[int], env=None) -> np.ndarray:
    """The controller's success in the MJX port, success at the last step.

    The episodes run one after another through the jitted single-env ``reset`` / ``step``,
    the observation brought to the host for the controller each step (on a CPU,
    ``jax.vmap`` over the episodes measured far slower than this).

    Args:
      name: as for :func:`reference_successes`.
      seeds: one :data:`EPISODE_STEPS`-step episode per ``reset(jax.random.key(seed))``.
      env: the port to drive; None: ``envs.make(name)``.

    Returns:
      int array (len(seeds),) of 0 / 1.
    """
    import jax
    import jax.numpy as jnp

    import envs

    if env is None:
        env = envs.make(name)
    act = policy(name)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    out = []
    for seed in seeds:
        state = reset(jax.random.key(int(seed)))
        for _ in range(EPISODE_STEPS):
            action = act(jax.tree.map(np.asarray, state.obs))
            state = step(state, jnp.asarray(action, jnp.float32))
        out.append(int(state.info["is_success"]))
    return np.array(out)
