"""envs.reference: the original envs (gymnasium-robotics' on C MuJoCo, panda-gym's on PyBullet)
and policies evaluated in them."""

from __future__ import annotations

import importlib.util

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
import pytest

import envs
from envs import reference
from envs.fetch import base as fetch_base
from envs.hand import base as hand_base

gym.register_envs(gymnasium_robotics)
needs_panda_gym = pytest.mark.skipif(
    importlib.util.find_spec("panda_gym") is None, reason="panda-gym is not installed"
)

PORTED = tuple(n for n in envs.registered() if envs.spec(n).reference)


@needs_panda_gym
def test_every_port_names_a_registered_gymnasium_env():
    import panda_gym  # noqa: F401  registers the Panda envs

    assert {"FetchPush", "HandManipulateBlockRotateXYZ", "HandReachDense", "PandaFlip"} <= set(
        PORTED
    )
    for name in PORTED:
        ref = reference.reference_id(name)
        assert ref in gym.registry, (name, ref)
        assert ref.startswith(name.replace("Dense", "")), (name, ref)
        assert ("Dense" in ref) == name.endswith("Dense")
        want = "panda-gym" if name.startswith("Panda") else "gymnasium-robotics"
        assert reference.source(name) == want, name


def test_envs_of_our_own_and_bad_presets_are_rejected():
    with pytest.raises(ValueError, match=r"'PointReach' ports no .*ported envs: Fetch"):
        reference.reference_id("PointReach")
    with pytest.raises(ValueError, match="unknown env 'Nope'"):
        reference.reference_id("Nope")
    with pytest.raises(ValueError, match=r"one of 'fast', 'reference' .*got 'warp'"):
        reference.check("FetchPush", "warp")
    with pytest.raises(ValueError, match="episodes must be an int >= 1, got 0"):
        reference.evaluate_policy(lambda o, g: np.zeros(4), "FetchReach", episodes=0)
    assert reference.check("FetchPush") is None


@pytest.mark.parametrize("steps", [0, -1, 2.0, True])
def test_lockstep_rejects_bad_steps_at_the_call(steps):
    class Untouched:  # any use of the reference or the port would raise AttributeError
        __slots__ = ()

    with pytest.raises(ValueError, match=f"steps must be an int >= 1, got {steps!r}"):
        reference.lockstep(Untouched(), Untouched(), None, steps)


@pytest.mark.parametrize(
    "name,presets",
    [
        ("FetchReach", fetch_base.REACH_PHYSICS),
        ("FetchPush", fetch_base.PHYSICS),
        ("HandManipulateBlockRotateXYZ", hand_base.PHYSICS),
    ],
)
def test_a_preset_is_applied_to_the_reference_model(name, presets):
    own = reference.make_reference(name).unwrapped
    jacobian = {"dense": mujoco.mjtJacobian.mjJAC_DENSE, "auto": mujoco.mjtJacobian.mjJAC_AUTO}
    for preset, values in presets.items():
        env = reference.make_reference(name, preset).unwrapped
        assert env.model.opt.timestep == values["timestep"]
        assert env.n_substeps == values["n_substeps"]
        assert env.dt == pytest.approx(own.dt)  # the control period is kept
        for field in ("iterations", "ls_iterations"):  # None keeps the XML's
            want = getattr(own.model.opt, field) if values[field] is None else values[field]
            assert getattr(env.model.opt, field) == want
        assert env.model.opt.jacobian == jacobian[values["jacobian"]]


def _reach_controller(gain: float):
    """P-controller of the gripper towards the goal (observation[:3] is the grip position)."""
    return lambda obs, goal: np.r_[np.clip(gain * (goal - obs[:3]), -1, 1), 0.0]


@pytest.mark.parametrize("physics", ["reference", "fast"])
def test_evaluate_policy_scores_a_scripted_reach_controller(physics):
    solved = reference.evaluate_policy(_reach_controller(10.0), "FetchReach", episodes=10,
                                       physics=physics)  # fmt: skip
    still = reference.evaluate_policy(_reach_controller(0.0), "FetchReach", episodes=10,
                                      physics=physics)  # fmt: skip
    assert solved["success_rate"] == 1.0 and len(solved["successes"]) == 10
    assert still["success_rate"] < 0.5  # the goal is rarely within 5 cm of the start
    assert solved["reference"] == "FetchReach-v4" and solved["physics"] == physics
    again = reference.evaluate_policy(_reach_controller(10.0), "FetchReach", episodes=10,
                                      physics=physics)  # fmt: skip
    assert again == solved  # seeded resets, deterministic policy


def _panda_reach(obs, goal):
    """P-controller of the end effector (observation[:3]) towards the goal, panda-gym's 3-D
    end-effector action (a step of 1 moves the target 5 cm)."""
    return np.clip(10.0 * (goal - obs[:3]), -1, 1)


@needs_panda_gym
def test_evaluate_policy_scores_in_panda_gym():
    solved = reference.evaluate_policy(_panda_reach, "PandaReach", episodes=5)
    still = reference.evaluate_policy(lambda o, g: np.zeros(3), "PandaReach", episodes=5)
    assert solved["success_rate"] == 1.0 and solved["reference"] == "PandaReach-v3"
    assert still["success_rate"] < 0.5  # goals lie up to 15 cm from the start
    assert reference.evaluate_policy(_panda_reach, "PandaReach", episodes=5) == solved


@needs_panda_gym
def test_panda_flip_builds_without_its_missing_texture():
    from panda_gym.pybullet import PyBullet

    create_box = PyBullet.create_box
    env = reference.make_reference("PandaFlip")
    try:
        obs, _ = env.reset(seed=0)
        assert obs["desired_goal"].shape == (4,)  # the goal orientation, a quaternion
    finally:
        env.close()
    assert PyBullet.create_box is create_box  # panda-gym left as it was


@needs_panda_gym
def test_panda_gym_episodes_run_to_the_time_limit():
    """panda-gym ends an episode at its first success; scored as the port counts it, a policy
    that reaches the goal and then leaves it fails."""
    steps = []

    def reach_then_leave(obs, goal):
        steps.append(None)
        t = (len(steps) - 1) % 50  # PandaReach-v3's time limit
        return _panda_reach(obs, goal) if t < 30 else np.array([0.0, 0.0, 1.0])

    left = reference.evaluate_policy(reach_then_leave, "PandaReach", episodes=3)
    assert len(steps) == 150  # every episode ran its 50 steps
    assert left["success_rate"] == 0.0
