"""``jaxher reproduce``: a published experiment as a resumable grid of run directories.

    jaxher.reproduce.reproduce("dtgsh-table1", root="runs/reproduce/dtgsh-table1", seeds=3)

Every cell (task x method, :mod:`jaxher.experiments`) is one run of :mod:`jaxher.runner` in
``<root>/<task>/<method>``, all seeds vmapped, trained for the paper's env steps a seed on
a preset's sizes (``"auto"``: the ``fast`` preset on a GPU). A rerun skips finished cells and
resumes unfinished ones from their newest checkpoint; a cell whose directory does not hold
this cell's run (another configuration, or a damaged ``config.json``) is reported and left
alone. A stitched cell (a method with ``stitch``, e.g. ``jaco-stitching``'s) trains no
policy of its own task: once the cells of its skills are finished, it chains their policies
seed by seed (:mod:`jaxher.skills`), trains transition policies where the method asks for
them, and scores the chain in its task's env. After each cell ``<root>/table.md``,
``table.json`` and ``table.png`` are rewritten from every cell under the root. With
``jobs=N`` the cells train N at a time, each in a process of its own on the same
accelerator (:func:`run_processes`).
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from jaxher import experiments, presets, runner
from jaxher.rundir import RunDir, read_json, write_json

__all__ = ["cell_plan", "read_table", "reproduce", "run_processes", "write_table"]

ROOT_FILE = "experiment.json"


@functools.cache
def _episode_length(task: str) -> int:
    import envs

    return envs.make(task).episode_length


def cell_plan(
    exp: experiments.Experiment,
    task: str,
    method: experiments.Method,
    *,
    seeds: int,
    preset: str,
    smoke: bool,
    backend: str | None = None,
) -> presets.Plan:
    """The plan of one cell: the preset's sizes, the method, epochs for the paper's budget
    (one epoch of the ``smoke`` preset with ``smoke``)."""
    overrides = {**exp.overrides, **method.overrides}
    if smoke:  # toy sizes: the experiment's test count too
        overrides.pop("train.n_test_episodes", None)
    plan = presets.resolve(
        task,
        preset="smoke" if smoke else preset,
        sampler=method.sampler,
        seeds=seeds,
        overrides=overrides,
        backend=backend,
    )
    if smoke or method.stitch:  # a stitched cell: its learner's epochs are the method's
        return plan
    T = _episode_length(task)
    return plan.with_epochs(presets.epochs_for(plan, exp.env_steps_per_seed(T, task), T))


def _check_root(root: str, exp: experiments.Experiment, smoke: bool) -> None:
    path = os.path.join(root, ROOT_FILE)
    if os.path.isfile(path):
        try:
            with open(path) as f:
                held = json.load(f)
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{path} is not readable ({err}); give another --root") from None
        if held.get("experiment") != exp.name or bool(held.get("smoke")) != smoke:
            what = f"{held.get('experiment')!r}" + (" (smoke)" if held.get("smoke") else "")
            raise ValueError(
                f"--root {root} holds experiment {what}, not {exp.name!r}"
                + (" (smoke)" if smoke else "")
                + "; give another --root"
            )
    elif os.path.isdir(root) and os.listdir(root):
        raise ValueError(f"--root {root} is not empty and holds no jaxher experiment")


def _cell_state(run: RunDir, plan: presets.Plan) -> str:
    """``"new"``, ``"done"``, ``"resume"`` or a reason to leave the cell alone."""
    if not os.path.exists(run.path):
        return "new"
    if not run.exists():
        if os.path.isdir(run.path) and not os.listdir(run.path):
            return "new"
        return f"{run.path} holds files but no jaxher run"
    try:
        held = runner.read_plan(run.path)
    except (ValueError, FileNotFoundError) as err:
        return str(err)
    if not held.same_run(plan):
        return f"{run.path} holds a run of another configuration"
    summary = run.read_summary() or {}
    if (
        summary.get("status") == "done"
        and summary.get("epochs_done", 0) >= plan.config.train.epochs
    ):
        return "done"
    return "resume"


def reproduce(
    name: str,
    *,
    root: str | None = None,
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    seeds: int | None = None,
    preset: str = "auto",
    smoke: bool = False,
    gymnasium_eval: int = 20,
    time_budget: float | None = None,
    checkpoint_every: int = 5,
    jobs: int = 1,
    cell_args: Sequence[str] = (),
    log: Callable[[str], None] | None = print,
) -> dict[str, Any]:
    """Runs (or continues) the cells of experiment ``name``; returns the table (``table.json``).

    Args:
      name: a registered experiment (:func:`jaxher.experiments.registered`).
      root: the experiment's directory (default ``runs/reproduce/<name>``, with ``-smoke``).
      tasks, methods: the cells to run (default all); the table shows every cell under root.
      seeds: seeds a cell, vmapped (default the experiment's for each task, else 3).
      preset: sizes of the cells (:data:`jaxher.presets.PRESETS`).
      smoke: every cell for one epoch of the ``smoke`` preset (toy sizes, e.g. on a CPU).
      gymnasium_eval: episodes a seed in the original env (gymnasium-robotics', panda-gym's)
        for each finished cell whose task has one (0: off; never with ``smoke``; left out,
        with a log line, where the original's package does not import).
      time_budget: training seconds a cell may take in this call (then it is saved and the
        next cell starts; a rerun continues it).
      checkpoint_every: epochs between a cell's checkpoints.
      jobs: cells trained at once, each in a process of its own (``jaxher reproduce`` of that
        cell) on the same accelerator, which one small cell leaves partly idle; each process
        gets ``0.9 / jobs`` of the GPU's memory (``XLA_PYTHON_CLIENT_MEM_FRACTION``, unless
        set) and its output lines are prefixed with its cell. Stitched cells run here once
        the others are finished. 1: every cell in this process, one after another.
      cell_args: further ``jaxher reproduce`` arguments for the processes of ``jobs`` (the
        CLI passes its caches and Warp mode).

    Returns:
      The table, with ``root``, ``skipped`` (cells left alone), ``failed`` (cells whose
      process failed, with ``jobs``) and ``stopped`` (``"interrupted"`` or ``"terminated"``
      where a signal stopped the grid, else None).

    Raises:
      ValueError: for an unknown experiment, task, method or preset, or a root that holds
        another experiment, before anything is built.
    """
    exp = experiments.get(name)
    chosen_tasks, chosen_methods = exp.select(
        list(tasks) if tasks else None, list(methods) if methods else None
    )
    presets.resolve_preset(preset, "cpu")  # an unknown preset fails here, before any build
    if seeds is not None and seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    if time_budget is not None and time_budget <= 0:
        raise ValueError(f"time_budget must be > 0 seconds a cell, got {time_budget}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be an int >= 1 (cells trained at once), got {jobs!r}")
    root = root or os.path.join("runs", "reproduce", name + ("-smoke" if smoke else ""))
    _check_root(root, exp, smoke)
    child_env = None
    if jobs > 1:
        child_env = dict(os.environ, PYTHONUNBUFFERED="1")
        child_env.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{0.9 / jobs:.3f}")
        # this process only builds the cells' envs (and runs stitched cells): on a GPU it
        # holds no memory ahead of time, where the cells' processes take their shares
        os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    plans = _check_cells(exp, chosen_tasks, chosen_methods, seeds, preset, smoke)
    os.makedirs(root, exist_ok=True)
    write_json(os.path.join(root, ROOT_FILE), {"experiment": exp.name, "smoke": smoke})
    say = log or (lambda _: None)
    skipped, failed, stopped = [], [], None
    in_processes: set[tuple[str, str]] = set()
    if jobs > 1:
        in_processes, (skipped, failed, stopped) = _train_in_processes(
            exp, plans, root, jobs, child_env, say,
            ["--root", root, "--preset", preset, "--gymnasium-eval", str(gymnasium_eval),
             "--checkpoint-every", str(checkpoint_every),
             *(["--seeds", str(seeds)] if seeds is not None else []),
             *(["--time-budget", repr(float(time_budget))] if time_budget is not None else []),
             *(["--smoke"] if smoke else []), *cell_args],
        )  # fmt: skip
    for task in chosen_tasks:
        if stopped:
            break
        episodes = None  # looked up once a cell of the task trains here
        for method in chosen_methods:
            if not exp.has(task, method.name):
                continue
            plan = plans[task, method.name]
            run = RunDir(os.path.join(root, task, method.name))
            if (task, method.name) in in_processes:
                continue  # trained (and mapped) by its own process
            if method.stitch:
                say(f"== {exp.name}: {task} / {method.label}")
                reason = _stitch_cell(exp, task, method, plan, root, smoke, say)
                if reason:
                    say(f"jaxher: skipped: {reason}")
                    skipped.append(run.path)
                write_table(root)
                continue
            state = _cell_state(run, plan)
            say(f"== {exp.name}: {task} / {method.label} ({state})")
            if state == "done":
                _export_policies(run, None, say)  # a cell finished before policies were kept
                if _map_cell(exp, run, smoke, say):
                    write_table(root)
                continue
            if state not in ("new", "resume"):
                say(f"jaxher: skipped: {state}; remove it to run this cell")
                skipped.append(run.path)
                continue
            if episodes is None:
                episodes = _scoring_episodes(task, 0 if smoke else gymnasium_eval, say)
            common = dict(
                time_budget=time_budget,
                checkpoint_every=checkpoint_every,
                gymnasium_eval=episodes,
                score_unfinished=False,  # a cell's policies are scored once it is finished
                log=log,
            )
            if state == "new":
                result = runner.start(plan, run.path, **common)
            else:
                result = runner.resume(run.path, epochs=plan.config.train.epochs, **common)
            if result.status == "done" and result.state is not None:
                _export_policies(run, result, say)
            _map_cell(exp, run, smoke, say)
            write_table(root)
            if result.status in ("interrupted", "terminated"):  # the whole grid stops
                stopped = result.status
                break
    table = write_table(root)
    return {**table, "root": root, "skipped": skipped, "failed": failed, "stopped": stopped}


# exit codes of a cell's `jaxher reproduce` process (jaxher.cli's)
_CHILD_SKIPPED = 4
_CHILD_STOPPED = {130: "interrupted", 143: "terminated"}


def run_processes(
    commands: Sequence[tuple[str, Sequence[str]]],
    jobs: int,
    *,
    env: Mapping[str, str] | None = None,
    log: Callable[[str], None] | None = print,
) -> tuple[list[int | None], str | None]:
    """Runs ``commands`` (``(prefix, argv)``), at most ``jobs`` at a time in the given order,
    each output line (stdout and stderr) passed to ``log`` behind its prefix.

    Signals (the main thread only): SIGTERM is passed on to the running processes; SIGINT
    is not, as a terminal's Ctrl-C reaches the whole process group already (each jaxher
    process then finishes and saves its epoch; a second one aborts). After either, no further
    command starts and the running ones are waited for.

    Returns:
      Each command's exit code (None where it never started), and ``"interrupted"`` or
      ``"terminated"`` where a signal stopped the queue, else None.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    say = log or (lambda _: None)
    lock = threading.Lock()
    codes: list[int | None] = [None] * len(commands)
    running: dict[int, tuple[subprocess.Popen, threading.Thread]] = {}
    got: list[int] = []

    def pump(proc: subprocess.Popen, prefix: str) -> None:
        for line in proc.stdout:  # type: ignore[union-attr]
            with lock:
                say(prefix + line.rstrip("\n"))

    def on_signal(signum, _frame) -> None:
        got.append(signum)
        if signum == signal.SIGTERM:
            for proc, _ in list(running.values()):
                proc.send_signal(signum)

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        queue = list(enumerate(commands))
        while queue or running:
            while queue and len(running) < jobs and not got:
                i, (prefix, argv) = queue.pop(0)
                proc = subprocess.Popen(
                    list(argv), env=None if env is None else dict(env), text=True, bufsize=1,
                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                )  # fmt: skip
                thread = threading.Thread(target=pump, args=(proc, prefix), daemon=True)
                thread.start()
                running[i] = (proc, thread)
            if got:
                queue.clear()
            for i, (proc, thread) in list(running.items()):
                if proc.poll() is not None:
                    thread.join()
                    codes[i] = proc.returncode
                    del running[i]
            time.sleep(0.05)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    stopped = None
    if got:
        stopped = "terminated" if signal.SIGTERM in got else "interrupted"
    return codes, stopped


def _train_in_processes(exp, plans, root, jobs, env, say, options):
    """Trains the grid's new and unfinished cells (stitched ones aside), ``jobs`` processes
    at a time; returns those cells and the grid's ``skipped``, ``failed`` and ``stopped``."""
    cells = [
        (task, method)
        for (task, method), plan in plans.items()
        if not exp.method(method).stitch
        and _cell_state(RunDir(os.path.join(root, task, method)), plan) in ("new", "resume")
    ]
    commands = [
        (f"[{task}/{method}] ", [sys.executable, "-m", "jaxher.cli", "reproduce", exp.name,
                                 "--tasks", task, "--methods", method, *options])
        for task, method in cells
    ]  # fmt: skip
    say(f"== {exp.name}: {len(cells)} cell(s) to train, {jobs} at a time")
    codes, stopped = run_processes(commands, jobs, env=env, log=say)
    skipped, failed = [], []
    for (task, method), code in zip(cells, codes, strict=True):
        path = os.path.join(root, task, method)
        if code in _CHILD_STOPPED:
            stopped = stopped or _CHILD_STOPPED[code]
        elif code == _CHILD_SKIPPED:
            skipped.append(path)
        elif code:  # None: never started, the grid was stopped first
            failed.append(path)
            say(f"jaxher: {task} / {method} failed (exit code {code})")
    return set(cells), (skipped, failed, stopped)


SMOKE_GRID = 4
"""Grid points an axis of a cell's task-space map with ``smoke``."""


def _export_policies(run: RunDir, result: runner.RunResult | None, say) -> None:
    """Writes a finished cell's policies, every seed, to ``<cell>/policies/seed-<s>``
    (:func:`jaxher.pretrained.export_seeds`): small files that score or replay the cell
    elsewhere, e.g. ``jaxher eval --pretrained DIR --gymnasium`` on a machine without the
    accelerator. Left as they are where they hold the cell's last epoch."""
    from jaxher import pretrained

    summary = run.read_summary() or {}
    seeds = summary.get("seeds") or []
    held = [read_json(os.path.join(run.path, pretrained.SEEDS_DIR, f"seed-{s}", "policy.json"))
            for s in seeds]  # fmt: skip
    if seeds and all(m and m.get("epochs") == summary.get("epochs_done") for m in held):
        return
    try:
        if result is None:
            written = pretrained.export_seeds(run.path)
        else:
            loaded = (runner.read_plan(run.path), result.trainer, result.state)
            written = pretrained.export_seeds(run.path, loaded=loaded)
    except FileNotFoundError as err:  # e.g. a finished cell whose checkpoints were removed
        say(f"jaxher: {run.path}: policies not written ({err})")
        return
    say(f"policies: {os.path.join(os.path.dirname(written[0]), 'seed-*')}")


def _map_cell(exp, run: RunDir, smoke: bool, say) -> bool:
    """Draws a finished cell's task-space map (``heatmap.png`` / ``.json``) where the
    experiment has maps, the task has task vectors and the cell has none of its last epoch;
    returns whether it drew one."""
    if not exp.heatmap or not _finished(run):
        return False
    import envs
    from jaxher import taskmap

    held = read_json(os.path.join(run.path, "heatmap.json"))
    if held and held.get("epoch") == run.read_summary().get("epochs_done"):
        return False  # before building the env: a rerun of a mapped grid builds nothing
    plan = runner.read_plan(run.path)
    if getattr(envs.make(plan.config.train.env, **plan.env_options), "task_space", None) is None:
        return False
    summary = taskmap.write(run.path, SMOKE_GRID if smoke else exp.heatmap)
    panels = ", ".join(f"{p['fixed']}: {p['success']:.2f}" for p in summary["panels"])
    say(f"task-space map of seed {summary['seed']}: {panels}")
    return True


def _check_cells(exp, tasks, methods, seeds, preset, smoke) -> dict:
    """Every chosen cell's plan, each built against its env (nothing compiled): a cell that
    cannot run fails here, before the first cell trains."""
    import envs
    from jaxher import skills
    from jaxher.train import make_train

    plans = {}
    for task in tasks:
        built: dict[str, Any] = {}
        for method in methods:
            if not exp.has(task, method.name):
                continue
            n = exp.seeds_for(task) if seeds is None else seeds
            plan = cell_plan(exp, task, method, seeds=n, preset=preset, smoke=smoke)
            if method.stitch:
                if method.stitch not in ("naive", "transition"):
                    raise ValueError(f"{task} / {method.name}: unknown stitch {method.stitch!r}; "
                                     "allowed: naive, transition")  # fmt: skip
                if method.chain not in skills.CHAINS:
                    raise ValueError(f"{task} / {method.name}: unknown chain {method.chain!r}; "
                                     f"allowed: {', '.join(skills.CHAINS)}")  # fmt: skip
                missing = [t for t in method.skills if not exp.has(t, "her")]
                if not method.skills or missing:
                    raise ValueError(f"{task} / {method.name}: skills {method.skills} need "
                                     f"'her' cells (missing {missing})")  # fmt: skip
                plans[task, method.name] = plan
                continue
            key = json.dumps(dict(plan.env_options), sort_keys=True)
            if key not in built:
                built[key] = envs.make(task, **plan.env_options)
            try:
                make_train(plan.config, built[key])
            except ValueError as err:
                raise ValueError(f"{task} / {method.name}: {err}") from None
            plans[task, method.name] = plan
    return plans


def _cells(root: str, exp: experiments.Experiment):
    for task in exp.tasks:
        for method in exp.methods:
            if exp.has(task, method.name):
                yield task, method, RunDir(os.path.join(root, task, method.name))


def read_table(root: str) -> dict[str, Any]:
    """The table of every cell under ``root`` (the shape of ``table.json``)."""
    with open(os.path.join(root, ROOT_FILE)) as f:
        exp = experiments.get(json.load(f)["experiment"])
    cells: dict[str, dict[str, Any]] = {}
    device, versions = None, None
    for task, method, run in _cells(root, exp):
        paper = exp.paper.get(task, {}).get(method.name)
        cell: dict[str, Any] = {
            "seeds": [],
            "median": None,
            "min": None,
            "max": None,
            "paper_mean": paper[0] if paper else None,
            "paper_std": paper[1] if paper else None,
            "env_steps_per_seed": None,
            "train_s": None,
            "epochs": None,
            "gymnasium_success": None,
            "device": None,
            "done": False,
            "heatmap": None,
        }
        summary = run.read_summary() if run.exists() else None
        if summary and summary.get("final"):
            fin = summary["final"]
            rates = [float(x) for x in fin["test_success_rate"]]
            gym = (summary.get("gymnasium") or {}).get("physics", {}).get("reference")
            cell.update(
                seeds=rates,
                median=float(np.median(rates)),
                min=min(rates),
                max=max(rates),
                env_steps_per_seed=fin["env_steps_per_seed"],
                train_s=summary.get("train_s"),
                epochs=summary.get("epochs_done"),
                gymnasium_success=gym["success_per_seed"] if gym else None,
                device=summary.get("device", {}).get("kind"),
                done=_done(summary),
                heatmap=read_json(os.path.join(run.path, "heatmap.json")),
            )
            device = device or cell["device"]
            if versions is None and run.exists():
                versions = run.read_config().get("versions")
        cells.setdefault(task, {})[method.name] = cell
    return {
        "experiment": exp.name,
        "title": exp.title,
        "device": device,
        "versions": versions,
        "cells": cells,
    }


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _markdown(table: dict[str, Any], exp: experiments.Experiment) -> str:
    tasks = list(table["cells"])
    head = ["method", *tasks]
    rows = []
    for method in exp.methods:
        row = [method.label]
        for task in tasks:
            c = table["cells"][task].get(method.name)
            if c is None:  # not a cell of this table
                row.append("")
                continue
            ours = (
                "not run"
                if c["median"] is None
                else (
                    f"{_fmt(c['median'])} [{_fmt(c['min'])}-{_fmt(c['max'])}]"
                    + ("" if c["done"] else " (unfinished)")
                )
            )
            if c["gymnasium_success"]:
                ours += f", gym {_fmt(float(np.median(c['gymnasium_success'])))}"
            paper = (
                ""
                if c["paper_mean"] is None
                else f" / {c['paper_mean']:.2f}"
                + ("" if c["paper_std"] is None else f" ± {c['paper_std']:.2f}")
            )
            row.append(ours + paper)
        rows.append(row)
    details = []
    for task in tasks:
        for method in exp.methods:
            c = table["cells"][task].get(method.name)
            if c is None or c["median"] is None:
                continue
            details.append(
                [
                    task,
                    method.label,
                    ", ".join(f"{v:.2f}" for v in c["seeds"]),
                    f"{c['env_steps_per_seed']:,.0f}",
                    f"{c['epochs']}",
                    f"{c['train_s']:.0f}",
                    c["device"] or "-",
                    "yes" if c["done"] else "no",
                ]
            )
    maps = [
        [
            task,
            method.label,
            f"{c['heatmap']['grid']} x {c['heatmap']['grid']}, seed {c['heatmap']['seed']}",
            "; ".join(f"{p['fixed']}: {p['success']:.2f}" for p in c["heatmap"]["panels"]),
            f"[map]({task}/{method.name}/heatmap.png)",
        ]
        for task in tasks
        for method in exp.methods
        if (c := table["cells"][task].get(method.name)) and c.get("heatmap")
    ]
    if maps:
        maps_md = [
            "",
            "Task-space maps: success of one deterministic episode from each task of a grid "
            "over the goal's x and y, the other task entries at the 25/50/75 % points of "
            "their ranges (a panel each).",
            "",
            _md_table(["task", "method", "tasks a panel", "success per panel", ""], maps),
        ]
    else:
        maps_md = []
    lines = [
        f"# {exp.name}",
        "",
        exp.title + ".",
        "",
        _cell_legend(table),
        "",
        _md_table(head, rows),
        "",
        _md_table(
            [
                "task",
                "method",
                "seeds' final success",
                "env steps a seed",
                "epochs",
                "training s",
                "device",
                "done",
            ],
            details,
        ),
        *maps_md,
        "",
        f"Versions: {table['versions']}",
    ]
    return "\n".join(lines) + "\n"


def _md_table(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    out += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(out)


SMOKE_STITCH = {"rounds": 1, "episodes_per_round": 8, "proximity_steps": 5, "proximity_batch": 16}
"""A transition's schedule with ``smoke``: checks the stage runs."""


def _done(summary: dict[str, Any]) -> bool:
    """Whether a cell's ``summary.json`` says it trained all its epochs."""
    return summary.get("status") == "done" and summary.get("epochs_done", 0) >= summary.get(
        "epochs", 0
    )


def _finished(run: RunDir) -> bool:
    summary = run.read_summary() if run.exists() else None
    return bool(summary) and _done(summary)


def _stitch_cell(exp, task, method, plan, root, smoke, say) -> str | None:
    """Runs the stitched cell (``task``, ``method``) under ``root`` unless it is finished;
    returns why it was left alone, or None.

    Seed by seed (the skill cells' seeds): the skills' final policies make the chain
    (:data:`jaxher.skills.CHAINS`); with ``stitch="transition"`` a transition policy is
    trained into every skill after the first (:func:`jaxher.skills.train_transition`, the
    learner of ``plan``'s config); the chain is scored over ``train.n_test_episodes``
    episodes of ``task``'s env.
    """
    import time

    import jax

    import envs
    from jaxher import pretrained, skills
    from jaxher.rundir import versions

    run = RunDir(os.path.join(root, task, method.name))
    if _finished(run):
        say("  done")
        return None
    if os.path.isdir(run.path) and os.listdir(run.path) and not run.exists():
        return f"{run.path} holds files but no jaxher cell; remove it to run this cell"
    sources = [RunDir(os.path.join(root, t, "her")) for t in method.skills]
    for t, r in zip(method.skills, sources, strict=True):
        if not _finished(r):
            return f"{task} / {method.label} needs the finished {t} / her cell ({r.path}) first"
    policies = [pretrained.from_run(r.path) for r in sources]  # a tuple of seeds a skill
    seeds = [p.meta["seed"] for p in policies[0]]
    if any([p.meta["seed"] for p in ps] != seeds for ps in policies):
        return f"the skill cells {[r.path for r in sources]} hold different seeds"
    options = {**method.stitch_options, **(SMOKE_STITCH if smoke else {})}
    run.write_config(
        {
            "experiment": exp.name,
            "task": task,
            "method": method.name,
            "stitch": method.stitch,
            "chain": method.chain,
            "skills": {
                t: os.path.relpath(r.path, root)
                for t, r in zip(method.skills, sources, strict=True)
            },
            "seeds": seeds,
            "plan": plan.to_dict(),
            "stitch_options": options if method.stitch == "transition" else {},
            "versions": versions(),
        }
    )
    env = envs.make(task, **plan.env_options)
    n = plan.config.train.n_test_episodes
    metas = [ps[0].meta for ps in policies]

    def score(params, transitions, key):
        """The chain of the skills of ``params`` (one (actor, stats) a skill) over ``n``
        episodes; the policies are arguments, so the seeds share one program."""
        pols = [pretrained.Policy(a, st, m) for (a, st), m in zip(params, metas, strict=True)]
        chain = skills.make_chain(env, skills.CHAINS[method.chain](*pols), transitions)
        return chain.run(key, n)

    naive_score = jax.jit(lambda params, key: score(params, None, key))
    t0 = time.perf_counter()
    rates, per_seed = [], []
    for i, seed in enumerate(seeds):
        params = [(ps[i].actor, ps[i].stats) for ps in policies]
        k_train, k_eval = jax.random.split(jax.random.fold_in(jax.random.key(seed), 1))
        history = {}
        if method.stitch == "transition":
            chain_skills = skills.CHAINS[method.chain](*(ps[i] for ps in policies))
            transitions = [None] * len(chain_skills)
            for k in range(1, len(chain_skills)):  # a transition into every later skill
                transitions[k], history[chain_skills[k].name] = skills.train_transition(
                    env, chain_skills, k, jax.random.fold_in(k_train, k), config=plan.config,
                    **options,
                )  # fmt: skip
            result = jax.jit(lambda p, key, t=tuple(transitions): score(p, t, key))(params, k_eval)
        else:
            result = naive_score(params, k_eval)
        rates.append(float(result.success.mean()))
        per_seed.append(
            {
                "seed": seed,
                "test_success": rates[-1],
                "skill_success": [float(x) for x in result.skill_success.mean(0)],
                "transitions": history,
            }
        )
        say(f"  seed {seed}: test success {rates[-1]:.3f} over {n} episodes")
    run.write_summary(
        {
            "status": "done",
            "epochs": 1,
            "epochs_done": 1,
            "final": {
                "epoch": 1,
                "median": float(np.median(rates)),
                "test_success_rate": rates,
                "env_steps_per_seed": 0.0,  # of its own task: the skills trained in their cells
            },
            "train_s": time.perf_counter() - t0,
            "device": runner._device(),
            "stitch": per_seed,
        }
    )
    return None


def _scoring_episodes(task: str, episodes: int, say: Callable[[str], None]) -> int:
    """Episodes a seed that ``task``'s finished cells are scored in its original env: 0 for a
    task of our own, and (said) where the original's package does not import."""
    from envs import reference

    if not episodes:
        return 0
    try:
        reference.check(task)
    except ValueError:
        return 0  # a task of our own: no original env to score in
    try:
        reference.require(task)
    except ImportError as err:  # an optional package (panda-gym): train, say so
        say(f"jaxher: {task}'s cells are not scored in {reference.source(task)} ({err})")
        return 0
    return episodes


def _cell_legend(table: dict[str, Any]) -> str:
    """What a cell of ``table`` shows: the score in the original env only where a cell has
    one, the paper's figure only where a cell has one."""
    from envs import reference

    cells = [c for by_method in table["cells"].values() for c in by_method.values()]
    parts = ["our median of the seeds' final test success [min-max]"]
    scored = [
        task
        for task, by_method in table["cells"].items()
        if any(c["gymnasium_success"] for c in by_method.values())
    ]
    if scored:
        owners = sorted({reference.source(t) for t in scored})
        where = " and ".join(o + ("'" if o.endswith("s") else "'s") for o in owners)
        parts.append(f"the median score of the final policies in {where} own env (gym)")
    if any(c["paper_mean"] is not None for c in cells):
        parts.append("the paper's mean ± std")
    listed = " and ".join(parts) if len(parts) < 3 else f"{parts[0]}, {parts[1]}, and {parts[2]}"
    return f"Each cell: {listed}."


def write_table(root: str) -> dict[str, Any]:
    """Rewrites ``table.json``, ``table.md`` and ``table.png`` (curves of each task's methods)
    from the cells under ``root``; returns the table."""
    table = read_table(root)
    exp = experiments.get(table["experiment"])
    for name, text in (
        ("table.json", json.dumps(table, indent=2)),  # the paper's order of tasks and methods
        ("table.md", _markdown(table, exp)),
    ):
        tmp = os.path.join(root, f".{name}.{os.getpid()}.tmp")  # one a process: see jobs
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, os.path.join(root, name))
    from jaxher import plot

    runs = {
        task: [(method.label, run.path) for t, method, run in _cells(root, exp)
               if t == task and run.exists() and run.read_epochs()]
        for task in exp.tasks
    }  # fmt: skip
    runs = {t: r for t, r in runs.items() if r}
    if runs:
        paper = {
            task: {m.label: exp.paper.get(task, {}).get(m.name) for m in exp.methods}
            for task in runs
        }
        tmp = os.path.join(root, f".table.{os.getpid()}.png")
        plot.plot_grid(runs, tmp, paper=paper, title=exp.name)
        os.replace(tmp, os.path.join(root, "table.png"))
    return table
