"""Shared benchmark helpers: device / version metadata, timing, JSON + Markdown output.

Benchmarks run from a checkout (``python benchmarks/<name>.py`` or
``PYTHONPATH=. python benchmarks/<name>.py``); each script puts the checkout root on
``sys.path`` before importing ``benchmarks._common`` and ``jaxher``, so neither needs to be
pip-installed (e.g. in the GPU image).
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


def run_config(args, backend: str, fixed: dict[str, Any] | None = None):
    """A benchmark run's config and env options, from ``args.env``, ``args.seeds``,
    ``args.overrides`` and ``args.env_option``.

    The config is ``jaxher.cli.backend_defaults`` for ``backend``, then ``fixed`` (e.g. the
    sampler), then the ``--set`` pairs. The env options get ``naconmax`` for ``impl="warp"``:
    one batched Warp call steps the rollouts of all ``args.seeds`` vmapped seeds.
    """
    from envs import impl as mjx_impl
    from jaxher.cli import backend_defaults, parse_pairs
    from jaxher.config import Config, largest_env_batch, with_overrides

    overrides = {"train.env": args.env, **backend_defaults(backend, args.env), **(fixed or {})}
    overrides.update(parse_pairs(args.overrides, "--set"))
    cfg = with_overrides(Config(), overrides)
    worlds = args.seeds * largest_env_batch(cfg.train)
    options = parse_pairs(args.env_option, "--env-option")
    return cfg, mjx_impl.with_naconmax(args.env, options, worlds)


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
