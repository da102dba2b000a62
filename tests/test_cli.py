"""The ``jaxher`` command line: run directories, resume, eval, interrupts, bad input."""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from jaxher import cli

# A run small enough to compile and train in seconds on a CPU.
TINY = [
    "--env",
    "PointReach",
    "--num-envs",
    "4",
    "--cycles",
    "2",
    "--grad-steps",
    "2",
    "--batch-size",
    "32",
    "--set",
    "ddpg.hidden_sizes=[16,16]",
    "--set",
    "train.n_test_episodes=4",
    "--set",
    "replay.capacity=2000",
    "--no-progress",
]
TIMING = {"epoch_s", "train_s"}


def _rows(run_dir):
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        return list(csv.DictReader(f))


def _untimed(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_train_writes_run_directory_and_resume_matches_uninterrupted(tmp_path):
    straight = tmp_path / "straight"
    assert cli.main(["train", *TINY, "--epochs", "3", "--run-dir", str(straight)]) == 0
    record = json.loads((straight / "config.json").read_text())
    assert record["config"]["train"]["env"] == "PointReach"
    assert record["seeds"] == [0] and record["backend"] == "cpu" and record["preset"] == "cpu"
    assert record["xla_options"] == {}  # conftest's XLA_FLAGS names the options: they win
    assert "jax" in record["versions"]
    assert len(_rows(straight)) == 3
    assert os.listdir(straight / "tb" / "seed-0"), "no TensorBoard events written"
    assert "3" in os.listdir(straight / "checkpoints")

    split = tmp_path / "split"
    assert cli.main(["train", *TINY, "--epochs", "1", "--run-dir", str(split)]) == 0
    assert cli.main(["train", "--resume", str(split), "--epochs", "3", "--no-progress"]) == 0
    assert _untimed(_rows(split)) == _untimed(_rows(straight))

    # eval reads the newest checkpoint and records the result.
    assert cli.main(["eval", str(straight), "--episodes", "8"]) == 0
    result = json.loads((straight / "eval.json").read_text())
    assert result["epoch"] == 3 and result["episodes"] == 8
    assert 0.0 <= result["success_rate"] <= 1.0 and len(result["success_per_seed"]) == 1

    # PointReach is ours: no gymnasium-robotics env to evaluate in (rejected before restoring).
    with pytest.raises(
        SystemExit, match="ports no env of gymnasium-robotics or panda-gym; ported envs: Fetch"
    ):
        cli.main(["eval", str(straight), "--gymnasium"])
    with pytest.raises(SystemExit, match="--physics applies to --gymnasium"):
        cli.main(["eval", str(straight), "--physics", "fast"])


def test_same_seed_same_metrics(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        assert cli.main(["train", *TINY, "--epochs", "2", "--seed", "7", "--run-dir", str(d)]) == 0
    assert _untimed(_rows(a)) == _untimed(_rows(b))


def test_train_and_eval_compile_with_the_cpu_options_when_xla_flags_leave_them(
    tmp_path, monkeypatch, capsys
):
    import jax

    seen, jit = [], jax.jit

    def spy(fun, **kwargs):  # jaxher's own jits: init, the epoch (runner), evaluate (cli)
        if sys._getframe(1).f_globals.get("__name__") in ("jaxher.cli", "jaxher.runner"):
            seen.append(kwargs.get("compiler_options"))
        return jit(fun, **kwargs)

    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    monkeypatch.setattr(jax, "jit", spy)
    run = tmp_path / "options"
    assert cli.main(["train", *TINY, "--epochs", "1", "--run-dir", str(run)]) == 0
    assert cli.main(["eval", str(run), "--episodes", "4"]) == 0
    both = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}
    assert len(seen) >= 3 and all(options == both for options in seen), seen
    assert json.loads((run / "config.json").read_text())["xla_options"] == both
    assert "XLA: fusion emitters off, LLVM -O1 (faster compiles" in capsys.readouterr().out
    assert len(_rows(run)) == 1


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["train", "--env", "NoSuchEnv"], "NoSuchEnv"),
        (["train", "--sampler", "nope"], "nope"),
        (["train", "--set", "ddpg.no_such_key=1"], "ddpg.no_such_key"),
        (["train", "--set", "train.batch_size=-3"], "-3"),
        (["train", "--env-option", "bogus=1"], "bogus"),
        (["train", "--set", "oops"], "KEY=VALUE"),
        (["train", "--preset", "turbo"], "unknown preset 'turbo'; allowed: auto, cpu, fast"),
        (["train", "--seeds", "0"], "--seeds"),
        (["train", "--target", "1.5"], "--target"),
        (["train", "--time-budget", "-1"], "--time-budget"),
        (["train", "--gymnasium-eval", "2"], "ports no env of gymnasium-robotics or panda-gym"),
        (["train", "--num-processes", "2"], "need --coordinator"),
        (["train", "--devices", "two"], "--devices must be 'all' or a positive int"),
        (["train", "--devices", "1", "--set", "train.shards=3"], "train.shards = 3"),
        (["train", "--env", "FetchPush", "--env-option", "impl=cuda"], "impl must be one of"),
        (
            ["train", "--env", "FetchPush", "--env-option", "impl=warp", "--set", "train.shards=2"],
            "impl='warp' runs on one device; got train.shards = 2",
        ),
        (["eval", "/no/such/run"], "not a jaxher run directory"),
        (["train", "--resume", "/no/such/run"], "not a jaxher run directory"),
        (["train", "--sampler", "dtgsh", "--batch-size", "100"], "multiple of k = 64"),
        (["train", "--set", 'train.sampler_options={"replay_k": 2}'], "replay.replay_k"),
        (["train", "--set", "ddpg.hidden_sizes=(64,64)"], "is not valid JSON"),
        (["train", "--warp-deterministic", "on"], "invalid choice: 'on'"),
        (["reproduce", "point-her", "--jobs", "0"], "--jobs: must be a positive int, got '0'"),
    ],
)
def test_bad_input_is_rejected_with_a_clear_message(tmp_path, argv, needle, capsys):
    with pytest.raises(SystemExit) as err:
        cli.main([*argv, *(["--run-dir", str(tmp_path / "r")] if argv[0] == "train" else [])])
    assert needle in str(err.value) + capsys.readouterr().err
    assert not (tmp_path / "r").exists(), "nothing may be written for a rejected command"


@pytest.mark.parametrize(("num_envs", "n_test", "worlds"), [(8, 4, 8), (4, 12, 12)])
def test_warp_contact_pool_covers_the_largest_env_batch(num_envs, n_test, worlds, monkeypatch):
    """naconmax is filled for whichever is more, the cycles' envs or the test episodes."""
    import envs
    from envs.fetch import base as fetch_base

    monkeypatch.setattr(envs, "make_config", lambda *a, **k: None)  # warp-lang need not be here

    from jaxher import presets

    for seeds in (1, 3):  # one batched Warp call steps every seed's envs
        plan = presets.resolve(
            "FetchPush",
            seeds=seeds,
            overrides={"train.num_envs": num_envs, "train.n_test_episodes": n_test},
            env_options={"impl": "warp"},
            backend="cpu",
        )
        t = plan.config.train
        assert (t.num_envs, t.n_test_episodes) == (num_envs, n_test)
        assert plan.env_options["naconmax"] == seeds * worlds * fetch_base.WARP_CONTACTS_PER_WORLD


def test_a_seed_out_of_range_is_an_argument_error(capsys):
    for argv in (["train", "--seed", str(2**64)], ["eval", "run", "--seed", "x"]):
        with pytest.raises(SystemExit) as err:
            cli.main(argv)
        assert err.value.code == 2
        assert "--seed: must be an int in [-2**63, 2**63)" in capsys.readouterr().err


def test_a_run_dir_that_is_a_file_or_holds_other_files_is_refused(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    with pytest.raises(SystemExit, match=r"run directory .*afile is a file, not a directory"):
        cli.main(["train", *TINY, "--run-dir", str(afile)])
    other = tmp_path / "other"
    other.mkdir()
    (other / "metrics.csv").write_text("mine")
    with pytest.raises(SystemExit, match=r"is not empty and holds no jaxher run"):
        cli.main(["train", *TINY, "--run-dir", str(other)])
    with pytest.raises(SystemExit, match=r"cannot be made: .*afile is a file"):
        cli.main(["train", *TINY, "--run-dir", str(afile / "run")])
    assert afile.read_text() == "mine" and os.listdir(other) == ["metrics.csv"]
    assert (other / "metrics.csv").read_text() == "mine"


def test_a_run_killed_before_its_first_checkpoint_starts_again_on_resume(tmp_path):
    """config.json and metrics of epochs never saved (a kill before the first checkpoint):
    resume trains from the seeds' fresh state, eval says there is nothing to evaluate."""
    run = tmp_path / "run"
    straight = tmp_path / "straight"
    assert cli.main(["train", *TINY, "--epochs", "2", "--run-dir", str(straight)]) == 0
    assert cli.main(["train", *TINY, "--epochs", "2", "--run-dir", str(run)]) == 0
    import shutil

    shutil.rmtree(run / "checkpoints")
    with pytest.raises(SystemExit, match=r"no checkpoint in .*checkpoints"):
        cli.main(["eval", str(run)])
    with pytest.raises(SystemExit, match="already holds a run"):
        cli.main(["train", *TINY, "--run-dir", str(run)])
    assert cli.main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert _untimed(_rows(run)) == _untimed(_rows(straight))


def test_a_rejected_epoch_program_leaves_no_run_dir(tmp_path, monkeypatch):
    """The run directory is written once the epoch has compiled: a failure before that
    (here a compile error) leaves nothing that would later pass for a run."""
    import jax

    real_jit = jax.jit

    class Fails:
        def __init__(self, fn, **kw):
            self.lowered = real_jit(fn, **kw)

        def __call__(self, *args):
            return self.lowered(*args)

        def lower(self, *args):
            raise RuntimeError("compile failed")

    monkeypatch.setattr(jax, "jit", Fails)
    run = tmp_path / "run"
    with pytest.raises(RuntimeError, match="compile failed"):
        cli.main(["train", *TINY, "--run-dir", str(run)])
    assert not run.exists()


def test_resume_refuses_config_changes_and_existing_run_dir_is_kept(tmp_path):
    run = tmp_path / "run"
    assert cli.main(["train", *TINY, "--epochs", "1", "--run-dir", str(run)]) == 0
    before = (run / "config.json").read_text()
    with pytest.raises(SystemExit, match="--seed"):
        cli.main(["train", "--resume", str(run), "--seed", "3"])
    with pytest.raises(SystemExit, match=r"may change, got --seeds, --preset$"):
        cli.main(["train", "--resume", str(run), "--seeds", "2", "--preset", "fast"])
    with pytest.raises(SystemExit, match=r"may change, got --env-option$"):
        cli.main(["train", "--resume", str(run), "--env-option", "dense=true"])
    with pytest.raises(SystemExit, match=r"may change, got --run-dir$"):
        cli.main(["train", "--resume", str(run), "--run-dir", str(tmp_path / "elsewhere")])
    with pytest.raises(SystemExit, match="already holds a run"):
        cli.main(["train", *TINY, "--run-dir", str(run)])
    assert (run / "config.json").read_text() == before


def test_nonfinite_loss_stops_without_saving_the_bad_state(tmp_path, monkeypatch, capsys):
    """The loss turns NaN in epoch 3: exit code 3, checkpoints of epochs <= 2 only."""
    import jax.numpy as jnp

    import jaxher.train as train_mod

    real = train_mod.make_train

    def poisoned(cfg, env=None, **kwargs):
        trainer = real(cfg, env, **kwargs)

        def run_epoch(state, key):
            state, metrics = trainer.run_epoch(state, key)
            bad = state.epoch >= 3
            metrics = {
                **metrics,
                "nonfinite_loss": metrics["nonfinite_loss"] | bad,
                "critic_loss": jnp.where(bad, jnp.nan, metrics["critic_loss"]),
            }
            return state, metrics

        return trainer._replace(run_epoch=run_epoch)

    monkeypatch.setattr(train_mod, "make_train", poisoned)
    run = tmp_path / "run"
    argv = ["train", *TINY, "--epochs", "5", "--checkpoint-every", "1", "--run-dir", str(run)]
    assert cli.main(argv) == cli.EXIT_NONFINITE
    assert sorted(os.listdir(run / "checkpoints")) == ["1", "1.digest.json", "2", "2.digest.json"]
    assert len(_rows(run)) == 2
    assert json.loads((run / "summary.json").read_text())["status"] == "nonfinite"
    assert "the last good checkpoint is epoch 2" in capsys.readouterr().err


def test_a_nonfinite_loss_in_the_first_epoch_leaves_a_run_that_resumes(tmp_path, capsys):
    """Nothing was saved: the message says so, and a resume starts again from epoch 0."""
    import jax.numpy as jnp

    import jaxher.train as train_mod

    real = train_mod.make_train
    run = tmp_path / "run"
    argv = ["train", *TINY, "--epochs", "2", "--checkpoint-every", "1", "--run-dir", str(run)]

    def poisoned(cfg, env=None, **kwargs):
        trainer = real(cfg, env, **kwargs)

        def run_epoch(state, key):
            state, metrics = trainer.run_epoch(state, key)
            return state, {**metrics, "critic_loss": jnp.nan * metrics["critic_loss"]}

        return trainer._replace(run_epoch=run_epoch)

    train_mod.make_train = poisoned
    try:
        assert cli.main(argv) == cli.EXIT_NONFINITE
    finally:
        train_mod.make_train = real
    err = capsys.readouterr().err
    assert "non-finite loss in epoch 1" in err and "no checkpoint was saved yet" in err
    assert cli.main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert len(_rows(run)) == 2


def test_ctrl_c_saves_a_checkpoint_and_the_run_resumes(tmp_path):
    run = tmp_path / "run"
    argv = [
        sys.executable,
        "-m",
        "jaxher.cli",
        "train",
        *TINY,
        "--epochs",
        "400",
        "--checkpoint-every",
        "1000",
        "--run-dir",
        str(run),
        "--compile-cache",
        str(tmp_path / "xla"),
    ]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 240
    head = []
    for line in proc.stdout:  # wait until training epochs are running
        head.append(line)
        if line.startswith("epoch") or time.time() > deadline:
            break
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=120)
    out = "".join(head) + rest
    assert proc.returncode == cli.EXIT_INTERRUPTED, out
    assert f"compile cache {tmp_path / 'xla'}" in out
    assert f"continue with: jaxher train --resume {run}" in out
    assert os.listdir(tmp_path / "xla")  # the compiled programs were cached there
    saved = [int(s) for s in os.listdir(run / "checkpoints") if s.isdigit()]
    assert len(saved) == 1 and 1 <= saved[0] < 400
    assert len(_rows(run)) == saved[0]
    assert (
        cli.main(["train", "--resume", str(run), "--epochs", str(saved[0] + 1), "--no-progress"])
        == 0
    )
    assert len(_rows(run)) == saved[0] + 1


@pytest.mark.parametrize("sampler", ["her", "dtgsh", "hebp", "per", "hgr", "cher"])
def test_every_sampler_trains_through_the_cli(tmp_path, sampler):
    run = tmp_path / sampler
    argv = ["train", *TINY, "--sampler", sampler, "--batch-size", "64", "--epochs", "1"]
    assert cli.main([*argv, "--run-dir", str(run)]) == 0
    (row,) = _rows(run)
    assert int(row["grad_steps"]) == 4 and math.isfinite(float(row["critic_loss"]))


def test_an_uncertified_low_rank_dpp_is_logged_and_warned_about_once(tmp_path, capsys):
    options = '{"kernel": "lowrank", "rank": 1, "num_candidates": 16, "k": 8}'
    argv = ["train", *TINY, "--sampler", "dtgsh", "--epochs", "2", "--set"]
    run = tmp_path / "lowrank"
    assert cli.main([*argv, f"train.sampler_options={options}", "--run-dir", str(run)]) == 0
    rows = _rows(run)
    assert len(rows) == 2 and all(float(r["sampler_dpp_certificate"]) > 1 for r in rows)
    err = capsys.readouterr().err
    assert err.count("low-rank k-DPP is not exact") == 1, err
    assert "at rank 1" in err and "num_candidates = 16" in err and "kernel 'exact'" in err


def test_an_unusable_compile_cache_is_rejected_before_anything_runs(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.raises(SystemExit, match=r"--compile-cache '.*a-file/xla' cannot be created"):
        cli.main(["train", *TINY, "--compile-cache", str(blocker / "xla"), "--run-dir",
                  str(tmp_path / "run")])  # fmt: skip
    assert not (tmp_path / "run").exists()
    with pytest.raises(SystemExit, match=r"\$JAXHER_COMPILE_CACHE = '.*a-file/xla' cannot be"):
        monkeypatch.setenv("JAXHER_COMPILE_CACHE", str(blocker / "xla"))
        cli.main(["train", *TINY, "--run-dir", str(tmp_path / "run")])
    assert not (tmp_path / "run").exists()


def test_warp_determinism_without_warp_lang_is_refused_before_anything_runs(tmp_path, monkeypatch):
    from mujoco.mjx import warp as mjx_warp

    from envs import impl

    (commands,) = [a for a in cli._parser()._actions if isinstance(a, argparse._SubParsersAction)]
    for name in ("train", "eval", "reproduce"):  # the CLI offers exactly the library's modes
        (action,) = [a for a in commands.choices[name]._actions if a.dest == "warp_deterministic"]
        assert tuple(action.choices) == impl.WARP_DETERMINISM and action.default == "off"
    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    with pytest.raises(SystemExit, match=r"'run-to-run' needs warp-lang >= 1\.15 \(not installed"):
        cli.main(["train", *TINY, "--warp-deterministic", "run-to-run", "--run-dir",
                  str(tmp_path / "run")])  # fmt: skip
    assert not (tmp_path / "run").exists()
    run = tmp_path / "off"  # the default: nothing to set, the env is not on Warp
    assert cli.main(["train", *TINY, "--epochs", "1", "--run-dir", str(run)]) == 0
    assert json.loads((run / "config.json").read_text())["warp_determinism"] is None


def test_sigterm_saves_like_ctrl_c_with_its_own_exit_code(tmp_path):
    run = tmp_path / "run"
    argv = [sys.executable, "-m", "jaxher.cli", "train", *TINY, "--epochs", "400",
            "--checkpoint-every", "1000", "--run-dir", str(run)]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:
        if line.startswith("epoch"):
            break
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == cli.EXIT_TERMINATED, out
    assert "SIGTERM received" in out
    saved = [int(s) for s in os.listdir(run / "checkpoints") if s.isdigit()]
    assert len(saved) == 1 and len(_rows(run)) == saved[0]
    assert json.loads((run / "summary.json").read_text())["status"] == "terminated"


def test_seeds_train_together_and_each_is_its_own_run(tmp_path):
    """--seeds 2 --seed 5: seeds 5 and 6 in one program; each seed's rows are those of the
    seed alone (on a CPU, PointReach's vmapped program rounds as the plain one)."""
    both, alone = tmp_path / "both", tmp_path / "alone"
    assert cli.main(["train", *TINY, "--epochs", "2", "--seeds", "2", "--seed", "5",
                     "--run-dir", str(both)]) == 0  # fmt: skip
    assert cli.main(["train", *TINY, "--epochs", "2", "--seed", "6", "--run-dir", str(alone)]) == 0
    rows = _untimed(_rows(both))
    assert [r["seed"] for r in rows] == ["5", "6", "5", "6"]
    six = [{**r, "seed": "6"} for r in _untimed(_rows(alone))]
    got = [r for r in rows if r["seed"] == "6"]
    for a, b in zip(got, six, strict=True):
        for k in a:
            assert math.isclose(float(a[k]), float(b[k]), rel_tol=1e-5, abs_tol=1e-6), k
    lines = [json.loads(x) for x in (both / "metrics.jsonl").read_text().splitlines()]
    assert [line["seeds"] for line in lines] == [[5, 6], [5, 6]]
    assert lines[-1]["median"]["test_success_rate"] == pytest.approx(
        sorted(lines[-1]["per_seed"]["test_success_rate"])[0] / 2
        + sorted(lines[-1]["per_seed"]["test_success_rate"])[1] / 2
    )
    assert sorted(os.listdir(both / "tb")) == ["median", "seed-5", "seed-6"]


def test_target_and_time_budget_stop_and_save(tmp_path):
    hit = tmp_path / "hit"
    assert cli.main(["train", *TINY, "--epochs", "50", "--target", "0", "--run-dir",
                     str(hit)]) == 0  # fmt: skip
    summary = json.loads((hit / "summary.json").read_text())
    assert summary["status"] == "target" and summary["epochs_done"] == 1
    assert summary["reached_target"]["epoch"] == 1
    assert sorted(os.listdir(hit / "checkpoints")) == ["1", "1.digest.json"]
    spent = tmp_path / "spent"
    assert cli.main(["train", *TINY, "--epochs", "50", "--time-budget", "0.001",
                     "--run-dir", str(spent)]) == 0  # fmt: skip
    summary = json.loads((spent / "summary.json").read_text())
    assert summary["status"] == "budget" and summary["epochs_done"] == 1
    assert summary["invocations"][0]["compile_s"] > 0


def test_plot_and_list(tmp_path, capsys):
    run = tmp_path / "run"
    assert cli.main(["train", *TINY, "--epochs", "2", "--seeds", "2", "--run-dir", str(run)]) == 0
    out = tmp_path / "curves.png"
    assert cli.main(["plot", str(run), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit, match="not a jaxher run directory"):
        cli.main(["plot", str(tmp_path / "nothing")])
    capsys.readouterr()
    assert cli.main(["list"]) == 0
    listed = capsys.readouterr().out
    for word in ("FetchPush", "dtgsh", "reference", "dtgsh-table1"):
        assert word in listed


def _panda_reach_solver(directory) -> str:
    """A policy file whose actor is panda-gym Reach's P-controller, tanh(10 (g - ee)), built
    by hand: hidden units relu(g_i - ee_i) and relu(ee_i - g_i), unit normaliser stats."""
    import jax
    import numpy as np

    from jaxher import pretrained

    meta = {"env": "PandaReach", "obs_size": 6, "goal_size": 3, "action_size": 3,
            "hidden_sizes": [6], "max_u": 1.0, "norm_eps": 0.01, "norm_clip": 5.0,
            "clip_obs": 200.0}  # fmt: skip
    template = pretrained._template(meta)
    w1, w2 = np.zeros((9, 6), np.float32), np.zeros((6, 3), np.float32)
    for i in range(3):  # x = [ee position (3), ee velocity (3), goal (3)]
        w1[6 + i, i], w1[i, i] = 1.0, -1.0
        w1[6 + i, 3 + i], w1[i, 3 + i] = -1.0, 1.0
        w2[i, i], w2[3 + i, i] = 10.0, -10.0
    layers = {"Dense_0": {"kernel": w1, "bias": np.zeros(6, np.float32)},
              "Dense_1": {"kernel": w2, "bias": np.zeros(3, np.float32)}}  # fmt: skip
    actor = {"params": {"_MLP_0": layers}}
    unit = lambda s: s._replace(m2=np.ones_like(s.m2))  # count 1, mean 0: std 1
    stats = jax.tree.map(np.asarray, template["stats"])
    stats = stats._replace(obs=unit(stats.obs), goal=unit(stats.goal))
    return str(pretrained.save(directory, actor, stats, meta))


def test_eval_scores_a_panda_policy_in_panda_gym(tmp_path, capsys):
    pytest.importorskip("panda_gym")
    solver = _panda_reach_solver(tmp_path / "reach")
    argv = ["eval", "--pretrained", solver, "--gymnasium", "--episodes", "3"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert f"PandaReach-v3 (panda-gym, reference physics; policy {solver}): success rate " \
        "1.000 over 3 episodes" in out  # fmt: skip
