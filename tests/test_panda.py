"""The Panda tasks (envs.panda) against panda-gym 3.0.7 on PyBullet: the arm's kinematics,
inertia and inverse kinematics; rewards and success on the same goal pairs; the reset
distributions; the observation of the same state; the end effector's trajectory under the
same actions (slow); bad options refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import stats

import envs
from envs.panda import base as panda
from envs.panda import ik

gym = pytest.importorskip("gymnasium")
pytest.importorskip("panda_gym")
pybullet = pytest.importorskip("pybullet")

TASKS = ("Reach", "Push", "Slide", "PickAndPlace", "Stack")
ARM = [0, 1, 2, 3, 4, 5, 6]  # PyBullet's joint indices of the arm
FINGERS = [9, 10]


@pytest.fixture(scope="module")
def reference():
    """panda-gym's envs by task name (one PyBullet client each, built once)."""
    made = {name: gym.make(f"Panda{name}-v3").unwrapped for name in TASKS}
    yield made
    for env in made.values():
        env.close()


@pytest.fixture(scope="module")
def ours():
    return {name: envs.make(f"Panda{name}") for name in TASKS}


def _pb_set_arm(ref, q):
    client, body = ref.sim.physics_client, ref.sim._bodies_idx["panda"]
    for j, v in zip(ARM + FINGERS, q, strict=True):
        client.resetJointState(body, j, v)


def test_every_panda_name_is_registered():
    for name in TASKS:
        assert f"Panda{name}" in envs.registered() and f"Panda{name}Dense" in envs.registered()


def test_inertia_is_pybullets(reference, ours):
    ref, m = reference["Reach"], ours["Reach"].mj_model
    client, body = ref.sim.physics_client, ref.sim._bodies_idx["panda"]
    for link in range(client.getNumJoints(body)):
        info = client.getDynamicsInfo(body, link)
        name = client.getJointInfo(body, link)[12].decode()
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        assert m.body_mass[b] == pytest.approx(info[0], abs=1e-9), name
        if info[0] > 0:
            np.testing.assert_allclose(m.body_inertia[b], info[2], rtol=1e-3, err_msg=name)
            np.testing.assert_allclose(m.body_ipos[b], info[3], atol=1e-9, err_msg=name)


def test_forward_kinematics_and_ik_are_pybullets(reference, ours):
    ref, env = reference["Reach"], ours["Reach"]
    rng = np.random.default_rng(0)
    ik_fn = jax.jit(lambda q, t: ik.dls_ik(env.chain, q, t, jnp.asarray(panda.EE_DOWN)))
    for _ in range(10):
        q = np.asarray(panda.NEUTRAL) + np.r_[rng.normal(0, 0.2, 7), 0, 0]
        q[7:] = rng.uniform(0, 0.04, 2)
        _pb_set_arm(ref, q)
        pos = np.asarray(ref.robot.get_ee_position())
        ours_pos, _ = ik.forward(env.chain, jnp.asarray(q[:7], jnp.float32))
        np.testing.assert_allclose(ours_pos, pos, atol=2e-6)
        target = pos + rng.uniform(-0.05, 0.05, 3)
        expected = ref.robot.inverse_kinematics(11, target, np.array([1.0, 0.0, 0.0, 0.0]))
        got = ik_fn(jnp.asarray(q[:7], jnp.float32), jnp.asarray(target, jnp.float32))
        np.testing.assert_allclose(got, expected[:7], atol=2e-4)


def test_ik_iteration_matches_numpy_dls():
    """One DLS step against the formula in NumPy, on the Jacobian from C MuJoCo."""
    env = envs.make("PandaReach")
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    q = np.asarray(panda.NEUTRAL) + 0.1
    d.qpos[:9] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, panda.EE_BODY)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacBody(m, d, jp, jr, body)
    p, _r, jl, ja = ik.jacobians(env.chain, jnp.asarray(q[:7], jnp.float32))
    np.testing.assert_allclose(p, d.xpos[body], atol=2e-6)
    np.testing.assert_allclose(jl, jp[:, :7], atol=2e-5)
    np.testing.assert_allclose(ja, jr[:, :7], atol=2e-5)
    target = d.xpos[body] + np.array([0.02, -0.01, 0.03])
    turn = ik.axis_angle_error(jnp.asarray(panda.EE_DOWN), jnp.asarray(d.xquat[body]))
    e = np.r_[target - d.xpos[body], np.asarray(turn)]
    jac = np.r_[jp[:, :7], jr[:, :7]]
    step = np.linalg.solve(jac.T @ jac + 0.5 * np.eye(7), jac.T @ e)
    got = ik.dls_ik(env.chain, jnp.asarray(q[:7], jnp.float32), target, panda.EE_DOWN, iterations=1)
    np.testing.assert_allclose(np.asarray(got) - q[:7], step, atol=2e-5)


@pytest.mark.parametrize("name", TASKS)
@pytest.mark.parametrize("dense", [False, True])
def test_reward_and_success_are_panda_gyms(reference, name, dense):
    ref = reference[name]
    env = envs.make(f"Panda{name}" + ("Dense" if dense else ""))
    rng = np.random.default_rng(1)
    n, k = 256, env.goal_size
    desired = rng.uniform(-0.2, 0.2, (n, k))
    direction = rng.normal(size=(n, k))
    radius = rng.uniform(0, 2 * env.threshold, (n, 1))  # half inside the threshold
    achieved = desired + radius * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    ref.task.reward_type = "dense" if dense else "sparse"
    try:
        expected = ref.task.compute_reward(achieved, desired, {})
    finally:
        ref.task.reward_type = "sparse"
    got = env.compute_reward(jnp.asarray(achieved, jnp.float32), jnp.asarray(desired, jnp.float32))
    np.testing.assert_allclose(got, expected, atol=1e-6)
    success = ref.task.is_success(achieved, desired)
    np.testing.assert_array_equal(
        env.compute_success(jnp.asarray(achieved), jnp.asarray(desired)), success.astype(float)
    )
    assert 0.2 < success.mean() < 0.9  # both outcomes exercised


def _reference_resets(ref, name, n):
    out = []
    for seed in range(n):
        obs, _ = ref.reset(seed=seed)
        parts = [obs["desired_goal"]]
        if name != "Reach":
            parts.insert(0, obs["achieved_goal"])
        out.append(np.concatenate(parts))
    return np.array(out)


@pytest.mark.parametrize("name", TASKS)
def test_reset_distributions_are_panda_gyms(reference, ours, name):
    env, n = ours[name], 300
    ref = _reference_resets(reference[name], name, n)
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    tasks_ = jax.vmap(env._sample_task)(keys)
    starts = [env._start(t) for t in np.asarray(tasks_)]
    got = np.array([np.concatenate([*[np.asarray(o) for o in objs], np.asarray(goal)])
                    for objs, goal in starts])  # fmt: skip
    assert got.shape == ref.shape
    for i in range(ref.shape[1]):
        if np.ptp(ref[:, i]) < 1e-9:  # a constant coordinate (heights on the table)
            np.testing.assert_allclose(got[:, i], ref[0, i], atol=1e-6)
        else:
            assert stats.ks_2samp(got[:, i], ref[:, i]).pvalue > 1e-3, (name, i)


@pytest.mark.parametrize("name", TASKS)
def test_same_state_same_observation(reference, ours, name):
    ref, env = reference[name], ours[name]
    obs, _ = ref.reset(seed=3)
    sim = ref.sim
    objects = [o.name for o in env.scene.objects]
    task = []
    for o in objects:
        task += list(sim.get_base_position(o)[:2])
    goal = obs["desired_goal"]
    task += {"Reach": list(goal), "Push": list(goal[:2]), "Slide": list(goal[:2]),
             "PickAndPlace": list(goal), "Stack": list(goal[:2])}[name]  # fmt: skip
    state = env.reset(jax.random.PRNGKey(0), jnp.asarray(task, jnp.float32))
    for key in ("observation", "achieved_goal", "desired_goal"):
        np.testing.assert_allclose(state.obs[key], obs[key], atol=2e-6, err_msg=key)


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match=r"control must be one of ee, joints, got 'torque'"):
        envs.make("PandaPush", control="torque")
    with pytest.raises(ValueError, match="episode_length must be a positive int"):
        envs.make("PandaReach", episode_length=0)
    assert envs.make("PandaPickAndPlace", control="joints").action_size == 8
    assert envs.make("PandaPush").action_size == 3
    assert envs.make("PandaStack").episode_length == 100


@pytest.mark.slow
def test_end_effector_follows_pybullets_under_the_same_actions(reference):
    """50 random actions in PandaReach from the same start, C MuJoCo stepping the port's
    model with the port's joint targets: the end effector stays within 10 cm of PyBullet's
    (different engines and motor models: this bounds the difference, it is not zero)."""
    ref, env = reference["Reach"], envs.make("PandaReach")
    _obs, _ = ref.reset(seed=0)
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    d.qpos[:] = env._home
    mujoco.mj_forward(m, d)
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, panda.EE_BODY)
    targets = jax.jit(lambda q, v, a: env.targets(_Data(q, v), a))
    rng = np.random.default_rng(0)
    errors, moved = [], []
    for _ in range(50):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        before = d.xpos[body].copy()
        ref.step(a)
        q, v = jnp.asarray(d.qpos, jnp.float32), jnp.asarray(d.qvel, jnp.float32)
        d.ctrl[:] = np.asarray(targets(q, v, jnp.asarray(a)))
        mujoco.mj_step(m, d, nstep=env.config.n_substeps)
        errors.append(np.linalg.norm(d.xpos[body] - ref.robot.get_ee_position()))
        moved.append(np.linalg.norm(d.xpos[body] - before))
    assert max(errors) < 0.1, max(errors)
    assert np.mean(moved) > 0.02  # the arm did move (about 0.05 m commanded a step)


class _Data:
    def __init__(self, qpos, qvel):
        self.qpos, self.qvel = qpos, qvel


@pytest.mark.slow
def test_mjx_step_does_not_retrace_and_matches_c_mujoco():
    env = envs.make("PandaPush")
    state = env.reset(jax.random.PRNGKey(0))
    traces = []

    def step(s, a):
        traces.append(1)
        return env.step(s, a)

    step = jax.jit(step)
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    d.qpos[:] = np.asarray(state.pipeline_state.qpos)
    mujoco.mj_forward(m, d)
    for a in ([1.0, 0.0, -1.0], [0.0, -1.0, 0.5], [-1.0, 1.0, 1.0]):
        ctrl = np.asarray(env.targets(state.pipeline_state, jnp.asarray(a)))
        state = step(state, jnp.asarray(a, jnp.float32))
        d.ctrl[:] = ctrl
        mujoco.mj_step(m, d, nstep=env.config.n_substeps)
        np.testing.assert_allclose(state.pipeline_state.qpos[:9], d.qpos[:9], atol=2e-3)
    assert len(traces) == 1
    assert state.obs["observation"].shape == (env.observation_size,)
