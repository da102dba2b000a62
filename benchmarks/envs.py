"""Throughput of the MJX envs on the default JAX device, next to raw ``mjx.step``.

    PYTHONPATH=. python benchmarks/envs.py [--tasks FetchPush ...] [--sizes 1024 4096 16384]
        [--physics reference fast]
    PYTHONPATH=. python benchmarks/envs.py --quick     # tiny CPU smoke run (N = 2, FetchReach)

For every task, physics preset (``envs.make(name, physics=...)``) and batch size N, in one
process on ``jax.devices()[0]``:
  - env steps/s of ``jit(vmap(env.step))`` (one env step = ``n_substeps`` physics steps,
    the action / mocap logic and the observation) and the physics steps/s it implies;
  - the raw baseline: ``jit(vmap(fori_loop(n_substeps, mjx.step)))`` on the same model,
    batch and substep count, i.e. the physics of one env step without the env's logic,
    timed alternately with the env step from the same states of one random-action rollout
    (:func:`time_env_and_raw`; each row's ``raw_from`` says where its raw loop started,
    :data:`RAW_FROM`);
    ``wrapper overhead`` = env step time / raw time - 1 (``--no-raw`` skips it and its
    compile, for a shorter run);
  - on MuJoCo Warp, the worlds whose contact or constraint buffers overflowed in any step
    of the rollout (``physics_overflow_worlds``; such a world's physics dropped contacts);
  (``lax.map`` instead of ``vmap`` on a CPU: vmap with the model closed over sends XLA's
  constant folding into compiles of many minutes, even for N = 2; ``envs.base.over_envs``)
  - compile time (lower + compile) of the batched reset, env step and raw step;
  - device memory in use after the case and the running peak, where the backend reports it.
Writes ``<out>/envs-<device>.json`` and ``<out>/envs-<device>.md`` with device name, jax /
mujoco / mjx versions and the command, and ``envs-<device>.png`` (env steps/s against N)
where matplotlib is installed.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # checkout root

import jax
import jax.numpy as jnp

import envs
from benchmarks import _common
from envs import impl as mjx_impl
from envs.base import default_batching, over_envs
from envs.fetch.base import count_contact_pairs

TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")


def _mjx_tasks() -> list[str]:
    """Every registered env with a physics-preset table (the MJX ports), sparse names."""
    return [
        n
        for n in envs.registered()
        if envs.spec(n).resolve().PHYSICS and not envs.make_config(n).dense
    ]


def _compile(fn, *args):
    compiled, times = _common.timed_compile(fn, *args)
    return compiled, times["lower_s"] + times["compile_s"]


RAW_FROM = "the env's timed states, alternating"
"""``raw_from`` of rows whose raw loop was timed by :func:`time_env_and_raw`; earlier rows
say ``"env-visited states"`` (the env's first four states, two of them from its untimed
warm-up) or nothing (the resting reset state)."""


def time_env_and_raw(
    step: Callable,
    raw: Callable | None,
    state: Any,
    actions: Sequence[Any],
    *,
    budget_s: float,
    warmup: int = 2,
    min_repeats: int = 5,
    max_repeats: int = 200,
    overflow: Callable | None = None,
) -> dict:
    """Wall time of the env step and of its raw physics from the same states, alternately.

    Each round times ``raw(s.pipeline_state)`` and then ``step(s, action)`` from the same
    state ``s``, and the next round starts from the step's result, so both see the states
    of one random-action rollout. Why: MuJoCo Warp's work grows with the contacts and
    constraint rows a state has (its buffers are filled, not fixed-size like MJX's JAX
    code), so a raw loop stepped from the rollout's first states, near the resting reset
    pose, can be cheaper than the later states the env step was timed on (on an H100 the
    env step's fastest tenth was within 1-8% of such a raw loop's median, its median 29-55%
    above it). Alternating also shares any drift of the card's clocks between the two.

    Args:
      step: the batched env step, ``(state, action) -> state``.
      raw: the batched physics of one env step on ``state.pipeline_state``, or None (env
        step only; ``"raw"`` is then None).
      state: the batched reset state the rollout starts from.
      actions: batched actions, used in turn.
      budget_s: timing seconds (both calls of a round count), within the repeat bounds.
      warmup: untimed rounds first (compiles and caches).
      min_repeats, max_repeats: bounds on the timed rounds.
      overflow: ``state -> per-world bool`` (MuJoCo Warp's ``physics_overflow``), read
        outside the timed calls; None where the physics has no buffers to overflow.

    Returns:
      ``{"env": summary, "raw": summary or None, "overflow_worlds": worlds whose physics
      overflowed in any timed or warm-up step (None without ``overflow``), "finite": the
      last observation finite}``; summaries as ``_common.time_call``'s.
    """
    env_times: list[float] = []
    raw_times: list[float] = []
    flagged = None
    start = time.perf_counter()
    rounds = 0
    while len(env_times) < max_repeats and (
        len(env_times) < min_repeats or time.perf_counter() - start < budget_s
    ):
        timed = rounds >= warmup
        if raw is not None:
            t0 = time.perf_counter()
            jax.block_until_ready(raw(state.pipeline_state))
            if timed:
                raw_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        state = jax.block_until_ready(step(state, actions[rounds % len(actions)]))
        if timed:
            env_times.append(time.perf_counter() - t0)
        else:
            start = time.perf_counter()  # the budget counts timed rounds only
        if overflow is not None:
            now = overflow(state)
            flagged = now if flagged is None else jnp.logical_or(flagged, now)
            jax.block_until_ready(flagged)
        rounds += 1
    return {
        "env": _common.summary(env_times),
        "raw": _common.summary(raw_times) if raw is not None else None,
        "overflow_worlds": None if flagged is None else int(jnp.sum(flagged)),
        "finite": bool(jnp.all(jnp.isfinite(state.obs["observation"]))),
    }


def bench_task(
    name: str, n: int, budget_s: float, overrides: dict, mode: str | None, raw: bool = True
) -> dict:
    env = envs.make(name, **overrides)
    if mode is None or env.backend == "warp":  # Warp batches by its own vmap rule
        mode = default_batching(env)  # lax.map for MJX's JAX code on a CPU, else vmap
    keys = jax.random.split(jax.random.key(0), n)
    reset, t_reset = _compile(over_envs(env.reset, mode), keys)
    # First calls timed apart: MuJoCo Warp builds its kernels at their first launch (or loads
    # them from its kernel cache), which XLA's compile above does not reach.
    t0 = time.perf_counter()
    state = jax.block_until_ready(reset(keys))
    first_reset = time.perf_counter() - t0
    actions = [
        jax.random.uniform(jax.random.key(i), (n, env.action_size), minval=-1.0, maxval=1.0)
        for i in range(4)
    ]
    step, t_step = _compile(over_envs(env.step, mode), state, actions[0])
    t0 = time.perf_counter()
    jax.block_until_ready(step(state, actions[0]))  # not donated: the rollout starts at state
    first_step = time.perf_counter() - t0
    substeps = env.config.n_substeps

    # Imported here, after ``envs`` (which imports MJX quietly): a module-level import ahead
    # of it would print MJX's "Failed to import warp" lines where warp-lang is absent.
    from mujoco import mjx

    def raw_env_step(d):  # the physics of one env step, nothing else
        return jax.lax.fori_loop(0, substeps, lambda _, x: mjx.step(env.mjx_model, x), d)

    if raw:
        raw_fn, t_raw = _compile(over_envs(raw_env_step, mode), state.pipeline_state)

    timing = time_env_and_raw(
        step,
        (lambda d: raw_fn(d).qpos) if raw else None,
        state,
        actions,
        budget_s=budget_s * (2 if raw else 1),  # as when each had its own budget
        overflow=(lambda s: s.info["physics_overflow"]) if env.backend == "warp" else None,
    )
    env_t, raw_t = timing["env"], timing["raw"]
    env_sps = n / env_t["median_s"]
    baseline = {}
    if raw:
        raw_sps = n / raw_t["median_s"]
        baseline = {
            "raw_env_steps_per_s": raw_sps,
            "raw_physics_steps_per_s": raw_sps * substeps,
            "wrapper_overhead": env_t["median_s"] / raw_t["median_s"] - 1.0,
            "raw_step_time": raw_t,
            "raw_from": RAW_FROM,
        }
    if timing["overflow_worlds"] is not None:
        baseline["physics_overflow_worlds"] = timing["overflow_worlds"]
    return {
        "task": name,
        "n": n,
        "overrides": overrides,
        "batching": mode,
        "n_substeps": substeps,
        "timestep": env.config.timestep,
        "physics": {
            "timestep": env.config.timestep,
            "n_substeps": substeps,
            "iterations": int(env.mj_model.opt.iterations),
            "ls_iterations": int(env.mj_model.opt.ls_iterations),
            "jacobian": env.config.jacobian,
        },
        "env_steps_per_s": env_sps,
        "env_physics_steps_per_s": env_sps * substeps,
        "env_step_time": env_t,
        **baseline,
        "compile_s": {"reset": t_reset, "step": t_step, **({"raw_step": t_raw} if raw else {})},
        "first_call_s": {"reset": first_reset, "step": first_step},
        "finite": timing["finite"],
        "memory": _common.device_memory(),
        "nv": int(env.mj_model.nv),
        "ngeom": int(env.mj_model.ngeom),
        "contact_pairs": count_contact_pairs(env.mj_model),
    }


def render(payload: dict) -> str:
    """The Markdown summary of a results payload (also used to re-render merged files)."""

    def mib(r):
        mem = r.get("memory") or {}
        return f"{mem['bytes_in_use'] / 2**20:,.0f}" if "bytes_in_use" in mem else "-"

    def overhead(r):
        if "raw_env_steps_per_s" not in r:  # --no-raw, or the older one-physics-step baseline
            return "-"
        rest = {RAW_FROM: "", "env-visited states": " (first states)"}.get(
            r.get("raw_from"), " (from rest)"
        )
        return f"{r['raw_env_steps_per_s']:,.0f} ({100 * r['wrapper_overhead']:+.0f}%){rest}"

    def first_calls(r):  # Warp's kernel builds (JAX rows: a step's time, not worth a column)
        first = r.get("first_call_s")
        if first is None or r.get("overrides", {}).get("impl") != "warp":
            return ""
        return f"; first calls {first['reset']:.1f} / {first['step']:.1f}"

    rows = [
        [
            r["task"],
            r["n"],
            ", ".join(f"{k}={v}" for k, v in r.get("overrides", {}).items()) or "default",
            f"{r['env_steps_per_s']:,.0f}",
            f"{r['env_physics_steps_per_s']:,.0f}",
            overhead(r),
            f"{r['compile_s']['reset']:.1f} / {r['compile_s']['step']:.1f} / "
            + (f"{r['compile_s']['raw_step']:.1f}" if "raw_step" in r["compile_s"] else "-")
            + first_calls(r),
            mib(r),
            (r.get("run") or payload).get("date", "-")[:10],
        ]
        for r in payload["results"]
    ]
    table = _common.markdown_table(
        [
            "task",
            "N",
            "physics",
            "env steps/s",
            "physics steps/s (env)",
            "raw env steps/s (env overhead)",
            "compile s",
            "device MiB in use",
            "measured",
        ],
        rows,
    )
    info = payload["device"]
    warp_lang = payload["versions"].get("warp-lang")  # rows of earlier runs: their JSON "run"
    warp = f", warp-lang {warp_lang}" if warp_lang else ""
    md = (
        f"# MJX env throughput on {info['device_kind']}\n\n"
        f"Latest run's versions (each row's own are in the JSON): "
        f"jax {payload['versions']['jax']}, mujoco {payload['versions']['mujoco']}, "
        f"mujoco-mjx {payload['mjx_version']}{warp}. Physics: the row's env options; 'default' "
        f"or physics=reference = gymnasium-robotics' settings (implicitfast, 20 x 0.002 s, "
        f"the XML's solver: Newton, at most 100 (Fetch) or 20 (Hand) iterations, 50 "
        f"line-search); each row's resolved "
        f"solver settings are in the JSON (`physics`). Which settings pass the parity tests "
        f"is in `benchmarks/README.md`.\n\nCommand (latest run; each row's own is in the "
        f"JSON): "
        f"`{payload['command']}`\n\n{table}\n\n"
        f"Raw = `vmap(fori_loop(n_substeps, mjx.step))` of the same model and batch, timed "
        f"alternately with the env step from the same states of one random-action rollout; "
        f"'(first states)': an earlier version stepped it from the rollout's first four "
        f"states only, near the resting reset pose, which on MuJoCo Warp (whose work grows "
        f"with the contacts a state has) can be cheaper than the later ones the env step was "
        f"timed on; '(from rest)': from the resting reset state, where the solver can stop "
        f"before its iteration cap (older rows without a raw column measured one physics "
        f"step per call). Compile column: batched "
        f"reset / env step / raw step, XLA's lowering and compile; MuJoCo Warp rows then give "
        f"the first calls of the reset and the env step, seconds that build Warp's kernels "
        f"(or load them from its kernel cache, ~/.cache/warp) at their first launch. Peak "
        f"device memory: {payload['memory']}\n" + _overflow_note(payload["results"])
    )
    return md


def _overflow_note(results: list[dict]) -> str:
    """The summary's line on MuJoCo Warp's buffer overflows, for rows that counted them."""
    counted = [r for r in results if "physics_overflow_worlds" in r]
    if not counted:
        return ""
    bad = [
        f"{r['task']} N={r['n']}: {r['physics_overflow_worlds']}"
        for r in counted
        if r["physics_overflow_worlds"]
    ]
    verdict = "overflowed in " + "; ".join(bad) if bad else "no world overflowed in any row"
    return (
        f"\nMuJoCo Warp rows: worlds whose contact or constraint buffers overflowed in any "
        f"step of the timed rollout (their physics dropped contacts): {verdict}.\n"
    )


def series(row: dict) -> str:
    """A row's line in the plot: its task and env options, less MuJoCo Warp's ``naconmax``
    (sized from N, so one setting's rows at several N share a line)."""
    options = {k: v for k, v in row.get("overrides", {}).items() if k != "naconmax"}
    return f"{row['task']} [{', '.join(f'{k}={v}' for k, v in options.items()) or 'default'}]"


def plot(payload: dict, path: pathlib.Path) -> bool:
    """Env steps/s against N, one line per task and physics setting (False: no matplotlib)."""
    try:
        import matplotlib
    except ImportError:
        return False
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines: dict[str, list[tuple[int, float]]] = {}
    for r in payload["results"]:
        lines.setdefault(series(r), []).append((r["n"], r["env_steps_per_s"]))
    fig, ax = plt.subplots(figsize=(11, 4.5))
    for label, points in sorted(lines.items()):
        points = sorted(dict(points).items())  # the latest row of a repeated (task, N) wins
        ax.plot(*zip(*points, strict=True), marker="o", label=label)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("parallel envs N")
    ax.set_ylabel("env steps / s")
    ax.set_title(f"MJX env throughput on {payload['device']['device_kind']}")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return True


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=_mjx_tasks())
    parser.add_argument(
        "--physics", nargs="+", default=["reference"], help="physics presets to measure"
    )
    parser.add_argument("--sizes", nargs="+", type=int, default=[1024, 4096, 16384])
    parser.add_argument("--budget", type=float, default=2.0, help="timing seconds per case")
    parser.add_argument("--quick", action="store_true", help="N = 2, FetchReach, CPU smoke")
    parser.add_argument("--iterations", type=int, default=None, help="solver iterations")
    parser.add_argument(
        "--ls-iterations", nargs="+", type=int, default=None, metavar="N",
        help="line-search iterations, side by side (e.g. 10 4); default: the preset's",
    )  # fmt: skip
    parser.add_argument(
        "--batching",
        choices=["vmap", "map"],
        default=None,
        help="MJX's JAX code only; default: map on CPU (envs.base.default_batching)",
    )
    parser.add_argument(
        "--impl", nargs="+", default=["jax"], choices=["jax", "warp"],
        help="MJX implementations, side by side (warp: MuJoCo Warp, envs.impl; needs warp-lang)",
    )  # fmt: skip
    parser.add_argument(
        "--contacts", nargs="+", default=None, metavar="CONTACTS",
        help="Fetch only: FetchConfig.contacts values, side by side (e.g. all touched); "
        "default: the env's own",
    )  # fmt: skip
    parser.add_argument(
        "--no-raw", action="store_true",
        help="skip the raw mjx.step loop (its compile too): env steps/s only, no wrapper overhead",
    )  # fmt: skip
    parser.add_argument("--append", action="store_true", help="merge into an existing JSON")
    parser.add_argument(
        "--merge", nargs="+", metavar="JSON", default=None,
        help="measure nothing: merge these results files (e.g. from another machine) into "
        "--out's file of their device, rows measured again replaced",
    )  # fmt: skip
    parser.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results"))
    args = parser.parse_args(argv)
    if args.merge:
        for path in merge_files(args.merge, args.out):
            print(f"merged into {path}")
        return
    if args.quick:
        args.tasks, args.sizes, args.budget = ["FetchReach"], [2], 0.5
    solver = {} if args.iterations is None else {"iterations": args.iterations}

    def options(name, physics, ls, contacts, impl, n):  # warp: naconmax for the N worlds
        extra = {} if impl == "jax" else {"impl": impl}
        if ls is not None:
            extra["ls_iterations"] = ls
        if contacts is not None:
            extra["contacts"] = contacts
        return mjx_impl.with_naconmax(name, {"physics": physics, **solver, **extra}, n)

    # Side by side: for each task, physics and N the line-search caps, contact options and
    # impls one after the other, so that a ratio between them compares cases of one process
    # and one size.
    cases = [
        (name, physics, n, ls, contacts, impl)
        for name in args.tasks
        for physics in args.physics
        for n in args.sizes
        for ls in args.ls_iterations or [None]
        for contacts in args.contacts or [None]
        for impl in args.impl
    ]
    for name, physics, _, ls, contacts, impl in cases:  # fail before any compile on bad values
        envs.make_config(name, **options(name, physics, ls, contacts, impl, 1))
    results = []
    for name, physics, n, ls, contacts, impl in cases:
        opts = options(name, physics, ls, contacts, impl, n)
        r = bench_task(name, n, args.budget, opts, args.batching, raw=not args.no_raw)
        results.append(r)
        label = ", ".join(
            x
            for x in (
                physics,
                ls is not None and f"ls_iterations={ls}",
                contacts and f"contacts={contacts}",
                impl,
            )
            if x
        )
        baseline = (
            f"raw {r['raw_env_steps_per_s']:,.0f}/s (overhead {100 * r['wrapper_overhead']:.0f}%)"
            if "raw_env_steps_per_s" in r
            else "no raw loop"
        )
        if "physics_overflow_worlds" in r:
            baseline += f"; overflowed worlds {r['physics_overflow_worlds']}"

        print(
            f"{name} [{label}] N={n}: {r['env_steps_per_s']:,.0f} env steps/s, {baseline}; "
            f"compile step {r['compile_s']['step']:.1f} s; mem {r['memory']}",
            flush=True,
        )
        # Rewritten after every case: a run cut off by a time limit keeps the cases it
        # finished.
        json_path, md_path = _write(args, results)
    print(f"wrote {json_path} and {md_path}")


def _case(r: dict) -> tuple:
    return r["task"], r["n"], json.dumps(r.get("overrides", {}), sort_keys=True)


def _provenance(payload: dict) -> dict:
    return {k: payload.get(k) for k in ("command", "date", "versions", "mjx_version")}


def merge_results(before: dict | None, after: dict) -> dict:
    """``after`` (a results payload) with the rows of ``before`` (an earlier payload of the
    same device, or None) that it did not measure again; every row keeps the command, date
    and versions of the run that measured it (``row["run"]``)."""

    def stamped(payload):
        return [r if "run" in r else {"run": _provenance(payload), **r} for r in payload["results"]]

    new = stamped(after)
    done = {_case(r) for r in new}
    old = [r for r in stamped(before) if _case(r) not in done] if before else []
    return {**after, "results": old + new}


def _save(out: str, payload: dict):
    md = render(payload)
    json_path, md_path = _common.write_results(out, "envs", payload, md)
    plot(payload, json_path.with_suffix(".png"))
    return json_path, md_path


def _earlier(out: str, slug: str) -> dict | None:
    path = pathlib.Path(out) / f"envs-{slug}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def _write(args, results: list[dict]):
    payload = _common.metadata(
        benchmark="envs",
        mjx_version=_common._version("mujoco-mjx"),
        memory=_common.device_memory(),
        results=results,
    )
    payload["versions"]["warp-lang"] = _common._version("warp-lang")
    # --append keeps earlier runs' rows (other tasks / sizes) from the same device's JSON.
    before = _earlier(args.out, payload["device"]["slug"]) if args.append else None
    return _save(args.out, merge_results(before, payload))


def merge_files(paths: list[str], out: str) -> list[pathlib.Path]:
    """Merges results files (e.g. written on another machine) into ``out``'s file of their
    device (``envs-<slug>.json``, re-rendered with its plot); returns the paths written."""
    written = []
    for path in paths:
        after = json.loads(pathlib.Path(path).read_text())
        if after.get("benchmark") != "envs":
            raise SystemExit(f"{path}: benchmark is {after.get('benchmark')!r}, expected 'envs'")
        merged = merge_results(_earlier(out, after["device"]["slug"]), after)
        written.append(_save(out, merged)[0])
    return written


if __name__ == "__main__":
    main()
