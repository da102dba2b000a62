"""envs.reference: gymnasium-robotics' own envs (C MuJoCo) and policies evaluated in them."""

from __future__ import annotations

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

PORTED = tuple(n for n in envs.registered() if envs.spec(n).reference)


def test_every_port_names_a_registered_gymnasium_env():
    assert {"FetchPush", "HandManipulateBlockRotateXYZ", "HandReachDense"} <= set(PORTED)
    for name in PORTED:
        ref = reference.reference_id(name)
        assert ref in gym.registry, (name, ref)
        assert ref.startswith(name.replace("Dense", "")), (name, ref)
        assert ("Dense" in ref) == name.endswith("Dense")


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
