"""jaxher reproduce: experiments as resumable grids of runs, their tables, bad input."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import pytest

from jaxher import cli, experiments, presets, pretrained, reproduce

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _smoke_env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def test_the_dtgsh_table_has_the_papers_cells_and_budget():
    exp = experiments.get("dtgsh-table1")
    assert len(exp.tasks) == 5 and [m.name for m in exp.methods] == [
        "ddpg", "her", "hebp", "cher", "dtgsh",
    ]  # fmt: skip
    assert all(set(exp.paper[t]) == {m.name for m in exp.methods} for t in exp.tasks)
    assert exp.paper["HandManipulateBlockRotateXYZ"]["dtgsh"] == (0.62, 0.02)
    # 50 epochs x 50 cycles x 2 episodes x 16 workers x T
    assert exp.env_steps_per_seed(50) == 4_000_000 and exp.env_steps_per_seed(100) == 8_000_000
    assert exp.method("ddpg").overrides == {"replay.strategy": "none"}


def test_a_cell_trains_the_papers_env_steps_on_the_fast_preset(monkeypatch):
    monkeypatch.setattr(presets, "warp_installed", lambda: True)
    import envs

    monkeypatch.setattr(envs, "make_config", lambda *a, **k: None)  # no warp-lang needed here
    monkeypatch.setattr(reproduce, "_episode_length", lambda task: 50)  # nor a model
    exp = experiments.get("dtgsh-table1")
    plan = reproduce.cell_plan(
        exp, "FetchPush", exp.method("dtgsh"), seeds=3, preset="auto", smoke=False, backend="gpu"
    )
    t = plan.config.train
    assert plan.preset == "fast" and t.sampler == "dtgsh" and plan.seeds == (0, 1, 2)
    assert (t.num_envs, t.cycles_per_epoch, t.grad_steps_per_cycle) == (512, 4, 539)
    assert t.epochs == 40  # ceil(4M / (4 x 512 x 50))
    assert plan.env_options["impl"] == "warp" and plan.env_options["physics"] == "fast"


@pytest.mark.parametrize("task", experiments.get("panda-her").tasks)
def test_panda_her_cells_train_the_her_papers_budget_on_warp(monkeypatch, task):
    """Each Panda task's cell at the HER paper's 16-worker budget on a GPU (plans only: the
    episode length read from the env, nothing compiled, no warp-lang needed)."""
    import envs

    length = reproduce._episode_length(task)  # the env's own, on MJX's JAX code
    assert length == (100 if task == "PandaStack" else 50)
    monkeypatch.setattr(presets, "warp_installed", lambda: True)
    monkeypatch.setattr(envs, "make_config", lambda *a, **k: None)
    monkeypatch.setattr(reproduce, "_episode_length", lambda _: length)
    exp = experiments.get("panda-her")
    plan = reproduce.cell_plan(
        exp, task, exp.method("her"), seeds=exp.seeds_for(task), preset="fast", smoke=False,
        backend="gpu",
    )  # fmt: skip
    t = plan.config.train
    assert plan.env_options["impl"] == "warp" and "physics" not in plan.env_options
    assert (t.sampler, t.num_envs, t.cycles_per_epoch, plan.seeds) == ("her", 512, 4, (0, 1, 2))
    per_epoch = t.cycles_per_epoch * t.num_envs * length
    assert (t.epochs - 1) * per_epoch < exp.env_steps_per_seed(length, task) <= t.epochs * per_epoch
    assert exp.paper == {} and exp.has(task, "her")


def _gpu_cell_plan(
    monkeypatch, task: str, method: str, experiment: str = "dtgsh-table1"
) -> presets.Plan:
    monkeypatch.setattr(presets, "warp_installed", lambda: True)
    import envs

    monkeypatch.setattr(envs, "make_config", lambda *a, **k: None)  # no warp-lang needed here
    length = lambda task: 100 if task.startswith("Hand") else 50
    monkeypatch.setattr(reproduce, "_episode_length", length)
    exp = experiments.get(experiment)
    return reproduce.cell_plan(
        exp, task, exp.method(method), seeds=exp.seeds_for(task), preset="fast", smoke=False,
        backend="gpu",
    )  # fmt: skip


def test_a_preset_note_names_only_what_the_run_uses(monkeypatch):
    egg = _gpu_cell_plan(monkeypatch, "HandManipulateEggFull", "her")
    assert "physics" not in egg.env_options
    assert any("HandManipulateEggFull: reference physics" in n for n in egg.notes)
    # physics chosen by the caller: no note that the preset chose the reference physics
    plan = presets.resolve(
        "HandManipulateEggFull",
        preset="fast",
        sampler="her",
        seeds=3,
        env_options={"physics": "fast"},
        backend="gpu",
    )
    assert plan.env_options["physics"] == "fast"
    assert not any("reference physics" in n for n in plan.notes)
    # Warp chosen by the preset: the run says it is not repeated bit for bit; not so where
    # the caller picked the implementation
    assert egg.env_options["impl"] == "warp"
    assert any("not repeated bit for bit" in n for n in egg.notes)
    jax_plan = presets.resolve(
        "FetchPush", preset="fast", sampler="her", seeds=3, env_options={"impl": "jax"},
        backend="gpu",
    )  # fmt: skip
    assert jax_plan.env_options["impl"] == "jax"
    assert not any("bit for bit" in n or "MuJoCo Warp" in n for n in jax_plan.notes)


RESULTS = ROOT / "benchmarks" / "results"
COMMITTED_CELLS = sorted(
    p.parent for name in experiments.registered() for p in (RESULTS / name).glob("*/*/config.json")
)


def test_the_committed_tables_have_cells():
    assert {c.parent.parent.name for c in COMMITTED_CELLS} >= {
        "dtgsh-table1",
        "jaco-stitching",
        "curriculum-thesis",
        "panda-her",
    }


@pytest.mark.parametrize(
    "cell", COMMITTED_CELLS, ids=lambda p: f"{p.parent.parent.name}-{p.parent.name}-{p.name}"
)
def test_every_committed_cell_is_the_run_the_command_trains(cell, monkeypatch):
    """Each committed cell is what ``jaxher reproduce EXPERIMENT`` would train and resume."""
    from jaxher import runner

    held = runner.read_plan(str(cell))
    plan = _gpu_cell_plan(monkeypatch, cell.parent.name, cell.name, cell.parent.parent.name)
    assert held.same_run(plan), (held.to_dict(), plan.to_dict())
    assert held.config.train.epochs == plan.config.train.epochs


def test_a_tables_figure_names_dashed_lines_only_where_it_draws_them():
    from jaxher import plot

    assert plot.grid_title("t", None) == "t"
    assert plot.grid_title("t", {"PandaPush": {"DDPG+HER": None}}) == "t"
    assert plot.grid_title("t", {"A": {"x": None}, "B": {"x": (0.5, 0.1)}}) == (
        "t (dashed: published mean)"
    )


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"name": "table9"}, "unknown experiment 'table9'; allowed: dtgsh-table1"),
        ({"tasks": ["FetchSlide"]}, "unknown task 'FetchSlide' for experiment 'dtgsh-table1'"),
        ({"methods": ["sac"]}, "unknown method 'sac' for experiment 'dtgsh-table1'"),
        ({"preset": "turbo"}, "unknown preset 'turbo'"),
        ({"jobs": 0}, r"jobs must be an int >= 1 \(cells trained at once\), got 0"),
        ({"jobs": 1.5}, "jobs must be an int >= 1"),
    ],
)
def test_bad_names_are_refused_before_anything_is_built(tmp_path, kwargs, needle, monkeypatch):
    import envs

    monkeypatch.setattr(envs, "make", lambda *a, **k: pytest.fail("an env was built"))
    kwargs = {"name": "dtgsh-table1", "root": str(tmp_path / "root"), **kwargs}
    with pytest.raises(ValueError, match=needle):
        reproduce.reproduce(kwargs.pop("name"), **kwargs, log=None)
    assert not (tmp_path / "root").exists()


def test_a_root_of_another_experiment_is_refused(tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    (root / "experiment.json").write_text(json.dumps({"experiment": "point-her", "smoke": False}))
    with pytest.raises(SystemExit, match="holds experiment 'point-her', not 'dtgsh-table1'"):
        cli.main(["reproduce", "dtgsh-table1", "--root", str(root)])
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "mine.txt").write_text("x")
    with pytest.raises(SystemExit, match="is not empty and holds no jaxher experiment"):
        cli.main(["reproduce", "point-her", "--root", str(tmp_path / "other")])


def _cells_done(root: pathlib.Path) -> int:
    done = 0
    for summary in root.glob("*/*/summary.json"):
        try:
            s = json.loads(summary.read_text())
        except json.JSONDecodeError:
            continue
        done += s.get("status") == "done"
    return done


def test_the_point_experiment_runs_its_grid_writes_its_table_and_continues_after_a_kill(
    tmp_path,
):
    """HER against DDPG on the toy tasks through `jaxher reproduce`; the process is killed
    (SIGKILL) after its first cell, and a rerun skips that cell and runs the others."""
    root = tmp_path / "point"
    argv = [sys.executable, "-m", "jaxher.cli", "reproduce", "point-her", "--root", str(root),
            "--seeds", "2"]  # fmt: skip
    proc = subprocess.Popen(argv, env=_smoke_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)  # fmt: skip
    deadline = time.time() + 300
    while _cells_done(root) < 1 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    first = sorted(p.parent.name + "/" + p.name for p in root.glob("*/*") if p.is_dir())
    assert _cells_done(root) >= 1 and "PointReach/ddpg" in first
    before = (root / "PointReach" / "ddpg" / "summary.json").read_text()

    out = subprocess.run(argv, env=_smoke_env(), capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "PointReach / DDPG (done)" in out.stdout
    assert (root / "PointReach" / "ddpg" / "summary.json").read_text() == before, "redone"
    table = json.loads((root / "table.json").read_text())
    assert table["experiment"] == "point-her" and set(table["cells"]) == {"PointReach", "PointPush"}
    for task, row in table["cells"].items():
        for method, cell in row.items():
            assert cell["done"] and len(cell["seeds"]) == 2, (task, method)
            assert cell["median"] == pytest.approx(sum(cell["seeds"]) / 2)
            assert cell["env_steps_per_seed"] > 0 and cell["train_s"] > 0
            assert cell["paper_mean"] is None and cell["gymnasium_success"] is None
    # HER's claim on the toy reach task: hindsight goals make the sparse reward learnable
    reach = table["cells"]["PointReach"]
    assert reach["her"]["median"] > reach["ddpg"]["median"] + 0.3, reach
    assert (root / "table.png").read_bytes()[:4] == b"\x89PNG"
    assert "| DDPG+HER |" in (root / "table.md").read_text()

    # a cell that holds another configuration is reported and left alone, never overwritten
    config = root / "PointPush" / "her" / "config.json"
    record = json.loads(config.read_text())
    record["config"]["ddpg"]["lr_actor"] = 0.5
    config.write_text(json.dumps(record))
    kept = config.read_text()
    code = cli.main(["reproduce", "point-her", "--root", str(root), "--seeds", "2"])
    assert code == cli.EXIT_CELLS_SKIPPED
    assert config.read_text() == kept


def _smoke_cli(root, experiment: str, *args: str, timeout: int) -> dict:
    """``jaxher reproduce EXPERIMENT --smoke --seeds 1`` through the CLI; its table.json.
    -O0 for LLVM: the same programs, compiled in about two thirds of -O1's time on two
    cores."""
    env = {**_smoke_env(), "XLA_FLAGS": "--xla_cpu_use_fusion_emitters=false "
           "--xla_backend_optimization_level=0"}  # fmt: skip
    argv = [sys.executable, "-m", "jaxher.cli", "reproduce", experiment, "--smoke",
            "--seeds", "1", "--root", str(root), *args]  # fmt: skip
    out = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-4000:]
    return json.loads((root / "table.json").read_text())


def _smoke_column(tmp_path, task: str, methods: tuple[str, ...] | None = None) -> dict:
    """One task's cells of the paper's table (``methods``, default all five) at toy sizes,
    through the CLI."""
    root = tmp_path / "smoke"
    extra = ["--methods", ",".join(methods)] if methods else []
    table = _smoke_cli(root, "dtgsh-table1", "--tasks", task, *extra, timeout=1800)
    assert set(table) >= {"experiment", "device", "versions", "cells"}
    row = table["cells"][task]
    assert list(row) == ["ddpg", "her", "hebp", "cher", "dtgsh"]
    for name, cell in row.items():
        if methods and name not in methods:
            assert not cell["done"] and cell["median"] is None
            continue
        assert cell["done"] and len(cell["seeds"]) == 1 and cell["env_steps_per_seed"] > 0
        assert cell["paper_mean"] is not None and cell["paper_std"] is not None
        keys = {"seeds", "median", "paper_mean", "paper_std", "env_steps_per_seed", "train_s",
                "gymnasium_success", "done"}  # fmt: skip
        assert keys <= set(cell)
    untouched = [t for t in table["cells"] if t != task]
    assert all(not c["done"] for t in untouched for c in table["cells"][t].values())
    return table, root


@pytest.mark.slow
def test_all_25_cells_of_the_dtgsh_table_run_at_toy_sizes(tmp_path):
    table = _smoke_cli(tmp_path / "all", "dtgsh-table1", timeout=14400)
    assert all(c["done"] for row in table["cells"].values() for c in row.values())


@pytest.mark.slow
def test_the_jaco_stitching_grid_runs_at_toy_sizes(tmp_path):
    """Every jaco-stitching cell through the CLI at toy sizes, one seed (the Jaco models'
    MJX programs: several minutes on two cores)."""
    cells = _smoke_cli(tmp_path / "jaco", "jaco-stitching", timeout=3600)["cells"]
    assert {t: set(row) for t, row in cells.items()} == {
        "JacoReach": {"her"}, "JacoPick": {"her"}, "JacoPlace": {"her"},
        "JacoPickAndPlace": {"naive", "transition"},
    }  # fmt: skip
    assert all(c["done"] and len(c["seeds"]) == 1 for row in cells.values() for c in row.values())


def _toy_stitching(monkeypatch) -> experiments.Experiment:
    """A stitched experiment on the point tasks: PointPush as a chain of two PointPush
    policies (the second takes over where the first ended)."""
    import jax.numpy as jnp

    from jaxher import skills

    def two_pushes(first, second):
        observe = lambda o: (o["observation"], o["desired_goal"])
        done = lambda o: jnp.linalg.norm(o["achieved_goal"] - o["desired_goal"]) < 0.05
        return (skills.skill_from_policy("push", first, observe, done, 10),
                skills.skill_from_policy("again", second, observe, done, 10))  # fmt: skip

    monkeypatch.setitem(skills.CHAINS, "two_pushes", two_pushes)
    stitched = dict(skills=("PointPush", "PointPush"), chain="two_pushes")
    exp = experiments.Experiment(
        name="toy-stitching",
        title="toy",
        tasks=("PointReach", "PointPush"),
        methods=(
            experiments.Method("her", "DDPG+HER", "her"),
            experiments.Method("naive", "naive", "her", stitch="naive", **stitched),
            experiments.Method(
                "transition",
                "transition",
                "her",
                stitch="transition",
                stitch_options={"time_limit": 5},
                **stitched,
            ),
        ),
        paper={"PointPush": {"naive": (0.2, None)}},
        workers=1,
        task_methods={"PointReach": ("her",), "PointPush": ("her", "naive", "transition")},
    )
    monkeypatch.setitem(experiments.EXPERIMENTS, exp.name, exp)
    return exp


def test_stitched_cells_chain_the_skill_cells_policies_seed_by_seed(tmp_path, monkeypatch):
    import jax
    import numpy as np

    import envs
    from jaxher import pretrained, skills

    exp = _toy_stitching(monkeypatch)
    root = str(tmp_path / "toy")
    lines = []
    # a stitched cell alone: its skill cell is not there yet
    reproduce.reproduce(exp.name, root=root, methods=["naive"], smoke=True, seeds=2,
                        log=lines.append)  # fmt: skip
    assert any("needs the finished PointPush / her cell" in x for x in lines), lines
    table = reproduce.reproduce(exp.name, root=root, methods=["her", "naive"], smoke=True,
                                seeds=2, log=lines.append)  # fmt: skip
    cells = table["cells"]
    assert set(cells["PointReach"]) == {"her"}  # only the table's cells
    c = cells["PointPush"]["naive"]
    assert c["done"] and len(c["seeds"]) == 2 and all(0 <= r <= 1 for r in c["seeds"])
    # the naive cell's figures are the chain of the skill cell's own seeds, as one would build it
    policies = pretrained.from_run(tmp_path / "toy" / "PointPush" / "her")
    plan = reproduce.cell_plan(exp, "PointPush", exp.method("naive"), seeds=2, preset="auto",
                               smoke=True)  # fmt: skip
    env = envs.make("PointPush", **plan.env_options)
    for policy, rate in zip(policies, c["seeds"], strict=True):
        chain = skills.make_chain(env, skills.CHAINS["two_pushes"](policy, policy))
        key = jax.random.split(jax.random.fold_in(jax.random.key(policy.meta["seed"]), 1))[1]
        result = chain.run(key, plan.config.train.n_test_episodes)
        np.testing.assert_allclose(float(result.success.mean()), rate)
    # a rerun leaves finished cells alone; the table shows blanks where a task has no cell
    lines.clear()
    reproduce.reproduce(exp.name, root=root, methods=["her", "naive"], smoke=True, seeds=2,
                        log=lines.append)  # fmt: skip
    assert "  done" in lines and not any("seed 0: test success" in x for x in lines)
    md = (tmp_path / "toy" / "table.md").read_text()
    assert "| naive |  | " in md and "/ 0.20" in md and "| transition |  | not run |" in md


@pytest.mark.slow
def test_a_transition_cell_trains_a_transition_into_the_second_skill(tmp_path, monkeypatch):
    exp = _toy_stitching(monkeypatch)
    root = tmp_path / "toy"
    table = reproduce.reproduce(exp.name, root=str(root), methods=["her", "transition"],
                                smoke=True, seeds=1, log=None)  # fmt: skip
    c = table["cells"]["PointPush"]["transition"]
    assert c["done"] and len(c["seeds"]) == 1 and 0 <= c["seeds"][0] <= 1
    summary = json.loads((root / "PointPush" / "transition" / "summary.json").read_text())
    history = summary["stitch"][0]["transitions"]["again"]
    assert len(history["proximity_loss"]) == 1 and len(history["test_success"]) == 1
    assert len(summary["stitch"][0]["skill_success"]) == 2
    config = json.loads((root / "PointPush" / "transition" / "config.json").read_text())
    assert config["stitch_options"]["rounds"] == 1 and config["skills"] == {
        "PointPush": os.path.join("PointPush", "her")
    }


def test_a_stitched_method_of_unknown_pieces_is_refused_before_anything_runs(tmp_path, monkeypatch):
    exp = _toy_stitching(monkeypatch)
    bad = dataclasses.replace(exp.method("naive"), chain="three_pushes")
    monkeypatch.setitem(
        experiments.EXPERIMENTS,
        exp.name,
        dataclasses.replace(exp, methods=(exp.method("her"), bad, exp.method("transition"))),
    )
    with pytest.raises(ValueError, match="unknown chain 'three_pushes'; allowed: "):
        reproduce.reproduce(exp.name, root=str(tmp_path / "r"), smoke=True, log=None)
    assert not (tmp_path / "r").exists()


def test_the_jaco_stitching_experiment_names_its_cells():
    exp = experiments.get("jaco-stitching")
    assert exp.has("JacoPick", "her") and not exp.has("JacoPick", "naive")
    assert exp.has("JacoPickAndPlace", "transition") and not exp.has("JacoPickAndPlace", "her")
    assert exp.paper["JacoPickAndPlace"]["naive"] == (0.2, None)
    assert exp.method("transition").skills == ("JacoPick", "JacoPlace")
    # the HER paper's 16-worker budget: 50 x 50 x 2 x 16 episodes of 50 steps
    assert exp.env_steps_per_seed(50) == 4_000_000


def test_an_experiment_with_maps_draws_each_finished_cell_once(tmp_path, monkeypatch):
    """A finished cell of an experiment with ``heatmap`` gets its task-space map, shown in
    the table; a rerun of the finished grid leaves the map alone."""
    exp = dataclasses.replace(
        experiments.get("point-her"), tasks=("PointReach",), methods=(experiments._HER,),
        heatmap=6,
    )  # fmt: skip
    monkeypatch.setitem(experiments.EXPERIMENTS, "point-her", exp)
    root = tmp_path / "maps"
    said: list[str] = []
    reproduce.reproduce("point-her", root=str(root), seeds=1, smoke=True, log=said.append)
    cell = root / "PointReach" / "her"
    held = json.loads((cell / "heatmap.json").read_text())
    assert held["grid"] == reproduce.SMOKE_GRID and held["epoch"] == 1
    assert (cell / "heatmap.png").read_bytes()[:4] == b"\x89PNG"
    assert any(s.startswith("task-space map of seed 0: ") for s in said), said
    table = json.loads((root / "table.json").read_text())
    assert table["cells"]["PointReach"]["her"]["heatmap"] == held
    md = (root / "table.md").read_text()
    assert "| PointReach | DDPG+HER | 4 x 4, seed 0 |" in md
    assert "[map](PointReach/her/heatmap.png)" in md
    stamp = (cell / "heatmap.json").stat().st_mtime_ns
    said.clear()
    reproduce.reproduce("point-her", root=str(root), seeds=1, smoke=True, log=said.append)
    assert (cell / "heatmap.json").stat().st_mtime_ns == stamp
    assert not any(s.startswith("task-space map") for s in said), said


def test_a_tables_legend_names_only_the_columns_its_cells_have():
    def table(gym, paper, task="FetchPush"):
        cell = {"gymnasium_success": gym, "paper_mean": paper}
        return {"cells": {task: {"her": cell, "dtgsh": {**cell, "gymnasium_success": None}}}}

    assert reproduce._cell_legend(table([0.9, 1.0], 0.5)) == (
        "Each cell: our median of the seeds' final test success [min-max], the median score "
        "of the final policies in gymnasium-robotics' own env (gym), and the paper's mean ± std."
    )
    assert reproduce._cell_legend(table([0.9], None, "PandaPush")) == (
        "Each cell: our median of the seeds' final test success [min-max] and the median "
        "score of the final policies in panda-gym's own env (gym)."
    )
    both = table([0.9], None)
    both["cells"].update(table([0.8], None, "PandaPush")["cells"])
    assert "in gymnasium-robotics' and panda-gym's own env (gym)" in reproduce._cell_legend(both)
    assert reproduce._cell_legend(table(None, 0.5)).endswith(
        "[min-max] and the paper's mean ± std."
    )
    assert reproduce._cell_legend(table(None, None)) == (
        "Each cell: our median of the seeds' final test success [min-max]."
    )
    # the committed tables say what their cells show
    for name in ("dtgsh-table1", "curriculum-thesis", "jaco-stitching", "panda-her"):
        committed = reproduce.read_table(str(RESULTS / name))
        md = (RESULTS / name / "table.md").read_text()
        assert reproduce._cell_legend(committed) in md, name


def test_cells_whose_original_package_is_missing_train_unscored_and_say_so(monkeypatch):
    from envs import reference

    said = []
    monkeypatch.setattr(reference, "require", lambda name=None: None)  # as where it imports
    assert reproduce._scoring_episodes("PandaPush", 20, said.append) == 20
    assert reproduce._scoring_episodes("PointReach", 20, said.append) == 0  # a task of our own
    assert reproduce._scoring_episodes("PandaPush", 0, said.append) == 0
    assert said == []

    def missing(name=None):
        raise ImportError("No module named 'panda_gym'")

    monkeypatch.setattr(reference, "require", missing)
    assert reproduce._scoring_episodes("PandaPush", 20, said.append) == 0
    assert said == [
        "jaxher: PandaPush's cells are not scored in panda-gym (No module named 'panda_gym')"
    ]


def _sleeper(marks, i: int, seconds: float = 0.3, code: int = 0) -> list[str]:
    """A process that says hello, marks its start and end (wall clock) and exits ``code``."""
    script = (
        "import sys, time; from pathlib import Path; d = Path(sys.argv[1]); i = sys.argv[2]; "
        "(d / f'start-{i}').write_text(repr(time.time())); print('hello', i); "
        f"time.sleep({seconds}); (d / f'end-{{i}}').write_text(repr(time.time())); "
        f"sys.exit({code})"
    )
    return [sys.executable, "-c", script, str(marks), str(i)]


def test_run_processes_runs_at_most_jobs_at_a_time_in_order_with_prefixed_output(tmp_path):
    said = []
    commands = [(f"[{i}] ", _sleeper(tmp_path, i, code=4 if i == 3 else 0)) for i in range(5)]
    codes, stopped = reproduce.run_processes(commands, 2, log=said.append)
    assert codes == [0, 0, 0, 4, 0] and stopped is None
    assert sorted(said) == [f"[{i}] hello {i}" for i in range(5)]
    spans = [
        (float((tmp_path / f"start-{i}").read_text()), float((tmp_path / f"end-{i}").read_text()))
        for i in range(5)
    ]
    most = max(sum(a <= t < b for a, b in spans) for t, _ in spans)
    assert most == 2, spans  # two at once, never three
    starts = [a for a, _ in spans]
    assert max(starts[:2]) < min(starts[2:])  # the queue's head first


def test_run_processes_passes_sigterm_on_and_starts_nothing_after_it(tmp_path):
    """The running processes get the SIGTERM (each exits 143 as a jaxher run does); the
    queued one never starts."""
    handler = (
        "import signal, sys, time\n"
        "signal.signal(signal.SIGTERM, lambda *a: (print('saving'), sys.exit(143)))\n"
        "print('ready', flush=True)\n"
        "time.sleep(60)\n"
    )
    said, ready = [], []

    def log(line):
        said.append(line)
        if line.endswith("ready"):
            ready.append(line)
            if len(ready) == 2:  # both handlers set: the grid gets a SIGTERM
                os.kill(os.getpid(), signal.SIGTERM)

    commands = [(f"[{i}] ", [sys.executable, "-c", handler]) for i in range(3)]
    before = signal.getsignal(signal.SIGTERM)
    t0 = time.time()
    codes, stopped = reproduce.run_processes(commands, 2, log=log)
    assert time.time() - t0 < 30  # not the sleepers' 60 s
    assert codes == [143, 143, None] and stopped == "terminated"
    assert sorted(s for s in said if s.endswith("saving")) == ["[0] saving", "[1] saving"]
    assert signal.getsignal(signal.SIGTERM) is before  # the caller's handler back


def test_a_childs_exit_codes_are_the_clis():
    assert reproduce._CHILD_SKIPPED == cli.EXIT_CELLS_SKIPPED
    assert reproduce._CHILD_STOPPED == {
        cli.EXIT_INTERRUPTED: "interrupted",
        cli.EXIT_TERMINATED: "terminated",
    }


def test_cells_trained_in_processes_of_their_own_train_as_in_one(tmp_path):
    """`--jobs 2`: the two PointReach cells at once, a process each, give the runs of one
    process training them one after the other (same seeds, same device)."""
    env = {**_smoke_env(), "XLA_FLAGS": "--xla_cpu_use_fusion_emitters=false "
           "--xla_backend_optimization_level=0"}  # fmt: skip
    outs = {}
    for jobs in (1, 2):
        argv = [sys.executable, "-m", "jaxher.cli", "reproduce", "point-her", "--smoke",
                "--seeds", "1", "--tasks", "PointReach", "--jobs", str(jobs),
                "--root", str(tmp_path / f"j{jobs}")]  # fmt: skip
        out = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=900)
        assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-4000:]
        outs[jobs] = out.stdout
    assert "2 cell(s) to train, 2 at a time" in outs[2]
    assert "[PointReach/her] == point-her: PointReach / DDPG+HER (new)" in outs[2]
    for method in ("ddpg", "her"):
        rows = [
            [json.loads(line)["per_seed"] for line in
             (tmp_path / f"j{jobs}" / "PointReach" / method / "metrics.jsonl").open()]
            for jobs in (1, 2)
        ]  # fmt: skip
        assert rows[0] == rows[1] and len(rows[0]) == 1, method
    tables = [json.loads((tmp_path / f"j{j}" / "table.json").read_text()) for j in (1, 2)]
    for t in tables:
        assert set(t["cells"]["PointReach"]) == {"ddpg", "her"}
        assert all(c["done"] for c in t["cells"]["PointReach"].values())
    assert not list((tmp_path / "j2").glob(".*.tmp")) and not list(
        (tmp_path / "j2").glob(".table.*")
    )
    # every finished cell keeps its seeds' policies, the same bytes either way
    policy = "PointReach/{}/policies/seed-0/policy.msgpack"
    for method in ("ddpg", "her"):
        kept = [(tmp_path / f"j{j}" / policy.format(method)).read_bytes() for j in (1, 2)]
        assert kept[0] == kept[1], method
        loaded = pretrained.load((tmp_path / "j2" / policy.format(method)).parent)
        assert (loaded.meta["seed"], loaded.meta["epochs"]) == (0, 1)
    # a rerun finds both cells finished and starts no process; policies removed from a
    # finished cell are written again from its checkpoint
    gone = tmp_path / "j2" / "PointReach" / "her" / "policies"
    shutil.rmtree(gone)
    again = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "0 cell(s) to train" in again.stdout, again.stdout[-2000:]
    assert (gone / "seed-0" / "policy.msgpack").read_bytes() == kept[1]


def test_cells_in_processes_are_reported_by_their_exit_codes(tmp_path, monkeypatch):
    exp = experiments.get("point-her")
    plans = {(t, m.name): None for t in exp.tasks for m in exp.methods}  # all new: no dirs
    seen = {}

    def run(commands, jobs, env, log):
        seen.update(commands=commands, jobs=jobs, env=env)
        return [0, 4, 1, None], None

    monkeypatch.setattr(reproduce, "run_processes", run)
    cells, (skipped, failed, stopped) = reproduce._train_in_processes(
        exp, plans, str(tmp_path), 2, {"A": "1"}, lambda _: None, ["--smoke"]
    )
    assert cells == set(plans) and seen["jobs"] == 2 and seen["env"] == {"A": "1"}
    prefix, argv = seen["commands"][1]
    assert prefix == "[PointReach/her] "
    assert argv[1:] == ["-m", "jaxher.cli", "reproduce", "point-her", "--tasks", "PointReach",
                        "--methods", "her", "--smoke"]  # fmt: skip
    assert skipped == [str(tmp_path / "PointReach" / "her")]  # exit 4: left alone
    assert failed == [str(tmp_path / "PointPush" / "ddpg")]  # exit 1
    assert stopped is None  # PointPush/her never started: neither skipped nor failed

    monkeypatch.setattr(reproduce, "run_processes", lambda *a, **k: ([143, 0, None, None], None))
    _, (skipped, failed, stopped) = reproduce._train_in_processes(
        exp, plans, str(tmp_path), 2, {}, lambda _: None, []
    )
    assert (skipped, failed, stopped) == ([], [], "terminated")
