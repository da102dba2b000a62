"""The Panda tasks (envs.panda) against panda-gym 3.0.7 on PyBullet: the arm's kinematics,
inertia and inverse kinematics; the motors' torques in the same states; rewards and success
on the same goal pairs; the reset distributions; the observation of the same state; the end
effector's trajectory under the same actions (slow); bad options refused. The motor solve
against a bounded least-squares solve, and MJX's step against C MuJoCo's (slow)."""

from __future__ import annotations

import pathlib
import re
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import linalg, optimize, stats

import envs
from envs import reference as reference_envs
from envs.panda import base as panda
from envs.panda import ik

gym = pytest.importorskip("gymnasium")
pytest.importorskip("panda_gym")
pybullet = pytest.importorskip("pybullet")

TASKS = ("Reach", "Push", "Slide", "PickAndPlace", "Stack", "Flip")
ARM = [0, 1, 2, 3, 4, 5, 6]  # PyBullet's joint indices of the arm
FINGERS = [9, 10]


def _make_reference(name):
    return reference_envs.make_reference(f"Panda{name}").unwrapped


@pytest.fixture(scope="module")
def reference():
    """panda-gym's envs by task name (one PyBullet client each, built once)."""
    made = {name: _make_reference(name) for name in TASKS}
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


def test_shipped_description_is_pybullets():
    """The shipped URDF, licence and collision meshes equal pybullet 3.2.7's bytes, and the
    URDF imported with its visuals (from pybullet_data) gives the model ours gives without
    them (the geoms' colours aside, which build_model sets)."""
    import pybullet_data

    upstream = pathlib.Path(pybullet_data.getDataPath()) / "franka_panda"
    shipped = panda.panda_dir()
    files = sorted(p.relative_to(shipped) for p in shipped.rglob("*") if p.is_file())
    assert {"panda.urdf", "LICENSE.txt"} <= {str(f) for f in files}
    meshes = {f.name for f in files if f.parent.name == "collision"}
    assert meshes == {p.name for p in (upstream / "meshes" / "collision").glob("*.obj")}
    for f in files:
        assert (shipped / f).read_bytes() == (upstream / f).read_bytes(), f

    text = (upstream / "panda.urdf").read_text().replace("package://", "")
    compiler = (
        f'<mujoco><compiler meshdir="{upstream}" discardvisual="true" fusestatic="false"/></mujoco>'
    )
    text = re.sub(r"<robot[^>]*>", '<robot name="panda">' + compiler, text, count=1)
    a, b = mujoco.MjSpec.from_string(text).compile(), panda._urdf_spec().compile()
    assert (a.nbody, a.njnt, a.ngeom, a.nmesh) == (b.nbody, b.njnt, b.ngeom, b.nmesh)
    for name in dir(a):
        x = getattr(a, name)
        if isinstance(x, np.ndarray) and name != "geom_rgba":
            np.testing.assert_array_equal(x, getattr(b, name), err_msg=name)


def test_inertia_is_pybullets(reference, ours):
    ref, m = reference["Reach"], ours["Reach"].mj_model
    client, body = ref.sim.physics_client, ref.sim._bodies_idx["panda"]
    for link in range(client.getNumJoints(body)):
        info = client.getDynamicsInfo(body, link)
        name = client.getJointInfo(body, link)[12].decode()
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        assert m.body_mass[b] == pytest.approx(info[0], abs=1e-9), name
        np.testing.assert_allclose(m.body_inertia[b], info[2], rtol=1e-3, err_msg=name)
        if info[0] > 0:
            np.testing.assert_allclose(m.body_ipos[b], info[3], atol=1e-9, err_msg=name)


def test_arm_inertia_is_c_mujocos_mass_matrix(ours):
    env = ours["Push"]
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    rng = np.random.default_rng(2)
    full = np.zeros((m.nv, m.nv))
    for _ in range(5):
        d.qpos[:9] = (
            np.asarray(panda.NEUTRAL) + np.r_[rng.normal(0, 0.5, 7), rng.uniform(0, 0.04, 2)]
        )
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)
        dofs = env.motors.dofs
        got = panda.arm_inertia(env.motors, _CData.of(d))
        np.testing.assert_allclose(got, full[np.ix_(dofs, dofs)], atol=1e-5)


def _box_lstsq(a, b, bound):
    """The minimiser of x^T a x / 2 - b^T x over |x_i| <= bound_i, by scipy: with a = L L^T
    it is the bounded least-squares solution of L^T x = L^-1 b."""
    chol = np.linalg.cholesky(a)
    rhs = linalg.solve_triangular(chol, b, lower=True)
    return optimize.lsq_linear(chol.T, rhs, bounds=(-bound, bound), tol=1e-12).x


def test_box_pgs_matches_a_bounded_least_squares_solve():
    rng = np.random.default_rng(3)
    solve = jax.jit(lambda a, b, bound: panda.box_pgs(a, b, bound, sweeps=300))
    saturated = free = 0
    for _ in range(20):
        q, _ = np.linalg.qr(rng.normal(size=(9, 9)))
        a = q @ np.diag(rng.uniform(0.2, 5.0, 9)) @ q.T
        b = rng.normal(0, 1, 9)
        bound = rng.uniform(0.05, 0.5, 9)
        expected = _box_lstsq(a, b, bound)
        got = np.asarray(solve(*(jnp.asarray(x, jnp.float32) for x in (a, b, bound))))
        np.testing.assert_allclose(got, expected, atol=1e-4)
        at_bound = np.isclose(np.abs(expected), bound, atol=1e-6)
        saturated, free = saturated + at_bound.sum(), free + (~at_bound).sum()
    assert saturated > 20 and free > 20  # both kinds of rows exercised


def test_motors_move_the_joints_as_pybullets_from_the_same_states(reference, ours):
    """From PyBullet's states over two env steps of Reach (the arm in free motion, several
    motors at their force limits): one physics step of the port, its motor torques then
    ``mj_step``, gives the joint velocities of PyBullet's step. (Not the torques themselves:
    where joints 1 and 3 are nearly aligned, torques 10 N m apart move them alike, and
    Bullet's Gauss-Seidel leaves a different split there.)"""
    ref, env = reference["Reach"], ours["Reach"]
    ref.reset(seed=0)
    client, body = ref.sim.physics_client, ref.sim._bodies_idx["panda"]
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    torques = jax.jit(lambda data, t: panda.motor_torques(env.motors, data, t, 0.002))
    joints, force = ARM + FINGERS, list(panda.JOINT_FORCES)
    saturated, errors = 0, []
    for a in ([0.3, -0.5, -0.9], [-1.0, 0.6, 0.8]):
        target = ref.robot.inverse_kinematics(11, ref.robot.get_ee_position() + 0.05 * np.array(a),
                                              np.array([1.0, 0.0, 0.0, 0.0]))  # fmt: skip
        target = np.r_[target[:7], 0.0, 0.0]
        for _ in range(ref.sim.n_substeps):
            states = client.getJointStates(body, joints)
            d.qpos[:9], d.qvel[:9] = [s[0] for s in states], [s[1] for s in states]
            mujoco.mj_forward(m, d)
            d.ctrl[:] = np.asarray(torques(_CData.of(d), jnp.asarray(target, jnp.float32)))
            mujoco.mj_step(m, d)
            client.setJointMotorControlArray(body, joints, controlMode=pybullet.POSITION_CONTROL,
                                             targetPositions=target, forces=force)  # fmt: skip
            client.stepSimulation()
            states = client.getJointStates(body, joints)
            errors.append(np.abs(d.qvel[:9] - [s[1] for s in states]).max())
            saturated += np.sum(np.isclose(np.abs([s[3] for s in states[:7]]), force[:7]))
    assert max(errors) < 0.05, max(errors)
    assert saturated > 20


class _CData(NamedTuple):
    """The fields of a C ``MjData`` that :func:`envs.panda.base.motor_torques` reads."""

    qpos: jax.Array
    qvel: jax.Array
    cdof: jax.Array
    xipos: jax.Array
    ximat: jax.Array
    subtree_com: jax.Array
    qfrc_bias: jax.Array
    qfrc_passive: jax.Array

    @classmethod
    def of(cls, d):
        return cls(*(jnp.asarray(getattr(d, name), jnp.float32) for name in cls._fields))


def _box_pgs_numpy(a, b, bound, sweeps):
    x = np.zeros_like(b)
    for _ in range(sweeps):
        for i in range(len(b)):
            x[i] = np.clip(x[i] + (b[i] - a[i] @ x) / a[i, i], -bound[i], bound[i])
    return x


def _c_env_step(env, m, d, target):
    """One env step of C MuJoCo (float64) the way ``PandaEnv.step`` takes it: the kinematics
    and mass matrix of ``d.qpos`` (``_kinematics``), then ``n_substeps`` of ``mj_step`` with
    Bullet's motor torques towards ``target`` from the data the last step left (M from
    C's ``mj_fullM``, the free acceleration from ``qfrc_bias``, a NumPy Gauss-Seidel)."""
    mo, dt = env.motors, m.opt.timestep
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_makeM(m, d)
    full = np.zeros((m.nv, m.nv))
    for _ in range(env.config.n_substeps):
        mujoco.mj_fullM(m, d, full)
        inv_m = np.linalg.inv(full[np.ix_(mo.dofs, mo.dofs)])
        free = (d.qfrc_passive - d.qfrc_bias)[mo.dofs]
        v_star = panda.BULLET_MOTOR_KP * (target - d.qpos[mo.qpos]) / dt
        rhs = v_star - d.qvel[mo.dofs] - dt * inv_m @ free
        d.ctrl[:] = _box_pgs_numpy(inv_m, rhs, mo.force * dt, panda.MOTOR_SWEEPS) / dt
        mujoco.mj_step(m, d)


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
    if name == "Flip":
        achieved, desired = _quat_pairs(rng, n, env.threshold)
    else:
        desired = rng.uniform(-0.2, 0.2, (n, k))
        direction = rng.normal(size=(n, k))
        radius = rng.uniform(0, 2 * env.threshold, (n, 1))  # half inside the threshold
        achieved = desired + radius * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    # one pair a call: Flip's angle_distance (np.inner) gives all pairs' values for a batch
    ref.task.reward_type = "dense" if dense else "sparse"
    try:
        expected = np.array(
            [ref.task.compute_reward(a, d, {}) for a, d in zip(achieved, desired, strict=True)]
        )
    finally:
        ref.task.reward_type = "sparse"
    got = env.compute_reward(jnp.asarray(achieved, jnp.float32), jnp.asarray(desired, jnp.float32))
    np.testing.assert_allclose(got, expected, atol=1e-6)
    success = np.array([ref.task.is_success(a, d) for a, d in zip(achieved, desired, strict=True)])
    np.testing.assert_array_equal(
        env.compute_success(jnp.asarray(achieved), jnp.asarray(desired)), success.astype(float)
    )
    assert 0.2 < success.mean() < 0.9  # both outcomes exercised


def _quat_pairs(rng, n, threshold):
    """``(achieved, desired)`` unit quaternions ``(x, y, z, w)``, either sign, the achieved
    turned from the desired by up to twice the angle of Flip's threshold."""
    from scipy.spatial.transform import Rotation

    desired = Rotation.random(n, random_state=rng)
    axis = rng.normal(size=(n, 3))
    angle = rng.uniform(0, 4 * np.arcsin(np.sqrt(threshold)), (n, 1))  # d = sin^2(angle / 2)
    turn = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis, axis=1, keepdims=True))
    sign = rng.choice([-1.0, 1.0], (n, 1))
    return sign * (desired * turn).as_quat(), desired.as_quat()


def _reference_resets(ref, name, n):
    out = []
    for seed in range(n):
        obs, _ = ref.reset(seed=seed)
        parts = [obs["desired_goal"]]
        if name == "Flip":  # the achieved goal is the cube's (unturned) orientation
            parts.insert(0, obs["observation"][7:10])
        elif name != "Reach":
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
             "PickAndPlace": list(goal), "Stack": list(goal[:2]),
             "Flip": list(goal)}[name]  # fmt: skip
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
    model with the port's joint targets and motors: the end effector stays within 4 cm of
    PyBullet's, 1.2 cm on average (measured 2.3 and 0.8: the motors agree, the contacts of
    the fingers with the table and the engines' integration do not exactly)."""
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
        _c_env_step(env, m, d, np.asarray(targets(q, v, jnp.asarray(a)), np.float64))
        errors.append(np.linalg.norm(d.xpos[body] - ref.robot.get_ee_position()))
        moved.append(np.linalg.norm(d.xpos[body] - before))
    assert max(errors) < 0.04, max(errors)
    assert np.mean(errors) < 0.012, np.mean(errors)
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
        target = np.asarray(env.targets(state.pipeline_state, jnp.asarray(a)), np.float64)
        state = step(state, jnp.asarray(a, jnp.float32))
        _c_env_step(env, m, d, target)
        np.testing.assert_allclose(state.pipeline_state.qpos[:9], d.qpos[:9], atol=2e-3)
    assert len(traces) == 1
    assert state.obs["observation"].shape == (env.observation_size,)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["Push", "PickAndPlace"])
def test_mujoco_warp_steps_the_same_model(name):
    """MuJoCo Warp (``impl="warp"``, the GPU path) against MJX's JAX code: 4 worlds, 8 random
    actions from the same resets (a Warp kernel build on a CPU: minutes)."""
    pytest.importorskip("warp")
    n, steps = 4, 8

    def qpos(env):
        size = env.action_size
        actions = jax.random.uniform(jax.random.key(1), (steps, size), minval=-1.0, maxval=1.0)

        def body(s, a):
            s = jax.vmap(env.step)(s, jnp.broadcast_to(a, (n, size)))
            return s, s.pipeline_state.qpos

        keys = jax.random.split(jax.random.key(0), n)
        run = jax.jit(lambda k: jax.lax.scan(body, jax.vmap(env.reset)(k), actions)[1])
        return np.asarray(run(keys))

    warp = qpos(envs.make(f"Panda{name}", impl="warp", naconmax=n * 64))
    jax_ = qpos(envs.make(f"Panda{name}"))
    assert np.abs(warp - jax_).max() < 1e-3  # measured on a CPU: 1.8e-5 (both tasks)
