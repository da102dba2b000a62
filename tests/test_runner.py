"""jaxher.runner: the one training driver (seeds, budgets, callbacks, resume, run files)."""

from __future__ import annotations

import csv
import json
import os
import pathlib
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxher import cli, presets, runner
from jaxher.train import make_train

TINY = {
    "ddpg.hidden_sizes": (16, 16),
    "replay.capacity": 2000,
    "train.num_envs": 4,
    "train.cycles_per_epoch": 2,
    "train.grad_steps_per_cycle": 2,
    "train.batch_size": 32,
    "train.n_test_episodes": 4,
}
QUIET = {"log": None, "handle_signals": False}


def _plan(epochs=3, seeds=2, **overrides):
    return presets.resolve(
        "PointReach", seeds=seeds, overrides={**TINY, "train.epochs": epochs, **overrides}
    )


def _api_metrics(plan: presets.Plan, epochs: int) -> list[dict[str, np.ndarray]]:
    """The documented Python API: every seed's init and epochs, vmapped, epoch by epoch."""
    trainer = make_train(plan.config)
    k_init, k_run = runner.seed_keys(plan.seeds)
    state = jax.jit(jax.vmap(trainer.init))(k_init)
    run_epoch = jax.jit(jax.vmap(trainer.run_epoch), donate_argnums=0)
    out = []
    for e in range(epochs):
        state, m = run_epoch(state, runner.epoch_keys(k_run, e))
        out.append({k: np.asarray(v) for k, v in jax.device_get(m).items()})
    return out


def _csv(run_dir) -> list[dict[str, str]]:
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        return list(csv.DictReader(f))


def test_cli_seeds_with_a_time_budget_match_the_python_api(tmp_path):
    """`jaxher train --seeds 3 --time-budget 20` (the CPU default, PointReach): each seed's
    metrics are those of the same seeds run through the Python API, bit for bit."""
    run = tmp_path / "run"
    argv = ["train", "--seeds", "3", "--time-budget", "20", "--no-progress", "--run-dir", str(run)]
    assert cli.main(argv) == 0
    rows = _csv(run)
    epochs = int(rows[-1]["epoch"])
    assert epochs >= 1 and len(rows) == 3 * epochs
    plan = runner.read_plan(run)
    assert plan.seeds == (0, 1, 2)
    api = _api_metrics(plan, epochs)
    for row in rows:
        e, i = int(row["epoch"]) - 1, plan.seeds.index(int(row["seed"]))
        for k, v in api[e].items():
            assert float(row[k]) == float(v[i]), (row["epoch"], row["seed"], k)


def test_map_batched_seeds_match_vmapped_seeds():
    """lax.map over seeds (MJX on a CPU) is the same run as vmap over seeds."""
    plan = _plan(epochs=1, seeds=2)
    trainer = make_train(plan.config)
    k_init, k_run = runner.seed_keys(plan.seeds)
    out = {}
    for batching in ("vmap", "map"):
        init = jax.jit(runner.over_seeds(trainer.init, 2, batching))
        epoch = jax.jit(runner.over_seeds(trainer.run_epoch, 2, batching))
        _, m = epoch(init(k_init), runner.epoch_keys(k_run, 0))
        out[batching] = jax.device_get(m)
    for k in out["vmap"]:
        np.testing.assert_allclose(out["map"][k], out["vmap"][k], rtol=1e-5, atol=1e-6)


def test_a_callback_sees_every_epoch_and_can_stop_the_run(tmp_path):
    seen = []

    def early_stop(report: runner.EpochReport):
        seen.append(report)
        return report.epoch == 2

    result = runner.start(_plan(epochs=5), tmp_path / "run", callbacks=[early_stop], **QUIET)
    assert result.status == "callback" and result.epochs_done == 2
    assert [r.epoch for r in seen] == [1, 2] and seen[0].seeds == (0, 1)
    assert seen[0].metrics["test_success_rate"].shape == (2,)
    assert seen[1].median["critic_loss"] == pytest.approx(np.median(seen[1].metrics["critic_loss"]))
    assert seen[1].train_s >= seen[1].epoch_s > 0
    assert sorted(os.listdir(tmp_path / "run" / "checkpoints")) == ["2", "2.digest.json"]
    assert result.state.epoch.tolist() == [2, 2]


def test_resume_extends_the_run_and_repairs_a_partial_metrics_row(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    runner.start(_plan(epochs=3), straight, **QUIET)
    runner.start(_plan(epochs=1), split, checkpoint_every=1, **QUIET)
    # a crash in the middle of writing epoch 2's rows
    with open(split / "metrics.csv", "a") as f:
        f.write("2,0,0.5,")
    with open(split / "metrics.jsonl", "a") as f:
        f.write('{"epoch": 2, "per')
    result = runner.resume(split, epochs=3, **QUIET)
    assert result.status == "done" and result.epochs_done == 3
    untimed = lambda rows: [{k: v for k, v in r.items() if not k.endswith("_s")} for r in rows]
    assert untimed(_csv(split)) == untimed(_csv(straight))
    lines = (split / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == [1, 2, 3]
    assert runner.read_plan(split).config.train.epochs == 3, "the extended epochs are stored"
    summary = json.loads((split / "summary.json").read_text())
    assert [i["start_epoch"] for i in summary["invocations"]] == [0, 1]
    # nothing left to do: no compile, no epoch
    again = runner.resume(split, **QUIET)
    assert again.status == "done" and again.epochs_done == 3


def _tb_steps(directory, tag: str) -> list[int]:
    """The steps of ``tag`` in a TensorBoard directory's event files (TFRecords of Events)."""
    import struct

    from tensorboardX.proto.event_pb2 import Event

    steps = []
    for name in sorted(os.listdir(directory)):
        data = (directory / name).read_bytes()
        at = 0
        while at < len(data):
            (n,) = struct.unpack("<Q", data[at : at + 8])
            event = Event.FromString(data[at + 12 : at + 12 + n])
            at += 12 + n + 4
            steps += [event.step for v in event.summary.value if v.tag == tag]
    return steps


def test_tensorboard_holds_each_epoch_once_after_a_resume(tmp_path):
    run = tmp_path / "run"
    runner.start(_plan(epochs=3, seeds=1), run, checkpoint_every=1, **QUIET)
    store_dir = run / "checkpoints"
    for step in ("3",):  # lose the newest checkpoint: resume replays epoch 3
        import shutil

        shutil.rmtree(store_dir / step)
    runner.resume(run, **QUIET)
    steps = _tb_steps(run / "tb" / "seed-0", "test_success_rate")
    assert steps == [200, 400, 600], steps  # 2 cycles x 4 envs x 25 steps an epoch


def test_start_refuses_a_directory_that_holds_a_run_before_compiling(tmp_path, monkeypatch):
    run = tmp_path / "run"
    runner.start(_plan(epochs=1), run, **QUIET)
    monkeypatch.setattr(runner, "_drive", lambda *a, **k: pytest.fail("went on to build"))
    with pytest.raises(ValueError, match="already holds a run"):
        runner.start(_plan(epochs=1), run, **QUIET)
    with pytest.raises(ValueError, match="target must be a success rate"):
        runner._check_options(None, 2.0, 5, None)
    with pytest.raises(ValueError, match="time_budget must be"):
        runner._check_options(-1, None, 5, None)


def test_a_hand_edited_config_is_named_not_traced(tmp_path):
    run = tmp_path / "run"
    runner.start(_plan(epochs=1), run, **QUIET)
    record = json.loads((run / "config.json").read_text())
    for broken, needle in (
        ({**record, "config": {**record["config"], "train": {**record["config"]["train"],
                                                             "epochz": 3}}}, "train.epochz"),
        ({k: v for k, v in record.items() if k != "seeds"}, "missing 'seeds'"),
    ):  # fmt: skip
        (run / "config.json").write_text(json.dumps(broken))
        with pytest.raises(ValueError, match=needle):
            runner.read_plan(run)
        with pytest.raises(SystemExit, match=needle):
            cli.main(["train", "--resume", str(run)])
    (run / "config.json").write_text("{not json")
    with pytest.raises(SystemExit, match="is not valid JSON"):
        cli.main(["eval", str(run)])


def test_load_restores_the_newest_checkpoint(tmp_path):
    run = tmp_path / "run"
    done = runner.start(_plan(epochs=2), run, **QUIET)
    plan, _, state = runner.load(run)
    assert plan.same_run(_plan(epochs=2)) and state.epoch.tolist() == [2, 2]
    for a, b in zip(jax.tree.leaves(done.state), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_train_the_sharded_run_of_one(tmp_path):
    """`--coordinator` with 2 processes (gloo CPU collectives), 2 shards: the metrics of the
    same 2 shards vmapped in one process, up to the order of the cross-shard sums."""
    tiny = [
        "--num-envs", "4", "--cycles", "2", "--grad-steps", "2", "--batch-size", "32",
        "--set", "ddpg.hidden_sizes=[16,16]", "--set", "train.n_test_episodes=4",
        "--set", "replay.capacity=2000", "--set", "train.shards=2", "--epochs", "2",
        "--no-progress",
    ]  # fmt: skip
    root = pathlib.Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    one, two = tmp_path / "one", tmp_path / "two"
    train = [sys.executable, "-m", "jaxher.cli", "train", *tiny]
    subprocess.run([*train, "--run-dir", str(one)], env=env, check=True, capture_output=True)
    port = _free_port()
    procs = [
        subprocess.Popen(
            [
                *train,
                "--run-dir",
                str(two),
                "--devices",
                "all",
                "--coordinator",
                f"127.0.0.1:{port}",
                "--num-processes",
                "2",
                "--process-id",
                str(i),
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], "\n".join(o[-3000:] for o in outs)
    a, b = _csv(one), _csv(two)
    assert len(a) == len(b) == 2
    for ra, rb in zip(a, b, strict=True):
        for k in ("critic_loss", "actor_loss", "q_mean", "test_success_rate", "buffer_size"):
            assert float(ra[k]) == pytest.approx(float(rb[k]), rel=1e-3, abs=1e-4), k
    assert sorted(os.listdir(two / "checkpoints")) == ["2", "2.digest.json"]


def test_warps_first_launch_runs_beside_the_epoch_compile(tmp_path, monkeypatch):
    """On MuJoCo Warp the first batched reset + step (Warp's kernel builds) runs in a thread
    while the main thread compiles the epoch program; the run and its metrics are as without
    (PointReach standing in for a Warp env: the runner only asks ``env.backend``)."""
    import threading

    from envs.point import PointReach

    plan = _plan(epochs=1)
    ref = runner.start(plan, str(tmp_path / "ref"), **QUIET)
    launches, first = [], runner._first_launch

    def launch(env, worlds, options):
        launches.append((threading.current_thread().name, worlds))
        return first(env, worlds, options)

    monkeypatch.setattr(runner, "_first_launch", launch)
    monkeypatch.setattr(PointReach, "backend", "warp", raising=False)
    said = []
    got = runner.start(plan, str(tmp_path / "warp"), log=said.append, handle_signals=False)
    ((name, worlds),) = launches
    assert name.startswith("jaxher-warp-launch") and worlds == 2 * 4  # 2 seeds x 4 envs
    (call,) = got.summary["invocations"]
    assert call["first_launch_s"] > 0 and call["compile_s"] > 0
    assert any("first launch" in s and "beside the compile" in s for s in said)
    # the run says and records MuJoCo Warp's determinism (off: no warp-lang here, or its
    # default); an env not on Warp records none
    assert any(s.startswith("  MuJoCo Warp: atomics in any order") for s in said), said
    assert call["warp_determinism"] == "off" and got.summary["invocations"][0] is call
    assert json.loads((tmp_path / "warp" / "config.json").read_text())["warp_determinism"] == "off"
    assert ref.summary["invocations"][0]["warp_determinism"] is None
    untimed = lambda rows: [{k: v for k, v in r.items() if not k.endswith("_s")} for r in rows]
    assert untimed(_csv(tmp_path / "warp")) == untimed(_csv(tmp_path / "ref"))
    assert ref.summary["invocations"][0]["first_launch_s"] is None
