"""Throughput of the MJX Fetch envs on the default JAX device, next to raw ``mjx.step``.

    PYTHONPATH=. python benchmarks/envs.py [--tasks FetchPush ...] [--sizes 1024 4096 16384]
    PYTHONPATH=. python benchmarks/envs.py --quick     # tiny CPU smoke run (N = 2, FetchReach)

For every task and batch size N, in one process on ``jax.devices()[0]``:
  - env steps/s of ``jit(vmap(env.step))`` (one env step = ``n_substeps`` physics steps,
    the mocap / gripper logic and the observation) and the physics steps/s it implies;
  - physics steps/s of ``jit(vmap(mjx.step))`` on the same model and batch;
  (``lax.map`` instead of ``vmap`` on a CPU, see ``_batch``)
  - compile time (lower + compile) of the batched reset, env step and raw step;
  - peak device memory after the run, where the backend reports it.
Writes ``<out>/envs-<device>.json`` and ``<out>/envs-<device>.md`` with device name, jax /
mujoco / mjx versions and the command. The raw ``mjx.step`` column is one physics step per
jitted call, so at small N it includes a per-call dispatch cost that the env step (20
substeps in one call) amortises.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # checkout root

import jax
import jax.numpy as jnp
from mujoco import mjx

import envs
from benchmarks import _common

TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")


def _compile(fn, *args):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def _batch(fn, mode: str):
    """``vmap`` (accelerators) or a sequential ``lax.map`` (CPU: vmap with the model closed
    over sends XLA's constant folding into compiles of many minutes, even for N = 2)."""
    if mode == "vmap":
        return jax.vmap(fn)
    return lambda *xs: jax.lax.map(lambda x: fn(*x), xs)


def bench_task(name: str, n: int, budget_s: float, overrides: dict, mode: str) -> dict:
    env = envs.make(name, **overrides)
    keys = jax.random.split(jax.random.key(0), n)
    reset, t_reset = _compile(_batch(env.reset, mode), keys)
    state = jax.block_until_ready(reset(keys))
    actions = [
        jax.random.uniform(jax.random.key(i), (n, 4), minval=-1.0, maxval=1.0) for i in range(4)
    ]
    step, t_step = _compile(_batch(env.step, mode), state, actions[0])
    raw_step = _batch(lambda d: mjx.step(env.mjx_model, d), mode)
    raw, t_raw = _compile(raw_step, state.pipeline_state)

    # Chain states so that every timed call starts from where the previous one ended.
    holder = {"s": state, "d": state.pipeline_state, "i": 0}

    def env_call():
        holder["i"] += 1
        holder["s"] = step(holder["s"], actions[holder["i"] % 4])
        return holder["s"].obs["observation"]

    def raw_call():
        holder["d"] = raw(holder["d"])
        return holder["d"].qpos

    env_t = _common.time_call(env_call, [()], warmup=2, budget_s=budget_s)
    raw_t = _common.time_call(raw_call, [()], warmup=2, budget_s=budget_s)
    finite = bool(jnp.all(jnp.isfinite(holder["s"].obs["observation"])))
    env_sps = n / env_t["median_s"]
    return {
        "task": name,
        "n": n,
        "overrides": overrides,
        "batching": mode,
        "n_substeps": env.config.n_substeps,
        "env_steps_per_s": env_sps,
        "env_physics_steps_per_s": env_sps * env.config.n_substeps,
        "raw_physics_steps_per_s": n / raw_t["median_s"],
        "env_step_time": env_t,
        "raw_step_time": raw_t,
        "compile_s": {"reset": t_reset, "step": t_step, "raw_step": t_raw},
        "finite": finite,
        "nv": int(env.mj_model.nv),
        "ngeom": int(env.mj_model.ngeom),
    }


def _memory() -> dict | None:
    stats = getattr(jax.devices()[0], "memory_stats", lambda: None)()
    if not stats:
        return None
    return {k: stats[k] for k in ("peak_bytes_in_use", "bytes_limit") if k in stats}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--sizes", nargs="+", type=int, default=[1024, 4096, 16384])
    parser.add_argument("--budget", type=float, default=2.0, help="timing seconds per case")
    parser.add_argument("--quick", action="store_true", help="N = 2, FetchReach, CPU smoke")
    parser.add_argument("--iterations", type=int, default=None, help="solver iterations")
    parser.add_argument("--ls-iterations", type=int, default=None, help="line-search iters")
    parser.add_argument(
        "--batching", choices=["vmap", "map"], default=None, help="default: map on CPU"
    )
    parser.add_argument("--append", action="store_true", help="merge into an existing JSON")
    parser.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results"))
    args = parser.parse_args(argv)
    if args.quick:
        args.tasks, args.sizes, args.budget = ["FetchReach"], [2], 0.5
    overrides = {
        k: v
        for k, v in (("iterations", args.iterations), ("ls_iterations", args.ls_iterations))
        if v is not None
    }
    mode = args.batching or ("map" if jax.default_backend() == "cpu" else "vmap")
    results = []
    for name in args.tasks:
        for n in args.sizes:
            r = bench_task(name, n, args.budget, overrides, mode)
            r["command"] = _common.command_line()
            results.append(r)
            print(
                f"{name} N={n}: {r['env_steps_per_s']:,.0f} env steps/s "
                f"({r['env_physics_steps_per_s']:,.0f} physics/s; raw mjx.step "
                f"{r['raw_physics_steps_per_s']:,.0f}/s); "
                f"compile step {r['compile_s']['step']:.1f} s",
                flush=True,
            )
    if args.append:
        # Keep earlier runs' rows (other tasks / sizes) from the same device's JSON.
        slug = _common.device_info()["slug"]
        old = pathlib.Path(args.out) / f"envs-{slug}.json"
        if old.is_file():

            def case(r):
                return r["task"], r["n"], json.dumps(r.get("overrides", {}), sort_keys=True)

            done = {case(r) for r in results}
            earlier = json.loads(old.read_text())["results"]
            results = [r for r in earlier if case(r) not in done] + results
    rows = [
        [
            r["task"],
            r["n"],
            ", ".join(f"{k}={v}" for k, v in r.get("overrides", {}).items()) or "default",
            f"{r['env_steps_per_s']:,.0f}",
            f"{r['env_physics_steps_per_s']:,.0f}",
            f"{r['raw_physics_steps_per_s']:,.0f}",
            f"{r['compile_s']['reset']:.1f} / {r['compile_s']['step']:.1f} / "
            f"{r['compile_s']['raw_step']:.1f}",
        ]
        for r in results
    ]
    payload = _common.metadata(
        benchmark="envs",
        mjx_version=_common._version("mujoco-mjx"),
        memory=_memory(),
        results=results,
    )
    table = _common.markdown_table(
        [
            "task",
            "N",
            "physics",
            "env steps/s",
            "physics steps/s (env)",
            "raw mjx.step /s",
            "compile s",
        ],
        rows,
    )
    info = payload["device"]
    md = (
        f"# MJX Fetch env throughput on {info['device_kind']}\n\n"
        f"jax {payload['versions']['jax']}, mujoco {payload['versions']['mujoco']}, "
        f"mujoco-mjx {payload['mjx_version']}. Physics 'default' = the env defaults "
        f"(implicitfast, 20 x 0.002 s, the XML's solver settings: Newton, 100 iterations, "
        f"50 line-search).\n\nCommand (latest run; each row's own is in the JSON): "
        f"`{payload['command']}`\n\n{table}\n\n"
        f"Compile column: batched reset / env step / raw mjx.step. Peak device memory: "
        f"{payload['memory']}\n"
    )
    json_path, md_path = _common.write_results(args.out, "envs", payload, md)
    print(f"wrote {json_path} and {md_path}")


if __name__ == "__main__":
    main()
