"""Where a training epoch's time goes: one epoch under ``jax.profiler``, summarised.

    PYTHONPATH=. python benchmarks/profile_epoch.py --env FetchPush --seeds 3   # on a GPU
    python benchmarks/profile_epoch.py --env PointReach                        # CPU preset

Builds the run's plan (:func:`jaxher.presets.resolve`) and its epoch program as
:mod:`jaxher.runner` does (every seed in one jitted, state-donating program), compiles it, runs
``--warmup`` epochs (MuJoCo Warp builds its kernels at the first launch), times ``--epochs``
epochs without the profiler, then traces as many more with
``jax.profiler.trace(create_perfetto_trace=True)`` and summarises the trace
(:func:`summarise`): the device's busy time against the epoch's wall time, the time in each
kind of work (XLA's fused kernels, matrix multiplies, MuJoCo Warp's and other custom kernels,
memory copies host to device, device to host and on the device), the host's share, and the
largest kernels by total time. Writes ``<out>/profile-<env>-<sampler>[-<tag>]-<device>.json``
/ ``.md``; ``--trace-dir`` keeps the raw trace (open it in Perfetto or TensorBoard).
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

KINDS = ("xla fusion", "matmul", "custom kernel", "memcpy h2d", "memcpy d2h", "memcpy d2d")
"""Kinds of device work :func:`kind` tells apart."""


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="PointReach")
    p.add_argument("--sampler", default="her")
    p.add_argument("--seeds", type=int, default=1, help="seeds vmapped in one program")
    _common.add_preset_argument(p)
    _common.add_override_arguments(p)
    p.add_argument("--warmup", type=int, default=1, help="epochs run before any timing")
    p.add_argument("--epochs", type=int, default=1, help="epochs timed, then as many traced")
    p.add_argument("--top", type=int, default=15, help="kernels listed by total time")
    p.add_argument("--trace-dir", default=None, help="keep the raw trace here")
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    _common.add_tag_argument(p)
    args = p.parse_args(argv)
    _common.check_tag(p, args.tag)
    for name in ("warmup", "epochs", "top"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    return args


def kind(name: str) -> str:
    """The kind of device work an event named ``name`` is (one of :data:`KINDS`: a kernel
    of no other kind is a custom kernel), from the names CUDA, cuBLAS / CUTLASS and XLA give
    their kernels."""
    n = name.lower()
    if "memcpy" in n or "memset" in n:
        n = n.replace("htod", "h2d").replace("dtoh", "d2h").replace("dtod", "d2d")
        return next((f"memcpy {d}" for d in ("h2d", "d2h") if d in n), "memcpy d2d")
    if any(s in n for s in ("gemm", "cutlass", "xmma", "cublas", "matmul", "sm90_", "dot")):
        return "matmul"
    if any(s in n for s in ("fusion", "loop_", "input_", "reduce", "transpose", "copy", "convert")):
        return "xla fusion"
    return "custom kernel"


_HOST_CONTAINERS = ("$", "ThunkExecutor", "while", "conditional", "call", "Thunk")


def _processes(events: Iterable[Mapping[str, Any]]) -> dict[Any, str]:
    return {
        e["pid"]: e.get("args", {}).get("name", "")
        for e in events
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }


def summarise(trace: Mapping[str, Any], epochs: int, wall_s: float, top: int = 15) -> dict:
    """The summary of a Chrome / Perfetto trace (``traceEvents``) of ``epochs`` epochs that took
    ``wall_s`` seconds.

    Device events are the complete (``"ph": "X"``) events of processes named like a device
    (``/device:GPU:0`` ...). Without any (a CPU run) the host's XLA operations stand in
    (Python frames, loops and executors that enclose them left out). Busy time is the union
    of the chosen events' intervals (overlapping streams counted once).

    Returns:
      ``{"device_events", "device_busy_s", "device_busy_fraction", "per_epoch_busy_s",
      "kinds": {kind: {"s", "count", "fraction_of_busy"}}, "top": [{"name", "kind", "s",
      "count"}], "largest_costs": [the 3 kinds with the most time]}``; seconds are totals over
      the ``epochs`` traced.
    """
    events = trace.get("traceEvents", [])
    names = _processes(events)
    device = {pid for pid, n in names.items() if "/device:" in n}
    complete = [e for e in events if e.get("ph") == "X" and "dur" in e]
    if device:
        chosen = [e for e in complete if e["pid"] in device]
    else:  # the host's XLA operations: no Python frames, no loops or executors around them
        chosen = [e for e in complete if not e["name"].startswith(_HOST_CONTAINERS)]
    intervals = sorted((float(e["ts"]), float(e["ts"]) + float(e["dur"])) for e in chosen)
    busy_us, end = 0.0, float("-inf")
    for start, stop in intervals:  # union of the intervals
        if stop > end:
            busy_us += stop - max(start, end)
            end = stop
    by_kind: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])
    by_name: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])
    for e in chosen:
        k = kind(e["name"])
        by_kind[k][0] += e["dur"] / 1e6
        by_kind[k][1] += 1
        by_name[e["name"]][0] += e["dur"] / 1e6
        by_name[e["name"]][1] += 1
    total = sum(v[0] for v in by_kind.values()) or 1.0
    kinds = {
        k: {"s": v[0], "count": int(v[1]), "fraction_of_busy": v[0] / total}
        for k, v in sorted(by_kind.items(), key=lambda kv: -kv[1][0])
    }
    ranked = sorted(by_name.items(), key=lambda kv: -kv[1][0])[:top]
    busy_s = busy_us / 1e6
    return {
        "device_events": "device" if device else "host (no device process in the trace)",
        "device_busy_s": busy_s,
        "device_busy_fraction": busy_s / wall_s if wall_s > 0 else None,
        "per_epoch_busy_s": busy_s / epochs,
        "kinds": kinds,
        "top": [{"name": n, "kind": kind(n), "s": v[0], "count": int(v[1])} for n, v in ranked],
        "largest_costs": list(kinds)[:3],
    }


def _read_trace(trace_dir: Path) -> dict:
    paths = sorted(trace_dir.rglob("*perfetto_trace.json.gz")) or sorted(
        trace_dir.rglob("*.trace.json.gz")
    )
    if not paths:
        raise SystemExit(f"no trace written under {trace_dir}")
    with gzip.open(paths[-1], "rt") as f:
        return json.load(f)


def _markdown(payload: dict) -> str:
    s = payload["summary"]
    lines = _common.markdown_header(f"One training epoch profiled: {payload['env']}", payload)
    lines += [
        f"Card: {payload['device']['device_kind']}; preset {payload['preset']}, sampler "
        f"{payload['sampler']}, {len(payload['seeds'])} seed(s), env options "
        f"{payload['env_options']}; compile {payload['compile_s']:.1f} s, warm-up epoch(s) "
        f"{', '.join(f'{t:.2f}' for t in payload['warmup_epoch_s'])} s.",
        "",
        f"Epoch wall time: {payload['epoch_s']:.3f} s (median of {payload['epochs']} untraced), "
        f"{payload['traced_epoch_s']:.3f} s traced; {s['device_events']} events busy "
        f"{s['per_epoch_busy_s']:.3f} s an epoch "
        f"({100 * (s['device_busy_fraction'] or 0):.0f} % of the traced wall time).",
        "",
        f"Largest costs: {', '.join(s['largest_costs'])}.",
        "",
        _common.markdown_table(
            ("kind", "s (traced epochs)", "events", "share of busy time"),
            [
                (k, f"{v['s']:.3f}", v["count"], f"{100 * v['fraction_of_busy']:.1f} %")
                for k, v in s["kinds"].items()
            ],
        ),
        "",
        _common.markdown_table(
            ("kernel", "kind", "s", "events"),
            [(f"`{t['name'][:80]}`", t["kind"], f"{t['s']:.4f}", t["count"]) for t in s["top"]],
        ),
    ]
    return "\n".join(lines)


def _say(message: str) -> None:
    """Progress on stderr, at once (a run cut short shows where its time went)."""
    print(f"profile_epoch: {message}", file=sys.stderr, flush=True)


def run(argv=None) -> tuple[dict, Path]:
    args = _args(argv)
    plan = _common.run_plan(args, sampler=args.sampler)  # validated before JAX compiles
    import jax
    import numpy as np

    from jaxher import runner, xla

    trainer = runner._build(plan, None)
    n = len(plan.seeds)
    options = xla.compiler_options(jax.default_backend())
    k_init, k_run = runner.seed_keys(plan.seeds)
    program = runner._program(trainer, n, options, k_init)
    state = program.init(k_init)
    epoch, compile_s = 0, time.perf_counter()
    compiled = program.epoch.lower(state, runner.epoch_keys(k_run, 0)).compile()
    compile_s = time.perf_counter() - compile_s
    _say(f"lowered and compiled the epoch program in {compile_s:.1f} s")

    def one():
        nonlocal state, epoch
        t0 = time.perf_counter()
        state, metrics = compiled(state, runner.epoch_keys(k_run, epoch))
        jax.block_until_ready((state, metrics))
        epoch += 1
        return time.perf_counter() - t0

    warm = [one() for _ in range(args.warmup)]
    _say(f"warm-up epoch(s): {', '.join(f'{t:.2f}' for t in warm)} s")
    timed = [one() for _ in range(args.epochs)]
    _say(f"timed epoch(s): {', '.join(f'{t:.2f}' for t in timed)} s; tracing {args.epochs} more")
    with tempfile.TemporaryDirectory() as tmp:
        trace_dir = Path(args.trace_dir or tmp)
        with jax.profiler.trace(str(trace_dir), create_perfetto_trace=True):
            traced_s = sum(one() for _ in range(args.epochs))  # the trace's writing left out
        t0 = time.perf_counter()
        trace = _read_trace(trace_dir)
        _say(f"traced {traced_s:.2f} s; trace written and read in {time.perf_counter() - t0:.1f} s")
        summary = summarise(trace, args.epochs, traced_s, args.top)
    payload = _common.metadata(
        benchmark="profile",
        env=plan.config.train.env,
        sampler=plan.config.train.sampler,
        preset=plan.preset,
        seeds=list(plan.seeds),
        env_options=dict(plan.env_options),
        config=plan.to_dict()["config"],
        compile_s=compile_s,
        warmup_epoch_s=warm,
        epochs=args.epochs,
        epoch_s=float(np.median(timed)),
        traced_epoch_s=traced_s / args.epochs,
        summary=summary,
    )
    name = _common.run_name("profile", plan.config.train.env, plan.config.train.sampler,
                            tag=args.tag)  # fmt: skip
    _, md = _common.write_results(args.out, name, payload, _markdown(payload))
    print(_markdown(payload))
    return payload, md


if __name__ == "__main__":
    run()
