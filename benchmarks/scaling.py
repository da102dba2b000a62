"""Data-parallel scaling: throughput and time to success against the number of devices.

    PYTHONPATH=. python benchmarks/scaling.py                      # FetchPush, all GPUs
    PYTHONPATH=. python benchmarks/scaling.py --devices 1,2,4,8 --mode strong
    python benchmarks/scaling.py --fake-cpu-devices 4 --env PointReach --epochs 2   # smoke

For each device count ``D`` (default 1, 2, 4, ... up to every local device) one run with
``train.shards = D`` on ``D`` devices (:mod:`jaxher.train`), built as ``jaxher train``
would (the backend's defaults, then ``--set`` overrides):

- ``--mode weak`` (default): the base config is *per device*: ``num_envs``, ``batch_size``,
  ``n_test_episodes`` and ``replay.capacity`` are multiplied by ``D`` (the reference's way of
  adding MPI workers: the replay ratio stays the same);
- ``--mode strong``: the base config is global and split over the ``D`` devices.

Each run compiles one epoch ahead of time (compile time reported apart), then trains until
the median test success reaches ``--target`` or ``--epochs`` / ``--time-budget`` run out,
and reports env steps/s and gradient steps/s (global: each step is one of the global batch)
from the median epoch time, and the wall-clock and env steps to the target. Writes
``benchmarks/results/scaling-<device>.json`` / ``.md`` (env and mode inside; ``--out``
elsewhere to keep several).

``--fake-cpu-devices N`` splits the host CPU into ``N`` XLA devices (set before JAX starts):
a smoke test of the multi-device program, not a measurement (the devices share the cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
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

    _common.add_override_arguments(p)
    p.add_argument(
        "--fake-cpu-devices",
        type=int,
        default=None,
        metavar="N",
        help="run on N fake CPU devices (a smoke test)",
    )
    p.add_argument("--out", default=None, help="default benchmarks/results")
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


def _config(args, backend, env_name, devices):
    """The run's config for ``devices`` devices (one shard each), scaled per ``--mode``."""
    from jaxher.cli import backend_defaults, parse_pairs
    from jaxher.config import Config, with_overrides

    overrides = {"train.env": env_name, "train.sampler": args.sampler}
    overrides.update(backend_defaults(backend, env_name))
    if args.epochs is not None:
        overrides["train.epochs"] = args.epochs
    overrides.update(parse_pairs(args.overrides, "--set"))
    base = with_overrides(Config(), overrides)
    scaled = {"train.shards": devices}
    if args.mode == "weak":  # the base sizes are one device's
        for key in SIZES:
            section, name = key.split(".")
            scaled[key] = getattr(getattr(base, section), name) * devices
    return with_overrides(base, scaled)


def _run(args, backend, env_name, devices):
    import jax
    import numpy as np

    import envs
    from jaxher.cli import parse_pairs
    from jaxher.train import make_train

    cfg = _config(args, backend, env_name, devices)
    env = envs.make(env_name, **parse_pairs(args.env_option, "--env-option"))
    trainer = make_train(cfg, env, devices=devices)
    t, d = cfg.train, trainer.derived
    k_init, k_run = jax.random.split(jax.random.key(args.seed))
    state = jax.jit(trainer.init)(k_init)
    t0 = time.perf_counter()
    run_epoch = (
        jax.jit(trainer.run_epoch, donate_argnums=0)
        .lower(state, jax.random.fold_in(k_run, 0))
        .compile()
    )
    compile_s = time.perf_counter() - t0
    print(
        f"{env_name} on {devices} device(s): {t.num_envs} envs, batch {t.batch_size}, "
        f"compile {compile_s:.1f} s",
        flush=True,
    )
    curve, wall, reached = [], 0.0, None
    for e in range(t.epochs):
        t0 = time.perf_counter()
        state, m = run_epoch(state, jax.random.fold_in(k_run, e))
        m = jax.device_get(m)
        dt = time.perf_counter() - t0
        wall += dt
        row = {
            "epoch": e + 1,
            "epoch_s": dt,
            "wall_s": wall,
            "env_steps": float(m["env_steps"]),
            "test_success_rate": float(m["test_success_rate"]),
            "critic_loss": float(m["critic_loss"]),
        }
        curve.append(row)
        print(
            f"  epoch {e + 1:3d}  test success {row['test_success_rate']:.3f}  {dt:.2f} s",
            flush=True,
        )
        if reached is None and row["test_success_rate"] >= args.target:
            reached = {"epoch": e + 1, "wall_s": wall, "env_steps": row["env_steps"]}
            break
        if args.time_budget is not None and wall > args.time_budget:
            break
    # the first epoch may include one-off work (transfers, allocation): median of the rest
    times = [r["epoch_s"] for r in curve[1:]] or [curve[0]["epoch_s"]]
    epoch_s = float(np.median(times))
    grad_steps = t.cycles_per_epoch * t.grad_steps_per_cycle
    return {
        "devices": devices,
        "config": dataclasses.asdict(cfg),
        "episode_length": d.episode_length,
        "compile_s": compile_s,
        "epoch_s_median": epoch_s,
        "env_steps_per_s": t.cycles_per_epoch * t.num_envs * d.episode_length / epoch_s,
        "grad_steps_per_s": grad_steps / epoch_s,
        "transitions_sampled_per_s": grad_steps * t.batch_size / epoch_s,
        "reached_target": reached,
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
                f"{hit['wall_s']:.1f} s / epoch {hit['epoch']} / {hit['env_steps']:,.0f}"
                if hit
                else "not reached",
                f"{last['test_success_rate']:.3f} (epoch {last['epoch']})",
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
        runs = [_run(args, backend, env_name, d) for d in counts]
    except ValueError as err:  # a config the device counts do not divide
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
