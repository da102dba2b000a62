"""The pure pieces of the benchmark scripts (the measurements themselves run on a GPU)."""

from __future__ import annotations

import json

import pytest

from benchmarks import side_by_side as sbs


def test_first_time_is_the_first_point_at_or_above_the_level():
    curve = [(10.0, 0.1), (20.0, 0.5), (30.0, 0.4), (40.0, 0.9)]
    assert sbs.first_time(curve, 0.5) == 20.0
    assert sbs.first_time(curve, 0.45) == 20.0
    assert sbs.first_time(curve, 0.9) == 40.0
    assert sbs.first_time(curve, 0.95) is None


def test_median_curve_is_per_evaluation_index_timed_by_the_slowest_seed():
    seeds = [
        [(10.0, 0.0), (20.0, 0.2), (30.0, 0.9)],
        [(11.0, 0.1), (21.0, 0.6)],
        [(9.0, 0.4), (19.0, 0.4), (29.0, 0.5)],
    ]
    assert sbs.median_curve(seeds) == [(11.0, 0.1), (21.0, 0.4)]


def test_compare_reports_levels_either_side_reached_and_the_best_common_one():
    ours = [(5.0, 0.3), (10.0, 0.96)]
    sb3 = [(100.0, 0.1), (200.0, 0.5556)]
    rows = {r["level"]: r for r in sbs.compare(ours, sb3, levels=(0.2, 0.5, 0.95, 0.99))}
    assert set(rows) == {0.2, 0.5, 0.555, 0.95}  # 0.99: neither; 0.555: rounded *down*
    assert rows[0.2] == {"level": 0.2, "ours_s": 5.0, "sb3_s": 200.0, "sb3_over_ours": 40.0}
    assert rows[0.555]["sb3_s"] == 200.0 and rows[0.555]["ours_s"] == 10.0
    assert rows[0.95]["sb3_s"] is None and rows[0.95]["sb3_over_ours"] is None
    # SB3's last evaluation was at 200 s without 0.95: it is at least 200 / 10 = 20x slower.
    assert rows[0.95]["sb3_over_ours_at_least"] == 20.0
    assert "sb3_over_ours_at_most" not in rows[0.2]


def test_compare_bounds_the_ratio_when_ours_never_reached_a_level():
    ours = [(50.0, 0.1), (100.0, 0.3)]
    sb3 = [(20.0, 0.6)]
    rows = {r["level"]: r for r in sbs.compare(ours, sb3, levels=(0.2, 0.5))}
    assert rows[0.5]["ours_s"] is None and rows[0.5]["sb3_over_ours_at_most"] == 0.2
    assert rows[0.3]["sb3_over_ours"] == 20.0 / 100.0  # the best common level


def test_compare_leaves_out_a_best_common_level_below_the_lowest_level():
    rows = sbs.compare([(10.0, 0.96)], [(300.0, 0.1)], levels=(0.2, 0.95))
    assert [r["level"] for r in rows] == [0.2, 0.95]
    assert all(r["sb3_s"] is None for r in rows)
    assert [sbs._ratio(r) for r in rows] == ["> 30x", "> 30x"]


def test_render_recomputes_a_stored_side_by_side_from_its_curves(tmp_path):
    ours = {
        "env": "FetchPush",
        "device": "GPU",
        "seeds": 3,
        "sampler": "her",
        "compile_s": 1.0,
        "env_steps_per_s": 10.0,
        "curve": [[10.0, 0.5], [20.0, 0.96]],
        "file": "t.json",
    }
    sb3 = {
        "env": "FetchPush-v4",
        "seeds": 3,
        "threads": 4,
        "eval_episodes": 50,
        "env_steps_per_s": 100.0,
        "median_curve": [[30.0, 0.6]],
        "runs": [],
    }
    stored = {
        "command": "c",
        "versions": {},
        "date": "d",
        "device": {"host_cpu": "x86_64", "host_cpu_count": 2},
        "ours": ours,
        "sb3": sb3,
        "comparison": [],
    }
    path = tmp_path / "side-by-side-x.json"
    path.write_text(json.dumps(stored))
    assert sbs.main(["--render", str(path)]) == 0
    rows = {r["level"]: r for r in json.loads(path.read_text())["comparison"]}
    assert rows[0.5]["sb3_over_ours"] == 3.0 and rows[0.95]["sb3_over_ours_at_least"] == 1.5
    assert "| 0.95 | 20 s | not in 30 s | > 1.5x |" in path.with_suffix(".md").read_text()
    with pytest.raises(SystemExit):
        sbs._args(["--render", str(path), "--", "--env", "X"])


def test_the_side_by_side_cli_splits_its_arguments_from_train_py_s():
    args, train_argv = sbs._args(["--sb3-seeds", "2", "--out", "/tmp/o", "--", "--env", "X"])
    assert args.sb3_seeds == 2 and train_argv == ["--env", "X", "--out", "/tmp/o"]
    with pytest.raises(SystemExit):
        sbs._args(["--", "--env", "X", "--out", "/tmp/o"])
    with pytest.raises(SystemExit):
        sbs._args(["--sb3-seeds", "0"])


def test_compile_benchmark_measures_both_modes_and_writes_its_files(tmp_path):
    from benchmarks import compile as compile_bench

    argv = ["--env", "PointReach", "--out", str(tmp_path), "--tag", "t"]
    for k, v in (("train.num_envs", 4), ("train.n_test_episodes", 4), ("train.batch_size", 8)):
        argv += ["--set", f"{k}={v}"]
    argv += ["--set", "train.grad_steps_per_cycle=1", "--set", "ddpg.hidden_sizes=[8]"]
    assert compile_bench.main(argv) == 0
    (path,) = tmp_path.glob("compile-pointreach-t-*.json")
    payload = json.loads(path.read_text())
    assert [m["test_rollout"] for m in payload["modes"]] == ["separate", "shared"]
    assert payload["complete"] is True
    assert all(m["epoch"]["compile_s"] > 0 and m["rollout"] is None for m in payload["modes"])
    assert "| shared | 4 |" in path.with_suffix(".md").read_text()
    with pytest.raises(SystemExit):
        compile_bench._args(["--seeds", "0"])


def test_compile_benchmark_keeps_the_first_mode_when_the_second_is_cut(tmp_path, monkeypatch):
    from benchmarks import compile as compile_bench

    def measure(cfg, env, seeds, rollout):
        if cfg.train.test_rollout == "shared":
            raise KeyboardInterrupt  # the call's time ran out in the second compile
        return {
            "test_rollout": "separate",
            "rollout_envs": cfg.train.num_envs,
            "epoch": {"lower_s": 1.5, "compile_s": 2.5},
            "rollout": None,
        }

    monkeypatch.setattr(compile_bench, "measure", measure)
    with pytest.raises(KeyboardInterrupt):
        compile_bench.main(["--env", "PointReach", "--out", str(tmp_path), "--tag", "cut"])
    (path,) = tmp_path.glob("compile-pointreach-cut-*.json")
    payload = json.loads(path.read_text())
    assert payload["complete"] is False and [m["test_rollout"] for m in payload["modes"]] == [
        "separate"
    ]
    md = path.with_suffix(".md").read_text()
    assert "**Partial**: only separate was compiled" in md and "before shared" in md
    assert "| separate |" in md and "Shared / separate" not in md


TRAIN_TINY = [
    "--env",
    "PointReach",
    "--no-pieces",
    "--seeds",
    "2",
    *("--set", "train.num_envs=4", "--set", "train.n_test_episodes=4"),
    *("--set", "train.cycles_per_epoch=2", "--set", "train.grad_steps_per_cycle=2"),
    *("--set", "train.batch_size=16", "--set", "ddpg.hidden_sizes=[8]"),
    *("--set", "replay.capacity=2000"),
]


CURVE_KEYS = {"epoch", "env_steps_per_seed", "wall_s", "epoch_s", "test_success_median",
              "test_success_per_seed", "critic_loss_median"}  # fmt: skip


def test_train_benchmark_writes_the_curve_and_a_rerun_continues_the_runs(tmp_path, capsys):
    from benchmarks import curves
    from benchmarks import train as train_bench

    timed = [a for a in TRAIN_TINY if a != "--no-pieces"]
    where = lambda name: ["--runs", str(tmp_path / name / "runs"), "--out", str(tmp_path / name)]
    straight, path = train_bench.run([*timed, "--epochs", "3", "--no-plot", *where("a")])
    (ref,) = straight["runs"]
    assert [c["epoch"] for c in ref["curve"]] == [1, 2, 3]
    assert all(CURVE_KEYS <= set(c) for c in ref["curve"])
    assert path.name == "train-pointreach-her-cpu.json" and not path.with_suffix(".png").exists()
    assert ref["complete"] and ref["status"] == "done" and ref["episode_length"] == 25
    assert ref["config"]["train"]["num_envs"] == 4 and ref["preset"] == "cpu"
    assert ref["compile_s"] > 0 and ref["warp_first_launch_s"] is None
    assert ref["reached_target"] is None and ref["gymnasium_evals"] == []
    # the pieces of a cycle alone, 2 seeds in one program: the loop's overhead
    assert set(ref["pieces"]) == {"rollout", "grad_steps", "evaluate"}
    tp = ref["throughput"]
    assert tp["sum_of_pieces_s"] > 0 and "loop_overhead" in tp
    assert tp["env_steps_per_s_rollout_alone"] > 0 and tp["grad_steps_per_s_alone"] > 0
    assert "| her | done, 1 call(s) |" in path.with_suffix(".md").read_text()

    # 2 epochs, then a rerun with 3: the runs continue, to the uninterrupted run's curve
    train_bench.run([*TRAIN_TINY, "--epochs", "2", "--no-plot", *where("b")])
    again, path = train_bench.run([*TRAIN_TINY, "--epochs", "3", *where("b")])
    (run,) = again["runs"]
    assert [c["epoch"] for c in run["curve"]] == [1, 2, 3]
    for key in ("test_success_per_seed", "critic_loss_median", "env_steps_per_seed"):
        assert [c[key] for c in run["curve"]] == [c[key] for c in ref["curve"]], key
    assert [(c["start_epoch"], c["end_epoch"]) for c in run["invocations"]] == [(0, 2), (2, 3)]
    walls = [c["wall_s"] for c in run["curve"]]
    assert walls == sorted(walls)  # training seconds add up over the calls
    assert run["pieces"] is None and path.with_suffix(".png").stat().st_size > 0
    assert "| her | done, 2 call(s) |" in path.with_suffix(".md").read_text()
    # the file reads as a training benchmark's
    env, runs = curves.load([str(path)])
    assert env == "PointReach" and runs[0]["curve"] == run["curve"]
    # a finished run trains nothing more; another config in its directory is refused
    capsys.readouterr()
    done, _ = train_bench.run([*TRAIN_TINY, "--epochs", "3", "--no-plot", *where("b")])
    assert done["runs"][0]["curve"] == run["curve"] and "nothing to do" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="holds another run"):
        train_bench.run([*TRAIN_TINY, "--epochs", "3", "--set", "train.batch_size=8", *where("b")])


def test_train_benchmark_puts_samplers_side_by_side_with_the_runners_gymnasium_scores(
    tmp_path, monkeypatch
):
    # PointReach has no gymnasium-robotics original: a stand-in scores the runs' policies,
    # in the runner's own format, to check that what it returns reaches the results file.
    from benchmarks import train as train_bench
    from envs import reference
    from jaxher import runner

    monkeypatch.setattr(reference, "check", lambda env, physics: None)
    monkeypatch.setattr(reference, "require", lambda name=None: None)

    def score(trainer, state, plan, episodes, **kw):
        rates = [0.5 + 0.25 * i for i in range(len(plan.seeds))]
        return {"episodes": episodes, "reference_id": "Stand-in-v0", "epoch": 1,
                "physics": {"reference": {"success_per_seed": rates, "median": 0.625}}}  # fmt: skip

    monkeypatch.setattr(runner, "score_gymnasium", score)
    argv = [*TRAIN_TINY, "--sampler", "her,dtgsh", "--epochs", "1", "--gymnasium-eval", "2"]
    argv += ["--set", "train.batch_size=64"]  # dtgsh draws one k-DPP of 64 per 64 transitions
    payload, path = train_bench.run(
        [*argv, "--runs", str(tmp_path / "runs"), "--out", str(tmp_path)]
    )
    assert path.name == "train-pointreach-her-dtgsh-cpu.json"
    assert [r["sampler"] for r in payload["runs"]] == ["her", "dtgsh"]
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [
        "PointReach-dtgsh", "PointReach-her"
    ]  # fmt: skip
    for r in payload["runs"]:
        assert r["seeds"] == [0, 1] and len(r["curve"]) == 1
        (scored,) = r["gymnasium_evals"]
        assert scored["physics"]["reference"]["success_per_seed"] == [0.5, 0.75]
    md = path.with_suffix(".md").read_text()
    assert "| her | done, 1 call(s) |" in md and "| dtgsh | done, 1 call(s) |" in md
    assert md.count("| reference 0.625 |") == 2
    assert path.with_suffix(".png").stat().st_size > 0
    with pytest.raises(SystemExit):
        train_bench._args(["--sampler", "her,her"])
    # a later sampler that its config does not fit fails before the first one trains
    bad = [*TRAIN_TINY, "--sampler", "her,dtgsh", "--set", "train.batch_size=16"]
    with pytest.raises(SystemExit, match="dtgsh batch_size must be a multiple of k = 64"):
        train_bench.run([*bad, "--runs", str(tmp_path / "bad"), "--out", str(tmp_path / "bad")])
    assert not (tmp_path / "bad").exists()


def test_train_benchmark_sweeps_variants_side_by_side(tmp_path, capsys):
    from benchmarks import train as train_bench

    argv = [*TRAIN_TINY, "--epochs", "1", "--no-plot", "--set", "train.batch_size=32"]
    argv += ["--variant", "base:", "--variant", "wide:train.num_envs=6,train.batch_size=16"]
    payload, path = train_bench.run(
        [*argv, "--runs", str(tmp_path / "runs"), "--out", str(tmp_path), "--tag", "sweep"]
    )
    assert path.name == "train-pointreach-her-sweep-cpu.json"
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [
        "PointReach-her-base", "PointReach-her-wide"
    ]  # fmt: skip
    base, wide = payload["runs"]
    assert (base["variant"], wide["variant"]) == ("base", "wide")
    assert wide["variant_overrides"] == ["train.num_envs=6", "train.batch_size=16"]
    # --set reaches every variant; a variant's own pair wins over it
    assert base["config"]["train"]["batch_size"] == 32 and base["config"]["train"]["num_envs"] == 4
    assert wide["config"]["train"]["batch_size"] == 16 and wide["config"]["train"]["num_envs"] == 6
    assert wide["curve"][0]["env_steps_per_seed"] == 1.5 * base["curve"][0]["env_steps_per_seed"]
    md = path.with_suffix(".md").read_text()
    assert "| her base | done, 1 call(s) |" in md and "| her wide | done, 1 call(s) |" in md
    for bad, says in [
        (["--variant", "wide"], "expects NAME:KEY=VALUE"),
        (["--variant", "Wide:train.num_envs=6"], "expects NAME:KEY=VALUE"),
        (["--variant", "w:train.num_envs"], "expects KEY=VALUE pairs"),
        (["--variant", "a:", "--variant", "a:train.num_envs=6"], "names must differ"),
    ]:
        with pytest.raises(SystemExit):
            train_bench._args(bad)
        assert says in capsys.readouterr().err
    with pytest.raises(SystemExit, match="unknown"):  # a bad key fails before anything trains
        train_bench.run(
            [*TRAIN_TINY, "--variant", "x:train.no_such_key=1", "--out", str(tmp_path / "bad")]
        )
    assert not (tmp_path / "bad").exists()


def test_train_benchmark_refuses_a_gymnasium_eval_before_anything_compiles(tmp_path, monkeypatch):
    from benchmarks import train as train_bench
    from jaxher import runner

    monkeypatch.setattr(runner, "_program", lambda *a, **k: pytest.fail("jitted a program"))
    argv = ["--env", "PointReach", "--gymnasium-eval", "1", "--runs", str(tmp_path / "runs")]
    with pytest.raises(
        SystemExit, match="'PointReach' ports no env of gymnasium-robotics or panda-gym"
    ):
        train_bench.run([*argv, "--out", str(tmp_path)])
    assert not list(tmp_path.iterdir())  # no run directory, no results file
    with pytest.raises(SystemExit, match="unknown preset 'quick'"):
        train_bench.run(["--preset", "quick", "--out", str(tmp_path)])


def test_train_benchmark_table_shows_warps_first_launch_and_partial_runs():
    from benchmarks import train as train_bench

    curve = [{"epoch": 1, "wall_s": 3.0, "env_steps_per_seed": 100.0,
              "test_success_median": 0.5}]  # fmt: skip
    record = {"sampler": "her", "complete": False, "status": "running", "invocations": [{}],
              "compile_s": 12.0, "warp_first_launch_s": 40.5, "curve": curve,
              "reached_target": {"epoch": 1, "wall_s": 3.0, "env_steps_per_seed": 100.0},
              "throughput": {"epoch_s_median": 3.0, "env_steps_per_s_in_training": 33.3,
                             "grad_steps_per_s_in_training": 1.0},
              "gymnasium_evals": []}  # fmt: skip
    row = train_bench._row(record, 0.5)
    assert row[:5] == ["her (partial)", "running, 1 call(s)", "12.0 s + 40.5 s Warp first launch",
                       "0.500 (epoch 1)", "3.0 s / epoch 1"]  # fmt: skip
    assert row[5:] == ["3 s", "33.3", "-", "1.0", "-", "-", "-"]
    assert train_bench._row({**record, "reached_target": None}, 0.9)[4] == "not reached"


def test_target_pace_resolves_the_committed_runs_configs():
    import dataclasses

    from benchmarks import target_pace

    committed = json.loads((_common_results() / "target-pace-pointpush-cpu.json").read_text())
    args = target_pace._args(["--seeds", "3"])
    for (variant, overrides), run in zip(target_pace.VARIANTS, committed["runs"], strict=True):
        plan = target_pace._plan(args, overrides)
        assert variant == run["variant"] and plan.seeds == (0, 1, 2)
        assert dict(plan.env_options) == run["env_options"]
        config = json.loads(json.dumps(dataclasses.asdict(plan.config)))
        for key in ("test_rollout", "sample_ahead"):  # options added after that run
            config["train"].pop(key)
        added_later = {  # options added after that run, at the values that run had
            ("ddpg", "exploration"): "gaussian", ("ddpg", "ou_theta"): 0.15,
            ("ddpg", "ou_dt"): 0.01, ("replay", "failed_final_copy"): False,
            ("train", "teacher"): "none", ("train", "teacher_options"): [],
        }  # fmt: skip
        for (group, key), value in added_later.items():
            assert config[group].pop(key) == value, (group, key)
        assert config == run["config"], variant


def test_scaling_plans_scale_the_sizes_per_device_in_weak_mode_only():
    from benchmarks import scaling

    argv = ["--env", "PointReach", "--set", "train.num_envs=4", "--epochs", "2"]
    base = scaling._plan(scaling._args(argv), "PointReach", 1).config
    weak = scaling._plan(scaling._args(argv), "PointReach", 2).config
    assert (base.train.shards, weak.train.shards) == (1, 2) and weak.train.epochs == 2
    assert (weak.train.num_envs, weak.train.batch_size) == (8, 2 * base.train.batch_size)
    assert weak.replay.capacity == 2 * base.replay.capacity
    strong = scaling._plan(scaling._args([*argv, "--mode", "strong"]), "PointReach", 2).config
    assert strong.train.num_envs == 4 and strong.train.batch_size == base.train.batch_size


def _common_results():
    from benchmarks import _common

    return _common.REPO_ROOT / "benchmarks" / "results"


def _train_file(path, env, sampler, device, successes, steps_per_epoch=1000, beside=()):
    curve = [
        {"epoch": i + 1, "env_steps_per_seed": (i + 1) * steps_per_epoch, "wall_s": 10.0 * (i + 1),
         "test_success_median": s, "test_success_per_seed": [s - 0.1, s, s + 0.1]}
        for i, s in enumerate(successes)
    ]  # fmt: skip
    payload = {"benchmark": "train", "env": env, "device": {"device_kind": device},
               "runs": [{"sampler": sampler, "episode_length": 50, "curve": curve,
                         "invocations": [{"start_epoch": 0, "beside": b}
                                         for b in (None, *beside)]}]}  # fmt: skip
    path.write_text(json.dumps(payload))
    return str(path)


def test_curves_compare_runs_at_the_env_steps_all_reached_and_refuse_mixed_inputs(tmp_path):
    from benchmarks import curves

    her = _train_file(tmp_path / "a.json", "FetchPickAndPlace", "her", "GPU A", [0.1, 0.3, 0.5])
    shared = ("pnp-her", "pnp-her")  # two calls beside the same run
    dtgsh = _train_file(tmp_path / "b.json", "FetchPickAndPlace", "dtgsh", "GPU A", [0.2, 0.4],
                        beside=shared)  # fmt: skip
    out = curves.run([her, dtgsh, "--out", str(tmp_path / "out")])
    summary = json.loads(out.read_text())
    assert summary["common_env_steps_per_seed"] == 2000 and summary["one_card"]
    by = {r["sampler"]: r for r in summary["runs"]}
    assert by["her"]["final_median"] == 0.5 and by["her"]["at_common_steps_median"] == 0.3
    assert by["dtgsh"]["at_common_steps_epoch"] == 2
    assert by["dtgsh"]["published"] == {"mean": 0.94, "std": 0.01}  # DTGSH Table 1
    assert by["her"]["reached_published"] is None  # 0.89: never
    assert summary["reference_env_steps_per_seed"] == 50 * 50 * 2 * 16 * 50
    md = out.with_suffix(".md").read_text()
    assert (
        "| her | GPU A | jax | alone | 3 | 0.00M | 30 s | 0.500 (0.40, 0.50, 0.60) "
        "| 0.300 (epoch 2) |" in md
    )
    assert "| dtgsh | GPU A | jax | pnp-her | 2 |" in md  # once, however many calls it shared
    assert "| 0.94 +- 0.01 | not reached |" in md
    fast = _train_file(tmp_path / "g.json", "FetchPickAndPlace", "her", "GPU A", [0.5, 0.9, 0.95])
    reached = curves.summarise(*curves.load([fast]))
    (row,) = reached["runs"]
    assert row["reached_published"] == {"epoch": 2, "wall_s": 20.0, "env_steps_per_seed": 2000}
    assert "| 0.89 +- 0.03 | epoch 2, 20 s, 0.00M |" in curves.markdown(reached)
    assert "compare across rows (one card) that had the same company" in md

    assert summary["one_impl"]
    on_warp = json.loads((tmp_path / "a.json").read_text())
    on_warp["runs"][0]["env_options"] = {"physics": "fast", "impl": "warp"}
    (tmp_path / "w.json").write_text(json.dumps(on_warp))
    summary = curves.summarise(*curves.load([her, str(tmp_path / "w.json")]))
    assert [r["impl"] for r in summary["runs"]] == ["jax", "warp"] and not summary["one_impl"]
    assert "| her | GPU A | warp | alone | 3 |" in curves.markdown(summary)

    other_card = _train_file(tmp_path / "c.json", "FetchPickAndPlace", "her", "GPU B", [0.1])
    md = curves.markdown(curves.summarise(*curves.load([dtgsh, other_card])))
    assert "different cards: compare them per env step only" in md
    coarse = _train_file(tmp_path / "f.json", "FetchPickAndPlace", "her", "GPU A", [0.3], 5000)
    summary = curves.summarise(*curves.load([dtgsh, coarse]))  # its one epoch is past 2000
    assert [r["at_common_steps_epoch"] for r in summary["runs"]] == [2, None]
    hand = _train_file(tmp_path / "d.json", "HandManipulateBlockRotateXYZ", "her", "GPU A", [0.1])
    with pytest.raises(SystemExit, match="different envs"):
        curves.load([her, hand])
    (tmp_path / "e.json").write_text(json.dumps({"benchmark": "envs"}))
    with pytest.raises(SystemExit, match="benchmark is 'envs', expected 'train'"):
        curves.load([her, str(tmp_path / "e.json")])
    # a file of an earlier train.py (its own resume, one call's compile in each invocation)
    committed = _common_results() / "train-fetchpickandplace-dtgsh-fast-n512-nvidia-h200.json"
    (row,) = curves.summarise(*curves.load([str(committed)]))["runs"]
    assert (row["sampler"], row["device"], row["impl"]) == ("dtgsh", "NVIDIA H200", "jax")
    assert row["epochs"] == 10 and row["published"] == {"mean": 0.94, "std": 0.01}


def test_envs_append_keeps_each_rows_own_command_and_date(tmp_path):
    import copy
    import types
    from pathlib import Path

    from benchmarks import envs as envs_bench

    committed = json.loads(
        (Path(__file__).parents[1] / "benchmarks/results/envs-cpu.json").read_text()
    )
    row = committed["results"][0]
    earlier = {**committed, "command": "old command", "date": "2026-01-01T00:00:00+00:00"}
    earlier["results"] = [row, {**copy.deepcopy(row), "n": 4}]
    slug = envs_bench._common.device_info()["slug"]
    (tmp_path / f"envs-{slug}.json").write_text(json.dumps(earlier))
    remeasured = {**copy.deepcopy(row), "n": 4, "env_steps_per_s": 1.0}
    args = types.SimpleNamespace(out=str(tmp_path), append=True)
    json_path, _ = envs_bench._write(args, [remeasured])
    got = {r["n"]: r for r in json.loads(json_path.read_text())["results"]}
    assert sorted(got) == [2, 4] and got[4]["env_steps_per_s"] == 1.0  # the new row wins
    assert got[2]["run"]["command"] == "old command"
    assert got[2]["run"]["date"] == "2026-01-01T00:00:00+00:00"
    assert got[4]["run"]["command"] != "old command"
    assert "warp-lang" in got[4]["run"]["versions"]  # None where it is not installed


def test_envs_plot_draws_one_line_a_setting_across_n():
    from benchmarks import envs as envs_bench

    def row(n, **overrides):
        return {"task": "PandaPush", "n": n, "overrides": overrides}

    warp = {"physics": "reference", "impl": "warp"}
    assert envs_bench.series(row(4096, **warp, naconmax=196608)) == envs_bench.series(
        row(16384, **warp, naconmax=786432)
    )  # naconmax follows N
    assert envs_bench.series(row(4096, physics="reference")) == "PandaPush [physics=reference]"
    assert envs_bench.series(row(4096)) == "PandaPush [default]"


def test_envs_merge_puts_a_device_calls_rows_into_that_devices_file(tmp_path):
    import copy
    import shutil
    from pathlib import Path

    from benchmarks import envs as envs_bench

    results = Path(__file__).parents[1] / "benchmarks/results"
    shutil.copy(results / "envs-nvidia-h200.json", tmp_path / "envs-nvidia-h200.json")
    committed = json.loads((results / "envs-nvidia-h200.json").read_text())
    call = copy.deepcopy(committed)  # what a call's $OUT holds: its own rows only
    # a row as the call measured it, before its file stamps it with the call's command
    row = {k: v for k, v in call["results"][0].items() if k != "run"}
    warp = {**copy.deepcopy(row), "overrides": {**row["overrides"], "impl": "warp"}}
    call["results"] = [{**row, "env_steps_per_s": 2.0}, warp]
    call["command"], call["date"] = "new command", "2026-12-17T00:00:00+00:00"
    (tmp_path / "call").mkdir()
    (tmp_path / "call/envs-nvidia-h200.json").write_text(json.dumps(call))
    with pytest.raises(SystemExit, match="benchmark is 'train', expected 'envs'"):
        (tmp_path / "t.json").write_text(json.dumps({"benchmark": "train"}))
        envs_bench.main(["--merge", str(tmp_path / "t.json"), "--out", str(tmp_path)])
    envs_bench.main(
        ["--merge", str(tmp_path / "call/envs-nvidia-h200.json"), "--out", str(tmp_path)]
    )
    merged = json.loads((tmp_path / "envs-nvidia-h200.json").read_text())
    assert len(merged["results"]) == len(committed["results"]) + 1  # one case new, one again
    case = [r for r in merged["results"] if (r["task"], r["n"]) == (row["task"], row["n"])]
    impls = {r["overrides"].get("impl", "jax"): r for r in case}
    assert (
        impls["jax"]["env_steps_per_s"] == 2.0 and impls["jax"]["run"]["command"] == "new command"
    )
    md = (tmp_path / "envs-nvidia-h200.md").read_text()
    assert "warp" in impls and md.count("FetchPush")
    assert "warp-lang 1.15.0" in md  # the latest run's, which measured the Panda ports on Warp


def test_samplers_benchmark_keeps_what_it_finished_when_cut_short(tmp_path, monkeypatch, capsys):
    from benchmarks import _common
    from benchmarks import samplers as bench

    assert bench.order(None)[:2] == ["her", "dtgsh-lowrank"]
    assert bench.order("per, dtgsh-lowrank") == ["her", "dtgsh-lowrank", "per"]
    for bad in ("her,dtgsh-fast", ","):
        with pytest.raises(SystemExit):
            bench.main(["--samplers", bad])
        assert "allowed: her, dtgsh-lowrank" in capsys.readouterr().err
    # one call per timing and a small buffer: the test is of what is written, not of speed
    monkeypatch.setattr(_common, "time_call", lambda fn, args, **kw: _timed_once(fn, args))
    monkeypatch.setattr(bench, "BATCHES", (64,))
    filled, calls = bench.filled, []

    def filled_then_cut(sampler, capacity, rng):
        calls.append(capacity)
        if len(calls) == 3:  # the third sampler's buffer: the call's time runs out
            raise KeyboardInterrupt
        return filled(sampler, 500, rng)

    monkeypatch.setattr(bench, "filled", filled_then_cut)
    with pytest.raises(KeyboardInterrupt):
        bench.main(["--quick", "--out", str(tmp_path), "--samplers", "dtgsh-lowrank,hebp"])
    (path,) = tmp_path.glob("samplers-*.json")
    payload = json.loads(path.read_text())
    assert payload["complete"] is False
    assert payload["samplers_requested"] == ["her", "dtgsh-lowrank", "hebp"]
    assert list(payload["samplers"]) == ["her", "dtgsh-lowrank"]
    assert payload["samplers"]["her"]["64"]["checks"] == {}
    # Fetch-like goals (a 0.3 m box) at sigma 0.5: rank 24 is enough, as benchmarks/dpp.py found
    (cert,) = payload["samplers"]["dtgsh-lowrank"]["64"]["checks"].values()
    assert 0 <= cert <= 1
    md = path.with_suffix(".md").read_text()
    assert "**Partial**: 2 of the 3" in md and "before hebp" in md
    assert "| dtgsh-lowrank | 64 |" in md


def _timed_once(fn, args_list):
    import time

    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args_list[0]))
    t = time.perf_counter() - t0
    return {"median_s": t, "p10_s": t, "p90_s": t, "repeats": 1}


def test_dpp_benchmark_renders_the_parts_a_cut_run_finished():
    from benchmarks import _common
    from benchmarks import dpp as bench

    payload = json.loads((_common.REPO_ROOT / "benchmarks/results/dpp-cpu.json").read_text())
    full = payload["results"]
    assert "Total benchmark runtime" in bench.to_markdown(payload)
    # each part's keys, as main() holds them when it saves after that part
    with_part = {"exact_kdpp": ["numerical_rank"], "rff_tv": ["dual_rff"]}
    kept = {"m": full["m"], "k": full["k"]}
    headings = ["## (a)", "## (b)", "## (c, d)", "NumPy reference port", "## (e)", "## (f)"]
    for i, (key, name) in enumerate(bench.SECTIONS):
        md = bench.to_markdown({**payload, "results": dict(kept)})
        assert f"stopped after {i} of {len(bench.SECTIONS)} parts" in md
        assert [h in md for h in headings] == [j < i for j in range(len(headings))], name
        kept.update({k: full[k] for k in (key, *with_part.get(key, ()))})


def test_xla_cpu_benchmark_checks_its_arguments_and_tabulates_medians(capsys):
    from benchmarks import xla_cpu

    for argv, match in [
        (["--settings", "default", "turbo"], "unknown setting(s) ['turbo']; allowed: default"),
        (["--tasks", "FetchPusher"], "unknown env 'FetchPusher'; registered: "),
        (["--repeats", "0"], "--repeats must be >= 1, got 0"),
    ]:
        with pytest.raises(SystemExit):
            xla_cpu._args(argv)
        assert match in capsys.readouterr().err

    def run(setting, reset_s, step_s, step_run_s, epoch_s, obs):
        return {
            "setting": setting,
            "tasks": [{
                "task": "FetchPush",
                "reset": {"lower_s": 1.0, "compile_s": reset_s - 1.0},
                "step": {"lower_s": 2.0, "compile_s": step_s - 2.0, "run_median_s": step_run_s},
                "observation": obs,
            }],
            "epochs": [{"env": "PointReach",
                        "epoch": {"lower_s": 1.0, "compile_s": epoch_s - 1.0, "run_s": 3.0}}],
            "trains": [{"name": "PointReach train",
                        "train": {"lower_s": 2.0, "compile_s": epoch_s, "run_s": 5.0}}],
        }  # fmt: skip

    runs = [
        run("default", 10.0, 30.0, 0.02, 12.0, [0.0, 1.0]),
        run("no-fusion-emitters", 6.0, 20.0, 0.01, 12.0, [0.0, 1.5]),
        run("default", 12.0, 34.0, 0.04, 14.0, [0.0, 1.0]),
        run("no-fusion-emitters", 8.0, 22.0, 0.03, 10.0, [0.25, 1.0]),
    ]
    medians = xla_cpu._median_table(runs)
    assert medians["FetchPush step"]["default"] == {
        "compile_s": 32.0, "run_s": 0.03, "processes": 2}  # fmt: skip
    assert medians["FetchPush reset"]["no-fusion-emitters"]["run_s"] is None
    assert medians["PointReach epoch (CPU defaults)"]["no-fusion-emitters"]["compile_s"] == 11.0
    assert medians["PointReach train"]["default"] == {
        "compile_s": 15.0, "run_s": 5.0, "processes": 2}  # fmt: skip
    numerics = xla_cpu._numerics(runs, "default")
    assert numerics == {"FetchPush": {"default": 0.0, "no-fusion-emitters": 0.5}}
    payload = {
        "settings": ["default", "no-fusion-emitters"], "medians": medians, "numerics": numerics,
        "repeats": 2, "complete": True, "command": "c", "versions": {}, "date": "d",
        "device": {"device_kind": "cpu"},
    }  # fmt: skip
    md = xla_cpu._markdown(payload)
    assert "| FetchPush step | 32 s / 30 ms | 21 s / 20 ms | 0.66 |" in md
    assert "FetchPush: default (its own repeat) 0, no-fusion-emitters 0.5" in md
    assert "Partial" not in md


def test_envs_contacts_run_side_by_side_and_are_checked_before_any_compile(monkeypatch, tmp_path):
    from benchmarks import envs as envs_bench

    with pytest.raises(ValueError, match=r"unknown option.*'contacts'"):  # Hand has no contacts
        envs_bench.main(["--tasks", "HandReach", "--contacts", "touched", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="contacts must be one of 'all', 'touched'"):
        envs_bench.main(
            ["--tasks", "FetchPush", "--contacts", "all", "some", "--out", str(tmp_path)]
        )
    cases = []
    row = {"env_steps_per_s": 1.0, "raw_env_steps_per_s": 1.0, "wrapper_overhead": 0.0}
    row.update(compile_s={"step": 0.0}, memory=None)

    def bench_task(name, n, budget, options, mode, raw=True):
        cases.append((n, options))
        return row

    monkeypatch.setattr(envs_bench, "bench_task", bench_task)
    monkeypatch.setattr(envs_bench, "_write", lambda args, results: ("j", "m"))
    envs_bench.main(["--tasks", "FetchPush", "--sizes", "2", "4", "--contacts", "all", "touched"])
    # both contact options at each size before the next size: a ratio compares one size
    assert [(n, o.get("contacts")) for n, o in cases] == [
        (2, "all"), (2, "touched"), (4, "all"), (4, "touched")
    ]  # fmt: skip
    with pytest.raises(ValueError, match=r"ls_iterations must be None or an int >= 1, got 0"):
        envs_bench.main(["--tasks", "FetchPush", "--ls-iterations", "10", "0"])
    assert len(cases) == 4  # nothing measured for the bad value
    envs_bench.main(["--tasks", "FetchPush", "--sizes", "2", "--ls-iterations", "10", "4",
                     "--contacts", "all", "touched"])  # fmt: skip
    assert [(n, o.get("ls_iterations"), o.get("contacts")) for n, o in cases[4:]] == [
        (2, 10, "all"), (2, 10, "touched"), (2, 4, "all"), (2, 4, "touched")
    ]  # fmt: skip


def test_contacts_benchmark_counts_the_references_touching_pairs_against_the_ports(tmp_path):
    from benchmarks import contacts

    contacts.main(["--quick", "--out", str(tmp_path)])
    payload = json.loads(next(tmp_path.glob("contacts-*.json")).read_text())
    (run,) = payload["runs"]
    assert (run["task"], run["policy"], run["episodes"]) == ("FetchReach", "random", 2)
    assert run["substeps"] == 2 * 50 * 20
    rows = {tuple(r["pair"]): r for r in run["rows"]}
    forearm = ("body:table0", "robot0:forearm_roll_link")
    assert rows[forearm]["port_all"] and not rows[forearm]["port_touched"]
    assert rows[("body:table0", "robot0:gripper_link")]["port_touched"]
    assert all(0 <= r["episodes"] <= 2 and r["episodes"] <= r["substeps"] for r in rows.values())
    assert "What the port options leave out" in next(tmp_path.glob("contacts-*.md")).read_text()


def test_presets_settings_are_parsed_and_checked_before_anything_runs(
    monkeypatch, tmp_path, capsys
):
    from benchmarks import presets

    assert presets.parse_setting("preset") == {}
    assert presets.parse_setting("iterations=6,ls_iterations=4,contacts=touched") == {
        "iterations": 6, "ls_iterations": 4, "contacts": "touched"
    }  # fmt: skip
    assert presets.parse_setting("timestep=0.004,n_substeps=10") == {
        "timestep": 0.004, "n_substeps": 10
    }  # fmt: skip
    with pytest.raises(ValueError, match=r"'solver=2' is not k=v with k one of iterations, "):
        presets.parse_setting("solver=2")
    with pytest.raises(ValueError, match=r"ls_iterations must be an int, got 'four'"):
        presets.parse_setting("ls_iterations=four")

    def never(*args):
        raise AssertionError("ran before every setting was checked")

    from envs.fetch import scripted

    monkeypatch.setattr(scripted, "reference_successes", never)
    for bad, message in [
        ("ls_iterations=0", "ls_iterations must be None or an int >= 1, got 0"),
        ("contacts=some", "contacts must be one of 'all', 'touched'"),
        ("solver=2", "'solver=2' is not k=v"),
    ]:
        with pytest.raises(SystemExit):
            presets.main(["--settings", "preset", bad, "--out", str(tmp_path)])
        assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_presets_table_gives_the_parity_tests_verdicts():
    from benchmarks import presets
    from envs.fetch import parity

    ref, port = [1] * 68 + [0] * 32, [1] * 30 + [0] * 70
    want = parity.success_p_value(ref, port)
    assert want < parity.SCRIPTED_ALPHA
    setting = {
        "label": "iterations=2", "success": 0.30, "p_value": want, "differs_from_first": 7,
        "step_ms": 20.5, "physics": {"n_substeps": 20, "timestep": 0.002, "iterations": 2,
                                     "ls_iterations": 10, "contacts": "all"},
        "trajectory": {"grip_m": 2.5e-3, "object_m": 1.2e-3, "passes": False},
    }  # fmt: skip
    payload = {
        "task": "FetchPush", "physics": "fast", "episodes": 100, "reference": ref,
        "settings": [setting], "command": "c", "date": "d", "versions": {},
        "device": {"device_kind": "cpu"},
    }  # fmt: skip
    md = presets.render(payload)
    row = f"| iterations=2 | 20 | 0.002 | 2 / 10 | all | 0.30 | {want:.3g} | fails | 7 |"
    assert row + " 2.50 / 1.20 mm, fails | 20.5 |" in md
    assert "(C MuJoCo, its physics): 0.68" in md


def test_envs_without_the_raw_loop_says_so_in_its_row_and_table(monkeypatch, tmp_path):
    from benchmarks import envs as envs_bench

    calls = []

    def bench_task(name, n, budget, options, mode, raw=True):
        calls.append(raw)
        return {
            "task": name, "n": n, "overrides": options, "env_steps_per_s": 10.0,
            "env_physics_steps_per_s": 200.0, "compile_s": {"reset": 1.0, "step": 2.0},
            "memory": None,
        }  # fmt: skip

    monkeypatch.setattr(envs_bench, "bench_task", bench_task)
    envs_bench.main(["--tasks", "FetchPush", "--sizes", "2", "--no-raw", "--out", str(tmp_path)])
    assert calls == [False]
    md = next(tmp_path.glob("envs-*.md")).read_text()
    assert "| FetchPush | 2 | physics=reference | 10 | 200 | - | 1.0 / 2.0 / - |" in md
    assert "; first calls" not in md  # a JAX row's first call is one step's time
    # On MuJoCo Warp the first calls build its kernels: the row shows them.
    payload = json.loads(next(tmp_path.glob("envs-*.json")).read_text())
    (row,) = payload["results"]
    row["overrides"]["impl"] = "warp"
    row["first_call_s"] = {"reset": 41.5, "step": 38.25}
    assert "| 1.0 / 2.0 / -; first calls 41.5 / 38.2 |" in envs_bench.render(payload)


def test_env_and_raw_are_timed_alternately_from_the_same_rollout_states():
    """The raw loop must step exactly the states the timed env steps started from (on
    MuJoCo Warp, whose work follows a state's contacts, a raw loop stepped from the
    rollout's first states only can be cheaper than the later states the env was timed on),
    and overflow counts every world flagged in any step, read outside the timed calls."""
    from typing import NamedTuple

    import jax.numpy as jnp

    from benchmarks import envs as envs_bench

    class S(NamedTuple):
        pipeline_state: jnp.ndarray
        obs: dict
        info: dict

    started, raw_in = [], []

    def step(s, a):
        started.append(float(s.pipeline_state[0]))
        d = s.pipeline_state + a
        return S(d, {"observation": d}, {"physics_overflow": d > 3.5})

    def raw(d):
        raw_in.append(float(d[0]))
        return d * 2.0

    s0 = S(jnp.array([0.0, 0.5]), {"observation": jnp.zeros(2)}, {})
    out = envs_bench.time_env_and_raw(
        step, raw, s0, [jnp.ones(2)], budget_s=0.0, warmup=2, min_repeats=3,
        overflow=lambda s: s.info["physics_overflow"],
    )  # fmt: skip
    assert raw_in == started == [0.0, 1.0, 2.0, 3.0, 4.0]  # 2 warm-up + 3 timed rounds
    assert out["env"]["repeats"] == out["raw"]["repeats"] == 3
    assert out["overflow_worlds"] == 2 and out["finite"]  # world 0 at 4.0 and 5.0, world 1
    env_only = envs_bench.time_env_and_raw(step, None, s0, [jnp.ones(2)], budget_s=0.0)
    assert env_only["raw"] is None and env_only["overflow_worlds"] is None
    assert env_only["env"]["repeats"] == 5


def test_determinism_digests_and_differences_are_exact():
    import jax
    import numpy as np

    from benchmarks import determinism as det

    a = [np.arange(6, dtype=np.float32).reshape(2, 3), np.array([1, 2], dtype=np.int32)]
    b = [x.copy() for x in a]
    assert det.digest(a) == det.digest(b) and det.max_abs_diff(a, b) == 0.0
    b[0][1, 2] = np.nextafter(b[0][1, 2], np.float32(10))  # one ulp
    assert det.digest(a) != det.digest(b)
    assert det.max_abs_diff(a, b) == pytest.approx(4.76837158203125e-07)
    b = [x.copy() for x in a]
    b[1][0] = 4
    assert det.max_abs_diff(a, b) == 3.0
    # NaN where both have NaN is no difference; NaN against a number is
    nan = [np.array([np.nan, 1.0])]
    assert det.max_abs_diff(nan, [np.array([np.nan, 1.0])]) == 0.0
    assert det.max_abs_diff(nan, [np.array([0.0, 1.0])]) == float("inf")
    inf = [np.array([np.inf, 1.0])]
    assert det.max_abs_diff(inf, [np.array([np.inf, 2.0])]) == 1.0  # inf meets inf: equal
    assert det.max_abs_diff([np.array([-0.0])], [np.array([0.0])]) == 0.0
    assert det.digest([np.array([-0.0])]) != det.digest([np.array([0.0])])
    # same bytes, other shape or dtype: another digest
    assert det.digest([a[0].reshape(3, 2)]) != det.digest([a[0]])
    assert det.digest([a[1].view(np.float32)]) != det.digest([a[1]])
    keys = det.host_arrays({"k": jax.random.key(3), "x": jax.numpy.ones(2)})
    assert [k.dtype for k in keys] == [np.uint32, np.float32]


def _det_process(setting, env_digest="e1", train_digest="t1", differing_epoch=None):
    digests = {p: train_digest for p in ("learner", "stats", "buffer", "sampler", "metrics")}
    epoch = {"digests": digests, "test_success_per_seed": [0.5], "epoch_s": 1.5}
    return {
        "setting": setting,
        "ok": True,
        "pid": 7,
        "seconds": 1.0,
        "device": {"platform": "cpu", "device_kind": "cpu", "slug": "cpu"},
        "env_options": {},
        "sizes": {
            "n_envs": 4,
            "steps": 3,
            "num_envs": 4,
            "cycles_per_epoch": 1,
            "grad_steps_per_cycle": 1,
            "batch_size": 8,
        },
        "env": {"digests": [env_digest, env_digest], "max_abs_diff": 0.0},
        "train": {
            "first_differing_epoch": differing_epoch,
            "digest": train_digest,
            "compile_s": 2.0,
            "runs": [[epoch], [epoch]],
            "max_abs_diff_last_epoch": {"learner": 0.0 if differing_epoch is None else 1e-6},
        },
    }


def test_determinism_summary_tells_a_process_apart_from_a_rerun():
    from benchmarks import determinism as det

    s = det.summarise(
        [
            _det_process("default"),
            _det_process("default", train_digest="t2"),  # a rerun that parted
            _det_process("deterministic-ops", differing_epoch=1),
            {"setting": "deterministic-ops", "ok": False, "returncode": 1, "error": "x"},
            {"setting": "exclude-nondeterministic-ops", "ok": False},
        ]
    )
    assert s["default"] == {
        "processes": 2,
        "failed": 0,
        "env_in_process": True,
        "env_across_processes": True,
        "train_in_process": True,
        "train_across_processes": False,
    }
    # one process finished: no across-process verdict; its two runs parted in epoch 1
    assert s["deterministic-ops"]["train_in_process"] is False
    assert s["deterministic-ops"]["train_across_processes"] is None
    assert s["deterministic-ops"]["failed"] == 1
    assert s["exclude-nondeterministic-ops"]["env_in_process"] is None


def test_determinism_main_writes_after_each_process_and_keeps_failures(tmp_path, monkeypatch):
    from benchmarks import determinism as det

    made = iter(
        [
            {
                "setting": "default",
                "ok": False,
                "returncode": 1,
                "error": "Unknown flag",
                "seconds": 2.0,
            },
            _det_process("default"),
            _det_process("deterministic-ops", env_digest="e2"),
            _det_process("deterministic-ops", env_digest="e3"),
        ]
    )
    monkeypatch.setattr(det, "_run_child", lambda argv, setting: next(made))
    writes, write = [], det._common.write_results
    monkeypatch.setattr(
        det._common,
        "write_results",
        lambda out, name, payload, md: (
            writes.append((len(payload["processes"]), md)) or write(out, name, payload, md)
        ),
    )
    argv = ["--out", str(tmp_path), "--settings", "default", "deterministic-ops"]
    assert det.main(argv) == 0
    assert [n for n, _ in writes] == [2, 3, 4]  # after each process once one has finished
    # a run cut short says what it did not run; the finished one says nothing of the kind
    assert (
        "**Incomplete**: 2 of 4 processes finished before the run stopped; not run: "
        "deterministic-ops (2 processes)." in writes[0][1]
    )
    assert "not run: deterministic-ops (1 process)." in writes[1][1]
    assert "Incomplete" not in writes[2][1]
    (path,) = tmp_path.glob("determinism-pointreach-cpu.json")
    payload = json.loads(path.read_text())
    assert payload["complete"] is True and len(payload["processes"]) == 4
    assert payload["summary"]["deterministic-ops"]["env_across_processes"] is False
    md = path.with_suffix(".md").read_text()
    assert "| deterministic-ops | yes | **no** |" in md
    assert (
        "Settings: default: XLA's defaults; deterministic-ops: XLA_FLAGS "
        "--xla_gpu_deterministic_ops=true." in md
    )
    assert "| 2.0 s | 1.50 s |" in md  # compile and median epoch, side by side per setting
    assert "default failed (rc 1): `Unknown flag`" in md
    path.with_suffix(".md").write_text("stale")
    assert det.main(["--markdown-only", str(path)]) == 0
    assert path.with_suffix(".md").read_text() == md  # the same table from the JSON alone
    # no process finished: nothing to name the file after, nothing written, exit 1
    monkeypatch.setattr(
        det,
        "_run_child",
        lambda argv, setting: {
            "setting": setting,
            "ok": False,
            "returncode": 1,
            "error": "e",
            "seconds": 1.0,
        },
    )
    assert det.main(["--out", str(tmp_path / "none"), "--processes", "1"]) == 1
    assert not (tmp_path / "none").exists()


def test_determinism_arguments_name_the_bad_value_and_the_allowed_ones(capsys):
    from benchmarks import determinism as det

    with pytest.raises(SystemExit):
        det._args(["--settings", "default", "fast"])
    err = capsys.readouterr().err
    assert "unknown 'fast'" in err and "deterministic-ops" in err
    for bad in (["--processes", "0"], ["--epochs", "0"], ["--settings", "default", "default"]):
        with pytest.raises(SystemExit):
            det._args(bad)
    with pytest.raises(SystemExit, match="NoSuchEnv"):
        det.main(["--env", "NoSuchEnv", "--processes", "1"])


def test_determinism_warp_settings_need_warp_lang_and_say_so_before_any_process(
    capsys, monkeypatch
):
    from mujoco.mjx import warp as mjx_warp

    from benchmarks import determinism as det

    assert det._setting_words("deterministic") == (
        "XLA_FLAGS --xla_gpu_deterministic_ops=true, Warp's deterministic atomics (run-to-run)"
    )
    assert det._args([]).settings == list(det.XLA_SETTINGS)  # Warp's only when asked for
    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    monkeypatch.setattr(det, "_run_child", lambda *a: pytest.fail("a process was started"))
    with pytest.raises(SystemExit):
        det.main(["--settings", "default", "warp-run-to-run"])
    err = capsys.readouterr().err
    assert "--settings warp-run-to-run: Warp determinism 'run-to-run' needs warp-lang" in err


def test_determinism_child_repeats_a_cpu_run_bit_for_bit(capsys):
    import jax

    from benchmarks import determinism as det

    sizes = [a for a in TRAIN_TINY[5:] if a != "--set"]  # the --set pairs
    args = det._args(
        ["--seeds", "2", "--epochs", "2", "--steps", "5", "--child", "default"]
        + [f"--set={kv}" for kv in sizes]
    )
    cached = jax.config.jax_enable_compilation_cache
    try:
        r = det.child(args)
    finally:
        jax.config.update("jax_enable_compilation_cache", cached)
    assert r["env"]["digests"][0] == r["env"]["digests"][1] and r["env"]["max_abs_diff"] == 0
    t = r["train"]
    assert t["first_differing_epoch"] is None
    assert set(t["max_abs_diff_last_epoch"].values()) == {0.0}
    assert len(t["runs"]) == 2 and [len(run) for run in t["runs"]] == [2, 2]
    assert all(x["epoch_s"] > 0 for run in t["runs"] for x in run)
    # the epochs did change the state: equal digests are not of an untouched state
    assert t["runs"][0][0]["digests"]["learner"] != t["runs"][0][1]["digests"]["learner"]
    assert r["sizes"]["n_envs"] == 2 * 4
    phases = capsys.readouterr().err  # what the parent passes through as the process runs
    for line in ("env rollout compiled in", "env rollout 2 of 2 in", "train epoch compiled in"):
        assert "determinism [default, pid " in phases and line in phases, line
    assert "train run 2 of 2, epoch 2 of 2 in" in phases


def test_determinism_child_processes_get_their_setting_and_report_back(
    tmp_path, monkeypatch, capsys
):
    from benchmarks import determinism as det

    # A stand-in child: echoes its argv and XLA_FLAGS as the result line, or fails.
    fake = tmp_path / "child.py"
    fake.write_text(
        "import json, os, sys\n"
        "if '--fail' in sys.argv: sys.exit('no such flag')\n"
        "print('compiled', file=sys.stderr)\n"
        "print('noise\\n' * 20000); print('DETERMINISM-RESULT ' + json.dumps("
        "{'argv': sys.argv[1:], 'flags': os.environ['XLA_FLAGS']}))\n"
    )
    monkeypatch.setattr(det, "__file__", str(fake))
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    r = det._run_child(["--seeds", "3"], "deterministic-ops")
    assert r["ok"] and r["argv"] == ["--seeds", "3", "--child", "deterministic-ops"]
    assert r["flags"] == (
        "--xla_force_host_platform_device_count=1 --xla_gpu_deterministic_ops=true"
    )
    bad = det._run_child(["--fail"], "default")
    assert not bad["ok"] and bad["returncode"] == 1 and "no such flag" in bad["error"]
    assert capsys.readouterr().err.splitlines() == ["compiled", "no such flag"]  # as it came


def test_determinism_parent_leaves_the_device_to_its_processes(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    # In a fresh interpreter: main() with the children stubbed must start no JAX backend
    # (on a GPU that would take most of its memory from the processes it starts).
    code = (
        "import sys; from benchmarks import determinism as det\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r}); import test_benchmarks as tb\n"
        "det._run_child = lambda argv, setting: tb._det_process(setting)\n"
        f"assert det.main(['--out', {str(tmp_path)!r}, '--processes', '1']) == 0\n"
        "from jax._src import xla_bridge\n"
        "assert not xla_bridge._backends, xla_bridge._backends\n"
    )
    root = Path(__file__).parents[1]
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert list(tmp_path.glob("determinism-pointreach-cpu.json"))


def test_sb3_tqc_reports_each_level_beside_ours_and_bounds_the_unreached():
    from benchmarks import sb3_tqc

    ours = sb3_tqc._ours(str(sb3_tqc.DEFAULT_OURS))
    assert ours["seeds"] == 3 and ours["curve"][0]["train_s"] > 0
    payload = {
        "ours": {"curve": [{"train_s": 10.0, "env_steps": 1, "test_success": 0.3},
                           {"train_s": 20.0, "env_steps": 2, "test_success": 0.96}]},
        "curve": [{"train_s": 500.0, "env_steps": 25_000, "test_success": 0.25}],
        "clock": {"train_s": 900.0},
    }  # fmt: skip
    rows = {r["level"]: r for r in sb3_tqc._levels(payload)}
    assert rows[0.2]["ratio"] == 50.0 and rows[0.2]["sb3_env_steps"] == 25_000
    assert rows[0.5]["sb3_train_s"] is None and rows[0.5]["ours_train_s"] == 20.0
    assert rows[0.5]["ratio"] is None
    assert sb3_tqc.first_at(payload["curve"], 0.3) is None


def _trace(events, processes):
    meta = [
        {"ph": "M", "name": "process_name", "pid": pid, "args": {"name": name}}
        for pid, name in processes.items()
    ]
    return {"traceEvents": meta + [{"ph": "X", **e} for e in events]}


def test_profile_summary_counts_overlapping_device_streams_once_and_ranks_kernels():
    from benchmarks import profile_epoch as profile

    events = [  # two streams of device 1 (us): busy [0, 30] and [40, 50] -> 40 us
        {"pid": 1, "tid": 1, "name": "loop_add_fusion", "ts": 0, "dur": 20},
        {"pid": 1, "tid": 2, "name": "sm90_xmma_gemm_f32", "ts": 10, "dur": 20},
        {"pid": 1, "tid": 1, "name": "MemcpyD2H", "ts": 40, "dur": 5},
        {"pid": 1, "tid": 1, "name": "loop_add_fusion", "ts": 45, "dur": 5},
        {"pid": 2, "tid": 1, "name": "$python frame", "ts": 0, "dur": 1000},  # host: not counted
    ]
    s = profile.summarise(_trace(events, {1: "/device:GPU:0", 2: "/host:CPU"}), 2, 1e-4)
    assert s["device_busy_s"] == pytest.approx(40e-6)
    assert s["device_busy_fraction"] == pytest.approx(0.4)
    assert s["per_epoch_busy_s"] == pytest.approx(20e-6)
    assert s["kinds"]["xla fusion"] == {"s": 25e-6, "count": 2, "fraction_of_busy": 0.5}
    assert s["kinds"]["matmul"]["s"] == pytest.approx(20e-6)
    assert s["kinds"]["memcpy d2h"]["count"] == 1
    assert s["largest_costs"] == ["xla fusion", "matmul", "memcpy d2h"]
    assert [t["name"] for t in s["top"]] == ["loop_add_fusion", "sm90_xmma_gemm_f32", "MemcpyD2H"]
    # no device process (a CPU run): the host's XLA operations, without Python frames
    host = profile.summarise(_trace(events, {1: "/host:CPU", 2: "/host:CPU"}), 1, 1.0)
    assert host["device_events"].startswith("host") and host["kinds"]["xla fusion"]["count"] == 2
    assert "$python frame" not in [t["name"] for t in host["top"]]


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("MemcpyHtoD", "memcpy h2d"),
        ("Memcpy DtoH (Pinned -> Device)", "memcpy d2h"),
        ("cutlass_80_tensorop_s1688gemm", "matmul"),
        ("input_reduce_fusion_3", "xla fusion"),
        ("_primitive_narrowphase_kernel", "custom kernel"),
    ],
)
def test_profile_tells_kinds_of_device_work_apart(name, kind):
    from benchmarks import profile_epoch as profile

    assert profile.kind(name) == kind


def test_profile_refuses_bad_counts_before_anything_compiles():
    from benchmarks import profile_epoch as profile

    with pytest.raises(SystemExit):
        profile.run(["--epochs", "0"])


def test_profile_traces_an_epoch_and_writes_its_summary(tmp_path):
    from benchmarks import profile_epoch as profile

    payload, md = profile.run(["--env", "PointReach", "--preset", "smoke", "--out", str(tmp_path)])
    s = payload["summary"]
    assert s["device_busy_s"] > 0 and s["kinds"] and len(s["largest_costs"]) <= 3
    assert payload["epoch_s"] > 0 and md.exists() and md.with_suffix(".json").exists()


def test_no_benchmark_script_shadows_a_standard_library_module():
    """``python benchmarks/X.py`` puts ``benchmarks/`` first on ``sys.path``: a script named
    like a standard-library module (e.g. ``profile``, which ``cProfile`` and torch import)
    would replace it for every benchmark."""
    import pathlib
    import sys

    here = pathlib.Path(__file__).resolve().parents[1] / "benchmarks"
    clashes = {p.stem for p in here.glob("*.py")} & set(sys.stdlib_module_names)
    assert not clashes, clashes
