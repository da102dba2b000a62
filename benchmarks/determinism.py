"""Does the same seed give the same result on the same device? Env rollout and training.

    python benchmarks/determinism.py --env FetchPickAndPlace --env-option physics=fast \\
        --env-option impl=warp [--seeds 3] [--epochs 2] [--steps 50] [--set k=v ...] \\
        [--settings default exclude-nondeterministic-ops deterministic-ops] [--processes 2]
    python benchmarks/determinism.py --env FetchPush --preset fast \
        --settings default warp-run-to-run deterministic-ops deterministic

For each setting (``XLA_FLAGS`` of the process and MuJoCo Warp's determinism,
:func:`envs.impl.set_warp_determinism`; see ``SETTINGS``), ``--processes`` fresh
processes each, one after the other. Every process compiles its XLA programs from scratch
(the persistent compilation cache is off, so XLA's GPU autotuning runs again in each, as on
a new machine; MuJoCo Warp's kernels still load from its own cache, ``~/.cache/warp``) and
runs, twice in the process from the same keys:

- **env**: ``jit`` of ``n`` envs' reset and ``--steps`` random-action env steps (the run's
  batching: vmap, or ``lax.map`` for MJX's JAX code on a CPU), ``n`` the run's ``num_envs``
  times ``--seeds``; compared: the final observations (``obs``: observation, achieved and
  desired goal);
- **train**: ``jit(vmap(init))`` of ``--seeds`` seeds, then ``--epochs`` epochs of
  ``jit(vmap(run_epoch))`` (the epoch program ``benchmarks/train.py`` trains, the run
  resolved by ``jaxher.presets.resolve`` from ``--preset``, ``--set`` and ``--env-option``);
  compared after each epoch: the learner (networks, targets, Adam), normaliser statistics,
  replay buffer, sampler state and the epoch's metrics.

Each is summarised by SHA-256 digests of its arrays' bytes: equal digests across the two runs
of a process say the compiled program is deterministic; equal digests across processes say
that a rerun (a new compile) reproduces it too. Within a process the largest absolute
difference of each part is reported as well, and the epoch at which the runs first part; each
epoch is timed, so the settings' cost in speed compares side by side in one run.

Writes ``<out>/determinism-<env>[-<physics>][-<impl>][-<tag>]-<device>.json`` / ``.md`` after
every process, so a call cut short keeps the processes that finished (``complete`` false).
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

_DETERMINISTIC_OPS = "--xla_gpu_deterministic_ops=true"
# Each setting's XLA_FLAGS (appended to the caller's) and MuJoCo Warp determinism. XLA's GPU
# flags parse on any backend, so a CPU run takes every setting too (they change nothing there).
SETTINGS = {
    "default": ("", "off"),
    # deterministic implementations of scatter and the other ops that use atomics; autotuning on
    "exclude-nondeterministic-ops": ("--xla_gpu_exclude_nondeterministic_ops=true", "off"),
    # the above, and autotuning off (the same kernels in every process)
    "deterministic-ops": (_DETERMINISTIC_OPS, "off"),
    # warp-lang's deterministic atomics in MuJoCo Warp's kernels, XLA's defaults
    "warp-run-to-run": ("", "run-to-run"),
    # both: XLA's deterministic ops and Warp's deterministic atomics
    "deterministic": (_DETERMINISTIC_OPS, "run-to-run"),
}
XLA_SETTINGS = ("default", "exclude-nondeterministic-ops", "deterministic-ops")
"""``--settings``' default: XLA's alone (the Warp ones need warp-lang >= 1.15)."""
PARTS = ("learner", "stats", "buffer", "sampler", "metrics")
_RESULT = "DETERMINISM-RESULT "


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="PointReach")
    _common.add_preset_argument(p)
    _common.add_override_arguments(p)
    p.add_argument("--seeds", type=int, default=1, help="seeds vmapped in the train program")
    p.add_argument("--epochs", type=int, default=2, help="epochs of each training run")
    p.add_argument("--steps", type=int, default=50, help="env steps of each env rollout")
    p.add_argument(
        "--settings",
        nargs="+",
        default=list(XLA_SETTINGS),
        metavar="SETTING",
        help=f"settings, one or more of: {', '.join(SETTINGS)} (default: the first three)",
    )
    p.add_argument("--processes", type=int, default=2, help="fresh processes per setting")
    _common.add_tag_argument(p)
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    p.add_argument(
        "--markdown-only",
        metavar="FILE.json",
        default=None,
        help="measure nothing: write FILE.md again from FILE.json (this revision's table)",
    )
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)  # one process's setting
    args = p.parse_args(argv)
    for name, low in (("--seeds", 1), ("--epochs", 1), ("--steps", 1), ("--processes", 1)):
        value = getattr(args, name[2:])
        if value < low:
            p.error(f"{name} must be >= {low}, got {value}")
    bad = [s for s in args.settings if s not in SETTINGS]
    if bad:
        p.error(f"--settings: unknown {', '.join(map(repr, bad))}; allowed: {', '.join(SETTINGS)}")
    if len(set(args.settings)) != len(args.settings):
        p.error(f"--settings: each at most once, got {' '.join(args.settings)}")
    warp = [s for s in args.settings if SETTINGS[s][1] != "off"]
    if warp and args.child is None:
        from envs import impl

        try:  # warp-lang missing or too old: said before any process starts
            impl.check_warp_determinism(SETTINGS[warp[0]][1])
        except ValueError as err:
            p.error(f"--settings {warp[0]}: {err}")
    _common.check_tag(p, args.tag)
    return args


def host_arrays(tree) -> list:
    """The tree's leaves as NumPy arrays, in tree order (typed PRNG keys as their key data)."""
    import jax
    import numpy as np

    def host(x):
        if hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        return np.asarray(jax.device_get(x))

    return [host(x) for x in jax.tree.leaves(tree)]


def digest(arrays) -> str:
    """SHA-256 of the arrays' dtypes, shapes and bytes, in order (the first 16 hex digits)."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def digest_of(digests: dict[str, str]) -> str:
    """One digest of a dict of digests (e.g. an epoch's parts)."""
    return hashlib.sha256(json.dumps(digests, sort_keys=True).encode()).hexdigest()[:16]


def max_abs_diff(a, b) -> float:
    """Largest absolute difference between two lists of arrays of equal shapes: 0.0 where
    every pair of elements is equal (NaN with NaN, inf with the same inf; -0.0 with 0.0, which
    only the digests tell apart), inf where a NaN or an inf meets another value."""
    import numpy as np

    worst = 0.0
    for x, y in zip(a, b, strict=True):
        if x.tobytes() == y.tobytes():
            continue
        x64, y64 = x.astype(np.float64), y.astype(np.float64)
        same = (x64 == y64) | (np.isnan(x64) & np.isnan(y64))
        with np.errstate(invalid="ignore"):  # inf - inf
            d = np.where(same, 0.0, np.abs(x64 - y64))
        worst = max(worst, float(np.max(np.where(np.isnan(d), np.inf, d), initial=0.0)))
    return worst


def _quiet(msg: str) -> None:
    pass


def _env_runs(env, n: int, steps: int, log=_quiet) -> dict:
    """Two runs of one compiled reset + ``steps`` random-action env steps of ``n`` envs;
    ``log`` gets a line after each phase."""
    import jax

    from envs.base import default_batching, over_envs

    batching = default_batching(env)
    reset, step = over_envs(env.reset, batching), over_envs(env.step, batching)

    def rollout(key):
        k_reset, k_act = jax.random.split(key)
        state = reset(jax.random.split(k_reset, n))

        def body(s, k):
            a = jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0)
            return step(s, a), None

        state, _ = jax.lax.scan(body, state, jax.random.split(k_act, steps))
        return state.obs  # Warp's shared contact pool is scratch: not part of the result

    t0 = time.perf_counter()
    fn = jax.jit(rollout).lower(jax.random.key(0)).compile()
    compile_s = time.perf_counter() - t0
    log(f"env rollout compiled in {compile_s:.1f} s")
    warp = getattr(env, "backend", None) == "warp"  # as envs.base and the runner ask
    runs = []
    for i in range(2):
        t0 = time.perf_counter()
        runs.append(host_arrays(fn(jax.random.key(0))))
        first = " (with MuJoCo Warp's kernel builds)" if i == 0 and warp else ""
        log(f"env rollout {i + 1} of 2 in {time.perf_counter() - t0:.1f} s{first}")
    return {
        "n_envs": n,
        "steps": steps,
        "batching": batching,
        "compile_s": compile_s,
        "digests": [digest(r) for r in runs],
        "max_abs_diff": max_abs_diff(*runs),
    }


def _train_runs(cfg, env, seeds: int, epochs: int, log=_quiet) -> dict:
    """Two runs of ``epochs`` epochs of one compiled, seed-vmapped epoch program; ``log``
    gets a line after the compile and each epoch."""
    import jax

    from jaxher.train import make_train

    trainer = make_train(cfg, env)
    keys = jax.random.split(jax.random.key(0), seeds)
    init = jax.jit(jax.vmap(trainer.init))
    t0 = time.perf_counter()
    epoch = jax.jit(jax.vmap(trainer.run_epoch)).lower(init(keys), keys).compile()
    compile_s = time.perf_counter() - t0
    log(f"train epoch compiled in {compile_s:.1f} s")
    runs = []
    for run in range(2):
        state, per_epoch = init(keys), []
        for e in range(epochs):
            epoch_keys = jax.vmap(lambda k, e=e: jax.random.fold_in(k, e))(keys)
            t0 = time.perf_counter()
            state, metrics = jax.block_until_ready(epoch(state, epoch_keys))
            epoch_s = time.perf_counter() - t0
            log(f"train run {run + 1} of 2, epoch {e + 1} of {epochs} in {epoch_s:.1f} s")
            parts = (state.learner, state.stats, state.buffer, state.sampler, metrics)
            arrays = {k: host_arrays(v) for k, v in zip(PARTS, parts, strict=True)}
            success = metrics.get("test_success_rate")
            per_epoch.append(
                {
                    "arrays": arrays if e == epochs - 1 else None,  # the last one is compared
                    "epoch_s": epoch_s,
                    "digests": {k: digest(v) for k, v in arrays.items()},
                    "test_success_per_seed": None
                    if success is None
                    else [float(x) for x in jax.device_get(success)],
                }
            )
        runs.append(per_epoch)
    a, b = runs
    differ = [e + 1 for e in range(epochs) if a[e]["digests"] != b[e]["digests"]]
    return {
        "seeds": seeds,
        "epochs": epochs,
        "compile_s": compile_s,
        "first_differing_epoch": differ[0] if differ else None,
        "digest": digest_of(a[-1]["digests"]),  # run 1's last epoch, all parts
        # per run, per epoch: the parts' digests and the test success of each seed
        "runs": [
            [{k: p[k] for k in ("digests", "test_success_per_seed", "epoch_s")} for p in run]
            for run in runs
        ],
        "max_abs_diff_last_epoch": {
            k: max_abs_diff(a[-1]["arrays"][k], b[-1]["arrays"][k]) for k in PARTS
        },
    }


def child(args) -> dict:
    """One process: the env and train runs under its setting (``XLA_FLAGS``, set by the
    parent, and MuJoCo Warp's determinism, set here)."""
    import jax

    import envs
    from envs import impl

    jax.config.update("jax_enable_compilation_cache", False)  # a fresh compile per process
    impl.set_warp_determinism(SETTINGS[args.child][1])  # before any Warp kernel is built
    plan = _common.run_plan(args)
    cfg, env_options = plan.config, dict(plan.env_options)
    env = envs.make(args.env, **env_options)
    t = cfg.train
    n_envs = args.seeds * t.num_envs  # the env rollout steps every seed's envs at once
    start = time.perf_counter()

    def log(msg: str) -> None:  # stderr: the parent shows it as it comes
        print(
            f"determinism [{args.child}, pid {os.getpid()}, {time.perf_counter() - start:.0f} s]: "
            f"{msg}",
            file=sys.stderr,
            flush=True,
        )

    return {
        "setting": args.child,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "warp_determinism": impl.warp_determinism(),
        "pid": os.getpid(),
        "device": _common.device_info(),
        "env_options": env_options,
        "sizes": {
            "n_envs": n_envs,
            "steps": args.steps,
            **{
                k: getattr(t, k)
                for k in ("num_envs", "cycles_per_epoch", "grad_steps_per_cycle", "batch_size")
            },
        },
        "env": _env_runs(env, n_envs, args.steps, log),
        "train": _train_runs(cfg, env, args.seeds, args.epochs, log),
    }


def _xla_flags(setting: str) -> str:
    return " ".join(f for f in (os.environ.get("XLA_FLAGS", ""), SETTINGS[setting][0]) if f)


def _run_child(argv: list[str], setting: str) -> dict:
    """Runs one process of ``setting``; its stderr (the phase lines of :func:`child`, or a
    traceback) is passed through as it comes, so that a run cut short shows where it was."""
    env = {**os.environ, "XLA_FLAGS": _xla_flags(setting)}
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), *argv, "--child", setting],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stdout: list[str] = []  # read beside stderr: a full pipe would stall the process
    reader = threading.Thread(target=lambda: stdout.extend(proc.stdout), daemon=True)
    reader.start()
    err_tail: collections.deque[str] = collections.deque(maxlen=8)
    for line in proc.stderr:
        sys.stderr.write(line)
        sys.stderr.flush()
        err_tail.append(line.rstrip("\n"))
    proc.wait()
    reader.join()
    seconds = time.perf_counter() - t0
    for line in stdout:
        if line.startswith(_RESULT):
            return {**json.loads(line[len(_RESULT) :]), "seconds": seconds, "ok": True}
    tail = list(err_tail) or "".join(stdout).strip().splitlines()[-8:]
    return {
        "setting": setting,
        "ok": False,
        "returncode": proc.returncode,
        "error": "\n".join(tail),
        "seconds": seconds,
    }


def summarise(processes: list[dict]) -> dict:
    """Per setting: whether every process's two runs agreed (in a process), and whether the
    processes' first runs did (across processes); None where too few processes finished."""
    out = {}
    for name in dict.fromkeys(p["setting"] for p in processes):
        mine = [p for p in processes if p["setting"] == name]
        ok = [p for p in mine if p["ok"]]
        env_first = {p["env"]["digests"][0] for p in ok}
        train_first = {tuple(digest_of(e["digests"]) for e in p["train"]["runs"][0]) for p in ok}
        out[name] = {
            "processes": len(mine),
            "failed": len(mine) - len(ok),
            "env_in_process": all(p["env"]["digests"][0] == p["env"]["digests"][1] for p in ok)
            if ok
            else None,
            "env_across_processes": len(env_first) == 1 if len(ok) > 1 else None,
            "train_in_process": all(p["train"]["first_differing_epoch"] is None for p in ok)
            if ok
            else None,
            "train_across_processes": len(train_first) == 1 if len(ok) > 1 else None,
        }
    return out


def _yes(value) -> str:
    return "-" if value is None else ("yes" if value else "**no**")


def _median_epoch(runs) -> str:
    times = [x["epoch_s"] for run in runs for x in run if "epoch_s" in x]
    return f"{statistics.median(times):.2f} s" if times else "-"  # files before epochs were timed


def _markdown(payload) -> str:
    rows = []
    for p in payload["processes"]:
        if not p["ok"]:
            rows.append([p["setting"], "failed", *"-------", f"{p['seconds']:.0f} s"])
            continue
        e, t = p["env"], p["train"]
        worst = max(t["max_abs_diff_last_epoch"].values())
        last = [run[-1]["digests"] for run in t["runs"]]
        differing = [k for k in last[0] if last[0][k] != last[1][k]]
        rows.append(
            [
                p["setting"],
                p["pid"],
                f"{e['digests'][0]} / {e['digests'][1]}",
                f"{e['max_abs_diff']:.3g}",
                t["digest"],
                "-" if t["first_differing_epoch"] is None else t["first_differing_epoch"],
                f"{worst:.3g}" + (f" ({', '.join(differing)})" if differing else ""),
                f"{t['compile_s']:.1f} s",
                _median_epoch(t["runs"]),
                f"{p['seconds']:.0f} s",
            ]
        )
    summary = [
        [
            name,
            _yes(s["env_in_process"]),
            _yes(s["env_across_processes"]),
            _yes(s["train_in_process"]),
            _yes(s["train_across_processes"]),
            f"{s['failed']} of {s['processes']}",
        ]
        for name, s in payload["summary"].items()
    ]
    successes = []
    for p in payload["processes"]:
        if p["ok"]:
            last = [run[-1]["test_success_per_seed"] for run in p["train"]["runs"]]
            successes.append(f"{p['setting']} (process {p['pid']}): {last[0]} / {last[1]}")
    c = payload["sizes"]
    unfinished = []
    if not payload.get("complete", True) and "planned" in payload:
        done = [p["setting"] for p in payload["processes"]]
        left = collections.Counter(payload["planned"]) - collections.Counter(done)
        missing = [f"{name} ({n} process{'es' if n > 1 else ''})" for name, n in left.items()]
        unfinished = [
            f"**Incomplete**: {len(done)} of {len(payload['planned'])} processes finished "
            f"before the run stopped; not run: {', '.join(missing)}.",
            "",
        ]
    return "\n".join(
        [
            f"# Determinism: {payload['env_name']} on {payload['device']['device_kind']}",
            "",
            *unfinished,
            f"Command: `{payload['command']}`  ",
            f"Versions: {payload['versions']}  ",
            f"Date: {payload['date']}  ",
            f"Env options: {payload['env_options']}",
            "",
            f"Env: {c['n_envs']} envs, reset + {c['steps']} random-action steps. Train: "
            f"{payload['seeds']} seed(s) vmapped, {payload['epochs']} epoch(s) of {c['num_envs']} "
            f"envs a seed, {c['cycles_per_epoch']} cycles of {c['grad_steps_per_cycle']} gradient "
            f"steps (batch {c['batch_size']}). Each process compiles afresh (no persistent cache) "
            "and runs each twice from the same keys.",
            "",
            "Settings: "
            + "; ".join(f"{name}: {_setting_words(name)}" for name in payload["summary"])
            + ".",
            "",
            _common.markdown_table(
                [
                    "setting",
                    "env: same in a process",
                    "env: same across processes",
                    "train: same in a process",
                    "train: same across processes",
                    "failed",
                ],
                summary,
            ),
            "",
            _common.markdown_table(
                [
                    "setting",
                    "process",
                    "env digests (run 1 / 2)",
                    "env max abs diff",
                    "train digest (run 1, last epoch)",
                    "train: first differing epoch",
                    "train: max abs diff, last epoch (parts)",
                    "train: compile",
                    "train: epoch (median)",
                    "seconds",
                ],
                rows,
            ),
            "",
            "Last epoch's test success per seed (run 1 / run 2): " + "; ".join(successes),
            *(
                f"\n{p['setting']} failed (rc {p['returncode']}): `{p['error']}`"
                for p in payload["processes"]
                if not p["ok"]
            ),
        ]
    )


def _setting_words(name: str) -> str:
    """A setting in words: its XLA flags and MuJoCo Warp's determinism."""
    flags, warp = SETTINGS[name]
    xla = f"XLA_FLAGS {flags}" if flags else "XLA's defaults"
    return xla + ("" if warp == "off" else f", Warp's deterministic atomics ({warp})")


def _check(args) -> None:
    """The env, preset, options and overrides, validated without touching a device (the
    parent leaves the accelerator's memory to its processes, which resolve the run for it)."""
    _common.run_plan(args, backend="cpu")


def main(argv=None) -> int:
    args = _args(argv)
    if args.child is not None:
        print(_RESULT + json.dumps(child(args)), flush=True)
        return 0
    if args.markdown_only is not None:
        path = Path(args.markdown_only)
        path.with_suffix(".md").write_text(_markdown(json.loads(path.read_text())) + "\n")
        print(f"wrote {path.with_suffix('.md')}")
        return 0
    try:
        _check(args)
    except ValueError as err:  # an unknown env, option or override, named by envs / config
        raise SystemExit(f"determinism.py: {err}") from None
    forwarded = list(sys.argv[1:] if argv is None else argv)
    processes, path = [], None
    runs = [(s, i) for s in args.settings for i in range(args.processes)]
    for setting, i in runs:
        p = _run_child(forwarded, setting)
        processes.append(p)
        said = (
            f"env {p['env']['digests']}, train first differing epoch "
            f"{p['train']['first_differing_epoch']}"
            if p["ok"]
            else f"failed (rc {p['returncode']}): {p['error']}"
        )
        print(f"{setting} process {i + 1}: {said} ({p['seconds']:.0f} s)", flush=True)
        first = next((q for q in processes if q["ok"]), None)
        if first is None:  # the device, sizes and file name come from a finished process
            continue
        options = first["env_options"]
        physics, impl = options.get("physics"), options.get("impl")
        name = _common.run_name("determinism", args.env, physics, impl, tag=args.tag)
        payload = _common.metadata(
            device=first["device"],  # the parent leaves the accelerator to its processes
            benchmark="determinism",
            env_name=args.env,
            env_options=first["env_options"],
            seeds=args.seeds,
            epochs=args.epochs,
            sizes=first["sizes"],
            processes=processes,
            summary=summarise(processes),
            complete=len(processes) == len(runs),
            planned=[setting for setting, _ in runs],
        )
        payload["versions"].update(_common.versions(("mujoco-mjx", "warp-lang")))
        md = _markdown(payload)
        path, _ = _common.write_results(args.out, name, payload, md)
    if path is None:
        print("determinism: no process finished; nothing written", file=sys.stderr)
        return 1
    print(md)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
