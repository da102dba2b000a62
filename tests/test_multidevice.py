"""Data-parallel training over devices (train.shards, make_train's devices, --devices).

The multi-device runs need 4 fake CPU devices, which XLA fixes when JAX initialises: they
run once, in one subprocess (tests/multidevice_run.py), and the tests here check what it
wrote. The rest (validation, the unsharded path) runs in this process on one device.
"""

from __future__ import annotations

import csv
import functools
import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from envs.point import PointReach
from jaxher import cli, train
from jaxher.config import Config, with_overrides
from jaxher.train import METRICS, make_train

HELPER = pathlib.Path(__file__).with_name("multidevice_run.py")
# float32 training on 1, 2 or 4 devices differs only in the order of the cross-shard sums
RTOL, ATOL = 1e-3, 1e-4


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("multidevice")
    root = pathlib.Path(__file__).resolve().parents[1]
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])
    )
    proc = subprocess.run(
        [sys.executable, str(HELPER), str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-8000:]
    return out, json.loads((out / "result.json").read_text())


def _assert_states_close(a_path, b_path, *, exact=False):
    a, b = np.load(a_path), np.load(b_path)
    assert a.files == b.files
    for name in a.files:
        x, y = a[name], b[name]
        assert x.shape == y.shape, name
        if exact or not np.issubdtype(x.dtype, np.floating):
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            np.testing.assert_allclose(x, y, rtol=RTOL, atol=ATOL, err_msg=name)


def _assert_metrics_close(a, b):
    assert set(a) == set(b) == set(METRICS)
    for k in METRICS:
        np.testing.assert_allclose(float(a[k]), float(b[k]), rtol=RTOL, atol=ATOL, err_msg=k)


@pytest.mark.parametrize("devices", [4, 2])
def test_sharded_run_on_devices_matches_one_device(runs, devices):
    """S = 4 shards on 4 or 2 devices == the same 4 shards vmapped on one device."""
    out, result = runs
    assert result["local_device_count"] == 4
    one, many = result["runs"]["1"], result["runs"][str(devices)]
    _assert_states_close(out / "state-1.npz", out / f"state-{devices}.npz")
    for m1, md in zip(one["metrics"], many["metrics"], strict=True):
        _assert_metrics_close(m1, md)
    # the integer counters are exact: 2 epochs x 2 cycles x 4 envs (of 25 steps)
    last = many["metrics"][-1]
    assert (last["episodes"], last["env_steps"], last["grad_steps"]) == (16, 400, 8)
    assert last["buffer_size"] == 16 and last["epoch"] == 2
    # buffer rows split over the devices, parameters copied on each
    assert many["buffer_shape"] == [4, 20, 26, 2] and many["buffer_devices"] == devices
    assert many["buffer_spec"] == "P('devices',)"
    assert many["params_devices"] == devices and many["params_spec"] == "P()"


def test_sharded_epoch_is_traced_once(runs):
    _, result = runs
    for d in ("1", "2", "4"):  # two epochs, then the resumed epoch on the restored state
        assert result["runs"][d]["traces"] == 1
        if d != "1":
            assert result["resumed"][d]["traces"] == 1


def test_checkpoint_of_sharded_state_resumes_like_uninterrupted(runs):
    """Saved after epoch 1 on 4 devices; restored on 4 (bit-identical) and on 2 devices."""
    out, result = runs
    _assert_states_close(out / "resumed-4.npz", out / "state-4.npz", exact=True)
    _assert_states_close(out / "resumed-2.npz", out / "state-2.npz")
    for d in ("4", "2"):
        assert result["resumed"][d]["restored_buffer_devices"] == int(d)
        _assert_metrics_close(result["resumed"][d]["metrics"], result["runs"][d]["metrics"][-1])


def test_seeds_vmap_over_a_multi_device_run(runs):
    """jit(vmap(train)) over 2 seeds on 2 devices; seed 0 is the epoch loop's run."""
    _, result = runs
    seeds = result["vmapped_seeds"]
    loop = result["runs"]["2"]["metrics"]
    assert np.asarray(seeds["critic_loss"]).shape == (2, 2)
    for e in range(2):
        _assert_metrics_close({k: v[0][e] for k, v in seeds.items()}, loop[e])
    assert seeds["critic_loss"][0][1] != seeds["critic_loss"][1][1]


def test_cli_devices_flag_trains_resumes_on_other_devices_and_evaluates(runs):
    _, result = runs
    c = result["cli"]
    assert c["codes"] == [0, 0, 0, 0]
    assert c["config"]["shards"] == 4, "--devices 4 defaults train.shards to 4"

    def rows(run_dir):
        with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
            return [
                {k: float(v) for k, v in r.items() if k not in ("epoch_s", "train_s", "seed")}
                for r in csv.DictReader(f)
            ]

    straight, split = rows(c["straight"]), rows(c["split"])
    assert len(straight) == len(split) == 2
    for a, b in zip(straight, split, strict=True):  # epoch 2 of split ran on 2 devices
        _assert_metrics_close(a, b)
    # the CLI runs are the API runs' config: the same numbers
    _assert_metrics_close(straight[-1], result["runs"]["4"]["metrics"][-1])
    assert c["eval"]["episodes"] == 3 and c["eval"]["epoch"] == 2


def test_bad_device_counts_are_refused_naming_the_values(runs):
    _, result = runs
    e = result["errors"]
    assert (
        "devices = 5" in e["api_too_many"] and "jax.local_device_count() = 4" in e["api_too_many"]
    )
    assert "train.shards = 4 is not divisible by the number of devices 3" in e["api_not_dividing"]
    assert (
        "--devices 5" in e["cli_too_many"] and "jax.local_device_count() = 4" in e["cli_too_many"]
    )
    assert "got '0'" in e["cli_zero"] and "got 'some'" in e["cli_word"]
    assert "train.num_envs = 4 is not divisible by train.shards = 3" in e["cli_envs_not_dividing"]
    assert (
        "train.shards = 2 is not divisible by the number of devices 4"
        in (e["cli_shards_not_dividing"])
    )


# --- in this process (one device) -----------------------------------------------------------
TINY = {
    "ddpg.hidden_sizes": (16, 16),
    "replay.capacity": 200,
    "train.num_envs": 4,
    "train.batch_size": 32,
    "train.n_test_episodes": 4,
}


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"train.shards": 0}, r"train.shards must be a positive int, got 0"),
        ({"train.shards": 3}, r"train.num_envs = 4 is not divisible by train.shards = 3"),
        (
            {"train.shards": 2, "train.batch_size": 33},
            r"train.batch_size = 33 is not divisible by train.shards = 2; .*= 34\)",
        ),
        (
            {"train.shards": 2, "train.n_test_episodes": 5},
            r"train.n_test_episodes = 5 is not divisible by train.shards = 2",
        ),
    ],
)
def test_shards_must_divide_the_global_sizes(overrides, message):
    with pytest.raises(ValueError, match=message):
        with_overrides(Config(), {**TINY, **overrides})


def test_make_train_refuses_buffer_and_devices_that_do_not_fit():
    env = PointReach(PointReach.Config(episode_length=5))
    odd = with_overrides(Config(), {**TINY, "train.shards": 4, "replay.capacity": 90})
    with pytest.raises(ValueError, match=r"holds 18 episodes of 5 steps, not divisible by "):
        make_train(odd, env)
    cfg = with_overrides(Config(), {**TINY, "train.shards": 2})
    n = jax.local_device_count()
    with pytest.raises(ValueError, match=rf"devices = {n + 1}: .*local_device_count\(\) = {n}"):
        make_train(cfg, env, devices=n + 1)
    with pytest.raises(ValueError, match=r"devices = 0"):
        make_train(cfg, env, devices=0)


def test_one_shard_on_one_device_is_the_plain_program():
    trainer = make_train(with_overrides(Config(), TINY), PointReach(PointReach.Config()))
    assert trainer.shardings is None
    for fn, impl in ((trainer.run_epoch, train._run_epoch), (trainer.init, train._init)):
        assert isinstance(fn, functools.partial) and fn.func is impl
    shapes = jax.eval_shape(trainer.init, jax.random.key(0))
    assert shapes.buffer.episodes.obs.shape == (8, 26, 2), "no shard axis"


def test_cli_devices_beyond_the_local_ones_are_refused(tmp_path):
    n = jax.local_device_count()
    with pytest.raises(SystemExit, match=rf"--devices {n + 1} but jax.local_device_count\(\)"):
        cli.main(["train", "--devices", str(n + 1), "--run-dir", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()


def test_preset_sizes_round_up_to_the_shards():
    from jaxher import presets

    t = presets.resolve("FetchPush", preset="reference", backend="gpu", devices=4).config.train
    assert (t.num_envs, t.n_test_episodes, t.batch_size, t.shards) == (40, 192, 4864, 4)
    one = presets.resolve("FetchPush", preset="reference", backend="gpu").config.train
    assert (one.num_envs, one.n_test_episodes, one.shards) == (38, 190, 1)
