"""The ``jaxher`` command line: run directories, resume, eval, interrupts, bad input."""

from __future__ import annotations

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
TIMING = {"epoch_s", "wall_s", "compile_s"}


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
    assert record["seed"] == 0 and record["backend"] == "cpu"
    assert record["xla_options"] == {}  # conftest's XLA_FLAGS names the options: they win
    assert "jax" in record["versions"]
    assert len(_rows(straight)) == 3
    assert os.listdir(straight / "tb"), "no TensorBoard events written"
    assert "3" in os.listdir(straight / "checkpoints")

    split = tmp_path / "split"
    assert cli.main(["train", *TINY, "--epochs", "1", "--run-dir", str(split)]) == 0
    assert cli.main(["train", "--resume", str(split), "--epochs", "3", "--no-progress"]) == 0
    assert _untimed(_rows(split)) == _untimed(_rows(straight))

    # eval reads the newest checkpoint and records the result.
    assert cli.main(["eval", str(straight), "--episodes", "8"]) == 0
    result = json.loads((straight / "eval.json").read_text())
    assert result["epoch"] == 3 and result["episodes"] == 8
    assert 0.0 <= result["success_rate"] <= 1.0

    # PointReach is ours: no gymnasium-robotics env to evaluate in (rejected before restoring).
    with pytest.raises(SystemExit, match="ports no gymnasium-robotics env; ported envs: Fetch"):
        cli.main(["eval", str(straight), "--gymnasium"])
    with pytest.raises(SystemExit, match="--physics applies to --gymnasium"):
        cli.main(["eval", str(straight), "--physics", "fast"])


def test_same_seed_same_metrics(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        assert cli.main(["train", *TINY, "--epochs", "2", "--seed", "7", "--run-dir", str(d)]) == 0
    assert _untimed(_rows(a)) == _untimed(_rows(b))


def test_xla_compiler_options_per_backend_leave_what_xla_flags_names():
    both = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}
    assert cli.xla_compiler_options("cpu", "") == both
    assert cli.xla_compiler_options("cpu", "--xla_force_host_platform_device_count=2") == both
    assert cli.xla_compiler_options("cpu", "--xla_cpu_use_fusion_emitters=true") == {
        "xla_backend_optimization_level": 1
    }
    assert cli.xla_compiler_options("cpu", "--xla_backend_optimization_level=3") == {
        "xla_cpu_use_fusion_emitters": False
    }
    named = "--xla_backend_optimization_level=3 --xla_cpu_use_fusion_emitters=true"
    assert cli.xla_compiler_options("cpu", named) == {}
    assert cli.xla_compiler_options("gpu", "") == {"xla_gpu_deterministic_ops": True}
    assert cli.xla_compiler_options("gpu", "--xla_gpu_deterministic_ops=false") == {}
    assert cli.xla_compiler_options("gpu", "--xla_cpu_use_fusion_emitters=true") == {
        "xla_gpu_deterministic_ops": True
    }
    assert cli.xla_compiler_options("tpu", "") == {}


def test_the_gpu_option_is_one_this_jaxlib_knows():
    import jax
    import jax.numpy as jnp

    # A name XLA no longer had would fail every GPU compile of jaxher train ("No such compile
    # option"); the option set parses on any backend, so a CPU compile checks the name.
    f = jax.jit(lambda x: x @ x, compiler_options=cli.GPU_COMPILER_OPTIONS)
    assert float(f(jnp.ones((2, 2))).sum()) == 8.0
    with pytest.raises(Exception, match="No such compile option"):
        jax.jit(lambda x: x + 1, compiler_options={"xla_gpu_no_such_option": True})(1.0)


def test_every_option_of_every_backend_is_described_in_the_run_header():
    # the header names each option jaxher compiles with, and how to turn it off
    for backend, off in (("cpu", "--xla_backend_optimization_level=3"),
                         ("gpu", "--xla_gpu_deterministic_ops=false")):  # fmt: skip
        said = cli._describe(cli.xla_compiler_options(backend, ""))
        assert off in said, said
    assert "deterministic ops (one result per seed" in cli._describe(cli.GPU_COMPILER_OPTIONS)
    assert cli._describe({}) == ""
    assert set(cli._OPTION_WORDS) >= {*cli.CPU_COMPILER_OPTIONS, *cli.GPU_COMPILER_OPTIONS}


def test_xla_flags_with_writes_the_options_as_xla_reads_them():
    both = cli.xla_compiler_options("cpu", "")
    assert cli.xla_flags_with(both, "") == (
        "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=1"
    )
    assert cli.xla_flags_with(both, " --a=1 ").startswith("--a=1 --xla_cpu_use_fusion")
    assert cli.xla_flags_with({}, "--a=1") == "--a=1"


def test_train_and_eval_compile_with_the_cpu_options_when_xla_flags_leave_them(
    tmp_path, monkeypatch, capsys
):
    import jax

    seen, jit = [], jax.jit

    def spy(fun, **kwargs):  # the CLI's own jits: init, the epoch, evaluate
        if sys._getframe(1).f_globals.get("__name__") == "jaxher.cli":
            seen.append(kwargs.get("compiler_options"))
        return jit(fun, **kwargs)

    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    monkeypatch.setattr(jax, "jit", spy)
    run = tmp_path / "options"
    assert cli.main(["train", *TINY, "--epochs", "1", "--run-dir", str(run)]) == 0
    assert cli.main(["eval", str(run), "--episodes", "4"]) == 0
    both = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}
    assert seen == [both, both, both]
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
        (["train", "--checkpoint-every", "0"], "--checkpoint-every"),
        (["train", "--devices", "two"], "--devices must be 'all' or a positive int"),
        (["train", "--devices", "1", "--set", "train.shards=3"], "train.shards = 3"),
        (["train", "--env", "FetchPush", "--env-option", "impl=cuda"], "impl must be one of"),
        (
            ["train", "--env", "FetchPush", "--env-option", "impl=warp", "--set", "train.shards=2"],
            "impl=warp runs on one device; got train.shards = 2",
        ),
        (["eval", "/no/such/run"], "not a jaxher run directory"),
        (["train", "--resume", "/no/such/run"], "not a jaxher run directory"),
        (["train", "--sampler", "dtgsh", "--batch-size", "100"], "multiple of k = 64"),
        (["train", "--set", 'train.sampler_options={"replay_k": 2}'], "replay.replay_k"),
        (["train", "--set", "ddpg.hidden_sizes=(64,64)"], "is not valid JSON"),
    ],
)
def test_bad_input_is_rejected_with_a_clear_message(tmp_path, argv, needle):
    with pytest.raises(SystemExit) as err:
        cli.main([*argv, *(["--run-dir", str(tmp_path / "r")] if argv[0] == "train" else [])])
    assert needle in str(err.value)
    assert not (tmp_path / "r").exists(), "nothing may be written for a rejected command"


@pytest.mark.parametrize(("num_envs", "n_test", "worlds"), [(8, 4, 8), (4, 12, 12)])
def test_warp_contact_pool_covers_the_largest_env_batch(num_envs, n_test, worlds):
    """naconmax is filled for whichever is more, the cycles' envs or the test episodes."""
    from envs.fetch import base as fetch_base

    argv = ["train", "--env", "FetchPush", "--env-option", "impl=warp", "--num-envs"]
    args = cli._parser().parse_args(
        [*argv, str(num_envs), "--set", f"train.n_test_episodes={n_test}"]
    )
    cfg, _, options = cli._resolve_new(args, "cpu")
    assert (cfg.train.num_envs, cfg.train.n_test_episodes) == (num_envs, n_test)
    assert options["naconmax"] == worlds * fetch_base.WARP_CONTACTS_PER_WORLD


def test_a_seed_out_of_range_is_an_argument_error(capsys):
    for argv in (["train", "--seed", str(2**64)], ["eval", "run", "--seed", "x"]):
        with pytest.raises(SystemExit) as err:
            cli.main(argv)
        assert err.value.code == 2
        assert "--seed: must be an int in [-2**63, 2**63)" in capsys.readouterr().err


def test_a_run_dir_that_is_a_file_or_holds_other_files_is_refused(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    with pytest.raises(SystemExit, match=r"--run-dir .*afile is a file, not a directory"):
        cli.main(["train", *TINY, "--run-dir", str(afile)])
    other = tmp_path / "other"
    other.mkdir()
    (other / "metrics.csv").write_text("mine")
    with pytest.raises(SystemExit, match=r"is not empty and holds no jaxher run"):
        cli.main(["train", *TINY, "--run-dir", str(other)])
    assert afile.read_text() == "mine" and os.listdir(other) == ["metrics.csv"]
    assert (other / "metrics.csv").read_text() == "mine"


def test_a_run_without_a_checkpoint_is_named_so_before_any_env_is_built(tmp_path, monkeypatch):
    """A run directory whose first epoch never saved (config.json only, as an older version
    or a killed process left it): resume, eval and a new run there each say what it is."""
    import envs
    from jaxher.config import Config
    from jaxher.rundir import RunDir

    run = tmp_path / "run"
    RunDir(run).write_config(Config(), seed=0, env_options={}, backend="cpu")
    monkeypatch.setattr(envs, "make", lambda *a, **k: pytest.fail("an env was built"))
    with pytest.raises(SystemExit, match=r"holds no checkpoint .*nothing to resume"):
        cli.main(["train", "--resume", str(run)])
    with pytest.raises(SystemExit, match=r"holds no checkpoint .*nothing to evaluate"):
        cli.main(["eval", str(run)])
    with pytest.raises(SystemExit, match=r"holds a run that saved no checkpoint"):
        cli.main(["train", *TINY, "--run-dir", str(run)])
    assert sorted(os.listdir(run)) == ["config.json"]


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
    with pytest.raises(SystemExit, match=r"may change, got --env-option$"):
        cli.main(["train", "--resume", str(run), "--env-option", "dense=true"])
    with pytest.raises(SystemExit, match=r"may change, got --run-dir$"):
        cli.main(["train", "--resume", str(run), "--run-dir", str(tmp_path / "elsewhere")])
    with pytest.raises(SystemExit, match="already holds a run"):
        cli.main(["train", *TINY, "--run-dir", str(run)])
    assert (run / "config.json").read_text() == before


def test_nonfinite_loss_stops_without_saving_the_bad_state(tmp_path, monkeypatch):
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
    assert sorted(os.listdir(run / "checkpoints")) == ["1", "2"]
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
    assert os.listdir(tmp_path / "xla")  # the compiled programs were cached there
    saved = [int(s) for s in os.listdir(run / "checkpoints") if s.isdigit()]
    assert len(saved) == 1 and 1 <= saved[0] < 400
    assert len(_rows(run)) == saved[0]
    assert (
        cli.main(["train", "--resume", str(run), "--epochs", str(saved[0] + 1), "--no-progress"])
        == 0
    )
    assert len(_rows(run)) == saved[0] + 1


def test_train_runs_end_to_end_on_the_mjx_fetch_reach(tmp_path):
    """The real MJX env through the CLI at its CPU smoke size (one compile, ~2 min on CI)."""
    run = tmp_path / "fetch"
    assert cli.main(["train", "--env", "FetchReach", "--no-progress", "--run-dir", str(run)]) == 0
    (row,) = _rows(run)
    assert int(row["episodes"]) == 4 and float(row["env_steps"]) == 200.0
    assert int(row["grad_steps"]) == 8 and int(row["nonfinite_resets"]) == 0
    assert math.isfinite(float(row["critic_loss"]))
    assert "1" in os.listdir(run / "checkpoints")

    # The same policy in gymnasium-robotics' FetchReach-v4, with its own and the fast physics.
    with pytest.raises(SystemExit, match=r"physics must be one of 'fast', 'reference'.*'warp'"):
        cli.main(["eval", str(run), "--gymnasium", "--physics", "warp"])
    for physics in ("reference", "fast"):
        assert cli.main(["eval", str(run), "--gymnasium", "--episodes", "2",
                         "--physics", physics]) == 0  # fmt: skip
        result = json.loads((run / f"eval-gymnasium-{physics}.json").read_text())
        assert result["reference"] == "FetchReach-v4" and result["physics"] == physics
        assert result["epoch"] == 1 and len(result["successes"]) == 2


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


def test_compile_cache_dir_resolution():
    default = os.path.join(os.path.expanduser("~"), ".cache", "jaxher", "xla")
    assert cli.compile_cache_dir(None, {}) == default
    assert cli.compile_cache_dir(None, {"JAXHER_COMPILE_CACHE": "/x"}) == "/x"
    assert cli.compile_cache_dir("/y", {"JAXHER_COMPILE_CACHE": "/x"}) == "/y"
    assert cli.compile_cache_dir("none", {"JAXHER_COMPILE_CACHE": "/x"}) is None
    assert cli.compile_cache_dir(None, {"JAXHER_COMPILE_CACHE": "None"}) is None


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


def test_a_warp_buffer_overflow_is_reported_with_the_option_to_raise():
    assert cli._overflow_warning({"physics_overflow": 0}, 4, {"naconmax": 64}) is None
    message = cli._overflow_warning({"physics_overflow": 3}, 4, {"naconmax": 64})
    assert "in 3 training episodes of epoch 5" in message
    assert "naconmax (now 64) or njmax" in message
