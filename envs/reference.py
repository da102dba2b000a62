"""The original env of a ported task (gymnasium-robotics on C MuJoCo, panda-gym on PyBullet;
CPU), and policies evaluated in it.

The parity tests compare the MJX ports with these envs step by step; this module runs a whole
policy in them, so that a policy trained on a port can be checked where the published results
were obtained: ``jaxher eval RUN --gymnasium`` (the CLI) or :func:`evaluate_policy`. A port
names its original by gymnasium id, ``"FetchPush-v4"``, or as ``"module:id"`` when another
package than gymnasium-robotics registers it (``"panda_gym:PandaPush-v3"``, gymnasium's own
convention for ``gymnasium.make``).

A physics preset of the port (``"fast"``, ...) can be applied to the reference model itself
(:func:`set_physics`): the same policy's success under the reference physics and under the
preset, both in C MuJoCo on gymnasium-robotics' model, is a task-level check of the preset
(the kind of check that separated the Fetch presets; see docs/envs.md).
"""

from __future__ import annotations

import contextlib
import importlib
import os
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

import envs
from envs._checks import check_int

__all__ = [
    "check",
    "evaluate_policy",
    "lockstep",
    "make_reference",
    "reference_id",
    "require",
    "set_physics",
    "source",
]

PolicyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (obs, goal) -> action, one env

_DEFAULT_MODULE = "gymnasium_robotics"
_DISTRIBUTIONS = {"gymnasium_robotics": "gymnasium-robotics", "panda_gym": "panda-gym"}


def _split(name: str) -> tuple[str, str]:
    """(module that registers the original, its gymnasium id) of the registered env ``name``."""
    ref = envs.spec(name).reference
    if ref is None:
        ported = ", ".join(n for n in envs.registered() if envs.spec(n).reference)
        packages = " or ".join(_DISTRIBUTIONS.values())
        raise ValueError(f"env {name!r} ports no env of {packages}; ported envs: {ported}")
    module, _, ref_id = ref.rpartition(":")
    return module or _DEFAULT_MODULE, ref_id


def reference_id(name: str) -> str:
    """The gymnasium id that the registered env ``name`` ports, e.g. ``"FetchPush-v4"``.

    Raises:
      ValueError: for an unknown name or an env of our own (no reference), naming the ones
        that have one.
    """
    return _split(name)[1]


def source(name: str) -> str:
    """The package whose env ``name`` ports, as pip names it: ``"gymnasium-robotics"`` or
    ``"panda-gym"``.

    Raises:
      ValueError: as :func:`reference_id`.
    """
    module = _split(name)[0]
    return _DISTRIBUTIONS.get(module, module)


def check(name: str, physics: str = "reference") -> dict[str, Any] | None:
    """Checks that ``name`` ports a published env and defines the preset
    ``physics``; returns the preset's values (None for ``"reference"``). Builds nothing.

    Raises:
      ValueError: naming the bad value and the allowed ones.
    """
    reference_id(name)
    presets = getattr(envs.spec(name).resolve(), "PHYSICS", {})
    if physics not in presets:
        allowed = ", ".join(map(repr, sorted(presets)))
        raise ValueError(f"physics must be one of {allowed} for env {name!r}, got {physics!r}")
    return None if physics == "reference" else dict(presets[physics])


def set_physics(env: Any, values: dict[str, Any]) -> None:
    """Applies physics ``values`` (a preset of ``envs``: timestep, n_substeps, iterations,
    ls_iterations, jacobian; None keeps the XML's) to an unwrapped gymnasium-robotics env."""
    from envs.assets import JACOBIANS

    env.model.opt.timestep = values["timestep"]
    env.n_substeps = values["n_substeps"]
    if values.get("iterations") is not None:
        env.model.opt.iterations = values["iterations"]
    if values.get("ls_iterations") is not None:
        env.model.opt.ls_iterations = values["ls_iterations"]
    env.model.opt.jacobian = JACOBIANS[values.get("jacobian", "auto")]


def require(name: str | None = None) -> Any:
    """Imports what :func:`make_reference` builds on for the env ``name`` (default:
    gymnasium-robotics') and returns ``gymnasium``.

    For a check before long work (a training run that ends with a gymnasium evaluation):
    gymnasium-robotics imports all its envs at its own import, its multi-agent MuJoCo ones
    included, so a machine without ``pettingzoo`` (one its wheels were shipped to without their
    dependencies) fails only there, after the training; panda-gym (with PyBullet) is an
    optional dependency of jaxher (the ``test`` extra).

    Raises:
      ModuleNotFoundError: naming the module that is missing.
      ValueError: as :func:`reference_id`, for a ``name`` without an original.
    """
    import gymnasium

    module = importlib.import_module(_DEFAULT_MODULE if name is None else _split(name)[0])
    gymnasium.register_envs(module)  # panda_gym registers at import; gymnasium_robotics here
    return gymnasium


@contextlib.contextmanager
def _panda_gym_textures() -> Iterator[None]:
    """panda-gym 3.0.7's wheel lacks ``colored_cube.png``, the PandaFlip cube's texture (a
    visual only): boxes whose texture file is missing are built untextured."""
    import panda_gym.assets
    from panda_gym.pybullet import PyBullet

    create_box = PyBullet.create_box

    def create(self, *args, texture=None, **kwargs):
        path = None if texture is None else os.path.join(panda_gym.assets.get_data_path(), texture)
        kept = texture if path is not None and os.path.exists(path) else None
        return create_box(self, *args, texture=kept, **kwargs)

    PyBullet.create_box = create
    try:
        yield
    finally:
        PyBullet.create_box = create_box


def make_reference(name: str, physics: str = "reference") -> Any:
    """The original env of ``name`` (``gymnasium.make``: time limit included); for
    gymnasium-robotics' envs with the port's physics preset ``physics`` applied to its model
    (``"reference"``: unchanged; the Panda ports define no other).

    Raises:
      ValueError: for an env without a reference, or a preset ``name`` does not define.
      ModuleNotFoundError: when the original's package does not import.
    """
    values = check(name, physics)
    gymnasium = require(name)
    module, ref_id = _split(name)
    textures = _panda_gym_textures() if module == "panda_gym" else contextlib.nullcontext()
    with textures:
        env = gymnasium.make(ref_id)
    if values is not None:
        set_physics(env.unwrapped, values)
    return env


def evaluate_policy(
    policy: PolicyFn, name: str, *, episodes: int, seed: int = 0, physics: str = "reference"
) -> dict[str, Any]:
    """Success rate of a deterministic ``policy`` in the original env of ``name``
    (gymnasium-robotics' or panda-gym's, :func:`source`).

    Episode ``i`` starts from ``reset(seed=seed + i)`` and runs to the time limit;
    its success is ``info["is_success"]`` after the last step, as the learner's test
    episodes count it. panda-gym ends an episode at its first success (``terminated``);
    here it runs on, as in the port.

    Args:
      policy: ``(observation, desired_goal) -> action`` for one env, float32 arrays.
      name: a registered env that ports a published env.
      episodes: number of episodes (>= 1).
      seed: reset seed of the first episode.
      physics: a physics preset of the port applied to the reference model.

    Returns:
      ``{"env", "reference", "physics", "episodes", "seed", "success_rate", "successes"}``.
    """
    check_int("episodes", episodes, 1)
    env = make_reference(name, physics)  # checks name and physics first
    successes = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        truncated, info = False, {}
        while not truncated:  # the time limit alone ends an episode
            action = policy(
                np.asarray(obs["observation"], np.float32),
                np.asarray(obs["desired_goal"], np.float32),
            )
            obs, _, _, truncated, info = env.step(np.asarray(action, np.float32))
        successes.append(float(info["is_success"]))
    env.close()
    return {
        "env": name,
        "reference": reference_id(name),
        "physics": physics,
        "episodes": episodes,
        "seed": seed,
        "success_rate": float(np.mean(successes)),
        "successes": successes,
    }


def lockstep(
    ref: Any,
    env: Any,
    step: Callable[[Any, Any], Any],
    steps: int,
    *,
    seed: int = 7,
    from_state: Callable[[Any, Any, Any], Any] | None = None,
) -> Iterator[tuple[Any, dict, float, dict]]:
    """Runs a reference env and its port side by side on the same random actions.

    Resets ``ref`` with ``seed``, starts the port from the reference's state (joints copied by
    name, :func:`envs.assets.map_state`, and its goal), then applies ``steps`` actions drawn
    uniformly from [-1, 1] by ``numpy.random.default_rng(seed)`` to both. This is the open-loop
    comparison of the parity tests (``test_trajectory_matches_reference`` in tests/test_fetch.py
    and tests/test_hand.py) and of ``benchmarks/presets.py``: a port that follows the reference
    here has the same dynamics from the same state, whatever its physics preset.

    Args:
      ref: gymnasium-robotics' env (e.g. ``make_reference(name)``); its ``unwrapped`` env is
        reset and stepped (no time limit).
      env: the port (``envs.make(name, ...)``).
      step: ``(state, action) -> state`` of the port, e.g. ``jax.jit(env.step)``.
      steps: number of actions (>= 1).
      seed: the reference's reset seed and the actions' seed.
      from_state: ``(qpos, qvel, goal) -> state`` of the port (default: jitted
        ``env.state_at``); pass one to count traces.

    Yields:
      ``(state, obs, reward, info)`` after each action: the port's state and the reference's
      observation dict, reward and info.

    Raises:
      ValueError: for ``steps`` < 1, at the call (before the reference is reset).
    """
    check_int("steps", steps, 1)
    return _lockstep(ref, env, step, steps, seed, from_state)  # raises here, not when iterated


def _lockstep(ref, env, step, steps, seed, from_state):
    import jax
    import jax.numpy as jnp

    from envs import assets

    if from_state is None:
        from_state = jax.jit(env.state_at)
    ref = ref.unwrapped  # the model, data and goal live there
    ref.reset(seed=seed)
    qpos, qvel = assets.map_state(ref.model, ref.data.qpos, ref.data.qvel, env.mj_model)
    state = from_state(qpos, qvel, jnp.asarray(ref.goal, jnp.float32))
    size = ref.action_space.shape[0]
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(steps, size)).astype(np.float32)
    for action in actions:
        obs, reward, _, _, info = ref.step(action)
        state = step(state, jnp.asarray(action))
        yield state, obs, float(reward), info
