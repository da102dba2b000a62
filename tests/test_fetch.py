"""The MJX Fetch ports against gymnasium-robotics 1.4.2 (C MuJoCo 3.11) on CPU.

Compiles are the cost here (~10 s for reset, ~35 s for step per task on a 2-core CPU), so
each task's env and jitted functions are built once per module (``_cached``).
"""

from __future__ import annotations

import functools
import re

import gymnasium as gym
import gymnasium_robotics
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import stats

import envs
from envs import reference
from envs.fetch import base as fetch_base
from envs.fetch import parity, scripted
from jaxher.testing import TraceCounter

gym.register_envs(gymnasium_robotics)

TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")
NAMES = tuple(n for t in TASKS for n in (t, t + "Dense"))
ALPHA = 1e-3  # significance level of every distribution test


def test_every_fetch_name_is_registered():
    assert set(NAMES) <= set(envs.registered())
    for name in NAMES:
        assert envs.make_config(name).dense == name.endswith("Dense")


@pytest.mark.parametrize(
    "name,overrides,match",
    [
        ("FetchPusher", {}, "unknown env 'FetchPusher'"),
        ("FetchPush", {"reward_type": "dense"}, "unknown option"),
        ("FetchPush", {"jacobian": "blocked"}, "jacobian must be one of"),
        ("FetchPush", {"n_substeps": 0}, "n_substeps must be"),
        ("FetchPush", {"dense": "yes"}, "dense must be a bool"),
        ("FetchPush", {"iterations": 0}, "iterations must be"),
        ("FetchSlide", {"object_candidates": 0}, "object_candidates must be"),
        ("FetchPush", {"contacts": "some"}, "contacts must be one of 'all', 'touched', got 'some'"),
        ("FetchPush", {"physics": "turbo"}, "physics must be one of 'fast', 'reference'"),
        ("PointReach", {"physics": "fast"}, "physics must be one of none"),
    ],
)
def test_bad_names_and_options_raise(name, overrides, match):
    with pytest.raises(ValueError, match=match):
        envs.make(name, **overrides)


def test_physics_preset_expands_and_explicit_options_win():
    fast = envs.make_config("FetchPush", physics="fast")
    assert (fast.timestep, fast.n_substeps, fast.iterations, fast.ls_iterations) == (
        0.002,
        20,
        10,
        10,
    )
    reach = envs.make_config("FetchReach", physics="fast")
    assert (reach.timestep, reach.n_substeps, reach.iterations, reach.jacobian) == (
        0.004,
        10,
        4,
        "dense",
    )
    assert envs.make_config("FetchPush", physics="reference") == envs.make_config("FetchPush")
    assert envs.make_config("FetchPush", physics="fast", iterations=6).iterations == 6


@functools.cache
def _ref(name: str):
    return gym.make(name + "-v4").unwrapped


@functools.cache
def _cached(name: str, physics: str = "reference"):
    """The env and its jitted entry points, each wrapped in a trace counter."""
    env = envs.make(name, physics=physics)
    counters = {
        "reset": TraceCounter(env.reset),
        "step": TraceCounter(env.step),
        "from_state": TraceCounter(env.state_at),
    }
    return env, counters, {k: jax.jit(c) for k, c in counters.items()}


def _state_from_reference(name, ref, physics="reference"):
    env, _, fns = _cached(name, physics)
    qpos, qvel = fetch_base.map_state(ref.model, ref.data.qpos, ref.data.qvel, env.mj_model)
    return fns["from_state"](qpos, qvel, jnp.asarray(ref.goal, jnp.float32))


# --- the model ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name,nv,ngeom,pairs",
    [
        ("FetchReach", 9, 8, 6),
        ("FetchPush", 15, 9, 14),
        ("FetchSlide", 15, 9, 14),
        ("FetchPickAndPlace", 15, 9, 14),
    ],
)
def test_model_edits(name, nv, ngeom, pairs):
    env, ref = envs.make(name), _ref(name)
    m = env.mj_model
    assert (m.nv, m.ngeom, fetch_base.count_contact_pairs(m)) == (nv, ngeom, pairs)
    assert ref.model.nv == nv + 6  # base slides, torso and head joints removed
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert (m.opt.iterations, m.opt.ls_iterations) == (ref.model.opt.iterations, 50)
    assert np.all(m.geom_margin == 0)
    np.testing.assert_array_equal(m.eq_data[0, :7], [0, 0, 0, 0, 0, 0, 1])
    assert m.nu == (2 if name == "FetchPickAndPlace" else 0)
    if name == "FetchSlide":
        obj = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object0")
        assert m.geom_type[obj] == mujoco.mjtGeom.mjGEOM_MESH
        assert m.body_mass[m.geom_bodyid[obj]] == pytest.approx(2.0)


@pytest.mark.parametrize("name", TASKS)
def test_touched_contacts_leave_out_exactly_the_untouched_arm_pairs(name):
    every = set(fetch_base.contact_pairs(envs.make(name).mj_model))
    touched = set(fetch_base.contact_pairs(envs.make(name, contacts="touched").mj_model))
    dropped = {
        p
        for p in every
        if set(p) & set(fetch_base.UNTOUCHED_BOXES)
        or (set(p) & set(fetch_base.TABLE_ONLY_BOXES) and "object0" in p)
    }
    assert dropped and touched == every - dropped
    assert len(touched) == (4 if name == "FetchReach" else 9)
    wrist = fetch_base.TABLE_ONLY_BOXES[0]
    assert any(wrist in p and "object0" not in p for p in touched)  # the wrist still hits the table


def test_touched_contacts_follow_all_contacts_bit_for_bit_where_the_arm_presses_and_pushes():
    """C MuJoCo on both port models, driven by the reference's mocap rule: the scripted
    push controller pushing the block towards goals around it, and random moves pressing the
    gripper into the table, so the kept pairs touch; the left-out ones never come close, so
    the two runs are identical."""
    runs, touching = [], set()
    for contacts in ("all", "touched"):
        env = envs.make("FetchPush", contacts=contacts)
        m, d = env.mj_model, mujoco.MjData(env.mj_model)
        gripper, grip, block = (
            m.body("robot0:gripper_link").id,
            m.site("robot0:grip").id,
            m.site("object0").id,
        )
        rng = np.random.default_rng(0)
        qpos = []
        for episode in range(6):
            d.qpos[:], d.qvel[:] = env._init_qpos, env._init_qvel
            mujoco.mj_forward(m, d)
            goal = d.site_xpos[block] + [0.15 * np.cos(episode), 0.15 * np.sin(episode), 0.0]
            for _ in range(30):
                if episode % 2:
                    a = np.append(rng.uniform(-1.0, 1.0, 2), -1.0)  # press down
                else:
                    obs = {"observation": np.concatenate([d.site_xpos[grip], d.site_xpos[block]])}
                    a = scripted.push({**obs, "desired_goal": goal})[:3]
                d.mocap_pos[0] = d.xpos[gripper] + 0.05 * np.clip(a, -1.0, 1.0)
                for _ in range(20):
                    mujoco.mj_step(m, d)
                    touching |= {
                        tuple(sorted(fetch_base.geom_label(m, g) for g in (c.geom1, c.geom2)))
                        for c in d.contact[: d.ncon]
                    }
                qpos.append(d.qpos.copy())
        runs.append(np.array(qpos))
    for pair in [("object0", "robot0:gripper_link"), ("body:table0", "robot0:gripper_link")]:
        assert pair in touching
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.slow
def test_touched_contacts_step_like_all_contacts_on_mjx():
    """MJX's JAX code (two compiles): 12 "fast" FetchPush steps, every third pressing down so
    the fingers meet the table, agree to float32 rounding with and without the left-out
    pairs (about 1.7e-5 apart on a CPU)."""
    observations = []
    for contacts in ("all", "touched"):
        env = envs.make("FetchPush", physics="fast", contacts=contacts)
        step, state = jax.jit(env.step), jax.jit(env.reset)(jax.random.key(3))
        for t in range(12):
            action = jax.random.uniform(jax.random.key(100 + t), (4,), minval=-1.0, maxval=1.0)
            state = step(state, action.at[2].set(-1.0) if t % 3 == 0 else action)
        observations.append(np.asarray(state.obs["observation"]))
    np.testing.assert_allclose(observations[0], observations[1], atol=1e-4)


@pytest.mark.parametrize("name", TASKS)
def test_settled_state_equals_reference(name):
    """The construction-time settle reproduces the reference's _env_setup bit for bit."""
    env, ref = envs.make(name), _ref(name)
    settled = env._settled
    np.testing.assert_array_equal(settled.data.qpos, ref.initial_qpos)
    np.testing.assert_array_equal(settled.data.qvel, ref.initial_qvel)
    np.testing.assert_array_equal(settled.initial_gripper_xpos, ref.initial_gripper_xpos)
    if env.task.has_object:
        assert settled.height_offset == ref.height_offset
    # The pinned bodies leave the kinematics of the settled qpos unchanged (C, float64).
    ref.reset(seed=0)
    qpos, _ = fetch_base.map_state(ref.model, ref.data.qpos, ref.data.qvel, env.mj_model)
    data = mujoco.MjData(env.mj_model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(env.mj_model, data)
    ref_grip = mujoco.mj_name2id(ref.model, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
    np.testing.assert_allclose(
        data.site_xpos[env._grip_site], ref.data.site_xpos[ref_grip], atol=1e-12
    )


# --- goal functions -------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_reward_and_success_match_reference(name):
    env = envs.make(name)
    ref = gym.make(name + "-v4").unwrapped
    rng = np.random.default_rng(0)
    centre = np.array([1.3, 0.75, 0.45])
    achieved = centre + rng.normal(scale=0.02, size=(400, 3))
    desired = centre + rng.normal(scale=0.02, size=(400, 3))
    counter = TraceCounter(env.compute_reward)
    jitted = jax.jit(counter)
    reward = jitted(jnp.asarray(achieved, jnp.float32), jnp.asarray(desired, jnp.float32))
    jitted(jnp.asarray(desired, jnp.float32), jnp.asarray(achieved, jnp.float32))
    assert counter.count == 1
    expected = ref.compute_reward(achieved, desired, {})
    assert reward.dtype == jnp.float32 and reward.shape == (400,)
    clear = np.abs(np.linalg.norm(achieved - desired, axis=-1) - 0.05) > 1e-5
    if env.config.dense:
        np.testing.assert_allclose(reward, expected, atol=1e-6)
    else:
        # float32 rounding may flip pairs within ~1e-7 of the threshold: compare the rest.
        assert clear.mean() > 0.95
        np.testing.assert_array_equal(np.asarray(reward)[clear], expected[clear])
        assert 0.1 < np.mean(expected == 0) < 0.9  # both outcomes are exercised
    success = env.compute_success(jnp.asarray(achieved), jnp.asarray(desired))
    success_ref = ref._is_success(achieved, desired)
    np.testing.assert_array_equal(np.asarray(success)[clear], success_ref[clear])
    # Broadcasting over extra leading dims, per-example maths.
    a32, d32 = jnp.asarray(achieved, jnp.float32), jnp.asarray(desired, jnp.float32)
    r2 = env.compute_reward(a32.reshape(20, 20, 3), d32[0])
    want_r2 = env.compute_reward(a32, jnp.broadcast_to(d32[0], a32.shape)).reshape(20, 20)
    np.testing.assert_array_equal(r2, want_r2)
    with pytest.raises(ValueError, match="dimension 3"):
        env.compute_reward(jnp.zeros((5, 2)), jnp.zeros((5, 2)))


# --- reset distributions ------------------------------------------------------------------


def _reference_resets(name: str, n: int):
    ref = _ref(name)
    sid = mujoco.mj_name2id(ref.model, mujoco.mjtObj.mjOBJ_SITE, "object0")
    objects, goals = [], []
    for seed in range(n):
        ref.reset(seed=seed)
        goals.append(ref.goal.copy())
        if sid >= 0:
            objects.append(ref.data.site_xpos[sid, :2].copy())
    return np.array(objects), np.array(goals)


def _homogeneity_pvalue(a: np.ndarray, b: np.ndarray, edges: np.ndarray) -> float:
    """Chi-square test that two samples share one distribution over the bins ``edges``."""
    ca, _ = np.histogram(a, edges)
    cb, _ = np.histogram(b, edges)
    table = np.stack([ca, cb])
    table = table[:, table.sum(0) > 0]
    return stats.chi2_contingency(table)[1]


def _sample_ours(env, n: int, seed: int = 0):
    keys = jax.random.split(jax.random.key(seed), n)
    goals = jax.jit(jax.vmap(env.sample_goal))(keys)
    objects = None
    if env.task.has_object:
        objects = jax.jit(jax.vmap(env.sample_object_xy))(keys)
    return (None if objects is None else np.asarray(objects)), np.asarray(goals)


def _distribution_pvalues(env, ours_obj, ours_goal, ref_obj, ref_goal):
    """p-values per statistic: each goal coordinate, and the object offset norm and angle."""
    centre = np.asarray(env._settled.initial_gripper_xpos)
    pvals = {}
    for i, axis in enumerate("xyz"):
        lo = min(ours_goal[:, i].min(), ref_goal[:, i].min())
        hi = max(ours_goal[:, i].max(), ref_goal[:, i].max())
        edges = np.linspace(lo - 1e-6, hi + 1e-6, 21)
        if env.task.has_object and i == 2 and not env.task.target_in_the_air:
            continue  # constant height_offset, compared exactly elsewhere
        pvals[f"goal_{axis}"] = _homogeneity_pvalue(ours_goal[:, i], ref_goal[:, i], edges)
    if ours_obj is not None:
        off_ours, off_ref = ours_obj - centre[:2], ref_obj - centre[:2]
        r = env.task.obj_range * np.sqrt(2)
        edges = np.linspace(0.0, r, 21)
        pvals["object_norm"] = _homogeneity_pvalue(
            np.linalg.norm(off_ours, axis=-1), np.linalg.norm(off_ref, axis=-1), edges
        )
        ang = np.linspace(-np.pi, np.pi, 17)
        pvals["object_angle"] = _homogeneity_pvalue(
            np.arctan2(*off_ours.T[::-1]), np.arctan2(*off_ref.T[::-1]), ang
        )
    return pvals


@pytest.mark.parametrize("name", TASKS)
def test_reset_distributions_match_reference(name):
    """Chi-square homogeneity tests (alpha 1e-3 each) of object and goal vs 2000 reference resets.

    Also shows the test has power: a sampler without the object rejection step or with a
    wrong target range is rejected.
    """
    env = envs.make(name)
    ref_obj, ref_goal = _reference_resets(name, 2000)
    ours_obj, ours_goal = _sample_ours(env, 4000)
    pvals = _distribution_pvalues(env, ours_obj, ours_goal, ref_obj, ref_goal)
    assert min(pvals.values()) > ALPHA, pvals
    if env.task.has_object:
        assert np.all(np.linalg.norm(ours_obj - env.initial_gripper_xpos[:2], axis=-1) >= 0.1)
        if not env.task.target_in_the_air:
            np.testing.assert_array_equal(ours_goal[:, 2], env.height_offset)
        else:
            on_table = np.mean(ours_goal[:, 2] == env.height_offset)
            # Binomial test of p(on the table) = 0.5 (the reference's coin flip).
            assert stats.binomtest(int(on_table * 4000), 4000, 0.5).pvalue > ALPHA
    # Power: deliberately wrong samplers are rejected by the same statistics.
    wrong = envs.make(name, object_candidates=1)  # no rejection of offsets < 0.1
    w_obj, _ = _sample_ours(wrong, 4000)
    wrong_goal = env.initial_gripper_xpos + 1.2 * (ours_goal - env.initial_gripper_xpos)
    wrong_goal[:, 2] = ours_goal[:, 2]
    bad = _distribution_pvalues(env, w_obj, wrong_goal, ref_obj, ref_goal)
    assert bad["goal_x"] < ALPHA and bad["goal_y"] < ALPHA
    if env.task.has_object:
        assert bad["object_norm"] < ALPHA


# --- reset and step under jit, parity of observations and trajectories ----------------------

# Positions (m, rad) after a reset from the reference's state: float32 rounding only.
POS_ATOL = 2e-5
# Velocity terms (site velocity x 0.04 s): the port drops the torso-lift and head joints, whose
# settled velocities (torso creep ~3 mm/s) add ~1.3e-4 to the reference's grip_velp.
VEL_ATOL = 3e-4


def _obs_slices(has_object: bool):
    if has_object:
        return {"positions": np.r_[0:14], "velocities": np.r_[14:25]}
    return {"positions": np.r_[0:5], "velocities": np.r_[5:10]}


# The compiled checks (reset, state from the reference, step) run in CI for FetchReach,
# FetchPush (an object on the table, gripper blocked) and FetchPickAndPlace (fingers driven),
# FetchSlide's with the slow tests: its prism-mesh colliders make its compiles the slowest
# (~60 s for the step, ~2.5 min for its three tests on CI's 2-core CPU) and the rest of its
# port (model edits, settled state, reset distributions, rewards) is checked in CI without
# a compile. jit(reset) differs between tasks only in the sampling (checked by the
# distribution tests), so PickAndPlace's runs with the slow tests too.
SLOW_TASKS = ("FetchSlide",)


def _cases(in_ci, *args):
    """Every task's case ``(name, *args)``, marked slow unless ``name`` is in ``in_ci``."""
    slow = lambda n: () if n in in_ci else (pytest.mark.slow,)
    return [pytest.param(n, *args, marks=slow(n)) for n in TASKS]


CI_TASKS_NAMES = [n for n in TASKS if n not in SLOW_TASKS]
CI_TASKS = _cases(CI_TASKS_NAMES)
RESET_TASKS = _cases(("FetchReach", "FetchPush"))


@pytest.mark.parametrize("name", RESET_TASKS)
def test_reset_under_jit(name):
    env, counters, fns = _cached(name)
    s0 = fns["reset"](jax.random.key(0))
    s1 = fns["reset"](jax.random.key(1))
    again = fns["reset"](jax.random.key(0))
    assert counters["reset"].count == 1
    assert s0.obs["observation"].shape == (env.observation_size,)
    assert s0.obs["observation"].dtype == jnp.float32
    assert {k: v.shape for k, v in s0.obs.items()} == {
        "observation": (env.observation_size,),
        "achieved_goal": (3,),
        "desired_goal": (3,),
    }
    np.testing.assert_array_equal(s0.obs["observation"], again.obs["observation"])
    assert not np.array_equal(s0.obs["desired_goal"], s1.obs["desired_goal"])
    assert int(s0.info["steps"]) == 0 and float(s0.done) == 0.0
    grip = np.asarray(s0.obs["observation"][:3])
    np.testing.assert_allclose(grip, env._settled.initial_gripper_xpos, atol=2e-3)
    for bad in ((3,), (2, 4)):  # a step of one env takes one action; raised before any physics
        message = f"action must have shape (4,), got {bad}"
        with pytest.raises(ValueError, match=re.escape(message)):
            jax.eval_shape(env.step, s0, jnp.zeros(bad))


@pytest.mark.parametrize("name", CI_TASKS)
def test_reset_observation_matches_reference(name):
    env, _, _ = _cached(name)
    ref = _ref(name)
    for seed in (3, 4):
        ref_obs, _ = ref.reset(seed=seed)
        ours = _state_from_reference(name, ref)
        for key in ("achieved_goal", "desired_goal"):
            np.testing.assert_allclose(ours.obs[key], ref_obs[key], atol=POS_ATOL)
        got, want = np.asarray(ours.obs["observation"]), ref_obs["observation"]
        for part, idx in _obs_slices(env.task.has_object).items():
            atol = POS_ATOL if part == "positions" else VEL_ATOL
            np.testing.assert_allclose(got[idx], want[idx], atol=atol, err_msg=part)
        assert float(ours.info["is_success"]) == float(
            ref._is_success(ref_obs["achieved_goal"], ref.goal)
        )


# Drift from the reference over random actions, within envs.fetch.parity's tolerances (which
# say why they are what they are). The "fast" physics presets must pass the same check, with
# the slow tests (two compiles a task), as does the scripted-controller test that decides the
# object tasks' contact fidelity.
TRAJECTORY_CASES = [*_cases(CI_TASKS_NAMES, "reference"), *_cases((), "fast")]


@pytest.mark.parametrize("name,physics", TRAJECTORY_CASES)
def test_trajectory_matches_reference(name, physics):
    env, counters, fns = _cached(name, physics)
    run = reference.lockstep(
        _ref(name),
        env,
        fns["step"],
        parity.TRAJECTORY_STEPS,
        seed=parity.TRAJECTORY_SEED,
        from_state=fns["from_state"],
    )
    for t, (state, ref_obs, _, _) in enumerate(run):
        got, want = np.asarray(state.obs["observation"]), ref_obs["observation"]
        np.testing.assert_allclose(got[:3], want[:3], atol=parity.GRIP_ATOL, err_msg=f"grip t={t}")
        if env.task.has_object:
            np.testing.assert_allclose(
                got[3:6], want[3:6], atol=parity.OBJECT_ATOL, err_msg=f"obj t={t}"
            )
        assert np.all(np.isfinite(got))
        assert int(state.info["steps"]) == t + 1
    assert t == parity.TRAJECTORY_STEPS - 1 and counters["step"].count == 1
    np.testing.assert_allclose(state.obs["desired_goal"], ref_obs["desired_goal"], atol=POS_ATOL)
    if env.task.block_gripper:  # finger qpos pinned at 0 after every step (qvel is not)
        gripper_state = slice(9, 11) if env.task.has_object else slice(3, 5)
        np.testing.assert_array_equal(state.obs["observation"][gripper_state], 0)


# --- scripted controller, closed loop ---------------------------------------------------------


def _yates_p_value(a, b):
    """Pearson's chi-square on the 2 x 2 success table with Yates' correction, by hand."""
    observed = np.array([[sum(a), len(a) - sum(a)], [sum(b), len(b) - sum(b)]], float)
    expected = observed.sum(1, keepdims=True) * observed.sum(0) / observed.sum()
    statistic = np.sum(np.maximum(np.abs(observed - expected) - 0.5, 0) ** 2 / expected)
    return stats.chi2.sf(statistic, df=1)


@pytest.mark.parametrize(
    "a,b",
    [
        ([1] * 60 + [0] * 40, [1] * 45 + [0] * 55),
        ([1] * 90 + [0] * 10, [1] * 70 + [0] * 30),  # rejected at SCRIPTED_ALPHA
        ([1, 0, 1, 1], [0, 0, 1]),  # unequal lengths
    ],
)
def test_success_p_value_is_yates_chi_square(a, b):
    np.testing.assert_allclose(parity.success_p_value(a, b), _yates_p_value(a, b), rtol=1e-9)
    assert parity.success_p_value(a, b) == parity.success_p_value(b, a)


def test_success_p_value_separates_and_handles_degenerate_tables():
    assert parity.success_p_value([1] * 90 + [0] * 10, [1] * 70 + [0] * 30) < parity.SCRIPTED_ALPHA
    assert parity.success_p_value([1] * 100, [1] * 100) == 1.0  # nothing to tell apart
    assert parity.success_p_value([0] * 5, [0] * 7) == 1.0
    for bad in ([], [0, 2], [[0, 1]], [0.5]):
        with pytest.raises(ValueError, match="non-empty sequence of 0 / 1"):
            parity.success_p_value(bad, [0, 1])


def test_scripted_seeds_start_at_the_first_seed():
    assert list(parity.scripted_seeds(3)) == [parity.SCRIPTED_SEED0 + i for i in range(3)]
    assert len(parity.scripted_seeds()) == parity.SCRIPTED_EPISODES
    for bad in (0, -1, 2.0, True, "3"):
        with pytest.raises(ValueError, match="episodes must be an int >= 1"):
            parity.scripted_seeds(bad)


@pytest.mark.slow
@pytest.mark.parametrize("physics", ["reference", "fast"])
@pytest.mark.parametrize("name", ["FetchPush", "FetchPickAndPlace"])
def test_scripted_success_matches_reference(name, physics):
    """Same closed-loop success rate (envs.fetch.parity's two-proportion test) as the reference."""
    seeds = parity.scripted_seeds()
    ref = scripted.reference_successes(name, seeds)
    _, _, fns = _cached(name, physics)
    ours = scripted.port_successes(name, fns["reset"], fns["step"], seeds)
    p_value = parity.success_p_value(ref, ours)
    print(
        f"{name} ({physics} physics): scripted success reference {np.mean(ref):.2f}, "
        f"port {np.mean(ours):.2f} ({len(seeds)} eps, p {p_value:.3g})"
    )
    assert np.mean(ref) > 0.5  # the controller solves the reference task
    assert p_value > parity.SCRIPTED_ALPHA
