"""The training driver: seeds in one compiled program, checkpoints, budgets, metrics, callbacks.

    plan = jaxher.presets.resolve("FetchPush", seeds=3)
    result = jaxher.runner.start(plan, "runs/push", target=0.95, time_budget=600)
    result = jaxher.runner.resume("runs/push", epochs=80)        # continue, or extend

``jaxher train``, ``jaxher reproduce`` and the training benchmarks are thin layers over
:func:`start` and :func:`resume`. One run:

1. builds the env and the :class:`~jaxher.train.Trainer` of the plan (everything validated,
   nothing compiled yet), and checks the run directory and the original env's install;
2. on MuJoCo Warp, launches a reset and a step once, timed apart: Warp builds its kernels at
   their first launch, which XLA's compile does not reach;
3. compiles the epoch program of all seeds ahead of time (timed apart), then writes
   ``config.json``: a program that fails to compile leaves no run behind;
4. trains epoch by epoch, each epoch one call of the program: metrics per epoch and seed
   (``metrics.csv``, ``metrics.jsonl``, TensorBoard), callbacks, a checkpoint every
   ``checkpoint_every`` epochs and at the end, and ``summary.json`` after every epoch;
5. stops at the last epoch, at ``target`` median test success, when ``time_budget``
   seconds of training are spent, when a callback says so, at Ctrl-C or SIGTERM (both: the
   epoch in flight finishes and is saved; a second signal aborts at once, the last
   committed checkpoint intact), or at a non-finite loss (nothing saved from that epoch);
6. optionally scores each seed's final policy in the original env (gymnasium-robotics',
   panda-gym's).

Seeds. Seed ``s`` trains from ``jax.random.key(s)``: ``k_init, k_run = split(key)``, epoch
``e`` gets ``fold_in(k_run, e)`` (:func:`seed_keys`), so a seed's run is the same alone or
beside others, and a resumed run is the uninterrupted one (keys are not state). The seeds
are ``vmap``-ped in one program, or ``lax.map``-ped where the env batching is ``"map"``
(MJX on a CPU, where a vmapped MJX program compiles for many minutes); one seed runs the
plain program. State and metrics carry a leading seed axis either way.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from jaxher.presets import Plan
from jaxher.rundir import RunDir

__all__ = [
    "STOPS",
    "EpochReport",
    "RunResult",
    "load",
    "over_seeds",
    "resume",
    "score_gymnasium",
    "seed_keys",
    "start",
]

STOPS = ("done", "target", "budget", "callback", "interrupted", "terminated", "nonfinite")
"""Why a run stopped (``RunResult.status``)."""


class EpochReport(NamedTuple):
    """What a callback gets after each epoch (host values)."""

    epoch: int  # epochs done
    epochs: int  # epochs of the plan
    seeds: tuple[int, ...]
    metrics: dict[str, np.ndarray]  # every metric per seed, shape (len(seeds),)
    median: dict[str, float]  # their medians over the seeds
    epoch_s: float  # seconds of this epoch
    train_s: float  # training seconds of the run so far (compiles excluded)
    env_steps_per_seed: float


class RunResult(NamedTuple):
    """The end of one call of :func:`start` / :func:`resume`."""

    path: str  # the run directory
    status: str  # one of STOPS
    epochs_done: int
    summary: dict[str, Any]  # what summary.json holds
    state: Any  # the final TrainState, seed axis first (None after a non-finite loss)
    trainer: Any  # the run's Trainer


Callback = Callable[[EpochReport], Any]
"""Called after each epoch; a truthy return stops the run (after saving it)."""


def seed_keys(seeds: Sequence[int]):
    """``(k_init, k_run)`` of each seed, each of shape ``(len(seeds),)``."""
    import jax
    import jax.numpy as jnp

    keys = jnp.stack([jax.random.key(int(s)) for s in seeds])
    return jax.vmap(jax.random.split, out_axes=1)(keys)


def epoch_keys(k_run, epoch: int):
    """Every seed's key of epoch ``epoch`` (0-based): ``fold_in(k_run, epoch)``."""
    import jax

    return jax.vmap(jax.random.fold_in, in_axes=(0, None))(k_run, epoch)


def over_seeds(fn: Callable, n: int, batching: str) -> Callable:
    """``fn`` of one seed as a function of ``n`` seeds' stacked arguments and results.

    ``batching`` ``"vmap"`` vmaps the seeds, ``"map"`` runs them one after the other in one
    program (``lax.map``); a single seed runs ``fn`` itself, its results given a seed axis.
    """
    import jax

    if n == 1:
        add = lambda x: x[None]
        return lambda *args: jax.tree.map(add, fn(*jax.tree.map(lambda x: x[0], args)))
    if batching == "vmap":
        return jax.vmap(fn)
    return lambda *args: jax.lax.map(lambda xs: fn(*xs), args)


def _median(values: np.ndarray) -> float:
    return float(np.median(np.asarray(values, dtype=float)))


class _Stop:
    """The first SIGINT or SIGTERM asks to stop after the epoch in flight; a second aborts."""

    def __init__(self, log):
        self.signal: int | None = None
        self._log = log
        self._previous: dict[int, Any] = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread (e.g. a notebook's worker): no handlers
                break
        return self

    def _handle(self, signum, frame):
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signum
        name = "interrupt" if signum == signal.SIGINT else "SIGTERM"
        self._log(f"jaxher: {name} received; saving after this epoch (again: abort now)")

    def __exit__(self, *exc):
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        return False


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _first_launch(env, worlds: int, options: dict) -> float:
    """Seconds of a first batched ``reset`` and env ``step`` of ``worlds`` worlds: MuJoCo
    Warp builds its kernels (or loads them from its kernel cache) at their first launch."""
    import jax
    import jax.numpy as jnp

    keys = jax.random.split(jax.random.key(0), worlds)
    t0 = time.perf_counter()
    state = jax.jit(jax.vmap(env.reset), compiler_options=options)(keys)
    actions = jnp.zeros((worlds, env.action_size))
    jax.block_until_ready(jax.jit(jax.vmap(env.step), compiler_options=options)(state, actions))
    return time.perf_counter() - t0


def _seed_shardings(trainer) -> Any:
    """The state's shardings with a leading (unsplit) seed axis; None on one device."""
    if trainer.shardings is None:
        return None
    import jax

    P = jax.sharding.PartitionSpec
    return jax.tree.map(
        lambda s: jax.sharding.NamedSharding(s.mesh, P(None, *s.spec)), trainer.shardings
    )


class _Program(NamedTuple):
    init: Callable  # k_init -> state (seed axis first)
    epoch: Callable  # (state, keys) -> (state, metrics), donating the state
    template: Any  # abstract state, with shardings on several devices


def _program(trainer, n: int, options: dict, k_init) -> _Program:
    import jax

    batching = trainer.derived.batching
    shardings = _seed_shardings(trainer)
    init = jax.jit(
        over_seeds(trainer.init, n, batching), out_shardings=shardings, compiler_options=options
    )
    epoch = jax.jit(
        over_seeds(trainer.run_epoch, n, batching), donate_argnums=0, compiler_options=options
    )
    template = jax.eval_shape(init, k_init)
    if shardings is not None:
        template = jax.tree.map(
            lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), template, shardings
        )
    return _Program(init, epoch, template)


def _build(plan: Plan, devices: Any):
    import envs
    from jaxher.train import make_train

    env = envs.make(plan.config.train.env, **plan.env_options)
    return make_train(plan.config, env, devices=devices)


def _gymnasium_physics(plan: Plan) -> tuple[str, ...]:
    """The reference physics, and the run's own preset when it trained on another."""
    physics = plan.env_options.get("physics", "reference")
    return ("reference",) if physics == "reference" else ("reference", physics)


def _check_gymnasium(plan: Plan, episodes: int) -> None:
    """Before anything compiles: the run's env has an original that imports."""
    if episodes < 0:
        raise ValueError(f"gymnasium_eval must be >= 0 episodes, got {episodes}")
    if not episodes:
        return
    import jax

    if jax.process_count() > 1:
        raise ValueError(
            "gymnasium_eval scores the policies on one host; after a multi-process run use "
            "jaxher eval RUN_DIR --gymnasium"
        )
    from envs import reference

    name = plan.config.train.env
    for physics in _gymnasium_physics(plan):
        reference.check(name, physics)
    try:
        reference.require(name)
    except ImportError as err:
        raise ValueError(
            f"gymnasium_eval needs {reference.source(name)}'s envs, which do not import here "
            f"({err})"
        ) from None


def score_gymnasium(
    trainer,
    state,
    plan: Plan,
    episodes: int,
    seed: int = 12345,
    physics: Sequence[str] | None = None,
    log=None,
) -> dict[str, Any]:
    """Each seed's deterministic policy in the original env on the host (gymnasium-robotics'
    on C MuJoCo, panda-gym's on PyBullet), under the ``physics`` presets of the port applied
    to its model (default: the reference physics, and the run's own preset if it trained on
    another).

    Returns:
      ``{"episodes", "reference_id", "epoch", "physics": {name: {"success_per_seed",
      "median"}}}``.
    """
    import jax

    from envs import reference
    from jaxher.train import host_policy

    name = plan.config.train.env
    slim = state._replace(buffer=None, sampler=None)  # the policy reads neither
    out = {
        "episodes": episodes,
        "reference_id": reference.reference_id(name),
        "source": reference.source(name),
        "epoch": int(np.asarray(state.epoch)[0]),
        "physics": {},
    }
    for preset in physics or _gymnasium_physics(plan):
        rates = []
        for i in range(len(plan.seeds)):
            one = jax.tree.map(lambda x, i=i: x[i], slim)
            res = reference.evaluate_policy(
                host_policy(trainer, one), name, episodes=episodes, seed=seed, physics=preset
            )
            rates.append(float(res["success_rate"]))
        out["physics"][preset] = {"success_per_seed": rates, "median": _median(rates)}
        if log:
            log(
                f"  {out['source']} {out['reference_id']}, {preset} physics: success "
                f"{_median(rates):.3f} (median; seeds {', '.join(f'{r:.2f}' for r in rates)})"
            )
    return out


def _host(metrics: dict) -> dict[str, np.ndarray]:
    import jax

    return {k: np.asarray(v) for k, v in jax.device_get(metrics).items()}


def _value(x: Any) -> Any:
    x = x.item() if hasattr(x, "item") else x
    return int(x) if isinstance(x, bool) else x


def _epoch_line(report: EpochReport) -> str:
    med, n = report.median, len(report.seeds)
    per_seed = report.metrics["test_success_rate"]
    seeds = f" (median of {n}: {' '.join(f'{v:.2f}' for v in per_seed)})" if n > 1 else ""
    return (
        f"epoch {report.epoch:4d}/{report.epochs}  test success "
        f"{med['test_success_rate']:.3f}{seeds}  train success {med['train_success_rate']:.3f}"
        f"  critic {med['critic_loss']:.4f}  env steps {report.env_steps_per_seed:,.0f}"
        f"  {report.epoch_s:.2f} s"
    )


def _reached(epochs: list[dict], target: float | None) -> dict | None:
    """The first epoch whose median test success reached ``target``."""
    if target is None:
        return None
    for e in epochs:
        if e["median"]["test_success_rate"] >= target:
            return {
                "target": target,
                "epoch": e["epoch"],
                "train_s": e["train_s"],
                "env_steps_per_seed": e["env_steps_per_seed"],
            }
    return None


def _device() -> dict[str, str]:
    import jax

    d = jax.devices()[0]
    return {"backend": jax.default_backend(), "kind": d.device_kind, "count": jax.device_count()}


def _open_writers(run: RunDir, seeds, prior: list[dict]):
    """TensorBoard writers of every seed (and the median), rebuilt from ``metrics.jsonl``: a
    resumed run's events are exactly its kept epochs', never the replayed epochs twice."""
    import shutil

    from tensorboardX import SummaryWriter

    shutil.rmtree(run.tb_dir, ignore_errors=True)
    names = [f"seed-{s}" for s in seeds] + (["median"] if len(seeds) > 1 else [])
    writers = {name: SummaryWriter(os.path.join(run.tb_dir, name)) for name in names}
    for line in prior:
        metrics = {k: np.asarray(v) for k, v in line["per_seed"].items()}
        _record_tb(writers, seeds, metrics, line["median"], int(line["env_steps_per_seed"]))
    return writers


def _record_tb(writers: dict, seeds, metrics: dict, median: dict, step: int) -> None:
    for i, s in enumerate(seeds):
        w = writers[f"seed-{s}"]
        for k, v in metrics.items():
            w.add_scalar(k, float(v[i]), step)
        w.flush()
    if "median" in writers:
        for k, v in median.items():
            writers["median"].add_scalar(k, v, step)
        writers["median"].flush()


def start(plan: Plan, run_dir: str | os.PathLike, **options: Any) -> RunResult:
    """Trains ``plan`` in a new run directory (fresh or empty).

    Args:
      plan: the resolved run (:func:`jaxher.presets.resolve`).
      run_dir: where the run is written (see :mod:`jaxher.rundir`).
      **options: as :func:`resume`'s (``time_budget``, ``target``, ``checkpoint_every``,
        ``gymnasium_eval``, ``callbacks``, ``devices``, ``progress``, ``log``,
        ``handle_signals``).

    Raises:
      ValueError: for a run directory that holds a run or other files, or that cannot be
        written, and for anything :func:`jaxher.train.make_train` rejects; all before any
        compile.
    """
    run = RunDir(run_dir)
    if run.exists():
        raise ValueError(
            f"{run.path} already holds a run; resume it (jaxher train --resume {run.path}) or "
            "give another directory"
        )
    if os.path.exists(run.path) and not os.path.isdir(run.path):
        raise ValueError(f"run directory {run.path} is a file, not a directory")
    if os.path.isdir(run.path) and os.listdir(run.path):
        raise ValueError(f"run directory {run.path} is not empty and holds no jaxher run")
    run.check_writable()
    if options.get("time_budget") == 0:
        raise ValueError("time_budget 0 trains nothing; a new run must train (resume scores one)")
    return _drive(plan, run, fresh=True, **options)


def read_plan(run_dir: str | os.PathLike) -> Plan:
    """The :class:`~jaxher.presets.Plan` stored in a run directory.

    Raises:
      FileNotFoundError: when the directory holds no run.
      ValueError: naming the file, when its ``config.json`` does not describe a valid plan.
    """
    run = RunDir(run_dir)
    record = run.read_config()
    try:
        return Plan.from_dict(record)
    except (KeyError, TypeError, ValueError) as err:
        what = f"missing {err}" if isinstance(err, KeyError) else str(err)
        raise ValueError(f"{run.config_path} does not describe a jaxher run: {what}") from None


def resume(
    run_dir: str | os.PathLike,
    *,
    epochs: int | None = None,
    time_budget: float | None = None,
    target: float | None = None,
    checkpoint_every: int = 5,
    gymnasium_eval: int = 0,
    callbacks: Sequence[Callback] = (),
    devices: Any = None,
    progress: bool = False,
    log: Callable[[str], None] | None = print,
    handle_signals: bool = True,
    score_unfinished: bool = True,
) -> RunResult:
    """Continues the run in ``run_dir`` from its newest checkpoint (or from the start, when
    it stopped before its first checkpoint): the same result as an uninterrupted run.

    Args:
      run_dir: a run directory written by :func:`start`.
      epochs: the run's epochs in all, to extend (or shorten) it; stored with the run.
      time_budget: stop after the epoch that takes this call's training past so many
        seconds (compile and first launch excluded).
      target: stop once the median over the seeds of the test success rate reaches it.
      checkpoint_every: epochs between checkpoints (the last epoch is always saved).
      gymnasium_eval: episodes a seed in the original env after training (gymnasium-robotics',
        panda-gym's; 0: off).
      callbacks: called with an :class:`EpochReport` after each epoch; a truthy return stops.
      devices: where the shards run (``make_train``'s ``devices``; default 1 device).
      progress: a tqdm progress bar.
      log: where the run's lines go (None: silent); warnings go to stderr.
      handle_signals: catch SIGINT / SIGTERM to save and stop (main thread only).
      score_unfinished: with ``gymnasium_eval``, also score a call that stopped early
        (budget, callback, signal); False scores only a finished run (done or at target).

    Returns:
      A :class:`RunResult`.
    """
    run = RunDir(run_dir)
    plan = read_plan(run_dir)
    if epochs is not None:
        plan = plan.with_epochs(epochs)
    return _drive(
        plan,
        run,
        fresh=False,
        time_budget=time_budget,
        target=target,
        checkpoint_every=checkpoint_every,
        gymnasium_eval=gymnasium_eval,
        callbacks=callbacks,
        devices=devices,
        progress=progress,
        log=log,
        handle_signals=handle_signals,
        score_unfinished=score_unfinished,
    )


def _saved(state: Any) -> Any:
    """The pytree a checkpoint holds for ``state`` (:func:`jaxher.train.to_checkpoint`)."""
    from jaxher.train import to_checkpoint

    return to_checkpoint(state)


def _unsaved(saved: Any) -> Any:
    from jaxher.train import from_checkpoint

    return from_checkpoint(saved)


def load(run_dir: str | os.PathLike, *, devices: Any = None, on_skip=_stderr):
    """``(plan, trainer, state)`` of a run's newest intact checkpoint (seed axis first);
    newer damaged ones are named through ``on_skip`` and left as they are.

    Raises:
      FileNotFoundError: when the directory holds no run or no checkpoint.
      jaxher.checkpoint.CheckpointError: when no checkpoint is intact.
    """
    import jax

    from jaxher import xla
    from jaxher.checkpoint import CheckpointStore

    plan = read_plan(run_dir)
    trainer = _build(plan, devices)
    k_init, _ = seed_keys(plan.seeds)
    program = _program(
        trainer, len(plan.seeds), xla.compiler_options(jax.default_backend()), k_init
    )
    store = CheckpointStore(RunDir(run_dir).checkpoint_dir)
    try:
        _, state = store.restore_newest(_saved(program.template), on_skip=on_skip)
    finally:
        store.close()
    return plan, trainer, _unsaved(state)


def _check_options(time_budget, target, checkpoint_every, plan: Plan) -> None:
    if time_budget is not None and not (
        isinstance(time_budget, int | float) and time_budget >= 0 and math.isfinite(time_budget)
    ):
        raise ValueError(f"time_budget must be a number of seconds >= 0, got {time_budget!r}")
    if target is not None and not (isinstance(target, int | float) and 0 <= target <= 1):
        raise ValueError(f"target must be a success rate in [0, 1], got {target!r}")
    if not isinstance(checkpoint_every, int) or checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be an int >= 1, got {checkpoint_every!r}")


_WARP_WORDS = {
    "off": "atomics in any order, so a seed's run is not repeated bit for bit "
    "(--warp-deterministic run-to-run: docs/reproducibility.md)",
    "run-to-run": "warp-lang's deterministic atomics, run-to-run (one GPU model)",
    "gpu-to-gpu": "warp-lang's deterministic atomics, gpu-to-gpu (across GPU models)",
}


def _warp_determinism(env) -> str | None:
    """The process's MuJoCo Warp determinism where ``env`` steps on Warp, else None."""
    if getattr(env, "backend", None) != "warp":
        return None
    from envs import impl

    return impl.warp_determinism()


def _drive(
    plan: Plan,
    run: RunDir,
    *,
    fresh: bool,
    time_budget: float | None = None,
    target: float | None = None,
    checkpoint_every: int = 5,
    gymnasium_eval: int = 0,
    callbacks: Sequence[Callback] = (),
    devices: Any = None,
    progress: bool = False,
    log: Callable[[str], None] | None = print,
    handle_signals: bool = True,
    score_unfinished: bool = True,
) -> RunResult:
    import jax

    from jaxher import xla
    from jaxher.checkpoint import CheckpointStore

    _check_options(time_budget, target, checkpoint_every, plan)
    _check_gymnasium(plan, gymnasium_eval)
    main = jax.process_index() == 0  # several processes: the first one writes the files
    say = (log or (lambda _: None)) if main else (lambda _: None)
    warn = _stderr if main else (lambda _: None)
    trainer = _build(plan, devices)
    cfg, n = plan.config, len(plan.seeds)
    backend = jax.default_backend()
    options = xla.compiler_options(backend)
    k_init, k_run = seed_keys(plan.seeds)
    program = _program(trainer, n, options, k_init)

    warp_mode = _warp_determinism(trainer.env)
    say(f"jaxher train: {plan.describe(trainer.derived)}")
    say(f"  run directory {run.path}; XLA: {xla.describe(options)}")
    if warp_mode is not None:
        say(f"  MuJoCo Warp: {_WARP_WORDS[warp_mode]}")
    store, skipped = None, []
    start_epoch, prior_epochs = 0, []
    if not fresh:
        store = CheckpointStore(run.checkpoint_dir)
        if store.latest_step() is not None:
            try:
                _, state = store.restore_newest(_saved(program.template), on_skip=warn)
            except Exception:
                store.close()
                raise
            state = _unsaved(state)
            skipped = store.skipped
            start_epoch = int(np.asarray(state.epoch).reshape(-1)[0])
            say(f"  resumed at epoch {start_epoch} from {store.directory} (digest verified)")
        else:  # stopped before its first checkpoint: epoch 0 is the seeds' fresh state
            state = program.init(k_init)
            say("  no checkpoint yet: starting again from epoch 0")
        # every process reads them (the stop decisions below must agree); only one writes
        prior_epochs = [e for e in run.read_epochs() if int(e["epoch"]) <= start_epoch]
    else:
        state = program.init(k_init)
    summary = (run.read_summary() if not fresh else None) or {}
    summary.update(plan=plan.to_dict(), seeds=list(plan.seeds), epochs=cfg.train.epochs)
    summary.setdefault("device", _device())  # where the run started; each call's is below
    summary.setdefault("invocations", [])

    reached = _reached(prior_epochs, target) if prior_epochs else None
    train_now = start_epoch < cfg.train.epochs and time_budget != 0 and reached is None
    if reached:
        idle_status = "target"
    elif start_epoch >= cfg.train.epochs:
        idle_status = "done"
    else:
        idle_status = "budget"  # a call that trains nothing (time_budget 0)
    if not train_now and not gymnasium_eval:
        why = f"target {target} reached at epoch {reached['epoch']}" if reached else "none trained"
        say(f"  nothing to do: {start_epoch} of {cfg.train.epochs} epochs done, {why}")
        if store is not None:
            store.close()
        return RunResult(run.path, idle_status, start_epoch, {**summary, "status": idle_status},
                         state, trainer)  # fmt: skip
    if train_now and main and not fresh:  # this call goes on from start_epoch: tidy up to it
        for step in skipped:
            store.quarantine(step)
        run.truncate_metrics(start_epoch)
        run.write_config({**run.read_config(), **plan.to_dict()})  # e.g. extended epochs

    first_launch_s = compile_s = None
    if train_now:
        env, launch = trainer.env, None
        if warp_mode is not None:  # the env steps on MuJoCo Warp
            from concurrent.futures import ThreadPoolExecutor

            from jaxher.config import largest_env_batch

            # Warp builds its kernels at their first launch, XLA the epoch program at its
            # compile: both mostly wait on compilers that release the GIL, so side by side
            pool = ThreadPoolExecutor(1, thread_name_prefix="jaxher-warp-launch")
            launch = pool.submit(_first_launch, env, n * largest_env_batch(cfg.train), options)
            pool.shutdown(wait=False)
        t0 = time.perf_counter()
        compiled = program.epoch.lower(state, epoch_keys(k_run, start_epoch)).compile()
        compile_s = time.perf_counter() - t0
        if launch is not None:
            first_launch_s = launch.result()  # re-raises the launch's error, if any
            waited = time.perf_counter() - t0
            say(
                f"  MuJoCo Warp's first launch (kernels built or loaded) {first_launch_s:.1f} s "
                f"beside the compile: {waited:.1f} s for both"
            )
        say(f"  compiled one epoch of {n} seed(s) in {compile_s:.1f} s")
    if fresh and main:
        record = {
            **plan.to_dict(),
            "backend": backend,
            "xla_options": options,
            "warp_determinism": warp_mode,
            "versions": _versions(),
        }
        run.write_config(record)
    if store is None:
        store = CheckpointStore(run.checkpoint_dir)

    invocation = {
        "start_epoch": start_epoch,
        "end_epoch": start_epoch,
        "compile_s": compile_s,
        "first_launch_s": first_launch_s,
        "warp_determinism": warp_mode,
        "train_s": 0.0,
        "status": None,
        "device": _device(),
    }
    summary["invocations"].append(invocation)
    train_s = prior_epochs[-1]["train_s"] if prior_epochs else 0.0
    epochs_seen = list(prior_epochs)
    writers = _open_writers(run, plan.seeds, prior_epochs) if main and train_now else {}
    bar = None
    if progress and main:
        from tqdm import tqdm

        bar = tqdm(total=cfg.train.epochs, initial=start_epoch, unit="epoch", dynamic_ncols=True)
    status = "done" if train_now else idle_status
    done, last_saved = start_epoch, start_epoch if not fresh else None
    if not fresh and store.latest_step() is None:
        last_saved = None
    warned: set[str] = set()
    stopper = _Stop(warn) if handle_signals else None
    try:
        if stopper:
            stopper.__enter__()
        for epoch in range(start_epoch, cfg.train.epochs if train_now else start_epoch):
            t0 = time.perf_counter()
            new_state, metrics = compiled(state, epoch_keys(k_run, epoch))
            metrics = _host(metrics)
            epoch_s = time.perf_counter() - t0
            if (
                bool(metrics["nonfinite_loss"].any())
                or not np.isfinite(metrics["critic_loss"]).all()
            ):
                bad = [s for s, x in zip(plan.seeds, metrics["critic_loss"], strict=True)
                       if not np.isfinite(x)] or list(plan.seeds)  # fmt: skip
                where = (
                    f"the last good checkpoint is epoch {last_saved} in {store.directory}"
                    if last_saved
                    else "no checkpoint was saved yet (a resume starts again from epoch 0)"
                )
                warn(
                    f"jaxher: non-finite loss in epoch {epoch + 1} (seed(s) {bad}); stopping. "
                    f"That epoch's state was not saved; {where}"
                )
                status, state = "nonfinite", None
                break
            state = new_state
            done = epoch + 1
            train_s += epoch_s
            invocation["train_s"] += epoch_s
            median = {k: _median(v) for k, v in metrics.items()}
            env_steps = float(metrics["env_steps"][0])
            report = EpochReport(
                done, cfg.train.epochs, plan.seeds, metrics, median, epoch_s, train_s, env_steps
            )
            _warnings(metrics, done, plan, warned, warn)
            line = {
                "epoch": done,
                "env_steps_per_seed": env_steps,
                "epoch_s": epoch_s,
                "train_s": train_s,
                "seeds": list(plan.seeds),
                "median": median,
                "per_seed": {k: [_value(x) for x in v] for k, v in metrics.items()},
            }
            epochs_seen.append(line)
            if main:
                rows = [
                    {
                        "epoch": done,
                        "seed": s,
                        **{k: _value(v[i]) for k, v in metrics.items() if k != "epoch"},
                        "epoch_s": round(epoch_s, 4),
                        "train_s": round(train_s, 4),
                    }
                    for i, s in enumerate(plan.seeds)
                ]
                run.append_epoch(rows, line)
                _record_tb(writers, plan.seeds, metrics, median, int(env_steps))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(test=f"{median['test_success_rate']:.2f}")
                bar.write(_epoch_line(report))
            else:
                say(_epoch_line(report))
            stop_now = None
            if any([bool(cb(report)) for cb in callbacks]):  # every callback sees the epoch
                stop_now = "callback"
            elif target is not None and median["test_success_rate"] >= target:
                stop_now = "target"
            elif time_budget is not None and invocation["train_s"] >= time_budget:
                stop_now = "budget"
            if stopper is not None and stopper.signal is not None:
                stop_now = "interrupted" if stopper.signal == signal.SIGINT else "terminated"
            if jax.process_count() > 1:  # every process saves and stops as process 0 does
                stop_now = _agree(stop_now)
            last = done == cfg.train.epochs or stop_now is not None
            if done % checkpoint_every == 0 or last:
                store.save(done, _saved(state))
                last_saved = done
            invocation.update(end_epoch=done)
            if main:
                summary.update(_summary_now(epochs_seen, done, target, train_s, "running"))
                run.write_summary(summary)
            if stop_now is not None:
                status = stop_now
                break
    finally:
        if stopper:
            stopper.__exit__(None, None, None)
        if bar is not None:
            bar.close()
        for w in writers.values():
            w.close()
    store.close()
    invocation["status"] = status
    summary.update(_summary_now(epochs_seen, done, target, train_s, status))
    if status in ("interrupted", "terminated") and train_now:
        warn(f"jaxher: stopped after epoch {done}; continue with: jaxher train --resume {run.path}")
    if gymnasium_eval and state is not None and (score_unfinished or status in ("done", "target")):
        scored = score_gymnasium(trainer, state, plan, gymnasium_eval, log=say)
        summary["gymnasium"] = scored  # the newest; every call's scores in gymnasium_evals
        summary.setdefault("gymnasium_evals", []).append(scored)
    if main:
        run.write_summary(summary)
    if status not in ("nonfinite",) and main and epochs_seen:
        fin = summary["final"]
        say(
            f"{status}: median test success {fin['median']:.3f} after {done} epochs "
            f"({train_s:.1f} s of training); metrics in {run.metrics_path}"
        )
    return RunResult(run.path, status, done, summary, state, trainer)


def _agree(stop: str | None) -> str | None:
    """Process 0's stop decision, on every process (their clocks and signals may differ)."""
    from jax.experimental import multihost_utils

    code = STOPS.index(stop) if stop is not None else -1
    code = int(multihost_utils.broadcast_one_to_all(np.int32(code)))
    return None if code < 0 else STOPS[code]


def _versions() -> dict[str, str]:
    from jaxher.rundir import versions

    return versions()


def _summary_now(epochs: list[dict], done: int, target, train_s: float, status: str) -> dict:
    out: dict[str, Any] = {"status": status, "epochs_done": done, "train_s": train_s}
    if epochs:
        last = epochs[-1]
        out["final"] = {
            "epoch": last["epoch"],
            "test_success_rate": last["per_seed"]["test_success_rate"],
            "median": last["median"]["test_success_rate"],
            "env_steps_per_seed": last["env_steps_per_seed"],
        }
    if target is not None:
        out["target"] = target
        out["reached_target"] = _reached(epochs, target)
    return out


def _warnings(metrics: dict, epoch: int, plan: Plan, warned: set, warn) -> None:
    """Warp buffer overflows (every epoch they happen) and an uncertified low-rank k-DPP (once)."""
    count = int(metrics["physics_overflow"].sum())
    if count:
        warn(
            f"jaxher: MuJoCo Warp overflowed its contact / constraint buffers in {count} training "
            f"episodes of epoch {epoch} (kept out of the replay buffer); raise the env option "
            f"naconmax (now {plan.env_options.get('naconmax')}) or njmax"
        )
    certificate = metrics.get("sampler_dpp_certificate")
    if certificate is None or "certificate" in warned or float(np.max(certificate)) <= 1:
        return
    warned.add("certificate")
    from jaxher.samplers.dtgsh import DTGSHConfig

    options = dict(plan.config.train.sampler_options)
    rank = options.get("rank", DTGSHConfig.rank)
    m = options.get("num_candidates", DTGSHConfig.num_candidates)
    warn(
        f"jaxher: dtgsh's low-rank k-DPP is not exact on this run's goals in epoch {epoch}: "
        f"trace(E) / floor = {float(np.max(certificate)):.3g} > 1 at rank {rank} (its Nystrom "
        f"kernel is off by that many floors); raise the sampler option 'rank' (at most "
        f"num_candidates = {m}) in train.sampler_options, or use kernel 'exact'"
    )
