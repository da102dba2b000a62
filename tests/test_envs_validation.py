"""Env config validation: a bad option value is a clear ValueError before any model is built.

Pure validation: every test here runs with the model loaders patched to raise, so none of
them parses an XML, compiles a MuJoCo model or puts one on MJX.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from mujoco import mjx

import envs
from envs import assets
from envs.base import GoalEnv


class _Built(Exception):
    """Raised by the patched loaders: something started building an env or its model."""


@pytest.fixture
def no_build(monkeypatch):
    """Makes env construction, XML loading and ``mjx.put_model`` raise :class:`_Built`."""

    def built(*args, **kwargs):
        raise _Built("an env or model was built")

    monkeypatch.setattr(GoalEnv, "__init__", built)
    monkeypatch.setattr(assets, "load_spec", built)
    monkeypatch.setattr(mjx, "put_model", built)


def _exact(message: str) -> str:
    return f"^{re.escape(message)}$"


# Values no "finite number > 0" option may take: a string, inf, nan, bools, 0, negatives,
# None, a list, an int too large for a float.
NOT_POSITIVE = ["abc", "0.05", math.inf, -math.inf, math.nan, True, False, 0, 0.0, -0.5, [1.0]]
HUGE = 10**400

FETCH = "FetchPush"
HAND = "HandManipulateBlock"


@pytest.mark.parametrize("value", [*NOT_POSITIVE, None, HUGE], ids=repr)
@pytest.mark.parametrize("option", ["distance_threshold", "timestep"])
def test_fetch_positive_options_reject_non_numbers(no_build, option, value):
    message = f"{FETCH}: {option} must be a finite number > 0, got {value!r}"
    with pytest.raises(ValueError, match=_exact(message)):
        envs.make(FETCH, **{option: value})


@pytest.mark.parametrize("value", [*NOT_POSITIVE, HUGE], ids=repr)
@pytest.mark.parametrize(
    "option,allowed",
    [
        ("distance_threshold", "None or a finite number > 0"),
        ("rotation_threshold", "a finite number > 0"),
        ("timestep", "a finite number > 0"),
    ],
)
def test_hand_positive_options_reject_non_numbers(no_build, option, allowed, value):
    message = f"{HAND}: {option} must be {allowed}, got {value!r}"
    with pytest.raises(ValueError, match=_exact(message)):
        envs.make(HAND, **{option: value})


@pytest.mark.parametrize("value", [*NOT_POSITIVE, None, HUGE], ids=repr)
@pytest.mark.parametrize("option", ["distance_threshold", "max_step", "box"])
def test_point_positive_options_reject_non_numbers(no_build, option, value):
    message = f"PointReach.{option} must be a number > 0, got {value!r} (finite, not a bool)"
    with pytest.raises(ValueError, match=_exact(message)):
        envs.make("PointReach", **{option: value})


@pytest.mark.parametrize(
    "name,options,message",
    [
        (FETCH, {"n_substeps": True}, "n_substeps must be an int >= 1, got True"),
        (FETCH, {"n_substeps": "20"}, "n_substeps must be an int >= 1, got '20'"),
        (FETCH, {"iterations": True}, "iterations must be None or an int >= 1, got True"),
        (FETCH, {"object_candidates": True}, "object_candidates must be an int >= 1, got True"),
        ("FetchSlide", {"puck_sides": 16.0}, "puck_sides must be an int >= 6, got 16.0"),
        (FETCH, {"impl": "warp", "naconmax": True}, "naconmax must be an int >= 1, got True"),
        (FETCH, {"dense": 1}, "dense must be a bool, got 1"),
        (HAND, {"ls_iterations": True}, "ls_iterations must be None or an int >= 1, got True"),
        (HAND, {"reset_attempts": True}, "reset_attempts must be an int >= 1, got True"),
        ("HandManipulateEgg", {"egg_rings": 7.0}, "egg_rings must be an int >= 3, got 7.0"),
        (HAND, {"impl": "warp", "naconmax": 64, "njmax": True}, "njmax must be an int >= 1"),
        (HAND, {"dense": 0.0}, "dense must be a bool, got 0.0"),
        (FETCH, {"jacobian": ["dense"]}, "jacobian must be one of ['auto', 'dense', 'sparse']"),
        ("PointReach", {"episode_length": True}, "episode_length must be a positive int, got True"),
        ("PointReach", {"dense": 1}, "PointReach.dense must be a bool, got 1"),
    ],
)
def test_int_and_bool_options_reject_bools_and_numbers(no_build, name, options, message):
    prefix = "" if name.startswith("Point") else f"{name}: "
    with pytest.raises(ValueError, match=f"^{re.escape(prefix)}.*{re.escape(message)}"):
        envs.make(name, **options)


@pytest.mark.parametrize("name", [FETCH, HAND, "PointReach"])
def test_unhashable_physics_preset_is_a_value_error(no_build, name):
    with pytest.raises(ValueError, match=r"physics must be one of .*, got \['fast'\]"):
        envs.make(name, physics=["fast"])


@pytest.mark.parametrize(
    "name,options",
    [
        (FETCH, {"distance_threshold": np.float32(0.05), "timestep": 1}),
        (FETCH, {"distance_threshold": 1, "n_substeps": 5, "iterations": None}),
        (HAND, {"distance_threshold": None, "rotation_threshold": np.float64(0.2)}),
        (HAND, {"distance_threshold": 0.02, "timestep": 0.004, "physics": "fast"}),
        ("PointReach", {"distance_threshold": 1, "max_step": np.float32(0.2)}),
    ],
)
def test_good_values_pass_validation_and_reach_the_build(no_build, name, options):
    """The guard is live: valid options get past validation to the (patched) build."""
    config = envs.make_config(name, **options)
    for key, value in options.items():
        if key != "physics":
            assert getattr(config, key) == value
    with pytest.raises(_Built):
        envs.make(name, **options)


@pytest.mark.parametrize(
    "option,value,shown",
    [
        ("distance_threshold", "abc", "'abc'"),
        ("distance_threshold", "Infinity", "inf"),
        ("timestep", "NaN", "nan"),
        ("timestep", "x", "'x'"),
        ("distance_threshold", "true", "True"),
    ],
)
def test_cli_env_option_is_rejected_before_the_model_is_built(
    no_build, tmp_path, option, value, shown
):
    from jaxher import cli

    run_dir = tmp_path / "r"
    argv = ["train", "--env", FETCH, "--env-option", f"{option}={value}"]
    with pytest.raises(SystemExit) as err:
        cli.main([*argv, "--run-dir", str(run_dir), "--no-progress"])
    expected = f"jaxher: {FETCH}: {option} must be a finite number > 0, got {shown}"
    assert str(err.value) == expected
    assert not run_dir.exists()
