"""envs.mjx_base.MjxGoalEnv on a port of its own: a point mass on two slide joints.

The Fetch and Hand ports are tested against gymnasium-robotics in test_fetch.py / test_hand.py;
this checks the base alone (model set-up, substeps, fresh and post-step states) against C
MuJoCo on a model small enough to compile in seconds on a CPU, and is the smallest example of
porting a task onto the base.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import assets
from envs import impl as mjx_impl
from envs.base import goal_obs
from envs.mjx_base import MjxGoalEnv
from jaxher.testing import TraceCounter

_XML = """
<mujoco>
  <option timestep="0.01"/>
  <worldbody>
    <body name="point">
      <joint name="x" type="slide" axis="1 0 0" damping="1"/>
      <joint name="y" type="slide" axis="0 1 0" damping="1"/>
      <geom type="sphere" size="0.05" mass="1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="x" gear="1"/>
    <motor joint="y" gear="1"/>
  </actuator>
</mujoco>
"""


@dataclasses.dataclass(frozen=True)
class PointConfig:
    n_substeps: int = 5
    timestep: float = 0.01
    iterations: int | None = None
    ls_iterations: int | None = None
    jacobian: str = "auto"
    threshold: float = 0.05
    impl: str = "jax"
    naconmax: int | None = None
    njmax: int | None = None

    def __post_init__(self):
        assets.check_physics_options(self)
        mjx_impl.check_options(self)


class PointMass(MjxGoalEnv):
    """Force-controlled point mass; the goal is a position in the plane."""

    Config = PointConfig
    WARP_NJMAX = 8
    WARP_CONTACTS_PER_WORLD = 1

    def _build_model(self, config):
        spec = mujoco.MjSpec.from_string(_XML)
        assets.set_physics(spec, config)
        return spec.compile()

    @property
    def observation_size(self):
        return 4

    @property
    def goal_size(self):
        return 2

    @property
    def action_size(self):
        return 2

    @property
    def episode_length(self):
        return 20

    def _obs(self, d, goal):
        return goal_obs(jnp.concatenate([d.qpos, d.qvel]), d.qpos, goal)

    def compute_success(self, achieved_goal, desired_goal):
        d = jnp.linalg.norm(achieved_goal - desired_goal, axis=-1)
        return (d < self.config.threshold).astype(jnp.float32)

    def compute_reward(self, achieved_goal, desired_goal):
        return self.compute_success(achieved_goal, desired_goal) - 1.0

    def reset(self, rng):
        k_q, k_g = jax.random.split(rng)
        qpos = jax.random.uniform(k_q, (2,), minval=-0.2, maxval=0.2)
        goal = jax.random.uniform(k_g, (2,), minval=-0.2, maxval=0.2)
        return self.state_at(qpos, jnp.zeros(2), goal)

    def step(self, state, action):
        ctrl = jnp.clip(self._check_action(action), -1.0, 1.0)
        d = state.pipeline_state.replace(ctrl=ctrl)
        return self._transition(state, self._substeps(d))


def test_a_port_without_a_model_cannot_be_made():
    class NoModel(PointMass):
        _build_model = MjxGoalEnv._build_model  # abstract again

    with pytest.raises(TypeError, match="_build_model"):
        NoModel(PointConfig())


def test_the_base_steps_as_c_mujoco_does_under_jit():
    env = PointMass(PointConfig())
    assert env.dt == pytest.approx(0.05) and env.backend == "mjx"
    assert env.mjx_model.opt.timestep == pytest.approx(0.01)
    reset, step = TraceCounter(env.reset), TraceCounter(env.step)
    reset_j, step_j = jax.jit(reset), jax.jit(step)
    state = reset_j(jax.random.key(3))
    assert int(state.info["steps"]) == 0 and float(state.reward) == 0.0
    assert set(state.info) == {"is_success", "steps"}  # no Warp overflow flag on MJX's JAX code

    data = mujoco.MjData(env.mj_model)  # C MuJoCo from the same state, same controls
    data.qpos[:], data.qvel[:] = np.asarray(state.pipeline_state.qpos), 0.0
    goal = np.asarray(state.obs["desired_goal"])
    actions = np.random.default_rng(0).uniform(-1, 1, size=(4, 2)).astype(np.float32)
    for t, action in enumerate(actions):
        state = step_j(state, jnp.asarray(action))
        data.ctrl[:] = action
        for _ in range(env.config.n_substeps):
            mujoco.mj_step(env.mj_model, data)
        np.testing.assert_allclose(state.obs["observation"][:2], data.qpos, atol=1e-5)
        np.testing.assert_allclose(state.obs["observation"][2:], data.qvel, atol=1e-4)
        np.testing.assert_allclose(state.pipeline_state.time, data.time, rtol=1e-6)
        np.testing.assert_array_equal(state.obs["desired_goal"], goal)  # carried over
        assert int(state.info["steps"]) == t + 1
        want = env.compute_reward(state.obs["achieved_goal"], goal)
        assert float(state.reward) == float(want)
        assert float(state.info["is_success"]) == float(want) + 1.0
    assert data.time == pytest.approx(4 * env.dt)
    step_j(state, jnp.zeros(2))
    assert (reset.count, step.count) == (1, 1)
    with pytest.raises(ValueError, match=r"action must have shape \(2,\), got \(3,\)"):
        step_j(state, jnp.zeros(3))


def test_a_fresh_state_starts_on_its_goal_when_placed_there():
    env = PointMass(PointConfig(n_substeps=1))
    goal = jnp.array([0.1, -0.1])
    state = jax.jit(env.state_at)(goal, jnp.zeros(2), goal)
    assert float(state.info["is_success"]) == 1.0
    assert state.obs["desired_goal"].dtype == jnp.float32
