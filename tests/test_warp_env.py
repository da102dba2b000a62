"""The Fetch ports on MuJoCo Warp (``impl="warp"``, :mod:`envs.impl`): option checks and the
batched state selection (always), and (slow, where warp-lang is installed) the port against
gymnasium-robotics and against itself on MJX's JAX implementation."""

from __future__ import annotations

import functools
import os
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import base as env_base
from envs import impl as mjx_impl
from envs import reference
from envs.fetch import base as fetch_base
from envs.hand import base as hand_base


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"impl": "cuda"}, "impl must be one of 'jax', 'warp', got 'cuda'"),
        ({"naconmax": 64}, "need impl='warp'; got naconmax=64, njmax=None with impl='jax'"),
        ({"njmax": 64}, "need impl='warp'"),
        ({"impl": "warp"}, "impl='warp' needs naconmax"),
        ({"impl": "warp", "naconmax": 0}, "naconmax must be an int >= 1, got 0"),
        ({"impl": "warp", "naconmax": 64, "njmax": 2.5}, "njmax must be an int >= 1, got 2.5"),
    ],
)
@pytest.mark.parametrize("name", ["FetchPush", "HandManipulateBlock"])
def test_bad_impl_options_are_refused_when_the_config_is_made(name, overrides, match):
    with pytest.raises(ValueError, match=match):
        envs.make_config(name, **overrides)


def test_warp_without_warp_lang_is_refused_with_the_install_command(monkeypatch):
    from mujoco.mjx import warp as mjx_warp

    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    with pytest.raises(ValueError, match=r"needs warp-lang: pip install -e '\.\[warp\]'"):
        envs.make_config("FetchPush", impl="warp", naconmax=64)


def test_select_envs_picks_per_env_and_leaves_shared_buffers_to_the_new_state():
    rng = np.random.default_rng(0)
    n = 3
    new = {"qpos": rng.normal(size=(n, 5)), "flag": rng.normal(size=(n,)),
           "contact_pool": rng.normal(size=(7, 2)), "nacon": np.array([4])}  # fmt: skip
    new = jax.tree.map(lambda x: x.astype(np.float32), new)  # jit keeps float32
    old = jax.tree.map(lambda x: x + 100.0, new)
    keep = np.array([True, False, True])
    got = jax.jit(env_base.select_envs)(jnp.asarray(keep), new, old)
    for key in ("qpos", "flag"):  # brute force, env by env
        want = np.stack([new[key][i] if keep[i] else old[key][i] for i in range(n)])
        np.testing.assert_array_equal(got[key], want)
    np.testing.assert_array_equal(got["contact_pool"], new["contact_pool"])
    np.testing.assert_array_equal(got["nacon"], new["nacon"])


def test_naconmax_is_filled_from_the_worlds_stepped_together():
    per_world = fetch_base.WARP_CONTACTS_PER_WORLD
    got = mjx_impl.with_naconmax("FetchPush", {"impl": "warp", "physics": "fast"}, 6)
    assert got == {"impl": "warp", "physics": "fast", "naconmax": 6 * per_world}
    kept = {"impl": "warp", "naconmax": 5}
    assert mjx_impl.with_naconmax("FetchPush", kept, 6) == kept  # the user's value wins
    assert mjx_impl.with_naconmax("FetchPush", {"physics": "fast"}, 6) == {"physics": "fast"}
    assert mjx_impl.with_naconmax("PointReach", {"impl": "warp"}, 6) == {"impl": "warp"}
    hand = mjx_impl.with_naconmax("HandManipulateEggFull", {"impl": "warp"}, 6)
    assert hand == {"impl": "warp", "naconmax": 6 * hand_base.WARP_CONTACTS_PER_WORLD}


def test_warp_envs_batch_by_vmap_and_jax_data_never_overflows():
    assert env_base.default_batching(types.SimpleNamespace(backend="warp")) == "vmap"
    no_flag = mjx_impl.overflow(types.SimpleNamespace(_impl=object()))  # MJX JAX's Data
    assert no_flag.shape == () and not bool(no_flag)
    flagged = mjx_impl.overflow(types.SimpleNamespace(_impl=types.SimpleNamespace(overflow=2)))
    assert bool(flagged)


# --- on MuJoCo Warp (warp-lang installed; a CPU runs Warp's CPU kernels) -------------------

TASKS = ("FetchPush", "FetchPickAndPlace")


def _needs_warp():
    pytest.importorskip("warp")


@functools.cache
def _jitted(name: str, impl: str):
    options = (
        {"impl": "warp", "naconmax": fetch_base.WARP_CONTACTS_PER_WORLD} if impl == "warp" else {}
    )
    env = envs.make(name, physics="fast", **options)
    from_state = jax.jit(env.state_at)
    return env, from_state, jax.jit(env.step)


@pytest.mark.slow
@pytest.mark.parametrize("name", TASKS)
def test_warp_follows_gymnasium_robotics_at_least_as_closely_as_mjx_jax(name):
    import gymnasium as gym
    import gymnasium_robotics

    _needs_warp()
    gym.register_envs(gymnasium_robotics)
    err = {}
    for impl in ("warp", "jax"):
        env, from_state, step = _jitted(name, impl)
        ref = gym.make(name + "-v4")
        grip = obj = 0.0
        for state, ref_obs, _, _ in reference.lockstep(ref, env, step, 6, from_state=from_state):
            got, want = np.asarray(state.obs["observation"]), ref_obs["observation"]
            grip = max(grip, np.abs(got[:3] - want[:3]).max())
            obj = max(obj, np.abs(got[3:6] - want[3:6]).max())
            assert not bool(state.info.get("physics_overflow", False))
        err[impl] = grip, obj
    # Measured on a CPU, fast preset: PickAndPlace grip 3.7e-5 m (Warp) vs 1.5e-3 (JAX); Push
    # 1.6e-3 vs 1.8e-3, where the pinned fingers (a port edit) dominate both.
    (w_grip, w_obj), (j_grip, _) = err["warp"], err["jax"]
    assert w_grip <= j_grip * 1.05 and w_obj < 1e-6, err
    if name == "FetchPickAndPlace":
        assert w_grip < 2e-4, err


@pytest.mark.slow
def test_warp_rollouts_batch_and_report_overflow():
    from jaxher import acting

    _needs_warp()
    n, steps = 3, 4
    env = envs.make("FetchPush", physics="fast", impl="warp", naconmax=32 * n)
    tight = envs.make("FetchPush", physics="fast", impl="warp", naconmax=n, njmax=8)

    def act(key, obs, goal):
        return jax.random.uniform(key, (n, 4), minval=-1.0, maxval=1.0)

    def run(e):
        reset, step = jax.jit(jax.vmap(e.reset)), jax.jit(jax.vmap(e.step))
        state = reset(jax.random.split(jax.random.key(0), n))
        for i in range(steps):
            state = step(state, act(jax.random.key(i), None, None))
        return state

    roomy, cramped = run(env), run(tight)
    assert not roomy.info["physics_overflow"].any()
    assert cramped.info["physics_overflow"].all()  # 8 rows cannot hold the arm's weld
    for e, fine in ((env, True), (tight, False)):
        episodes, info = jax.jit(lambda k, e=e: acting.rollout(e, act, k, n, steps, "vmap"))(
            jax.random.key(1)
        )
        assert episodes.obs.shape == (n, steps + 1, env.observation_size)
        assert np.isfinite(np.asarray(episodes.obs)).all()
        # an overflowing rollout's episodes are invalid, and the reason is reported
        assert bool(info.valid.all()) == fine and bool(info.overflow.any()) != fine


@pytest.mark.slow
@pytest.mark.parametrize("name", TASKS)
def test_warp_scripted_success_matches_gymnasium_robotics(name):
    """The closed-loop check that decides a preset's contact fidelity (``test_fetch``), on
    Warp: 100 episodes of ``envs.fetch.scripted``, batched, against 100 in gymnasium-robotics
    (two-proportion test, alpha 1e-3)."""
    import gymnasium as gym
    import gymnasium_robotics
    from scipy import stats

    from envs.fetch import scripted

    _needs_warp()
    gym.register_envs(gymnasium_robotics)
    episodes = 100
    ref, p_ref = gym.make(name + "-v4").unwrapped, 0.0
    for seed in range(episodes):
        obs, _ = ref.reset(seed=10_000 + seed)
        for _ in range(50):
            obs, _, _, _, info = ref.step(scripted.policy(name, obs))
        p_ref += info["is_success"] / episodes
    per_world = fetch_base.WARP_CONTACTS_PER_WORLD
    env = envs.make(name, physics="fast", impl="warp", naconmax=per_world * episodes)
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.key(10_000), episodes))
    for _ in range(50):
        obs = jax.tree.map(np.asarray, state.obs)
        actions = np.stack(
            [scripted.policy(name, {k: v[i] for k, v in obs.items()}) for i in range(episodes)]
        )
        state = step(state, jnp.asarray(actions, jnp.float32))
    assert not state.info["physics_overflow"].any()
    p_ours = float(state.info["is_success"].mean())
    print(f"{name} on Warp: scripted success reference {p_ref:.2f}, port {p_ours:.2f}")
    assert p_ref > 0.5
    table = np.array([[p_ref, 1 - p_ref], [p_ours, 1 - p_ours]]) * episodes
    if np.all(table.sum(0) > 0):
        assert stats.chi2_contingency(table)[1] > 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("name", ["FetchPush", "HandManipulateBlockRotateXYZ"])
def test_training_on_warp_vmapped_over_seeds_runs_and_counts_no_overflow(name):
    from jaxher.config import Config, with_overrides
    from jaxher.train import make_train

    _needs_warp()
    seeds, worlds = 2, 4  # num_envs = n_test_episodes = 4; seeds vmapped: one Warp call
    cfg = with_overrides(Config(), {
        "train.env": name, "ddpg.hidden_sizes": (16, 16), "replay.capacity": 400,
        "train.num_envs": worlds, "train.n_test_episodes": worlds, "train.cycles_per_epoch": 1,
        "train.grad_steps_per_cycle": 2, "train.batch_size": 16, "train.epochs": 1,
    })  # fmt: skip
    options = mjx_impl.with_naconmax(name, {"physics": "fast", "impl": "warp"}, seeds * worlds)
    trainer = make_train(cfg, envs.make(name, **options))
    _, metrics = jax.jit(jax.vmap(trainer.train))(jax.random.split(jax.random.key(0), seeds))
    assert metrics["physics_overflow"].shape == (seeds, 1)
    assert not metrics["physics_overflow"].any() and not metrics["nonfinite_resets"].any()
    assert (metrics["buffer_size"] == worlds).all()
    # the seeds differ (their rollouts are their own, though one Warp call steps them all)
    assert float(metrics["critic_loss"][0, 0]) != float(metrics["critic_loss"][1, 0])


# --- the Hand tasks on Warp --------------------------------------------------------------

HAND_TASKS = {  # name: (its gymnasium-robotics id, object m / joints rad after 7 steps)
    # Measured on a CPU, fast preset, 7 random actions from a reference reset, max over the
    # steps, against the port in C MuJoCo (float64) under the same preset: block 1.5e-3 m /
    # 1.5e-2 rad on Warp (MJX JAX 1.6e-3 / 1.5e-2), pen 1.8e-3 / 1.6e-3 (5.5e-4 / 4.6e-4),
    # egg 9.9e-4 / 1.1e-2 (5.9e-3 / 3.8e-2). Bounds: 2-3x the larger of the two.
    "HandManipulateBlockRotateXYZ": ("HandManipulateBlockRotateXYZ-v1", 5e-3, 4e-2),
    "HandManipulatePenRotate": ("HandManipulatePenRotate-v1", 5e-3, 5e-3),
    "HandManipulateEggFull": ("HandManipulateEggFull-v1", 1.5e-2, 8e-2),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(HAND_TASKS))
def test_hand_on_warp_follows_the_port_in_c(name):
    import gymnasium as gym
    import gymnasium_robotics
    import mujoco

    _needs_warp()
    gym.register_envs(gymnasium_robotics)
    gym_id, pos_atol, joint_atol = HAND_TASKS[name]
    env = envs.make(name, physics="fast", impl="warp", naconmax=hand_base.WARP_CONTACTS_PER_WORLD)
    from_state = jax.jit(env.state_at)
    step = jax.jit(env.step)
    ref = gym.make(gym_id).unwrapped
    ref.reset(seed=7)
    qpos, qvel = hand_base.map_state(ref.model, ref.data.qpos, ref.data.qvel, env.mj_model)
    state = from_state(qpos, qvel, jnp.asarray(ref.goal, jnp.float32))
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[:], data.qvel[:] = qpos, qvel
    lo, hi = m.actuator_ctrlrange.T
    obj = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object:joint")]
    joints = env._robot_qadr
    errors = []
    for action in np.random.default_rng(7).uniform(-1, 1, size=(7, 20)).astype(np.float32):
        state = step(state, jnp.asarray(action))
        data.ctrl[:] = np.clip((hi + lo) / 2 + action * (hi - lo) / 2, lo, hi)
        mujoco.mj_step(m, data, nstep=env.config.n_substeps)
        q = np.asarray(state.pipeline_state.qpos)
        pos_error = np.abs(q[obj : obj + 3] - data.qpos[obj : obj + 3]).max()
        errors.append((pos_error, np.abs(q[joints] - data.qpos[joints]).max()))
        assert not bool(state.info["physics_overflow"])
    errors = np.array(errors)
    print(f"{name} on Warp vs the port in C, per step (object m, joints rad):\n{errors}")
    assert errors[:, 0].max() <= pos_atol and errors[:, 1].max() <= joint_atol, errors


@pytest.mark.slow
def test_hand_resets_batch_on_warp_and_equal_the_integration_state_of_a_settle():
    """The batched reset (settle attempts in a vmapped while_loop, which leaked tracers while
    it carried Warp's whole Data) runs, and its state is the accepted attempt's settle."""
    _needs_warp()
    n = 3
    env = envs.make(
        "HandManipulateBlockRotateXYZ", physics="fast", impl="warp",
        naconmax=hand_base.WARP_CONTACTS_PER_WORLD * n,
    )  # fmt: skip
    keys = jax.random.split(jax.random.key(7), n)
    state = jax.jit(jax.vmap(env.reset))(keys)
    assert not state.info["physics_overflow"].any()
    assert np.isfinite(np.asarray(state.obs["observation"])).all()
    z = np.asarray(state.pipeline_state.site_xpos[:, env._object_site, 2])
    assert (z > 0.04).all()  # accepted: the object rests on the palm
    first_attempt = jax.vmap(lambda k: jax.random.fold_in(jax.random.split(k)[0], 0))(keys)
    # one program, as in reset (an eager pose sample rounds differently)
    settled = jax.jit(jax.vmap(lambda k: env.settle(env.sample_object_qpos(k))))(first_attempt)
    # attempt 0 is accepted (z above), so the reset's state is that settle's, bit for bit
    for field in ("qpos", "qvel", "qacc_warmstart", "ctrl", "time"):
        np.testing.assert_array_equal(
            getattr(state.pipeline_state, field), getattr(settled, field), err_msg=field
        )


def test_warp_determinism_modes_are_checked_and_need_warp_lang(monkeypatch):
    from mujoco.mjx import warp as mjx_warp

    with pytest.raises(ValueError, match=r"one of 'off', 'run-to-run', 'gpu-to-gpu', got 'on'"):
        mjx_impl.set_warp_determinism("on")
    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    assert mjx_impl.warp_determinism() == "off"
    assert mjx_impl.set_warp_determinism("off") == "off"  # nothing to turn off
    says = r"'run-to-run' needs warp-lang >= 1\.15 \(not installed\): pip install 'warp-lang>=1"
    with pytest.raises(ValueError, match=says):
        mjx_impl.set_warp_determinism("run-to-run")
    with pytest.raises(ValueError, match=says):  # the check alone, nothing set
        mjx_impl.check_warp_determinism("run-to-run")
    mjx_impl.check_warp_determinism("off")


def test_a_model_with_sensor_kernels_left_out_is_refused_under_warp_determinism(monkeypatch):
    """Touch, tactile and contact sensors and energy run MuJoCo Warp's sensor kernels, which
    the deterministic mode leaves out; the ports' models have none of them."""
    import mujoco

    xml = """<mujoco><worldbody><body><joint/><geom size=".1"/><site name="s"/></body>
      </worldbody><sensor>{}</sensor></mujoco>"""
    touch = mujoco.MjModel.from_xml_string(xml.format('<touch site="s"/>'))
    energy = mujoco.MjModel.from_xml_string(xml.format('<framepos objtype="site" objname="s"/>'))
    energy.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    plain = mujoco.MjModel.from_xml_string(xml.format('<framepos objtype="site" objname="s"/>'))
    monkeypatch.setattr(mjx_impl, "warp_determinism", lambda: "run-to-run")
    for m, says in [(touch, r"needs \(mjSENS_TOUCH\)"), (energy, r"needs \(energy\)")]:
        with pytest.raises(ValueError, match=says):
            mjx_impl.impl_model(m, "warp")
    assert mjx_impl.impl_model(plain, "warp") is not plain  # a copy, accepted
    assert mjx_impl.impl_model(touch, "jax") is touch  # MJX's JAX code: not concerned
    for name in [n for n in envs.registered() if not n.startswith("Point")]:
        mjx_impl._check_covered(envs.make(name).mj_model)


_DETERMINISM_CHILD = """
import json, sys
import jax, jax.numpy as jnp, numpy as np
import envs
from envs import impl
from warp._src import context

def qpos(name, n=4, steps=6):
    env = envs.make(name, impl="warp", naconmax=n * 64)
    a = jax.random.uniform(jax.random.key(1), (steps, env.action_size), minval=-1, maxval=1)
    def body(s, x):
        s = jax.vmap(env.step)(s, jnp.broadcast_to(x, (n, env.action_size)))
        return s, s.pipeline_state.qpos
    run = jax.jit(lambda k: jax.lax.scan(body, jax.vmap(env.reset)(k), a)[1])
    return np.asarray(run(jax.random.split(jax.random.key(0), n)))

out = {}
for name in sys.argv[1:]:
    off = qpos(name)
    before = impl.set_warp_determinism("run-to-run")
    modes = {k: int(m.options["deterministic"]) for k, m in context.user_modules.items()}
    det = qpos(name)
    impl.set_warp_determinism(before)
    out[name] = {"diff": float(np.abs(off - det).max()), "before": before,
                 "now": impl.warp_determinism(), "modes": modes}
print("RESULT " + json.dumps(out))
"""


@pytest.mark.slow
def test_warp_determinism_rebuilds_the_kernels_and_steps_the_same_physics_on_a_cpu():
    """Warp's deterministic mode on every MuJoCo Warp module but the sensors' (a fresh
    process: the mode is process-wide): the kernels rebuild under it and, Warp's CPU kernels
    being serial, step the ports bit for bit as without it (Warp kernel builds: minutes)."""
    import json
    import subprocess
    import sys

    warp = pytest.importorskip("warp")
    if not hasattr(warp, "DeterministicMode"):
        pytest.skip(f"warp-lang {warp.__version__} has no deterministic mode (1.15 and later)")
    tasks = ["FetchPush", "HandManipulateBlockRotateXYZ", "PandaPickAndPlace"]
    proc = subprocess.run(
        [sys.executable, "-c", _DETERMINISM_CHILD, *tasks],
        capture_output=True, text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )  # fmt: skip
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
    assert line, proc.stderr[-3000:]
    got = json.loads(line[0][len("RESULT ") :])
    for name in tasks:
        r = got[name]
        assert r["diff"] == 0.0 and (r["before"], r["now"]) == ("off", "off"), (name, r)
        sensor = "mujoco.mjx.third_party.mujoco_warp._src.sensor"
        mujoco_warp = {k: v for k, v in r["modes"].items() if "mujoco_warp" in k}
        assert mujoco_warp[sensor] == 0
        assert all(v == 1 for k, v in mujoco_warp.items() if k != sensor), mujoco_warp
