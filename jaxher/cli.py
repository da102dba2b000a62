"""``jaxher`` command line: train, resume, evaluate, list.

    jaxher train                                   # PointReach, CPU-sized defaults
    jaxher train --env FetchPush --sampler her --seed 0 --epochs 50
    jaxher train --set ddpg.lr_actor=3e-4 --set train.batch_size=1024
    jaxher train --resume runs/FetchPush-her-s0     # continue where it stopped
    jaxher train --env FetchPush --devices all       # data-parallel over all local devices
    jaxher eval runs/FetchPush-her-s0 --episodes 100
    jaxher eval runs/FetchPush-her-s0 --gymnasium          # in gymnasium-robotics' own env
    jaxher list

Compiled programs are kept in a persistent XLA cache (``--compile-cache DIR``; default
``$JAXHER_COMPILE_CACHE`` or ``~/.cache/jaxher/xla``; ``none`` turns it off), so a rerun or a
resume of the same configuration skips the minutes an MJX training epoch takes to compile.
On a CPU the programs compile under XLA's older loop-fusion code generator and LLVM -O1
(:func:`xla_compiler_options`), which compile them in 0.6-0.8x of XLA's default time there;
on a GPU with XLA's deterministic ops, so that a rerun with the same seed gives the same
result even where it compiles afresh.

Every option is validated before anything is compiled. Ctrl-C finishes the epoch in
flight, saves a checkpoint and exits; a second Ctrl-C aborts at once (the last committed
checkpoint stays intact). A non-finite loss stops the run without saving the bad state.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from typing import Any

__all__ = [
    "backend_defaults",
    "compile_cache_dir",
    "main",
    "parse_pairs",
    "xla_compiler_options",
    "xla_flags_with",
]

EXIT_NONFINITE = 3
EXIT_INTERRUPTED = 130
COMPILE_CACHE_ENV = "JAXHER_COMPILE_CACHE"
# XLA's CPU option that selects the MLIR fusion emitters (jaxlib 0.10 / 0.11's default) over
# the older loop-fusion code generator; present in jaxlib 0.10.2 and 0.11.2 (pyproject's jax
# range), an unknown option fails the compile by name.
FUSION_EMITTERS = "xla_cpu_use_fusion_emitters"
# XLA's optimisation level for LLVM's pass pipeline over the code it generates (default 3).
BACKEND_OPT_LEVEL = "xla_backend_optimization_level"


def _compile_cache_choice(flag: str | None, environ: Any) -> tuple[str | None, str]:
    """``(directory or None, where it came from)``: see :func:`compile_cache_dir`."""
    if flag is not None:
        value, source = flag, "--compile-cache"
    elif environ.get(COMPILE_CACHE_ENV) is not None:
        value, source = environ[COMPILE_CACHE_ENV], f"${COMPILE_CACHE_ENV} ="
    else:
        value = os.path.join(os.path.expanduser("~"), ".cache", "jaxher", "xla")
        source = "the default compile cache"
    return (None if value.lower() == "none" else value), source


def compile_cache_dir(flag: str | None, environ: Any = os.environ) -> str | None:
    """The persistent compilation cache directory for ``--compile-cache flag``.

    ``flag`` wins; else ``$JAXHER_COMPILE_CACHE``; else ``~/.cache/jaxher/xla``. ``"none"``
    (from either) means no cache.
    """
    return _compile_cache_choice(flag, environ)[0]


def _enable_compile_cache(flag: str | None) -> str | None:
    """Points JAX's persistent cache at the directory ``--compile-cache flag`` resolves to
    (created), before anything compiles, and returns it (None: no cache). Errors name where
    the directory came from: the flag, ``$JAXHER_COMPILE_CACHE`` or the default."""
    directory, origin = _compile_cache_choice(flag, os.environ)
    if directory is None:
        return None
    import jax

    source = f"{origin} {directory!r}"
    fix = "give a writable directory or 'none' (--compile-cache or $" + COMPILE_CACHE_ENV + ")"
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as err:
        raise SystemExit(f"jaxher: {source} cannot be created ({err.strerror}); {fix}") from None
    if not os.access(directory, os.W_OK):
        raise SystemExit(f"jaxher: {source} is not writable; {fix}")
    jax.config.update("jax_compilation_cache_dir", directory)
    return directory


# XLA's compile options for a CPU, each unless $XLA_FLAGS names it (benchmarks/xla_cpu.py):
# the older loop-fusion code generator (faster MJX compiles than the MLIR fusion emitters that
# jaxlib 0.10 / 0.11 default to), and LLVM at -O1 rather than XLA's default level 3 (LLVM's
# code generation is ~85 % of a learner compile there; the matmuls are library calls).
CPU_COMPILER_OPTIONS: dict[str, Any] = {FUSION_EMITTERS: False, BACKEND_OPT_LEVEL: 1}

# XLA's compile option for a GPU, unless $XLA_FLAGS names it: deterministic implementations of
# the ops that otherwise use atomics (scatter), and no autotuning. Two fresh compiles of one
# PointReach train program gave two results for one seed on an H200 (each repeated itself),
# and agreed with it (benchmarks/results/determinism-pointreach-nvidia-h200.md).
DETERMINISTIC_OPS = "xla_gpu_deterministic_ops"
GPU_COMPILER_OPTIONS: dict[str, Any] = {DETERMINISTIC_OPS: True}


def xla_compiler_options(backend: str, xla_flags: str) -> dict[str, Any]:
    """XLA compile options for the programs ``jaxher train`` / ``eval`` compile on ``backend``.

    On a CPU: :data:`CPU_COMPILER_OPTIONS`, ``xla_cpu_use_fusion_emitters=False`` (XLA's
    older loop-fusion code generator) and ``xla_backend_optimization_level=1`` (LLVM -O1 for
    the generated code), which together compiled the CPU-default ``jaxher train`` epoch
    programs in 0.77x (FetchReach) and 0.72x (PointReach) of XLA's default time on a 2-core
    CPU, a 2-seed vmapped PointReach train in 0.61x, run times within ~12 %
    (``benchmarks/results/xla-cpu-cpu.md``). Float32 rounding differs from the default's, so
    a run is deterministic per device *and* setting.

    On a GPU: :data:`GPU_COMPILER_OPTIONS`, ``xla_gpu_deterministic_ops=True``. Under XLA's
    default the PointReach train program repeated itself bit for bit within a process on an
    H200, but a fresh compile (a new process without the compile cache) gave another result
    for the same seed, most likely from autotuning's timing-based choice of kernels; with the
    option two fresh compiles agreed (``benchmarks/determinism.py``). Its cost in run time
    is not measured yet (the ``determinism`` stage of ``benchmarks/campaign.sh`` times the
    epochs of both); ``XLA_FLAGS=--xla_gpu_deterministic_ops=false`` restores XLA's default.

    An option that ``xla_flags`` (the process's ``$XLA_FLAGS``) already names is left to it;
    other backends get ``{}``.

    Args:
      backend: ``jax.default_backend()``.
      xla_flags: the value of ``$XLA_FLAGS`` ("" when unset).
    """
    options = {"cpu": CPU_COMPILER_OPTIONS, "gpu": GPU_COMPILER_OPTIONS}.get(backend, {})
    return {k: v for k, v in options.items() if k not in xla_flags}


def xla_flags_with(options: dict[str, Any], xla_flags: str) -> str:
    """``xla_flags`` with ``--name=value`` appended for each of ``options``.

    The same settings as ``compiler_options=options`` for a process that sets ``$XLA_FLAGS``
    before JAX starts (the test session); booleans are written as XLA's flag parser reads them.
    """
    flags = [xla_flags.strip()] if xla_flags.strip() else []
    for name, value in options.items():
        flags.append(f"--{name}={str(value).lower() if isinstance(value, bool) else value}")
    return " ".join(flags)


def backend_defaults(backend: str, env_name: str, shards: int = 1) -> dict[str, Any]:
    """Config overrides that size a run for the backend (printed by ``jaxher train``).

    On a CPU the toy tasks get a few small parallel envs and a short schedule that learns in
    a couple of minutes. On an accelerator the defaults reproduce one *reference* epoch of
    the published runs (19 MPI workers: 38 episodes per cycle, 40 steps of batch 19 x 256;
    see :mod:`jaxher.config`) with all 19 workers' buffers.

    With ``shards > 1`` the envs, batch and test episodes are rounded up to multiples of
    ``shards`` (e.g. 38 -> 40 envs for 4 shards), so that every shard gets an equal part.
    """
    out = _backend_defaults(backend, env_name)
    if shards > 1:
        for key in ("train.num_envs", "train.batch_size", "train.n_test_episodes"):
            if key in out:
                out[key] = -(-out[key] // shards) * shards
    return out


def _backend_defaults(backend: str, env_name: str) -> dict[str, Any]:
    if backend == "cpu":
        if env_name.startswith("Point"):
            return {
                "train.num_envs": 16,
                "train.cycles_per_epoch": 10,
                "train.grad_steps_per_cycle": 16,
                "train.batch_size": 256,
                "train.n_test_episodes": 100,
                "train.epochs": 15,
                "replay.capacity": 100_000,
                "ddpg.hidden_sizes": (64, 64),
            }
        # MJX on a CPU costs milliseconds per physics step: keep it to a smoke-sized run.
        return {
            "train.num_envs": 2,
            "train.cycles_per_epoch": 2,
            "train.grad_steps_per_cycle": 4,
            "train.n_test_episodes": 2,
            "train.epochs": 1,
            "replay.capacity": 10_000,
        }
    workers = 19
    return {
        "train.num_envs": 2 * workers,
        "train.batch_size": 256 * workers,
        "train.n_test_episodes": 10 * workers,
        "train.cycles_per_epoch": 10 if env_name.startswith("FetchReach") else 50,
        "replay.capacity": 1_000_000 * workers,
    }


def _parse_value(text: str) -> Any:
    """JSON if it parses (numbers, booleans, lists), else the raw string."""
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


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jaxher", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train (or resume) a run")
    t.add_argument("--env", default=None, help="registered env name (default PointReach)")
    t.add_argument(
        "--env-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="env config override, e.g. dense=true (repeatable)",
    )
    t.add_argument("--sampler", default=None, help="replay sampler (default her)")
    t.add_argument("--seed", type=_seed, default=None, help="PRNG seed (default 0)")
    t.add_argument("--epochs", type=int, default=None)
    t.add_argument("--num-envs", type=int, default=None)
    t.add_argument("--batch-size", type=int, default=None)
    t.add_argument("--grad-steps", type=int, default=None, help="gradient steps per cycle")
    t.add_argument("--cycles", type=int, default=None, help="cycles per epoch")
    t.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="config override with a dotted key, e.g. ddpg.lr_actor=3e-4",
    )
    t.add_argument("--run-dir", default=None, help="default runs/<env>-<sampler>-s<seed>")
    t.add_argument(
        "--resume",
        default=None,
        metavar="RUN_DIR",
        help="continue the run in RUN_DIR (--epochs may extend it, --devices change)",
    )
    t.add_argument(
        "--checkpoint-every",
        type=int,
        default=5,
        metavar="EPOCHS",
        help="checkpoint period in epochs (the last epoch is always saved)",
    )
    t.add_argument(
        "--devices",
        default=None,
        metavar="all|N",
        help="local devices to train on, data-parallel (default 1); train.shards defaults "
        "to their number and must be divisible by it (may change on --resume)",
    )
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    e = sub.add_parser("eval", help="success rate of a run's latest checkpoint")
    for sp in (t, e):
        sp.add_argument(
            "--compile-cache",
            default=None,
            metavar="DIR|none",
            help=f"persistent XLA compilation cache (default ${COMPILE_CACHE_ENV} or "
            "~/.cache/jaxher/xla; 'none': off)",
        )
    e.add_argument("run_dir")
    e.add_argument("--episodes", type=int, default=100)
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

    sub.add_parser("list", help="registered envs and samplers")
    return p


# --- config resolution (no JAX tracing here) ---------------------------------------------


def _num_devices(text: str | None, available: int) -> int:
    """``--devices``: ``all`` (every local device) or a positive int <= ``available``."""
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
            f"jaxher: --devices {n} but jax.local_device_count() = {available}; pass "
            f"--devices all or at most {available}"
        )
    return n


def _resolve_new(args: argparse.Namespace, backend: str, devices: int = 1):
    from envs import impl as mjx_impl
    from jaxher.config import Config, largest_env_batch, with_overrides

    env_name = args.env or "PointReach"
    overrides: dict[str, Any] = {"train.env": env_name}
    user = parse_pairs(args.overrides, "--set")
    # one shard per device unless --set train.shards says otherwise
    shards = user.get("train.shards", devices)
    overrides.update(backend_defaults(backend, env_name, shards if _positive(shards) else 1))
    if devices > 1:
        overrides["train.shards"] = shards
    flags = {
        "train.sampler": args.sampler,
        "train.epochs": args.epochs,
        "train.num_envs": args.num_envs,
        "train.batch_size": args.batch_size,
        "train.grad_steps_per_cycle": args.grad_steps,
        "train.cycles_per_epoch": args.cycles,
    }
    overrides.update({k: v for k, v in flags.items() if v is not None})
    overrides.update(user)
    cfg = with_overrides(Config(), overrides)
    seed = 0 if args.seed is None else args.seed
    env_options = parse_pairs(args.env_option, "--env-option")
    if env_options.get("impl") == "warp" and cfg.train.shards > 1:
        raise SystemExit(
            f"jaxher: --env-option impl=warp runs on one device; got train.shards = "
            f"{cfg.train.shards} (pass --devices 1)"
        )
    # One batched Warp call steps the rollout's envs (the tests' too when they share it).
    return cfg, seed, mjx_impl.with_naconmax(env_name, env_options, largest_env_batch(cfg.train))


def _has_checkpoint(run) -> bool:
    from jaxher.checkpoint import CheckpointStore

    if not os.path.isdir(run.checkpoint_dir):
        return False
    store = CheckpointStore(run.checkpoint_dir)
    try:
        return store.latest_step() is not None
    finally:
        store.close()


def _check_new_run_dir(run) -> None:
    """A new run goes into a fresh or empty directory: never over a run or other files."""
    if run.exists():
        if _has_checkpoint(run):
            raise SystemExit(
                f"jaxher: {run.path} already holds a run; pass --resume {run.path} to "
                "continue it or --run-dir to start another"
            )
        raise SystemExit(
            f"jaxher: {run.path} holds a run that saved no checkpoint (it stopped before its "
            "first epoch); remove the directory to start it again, or pass --run-dir"
        )
    if os.path.exists(run.path) and not os.path.isdir(run.path):
        raise SystemExit(f"jaxher: --run-dir {run.path} is a file, not a directory")
    if os.path.isdir(run.path) and os.listdir(run.path):
        raise SystemExit(
            f"jaxher: --run-dir {run.path} is not empty and holds no jaxher run; give a new "
            "or empty directory"
        )


def _seed(text: str) -> int:
    """``--seed``: an int that ``jax.random.key`` takes (64 bits)."""
    try:
        seed = int(text)
    except ValueError:
        seed = None
    if seed is None or not -(2**63) <= seed < 2**63:
        raise argparse.ArgumentTypeError(f"must be an int in [-2**63, 2**63), got {text!r}")
    return seed


def _positive(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def _resolve_resume(args: argparse.Namespace):
    from jaxher.config import with_overrides
    from jaxher.rundir import RunDir

    run = RunDir(args.resume)
    cfg, seed, env_options, _ = run.read_config()
    fixed = {
        "--env": args.env,
        "--sampler": args.sampler,
        "--seed": args.seed,
        "--num-envs": args.num_envs,
        "--batch-size": args.batch_size,
        "--grad-steps": args.grad_steps,
        "--cycles": args.cycles,
        "--run-dir": args.run_dir,
    }
    given = [k for k, v in fixed.items() if v is not None]
    given += ["--set"] * bool(args.overrides) + ["--env-option"] * bool(args.env_option)
    if given:
        raise SystemExit(
            f"jaxher: --resume continues {run.path} with its own config; only --epochs and "
            f"--devices may change, got {', '.join(given)}"
        )
    if not _has_checkpoint(run):
        raise SystemExit(
            f"jaxher: {run.path} holds no checkpoint (the run stopped before its first "
            "epoch was saved): nothing to resume; remove the directory to start it again"
        )
    if args.epochs is not None:
        cfg = with_overrides(cfg, {"train.epochs": args.epochs})
    return run, cfg, seed, env_options


def _summary(cfg, derived, env_options, backend: str, run_path: str, devices: int = 1) -> str:
    t, r = cfg.train, cfg.replay
    lines = [
        f"jaxher train: env {t.env}{' ' + str(env_options) if env_options else ''}, "
        f"sampler {t.sampler}, backend {backend}",
        f"  {t.epochs} epochs x {t.cycles_per_epoch} cycles; per cycle {t.num_envs} episodes "
        f"of {derived.episode_length} steps, {t.grad_steps_per_cycle} gradient steps of batch "
        f"{t.batch_size} (replay ratio {derived.replay_ratio:.1f})"
        + (f", drawn {derived.sample_ahead} at a time" if derived.sample_ahead > 1 else ""),
        f"  buffer {r.capacity} transitions ({derived.capacity_episodes} episodes, "
        f"{r.replacement}), relabel {r.strategy} (k={r.replay_k}), "
        f"networks {cfg.ddpg.hidden_sizes}, {t.n_test_episodes} test episodes per epoch "
        f"({derived.test_rollout} rollout), envs batched by {derived.batching}",
        f"  run directory {run_path}",
    ]
    if t.shards > 1:
        lines.insert(
            3,
            f"  {t.shards} data-parallel shards on {devices} device(s): per shard "
            f"{t.num_envs // t.shards} envs, batch {t.batch_size // t.shards}, "
            f"{derived.capacity_episodes // t.shards} buffer episodes, "
            f"{t.n_test_episodes // t.shards} test episodes",
        )
    if t.env.startswith("Point"):
        lines.append("  (PointReach/PointPush are pure-JAX toy tasks: the CPU demo, not a robot)")
    return "\n".join(lines)


_OPTION_WORDS = {
    FUSION_EMITTERS: "fusion emitters off",
    BACKEND_OPT_LEVEL: "LLVM -O{}",
    DETERMINISTIC_OPS: "deterministic ops",
}


def _describe(xla_options: dict[str, Any]) -> str:
    """The compile options of :func:`xla_compiler_options` in words, for the run's header."""
    if not xla_options:
        return ""
    said = ", ".join(_OPTION_WORDS[k].format(v) for k, v in xla_options.items())
    if DETERMINISTIC_OPS in xla_options:
        why, example = "one result per seed in a fresh compile too", f"{DETERMINISTIC_OPS}=false"
    else:
        why, example = "faster compiles", f"{BACKEND_OPT_LEVEL}=3"
    return (
        f"; XLA: {said} ({why}; XLA_FLAGS naming an option, e.g. --{example}, restores XLA's "
        "default for it)"
    )


# --- training loop ---------------------------------------------------------------------------


class _StopFlag:
    """First SIGINT asks to stop after the epoch in flight; a second one aborts."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def __enter__(self):
        self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(
            "\njaxher: interrupt received; saving after this epoch (Ctrl-C again aborts)",
            file=sys.stderr,
            flush=True,
        )

    def __exit__(self, *exc):
        signal.signal(signal.SIGINT, self._previous)
        return False


def _to_row(metrics: dict[str, Any]) -> dict[str, Any]:
    row = {}
    for k, v in metrics.items():
        v = v.item() if hasattr(v, "item") else v
        row[k] = int(v) if isinstance(v, bool) else v
    return row


def _train(args: argparse.Namespace) -> int:
    import jax

    import envs
    from jaxher.checkpoint import CheckpointStore
    from jaxher.rundir import RunDir
    from jaxher.train import make_train

    if args.checkpoint_every < 1:
        raise SystemExit(f"jaxher: --checkpoint-every must be >= 1, got {args.checkpoint_every}")
    cache = _enable_compile_cache(args.compile_cache)
    backend = jax.default_backend()
    xla_options = xla_compiler_options(backend, os.environ.get("XLA_FLAGS", ""))
    devices = _num_devices(args.devices, jax.local_device_count())
    try:
        if args.resume:
            run, cfg, seed, env_options = _resolve_resume(args)
        else:
            cfg, seed, env_options = _resolve_new(args, backend, devices)
            default = f"runs/{cfg.train.env}-{cfg.train.sampler}-s{seed}"
            run = RunDir(args.run_dir or default)
            _check_new_run_dir(run)
        env = envs.make(cfg.train.env, **env_options)
        trainer = make_train(cfg, env, devices=devices)
    except (ValueError, FileNotFoundError) as err:  # validation and a missing run, untraced
        raise SystemExit(f"jaxher: {err}") from None

    print(_summary(cfg, trainer.derived, env_options, backend, run.path, devices), flush=True)
    print(f"  compile cache {cache or 'off'}{_describe(xla_options)}", flush=True)
    k_init, k_run = jax.random.split(jax.random.key(seed))
    if args.resume:
        store = CheckpointStore(run.checkpoint_dir)
        state = store.restore(_template(trainer, k_init))
        start = int(state.epoch)
        run.truncate_metrics(start)
        print(f"  resumed at epoch {start} from {store.directory}", flush=True)
    else:  # the run directory is written once its epoch program has compiled (below)
        state = jax.jit(trainer.init, compiler_options=xla_options)(k_init)
        start = 0
    last_saved = start
    if start >= cfg.train.epochs:
        print(f"  nothing to do: {start} of {cfg.train.epochs} epochs done")
        return 0

    t0 = time.perf_counter()
    run_epoch = (
        jax.jit(trainer.run_epoch, donate_argnums=0, compiler_options=xla_options)
        .lower(state, jax.random.fold_in(k_run, start))
        .compile()
    )
    compile_s = time.perf_counter() - t0
    print(f"  compiled one epoch in {compile_s:.1f} s", flush=True)
    if not args.resume:
        run.write_config(
            cfg, seed=seed, env_options=env_options, backend=backend, xla_options=xla_options
        )
        store = CheckpointStore(run.checkpoint_dir)

    from tensorboardX import SummaryWriter
    from tqdm import tqdm

    writer = SummaryWriter(os.path.join(run.path, "tb"))
    bar = tqdm(
        total=cfg.train.epochs,
        initial=start,
        unit="epoch",
        disable=args.no_progress or not sys.stderr.isatty(),
        dynamic_ncols=True,
    )
    prior = run.read_metrics()
    wall = float(prior[-1]["wall_s"]) if prior else 0.0
    status = 0
    warned_certificate = False
    with _StopFlag() as stop:
        for epoch in range(start, cfg.train.epochs):
            t_epoch = time.perf_counter()
            new_state, metrics = run_epoch(state, jax.random.fold_in(k_run, epoch))
            metrics = jax.device_get(metrics)
            epoch_s = time.perf_counter() - t_epoch
            if bool(metrics["nonfinite_loss"]) or not math.isfinite(float(metrics["critic_loss"])):
                bar.close()
                print(
                    f"jaxher: non-finite loss in epoch {epoch + 1}; stopping. The state of that "
                    f"epoch was not saved; the last good checkpoint is epoch {last_saved} in "
                    f"{store.directory}",
                    file=sys.stderr,
                )
                status = EXIT_NONFINITE
                break
            overflow = _overflow_warning(metrics, epoch, env_options)
            if overflow:
                print(overflow, file=sys.stderr)
            uncertified = None if warned_certificate else _certificate_warning(metrics, epoch, cfg)
            if uncertified:
                warned_certificate = True  # once a run: the row of every epoch keeps the figure
                print(uncertified, file=sys.stderr)
            state = new_state
            wall += epoch_s
            row = {
                **_to_row(metrics),
                "epoch_s": round(epoch_s, 4),
                "wall_s": round(wall, 4),
                "compile_s": round(compile_s, 2),
            }
            done = epoch + 1
            _record(run, writer, row)
            bar.update(1)
            bar.set_postfix(
                test=f"{row['test_success_rate']:.2f}", train=f"{row['train_success_rate']:.2f}"
            )
            tqdm.write(_epoch_line(row, done, cfg.train.epochs, epoch_s), file=sys.stdout)
            if done % args.checkpoint_every == 0 or done == cfg.train.epochs or stop.requested:
                store.save(done, state)
                last_saved = done
            if stop.requested:
                print(
                    f"jaxher: stopped after epoch {done}; resume with "
                    f"`jaxher train --resume {run.path}`",
                    file=sys.stderr,
                )
                status = EXIT_INTERRUPTED
                break
    bar.close()
    writer.close()
    store.close()
    if status == 0:
        print(
            f"done: test success {row['test_success_rate']:.3f} after {done} epochs; "
            f"metrics in {run.metrics_path}"
        )
    return status


def _overflow_warning(metrics: dict, epoch: int, env_options: dict) -> str | None:
    """The message for an epoch whose MuJoCo Warp episodes overflowed their buffers, if any."""
    count = int(metrics["physics_overflow"])
    if not count:
        return None
    return (
        f"jaxher: MuJoCo Warp overflowed its contact / constraint buffers in {count} training "
        f"episodes of epoch {epoch + 1} (kept out of the replay buffer); raise --env-option "
        f"naconmax (now {env_options.get('naconmax')}) or njmax"
    )


def _certificate_warning(metrics: dict, epoch: int, cfg) -> str | None:
    """The message for an epoch whose low-rank k-DPP was not certified exact, if so.

    ``sampler_dpp_certificate`` is DTGSH's trace(E) / floor (``jaxher.dpp.lowrank_certificate``);
    above 1 the Nystrom kernel is off by that many eigenvalue floors.
    """
    certificate = metrics.get("sampler_dpp_certificate")
    if certificate is None or float(certificate) <= 1:
        return None
    from jaxher.samplers.dtgsh import DTGSHConfig
    from jaxher.train import sampler_options

    options = sampler_options(cfg)  # as the run's sampler has them
    rank = options.get("rank", DTGSHConfig.rank)
    m = options.get("num_candidates", DTGSHConfig.num_candidates)
    return (
        f"jaxher: dtgsh's low-rank k-DPP is not exact on this run's goals in epoch {epoch + 1}: "
        f"trace(E) / floor = {float(certificate):.3g} > 1 at rank {rank} (its Nystrom kernel is "
        f"off by that many floors); raise the sampler option 'rank' (at most num_candidates = "
        f"{m}) in train.sampler_options, or use kernel 'exact'"
    )


def _record(run, writer, row: dict) -> None:
    """One epoch's row into the run's metrics.csv and TensorBoard (x-axis: env steps)."""
    run.append_metrics(row)
    for k, v in row.items():
        writer.add_scalar(k, v, int(row["env_steps"]))
    writer.flush()


def _epoch_line(row: dict, done: int, epochs: int, epoch_s: float) -> str:
    return (
        f"epoch {done:4d}/{epochs}  test success {row['test_success_rate']:.3f}"
        f"  train success {row['train_success_rate']:.3f}  critic {row['critic_loss']:.4f}"
        f"  env steps {int(row['env_steps'])}  {epoch_s:.2f} s"
    )


def _template(trainer, k_init):
    """The abstract state to restore into, with the devices' shardings when there are some."""
    import jax

    template = jax.eval_shape(trainer.init, k_init)
    if trainer.shardings is None:
        return template
    return jax.tree.map(
        lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s),
        template,
        trainer.shardings,
    )


def _eval(args: argparse.Namespace) -> int:
    import jax

    import envs
    from jaxher.checkpoint import CheckpointStore
    from jaxher.config import with_overrides
    from jaxher.rundir import RunDir
    from jaxher.train import make_train

    if args.episodes < 1:
        raise SystemExit(f"jaxher: --episodes must be >= 1, got {args.episodes}")
    if args.physics is not None and not args.gymnasium:
        raise SystemExit("jaxher: --physics applies to --gymnasium evaluations only")
    _enable_compile_cache(args.compile_cache)
    run = RunDir(args.run_dir)
    try:
        cfg, seed, env_options, _ = run.read_config()
    except FileNotFoundError as err:
        raise SystemExit(f"jaxher: {err}") from None
    if not _has_checkpoint(run):  # before the env is built
        raise SystemExit(
            f"jaxher: {run.path} holds no checkpoint (the run stopped before its first "
            "epoch was saved): nothing to evaluate"
        )
    if args.gymnasium:
        from envs import reference

        physics = args.physics or "reference"
        try:  # before anything is restored or compiled
            reference.check(cfg.train.env, physics)
        except ValueError as err:
            raise SystemExit(f"jaxher: {err}") from None
    env = envs.make(cfg.train.env, **env_options)
    k_init, _ = jax.random.split(jax.random.key(seed))
    store = CheckpointStore(run.checkpoint_dir)
    try:
        state = store.restore(jax.eval_shape(make_train(cfg, env).init, k_init))
    except FileNotFoundError as err:
        raise SystemExit(f"jaxher: {err}") from None
    # evaluation reads only the (replicated) policy and statistics: run it unsharded, so that
    # any --episodes fits a sharded run's state; alone, a shared rollout would only step
    # num_envs envs for --episodes of them
    one = with_overrides(
        cfg,
        {
            "train.n_test_episodes": args.episodes,
            "train.shards": 1,
            "train.test_rollout": "separate",
        },
    )
    trainer = make_train(one, env)
    if args.gymnasium:
        return _eval_gymnasium(args, run, cfg, env_options, trainer, state, store, physics)
    xla_options = xla_compiler_options(jax.default_backend(), os.environ.get("XLA_FLAGS", ""))
    evaluate = jax.jit(trainer.evaluate, compiler_options=xla_options)
    metrics = jax.device_get(evaluate(state, jax.random.key(args.seed)))
    result = {
        "epoch": int(state.epoch),
        "episodes": args.episodes,
        "success_rate": float(metrics["test_success_rate"]),
        "nonfinite_resets": int(metrics["test_nonfinite_resets"]),
        "seed": args.seed,
    }
    with open(os.path.join(run.path, "eval.json"), "w") as f:
        json.dump(result, f, indent=2)
    print(
        f"{cfg.train.env}: success rate {result['success_rate']:.3f} over {args.episodes} "
        f"episodes (checkpoint of epoch {result['epoch']})"
    )
    store.close()
    return 0


def _eval_gymnasium(args, run, cfg, env_options, trainer, state, store, physics: str) -> int:
    """The run's deterministic policy in gymnasium-robotics' env (``envs.reference``)."""
    from envs import reference
    from jaxher.train import host_policy

    result = reference.evaluate_policy(
        host_policy(trainer, state),
        cfg.train.env,
        episodes=args.episodes,
        seed=args.seed,
        physics=physics,
    )
    result = {"epoch": int(state.epoch), "run_env_options": env_options, **result}
    with open(os.path.join(run.path, f"eval-gymnasium-{physics}.json"), "w") as f:
        json.dump(result, f, indent=2)
    print(
        f"{result['reference']} (gymnasium-robotics, {physics} physics): success rate "
        f"{result['success_rate']:.3f} over {args.episodes} episodes (checkpoint of epoch "
        f"{result['epoch']})"
    )
    store.close()
    return 0


def _list(_: argparse.Namespace) -> int:
    import envs
    from jaxher import samplers

    print("envs:")
    for name in envs.registered():
        print(f"  {name:28s} {envs.spec(name).description}")
    print("samplers:")
    for name in samplers.registered():
        print(f"  {name}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``jaxher`` console script."""
    args = _parser().parse_args(argv)
    command = {"train": _train, "eval": _eval, "list": _list}[args.command]
    return command(args)


if __name__ == "__main__":
    sys.exit(main())
