"""``jaxher`` command line: train, eval, reproduce, plot, list.

    jaxher train                                     # CPU: the quick PointReach demo
    jaxher train --env FetchPush --seeds 3 --target 0.95        # GPU: the fast preset
    jaxher train --env FetchPush --preset reference --epochs 50  # the published setup
    jaxher train --resume runs/FetchPush-her-s0-2 --epochs 80    # continue or extend
    jaxher eval runs/FetchPush-her-s0-2 --gymnasium              # in gymnasium-robotics
    jaxher reproduce dtgsh-table1                                # the paper's table
    jaxher plot runs/FetchPush-her-s0-2 runs/FetchPush-dtgsh-s0-2 --out push.png
    jaxher list

Arguments are parsed here; everything else is library code: :func:`jaxher.presets.resolve`
resolves the run once, :mod:`jaxher.runner` trains it, :mod:`jaxher.reproduce` runs the
experiments. Every option is validated before anything is compiled; errors are one line
naming the bad value and the allowed ones. See ``docs/cli.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from typing import Any

__all__ = ["main", "parse_pairs"]

EXIT_NONFINITE = 3
EXIT_INTERRUPTED = 130  # SIGINT's conventional code
EXIT_TERMINATED = 143  # SIGTERM's
EXIT_CELLS_SKIPPED = 4  # jaxher reproduce left a cell alone
_EXIT = {
    "nonfinite": EXIT_NONFINITE,
    "interrupted": EXIT_INTERRUPTED,
    "terminated": EXIT_TERMINATED,
}


def _parse_value(text: str) -> Any:
    """JSON if it parses (numbers, booleans, lists, objects), else the raw string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_pairs(pairs: Sequence[str], flag: str) -> dict[str, Any]:
    """``["k=v", ...]`` of a repeatable ``flag`` as a dict; values parsed as JSON if they are.

    Raises:
      SystemExit: naming ``flag`` and the pair without ``=`` or key.
    """
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"jaxher: {flag} expects KEY=VALUE, got {pair!r}")
        out[key.strip()] = _parse_value(value)
    return out


def _seed(text: str) -> int:
    """``--seed``: an int that ``jax.random.key`` takes (64 bits)."""
    try:
        seed = int(text)
    except ValueError:
        seed = None
    if seed is None or not -(2**63) <= seed < 2**63:
        raise argparse.ArgumentTypeError(f"must be an int in [-2**63, 2**63), got {text!r}")
    return seed


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be a positive int, got {text!r}")
    return n


def _seconds(text: str) -> float:
    try:
        s = float(text)
    except ValueError:
        s = -1.0
    if not s >= 0 or s == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, got {text!r}")
    return s


def _success(text: str) -> float:
    try:
        s = float(text)
    except ValueError:
        s = -1.0
    if not 0 <= s <= 1:
        raise argparse.ArgumentTypeError(f"must be a success rate in [0, 1], got {text!r}")
    return s


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--compile-cache",
        default=None,
        metavar="DIR|none",
        help="persistent XLA compilation cache (default $JAXHER_COMPILE_CACHE or "
        "~/.cache/jaxher/xla; 'none': off)",
    )


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--time-budget",
        type=_seconds,
        default=None,
        metavar="SECONDS",
        help="stop (and save) once this call has trained so many seconds (compile excluded)",
    )
    p.add_argument(
        "--gymnasium-eval",
        type=int,
        default=0,
        metavar="EPISODES",
        help="after training, score each seed's policy over EPISODES episodes in "
        "gymnasium-robotics' own env, under its physics and the run's preset (0: off)",
    )
    p.add_argument(
        "--checkpoint-every", type=_positive_int, default=5, metavar="EPOCHS",
        help="epochs between checkpoints (the last epoch is always saved)",
    )  # fmt: skip


def _parser() -> argparse.ArgumentParser:
    from jaxher import experiments, presets

    p = argparse.ArgumentParser(prog="jaxher", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train (or resume) a run: all its seeds in one program")
    t.add_argument("--env", default=None, help="registered env name (default PointReach)")
    t.add_argument(
        "--preset",
        default="auto",
        help=f"sizes and physics: {'; '.join(f'{k}: {v}' for k, v in presets.PRESETS.items())}",
    )
    t.add_argument("--sampler", default=None, help="replay sampler (default her)")
    t.add_argument("--seed", type=_seed, default=None, help="first PRNG seed (default 0)")
    t.add_argument(
        "--seeds", type=_positive_int, default=None, help="seeds trained together (default 1)"
    )
    t.add_argument("--epochs", type=_positive_int, default=None)
    t.add_argument("--num-envs", type=_positive_int, default=None, help="envs a seed")
    t.add_argument("--batch-size", type=_positive_int, default=None)
    t.add_argument("--grad-steps", type=_positive_int, default=None, help="gradient steps a cycle")
    t.add_argument("--cycles", type=_positive_int, default=None, help="cycles an epoch")
    t.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="config override with a dotted key, e.g. ddpg.lr_actor=3e-4 (repeatable)",
    )
    t.add_argument(
        "--env-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="env option, e.g. dense=true, physics=reference, impl=jax (repeatable)",
    )
    t.add_argument(
        "--target", type=_success, default=None, metavar="SUCCESS",
        help="stop once the median test success of the seeds reaches SUCCESS",
    )  # fmt: skip
    _add_run_options(t)
    t.add_argument("--run-dir", default=None, help="default runs/<env>-<sampler>-s<seeds>")
    t.add_argument(
        "--resume",
        default=None,
        metavar="RUN_DIR",
        help="continue the run in RUN_DIR (--epochs may extend it, --devices change)",
    )
    t.add_argument(
        "--devices",
        default=None,
        metavar="all|N",
        help="local devices to train on, data-parallel (default 1); train.shards defaults "
        "to their number",
    )
    t.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="several processes (hosts): the coordinator's address (jax.distributed); "
        "'auto' lets jax find the cluster (SLURM, Open MPI, ...)",
    )
    t.add_argument("--num-processes", type=_positive_int, default=None)
    t.add_argument("--process-id", type=int, default=None)
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_common(t)

    e = sub.add_parser("eval", help="success rate of a run's newest checkpoint, every seed")
    e.add_argument("run_dir")
    e.add_argument("--episodes", type=_positive_int, default=100)
    e.add_argument("--seed", type=_seed, default=12345)
    e.add_argument(
        "--gymnasium",
        action="store_true",
        help="evaluate in gymnasium-robotics' own env of the task (C MuJoCo on the CPU) "
        "instead of the run's MJX env",
    )
    e.add_argument(
        "--physics",
        default=None,
        metavar="PRESET",
        help="with --gymnasium: a physics preset of the port (e.g. fast) applied to the "
        "reference model (default: its own physics)",
    )
    _add_common(e)

    r = sub.add_parser("reproduce", help="a published experiment: a resumable grid of runs")
    r.add_argument("experiment", help=f"one of {', '.join(experiments.registered())}")
    r.add_argument("--root", default=None, help="default runs/reproduce/<experiment>")
    r.add_argument("--tasks", type=_names, default=None, metavar="T[,T...]")
    r.add_argument("--methods", type=_names, default=None, metavar="M[,M...]")
    r.add_argument("--seeds", type=_positive_int, default=3)
    r.add_argument("--preset", default="auto", help="sizes of the cells (default auto)")
    r.add_argument(
        "--smoke", action="store_true",
        help="every cell for one epoch at toy sizes (e.g. on a CPU): checks the grid runs",
    )  # fmt: skip
    _add_run_options(r)
    r.set_defaults(gymnasium_eval=20)
    _add_common(r)

    pl = sub.add_parser("plot", help="success against env steps and training seconds, one PNG")
    pl.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    pl.add_argument("--out", default="curves.png")
    pl.add_argument("--labels", type=_names, default=None, metavar="L[,L...]")
    pl.add_argument("--title", default=None)

    sub.add_parser("list", help="registered envs, samplers, presets and experiments")
    return p


def _fail(err: Exception) -> SystemExit:
    return SystemExit(f"jaxher: {err}")


def _num_devices(text: str | None, available: int) -> int:
    """``--devices``: ``all`` (every device) or a positive int <= ``available``."""
    if text is None:
        return 1
    if text == "all":
        return available
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise SystemExit(f"jaxher: --devices must be 'all' or a positive int, got {text!r}")
    if n > available:
        raise SystemExit(
            f"jaxher: --devices {n} but jax.local_device_count() = {available}; pass --devices "
            f"all or at most {available}"
        )
    return n


def _distributed(args) -> bool:
    """Starts ``jax.distributed`` for ``--coordinator`` (before any other JAX call)."""
    if args.coordinator is None:
        if args.num_processes is not None or args.process_id is not None:
            raise SystemExit("jaxher: --num-processes / --process-id need --coordinator HOST:PORT")
        return False
    import jax

    if args.coordinator == "auto":
        jax.distributed.initialize()
        return True
    if args.num_processes is None or args.process_id is None:
        raise SystemExit(
            "jaxher: --coordinator HOST:PORT needs --num-processes N and --process-id I"
        )
    if not 0 <= args.process_id < args.num_processes:
        raise SystemExit(
            f"jaxher: --process-id must be in [0, {args.num_processes}), got {args.process_id}"
        )
    if (
        jax.config.jax_platforms in (None, "", "cpu")
        and os.environ.get("JAX_PLATFORMS", "cpu") == "cpu"
    ):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU collectives
    jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    return True


def _cache(flag: str | None) -> str | None:
    from jaxher import xla

    try:
        return xla.enable_compile_cache(flag)
    except ValueError as err:
        raise _fail(err) from None


def _train(args: argparse.Namespace) -> int:
    multi = _distributed(args)
    import jax

    from jaxher import presets, runner

    cache = _cache(args.compile_cache)
    devices: Any = _num_devices(
        args.devices, jax.device_count() if multi else jax.local_device_count()
    )
    if multi:
        devices = jax.devices()[: devices if args.devices else jax.device_count()]
    options = dict(
        time_budget=args.time_budget,
        target=args.target,
        checkpoint_every=args.checkpoint_every,
        gymnasium_eval=args.gymnasium_eval,
        devices=devices,
        progress=not args.no_progress and sys.stderr.isatty(),
    )
    try:
        if args.resume:
            runner.read_plan(args.resume)  # a damaged or missing run: one line, before building
            fixed = {
                "--env": args.env, "--sampler": args.sampler, "--seed": args.seed,
                "--seeds": args.seeds, "--num-envs": args.num_envs,
                "--batch-size": args.batch_size, "--grad-steps": args.grad_steps,
                "--cycles": args.cycles, "--run-dir": args.run_dir,
            }  # fmt: skip
            given = [k for k, v in fixed.items() if v is not None]
            given += ["--set"] * bool(args.overrides) + ["--env-option"] * bool(args.env_option)
            given += ["--preset"] * (args.preset != "auto")
            if given:
                raise SystemExit(
                    f"jaxher: --resume continues {args.resume} with its own config; only "
                    f"--epochs, --devices and the run options may change, got {', '.join(given)}"
                )
            result = runner.resume(args.resume, epochs=args.epochs, **options)
        else:
            flags = {
                "train.epochs": args.epochs,
                "train.num_envs": args.num_envs,
                "train.batch_size": args.batch_size,
                "train.grad_steps_per_cycle": args.grad_steps,
                "train.cycles_per_epoch": args.cycles,
            }
            overrides = {k: v for k, v in flags.items() if v is not None}
            overrides.update(parse_pairs(args.overrides, "--set"))
            n_dev = len(devices) if isinstance(devices, list) else devices
            plan = presets.resolve(
                args.env or "PointReach",
                preset=args.preset,
                sampler=args.sampler,
                seeds=args.seeds or 1,
                seed=0 if args.seed is None else args.seed,
                overrides=overrides,
                env_options=parse_pairs(args.env_option, "--env-option"),
                devices=n_dev,
            )
            run_dir = args.run_dir or _default_run_dir(plan)
            if cache:
                print(f"jaxher: compile cache {cache}", flush=True)
            result = runner.start(plan, run_dir, **options)
    except (ValueError, FileNotFoundError) as err:
        raise _fail(err) from None
    return _EXIT.get(result.status, 0)


def _default_run_dir(plan) -> str:
    t, s = plan.config.train, plan.seeds
    seeds = f"s{s[0]}" if len(s) == 1 else f"s{s[0]}-{s[-1]}"
    return os.path.join("runs", f"{t.env}-{t.sampler}-{seeds}")


def _eval(args: argparse.Namespace) -> int:
    import jax
    import numpy as np

    from jaxher import runner, xla
    from jaxher.config import with_overrides
    from jaxher.rundir import RunDir
    from jaxher.train import make_train

    if args.physics is not None and not args.gymnasium:
        raise SystemExit("jaxher: --physics applies to --gymnasium evaluations only")
    _cache(args.compile_cache)
    try:
        plan = runner.read_plan(args.run_dir)
        if args.gymnasium:
            from envs import reference

            physics = args.physics or "reference"
            reference.check(plan.config.train.env, physics)  # before anything is restored
            try:
                reference.require()
            except ImportError as err:
                raise ValueError(f"--gymnasium needs gymnasium-robotics' envs ({err})") from None
        plan, trainer, state = runner.load(args.run_dir)
    except (ValueError, FileNotFoundError) as err:
        raise _fail(err) from None
    run = RunDir(args.run_dir)
    epoch = int(np.asarray(state.epoch).reshape(-1)[0])
    if args.gymnasium:
        scored = runner.score_gymnasium(
            trainer, state, plan, args.episodes, seed=args.seed, physics=(physics,)
        )
        rates = scored["physics"][physics]["success_per_seed"]
        result = {
            "epoch": epoch,
            "episodes": args.episodes,
            "seed": args.seed,
            "reference": scored["reference_id"],
            "physics": physics,
            "run_env_options": dict(plan.env_options),
            "success_per_seed": rates,
            "success_rate": float(np.median(rates)),
        }
        name = f"eval-gymnasium-{physics}.json"
        where = f"{scored['reference_id']} (gymnasium-robotics, {physics} physics)"
    else:
        # evaluation reads only the policy and statistics: unsharded, so that any --episodes
        # fits; alone, a shared rollout would step only num_envs envs for --episodes of them
        one = with_overrides(
            plan.config,
            {
                "train.n_test_episodes": args.episodes,
                "train.shards": 1,
                "train.test_rollout": "separate",
            },
        )
        evaluator = make_train(one, trainer.env)
        n = len(plan.seeds)
        fn = runner.over_seeds(evaluator.evaluate, n, evaluator.derived.batching)
        evaluate = jax.jit(fn, compiler_options=xla.compiler_options(jax.default_backend()))
        keys = jax.random.split(jax.random.key(args.seed), n)
        metrics = jax.device_get(evaluate(state, keys))
        rates = [float(x) for x in np.asarray(metrics["test_success_rate"])]
        result = {
            "epoch": epoch,
            "episodes": args.episodes,
            "seed": args.seed,
            "success_per_seed": rates,
            "success_rate": float(np.median(rates)),
            "nonfinite_resets": int(np.asarray(metrics["test_nonfinite_resets"]).sum()),
        }
        name, where = "eval.json", plan.config.train.env
    with open(os.path.join(run.path, name), "w") as f:
        json.dump(result, f, indent=2)
    seeds = f" (median of {len(rates)} seeds)" if len(rates) > 1 else ""
    print(
        f"{where}: success rate {result['success_rate']:.3f}{seeds} over {args.episodes} "
        f"episodes a seed (checkpoint of epoch {epoch})"
    )
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from jaxher import reproduce

    _cache(args.compile_cache)
    if args.gymnasium_eval < 0:
        raise SystemExit(f"jaxher: --gymnasium-eval must be >= 0, got {args.gymnasium_eval}")
    try:
        table = reproduce.reproduce(
            args.experiment,
            root=args.root,
            tasks=args.tasks,
            methods=args.methods,
            seeds=args.seeds,
            preset=args.preset,
            smoke=args.smoke,
            gymnasium_eval=args.gymnasium_eval,
            time_budget=args.time_budget,
            checkpoint_every=args.checkpoint_every,
        )
    except (ValueError, FileNotFoundError) as err:
        raise _fail(err) from None
    print(f"table: {os.path.join(table['root'], 'table.md')}")
    if table["stopped"]:
        return _EXIT[table["stopped"]]
    return EXIT_CELLS_SKIPPED if table["skipped"] else 0


def _plot(args: argparse.Namespace) -> int:
    from jaxher import plot

    try:
        out = plot.plot_runs(args.run_dirs, args.out, labels=args.labels, title=args.title)
    except (ValueError, FileNotFoundError, ImportError) as err:
        raise _fail(err) from None
    print(f"wrote {out}")
    return 0


def _list(_: argparse.Namespace) -> int:
    import envs
    from jaxher import experiments, presets, samplers

    print("envs:")
    for name in envs.registered():
        print(f"  {name:34s} {envs.spec(name).description}")
    print("samplers:\n  " + ", ".join(samplers.registered()))
    print("presets:")
    for name, what in presets.PRESETS.items():
        print(f"  {name:10s} {what}")
    print("experiments:")
    for name in experiments.registered():
        print(f"  {name:14s} {experiments.get(name).title}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``jaxher`` console script."""
    args = _parser().parse_args(argv)
    command = {
        "train": _train,
        "eval": _eval,
        "reproduce": _reproduce,
        "plot": _plot,
        "list": _list,
    }[args.command]
    return command(args)


if __name__ == "__main__":
    sys.exit(main())
