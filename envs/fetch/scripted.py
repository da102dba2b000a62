"""Hand-written feedback controllers for FetchPush and FetchPickAndPlace.

Stateless functions of the goal-env observation dict (numpy), usable on gymnasium-robotics
and on the MJX port alike; they exist to compare closed-loop behaviour of the two
(:func:`reference_successes` / :func:`port_successes`: the parity test of the physics presets,
``tests/test_fetch.py``, and ``benchmarks/presets.py``, both judging by
:mod:`envs.fetch.parity`).
"""

from __future__ import annotations

import numpy as np

from envs import feedback

__all__ = ["pick_and_place", "policy", "port_successes", "push", "reference_successes"]

_GAIN = 10.0  # action per metre of position error (an action of 1 moves 5 cm)
EPISODE_STEPS = 50  # the reference's time limit for these tasks


def push(obs: dict) -> np.ndarray:
    """Go behind the block (opposite the goal), lower, then push it along the goal direction."""
    o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
    return feedback.push(
        o[:3], o[3:6], goal, gain=_GAIN, behind=0.06, in_place_along=-0.04,
        in_place_across=0.012, push_dz=-0.01, far=0.02, hover=0.06, approach_along=-0.05,
        gripper=(0.0,),
    )  # fmt: skip


def pick_and_place(obs: dict) -> np.ndarray:
    """Open above the block, descend, close, carry it to the goal."""
    o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
    width = o[9] + o[10]
    return feedback.pick_and_place(o[:3], o[3:6], width, goal, gain=_GAIN, hold_width=0.06,
                                   hover=0.06)  # fmt: skip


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
