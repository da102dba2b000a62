"""The MJX Shadow Hand ports against gymnasium-robotics 1.4.2 (C MuJoCo 3.11) on CPU.

Compiles are the cost (~25 s per MJX step on a 2-core CPU): the variants of one model share
ONE compiled step (``_cached(model)``), built for a representative variant; the variants
differ only in sampling and goal functions, which are tested separately as cheap pure-JAX
functions. ``jit(env.reset)`` (the settle loop compiles a second physics program) runs for
the block only unless ``-m slow``.
"""

from __future__ import annotations

import copy
import functools
import re

import gymnasium as gym
import gymnasium_robotics
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from gymnasium_robotics.envs.shadow_dexterous_hand import reach as ref_reach
from gymnasium_robotics.utils import rotations as ref_rotations
from scipy import stats

import envs
from envs import reference
from envs.hand import base as hand_base
from envs.hand import tasks as hand_tasks
from jaxher.testing import TraceCounter

gym.register_envs(gymnasium_robotics)

MANIPULATE = (
    "HandManipulateBlockRotateZ",
    "HandManipulateBlockRotateParallel",
    "HandManipulateBlockRotateXYZ",
    "HandManipulateBlockFull",
    "HandManipulateEggRotate",
    "HandManipulateEggFull",
    "HandManipulatePenRotate",
    "HandManipulatePenFull",
)
ALIASES = {
    "HandManipulateBlock": "HandManipulateBlockFull",
    "HandManipulateEgg": "HandManipulateEggFull",
    "HandManipulatePen": "HandManipulatePenFull",
}
TASKS = ("HandReach", *MANIPULATE, *ALIASES)
NAMES = tuple(n for t in TASKS for n in (t, t + "Dense"))
# One representative variant per model: its compiled step serves every variant of the model.
MODELS = {
    "block": "HandManipulateBlockFull",
    "egg": "HandManipulateEggFull",
    "pen": "HandManipulatePenFull",
    "reach": "HandReach",
}
ALPHA = 1e-3  # significance level of every distribution test
N_REF = 1000  # reference samples per distribution test
N_OURS = 2000


def _ref_id(name: str) -> str:
    return name + ("-v3" if name.startswith("HandReach") else "-v1")


@functools.cache
def _ref(name: str):
    return gym.make(_ref_id(name)).unwrapped


@functools.cache
def _env(name: str):
    return envs.make(name)


@functools.cache
def _cached(model: str):
    """The representative env of ``model`` and its jitted, trace-counted entry points."""
    env = _env(MODELS[model])
    counters = {
        "step": TraceCounter(env.step),
        "from_state": TraceCounter(env.state_at),
    }
    return env, counters, {k: jax.jit(c) for k, c in counters.items()}


def _state_from_reference(model: str, ref):
    env, _, fns = _cached(model)
    qpos, qvel = hand_base.map_state(ref.model, ref.data.qpos, ref.data.qvel, env.mj_model)
    return fns["from_state"](qpos, qvel, jnp.asarray(ref.goal, jnp.float32))


def _c_data(env, ref) -> mujoco.MjData:
    """C MuJoCo data of the *ported* model at the reference's current state."""
    data = mujoco.MjData(env.mj_model)
    data.qpos[:], data.qvel[:] = hand_base.map_state(
        ref.model, ref.data.qpos, ref.data.qvel, env.mj_model
    )
    return data


def _c_step(env, data: mujoco.MjData, action: np.ndarray, model=None) -> None:
    """The port's control step in C (float64), the reference's _set_action + mj_step."""
    model = env.mj_model if model is None else model
    lo, hi = model.actuator_ctrlrange.T
    data.ctrl[:] = np.clip((hi + lo) / 2 + np.clip(action, -1, 1) * (hi - lo) / 2, lo, hi)
    mujoco.mj_step(model, data, nstep=env.config.n_substeps)


def _object_qpos(model: mujoco.MjModel, data) -> np.ndarray:
    adr = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "object:joint")]
    return np.asarray(data.qpos[adr : adr + 7])


# --- registry and options ------------------------------------------------------------------


def test_every_hand_name_is_registered():
    assert set(NAMES) <= set(envs.registered())
    for name in NAMES:
        assert envs.make_config(name).dense == name.endswith("Dense")
    for alias, full in ALIASES.items():
        assert envs.spec(alias).resolve() is envs.spec(full).resolve()
    for name in TASKS:
        env, ref = _env(name), _ref(name)
        assert env.action_size == ref.action_space.shape[0] == 20
        assert env.observation_size == ref.observation_space["observation"].shape[0]
        assert env.goal_size == ref.observation_space["desired_goal"].shape[0]
        assert env.distance_threshold == ref.distance_threshold
        assert env.episode_length == gym.spec(_ref_id(name)).max_episode_steps
        if name != "HandReach":
            for field in ("target_position", "target_rotation", "randomize_initial_rotation"):
                assert getattr(env.task, field) == getattr(ref, field), (name, field)
            assert env.task.ignore_z_target_rotation == ref.ignore_z_target_rotation
            assert env.config.rotation_threshold == ref.rotation_threshold
            assert env.dt == pytest.approx(ref.dt)
    assert ref_reach.DEFAULT_INITIAL_QPOS == dict(hand_base.REACH_INITIAL_QPOS)
    assert tuple(ref_reach.FINGERTIP_SITE_NAMES) == hand_base.FINGERTIP_SITES


@pytest.mark.parametrize(
    "name,overrides,match",
    [
        ("HandManipulateBlok", {}, "unknown env 'HandManipulateBlok'"),
        ("HandReach", {"reward_type": "dense"}, "unknown option"),
        ("HandManipulateBlock", {"jacobian": "blocked"}, "jacobian must be one of"),
        ("HandManipulateBlock", {"n_substeps": 0}, "n_substeps must be an int >= 1, got 0"),
        ("HandManipulateBlock", {"dense": 1}, "dense must be a bool, got 1"),
        ("HandManipulateEgg", {"iterations": 0}, "iterations must be None or an int >= 1"),
        ("HandManipulatePen", {"ls_iterations": 2.5}, "ls_iterations must be None"),
        ("HandManipulatePen", {"reset_attempts": 0}, "reset_attempts must be an int >= 1"),
        (
            "HandReach",
            {"distance_threshold": -1.0},
            "distance_threshold must be None or a finite number > 0",
        ),
        (
            "HandReach",
            {"rotation_threshold": 0.0},
            "rotation_threshold must be a finite number > 0",
        ),
        ("HandManipulateEgg", {"egg_segments": 3}, "egg_segments must be an int >= 6, got 3"),
        ("HandManipulateEgg", {"egg_rings": 1}, "egg_rings must be an int >= 3, got 1"),
        ("HandManipulateBlock", {"timestep": 0}, "timestep must be a finite number > 0, got 0"),
    ],
)
def test_bad_names_and_options_raise(name, overrides, match):
    with pytest.raises(ValueError, match=match):
        envs.make(name, **overrides)


def test_bad_task_constants_raise():
    class Bad(hand_tasks.HandManipulateBlockFull):
        task = hand_tasks.HandManipulateBlockFull.task._replace(target_rotation="fixed")

    with pytest.raises(ValueError, match="target_rotation must be one of"):
        Bad(hand_base.HandConfig())


# --- the model -------------------------------------------------------------------------------


@pytest.mark.parametrize("model", list(MODELS))
def test_model_edits(model):
    env, ref = _env(MODELS[model]), _ref(MODELS[model])
    m, r = env.mj_model, ref.model
    manipulate = model != "reach"
    assert (m.nq, m.nv, m.nu) == ((31, 30, 20) if manipulate else (24, 24, 20))
    assert r.nv == m.nv + (6 if manipulate else 0)  # the target's free joint is gone
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TENDON, i) for i in range(m.ntendon)}
    assert names == set(hand_base.KEPT_TENDONS) and m.nsensor == 0 and r.ntendon == 44
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "target") == -1
    for name in hand_base.DELETED_GEOMS:
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name) == -1
    assert np.all((m.geom_contype != 0) | (m.geom_conaffinity != 0))  # no visual geoms
    assert np.all(m.geom_margin == 0) and m.npair == r.npair == 19
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert (m.opt.iterations, m.opt.ls_iterations) == (r.opt.iterations, r.opt.ls_iterations)
    assert (m.opt.timestep, m.opt.solver, m.opt.cone) == (r.opt.timestep, r.opt.solver, r.opt.cone)
    np.testing.assert_array_equal(m.actuator_ctrlrange, r.actuator_ctrlrange)
    np.testing.assert_array_equal(m.actuator_gainprm, r.actuator_gainprm)
    for b in range(m.nbody):  # every mass and inertia unchanged
        rb = mujoco.mj_name2id(r, mujoco.mjtObj.mjOBJ_BODY, m.body(b).name)
        np.testing.assert_allclose(m.body_mass[b], r.body_mass[rb], rtol=1e-12)
        np.testing.assert_allclose(m.body_inertia[b], r.body_inertia[rb], rtol=1e-12)
    # Floor: only the object collides with it (bits); the hand collides with the object.
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor0")
    hand = m.geom_bodyid != 0
    if manipulate:
        obj = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
        hand &= np.arange(m.ngeom) != obj
        assert m.geom_contype[obj] & m.geom_conaffinity[floor]
        assert np.all(m.geom_contype[hand] & m.geom_conaffinity[obj])
    assert not np.any(m.geom_contype[hand] & m.geom_conaffinity[floor])
    assert not np.any(m.geom_contype[floor] & m.geom_conaffinity[hand])
    if model == "egg":
        obj = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
        assert m.geom_type[obj] == mujoco.mjtGeom.mjGEOM_MESH
        assert m.mesh_vertnum[m.geom_dataid[obj]] == 7 * 12 + 2
        verts = hand_base.ellipsoid_mesh_vertices((0.03, 0.03, 0.04), 7, 12)
        np.testing.assert_allclose(np.sum((verts / [0.03, 0.03, 0.04]) ** 2, -1), 1.0)


# Ported model vs the reference model, both in C MuJoCo (float64), 30 random actions from a
# reference reset. With the reference's integrator (Euler + eulerdamp) the edits change nothing
# (measured <= 2e-14 m / rad). With the port's implicitfast: block 2e-14, reach 0, pen 2e-5 rad
# (2e-7 after 30 steps on other seeds: the chaotic contacts amplify the integrators' 1e-8 per-
# step difference). The egg's inscribed hull sits up to ~1 mm inside the ellipsoid (0.5-1 mm
# after one step, 1-14 mm after 50): it is compared in test_drop_under_zero_action instead.
C_PORT_ATOL = {"block": 1e-9, "pen": 2e-4, "reach": 1e-9}


@pytest.mark.parametrize("integrator", ["euler", "implicitfast"])
@pytest.mark.parametrize("model", list(C_PORT_ATOL))
def test_ported_model_matches_reference_in_c(model, integrator):
    env, ref = _env(MODELS[model]), _ref(MODELS[model])
    port = copy.deepcopy(env.mj_model)
    atol = C_PORT_ATOL[model]
    if integrator == "euler":
        port.opt.integrator = ref.model.opt.integrator
        atol = 1e-9
    ref.reset(seed=1)
    data = _c_data(env, ref)
    actions = np.random.default_rng(1).uniform(-1, 1, size=(30, 20)).astype(np.float32)
    for t, action in enumerate(actions):
        ref.step(action)
        _c_step(env, data, action, port)
        want, _ = hand_base.map_state(ref.model, ref.data.qpos, ref.data.qvel, port)
        np.testing.assert_allclose(data.qpos, want, atol=atol, err_msg=f"t={t}")


# --- goal functions -------------------------------------------------------------------------


def _random_pose_pairs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Pose pairs near both thresholds: position offsets ~1 cm, rotations ~0.1 rad, q vs -q."""
    rng = np.random.default_rng(seed)
    desired_pos = np.array([1.0, 0.87, 0.17]) + rng.normal(scale=0.02, size=(n, 3))
    near = rng.choice([0.25, 0.25, 4.0], n)[:, None]
    achieved_pos = desired_pos + rng.normal(scale=0.012, size=(n, 3)) * near
    q = rng.normal(size=(n, 4))
    desired_quat = q / np.linalg.norm(q, axis=-1, keepdims=True)
    axis = rng.normal(size=(n, 3))
    angle = rng.uniform(0.0, 0.14, n) * rng.choice([1, 1, 10], n)
    delta = np.stack([_axis_angle_quat(a, x) for a, x in zip(angle, axis, strict=True)])
    achieved_quat = ref_rotations.quat_mul(delta, desired_quat)
    achieved_quat *= rng.choice([1.0, 1.0, 1.0, 1.0, -1.0], n)[:, None]  # one rotation as -q
    return (
        np.concatenate([achieved_pos, achieved_quat], -1),
        np.concatenate([desired_pos, desired_quat], -1),
    )


def _axis_angle_quat(angle: float, axis: np.ndarray) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


@pytest.mark.parametrize("name", [n for n in NAMES if not n.startswith("HandReach")])
def test_manipulate_reward_and_success_match_reference(name):
    """Sparse reward and success exactly (away from the thresholds), dense within 1e-3."""
    env, ref = _env(name), _ref(name)
    achieved, desired = _random_pose_pairs(400, seed=len(name))
    # The reference's batched Pen path overwrites a row (euler_a[2] = ...): call it per goal.
    pairs = list(zip(achieved, desired, strict=True))
    want_r = np.array([ref.compute_reward(a, d, {}) for a, d in pairs])
    want_s = np.array([ref._is_success(a, d) for a, d in pairs])
    d_pos, d_rot = np.array([ref._goal_distance(a, d) for a, d in pairs]).T
    counter = TraceCounter(env.compute_reward)
    jitted = jax.jit(counter)
    a32, d32 = jnp.asarray(achieved, jnp.float32), jnp.asarray(desired, jnp.float32)
    reward = jitted(a32, d32)
    jitted(d32, a32)
    assert counter.count == 1
    assert reward.dtype == jnp.float32 and reward.shape == (400,)
    success = np.asarray(env.compute_success(a32, d32))
    got_pos, got_rot = (np.asarray(x) for x in env.goal_distance(a32, d32))
    # float32: arccos near w = 1 is ill-conditioned (~7e-4 rad at 0); elsewhere ~1e-5.
    np.testing.assert_allclose(got_pos, d_pos, atol=1e-6)
    np.testing.assert_allclose(got_rot, d_rot, atol=1e-3)
    clear = (np.abs(d_pos - env.distance_threshold) > 1e-5) & (np.abs(d_rot - 0.1) > 1e-3)
    assert clear.mean() > 0.95
    np.testing.assert_array_equal(success[clear], want_s[clear])
    assert 0.1 < want_s.mean() < 0.9  # both outcomes are exercised
    assert np.mean(d_rot > np.pi) > 0.1  # and the -q branch (d_rot near 2 pi)
    if env.config.dense:
        np.testing.assert_allclose(reward, want_r, atol=1e-3)
    else:
        np.testing.assert_array_equal(np.asarray(reward)[clear], want_r[clear])
    r2 = env.compute_reward(a32.reshape(20, 20, 7), d32[0])  # broadcasting, per-example maths
    want_r2 = env.compute_reward(a32, jnp.broadcast_to(d32[0], a32.shape)).reshape(20, 20)
    np.testing.assert_array_equal(r2, want_r2)
    with pytest.raises(ValueError, match="dimension 7"):
        env.compute_reward(jnp.zeros((5, 3)), jnp.zeros((5, 3)))


@pytest.mark.parametrize("name", ["HandReach", "HandReachDense"])
def test_reach_reward_and_success_match_reference(name):
    env, ref = _env(name), _ref(name)
    rng = np.random.default_rng(0)
    desired = ref.initial_goal + rng.normal(scale=0.003, size=(400, 15))
    achieved = desired + rng.normal(scale=0.0025, size=(400, 15))  # |d| ~ 0.01, the threshold
    reward = env.compute_reward(jnp.asarray(achieved, jnp.float32), jnp.asarray(desired))
    success = env.compute_success(jnp.asarray(achieved, jnp.float32), jnp.asarray(desired))
    d = np.linalg.norm(achieved - desired, axis=-1)
    clear = np.abs(d - 0.01) > 1e-5
    want = ref.compute_reward(achieved, desired, {})
    if env.config.dense:
        np.testing.assert_allclose(reward, want, atol=1e-6)
    else:
        np.testing.assert_array_equal(np.asarray(reward)[clear], want[clear])
    np.testing.assert_array_equal(
        np.asarray(success)[clear], ref._is_success(achieved, desired)[clear]
    )
    assert 0.1 < np.mean(want == 0 if not env.config.dense else d < 0.01) < 0.9
    with pytest.raises(ValueError, match="dimension 15"):
        env.compute_reward(jnp.zeros(7), jnp.zeros(7))


# --- reset distributions -------------------------------------------------------------------


class _NoPhysics:
    """The reference's ``_mujoco`` with ``mj_step`` a no-op: ``_reset_sim`` then leaves the
    object at its pre-settle sampled pose (the settle is tested on its own)."""

    def __init__(self):
        self.mj_step = lambda *args, **kwargs: None

    def __getattr__(self, name):
        return getattr(mujoco, name)


@functools.cache
def _reference_samples(name: str) -> dict:
    """Pre-settle object poses and goals (from the settled seed-0 reset) of the reference."""
    ref = _ref(name)
    ref.reset(seed=0)
    object_qpos = _object_qpos(ref.model, ref.data).copy()
    goals = np.array([ref._sample_goal() for _ in range(N_REF)])
    saved = ref._mujoco
    ref._mujoco = _NoPhysics()
    try:
        initial = []
        for _ in range(N_REF):
            assert ref._reset_sim()
            initial.append(_object_qpos(ref.model, ref.data).copy())
    finally:
        ref._mujoco = saved
        ref.reset(seed=0)
    return {"object_qpos": object_qpos, "goals": goals, "initial": np.array(initial)}


def _our_samples(name: str, object_qpos: np.ndarray, seed: int = 0) -> dict:
    env = _env(name)
    keys = jax.random.split(jax.random.key(seed), N_OURS)
    initial = jax.jit(jax.vmap(env.sample_object_qpos))(keys)
    goals = jax.jit(jax.vmap(env.sample_goal, in_axes=(0, None)))(
        keys, jnp.asarray(object_qpos, jnp.float32)
    )
    return {"initial": np.asarray(initial), "goals": np.asarray(goals)}


def _ks_pvalues(ours: np.ndarray, ref: np.ndarray, labels: str) -> dict:
    return {k: stats.ks_2samp(ours[:, i], ref[:, i]).pvalue for i, k in enumerate(labels)}


WRONG_ROTATION = {"z": "parallel", "parallel": "xyz", "xyz": "z"}


@pytest.mark.parametrize("name", MANIPULATE)
def test_reset_distributions_match_reference(name):
    """Two-sample KS tests (alpha 1e-3 each), ours (2000) vs the reference (1000):

    the pre-settle object position offset (N(0, 0.005)^3) and quaternion components per
    variant, the goal quaternion components and the goal position offset (U(range) for
    Full, exactly the object position otherwise). Power: the same statistics reject the
    neighbouring rotation variant and a doubled position noise.
    """
    env, ref_samples = _env(name), _reference_samples(name)
    ours = _our_samples(name, ref_samples["object_qpos"])
    centre = env._init_qpos[24:31]
    ref_init, our_init = ref_samples["initial"], ours["initial"]
    pvals = _ks_pvalues(our_init[:, :3] - centre[:3], ref_init[:, :3] - centre[:3], "xyz")
    if env.task.randomize_initial_rotation:
        pvals |= _ks_pvalues(our_init[:, 3:], ref_init[:, 3:], ["qw", "qx", "qy", "qz"])
    else:  # the pen keeps its XML orientation
        quat0 = _ref(name).model.qpos0[27:31]
        np.testing.assert_allclose(our_init[:, 3:], np.broadcast_to(quat0, (N_OURS, 4)), 1e-6)
        np.testing.assert_allclose(ref_init[:, 3:], np.broadcast_to(quat0, (N_REF, 4)), 1e-12)
    ref_goals, our_goals = ref_samples["goals"], ours["goals"]
    obj = ref_samples["object_qpos"]
    pvals |= _ks_pvalues(our_goals[:, 3:], ref_goals[:, 3:], ["gw", "gx", "gy", "gz"])
    if env.task.target_position == "random":
        pvals |= _ks_pvalues(our_goals[:, :3] - obj[:3], ref_goals[:, :3] - obj[:3], "XYZ")
    else:
        np.testing.assert_allclose(our_goals[:, :3], np.broadcast_to(obj[:3], (N_OURS, 3)), 1e-6)
    assert min(pvals.values()) > ALPHA, pvals
    np.testing.assert_allclose(np.linalg.norm(our_goals[:, 3:], axis=-1), 1.0, atol=1e-6)
    # Power: a wrong variant's rotations and a doubled noise are rejected.
    wrong_task = env.task._replace(target_rotation=WRONG_ROTATION[env.task.target_rotation])
    wrong = type("Wrong", (type(env),), {"task": wrong_task})(env.config)
    bad = _our_samples_of(wrong, ref_samples["object_qpos"])
    bad_p = _ks_pvalues(bad["goals"][:, 3:], ref_goals[:, 3:], "wxyz")
    assert min(bad_p.values()) < ALPHA, bad_p
    noisy = 2.0 * (our_init[:, :3] - centre[:3])
    assert min(_ks_pvalues(noisy, ref_init[:, :3] - centre[:3], "xyz").values()) < ALPHA


def _our_samples_of(env, object_qpos) -> dict:
    keys = jax.random.split(jax.random.key(1), N_OURS)
    goals = jax.jit(jax.vmap(env.sample_goal, in_axes=(0, None)))(
        keys, jnp.asarray(object_qpos, jnp.float32)
    )
    return {"goals": np.asarray(goals)}


def test_reach_initial_state_and_goal_distribution_match_reference():
    """Reach: initial qpos, tips and palm equal the reference's; goals by chi-square / KS.

    The chosen finger (or "back to the initial tips", p 0.1) by a chi-square homogeneity test
    over the 5 outcomes, the thumb target coordinates by KS (alpha 1e-3 each). Power: a
    meeting point shifted by 2 mm along x is rejected.
    """
    env, ref = _env("HandReach"), _ref("HandReach")
    ref.reset(seed=0)
    np.testing.assert_allclose(env._init_qpos, ref.initial_qpos, atol=1e-7)
    np.testing.assert_allclose(env.initial_goal, ref.initial_goal, atol=1e-6)
    np.testing.assert_allclose(env.palm_xpos, ref.palm_xpos, atol=1e-6)
    ref_goals = np.array([ref._sample_goal() for _ in range(N_REF)])
    keys = jax.random.split(jax.random.key(0), N_OURS)
    our_goals = np.asarray(jax.jit(jax.vmap(env.sample_goal))(keys))

    def outcome(goals):
        moved = np.abs(goals.reshape(-1, 5, 3) - env.initial_goal.reshape(5, 3)).max(-1) > 1e-4
        finger = np.argmax(moved[:, :4], axis=-1)
        return np.where(moved[:, 4], finger, 4), moved

    ours_o, ours_moved = outcome(our_goals)
    ref_o, _ = outcome(ref_goals)
    assert np.all(ours_moved.sum(-1)[ours_o < 4] == 2)  # the thumb and one finger move
    table = np.stack([np.bincount(ours_o, minlength=5), np.bincount(ref_o, minlength=5)])
    pvals = {"outcome": stats.chi2_contingency(table)[1]}
    thumb = slice(12, 15)
    pvals |= _ks_pvalues(our_goals[ours_o < 4, thumb], ref_goals[ref_o < 4, thumb], "xyz")
    assert min(pvals.values()) > ALPHA, pvals
    shifted = our_goals[ours_o < 4, thumb] + np.array([0.002, 0.0, 0.0])
    assert _ks_pvalues(shifted, ref_goals[ref_o < 4, thumb], "xyz")["x"] < ALPHA


# --- observations and trajectories under jit ----------------------------------------------

# Observation from the reference's state: float32 rounding only (positions, velocities and
# Reach's fingertip kinematics).
OBS_ATOL = 2e-5


@pytest.mark.parametrize("model", list(MODELS))
def test_observation_matches_reference(model):
    ref = _ref(MODELS[model])
    for seed in (3, 4):
        ref_obs, _ = ref.reset(seed=seed)
        ours = _state_from_reference(model, ref)
        for key in ("observation", "achieved_goal", "desired_goal"):
            got, want = np.asarray(ours.obs[key]), ref_obs[key]
            assert got.shape == want.shape and got.dtype == np.float32
            np.testing.assert_allclose(got, want, atol=OBS_ATOL, rtol=1e-6, err_msg=key)
        assert float(ours.info["is_success"]) == float(
            ref._is_success(ref_obs["achieved_goal"], ref.goal)
        )


# MJX vs the reference (C, original model) over TRAJ_STEPS random actions from the same state.
# Measured on a CPU (max over the 7 steps): block object 9.0e-4 m, joints 1.7e-3 rad; pen
# 5.3e-4 m / 4.8e-4 rad; egg (inscribed hull) 2.6e-3 m / 1.3e-2 rad; reach tips 5.7e-7 m,
# joints 2.2e-5 rad. The hand's contact dynamics amplify small differences (MJX generates
# other contact points than C: on the same ported model the block stays within 6.5e-4 m of
# C's over 50 steps); at the 8th step from this block state a thumb contact resolves
# differently and two thumb joints differ by 0.046 rad (the object stays within 0.9 mm).
TRAJ_STEPS = 7
TRAJ_ATOL = {  # (object or fingertip position m, joint angles rad)
    "block": (3e-3, 1e-2),
    "pen": (2e-3, 5e-3),
    "egg": (1e-2, 5e-2),
    "reach": (1e-5, 2e-4),
}


@pytest.mark.parametrize("model", list(MODELS))
def test_trajectory_matches_reference(model):
    env, counters, fns = _cached(model)
    pos_atol, joint_atol = TRAJ_ATOL[model]
    pos = slice(-7, -4) if model != "reach" else slice(48, 63)
    run = reference.lockstep(
        _ref(MODELS[model]), env, fns["step"], TRAJ_STEPS, seed=7, from_state=fns["from_state"]
    )
    errors = []  # (position, joints) per step
    for t, (state, ref_obs, ref_reward, ref_info) in enumerate(run):
        got, want = np.asarray(state.obs["observation"]), ref_obs["observation"]
        assert np.all(np.isfinite(got))
        errors.append((np.abs(got[pos] - want[pos]).max(), np.abs(got[:24] - want[:24]).max()))
        assert int(state.info["steps"]) == t + 1
        # the goal is far from a random-action state: no threshold case, so both exactly
        assert float(state.reward) == ref_reward, t
        assert float(state.info["is_success"]) == ref_info["is_success"], t
    errors = np.array(errors)
    print(f"{model}: MJX vs reference per step, position m / joints rad:\n{errors}")
    assert np.all(errors[:, 0] <= pos_atol) and np.all(errors[:, 1] <= joint_atol), errors
    assert len(errors) == TRAJ_STEPS and counters["step"].count == 1
    np.testing.assert_allclose(state.obs["desired_goal"], ref_obs["desired_goal"], atol=1e-6)


# Drop test: 50 zero-action steps (2 s) from a reference reset. In C the port keeps the object
# on the palm like the reference: block and pen follow it to DROP_C_ATOL (measured 3e-16 m
# and 2e-10 m); the egg rests within 1.5 cm of the reference's (measured 2.4e-3 m: its hull
# sits up to 1 mm lower). MJX: 10 steps (0.4 s) with the object still on the palm and within
# DROP_MJX_ATOL of C on the same ported model (measured block 1.9e-4, egg 8.2e-4, pen 5.3e-5 m).
DROP_C_ATOL = {"block": 1e-9, "pen": 1e-6, "egg": 1.5e-2}
DROP_MJX_ATOL = 2e-3


@pytest.mark.parametrize("model", ["block", "egg", "pen"])
def test_drop_under_zero_action(model):
    env, _, fns = _cached(model)
    ref = _ref(MODELS[model])
    zero = np.zeros(20, np.float32)
    ref.reset(seed=11)
    data = _c_data(env, ref)
    state = _state_from_reference(model, ref)
    c_error = 0.0
    for t in range(50):
        ref.step(zero)
        _c_step(env, data, zero)
        ref_obj, port_obj = _object_qpos(ref.model, ref.data), _object_qpos(env.mj_model, data)
        assert ref_obj[2] > 0.04 and port_obj[2] > 0.04, t
        c_error = max(c_error, np.abs(port_obj[:3] - ref_obj[:3]).max())
        if t == 9:
            c_at_10 = port_obj.copy()
    for _ in range(10):
        state = fns["step"](state, jnp.asarray(zero))
    mjx_obj = np.asarray(state.obs["achieved_goal"])
    mjx_error = np.abs(mjx_obj[:3] - c_at_10[:3]).max()
    print(f"{model} drop: C port vs reference {c_error:.1e} m, MJX vs C at 0.4 s {mjx_error:.1e} m")
    assert c_error <= DROP_C_ATOL[model]
    assert mjx_obj[2] > 0.04 and mjx_error <= DROP_MJX_ATOL


def _settle_by_steps(model: str, name: str, key: jax.Array):
    """One reset attempt of ``name`` built from the shared jitted step of its model."""
    env, _, fns = _cached(model)
    variant = _env(name)
    k_obj, k_goal = jax.random.split(key)
    object_qpos = variant.sample_object_qpos(jax.random.fold_in(k_obj, 0))
    qpos = jnp.asarray(env._init_qpos).at[24:31].set(object_qpos)
    state = fns["from_state"](qpos, jnp.zeros(env.mj_model.nv), jnp.zeros(7))
    for _ in range(10):
        state = fns["step"](state, jnp.zeros(20))
    goal = variant.sample_goal(k_goal, state.obs["achieved_goal"])
    return state, goal


@pytest.mark.parametrize(
    "name,model",
    [
        ("HandManipulateBlockRotateZ", "block"),
        pytest.param("HandManipulateEggRotate", "egg", marks=pytest.mark.slow),
        pytest.param("HandManipulatePenFull", "pen", marks=pytest.mark.slow),
    ],
)
def test_reset_under_jit(name, model):
    """jit(reset): no retrace, object on the palm, and equal to the same attempt built from
    the shared step (10 zero-action steps): positions within 1e-3, velocities within 1e-2
    (two XLA programs, 200 substeps of contact dynamics between them; the egg's measured
    worst is 1.9e-3 rad/s)."""
    env = _env(name)
    counter = TraceCounter(env.reset)
    reset = jax.jit(counter)
    s0 = reset(jax.random.key(0))
    s1 = reset(jax.random.key(1))
    assert counter.count == 1
    assert {k: v.shape for k, v in s0.obs.items()} == {
        "observation": (61,),
        "achieved_goal": (7,),
        "desired_goal": (7,),
    }
    assert int(s0.info["steps"]) == 0 and float(s0.done) == 0.0
    assert not np.array_equal(s0.obs["desired_goal"], s1.obs["desired_goal"])
    for s in (s0, s1):
        assert float(s.obs["achieved_goal"][2]) > 0.04
    by_steps, goal = _settle_by_steps(model, name, jax.random.key(0))
    got, want = np.asarray(s0.obs["observation"]), np.asarray(by_steps.obs["observation"])
    positions = np.r_[0:24, 54:61]
    np.testing.assert_allclose(got[positions], want[positions], atol=1e-3)
    np.testing.assert_allclose(got[24:54], want[24:54], atol=1e-2)  # velocities (rad/s, m/s)
    np.testing.assert_allclose(s0.obs["desired_goal"], goal, atol=1e-3)
    for bad in ((4,), (2, 20)):  # a step of one env takes one action; raised before any physics
        message = f"action must have shape (20,), got {bad}"
        with pytest.raises(ValueError, match=re.escape(message)):
            jax.eval_shape(env.step, s0, jnp.zeros(bad))


# --- physics presets -------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["block", "pen"])
def test_fast_physics_stays_close_to_reference_in_c(model):
    """The "fast" preset (10 x 0.004 s, 4 / 8 iterations, dense) in C on the ported model vs
    the reference: object within 3e-3 m after 7 steps (measured 1.2e-3 block, 2.3e-3 pen)
    and on the palm after 25 steps, over 3 resets x {random, zero} actions."""
    name = MODELS[model]
    env, ref = envs.make(name, **hand_base.PHYSICS["fast"]), _ref(name)
    assert env.dt == pytest.approx(ref.dt)
    for seed in (1, 2, 3):
        for scale in (1.0, 0.0):
            ref.reset(seed=seed)
            data = _c_data(env, ref)
            actions = scale * np.random.default_rng(seed).uniform(-1, 1, size=(25, 20))
            for t, action in enumerate(actions.astype(np.float32)):
                ref.step(action)
                _c_step(env, data, action)
                if t == 6:
                    np.testing.assert_allclose(
                        _object_qpos(env.mj_model, data)[:3],
                        _object_qpos(ref.model, ref.data)[:3],
                        atol=3e-3,
                    )
            assert _object_qpos(env.mj_model, data)[2] > 0.04


def _final_object_poses(env, ref, episodes: int, steps: int, gain: float = 0.0) -> np.ndarray:
    """Object qpos after ``steps`` control steps from reference resets 0..episodes-1, in C
    MuJoCo: on the reference when ``env`` is None, else on ``env``'s ported model.

    The actions are uniform random (``gain=0``, open loop) or closed loop: half-amplitude
    uniform noise plus a random linear feedback ``K z`` on the object's pose change z (its
    position in cm and its quaternion since the reset), K ~ N(0, gain^2) per episode, so
    that a difference in the physics changes the actions too, as under a policy."""
    out = []
    for seed in range(episodes):
        ref.reset(seed=seed)
        rng = np.random.default_rng(seed)
        noise = rng.uniform(-1, 1, (steps, 20)) * (0.5 if gain else 1.0)
        feedback = rng.normal(0.0, gain, (20, 7))
        if env is None:
            model, data, step = ref.model, ref.data, ref.step
        else:
            model, data = env.mj_model, _c_data(env, ref)
            step = functools.partial(_c_step, env, data)
        start = _object_qpos(model, data).copy()  # a view of data otherwise
        for t in range(steps):
            pose = _object_qpos(model, data)
            z = np.r_[(pose[:3] - start[:3]) / 0.01, pose[3:] - start[3:]]
            step(np.clip(noise[t] + feedback @ z, -1, 1).astype(np.float32))
        out.append(_object_qpos(model, data).copy())
    return np.array(out)


@pytest.mark.parametrize("gain", [0.0, 0.5], ids=["open_loop", "closed_loop"])
def test_fast_physics_keeps_the_long_horizon_statistics_in_c(gain):
    """Over 50 control steps (2 s) the trajectories of any two physics settings diverge, so
    the check is on distributions: the block's final pose (7 coordinates) under the "fast"
    preset and under the reference, 100 resets each, by KS tests (Bonferroni over the 7 at
    ALPHA), with random actions and with a random state feedback (closed loop, see
    ``_final_object_poses``). Power check: 2 / 4 iterations, which is known to drift (see
    PHYSICS), must be rejected. Measured, open loop: fast min p 0.82, 2 / 4 min p 1.7e-9;
    closed loop (the feedback term's mean |K z| ~1.9, larger than the noise): fast 0.99,
    2 / 4 3.2e-5."""
    name = MODELS["block"]
    ref = _ref(name)
    want = _final_object_poses(None, ref, 100, 50, gain)

    def min_p(overrides):
        got = _final_object_poses(envs.make(name, **overrides), ref, 100, 50, gain)
        return min(stats.ks_2samp(got[:, i], want[:, i]).pvalue for i in range(7))

    fast = hand_base.PHYSICS["fast"]
    p_fast, p_drift = min_p(fast), min_p({**fast, "iterations": 2, "ls_iterations": 4})
    print(f"gain {gain}: fast min p {p_fast:.2g}, 2 / 4 iterations min p {p_drift:.2g}")
    assert p_fast > ALPHA / 7
    assert p_drift < ALPHA / 7


@pytest.mark.slow
@pytest.mark.parametrize("model", ["block", "pen"])
def test_fast_physics_trajectory_in_mjx(model):
    """MJX with the "fast" preset vs the reference over 7 random actions (one more compile)."""
    name = MODELS[model]
    env = envs.make(name, **hand_base.PHYSICS["fast"])
    errors = []
    for state, ref_obs, _, _ in reference.lockstep(_ref(name), env, jax.jit(env.step), 7, seed=7):
        errors.append(
            np.abs(np.asarray(state.obs["achieved_goal"][:3]) - ref_obs["achieved_goal"][:3]).max()
        )
    print(f"{model} fast preset, MJX vs reference object error per step (m): {np.array(errors)}")
    assert max(errors) < 5e-3


def test_physics_presets_through_the_registry():
    for preset, values in hand_base.PHYSICS.items():
        cfg = envs.make_config("HandManipulatePenRotate", physics=preset)
        assert {k: getattr(cfg, k) for k in values} == values
    assert envs.make_config("HandReach", physics="fast", iterations=6).iterations == 6
    with pytest.raises(ValueError, match="physics must be one of 'fast', 'reference'"):
        envs.make_config("HandReach", physics="turbo")
