"""XLA CPU compiler settings for the MJX programs: compile and run times, side by side.

    python benchmarks/xla_cpu.py [--settings default no-fusion-emitters] [--repeats 2] \\
        [--tasks FetchPush HandManipulateBlockRotateXYZ] [--epoch-env FetchReach] \\
        [--out benchmarks/results]

A CPU run of jaxher is bound by XLA's compiles of MJX programs (CI's tests, ``jaxher train``
on a laptop). XLA's CPU backend fixes its flags when it starts, so every setting runs in a
fresh subprocess with ``XLA_FLAGS`` set and ``JAX_PLATFORMS=cpu``; the settings alternate
(A B A B ...) so that drift in the machine's load reaches each alike. For each setting and
repeat, one process measures, from scratch (no persistent compilation cache):

  - per task in ``--tasks``: lower + XLA compile time of ``jit(env.reset)`` and of
    ``jit(env.step)`` (one env, unbatched: what ``lax.map`` batching steps on a CPU), and the
    median time of one step;
  - the epoch program of ``jaxher train --env <epoch-env>`` on a CPU (the ``cpu`` preset of
    ``jaxher.presets``): lower + compile and one epoch's run time; and the same for
    PointReach (no MJX: the learner's own share);
  - the learner as the test suite compiles it most: ``jit(vmap(train))`` over 2 seeds of
    PointReach at the learning tests' sizes (:data:`LEARNER_TRAIN`, three reference epochs),
    lower + compile and the whole run.

Numerics: after 10 steps under fixed random actions, the largest absolute difference of each
task's observation from the first setting's (different fusion, different float32 rounding).

Writes ``<out>/xla-cpu-<device>.json`` / ``.md`` after every process, so a run cut short
keeps what finished (``complete`` false).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

# jaxher.xla imports no jax: the children set XLA_FLAGS first
from jaxher.xla import CPU_COMPILER_OPTIONS, FUSION_EMITTERS, xla_flags_with

# Name -> XLA flags. "no-fusion-emitters": XLA's older loop-fusion code generator, in place
# of the MLIR fusion emitters that are the CPU default in jaxlib 0.10 / 0.11.
# "no-fusion-emitters-o1": jaxher train's own CPU options, which add LLVM's -O1 pipeline for
# the generated code in place of XLA's default level 3 (LLVM's share of a learner compile on
# a CPU is ~85 %; the matmuls are library calls it does not compile).
SETTINGS = {
    "default": "",
    "no-fusion-emitters": xla_flags_with({FUSION_EMITTERS: False}, ""),
    "no-fusion-emitters-o1": xla_flags_with(CPU_COMPILER_OPTIONS, ""),
}
TRACE_STEPS = 10  # steps of the numerics check
# tests/test_train.py's HER learning test: the reference schedule, 64-unit nets, 3 epochs
LEARNER_TRAIN = {
    "ddpg.hidden_sizes": (64, 64, 64),
    "train.n_test_episodes": 100,
    "train.epochs": 3,
}
LEARNER_SEEDS = 2


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--settings", nargs="+", default=list(SETTINGS), metavar="NAME")
    p.add_argument("--repeats", type=int, default=2, help="processes per setting")
    p.add_argument("--tasks", nargs="+", default=["FetchPush", "HandManipulateBlockRotateXYZ"])
    p.add_argument(
        "--epoch-env",
        default="FetchReach",
        help="env of the training-epoch program ('none': skip both epoch programs)",
    )
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    p.add_argument("--child", help=argparse.SUPPRESS)  # JSON path: run one measurement here
    args = p.parse_args(argv)
    unknown = [s for s in args.settings if s not in SETTINGS]
    if unknown:
        p.error(f"unknown setting(s) {unknown}; allowed: {', '.join(SETTINGS)}")
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    import envs  # names checked before any process starts

    for name in [*args.tasks, *([] if args.epoch_env == "none" else [args.epoch_env])]:
        if name not in envs.registered():
            p.error(f"unknown env '{name}'; registered: {', '.join(envs.registered())}")
    return args


def _env_case(name: str) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs

    env = envs.make(name)
    reset, reset_t = _common.timed_compile(env.reset, jax.random.key(0))
    state = reset(jax.random.key(0))
    n_act = env.action_size
    step, step_t = _common.timed_compile(env.step, state, jnp.zeros(n_act))
    actions = jax.random.uniform(jax.random.key(1), (TRACE_STEPS, n_act), minval=-1, maxval=1)
    jax.block_until_ready(step(state, actions[0]))  # first call apart from the timed ones
    times, s = [], state
    for a in actions:
        t0 = time.perf_counter()
        s = jax.block_until_ready(step(s, a))
        times.append(time.perf_counter() - t0)
    return {
        "task": name,
        "reset": reset_t,
        "step": {**step_t, "run_median_s": statistics.median(times)},
        "observation": np.asarray(s.obs["observation"]).tolist(),
    }


def _epoch_case(name: str) -> dict:
    import jax

    import envs
    from jaxher import presets
    from jaxher.train import make_train

    plan = presets.resolve(name, preset="cpu", backend="cpu")
    trainer = make_train(plan.config, envs.make(name, **plan.env_options))
    state = jax.jit(trainer.init)(jax.random.key(0))
    epoch, times = _common.timed_compile(trainer.run_epoch, state, jax.random.key(1))
    t0 = time.perf_counter()
    jax.block_until_ready(epoch(state, jax.random.key(1)))
    return {"env": name, "epoch": {**times, "run_s": time.perf_counter() - t0}}


def _train_case() -> dict:
    import jax

    from jaxher.config import Config, with_overrides
    from jaxher.train import make_train

    trainer = make_train(with_overrides(Config(), LEARNER_TRAIN))
    keys = jax.random.split(jax.random.key(0), LEARNER_SEEDS)
    train, times = _common.timed_compile(jax.vmap(trainer.train), keys)
    t0 = time.perf_counter()
    jax.block_until_ready(train(keys))
    name = f"PointReach train, {LEARNER_SEEDS} seeds vmapped (tests' sizes)"
    return {"name": name, "train": {**times, "run_s": time.perf_counter() - t0}}


def _child(args) -> int:
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    out = {"tasks": [_env_case(n) for n in args.tasks], "epochs": []}
    if args.epoch_env != "none":
        out["epochs"] = [_epoch_case(n) for n in dict.fromkeys([args.epoch_env, "PointReach"])]
        out["trains"] = [_train_case()]
    Path(args.child).write_text(json.dumps(out))
    return 0


def _run_child(args, setting: str, path: Path) -> dict:
    env = dict(os.environ, XLA_FLAGS=SETTINGS[setting], JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join([str(_common.REPO_ROOT), env.get("PYTHONPATH", "")])
    argv = [sys.executable, __file__, "--child", str(path), "--tasks", *args.tasks]
    argv += ["--epoch-env", args.epoch_env]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(f"setting {setting!r} failed:\n{proc.stderr[-4000:]}")
    took = time.perf_counter() - t0
    return {"setting": setting, "process_s": took, **json.loads(path.read_text())}


def _programs(run: dict):
    """(program name, lower + compile s, run s) of one process's measurements."""
    for t in run["tasks"]:
        yield f"{t['task']} reset", t["reset"]["lower_s"] + t["reset"]["compile_s"], None
        s = t["step"]
        yield f"{t['task']} step", s["lower_s"] + s["compile_s"], s["run_median_s"]
    for e in run["epochs"]:
        p = e["epoch"]
        yield f"{e['env']} epoch (CPU defaults)", p["lower_s"] + p["compile_s"], p["run_s"]
    for t in run.get("trains", []):
        p = t["train"]
        yield t["name"], p["lower_s"] + p["compile_s"], p["run_s"]


def _median_table(runs: list[dict]):
    table: dict[str, dict[str, dict[str, list[float]]]] = {}
    for run in runs:
        for prog, comp, ran in _programs(run):
            cell = table.setdefault(prog, {}).setdefault(run["setting"], {"c": [], "r": []})
            cell["c"].append(comp)
            if ran is not None:
                cell["r"].append(ran)
    return {
        prog: {
            s: {
                "compile_s": statistics.median(c["c"]),
                "run_s": statistics.median(c["r"]) if c["r"] else None,
                "processes": len(c["c"]),
            }
            for s, c in by.items()
        }
        for prog, by in table.items()
    }


def _numerics(runs: list[dict], first: str) -> dict[str, dict[str, float]]:
    import numpy as np

    ref = next((r for r in runs if r["setting"] == first), None)
    out: dict[str, dict[str, float]] = {}
    if ref is None:
        return out
    for run in runs:
        for t, t0 in zip(run["tasks"], ref["tasks"], strict=True):
            diff = np.max(np.abs(np.subtract(t["observation"], t0["observation"])))
            prev = out.setdefault(t["task"], {}).get(run["setting"], 0.0)
            out[t["task"]][run["setting"]] = max(prev, float(diff))
    return out


def _markdown(payload) -> str:
    settings, medians = payload["settings"], payload["medians"]
    first = settings[0]
    fmt = lambda x: "-" if x is None else _common.fmt_time(x)
    header = ["program"] + [f"{s}: compile / run" for s in settings]
    header += [f"{s} / {first}: compile" for s in settings[1:]]
    rows = []
    for prog, by in medians.items():
        row = [prog] + [
            f"{fmt(by[s]['compile_s'])} / {fmt(by[s]['run_s'])}" if s in by else "-"
            for s in settings
        ]
        row += [
            f"{by[s]['compile_s'] / by[first]['compile_s']:.2f}" if s in by and first in by else "-"
            for s in settings[1:]
        ]
        rows.append(row)
    flags = ", ".join(f"`{s}`: `{SETTINGS[s] or '(none)'}`" for s in settings)
    label = lambda s: f"{s} (its own repeat)" if s == first else s
    numerics = "; ".join(
        f"{task}: "
        + ", ".join(
            f"{label(s)} {d:.2g}" for s, d in by.items() if s != first or payload["repeats"] > 1
        )
        for task, by in payload["numerics"].items()
    )
    return "\n".join(
        [
            f"# XLA CPU settings for MJX programs on {payload['device']['device_kind']}",
            "",
            f"Command: `{payload['command']}`  ",
            f"Versions: {payload['versions']}  ",
            f"Date: {payload['date']}  ",
            f"CPU cores: {os.cpu_count()}; settings: {flags}",
            "",
            f"Medians over {payload['repeats']} fresh process(es) per setting, run one "
            "after the other, settings alternating. Compile = lower + XLA compile, from scratch; "
            "run = one env step (median of 10), one epoch or the whole vmapped train.",
            "",
            _common.markdown_table(header, rows),
            "",
            f"Largest |observation difference| from `{first}` after {TRACE_STEPS} steps of "
            f"the same actions: {numerics or '-'}.",
            *([] if payload["complete"] else ["", "**Partial**: the run stopped early."]),
        ]
    )


def main(argv=None) -> int:
    args = _args(argv)
    if args.child:
        return _child(args)
    import tempfile

    os.environ["JAX_PLATFORMS"] = "cpu"  # the device recorded is the CPU the children use
    order = [s for _ in range(args.repeats) for s in args.settings]
    runs: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, setting in enumerate(order):
            run = _run_child(args, setting, Path(tmp) / f"{i}.json")
            runs.append(run)
            print(f"{setting}: process {run['process_s']:.0f} s", flush=True)
            payload = _common.metadata(
                benchmark="xla_cpu",
                settings=args.settings,
                flags={s: SETTINGS[s] for s in args.settings},
                repeats=args.repeats,
                runs=runs,
                medians=_median_table(runs),
                numerics=_numerics(runs, args.settings[0]),
                complete=len(runs) == len(order),
            )
            paths = _common.write_results(args.out, "xla-cpu", payload, _markdown(payload))
    print(paths[1].read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
