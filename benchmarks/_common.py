"""Shared benchmark helpers: device / version metadata, timing, JSON + Markdown output.

Benchmarks run from a checkout (``python benchmarks/<name>.py`` or
``PYTHONPATH=. python benchmarks/<name>.py``); each script puts the checkout root on
``sys.path`` before importing ``benchmarks._common`` and ``jaxher``, so neither needs to be
pip-installed (e.g. on a machine that has only the dependencies).
"""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import pathlib
import platform
import re
import shlex
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]


def slugify(name: str) -> str:
    """'NVIDIA H100 80GB HBM3' -> 'nvidia-h100-80gb-hbm3'; lowercase, non-alnum -> '-'."""
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def name_list(text: str) -> list[str]:
    """An argparse type: one or more distinct comma-separated names (e.g. ``her,dtgsh``)."""
    import argparse

    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"needs distinct comma-separated names, got {text!r}")
    return names


def add_tag_argument(parser) -> None:
    """``--tag``: a suffix of the results file name (validated by :func:`check_tag`)."""
    parser.add_argument(
        "--tag", default="", help="suffix of the results file name, for runs with --set sizes"
    )


def add_override_arguments(parser) -> None:
    """``--set KEY=VALUE`` (config overrides, ``args.overrides``) and ``--env-option KEY=VALUE``
    (``envs.make`` overrides), each repeatable; parsed by ``jaxher.cli.parse_pairs``."""
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    parser.add_argument("--env-option", action="append", default=[], metavar="KEY=VALUE")


def add_preset_argument(parser) -> None:
    """``--preset`` (default ``auto``): the sizes and physics ``jaxher.presets.resolve`` starts
    from, before ``--set`` / ``--env-option``; checked by ``resolve`` (no JAX import here)."""
    parser.add_argument(
        "--preset",
        default="auto",
        help="auto (cpu on a CPU, fast on a GPU), cpu, fast, reference or smoke (jaxher.presets)",
    )


def run_plan(args, fixed: dict[str, Any] | None = None, *, sampler=None, backend=None):
    """A benchmark run's :class:`jaxher.presets.Plan`, from ``args.env``, ``args.preset``
    (default ``auto``), ``args.seeds`` (default 1), ``args.overrides`` and ``args.env_option``.

    ``jaxher.presets.resolve`` gives the preset's sizes for ``backend`` (default: JAX's), then
    ``fixed``, then the ``--set`` pairs, the sampler's options, and the env options
    (MuJoCo Warp's ``naconmax`` for the worlds of all vmapped seeds).

    Raises:
      ValueError: for an unknown env, preset, sampler, key or option, or a bad value.
    """
    from jaxher import presets
    from jaxher.cli import parse_pairs

    return presets.resolve(
        args.env,
        preset=getattr(args, "preset", "auto"),
        sampler=sampler,
        seeds=getattr(args, "seeds", 1),
        overrides={**(fixed or {}), **parse_pairs(args.overrides, "--set")},
        env_options=parse_pairs(args.env_option, "--env-option"),
        backend=backend,
    )


def run_record(plan, run_dir, target: float | None = None, summary=None) -> dict[str, Any]:
    """A :mod:`jaxher.runner` run directory as the training benchmarks record it.

    ``summary``: the run's summary (default: its ``summary.json``, {} before the first epoch).
    The record holds the plan (``sampler``, ``preset``, ``seeds``, ``env_options``,
    ``config``), the run's ``status``, its ``invocations`` (the calls that trained it), the
    first compile's ``compile_s`` and ``warp_first_launch_s``, the ``episode_length``, the
    ``curve`` (one row per epoch: ``epoch``, ``env_steps_per_seed``, ``wall_s`` (training
    seconds, summed over the calls), ``epoch_s``, ``test_success_median``,
    ``test_success_per_seed``, ``critic_loss_median``, each ``sampler_*`` check per seed),
    ``reached_target`` (:func:`reached`), ``throughput`` and ``gymnasium_evals`` (the runner's
    gymnasium-robotics scores of the final policies).
    """
    import dataclasses

    from jaxher.rundir import RunDir

    run = RunDir(run_dir)
    epochs = run.read_epochs()
    summary = (run.read_summary() or {}) if summary is None else summary
    curve = [
        {
            "epoch": e["epoch"],
            "env_steps_per_seed": e["env_steps_per_seed"],
            "wall_s": e["train_s"],
            "epoch_s": e["epoch_s"],
            "test_success_median": e["median"]["test_success_rate"],
            "test_success_per_seed": e["per_seed"]["test_success_rate"],
            "critic_loss_median": e["median"]["critic_loss"],
            **{k: v for k, v in e["per_seed"].items() if k.startswith("sampler_")},
        }
        for e in epochs
    ]
    length = None
    if epochs:  # env_steps = episodes * T
        last = epochs[-1]["per_seed"]
        length = round(last["env_steps"][0] / last["episodes"][0])
    calls = summary.get("invocations", [])
    first = next((c for c in calls if c.get("compile_s") is not None), {})
    t = plan.config.train
    return {
        "sampler": t.sampler,
        "run_dir": str(run_dir),
        "status": summary.get("status"),
        "preset": plan.preset,
        "seeds": list(plan.seeds),
        "env_options": dict(plan.env_options),
        "config": dataclasses.asdict(plan.config),
        "episode_length": length,
        "compile_s": first.get("compile_s"),
        "warp_first_launch_s": first.get("first_launch_s"),
        "invocations": calls,
        "reached_target": reached(curve, target),
        "curve": curve,
        "throughput": throughput(curve, t, length, len(plan.seeds)) if curve else {},
        "gymnasium_evals": [summary["gymnasium"]] if "gymnasium" in summary else [],
    }


def train_run(plan, run_dir, *, target: float | None = None, **options: Any):
    """Trains ``plan`` through :mod:`jaxher.runner` in ``run_dir``: ``runner.start`` where the
    directory holds no run, ``runner.resume`` of the same run where it does (``plan``'s epochs
    may extend it; one that reached ``target`` in an earlier call trains no further: it is
    only scored, with ``gymnasium_eval``, or returned). ``options``: the runner's.

    Raises:
      ValueError: for a directory that holds another run, and as ``runner.start`` does.
    """
    from jaxher import runner
    from jaxher.rundir import RunDir

    if not RunDir(run_dir).exists():
        return runner.start(plan, run_dir, target=target, **options)
    if not runner.read_plan(run_dir).same_run(plan):
        raise ValueError(f"{run_dir} holds another run than this one; give another directory")
    if run_record(plan, run_dir, target)["reached_target"]:
        options["time_budget"] = 0
    return runner.resume(run_dir, epochs=plan.config.train.epochs, target=target, **options)


def train_plans(plans, run_dirs, write, *, finish=None, target=None, **options: Any):
    """Trains each plan in turn in its run directory (:func:`train_run`); returns their records
    (:func:`run_record`, ``complete`` True).

    ``write(records)`` is called after every epoch with the records so far, the running
    one's ``complete`` False, so that a call cut short keeps its results file;
    ``finish(record, result)`` returns a finished run's record, e.g. with more timings of
    its final state (``result.state``). A run interrupted by a signal stops the series.

    Raises:
      ValueError: for any plan that ``make_train`` rejects, before the first one trains.
    """
    check_plans(plans)
    records: list[dict[str, Any]] = []
    for plan, run_dir in zip(plans, run_dirs, strict=True):

        def on_epoch(_, plan=plan, run_dir=run_dir):
            write([*records, {**run_record(plan, run_dir), "complete": False}])

        result = train_run(plan, run_dir, target=target, callbacks=(on_epoch,), **options)
        record = {**run_record(plan, run_dir, target, result.summary), "complete": True}
        records.append(finish(record, result) if finish else record)
        if result.status in ("interrupted", "terminated"):
            break
    return records


def check_plans(plans) -> None:
    """Builds each plan's trainer (:func:`jaxher.train.make_train`: everything validated,
    nothing traced or compiled), so that a bad plan fails before the ones before it train.

    Raises:
      ValueError: naming what ``make_train`` rejects.
    """
    import envs
    from jaxher.train import make_train

    built: dict[str, Any] = {}
    for plan in plans:
        key = json.dumps([plan.config.train.env, dict(plan.env_options)], sort_keys=True)
        if key not in built:
            built[key] = envs.make(plan.config.train.env, **plan.env_options)
        make_train(plan.config, built[key])


def markdown_header(title: str, payload: dict[str, Any]) -> list[str]:
    """A results file's first lines: its title, and the payload's command, versions and date."""
    return [
        f"# {title}",
        "",
        f"Command: `{payload['command']}`  ",
        f"Versions: {payload['versions']}  ",
        f"Date: {payload['date']}  ",
    ]


def plot_runs(records, path, labels, title: str) -> bool:
    """The curves of ``records``' run directories in one ``.png`` (:func:`jaxher.plot.plot_runs`);
    False, with a line on stderr, without matplotlib."""
    from jaxher import plot

    try:
        plot.plot_runs([r["run_dir"] for r in records], path, labels, title)
    except ImportError as err:
        print(f"no plot: {err}", file=sys.stderr)
        return False
    return True


def reached(curve, target: float | None) -> dict[str, float] | None:
    """The first row of ``curve`` whose median test success is >= ``target``, as ``epoch``,
    ``wall_s`` and ``env_steps_per_seed`` (None: not reached, or no target)."""
    if target is None:
        return None
    hit = next((c for c in curve if c["test_success_median"] >= target), None)
    return None if hit is None else {k: hit[k] for k in ("epoch", "wall_s", "env_steps_per_seed")}


def throughput(curve, train, episode_length: int, seeds: int) -> dict[str, float]:
    """Median epoch seconds of ``curve`` and the env and gradient steps a second in training
    (all ``seeds``) of a run of ``train`` (its ``TrainConfig``) sizes."""
    epoch_s = statistics.median(r["epoch_s"] for r in curve)
    cycles = train.cycles_per_epoch * seeds
    return {
        "epoch_s_median": epoch_s,
        "env_steps_per_s_in_training": cycles * train.num_envs * episode_length / epoch_s,
        "grad_steps_per_s_in_training": cycles * train.grad_steps_per_cycle / epoch_s,
    }


def check_tag(parser, tag: str) -> None:
    """Rejects a ``--tag`` that would not make a plain file name."""
    if not all(c.isalnum() or c in "-_." for c in tag):
        parser.error(f"--tag {tag!r}: use letters, digits, '-', '_' or '.' only")


def run_name(*parts: str | None, tag: str = "") -> str:
    """The results file name of a run: its non-empty parts and ``tag``, '-'-joined, lowercase."""
    return "-".join(p for p in (*parts, tag) if p).lower()


SUCCESS_AXES = ("env steps per seed", "training wall-clock (s)")


def plot_success(axes, curve, label: str, *, band: bool = True, color=None):
    """One run's median test success (band: min-max over its seeds) from a ``train.py`` curve,
    against env steps a seed on ``axes[0]`` and training seconds on ``axes[1]`` if given;
    returns the line's colour."""
    import numpy as np

    per_seed = np.array([c["test_success_per_seed"] for c in curve])
    xs = ([c["env_steps_per_seed"] for c in curve], [c["wall_s"] for c in curve])
    for ax, x in zip(axes, xs[: len(axes)], strict=True):
        (line,) = ax.plot(x, np.median(per_seed, axis=1), label=label, color=color)
        color = line.get_color()
        if band:
            ax.fill_between(x, per_seed.min(axis=1), per_seed.max(axis=1), alpha=0.2, color=color)
    return color


def style_success_axes(axes) -> None:
    """Labels, limits and grid of the axes that :func:`plot_success` drew on."""
    for ax, label in zip(axes, SUCCESS_AXES[: len(axes)], strict=True):
        ax.set_xlabel(label)
        ax.set_ylabel("test success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)


def device_memory() -> dict[str, int] | None:
    """The default device's allocator figures (bytes in use, peak, limit); None on backends
    that keep none (the CPU)."""
    import jax

    stats = getattr(jax.devices()[0], "memory_stats", lambda: None)()
    if not stats:
        return None
    keys = ("bytes_in_use", "peak_bytes_in_use", "bytes_limit")
    return {k: stats[k] for k in keys if k in stats}


def device_info() -> dict[str, Any]:
    """The default JAX device: platform, kind (e.g. 'cpu', 'NVIDIA H100 80GB HBM3'), slug."""
    import jax

    device = jax.devices()[0]
    kind = "cpu" if device.platform == "cpu" else device.device_kind
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "platform": device.platform,
        "device_kind": device.device_kind,
        "slug": slugify(kind),
        "num_devices": jax.device_count(),
        "host_cpu": platform.processor() or platform.machine(),
        "host_cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,  # e.g. pinned with taskset on a shared machine
    }


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def versions(packages: Sequence[str] = ("jax", "jaxlib", "numpy", "flax", "optax", "mujoco")):
    """Installed versions (None where absent) plus the Python version."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    out.update({p: _version(p) for p in packages})
    return out


def command_line() -> str:
    """The exact command that started this process, shell-quoted."""
    return shlex.join(getattr(sys, "orig_argv", [sys.executable, *sys.argv]))


_ENV_VARS = ("XLA_FLAGS", "JAX_PLATFORMS", "CUDA_VISIBLE_DEVICES", "PYTHONPATH")


def metadata(device: dict[str, Any] | None = None, **extra: Any) -> dict[str, Any]:
    """Device (``device_info()`` unless given, e.g. by a process that ran the measurement),
    versions, command, relevant environment variables and UTC date."""
    return {
        "device": device_info() if device is None else device,
        "versions": versions(),
        "command": command_line(),
        "env": {v: os.environ[v] for v in _ENV_VARS if v in os.environ},
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        **extra,
    }


def timed_compile(fn: Callable[..., Any], *args: Any) -> tuple[Any, dict[str, float]]:
    """``jit(fn)`` lowered and compiled for ``args``: the executable and both times."""
    import jax

    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    return compiled, {"lower_s": t1 - t0, "compile_s": time.perf_counter() - t1}


def time_call(
    fn: Callable[..., Any],
    args_list: Sequence[tuple],
    *,
    warmup: int = 3,
    min_repeats: int = 5,
    max_repeats: int = 200,
    budget_s: float = 1.0,
) -> dict[str, float]:
    """Wall time of ``fn(*args)`` per call, blocking on the result.

    Cycles through ``args_list`` (fresh inputs per call, so nothing is cached), after
    ``warmup`` untimed calls (compilation included there). Repeats until ``budget_s`` is
    spent, within [min_repeats, max_repeats]. Returns median / p10 / p90 seconds.
    """
    import jax

    for i in range(warmup):
        jax.block_until_ready(fn(*args_list[i % len(args_list)]))
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < max_repeats and (
        len(times) < min_repeats or time.perf_counter() - start < budget_s
    ):
        args = args_list[len(times) % len(args_list)]
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return summary(times)


def per_unit(timing: dict[str, float], count: int) -> dict[str, float]:
    """A :func:`time_call` result of calls that each did ``count`` units of work (steps,
    minibatches), its times per unit."""
    return {key: v / count if key.endswith("_s") else v for key, v in timing.items()}


def time_python(fn: Callable[[], Any], repeats: int) -> dict[str, float]:
    """Median / p10 / p90 seconds of a plain Python (NumPy) call."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return summary(times)


def summary(times: list[float]) -> dict[str, float]:
    """Median / p10 / p90 seconds and the repeat count of wall times ``times``."""
    times = sorted(times)
    return {
        "median_s": statistics.median(times),
        "p10_s": times[int(0.1 * (len(times) - 1))],
        "p90_s": times[int(0.9 * (len(times) - 1))],
        "repeats": len(times),
    }


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_results(
    out_dir: str | pathlib.Path, name: str, payload: dict[str, Any], markdown: str
) -> tuple[pathlib.Path, pathlib.Path]:
    """Writes ``<out_dir>/<name>-<device slug>.json`` and ``.md``; returns both paths."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"{name}-{payload['device']['slug']}"
    json_path, md_path = out_dir / f"{stem}.json", out_dir / f"{stem}.md"
    json_path.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n")
    md_path.write_text(markdown.rstrip() + "\n")
    return json_path, md_path


def fmt_time(seconds: float) -> str:
    """Human-readable seconds: '123 us', '4.56 ms', '1.23 s'."""
    if seconds < 1e-3:
        return f"{seconds * 1e6:.0f} us"
    if seconds < 1.0:
        return f"{seconds * 1e3:.3g} ms"
    return f"{seconds:.3g} s"
