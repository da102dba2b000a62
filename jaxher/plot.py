"""Learning curves of run directories: test success against env steps and training seconds.

    jaxher.plot.plot_runs(["runs/push-her", "runs/push-dtgsh"], "push.png")

Each run is drawn as the median of its seeds with a min-max band, from its
``metrics.jsonl`` (:mod:`jaxher.rundir`). Needs matplotlib.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from jaxher.rundir import RunDir

__all__ = ["curve", "grid_title", "plot_grid", "plot_runs"]


def curve(run_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """``{"env_steps", "train_s", "median", "low", "high"}`` of a run's test success per epoch.

    Raises:
      FileNotFoundError: when the directory holds no run or no epoch yet.
    """
    run = RunDir(run_dir)
    if not run.exists():
        raise FileNotFoundError(f"{run.path} is not a jaxher run directory (no config.json)")
    epochs = run.read_epochs()
    if not epochs:
        raise FileNotFoundError(f"{run.path} has no finished epoch to plot (metrics.jsonl)")
    per_seed = np.array([e["per_seed"]["test_success_rate"] for e in epochs], dtype=float)
    return {
        "env_steps": np.array([e["env_steps_per_seed"] for e in epochs], dtype=float),
        "train_s": np.array([e["train_s"] for e in epochs], dtype=float),
        "median": np.median(per_seed, axis=1),
        "low": per_seed.min(axis=1),
        "high": per_seed.max(axis=1),
    }


def _pyplot():
    try:
        import matplotlib
    except ImportError as err:
        raise ImportError(f"plotting needs matplotlib ({err}): pip install matplotlib") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw(ax_steps, ax_seconds, c, label: str, color=None):
    (line,) = ax_steps.plot(c["env_steps"], c["median"], label=label, color=color)
    color = line.get_color()
    ax_steps.fill_between(c["env_steps"], c["low"], c["high"], alpha=0.2, color=color)
    if ax_seconds is not None:
        ax_seconds.plot(c["train_s"], c["median"], label=label, color=color)
        ax_seconds.fill_between(c["train_s"], c["low"], c["high"], alpha=0.2, color=color)
    return color


def _style(ax, xlabel: str) -> None:
    ax.set_xlabel(xlabel)
    if xlabel.startswith("env steps"):  # 400k, 2.5M: readable where a panel's range is short
        from matplotlib.ticker import EngFormatter

        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.set_ylabel("test success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)


def plot_runs(
    run_dirs: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    labels: Sequence[str] | None = None,
    title: str | None = None,
) -> str:
    """One PNG: each run's median test success (band: min-max over its seeds) against env
    steps a seed and against training seconds. Returns the file written."""
    plt = _pyplot()
    labels = (
        list(labels) if labels else [os.path.basename(os.fspath(d).rstrip("/")) for d in run_dirs]
    )
    if len(labels) != len(run_dirs):
        raise ValueError(f"{len(labels)} labels for {len(run_dirs)} runs")
    curves = [curve(d) for d in run_dirs]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    for c, label in zip(curves, labels, strict=True):
        _draw(a, b, c, label)
    _style(a, "env steps per seed")
    _style(b, "training seconds")
    a.legend(loc="lower right", fontsize="small")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return os.fspath(out)


def grid_title(title: str, paper: Mapping[str, Mapping[str, Any]] | None) -> str:
    """:func:`plot_grid`'s title: ``title``, naming the dashed lines where some task has a
    published figure to draw."""
    dashed = any(v is not None for figures in (paper or {}).values() for v in figures.values())
    return title + (" (dashed: published mean)" if dashed else "")


def plot_grid(
    runs: Mapping[str, Sequence[tuple[str, str]]],
    out: str | os.PathLike,
    paper: Mapping[str, Mapping[str, tuple[float, float] | None]] | None = None,
    title: str | None = None,
) -> str:
    """One panel per task: its runs' median test success against env steps a seed, each
    method's published mean as a dashed line. ``runs``: ``{task: [(label, run_dir), ...]}``;
    ``paper``: ``{task: {label: (mean, std)}}``."""
    plt = _pyplot()
    tasks = list(runs)
    labels = list(dict.fromkeys(label for task in tasks for label, _ in runs[task]))
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks) + 1.6, 3.6), squeeze=False)
    legend: dict[str, object] = {}
    for ax, task in zip(axes[0], tasks, strict=True):
        for label, path in runs[task]:  # one colour a label in every panel
            color = _draw(ax, None, curve(path), label, color=f"C{labels.index(label) % 10}")
            legend.setdefault(label, ax.get_lines()[-1])
            published = (paper or {}).get(task, {}).get(label)
            if published is not None:
                ax.axhline(published[0], color=color, linestyle="--", linewidth=0.8)
        ax.set_title(task, fontsize="medium")
        _style(ax, "env steps per seed")
    fig.legend(list(legend.values()), list(legend), loc="center right", fontsize="small")
    if title:
        fig.suptitle(grid_title(title, paper))
    fig.tight_layout(rect=(0, 0, 1 - 1.4 / fig.get_figwidth(), 1))
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return os.fspath(out)
