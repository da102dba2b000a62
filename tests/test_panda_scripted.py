"""The Panda scripted controllers (envs.panda.scripted): they run on the port (fast), and
reach the same success in panda-gym 3.0.7 (PyBullet) and in the port within binomial noise
(slow; envs.fetch.parity's chi-square two-proportion test)."""

from __future__ import annotations

import numpy as np
import pytest

from envs.fetch import parity
from envs.panda import scripted

pytest.importorskip("gymnasium")
pytest.importorskip("panda_gym")


def test_policy_names_its_controllers():
    assert scripted.policy("PandaPushDense") is scripted.push
    with pytest.raises(ValueError, match="no scripted controller for 'PandaStack'; have Panda"):
        scripted.policy("PandaStack")


def test_controllers_run_on_the_port():
    """Two PandaReach episodes (one compile); the other controllers on one observation."""
    got = scripted.port_successes("PandaReach", [0, 1])
    assert got.shape == (2,) and set(got.tolist()) <= {0, 1}
    rng = np.random.default_rng(0)
    for name, size, goal, action in (("PandaPush", 18, 3, 3), ("PandaPickAndPlace", 19, 3, 4)):
        obs = {
            "observation": rng.uniform(-0.1, 0.1, size),
            "desired_goal": rng.uniform(-0.1, 0.1, goal),
        }
        a = scripted.policy(name)(obs)
        assert a.shape == (action,) and np.all(np.abs(a) <= 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", scripted.TASKS)
def test_scripted_success_matches_reference(name):
    """Same closed-loop success rate as panda-gym over 100 episodes each."""
    seeds = parity.scripted_seeds()
    ref = scripted.reference_successes(name, seeds)
    ours = scripted.port_successes(name, seeds)
    p_value = parity.success_p_value(ref, ours)
    print(
        f"{name}: scripted success reference {np.mean(ref):.2f}, port {np.mean(ours):.2f} "
        f"({len(seeds)} eps, p {p_value:.3g})"
    )
    assert np.mean(ref) > (0.95 if name == "PandaReach" else 0.5)  # solves the reference
    assert p_value > parity.SCRIPTED_ALPHA
