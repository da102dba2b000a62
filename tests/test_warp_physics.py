"""benchmarks/warp_physics.py: its input checks (before anything is built), its C MuJoCo
reference, and (slow, where warp-lang is installed) the agreement it reports."""

from __future__ import annotations

import types

import jax
import mujoco
import numpy as np
import pytest

from benchmarks import warp_physics

FALLING_BOX = """
<mujoco><option timestep="0.002"/>
  <worldbody><geom type="plane" size="1 1 0.1"/>
    <body pos="0 0 0.3"><freejoint/><geom type="box" size="0.05 0.05 0.05"/></body>
  </worldbody>
</mujoco>
"""


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--tasks", "FetchPsh"], "unknown env 'FetchPsh'"),
        (["--tasks", "PointReach"], "not an MJX port"),
        (["--physics", "fastest"], "--physics 'fastest'"),
        (["--sizes", "0"], "--sizes must be >= 1"),
        (["--sizes", "2", "--check-worlds", "4"], "--check-worlds (4) must be <= the smallest"),
        (["--budget", "0"], "--budget must be > 0"),
        (["--warp-box-box", "gjk"], "invalid choice: 'gjk'"),
    ],
)
def test_bad_arguments_are_refused_before_anything_is_built(argv, message, capsys):
    with pytest.raises(SystemExit) as err:
        warp_physics._args(argv)
    assert err.value.code == 2 and message in capsys.readouterr().err


def test_the_c_reference_steps_each_world_from_its_own_state_and_counts_contacts():
    m = mujoco.MjModel.from_xml_string(FALLING_BOX)
    d = mujoco.MjData(m)
    states = {f: np.stack([getattr(d, f).copy()] * 2) for f in warp_physics.STATE_FIELDS}
    states["qpos"][1, 2] = 0.049  # world 1 starts resting on the plane: 4 contacts
    ref = warp_physics.c_reference(m, states, worlds=2, env_steps=3, substeps=5)
    for w in range(2):  # brute force: the same 15 steps by hand
        d = mujoco.MjData(m)
        d.qpos[:] = states["qpos"][w]
        for _ in range(15):
            mujoco.mj_step(m, d)
        np.testing.assert_array_equal(ref["qpos"][w], d.qpos)
    assert ref["qpos"][0, 2] < 0.3 and ref["max_ncon"] == 4 and ref["max_nefc"] > 0
    assert ref["object_touch_steps"] is None  # no geom object0 / body table0 in this model


def test_the_scripted_push_states_drive_the_first_worlds_and_hold_the_rest():
    from typing import NamedTuple

    from envs.fetch import scripted

    class Fake(NamedTuple):  # a batch of 3 worlds; the step moves the grip by the action
        obs: dict
        pipeline_state: types.SimpleNamespace

    rng = np.random.default_rng(0)
    obs = rng.uniform(0.5, 1.0, (3, 25)).astype(np.float32)
    sent = []

    def step(state, actions):
        sent.append(np.asarray(actions))
        o = state.obs["observation"].at[:, :3].add(0.05 * actions[:, :3])
        fields = {f: np.asarray(o) for f in warp_physics.STATE_FIELDS}
        return Fake({"observation": o, "achieved_goal": o[:, 3:6]}, types.SimpleNamespace(**fields))

    o = jax.numpy.asarray(obs)
    state = Fake({"observation": o, "achieved_goal": o[:, 3:6]}, None)
    env = types.SimpleNamespace(action_size=4)
    out, picked = warp_physics.pushing_states(env, "FetchPush", state, step, worlds=2, env_steps=3)
    assert len(sent) == 3 and set(out) == set(warp_physics.STATE_FIELDS) and picked == [None] * 2
    goal = obs[:2, 3:6] + [0.12, 0.06, 0.0]  # brute force: the controller by hand
    for w in range(2):
        expect = np.clip(scripted.push({"observation": obs[w], "desired_goal": goal[w]}), -1, 1)
        np.testing.assert_allclose(sent[0][w], expect, rtol=1e-6)
    assert not sent[0][2].any() and not sent[-1][2].any()  # world 2 holds still
    # The fields of the state after the last step: each world's grip moved by its actions.
    moved = obs[:, :3] + 0.05 * sum(a[:, :3] for a in sent)
    np.testing.assert_allclose(out["qpos"][:, :3], moved, rtol=1e-5)

    # With a predicate, each driven world keeps the last step's state at which it held.
    sent.clear()
    touched = lambda one: one["qpos"][0] < 0.8  # a stand-in for a contact
    out, picked = warp_physics.pushing_states(
        env, "FetchPush", state, step, worlds=2, env_steps=3, touching=touched
    )
    grips = [obs[:, :3] + 0.05 * sum(a[:, :3] for a in sent[:t]) for t in (1, 2, 3)]
    for w in range(2):  # brute force: the last t at which world w's grip x is below 0.8
        held = [t for t in (1, 2, 3) if grips[t - 1][w, 0] < 0.8]
        assert picked[w] == (held[-1] if held else None)
        want = grips[held[-1] - 1][w] if held else grips[-1][w]
        np.testing.assert_allclose(out["qpos"][w, :3], want, rtol=1e-5)
    np.testing.assert_allclose(out["qpos"][2, :3], obs[2, :3], rtol=1e-6)  # held still


@pytest.mark.slow
def test_the_scripted_push_states_have_the_fingers_moving_the_block():
    import envs

    env = envs.make("FetchPush", physics="fast")
    # Two worlds (lax.map on a CPU: one MJX compile), one random action from two resets.
    visited, (state, step) = warp_physics.visited_states(env, 2, steps=1)
    touching = warp_physics.object_touches_robot(env.mj_model)
    start, picked = warp_physics.pushing_states(
        env, "FetchPush", state, step, worlds=1, env_steps=40, touching=touching
    )
    assert {f: v.shape for f, v in start.items()} == {f: v.shape for f, v in visited[0].items()}
    obj = env._object_qadr
    moved = np.linalg.norm(
        start["qpos"][:, obj : obj + 2] - visited[0]["qpos"][:, obj : obj + 2], axis=1
    )
    # The controller reached world 0's block and pushed it; world 1 (zero actions) held still.
    assert moved[0] > 0.02 and moved[1] < 1e-3, moved
    assert picked[0] is not None and touching({f: v[0] for f, v in start.items()}), picked
    substeps = env.config.n_substeps
    ref = warp_physics.c_reference(env.mj_model, start, worlds=1, env_steps=1, substeps=substeps)
    # The check's env step starts with a finger on the block in C too, the block on the table
    # (flat: 4 contacts, or tipped onto an edge by the push: 2)
    assert ref["object_touch_steps"][0] > 0, ref["object_touch_steps"]
    import mujoco

    m, (obj, table) = env.mj_model, warp_physics._object_and_table(env.mj_model)
    d = warp_physics._c_data(m, start, 0)
    mujoco.mj_forward(m, d)
    others = [c.geom2 if c.geom1 == obj else c.geom1 for c in d.contact[: d.ncon]
              if obj in (c.geom1, c.geom2)]  # fmt: skip
    assert any(m.geom_bodyid[g] == table for g in others), others
    assert warp_physics._touches(m, d, obj, table)
    assert ref["max_ncon"] >= 3  # at least one table contact and a finger's


@pytest.mark.slow
def test_warp_with_the_primitive_box_collider_follows_c_mujoco(tmp_path):
    pytest.importorskip("warp")
    argv = ["--physics", "fast", "--sizes", "2", "--check-worlds", "2", "--check-steps", "3"]
    argv += ["--budget", "0.1"]
    payload, _ = warp_physics.run([*argv, "--warp-box-box", "primitive", "--out", str(tmp_path)])
    (case,) = payload["results"]
    warp, jax = case["impl"]["warp-primitive"], case["impl"]["jax"]
    assert warp["overflow"] == 0 and warp["finite"] and jax["finite"]
    # Measured on a CPU, 16 worlds x 10 env steps: Warp 7.3e-6, JAX 1.4e-3, Warp by CCD 1.1e-2
    # (float32 against float64; the figure depends on the states, 2e-5 on these)
    assert warp["max_abs_qpos_vs_c"] < 1e-4 and jax["max_abs_qpos_vs_c"] < 1e-2
    # pushing, one env step from states with a finger on the block: Warp 1.3e-2, JAX 6.5e-2
    # on the 16 worlds above
    assert warp["pushing_max_abs_qpos_vs_c"] < 5e-2 and min(case["pushing_block_moved_m"]) > 0.02
