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

from envs import feedback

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
# Closed on the cube, both finger motors push at their force limit, so the fingers and the
# cube drift together sideways in the hand, up to half the finger travel (2 cm; PyBullet:
# 1.95 cm measured): a 2-cm hold test would judge a grasp by a fraction of a millimetre.
_HOLD_RADIUS = 0.03
TASKS = ("PandaReach", "PandaPush", "PandaPickAndPlace")


def reach(obs: dict) -> np.ndarray:
    """Move the end effector straight to the goal (action ``(3,)``)."""
    ee = np.asarray(obs["observation"])[:3]
    return feedback.towards(_GAIN, ee, np.asarray(obs["desired_goal"]))


def push(obs: dict) -> np.ndarray:
    """Go behind the cube (opposite the goal) above it, lower, then push it along the goal
    direction, steering it back onto the line to the goal (action ``(3,)``)."""
    o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
    return feedback.push(
        o[:3], o[6:9], goal, gain=_GAIN, behind=0.08, in_place_along=-0.03,
        in_place_across=0.02, push_dz=0.0, far=0.025, hover=0.05, approach_along=-0.075,
    )  # fmt: skip


def pick_and_place(obs: dict) -> np.ndarray:
    """Open above the cube, descend, close, carry it to the goal (action ``(4,)``)."""
    o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
    return feedback.pick_and_place(o[:3], o[7:10], o[6], goal, gain=_GAIN, hold_width=0.045,
                                   hover=0.05, hold_radius=_HOLD_RADIUS)  # fmt: skip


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
