"""Success over a grid of task vectors: where in the task space a policy succeeds.

For an env with a ``task_space`` (see :mod:`envs.base`), :func:`grid` lays an ``n x n``
grid over two of its entries (default ``goal_x`` and ``goal_y``) and sets the others per
panel; :func:`success` runs one deterministic episode from each task, all in one vmapped
rollout (chunked by ``lax.map`` to bound memory); :func:`plot` draws the panels as
heatmaps; :func:`write` does all three for a run directory (``jaxher heatmap RUN`` is its
command-line form, and ``jaxher reproduce`` draws each finished cell's map with it).

    panels = taskmap.grid(env.task_space, n=100)          # Reach: goal_z at 3 heights
    rates = taskmap.success(trainer, state, panels.tasks, key)   # (panels, n * n)
    taskmap.plot(panels, rates, "reach.png", title="FetchReach")

Panels: every entry that is neither plotted nor fixed by the caller takes, in panel ``i``,
the ``quantiles[i]`` point of its range (default the 25 %, 50 % and 75 % points; for Reach
three goal heights, for Push three object starts along the diagonal of its box).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Panels", "grid", "plot", "run_panels", "success", "write"]


class Panels(NamedTuple):
    """Task vectors of a set of heatmap panels."""

    tasks: np.ndarray  # (P, n * n, d) float32, row-major: x varies fastest
    x: np.ndarray  # (n,) values of the x entry
    y: np.ndarray  # (n,) values of the y entry
    dims: tuple[str, str]  # names of the plotted entries (x, y)
    labels: tuple[str, ...]  # (P,) what each panel fixes, e.g. "goal_z=0.52"


def grid(
    space: Any,
    n: int = 100,
    *,
    dims: Sequence[str] = ("goal_x", "goal_y"),
    fixed: Mapping[str, float] | None = None,
    quantiles: Sequence[float] = (0.25, 0.5, 0.75),
) -> Panels:
    """The tasks of an ``n x n`` grid over two entries of ``space``, per panel.

    Args:
      space: an :class:`envs.base.TaskSpace`.
      n: grid points per axis (>= 2), spanning each entry's whole range.
      dims: the names of the x and y entries.
      fixed: values for other entries, the same in every panel.
      quantiles: the points of their ranges (in [0, 1]) that the remaining entries take, one
        panel each; a single panel when no entry remains.

    Raises:
      ValueError: for a bad ``n``, unknown or repeated names, values outside the box, or
        quantiles outside [0, 1]; naming the allowed entries.
    """
    if space is None:
        raise ValueError("this env has no task_space: its resets take no task vectors")
    names = list(space.names)
    if not isinstance(n, int) or isinstance(n, bool) or n < 2:
        raise ValueError(f"n must be an int >= 2, got {n!r}")
    dims = tuple(dims)
    if len(dims) != 2 or len(set(dims)) != 2 or not set(dims) <= set(names):
        raise ValueError(f"dims must be two different entries of {names}, got {list(dims)}")
    fixed = dict(fixed or {})
    for k, v in fixed.items():
        if k not in names or k in dims:
            raise ValueError(
                f"cannot fix {k!r}: choose among {[m for m in names if m not in dims]}"
            )
        i = names.index(k)
        if not (isinstance(v, int | float) and space.low[i] <= v <= space.high[i]):
            raise ValueError(f"{k}={v!r} is outside [{space.low[i]}, {space.high[i]}]")
    qs = [float(q) for q in quantiles]
    if not qs or any(not 0.0 <= q <= 1.0 for q in qs):
        raise ValueError(f"quantiles must be numbers in [0, 1], got {list(quantiles)}")
    low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    ix, iy = names.index(dims[0]), names.index(dims[1])
    x, y = np.linspace(low[ix], high[ix], n), np.linspace(low[iy], high[iy], n)
    rest = [i for i, m in enumerate(names) if i not in (ix, iy) and m not in fixed]
    panels, labels = [], []
    for q in qs if rest else [None]:
        base = low + 0.5 * (high - low)
        for k, v in fixed.items():
            base[names.index(k)] = v
        for i in rest:
            base[i] = low[i] + q * (high[i] - low[i])
        tasks = np.tile(base, (n * n, 1))
        gx, gy = np.meshgrid(x, y)  # (n, n): rows y, columns x
        tasks[:, ix], tasks[:, iy] = gx.ravel(), gy.ravel()
        panels.append(tasks)
        shown = sorted(set(rest) | {names.index(k) for k in fixed})
        labels.append(", ".join(f"{names[i]}={base[i]:.3g}" for i in shown) or "all tasks")
    return Panels(np.stack(panels).astype(np.float32), x, y, dims, tuple(labels))


def success(trainer: Any, state: Any, tasks: Any, key: Any, *, chunk: int = 4096) -> np.ndarray:
    """Success of one deterministic episode from each task.

    Args:
      trainer: a :class:`jaxher.train.Trainer` (its env must have a ``task_space``).
      state: one seed's ``TrainState`` (no seed axis).
      tasks: ``(..., d)`` task vectors.
      key: PRNG key of the resets' other draws (e.g. the agent's start).
      chunk: episodes run side by side; more tasks run as ``lax.map`` over chunks.

    Returns:
      ``tasks.shape[:-1]`` float32 array of 0/1 successes (an episode whose physics failed
      counts as 0).
    """
    import jax
    import jax.numpy as jnp

    from jaxher import acting

    env = trainer.env
    if getattr(env, "task_space", None) is None:
        raise ValueError(f"{type(env).__name__} has no task_space")
    tasks = jnp.asarray(tasks, jnp.float32)
    shape, d = tasks.shape[:-1], tasks.shape[-1]
    flat = tasks.reshape(-1, d)
    m = flat.shape[0]
    size = min(chunk, m)
    pad = -m % size
    chunks = jnp.concatenate([flat, jnp.repeat(flat[-1:], pad, 0)]).reshape(-1, size, d)
    keys = jax.random.split(key, chunks.shape[0])
    T, batching = trainer.derived.episode_length, trainer.derived.batching
    slim = state._replace(buffer=None, sampler=None)  # the policy reads actor and stats only

    def run_all(st, ks, cs):
        act = lambda k, obs, goal: trainer.policy(st, obs, goal)

        def run(args):
            k, t = args
            _, info = acting.rollout(env, act, k, size, T, batching, tasks=t)
            return info.success

        return jax.lax.map(run, (ks, cs))

    out = jax.jit(run_all)(slim, keys, chunks)
    return np.asarray(out).reshape(-1)[:m].reshape(shape)


def plot(
    panels: Panels,
    rates: Any,
    out: str | os.PathLike,
    *,
    title: str | None = None,
) -> str:
    """One PNG of the panels' success heatmaps; returns the file written.

    Args:
      panels: from :func:`grid`.
      rates: ``(P, n * n)`` successes (e.g. from :func:`success`).
      out: the PNG's path.
      title: a title above the panels.
    """
    from jaxher.plot import _pyplot

    plt = _pyplot()
    rates = np.asarray(rates, np.float64)
    p, n = len(panels.labels), len(panels.x)
    if rates.shape != (p, n * n):
        raise ValueError(f"rates has shape {rates.shape}, the panels need {(p, n * n)}")
    cols = min(p, 3)
    rows = math.ceil(p / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False, layout="constrained"
    )
    extent = (panels.x[0], panels.x[-1], panels.y[0], panels.y[-1])
    image = None
    for i, ax in enumerate(axes.flat):
        if i >= p:
            ax.axis("off")
            continue
        image = ax.imshow(
            rates[i].reshape(n, n), origin="lower", extent=extent, vmin=0, vmax=1,
            cmap="viridis", aspect="auto", interpolation="nearest",
        )  # fmt: skip
        ax.set(xlabel=panels.dims[0], ylabel=panels.dims[1])
        ax.set_title(f"{panels.labels[i]}: {rates[i].mean():.2f}", fontsize="small")
    fig.colorbar(image, ax=axes.ravel().tolist(), label="success", shrink=0.9)
    if title:
        fig.suptitle(title)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return os.fspath(out)


def run_panels(
    run_dir: str | os.PathLike,
    n: int = 50,
    *,
    dims: Sequence[str] = ("goal_x", "goal_y"),
    fixed: Mapping[str, float] | None = None,
    seed: int | None = None,
) -> tuple[Any, int, Panels]:
    """The run's plan, the seed to map and the panels of :func:`write`, checked before
    anything is compiled (the env's model is built to read its task space).

    Raises:
      ValueError: for a seed the run does not have, an env without task vectors, or a bad
        grid (see :func:`grid`); FileNotFoundError for a directory that holds no run.
    """
    import envs
    from jaxher import runner

    plan = runner.read_plan(os.fspath(run_dir))
    seeds = list(plan.seeds)
    seed = seeds[0] if seed is None else seed
    if seed not in seeds:
        raise ValueError(f"--seed {seed} is not one of the run's seeds {seeds}")
    if not isinstance(n, int) or isinstance(n, bool) or n < 2:
        raise ValueError(f"--grid must be an int >= 2, got {n!r}")
    space = envs.make(plan.config.train.env, **plan.env_options).task_space
    if space is None:
        raise ValueError(f"{plan.config.train.env} has no task vectors to map")
    return plan, seed, grid(space, n, dims=dims, fixed=fixed)


def write(
    run_dir: str | os.PathLike,
    n: int = 50,
    *,
    dims: Sequence[str] = ("goal_x", "goal_y"),
    fixed: Mapping[str, float] | None = None,
    seed: int | None = None,
    out: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Maps the success of one seed of a saved run over an ``n x n`` grid of tasks a panel:
    writes the PNG (default ``RUN_DIR/heatmap.png``) and a JSON of each panel's mean beside
    it; returns that summary.

    Args:
      run_dir: a run directory (``jaxher train --run-dir``), at its last checkpoint.
      n, dims, fixed: the grid (:func:`grid`).
      seed: which of the run's seeds (default its first).
      out: the PNG's path.
    """
    from jaxher import config, runner
    from jaxher.rundir import write_json

    plan, seed, panels = run_panels(run_dir, n, dims=dims, fixed=fixed, seed=seed)
    import jax

    _, trainer, state = runner.load(os.fspath(run_dir))
    one = jax.tree.map(lambda x: x[list(plan.seeds).index(seed)], state)
    # no more envs side by side than the run's env was sized for (MuJoCo Warp's contact
    # pool holds the contacts of that many worlds)
    chunk = min(4096, len(plan.seeds) * config.largest_env_batch(plan.config.train))
    rates = success(trainer, one, panels.tasks, jax.random.key(seed), chunk=chunk)
    out = os.fspath(out or os.path.join(run_dir, "heatmap.png"))
    epoch = int(jax.device_get(one.epoch))
    plot(panels, rates, out, title=f"{plan.config.train.env}, seed {seed}, epoch {epoch}")
    summary = {
        "seed": seed,
        "epoch": epoch,
        "grid": n,
        "dims": list(panels.dims),
        "panels": [
            {"fixed": label, "success": float(r.mean())}
            for label, r in zip(panels.labels, rates, strict=True)
        ],
    }
    write_json(os.path.splitext(out)[0] + ".json", summary)  # reproduce's tables read it
    return summary
