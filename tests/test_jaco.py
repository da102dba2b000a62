"""The Jaco tasks (envs.jaco): the model's edits, the home pose and the settled grasp in C
MuJoCo; resets and trajectories of the MJX port against C MuJoCo on the same model; the
default task distribution; bad options refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import stats

import envs
from envs.jaco import base as jaco

TASKS = ("JacoReach", "JacoPick", "JacoPlace", "JacoPickAndPlace")
STEPS = 10


def _site(model, data, name):
    return data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)]


def test_home_pose_puts_the_grip_site_above_the_table_pointing_down():
    env = envs.make("JacoReach")
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = env._home
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(_site(m, d, jaco.GRIP_SITE), jaco.HOME_GRIP, atol=1e-4)
    z_axis = d.site_xmat[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, jaco.GRIP_SITE)]
    np.testing.assert_allclose(z_axis.reshape(3, 3)[:, 2], [0, 0, -1], atol=1e-3)
    mujoco.mj_step(m, d, nstep=500)  # 1 s without torque: gravity compensation holds it
    np.testing.assert_allclose(_site(m, d, jaco.GRIP_SITE), jaco.HOME_GRIP, atol=1e-3)


def test_the_model_collides_only_hand_boxes_object_table_and_target():
    m = envs.make("JacoPickAndPlace").mj_model
    colliding = {
        mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        for g in range(m.ngeom)
        if m.geom_contype[g] or m.geom_conaffinity[g]
    }
    boxes = {f"hand/{n}_box" for n in jaco.HAND_BOXES}
    assert colliding == boxes | {"table", "floor", "target", "object"}
    assert all(m.geom_type[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)] == 6 for n in boxes)
    assert m.nu == 9 and m.body_gravcomp[1:-2].min() == 1.0  # arm and hand; not target, ball
    np.testing.assert_allclose(m.actuator_ctrlrange[:6, 1], jaco.ARM_TORQUE)


def test_the_place_task_starts_with_the_ball_held():
    env = envs.make("JacoPlace")
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    d.qpos[:] = env._home
    d.ctrl[6:] = jaco.FINGER_TORQUE
    mujoco.mj_step(m, d, nstep=env.config.n_substeps * env.episode_length)
    ball = d.qpos[env._obj_q : env._obj_q + 3]
    assert np.linalg.norm(ball - _site(m, d, jaco.GRIP_SITE)) < 0.04  # still in the hand
    d.qpos[:] = env._home
    d.qvel[:] = 0
    d.ctrl[6:] = -jaco.FINGER_TORQUE  # opening the hand drops it
    mujoco.mj_step(m, d, nstep=env.config.n_substeps * env.episode_length)
    assert d.qpos[env._obj_q + 2] < 0.03


def _c_rollout(env, qpos, target, actions):
    """C MuJoCo (float64) on the port's own model from the same state and actions."""
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    d.qpos[:] = qpos
    d.mocap_pos[0] = target
    limits = np.array([*jaco.ARM_TORQUE, *(jaco.FINGER_TORQUE,) * 3])
    out = []
    for a in actions:
        d.ctrl[:] = np.concatenate([a[:6], np.repeat(a[6], 3)]) * limits
        mujoco.mj_step(m, d, nstep=env.config.n_substeps)
        out.append(d.qpos.copy())
    return np.array(out)


@pytest.mark.parametrize(
    "name",
    [
        pytest.param("JacoReach", marks=pytest.mark.slow),
        pytest.param("JacoPick", marks=pytest.mark.slow),
        pytest.param("JacoPlace", marks=pytest.mark.slow),
        "JacoPickAndPlace",
    ],
)
def test_resets_and_trajectories_match_c_mujoco(name):
    env = envs.make(name)
    space = env.task_space
    actions = jax.random.uniform(jax.random.key(1), (STEPS, 7), minval=-1.0, maxval=1.0)
    actions = actions.at[:, 6].set(1.0)  # keep the hand closing: Place keeps its ball

    @jax.jit
    def program(keys, task):
        default = jax.vmap(env.reset)(keys)
        s0 = env.reset(keys[0], task)

        def body(s, a):
            s = env.step(s, a)
            return s, s

        return default, s0, jax.lax.scan(body, s0, actions)[1]

    keys = jax.random.split(jax.random.key(0), 256)
    task = jnp.asarray(space.low) + 0.37 * (jnp.asarray(space.high) - jnp.asarray(space.low))
    default, s0, traj = program(keys, task)
    # the default tasks are uniform in the box: each entry's KS test against uniform
    tasks = _tasks_of(name, default)
    lo, hi = np.asarray(space.low), np.asarray(space.high)
    assert (tasks >= lo - 1e-6).all() and (tasks <= hi + 1e-6).all()
    for j in range(tasks.shape[1]):
        assert stats.kstest((tasks[:, j] - lo[j]) / (hi[j] - lo[j]), "uniform").pvalue > 1e-3
    if name == "JacoPick":  # no goal met at rest, the lowest a lift of just over 1 cm away
        lift = np.asarray(default.obs["desired_goal"] - default.obs["achieved_goal"])[:, 2]
        assert not np.asarray(default.info["is_success"]).any()
        assert lift.min() > env.threshold and lift.min() < 0.025, lift.min()
    # the reset is C MuJoCo's forward of the same qpos: grip site and observation
    d0 = s0.pipeline_state
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    d.qpos[:] = np.asarray(d0.qpos)
    d.mocap_pos[:] = np.asarray(d0.mocap_pos)
    mujoco.mj_forward(m, d)
    grip = s0.obs["observation"][24:27]  # after the arm (18) and the fingers (6)
    np.testing.assert_allclose(grip, _site(m, d, jaco.GRIP_SITE), atol=1e-5)
    # then the same actions in C MuJoCo: float32 against float64, contacts included
    c = _c_rollout(env, np.asarray(d0.qpos), np.asarray(d0.mocap_pos[0]), np.asarray(actions))
    port = np.asarray(traj.pipeline_state.qpos)
    arm = env._arm_q
    assert np.abs(port[:, arm] - c[:, arm]).max() < 2e-3
    if env.task.has_object:
        ball = slice(env._obj_q, env._obj_q + 3)
        assert np.abs(port[:, ball] - c[:, ball]).max() < 5e-3
    want = env.compute_reward(traj.obs["achieved_goal"], traj.obs["desired_goal"])
    np.testing.assert_allclose(traj.reward, want)


def _tasks_of(name, states):
    """The task vectors the default resets drew, read back from their states."""
    goal = np.asarray(states.obs["desired_goal"])
    if name == "JacoReach":
        return goal
    ball = np.asarray(states.obs["achieved_goal"])[:, :2]
    if name == "JacoPick":
        return np.concatenate([ball, goal[:, 2:]], axis=1)
    if name == "JacoPlace":
        return goal[:, :2]
    return np.concatenate([ball, goal[:, :2]], axis=1)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"episode_length": 0}, "episode_length must be a positive int, got 0"),
        ({"episode_length": True}, "episode_length must be a positive int, got True"),
        ({"distance_threshold": -1.0}, "distance_threshold"),
        ({"dense": 1}, "dense must be a bool, got 1"),
        ({"impl": "cuda"}, "impl must be one of"),
    ],
)
def test_bad_options_are_refused(options, message):
    with pytest.raises(ValueError, match=message):
        envs.make("JacoReach", **options)


def test_every_jaco_task_is_registered_with_its_sizes():
    for name in TASKS:
        assert name in envs.registered() and f"{name}Dense" in envs.registered()
    env = envs.make("JacoPick")
    assert (env.observation_size, env.goal_size, env.action_size) == (39, 3, 7)
    assert env.task_space.names == ("object_x", "object_y", "goal_z")
    assert env.threshold == 0.01 and envs.make("JacoReach").threshold == 0.08


@pytest.mark.slow
def test_mujoco_warp_steps_the_same_model():
    pytest.importorskip("warp")
    n = 4
    actions = jax.random.uniform(jax.random.key(1), (STEPS, 7), minval=-1.0, maxval=1.0)
    actions = actions.at[:, 6].set(1.0)

    def qpos(env):
        def body(s, a):
            s = jax.vmap(env.step)(s, jnp.broadcast_to(a, (n, 7)))
            return s, s.pipeline_state.qpos

        keys = jax.random.split(jax.random.key(0), n)
        run = jax.jit(lambda k: jax.lax.scan(body, jax.vmap(env.reset)(k), actions)[1])
        return np.asarray(run(keys))

    warp = qpos(envs.make("JacoPickAndPlace", impl="warp", naconmax=n * 48))
    jax_ = qpos(envs.make("JacoPickAndPlace"))
    assert np.abs(warp - jax_).max() < 2e-3  # measured on a CPU: 3.9e-4
