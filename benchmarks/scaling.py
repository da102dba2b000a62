"""Data-parallel scaling: throughput and time to success against the number of devices.

    PYTHONPATH=. python benchmarks/scaling.py                      # FetchPush, all GPUs
    PYTHONPATH=. python benchmarks/scaling.py --devices 1,2,4,8 --mode strong
    python benchmarks/scaling.py --fake-cpu-devices 4 --env PointReach --epochs 2   # smoke

For each device count ``D`` (default 1, 2, 4, ... up to every local device) one run with
``train.shards = D`` on ``D`` devices (:mod:`jaxher.train`), resolved as ``jaxher train``
resolves it (:func:`jaxher.presets.resolve`: ``--preset``, then ``--set`` and
``--env-option``; MJX's JAX code where the preset would pick MuJoCo Warp, which runs on one
device) and trained by :mod:`jaxher.runner` in ``<runs>/<env>-<sampler>-d<D>``:

- ``--mode weak`` (default): the base config is *per device*: ``num_envs``, ``batch_size``,
  ``n_test_episodes`` and ``replay.capacity`` are multiplied by ``D`` (the reference's way of
  adding MPI workers: the replay ratio stays the same);
- ``--mode strong``: the base config is global and split over the ``D`` devices.

Each run compiles one epoch ahead of time (compile time reported apart), then trains until
the median test success reaches ``--target`` or ``--epochs`` / ``--time-budget`` run out
(the budget in training seconds),
and reports env steps/s and gradient steps/s (global: each step is one of the global batch)
from the median epoch time, and the wall-clock and env steps to the target. Writes
``benchmarks/results/scaling-<device>.json`` / ``.md`` (env and mode inside; ``--out``
elsewhere to keep several).

``--fake-cpu-devices N`` splits the host CPU into ``N`` XLA devices (set before JAX starts):
a smoke test of the multi-device program, not a measurement (the devices share the cores).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SIZES = ("train.num_envs", "train.batch_size", "train.n_test_episodes", "replay.capacity")


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default=None, help="default FetchPush (PointReach on a CPU)")
    p.add_argument("--sampler", default="her")
    p.add_argument(
        "--devices",
        default=None,
        help="comma-separated device counts (default 1, 2, 4, ... and all local devices)",
    )
    p.add_argument("--mode", choices=("weak", "strong"), default="weak")
    p.add_argument("--epochs", type=int, default=None, help="most epochs per device count")
    p.add_argument("--target", type=float, default=0.95, help="test success to time")
    p.add_argument(
        "--time-budget", type=float, default=None, help="most training seconds per device count"
    )
    p.add_argument("--seed", type=int, default=0)
    from benchmarks import _common  # imports no JAX: safe before --fake-cpu-devices acts

    _common.add_preset_argument(p)
    _common.add_override_arguments(p)
    p.add_argument(
        "--fake-cpu-devices",
        type=int,
        default=None,
        metavar="N",
        help="run on N fake CPU devices (a smoke test)",
    )
    p.add_argument("--out", default=None, help="default benchmarks/results")
    p.add_argument(
        "--runs",
        default=None,
        metavar="DIR",
        help="where the run directories go (default: a temporary directory, removed after)",
    )
    return p.parse_args(argv)


def _device_counts(text, available):
    if text is None:
        counts, d = [], 1
        while d < available:
            counts.append(d)
            d *= 2
        return [*counts, available]
    counts = [int(c) for c in text.split(",") if c.strip()]
    bad = [c for c in counts if not 1 <= c <= available]
    if not counts or bad:
        raise SystemExit(f"--devices {text!r}: need counts in [1, {available}] (local devices)")
    return counts


def _plan(args, env_name, devices):
    """The run's plan for ``devices`` devices (one shard each), scaled per ``--mode``."""
    from jaxher import presets
    from jaxher.cli import parse_pairs

    fixed = {} if args.epochs is None else {"train.epochs": args.epochs}
    overrides = {**fixed, **parse_pairs(args.overrides, "--set")}
    env_options = parse_pairs(args.env_option, "--env-option")
    kw = dict(preset=args.preset, sampler=args.sampler, seed=args.seed, env_options=env_options)
    base = presets.resolve(env_name, overrides=overrides, **kw)
    if base.env_options.get("impl") == "warp" and "impl" not in env_options:
        env_options["impl"] = "jax"  # MuJoCo Warp runs on one device: every count on MJX's JAX
        base = presets.resolve(env_name, overrides=overrides, **kw)
    scaled = {**overrides, "train.shards": devices}
    if args.mode == "weak":  # the base sizes are one device's
        for key in SIZES:
            section, name = key.split(".")
            scaled[key] = getattr(getattr(base.config, section), name) * devices
    return presets.resolve(env_name, overrides=scaled, devices=devices, **kw)


def _run(args, env_name, devices, runs):
    """One device count's run through ``jaxher.runner``, and its throughput."""
    import numpy as np

    from benchmarks import _common
    from jaxher import runner

    plan = _plan(args, env_name, devices)
    t = plan.config.train
    run_dir = Path(runs) / f"{env_name}-{args.sampler}-d{devices}"
    print(f"{env_name} on {devices} device(s): {t.num_envs} envs, batch {t.batch_size}", flush=True)
    result = runner.start(
        plan, run_dir, target=args.target, time_budget=args.time_budget, devices=devices
    )
    record = _common.run_record(plan, run_dir, args.target, result.summary)
    curve = record["curve"]
    # the first epoch may include one-off work (transfers, allocation): median of the rest
    times = [r["epoch_s"] for r in curve[1:]] or [curve[0]["epoch_s"]]
    epoch_s = float(np.median(times))
    grad_steps = t.cycles_per_epoch * t.grad_steps_per_cycle
    return {
        "devices": devices,
        "run_dir": str(run_dir),
        "config": record["config"],
        "env_options": record["env_options"],
        "episode_length": record["episode_length"],
        "compile_s": record["compile_s"],
        "epoch_s_median": epoch_s,
        "env_steps_per_s": t.cycles_per_epoch * t.num_envs * record["episode_length"] / epoch_s,
        "grad_steps_per_s": grad_steps / epoch_s,
        "transitions_sampled_per_s": grad_steps * t.batch_size / epoch_s,
        "reached_target": record["reached_target"],
        "curve": curve,
    }


def _markdown(args, payload, runs):
    from benchmarks import _common

    base = runs[0]
    rows = []
    for r in runs:
        t, hit, last = r["config"]["train"], r["reached_target"], r["curve"][-1]
        rows.append(
            [
                r["devices"],
                t["num_envs"],
                t["batch_size"],
                f"{r['compile_s']:.1f} s",
                _common.fmt_time(r["epoch_s_median"]),
                f"{r['env_steps_per_s']:,.0f}",
                f"{r['grad_steps_per_s']:,.1f}",
                f"{r['env_steps_per_s'] / base['env_steps_per_s']:.2f}x",
                f"{hit['wall_s']:.1f} s / epoch {hit['epoch']} / {hit['env_steps_per_seed']:,.0f}"
                if hit
                else "not reached",
                f"{last['test_success_median']:.3f} (epoch {last['epoch']})",
            ]
        )
    t = base["config"]["train"]
    fake = (
        f" on {args.fake_cpu_devices} fake CPU devices sharing the host's cores: a smoke run, "
        "not a scaling measurement"
        if args.fake_cpu_devices
        else ""
    )
    return "\n".join(
        [
            f"# Data-parallel scaling: {payload['env']} on {payload['device']['device_kind']}",
            "",
            f"Command: `{payload['command']}`  ",
            f"Versions: {payload['versions']}  ",
            f"Date: {payload['date']}",
            "",
            f"{args.mode} scaling{fake}. One shard per device; per epoch "
            f"{t['cycles_per_epoch']} cycles x ({base['episode_length']}-step episodes, "
            f"{t['grad_steps_per_cycle']} gradient steps); sizes below are global"
            + (" (weak: the 1-device sizes times the devices)." if args.mode == "weak" else "."),
            "",
            _common.markdown_table(
                [
                    "devices",
                    "envs",
                    "batch",
                    "compile",
                    "epoch (median)",
                    "env steps/s",
                    "grad steps/s",
                    "env steps/s vs 1st",
                    f"to test success >= {args.target} (wall / epoch / env steps)",
                    "last test success",
                ],
                rows,
            ),
            "",
            "Gradient steps are global (one step of the global batch, every device taking its "
            "share). Epoch times exclude compilation; the median skips the first epoch.",
        ]
    )


def main(argv=None) -> int:
    args = _args(argv)
    if args.fake_cpu_devices is not None:
        if args.fake_cpu_devices < 1:
            raise SystemExit(f"--fake-cpu-devices must be >= 1, got {args.fake_cpu_devices}")
        if "jax" in sys.modules:
            raise SystemExit("--fake-cpu-devices must be set before JAX is imported")
        os.environ["JAX_PLATFORMS"] = "cpu"
        os.environ["XLA_FLAGS"] = (
            os.environ.get("XLA_FLAGS", "")
            + f" --xla_force_host_platform_device_count={args.fake_cpu_devices}"
        )
    import jax

    from benchmarks import _common

    backend = jax.default_backend()
    env_name = args.env or ("PointReach" if backend == "cpu" else "FetchPush")
    counts = _device_counts(args.devices, jax.local_device_count())
    try:
        with tempfile.TemporaryDirectory(prefix="scaling-") as tmp:
            runs = [_run(args, env_name, d, args.runs or tmp) for d in counts]
    except ValueError as err:  # a config the device counts do not divide, a run dir in use
        raise SystemExit(f"scaling: {err}") from None
    payload = _common.metadata(
        benchmark="scaling",
        env=env_name,
        mode=args.mode,
        target=args.target,
        fake_cpu_devices=args.fake_cpu_devices,
        local_device_count=jax.local_device_count(),
        runs=runs,
    )
    payload["versions"].update(_common.versions(("mujoco-mjx", "brax")))
    md = _markdown(args, payload, runs)
    out = args.out or _common.REPO_ROOT / "benchmarks" / "results"
    json_path, md_path = _common.write_results(out, "scaling", payload, md)
    print(md)
    print(f"wrote {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
