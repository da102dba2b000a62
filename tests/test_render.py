"""envs.render: pictures of the ports' states with the goal drawn, tiling, video files, and
the CLI's checks of jaxher eval --pretrained / --video and jaxher render.

The rendering tests need an offscreen OpenGL backend (EGL or OSMesa, envs/render.py); they
skip, naming why, where none works.
"""

from __future__ import annotations

import warnings

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from envs import render
from envs.base import State


@pytest.fixture(scope="module")
def gl():
    why = render.gl_unavailable()
    if why is not None:
        pytest.skip(f"no offscreen OpenGL backend: {why}")
    return render.gl_backend()


@pytest.fixture(scope="module")
def reach():
    """FetchReach and one of its reset states (host arrays)."""
    env = envs.make("FetchReach")
    state = jax.device_get(jax.jit(env.reset)(jax.random.key(0)))
    return env, state


def _with_goal(state, goal):
    return state.replace(obs={**state.obs, "desired_goal": np.asarray(goal, np.float32)})


def _stack(states):
    return jax.tree.map(lambda *xs: np.stack(xs), *states)


def _frames(path) -> tuple[list[np.ndarray], float]:
    """The frames of a video file and its frames a second."""
    import imageio.v2 as imageio

    with warnings.catch_warnings():
        # imageio-ffmpeg forks then execs ffmpeg, which JAX's fork warning does not tell apart
        warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
        with imageio.get_reader(path, format="FFMPEG") as reader:
            fps = reader.get_meta_data()["fps"]
            return [frame for frame in reader], fps  # list(reader) asks a length: inf


def _red(frame):
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return (r > 120) & (g < 60) & (b < 60)


def test_frame_is_not_blank(gl, reach):
    env, state = reach
    frames = render.render(env, state)
    assert frames.shape == (1, 480, 480, 3) and frames.dtype == np.uint8
    assert frames.std() > 20  # robot, table, floor and sky, not one colour
    assert len(np.unique(frames.reshape(-1, 3), axis=0)) > 100
    assert _red(frames[0]).sum() > 20  # the goal sphere (target0, red)


def test_goal_marker_moves_with_the_goal(gl, reach):
    env, state = reach
    goal = np.asarray(state.obs["desired_goal"])
    a = render.render(env, state, width=240, height=240)[0]
    moved = _with_goal(state, goal + np.array([0.1, 0.0, 0.0]))
    b = render.render(env, moved, width=240, height=240)[0]
    changed = np.any(a != b, axis=-1)
    assert 10 < changed.sum() < 0.02 * changed.size  # only the marker moved
    # the changed pixels are where the red marker was or now is
    assert (_red(a) | _red(b))[changed].mean() > 0.5
    ya, xa = np.argwhere(_red(a)).mean(0)
    yb, xb = np.argwhere(_red(b)).mean(0)
    assert np.hypot(ya - yb, xa - xb) > 3


def test_batch_time_axes_and_grid(gl, reach):
    env, state = reach
    goal = np.asarray(state.obs["desired_goal"])
    shifts = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])
    batch = _stack([_with_goal(state, goal + s) for s in shifts])  # (B=3,)
    rollout = _stack([batch, batch])  # (T=2, B=3)
    flat = render.render(env, rollout, width=64, height=48)
    assert flat.shape == (6, 48, 64, 3)
    grid = render.render(env, rollout, width=64, height=48, grid=True)
    assert grid.shape == (2, 2 * 48, 2 * 64, 3)  # 3 envs in ceil(sqrt(3)) = 2 columns
    np.testing.assert_array_equal(grid[1, :48, 64:], flat[4])  # t = 1, env 1
    np.testing.assert_array_equal(grid[0, 48:, 64:], 0)  # the missing fourth tile
    row = render.render(env, batch, width=64, height=48, grid=True, cols=3)
    assert row.shape == (1, 48, 3 * 64, 3)
    np.testing.assert_array_equal(row[0, :, 128:], flat[2])


def test_tile_shapes():
    frames = np.arange(5 * 2 * 3 * 3, dtype=np.uint8).reshape(5, 2, 3, 3)
    out = render.tile(frames, 2)
    assert out.shape == (3 * 2, 2 * 3, 3)
    np.testing.assert_array_equal(out[2:4, 3:6], frames[3])
    np.testing.assert_array_equal(out[4:6, 3:6], 0)
    assert render.tile(np.zeros((7, 4, 5, 2, 3, 3)), 5).shape == (7, 4, 2, 15, 3)
    assert render.tile(np.zeros((2, 2, 3, 3))).shape == (2, 6, 3)  # ceil(sqrt(2)) columns
    with pytest.raises(ValueError, match="frames must be"):
        render.tile(np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="cols must be a positive int"):
        render.tile(frames, 0)


def test_render_checks_its_arguments(gl, reach):
    env, state = reach
    with pytest.raises(ValueError, match=r"width must be an int in \[1, 8192\], got 0"):
        render.render(env, state, width=0)
    with pytest.raises(ValueError, match=r"camera 'nope' is not in the model.*head_camera_rgb"):
        render.render(env, state, camera="nope")
    with pytest.raises(ValueError, match=r"unknown camera key\(s\) \['zoom'\]"):
        render.render(env, state, camera={"zoom": 2})
    with pytest.raises(ValueError, match="grid=True needs states with a leading env axis"):
        render.render(env, state, grid=True)
    with pytest.raises(ValueError, match="cols applies to grid=True only"):
        render.render(env, state, cols=2)
    with pytest.raises(ValueError, match="states must be env States"):
        render.render(env, {"qpos": 0})
    with pytest.raises(ValueError, match="cannot render dict"):
        render.render({}, state)


def test_cameras(gl, reach):
    env, state = reach
    default = render.render(env, state, width=96, height=96)
    head = render.render(env, state, camera="head_camera_rgb", width=96, height=96)
    closer = render.render(env, state, camera={"distance": 1.0}, width=96, height=96)
    assert head.std() > 5 and closer.std() > 5
    assert np.any(head != default) and np.any(closer != default)


def test_write_video_reads_back(tmp_path):
    import imageio.v2 as imageio

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (7, 47, 63, 3), dtype=np.uint8)  # odd: padded to even
    path = render.write_video(tmp_path / "out" / "v.mp4", frames, fps=10)
    read, fps = _frames(path)
    assert fps == 10 and len(read) == 7 and read[0].shape == (48, 64, 3)
    gif = render.write_video(tmp_path / "v.gif", frames[:, :46, :62], fps=20)
    assert len(imageio.mimread(gif)) == 7
    with pytest.raises(ValueError, match=r"must end in one of \['.mp4', '.gif'\]"):
        render.write_video(tmp_path / "v.avi", frames)
    with pytest.raises(ValueError, match="frames must be uint8"):
        render.write_video(tmp_path / "v.mp4", frames.astype(np.float32))
    with pytest.raises(ValueError, match="fps must be a number"):
        render.write_video(tmp_path / "v.mp4", frames, fps=0)


def test_point_tasks_are_drawn():
    env = envs.make("PointPush")
    state = jax.device_get(jax.jit(env.reset)(jax.random.key(1)))
    frames = render.render(env, state, width=100, height=100)
    assert frames.shape == (1, 100, 100, 3) and frames.std() > 5
    moved = _with_goal(state, -np.asarray(state.obs["desired_goal"]))
    assert np.any(render.render(env, moved, width=100, height=100) != frames)
    with pytest.raises(ValueError, match="camera must be None"):
        render.render(env, state, camera="top")


def test_hand_target_is_drawn_at_the_goal(gl):
    """HandManipulate draws the goal as the translucent target object (set to the goal pose,
    moved 0.15 m aside when the task ignores the position), as gymnasium-robotics does."""
    env = envs.make("HandManipulateBlockRotateZDense")
    m = env.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    data = mjx.put_data(m, d)  # the port's initial pose; no MJX program to compile
    q = env._object_qadr
    obj = np.asarray(data.qpos[q : q + 7])
    goal = np.asarray(env.sample_goal(jax.random.key(3), obj))

    def state(g):
        obs = {"observation": np.zeros(61), "achieved_goal": obj, "desired_goal": g}
        return State(data, obs, 0.0, 0.0, {}, {})

    a = render.render(env, state(goal), width=160, height=160)
    turned = goal.copy()
    turned[3:] = [0.0, 1.0, 0.0, 0.0]  # half a turn about x
    b = render.render(env, state(turned), width=160, height=160)
    assert a.std() > 20
    changed = np.any(a != b, axis=-1)
    assert 20 < changed.sum() < 0.2 * changed.size  # only the target object turned


def test_cli_eval_pretrained_bad_name_fails_early(capsys):
    from jaxher import cli, pretrained

    with pytest.raises(SystemExit) as err:
        cli.main(["eval", "--pretrained", "BADNAME"])
    message = str(err.value)
    assert "no policy at 'BADNAME'" in message
    assert f"packaged: {list(pretrained.available())}" in message


@pytest.mark.parametrize(
    "argv, message",
    [
        (["eval"], "pass RUN_DIR or --pretrained NAME, got neither"),
        (["eval", "runs/x", "--pretrained", "FetchPush"], "got both"),
        (["eval", "--pretrained", "FetchPush", "--video", "a.avi"], "--video must end in"),
        (["eval", "--pretrained", "FetchPush", "--size", "64"], "--size: only with --video"),
        (
            ["eval", "--pretrained", "FetchPush", "--video", "a.mp4", "--policy-seed", "1"],
            "--policy-seed picks a seed of RUN_DIR",
        ),
        (["render", "--pretrained", "FetchPush", "--out", "a.jpg"], "--out must end in"),
        (
            ["render", "--pretrained", "FetchPush", "--out", "a.png", "--episodes", "2"],
            "--episodes applies to a video",
        ),
    ],
)
def test_cli_video_options_are_checked_first(argv, message):
    from jaxher import cli

    with pytest.raises(SystemExit, match=message):
        cli.main(argv)


def _untrained_policy(directory, name: str):
    """A policy directory for env ``name`` with freshly initialised networks (the CLI's
    paths need a policy, not a good one)."""
    from jaxher import pretrained
    from jaxher.networks import make_networks
    from jaxher.normalizer import make_input_normalizer

    env = envs.make(name)
    sizes = (env.observation_size, env.goal_size, env.action_size)
    meta = {
        "env": name,
        "env_options": {},
        "obs_size": sizes[0],
        "goal_size": sizes[1],
        "action_size": sizes[2],
        "hidden_sizes": [8, 8],
        "max_u": 1.0,
        "norm_eps": 0.01,
        "norm_clip": 5.0,
        "clip_obs": 200.0,
    }
    actor, _ = make_networks(*sizes, hidden_sizes=(8, 8)).init(jax.random.key(0))
    stats = make_input_normalizer(sizes[0], sizes[1]).init()
    return pretrained.save(directory, actor, stats, meta)


def test_cli_video_and_picture_of_a_point_policy(tmp_path, capsys):
    from jaxher import cli

    policy = str(_untrained_policy(tmp_path / "policy", "PointReach"))
    video = tmp_path / "reach.mp4"
    argv = ["eval", "--pretrained", policy, "--video", str(video), "--video-envs", "3"]
    assert cli.main([*argv, "--episodes", "2", "--size", "32", "--compile-cache", "none"]) == 0
    frames, fps = _frames(video)
    assert fps == 10  # the Point envs have no step time: 10 frames a second
    assert len(frames) == 2 * (envs.make("PointReach").episode_length + 1)  # reset + steps
    assert frames[0].shape == (64, 64, 3)  # 3 tiles of 32 x 32 in 2 columns, 2 rows
    assert "2 episode(s) x 3 env(s) of PointReach" in capsys.readouterr().out
    picture = tmp_path / "start.png"
    argv = ["render", "--pretrained", policy, "--out", str(picture), "--video-envs", "1"]
    assert cli.main([*argv, "--compile-cache", "none"]) == 0
    import imageio.v2 as imageio

    assert imageio.imread(picture).shape == (480, 480, 3)


@pytest.mark.slow  # compiles a FetchReach episode of MJX steps (minutes on a CPU)
def test_cli_video_of_a_fetch_policy(gl, tmp_path):
    from jaxher import cli

    policy = str(_untrained_policy(tmp_path / "policy", "FetchReach"))
    video = tmp_path / "reach.mp4"
    assert (
        cli.main(["eval", "--pretrained", policy, "--video", str(video), "--video-envs", "2"]) == 0
    )
    frames, fps = _frames(video)
    assert fps == 25  # real time: a FetchReach step is 0.04 s
    assert len(frames) == 51 and frames[0].shape == (240, 480, 3)
    assert np.std(frames[-1]) > 20


def test_jaco_is_drawn_with_its_goal_marker(gl):
    env = envs.make("JacoPickAndPlace")
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = env._home
    mujoco.mj_kinematics(m, d)
    data = mjx.put_data(m, d)  # the home pose; no MJX program to compile
    goal = np.array([0.45, 0.2, 0.105])

    def state(g):
        obs = {"observation": np.zeros(39), "achieved_goal": d.qpos[:3], "desired_goal": g}
        return State(data, obs, 0.0, 0.0, {}, {})

    a = render.render(env, state(goal), width=240, height=240)[0]
    assert a.std() > 20 and _red(a).sum() > 10  # arm, table, ball and the red marker
    b = render.render(env, state(goal + np.array([0.0, -0.15, 0.1])), width=240, height=240)[0]
    changed = np.any(a != b, axis=-1)
    assert 10 < changed.sum() < 0.05 * changed.size  # only the marker moved
    ya, xa = np.argwhere(_red(a) & changed).mean(0)
    yb, xb = np.argwhere(_red(b) & changed).mean(0)
    assert np.hypot(ya - yb, xa - xb) > 3


def test_panda_is_drawn_with_its_goal(gl):
    """PandaReach's goal site and PandaFlip's target cube (the port's mocap) move with the
    goal; the arm, table and cube are drawn from the port's own model."""
    assert render.supported(envs.spec("PandaFlipDense").resolve()) == "panda"
    for name, goals in (
        ("PandaReach", ([0.05, 0.0, 0.15], [-0.1, 0.12, 0.05])),
        ("PandaFlip", ([0.0, 0.0, 0.0, 1.0], [0.3827, 0.0, 0.0, 0.9239])),  # 45 degrees about x
    ):
        env = envs.make(name)
        m = env.mj_model
        d = mujoco.MjData(m)
        d.qpos[:] = env._home
        pictures = []
        for goal in goals:
            if name == "PandaFlip":  # the target cube turned to the goal, w first
                d.mocap_pos[0], d.mocap_quat[0] = [0.0, 0.0, 0.06], np.roll(goal, 1)
            mujoco.mj_kinematics(m, d)
            data = mjx.put_data(m, d)  # the home pose; no MJX program to compile
            obs = {
                "observation": np.zeros(env.observation_size),
                "achieved_goal": np.zeros(env.goal_size),
                "desired_goal": np.asarray(goal),
            }
            pictures.append(
                render.render(env, State(data, obs, 0.0, 0.0, {}, {}), width=240, height=240)[0]
            )
        a, b = pictures
        assert a.std() > 20 and len(np.unique(a.reshape(-1, 3), axis=0)) > 100, name
        changed = np.any(a != b, axis=-1)
        assert 10 < changed.sum() < 0.05 * changed.size, name  # only the goal's marker moved
