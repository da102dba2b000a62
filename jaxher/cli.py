"""``jaxher`` command line: train, eval, render, reproduce, plot, heatmap, list.

    jaxher train                                     # CPU: the quick PointReach demo
    jaxher train --env FetchPush --seeds 3 --target 0.95        # GPU: the fast preset
    jaxher train --env FetchPush --preset reference --epochs 50  # the published setup
    jaxher train --resume runs/FetchPush-her-s0-2 --epochs 80    # continue or extend
    jaxher eval runs/FetchPush-her-s0-2 --gymnasium              # in gymnasium-robotics
    jaxher eval runs/FetchPush-her-s0-2 --video push.mp4         # a video of its policy
    jaxher eval --pretrained FetchPush --video push.mp4          # of a packaged policy
    jaxher render runs/FetchPush-her-s0-2 --out start.png        # the env at reset
    jaxher reproduce dtgsh-table1                                # the paper's table
    jaxher plot runs/FetchPush-her-s0-2 runs/FetchPush-dtgsh-s0-2 --out push.png
    jaxher heatmap runs/FetchReach-her-s0 --grid 100             # success over goals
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
_SCORE_EPISODES = 100  # jaxher eval's episodes a seed when scoring
_VIDEO_ENVS = 4  # envs side by side in a video
_MAX_TILE = 2048  # pixels a side of one env's picture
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
    p.add_argument(
        "--kernel-cache",
        default=None,
        metavar="DIR",
        help="MuJoCo Warp's kernel cache (default $JAXHER_KERNEL_CACHE or Warp's own, "
        "~/.cache/warp): ship it with a run to skip Warp's kernel builds elsewhere",
    )
    p.add_argument(
        "--warp-deterministic",
        default="off",
        choices=("off", "run-to-run", "gpu-to-gpu"),
        help="warp-lang's deterministic atomics for MuJoCo Warp's kernels (warp-lang >= "
        "1.15), for a seed's run to repeat on a GPU (default off; docs/reproducibility.md)",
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
        "the original env (gymnasium-robotics', panda-gym's), under its physics and the "
        "run's preset (0: off)",
    )
    p.add_argument(
        "--checkpoint-every", type=_positive_int, default=5, metavar="EPOCHS",
        help="epochs between checkpoints (the last epoch is always saved)",
    )  # fmt: skip


def _add_pretrained(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--pretrained",
        default=None,
        metavar="NAME|DIR",
        help="a policy shipped with jaxher (jaxher.pretrained.available()) or an exported "
        "policy directory, instead of RUN_DIR (its env on MJX's JAX implementation)",
    )


def _add_video_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--video-envs", type=_positive_int, default=None, metavar="N",
        help=f"envs side by side, one tile each (default {_VIDEO_ENVS})",
    )  # fmt: skip
    p.add_argument(
        "--size", type=_positive_int, default=None, metavar="PIXELS",
        help="pixels a side of one env's tile (default 480 for one env, 240 for more)",
    )  # fmt: skip
    p.add_argument(
        "--fps", type=_positive_int, default=None,
        help="frames a second (default real time: 1 / the env's step time, else 10)",
    )  # fmt: skip
    p.add_argument(
        "--policy-seed", type=_seed, default=None, metavar="SEED",
        help="which of the run's seeds' policy is shown (default its first)",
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
    t.add_argument(
        "--teacher", default=None, metavar="TEACHER",
        help="curriculum over the env's task vectors: random, alp_gmm or riac "
        "(default none: the task's own distribution); options with --set "
        "train.teacher_options=...",
    )  # fmt: skip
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

    e = sub.add_parser(
        "eval",
        help="success rate of a run's newest checkpoint, every seed (or of a packaged "
        "policy); --video: a video of the policy",
    )
    e.add_argument("run_dir", nargs="?", default=None, metavar="RUN_DIR")
    _add_pretrained(e)
    e.add_argument(
        "--episodes",
        type=_positive_int,
        default=None,
        help="episodes a seed (default 100); with --video, episodes one after the other in "
        "the video (default 1)",
    )
    e.add_argument("--seed", type=_seed, default=12345)
    e.add_argument(
        "--gymnasium",
        action="store_true",
        help="evaluate in the task's original env on the CPU (gymnasium-robotics' on C "
        "MuJoCo, panda-gym's on PyBullet) instead of the run's MJX env",
    )
    e.add_argument(
        "--physics",
        default=None,
        metavar="PRESET",
        help="with --gymnasium: a physics preset of the port (e.g. fast) applied to the "
        "reference model (default: its own physics)",
    )
    e.add_argument(
        "--video",
        default=None,
        metavar="OUT.mp4|OUT.gif",
        help="write a video of the deterministic policy (one seed's; --video-envs envs side "
        "by side) instead of scoring it",
    )
    _add_video_options(e)
    _add_common(e)

    rd = sub.add_parser(
        "render",
        help="a picture of a run's (or packaged policy's) env at reset, or a video of its policy",
    )
    rd.add_argument("run_dir", nargs="?", default=None, metavar="RUN_DIR")
    _add_pretrained(rd)
    rd.add_argument(
        "--out",
        required=True,
        metavar="FRAMES.png|VIDEO.mp4|VIDEO.gif",
        help=".png: the start states of --video-envs envs (no checkpoint is read); .mp4 / "
        ".gif: as jaxher eval --video",
    )
    rd.add_argument(
        "--episodes", type=_positive_int, default=None, help="episodes in a video (default 1)"
    )
    rd.add_argument("--seed", type=_seed, default=12345)
    _add_video_options(rd)
    _add_common(rd)

    r = sub.add_parser("reproduce", help="a published experiment: a resumable grid of runs")
    r.add_argument("experiment", help=f"one of {', '.join(experiments.registered())}")
    r.add_argument("--root", default=None, help="default runs/reproduce/<experiment>")
    r.add_argument("--tasks", type=_names, default=None, metavar="T[,T...]")
    r.add_argument("--methods", type=_names, default=None, metavar="M[,M...]")
    r.add_argument(
        "--seeds", type=_positive_int, default=None,
        help="seeds a cell (default the experiment's for each task, else 3)",
    )  # fmt: skip
    r.add_argument("--preset", default="auto", help="sizes of the cells (default auto)")
    r.add_argument(
        "--smoke", action="store_true",
        help="every cell for one epoch at toy sizes (e.g. on a CPU): checks the grid runs",
    )  # fmt: skip
    r.add_argument(
        "--jobs", type=_positive_int, default=1, metavar="N",
        help="cells trained at once, a process each on the same accelerator, which one small "
        "cell leaves partly idle (each gets 0.9/N of the GPU's memory; default 1)",
    )  # fmt: skip
    _add_run_options(r)
    r.set_defaults(gymnasium_eval=20)
    _add_common(r)

    pl = sub.add_parser("plot", help="success against env steps and training seconds, one PNG")
    pl.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    pl.add_argument("--out", default="curves.png")
    pl.add_argument("--labels", type=_names, default=None, metavar="L[,L...]")
    pl.add_argument("--title", default=None)

    h = sub.add_parser(
        "heatmap", help="success over a grid of task vectors (goals, object starts), one PNG"
    )
    h.add_argument("run_dir", metavar="RUN_DIR")
    h.add_argument("--grid", type=_positive_int, default=50, metavar="N",
                   help="N x N tasks a panel (default 50)")  # fmt: skip
    h.add_argument("--dims", type=_names, default=["goal_x", "goal_y"], metavar="X,Y",
                   help="the plotted task entries (default goal_x,goal_y)")  # fmt: skip
    h.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                   help="a task entry held at VALUE in every panel (repeatable); the others "
                   "take the 25/50/75%% points of their ranges, a panel each")  # fmt: skip
    h.add_argument("--seed", type=_seed, default=None,
                   help="which of the run's seeds (default its first)")  # fmt: skip
    h.add_argument("--out", default=None, help="PNG (default RUN_DIR/heatmap.png)")
    _add_common(h)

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


def _process_setup(args: argparse.Namespace) -> str | None:
    """The caches and MuJoCo Warp's determinism of ``args``, set before anything compiles;
    returns the compile cache directory."""
    from envs import impl
    from jaxher import xla

    try:
        xla.enable_kernel_cache(args.kernel_cache)
        impl.set_warp_determinism(args.warp_deterministic)
        return xla.enable_compile_cache(args.compile_cache)
    except ValueError as err:
        raise _fail(err) from None


def _train(args: argparse.Namespace) -> int:
    multi = _distributed(args)
    import jax

    from jaxher import presets, runner

    cache = _process_setup(args)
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
                "--env": args.env, "--sampler": args.sampler, "--teacher": args.teacher,
                "--seed": args.seed,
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
                "train.teacher": args.teacher,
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
    _check_source(args)
    if args.video is not None or args.pretrained is not None:
        return _eval_policy(args)
    _check_video_options(args, video=False)
    episodes = args.episodes or _SCORE_EPISODES
    _process_setup(args)
    try:
        plan = runner.read_plan(args.run_dir)
        if args.gymnasium:
            physics = args.physics or "reference"
            _check_original(plan.config.train.env, physics)  # before anything is restored
        plan, trainer, state = runner.load(args.run_dir)
    except (ValueError, FileNotFoundError) as err:
        raise _fail(err) from None
    run = RunDir(args.run_dir)
    epoch = int(np.asarray(state.epoch).reshape(-1)[0])
    if args.gymnasium:
        scored = runner.score_gymnasium(
            trainer, state, plan, episodes, seed=args.seed, physics=(physics,)
        )
        rates = scored["physics"][physics]["success_per_seed"]
        result = {
            "epoch": epoch,
            "episodes": episodes,
            "seed": args.seed,
            "reference": scored["reference_id"],
            "physics": physics,
            "run_env_options": dict(plan.env_options),
            "success_per_seed": rates,
            "success_rate": float(np.median(rates)),
        }
        name = f"eval-gymnasium-{physics}.json"
        where = f"{scored['reference_id']} ({scored['source']}, {physics} physics)"
    else:
        # evaluation reads only the policy and statistics: unsharded, so that any --episodes
        # fits; alone, a shared rollout would step only num_envs envs for --episodes of them
        one = with_overrides(
            plan.config,
            {
                "train.n_test_episodes": episodes,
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
            "episodes": episodes,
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
        f"{where}: success rate {result['success_rate']:.3f}{seeds} over {episodes} "
        f"episodes a seed (checkpoint of epoch {epoch})"
    )
    return 0


def _check_source(args: argparse.Namespace) -> None:
    """Exactly one of RUN_DIR and --pretrained."""
    if (args.run_dir is None) == (args.pretrained is None):
        given = "both" if args.run_dir is not None else "neither"
        raise SystemExit(f"jaxher {args.command}: pass RUN_DIR or --pretrained NAME, got {given}")


def _check_video_options(args: argparse.Namespace, video: bool) -> None:
    """The video options only where a video is made, each within its range."""
    options = {
        "--video-envs": args.video_envs,
        "--size": args.size,
        "--fps": args.fps,
        "--policy-seed": args.policy_seed,
    }
    if not video:
        given = [k for k, v in options.items() if v is not None]
        if given:
            raise SystemExit(f"jaxher: {', '.join(given)}: only with --video")
        return
    if args.policy_seed is not None and args.run_dir is None:
        raise SystemExit("jaxher: --policy-seed picks a seed of RUN_DIR; not with --pretrained")
    if args.size is not None and not 16 <= args.size <= _MAX_TILE:
        raise SystemExit(f"jaxher: --size must be in [16, {_MAX_TILE}], got {args.size}")


def _check_out(path: str, allowed: Sequence[str], flag: str) -> str:
    """``path``'s suffix, one of ``allowed``, and a directory that can be written."""
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in allowed:
        raise SystemExit(f"jaxher: {flag} must end in one of {', '.join(allowed)}, got {path!r}")
    parent = os.path.dirname(os.path.abspath(path))
    probe = parent
    while not os.path.isdir(probe):  # the nearest existing ancestor is created from
        probe = os.path.dirname(probe)
    if not os.access(probe, os.W_OK):
        raise SystemExit(f"jaxher: {flag} {path!r}: {probe} is not writable")
    return suffix


def _policy_source(args: argparse.Namespace) -> tuple[str, dict[str, Any], Any]:
    """``(env name, env options, policy or None)`` of --pretrained or RUN_DIR (whose policy
    is restored later), read and checked without restoring a checkpoint or compiling."""
    from jaxher import pretrained, runner

    try:
        if args.pretrained is not None:
            policy = pretrained.load(args.pretrained)
            return policy.meta["env"], _portable(policy.meta.get("env_options") or {}), policy
        plan = runner.read_plan(args.run_dir)
    except (ValueError, FileNotFoundError) as err:
        raise _fail(err) from None
    if args.policy_seed is not None and args.policy_seed not in plan.seeds:
        raise SystemExit(
            f"jaxher: --policy-seed {args.policy_seed} is not one of the run's seeds "
            f"{list(plan.seeds)}"
        )
    return plan.config.train.env, _portable(plan.env_options), None


# Env options that pick the simulator implementation and size its buffers for the worlds
# of a training batch (envs.impl): a device matter, not part of the task.
_IMPL_OPTIONS = ("impl", "naconmax", "njmax")


def _portable(options: Any) -> dict[str, Any]:
    """A policy's env options for a few envs on any machine: the task and physics options
    as trained, on MJX's JAX implementation (MuJoCo Warp needs warp-lang and a GPU to be
    worth it, and its buffers were sized for the training batch)."""
    return {k: v for k, v in dict(options).items() if k not in _IMPL_OPTIONS}


def _check_renderable(name: str, video: str | None) -> str:
    """The drawing family of env ``name`` (:func:`envs.render.supported`), checked with the
    GL backend (MuJoCo envs) and the writer of a ``video`` suffix, before anything is built."""
    import envs
    from envs import render

    try:
        kind = render.supported(envs.spec(name).resolve())
    except ValueError as err:
        raise _fail(err) from None
    if kind != "point":
        why = render.gl_unavailable()
        if why is not None:
            raise SystemExit(f"jaxher: cannot render {name}: {why}")
    if video is not None:
        try:
            import imageio  # noqa: F401

            if video == ".mp4":
                import imageio_ffmpeg  # noqa: F401
        except ImportError as err:
            raise SystemExit(f'jaxher: videos need pip install "jaxher[render]" ({err})') from None
    return kind


def _policy_of_run(run_dir: str, seed: int | None):
    """The deterministic policy of one seed (default the first) of a run's newest
    checkpoint, as a :class:`jaxher.pretrained.Policy`; its meta as ``export`` writes it."""
    import jax

    from jaxher import pretrained, runner

    try:
        plan, trainer, state = runner.load(run_dir)
    except (ValueError, FileNotFoundError) as err:
        raise _fail(err) from None
    index = 0 if seed is None else list(plan.seeds).index(seed)
    pick = lambda tree: jax.tree.map(lambda x: x[index], tree)
    d, ddpg = trainer.derived, plan.config.ddpg
    meta = {
        "env": plan.config.train.env,
        "env_options": dict(plan.env_options),
        "obs_size": d.obs_size,
        "goal_size": d.goal_size,
        "action_size": d.action_size,
        "hidden_sizes": list(ddpg.hidden_sizes),
        "max_u": ddpg.max_u,
        "norm_eps": ddpg.norm_eps,
        "norm_clip": ddpg.norm_clip,
        "clip_obs": ddpg.clip_obs,
        "seed": plan.seeds[index],
        "epochs": int(jax.device_get(state.epoch)[index]),
    }
    return pretrained.Policy(pick(state.learner.actor), pick(state.stats), meta)


def _check_policy_fits(policy, env) -> None:
    meta = policy.meta
    sizes = (env.observation_size, env.goal_size, env.action_size)
    if (meta["obs_size"], meta["goal_size"], meta["action_size"]) != sizes:
        raise SystemExit(
            f"jaxher: the policy takes obs {meta['obs_size']} / goal {meta['goal_size']} / "
            f"action {meta['action_size']} but {meta['env']} has {sizes[0]} / {sizes[1]} / "
            f"{sizes[2]}"
        )


def _write_policy_video(args, env, policy, out: str) -> None:
    """Runs ``--episodes`` episodes of ``--video-envs`` envs and writes them to ``out``."""
    import jax
    import numpy as np

    from envs import render
    from jaxher import pretrained

    n_envs = args.video_envs or _VIDEO_ENVS
    episodes = args.episodes or 1
    size = args.size or (480 if n_envs == 1 else 240)
    dt = getattr(env, "dt", None)
    fps = args.fps or (max(1, round(1.0 / dt)) if dt else 10)
    program = pretrained.episode_program(env, policy, n_envs, render.state_fields(env))
    keys = jax.random.split(jax.random.key(args.seed), episodes)
    frames, successes = [], []
    for key in keys:
        (fields, obs), success = jax.device_get(program(policy.actor, policy.stats, key))
        states = pretrained.as_states(fields, obs)
        frames.append(render.render(env, states, width=size, height=size, grid=True))
        successes.append(np.asarray(success))
    render.write_video(out, np.concatenate(frames), fps=fps)
    rate = float(np.mean(successes))
    print(
        f"wrote {out}: {episodes} episode(s) x {n_envs} env(s) of {policy.meta['env']}, "
        f"{fps} fps; success {rate:.3f} at the episodes' ends"
    )


def _score_policy(args, env, policy) -> int:
    """Success rate of a packaged policy over ``--episodes`` episodes, one batch of envs."""
    import jax
    import numpy as np

    from jaxher import pretrained

    episodes = args.episodes or _SCORE_EPISODES
    program = pretrained.episode_program(env, policy, episodes)
    success = jax.device_get(program(policy.actor, policy.stats, jax.random.key(args.seed)))
    rate = float(np.mean(success))
    print(
        f"{policy.meta['env']} (policy {args.pretrained}): success rate {rate:.3f} over "
        f"{episodes} episodes"
    )
    return 0


def _check_original(name: str, physics: str) -> None:
    """``--gymnasium``'s check, before anything is built: ``name`` ports an env that
    defines ``physics`` and whose package imports here (``ValueError`` otherwise)."""
    from envs import reference

    reference.check(name, physics)
    try:
        reference.require(name)
    except ImportError as err:
        raise ValueError(f"--gymnasium needs {reference.source(name)}'s envs ({err})") from None


def _score_policy_gymnasium(args, name: str, policy) -> int:
    """Success rate of a packaged policy in the original env of its task."""
    import numpy as np

    from envs import reference
    from jaxher import pretrained

    physics = args.physics or "reference"
    try:
        _check_original(name, physics)
    except ValueError as err:
        raise _fail(err) from None
    act = pretrained.actor_fn(policy)
    episodes = args.episodes or _SCORE_EPISODES
    result = reference.evaluate_policy(
        lambda obs, goal: np.asarray(act(obs, goal)),
        name,
        episodes=episodes,
        seed=args.seed,
        physics=physics,
    )
    print(
        f"{result['reference']} ({reference.source(name)}, {physics} physics; policy "
        f"{args.pretrained}): success rate {result['success_rate']:.3f} over {episodes} episodes"
    )
    return 0


def _eval_policy(args: argparse.Namespace) -> int:
    """``jaxher eval --pretrained NAME`` (score it) and ``jaxher eval ... --video OUT``."""
    import envs
    from envs import render

    video = args.video is not None
    if video:
        if args.gymnasium:
            raise SystemExit("jaxher: --video shows the MJX env's rollout; not with --gymnasium")
        suffix = _check_out(args.video, render.VIDEO_SUFFIXES, "--video")
    _check_video_options(args, video=video)
    name, options, policy = _policy_source(args)
    if video:
        _check_renderable(name, suffix)
    elif args.gymnasium:
        return _score_policy_gymnasium(args, name, policy)
    _process_setup(args)
    try:
        env = envs.make(name, **options)
    except ValueError as err:
        raise _fail(err) from None
    if policy is None:
        policy = _policy_of_run(args.run_dir, args.policy_seed)
    _check_policy_fits(policy, env)
    if video:
        _write_policy_video(args, env, policy, args.video)
        return 0
    return _score_policy(args, env, policy)


def _render(args: argparse.Namespace) -> int:
    """``jaxher render RUN_DIR|--pretrained NAME --out FRAMES.png|VIDEO.mp4``."""
    import jax

    import envs
    from envs import render
    from envs.base import default_batching, over_envs

    _check_source(args)
    suffix = _check_out(args.out, (".png", *render.VIDEO_SUFFIXES), "--out")
    video = suffix != ".png"
    if not video and args.policy_seed is not None:
        raise SystemExit("jaxher: --policy-seed picks the policy of a video; a .png has none")
    for flag, value in (("--fps", args.fps), ("--episodes", args.episodes)):
        if not video and value is not None:
            raise SystemExit(f"jaxher: {flag} applies to a video (--out ending in .mp4 or .gif)")
    _check_video_options(args, video=True)
    name, options, policy = _policy_source(args)
    _check_renderable(name, suffix if video else None)
    _process_setup(args)
    try:
        env = envs.make(name, **options)
    except ValueError as err:
        raise _fail(err) from None
    if video:
        if policy is None:
            policy = _policy_of_run(args.run_dir, args.policy_seed)
        _check_policy_fits(policy, env)
        _write_policy_video(args, env, policy, args.out)
        return 0
    n_envs = args.video_envs or _VIDEO_ENVS
    size = args.size or (480 if n_envs == 1 else 240)
    reset = jax.jit(over_envs(env.reset, default_batching(env)))
    states = jax.device_get(reset(jax.random.split(jax.random.key(args.seed), n_envs)))
    frame = render.render(env, states, width=size, height=size, grid=True)
    render.write_image(args.out, frame[0])
    print(f"wrote {args.out}: the start states of {n_envs} env(s) of {name}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from jaxher import reproduce

    _process_setup(args)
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
            jobs=args.jobs,
            cell_args=_process_args(args),
        )
    except (ValueError, FileNotFoundError) as err:
        raise _fail(err) from None
    print(f"table: {os.path.join(table['root'], 'table.md')}")
    if table["stopped"]:
        return _EXIT[table["stopped"]]
    if table["failed"]:
        print(f"jaxher: {len(table['failed'])} cell(s) failed: {', '.join(table['failed'])}")
        return 1
    return EXIT_CELLS_SKIPPED if table["skipped"] else 0


def _process_args(args: argparse.Namespace) -> list[str]:
    """The options of :func:`_add_common` as given, for a child ``jaxher`` process."""
    out = ["--warp-deterministic", args.warp_deterministic]
    for flag, value in (("--compile-cache", args.compile_cache),
                        ("--kernel-cache", args.kernel_cache)):  # fmt: skip
        if value is not None:
            out += [flag, value]
    return out


def _plot(args: argparse.Namespace) -> int:
    from jaxher import plot

    try:
        out = plot.plot_runs(args.run_dirs, args.out, labels=args.labels, title=args.title)
    except (ValueError, FileNotFoundError, ImportError) as err:
        raise _fail(err) from None
    print(f"wrote {out}")
    return 0


def _heatmap(args: argparse.Namespace) -> int:
    from jaxher import taskmap

    options = dict(dims=args.dims, fixed=parse_pairs(args.fix, "--fix"))
    try:
        taskmap.run_panels(args.run_dir, args.grid, seed=args.seed, **options)
    except (ValueError, FileNotFoundError) as err:
        raise _fail(err) from None
    _process_setup(args)
    out = args.out or os.path.join(args.run_dir, "heatmap.png")
    summary = taskmap.write(args.run_dir, args.grid, seed=args.seed, out=out, **options)
    for panel in summary["panels"]:
        print(f"  {panel['fixed']}: success {panel['success']:.3f}")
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
        "heatmap": _heatmap,
        "list": _list,
        "render": _render,
    }[args.command]
    return command(args)


if __name__ == "__main__":
    sys.exit(main())
