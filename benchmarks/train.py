"""Training benchmark: success against env steps and wall-clock, and the loop's overhead.

    python benchmarks/train.py --env PointReach                    # CPU-sized defaults
    PYTHONPATH=. python benchmarks/train.py --env FetchReach --seeds 3 --target 0.95

One run on the default JAX device:

1. builds the run exactly as ``jaxher train`` would (the backend's defaults, then
   ``--set`` overrides), with ``--seeds`` seeds vmapped in one program;
2. compiles one epoch ahead of time (compile time reported apart; on MuJoCo Warp, the first
   launch of its kernels too, which the compile does not reach);
3. trains epoch by epoch, recording test success against env steps and against training
   wall-clock, and the time to reach ``--target`` median success;
4. times the pieces of a cycle on their own on the final state — the rollout of
   ``num_envs`` envs, the cycle's gradient steps (sampler batch + DDPG update), the
   evaluation episodes — so that ``epoch time / sum of the pieces`` shows the overhead of
   composing them inside one jitted epoch.

``--sampler her,dtgsh`` trains each sampler in turn in the same process, with the same
seeds, and puts them side by side. ``--resume DIR`` lets one run span several invocations
(a run longer than one 10-minute call of the device tool): each invocation continues the
run saved in ``DIR/<sampler>`` (the vmapped state as an orbax checkpoint, the curve so far)
and saves it again when its ``--time-budget`` is spent; the curve's seconds are training
seconds summed over the invocations, and every invocation's compile is listed apart
(``--compile-cache DIR`` turns the later ones into cache loads). ``--time-budget 0`` with
``--gymnasium-eval N`` trains nothing: it scores the saved run's policies in
gymnasium-robotics' env, without the epoch program's compile. Writes
``benchmarks/results/train-<env>-<samplers>-<device>.json`` / ``.md`` and a plot ``.png``
(success vs env steps and vs seconds) when matplotlib is available.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="PointReach")
    p.add_argument(
        "--sampler",
        default="her",
        help="sampler name, or several comma-separated to compare them in one run",
    )
    p.add_argument("--seeds", type=int, default=1, help="seeds vmapped in one program")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--target", type=float, default=0.9, help="median test success to time")
    _common.add_override_arguments(p)
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    _common.add_tag_argument(p)
    p.add_argument(
        "--no-pieces",
        action="store_true",
        help="skip the standalone timings of the cycle's pieces (saves their compiles)",
    )
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="stop training after this many seconds of wall-clock (of this invocation's "
        "epochs); 0 with --resume and --gymnasium-eval: train nothing, score the saved run",
    )
    p.add_argument(
        "--resume",
        metavar="DIR",
        default=None,
        help="continue the run saved in DIR/<sampler> (if any) and save it there at the end, "
        "so that one run spans several invocations (calls of the device tool on one machine)",
    )
    p.add_argument(
        "--compile-cache",
        metavar="DIR",
        default=None,
        help="persistent XLA cache (default: none, so compile times are true compiles); with "
        "--resume, a later invocation then loads the epoch program instead of compiling it",
    )
    p.add_argument(
        "--beside",
        metavar="TEXT",
        default=None,
        help="what else ran on the device during this invocation (recorded with it: its "
        "seconds are then shared, not comparable with a run that had the device alone)",
    )
    p.add_argument(
        "--gymnasium-eval",
        type=int,
        default=0,
        metavar="EPISODES",
        help="after training, score each seed's policy over EPISODES episodes in "
        "gymnasium-robotics' own env (C MuJoCo on the CPU, envs.reference); 0: off",
    )
    p.add_argument(
        "--no-plot",
        action="store_true",
        help="write no .png (a device call returns 8 files at most; --plot-only draws it later)",
    )
    p.add_argument(
        "--plot-only",
        metavar="FILE.json",
        default=None,
        help="no training: draw the .png of an earlier run's results file beside it",
    )
    p.add_argument(
        "--gymnasium-physics",
        default="reference,fast",
        metavar="P[,P...]",
        help="physics presets of the port applied to the reference model for "
        "--gymnasium-eval (default reference,fast: a task-level check of the fast preset)",
    )
    args = p.parse_args(argv)
    _common.check_tag(p, args.tag)
    if args.gymnasium_eval < 0:
        p.error(f"--gymnasium-eval must be >= 0, got {args.gymnasium_eval}")
    if args.time_budget is not None and args.time_budget < 0:
        p.error(f"--time-budget must be >= 0 seconds, got {args.time_budget}")
    if args.time_budget == 0 and not (args.resume and args.gymnasium_eval):
        p.error(
            "--time-budget 0 trains nothing: it scores a saved run, so it needs --resume DIR "
            f"and --gymnasium-eval EPISODES > 0 (got --resume {args.resume}, "
            f"--gymnasium-eval {args.gymnasium_eval})"
        )
    args.gymnasium_physics = tuple(args.gymnasium_physics.split(","))
    if args.gymnasium_eval:
        from envs import reference

        try:  # before anything is compiled
            for physics in args.gymnasium_physics:
                reference.check(args.env, physics)
        except ValueError as err:
            p.error(str(err))
        try:  # or the run's evaluation fails after all its training (2026-12-21, H200)
            reference.require()
        except ImportError as err:
            p.error(
                f"--gymnasium-eval {args.gymnasium_eval} needs gymnasium-robotics' envs, which do "
                f"not import here ({err}); install gymnasium-robotics with its dependencies (on "
                "the device, benchmarks/pack_wheels.py ships them with the Warp wheels)"
            )
    return args


def _gymnasium_eval(args, trainer, state, n_seeds: int) -> dict:
    """Each seed's deterministic policy in gymnasium-robotics' env, per physics preset."""
    import jax
    import numpy as np

    from envs import reference
    from jaxher.train import host_policy

    gym_id = reference.reference_id(args.env)
    out = {"episodes": args.gymnasium_eval, "gym_id": gym_id, "physics": {}}
    slim = state._replace(buffer=None, sampler=None)  # the policy reads neither: no slicing
    for physics in args.gymnasium_physics:
        t0 = time.perf_counter()
        rates = []
        for i in range(n_seeds):
            res = reference.evaluate_policy(
                host_policy(trainer, jax.tree.map(lambda x, i=i: x[i], slim)),
                args.env,
                episodes=args.gymnasium_eval,
                physics=physics,
            )
            rates.append(res["success_rate"])
        out["physics"][physics] = {
            "success_per_seed": rates,
            "success_median": float(np.median(rates)),
            "seconds": time.perf_counter() - t0,
        }
        print(f"  gymnasium-robotics {gym_id}, {physics} physics: success {rates}")
    return out


def _config(args, backend, sampler):
    fixed = {"train.sampler": sampler}
    if args.epochs is not None:
        fixed["train.epochs"] = args.epochs
    return _common.run_config(args, backend, fixed)


def _pieces(pieces, state, key, n_seeds):
    """Standalone timings of one cycle's rollout, its gradient steps and the evaluation."""
    import jax

    out = {}
    keys = [(state, k) for k in jax.random.split(key, 4)]
    if n_seeds > 1:
        keys = [(state, jax.random.split(k, n_seeds)) for _, k in keys]
    for name, fn in pieces._asdict().items():
        f = jax.jit(jax.vmap(fn) if n_seeds > 1 else fn)
        out[name] = _common.time_call(f, keys, warmup=2, min_repeats=5, budget_s=2.0)
    return out


def _throughput(curve, t_cfg, episode_length, n):
    epoch_s = sorted(r["epoch_s"] for r in curve)[len(curve) // 2]
    rollout_steps = t_cfg.num_envs * episode_length * n
    return {
        "epoch_s_median": epoch_s,
        "env_steps_per_s_in_training": t_cfg.cycles_per_epoch * rollout_steps / epoch_s,
        "grad_steps_per_s_in_training": t_cfg.cycles_per_epoch
        * t_cfg.grad_steps_per_cycle
        * n
        / epoch_s,
    }


def _save(directory: Path, state, record) -> None:
    """The vmapped state as an orbax checkpoint and the record so far, for ``--resume``."""
    import shutil

    from jaxher.checkpoint import CheckpointStore

    directory.mkdir(parents=True, exist_ok=True)
    # The new checkpoint is written beside the old one, which goes once it is committed. A
    # 3-seed Hand state is 20 GB before orbax's compression (the replay buffer: compressed,
    # its empty part costs nothing), so two such runs on a device machine's 64 GB disk may not
    # hold four: where the new one might not fit, the old one goes first.
    if shutil.disk_usage(directory).free < 1.1 * record["state_bytes"]:
        shutil.rmtree(directory / "state", ignore_errors=True)
    store = CheckpointStore(directory / "state", max_to_keep=1)
    store.save(len(record["curve"]), state)
    store.close()
    _save_record(directory, record)


def _save_record(directory: Path, record) -> None:
    import json

    (directory / "record.json").write_text(json.dumps(record, indent=1, default=str))


def _restore(directory: Path, state, record, seeds: int):
    """``(state, record)`` of the run saved in ``directory`` if there is one, else the
    fresh ones; a saved run of another configuration is an error, not a silent restart."""
    import json

    import jax

    from jaxher.checkpoint import CheckpointStore

    path = directory / "record.json"
    if not path.exists():
        return state, record
    saved = json.loads(path.read_text())
    fresh = json.loads(json.dumps(record, default=str))
    for r in (saved, fresh):  # more epochs may extend a run
        r["config"]["train"].pop("epochs", None)
    for key in ("config", "env_options"):
        if saved[key] != fresh[key]:
            raise SystemExit(
                f"--resume {directory.parent}: the saved {saved['sampler']} run has another "
                f"{key} than this one ({saved[key]} vs {fresh[key]}); give another directory"
            )
    if saved["curve"] and len(saved["curve"][-1]["test_success_per_seed"]) != seeds:
        raise SystemExit(f"--resume {directory.parent}: the saved run has other --seeds")
    template = jax.eval_shape(lambda: state)
    # The fresh state goes before the saved one comes: both at once need twice the state's
    # memory (a 3-seed Hand state is 18.9 GiB, 45 % of an H100 35.6 GiB under hand-both).
    for leaf in jax.tree.leaves(state):
        leaf.delete()
    del state
    store = CheckpointStore(directory / "state", max_to_keep=1)
    state = store.restore(template)
    store.close()
    print(f"  resumed at epoch {len(saved['curve'])} from {directory}", flush=True)
    current = {k: record[k] for k in ("config", "state_bytes")}  # the saved run may predate one
    return state, {**saved, **current, "complete": False, "pieces": None}


def _warp_first_launch(env, worlds: int) -> float:
    """Seconds of a first batched ``reset`` and env ``step`` of ``worlds`` worlds on MuJoCo Warp.

    Warp builds its CUDA kernels (or loads them from its kernel cache, ``~/.cache/warp``) at
    their first launch, which XLA's ahead-of-time compile does not reach: on a machine with an
    empty cache that took 83 s of HandManipulateBlockRotateXYZ's first epoch (H200,
    2026-12-21). The figure includes the XLA compiles of the two small programs (seconds).
    """
    import jax
    import jax.numpy as jnp

    keys = jax.random.split(jax.random.key(0), worlds)
    t0 = time.perf_counter()
    state = jax.jit(jax.vmap(env.reset))(keys)
    actions = jnp.zeros((worlds, env.action_size))
    jax.block_until_ready(jax.jit(jax.vmap(env.step))(state, actions))
    return time.perf_counter() - t0


def _run_one(args, backend, sampler, on_epoch=lambda record: None):
    """Trains one sampler (``--seeds`` vmapped) and times its pieces; returns a record.

    ``on_epoch(record)`` gets the record so far (``complete`` False) after every epoch, so
    that a run cut short still leaves its curve behind.
    """
    import dataclasses

    import jax
    import numpy as np

    import envs
    from jaxher import train
    from jaxher.train import make_train

    cfg, env_options = _config(args, backend, sampler)
    env = envs.make(cfg.train.env, **env_options)
    trainer = make_train(cfg, env)
    n = args.seeds
    t_cfg, d = cfg.train, trainer.derived

    seeds = jax.random.split(jax.random.key(0), n)
    k_init, k_run = jax.vmap(jax.random.split, out_axes=1)(seeds)
    state = jax.jit(jax.vmap(trainer.init))(k_init)
    epoch_keys = lambda e: jax.vmap(jax.random.fold_in, in_axes=(0, None))(k_run, e)

    score_only = args.time_budget == 0  # the saved run's policies, no epoch: no compile
    first_launch_s = compile_s = None
    if not score_only:
        # Before the epoch's compile, so that neither the compile time nor the first epoch
        # carries MuJoCo Warp's kernel builds.
        if env.backend == "warp":
            first_launch_s = _warp_first_launch(env, t_cfg.num_envs)
        t0 = time.perf_counter()
        run_epoch = jax.jit(jax.vmap(trainer.run_epoch), donate_argnums=0)
        compiled = run_epoch.lower(state, epoch_keys(0)).compile()
        compile_s = time.perf_counter() - t0
        launch = "" if first_launch_s is None else f" (+ {first_launch_s:.1f} s Warp first launch)"
        print(
            f"{t_cfg.env}/{sampler} on {backend}: {n} seed(s), compile {compile_s:.1f} s{launch}",
            flush=True,
        )

    record = {
        "sampler": sampler,
        "env_options": env_options,
        "config": dataclasses.asdict(cfg),
        "episode_length": d.episode_length,
        "compile_s": compile_s,
        "warp_first_launch_s": first_launch_s,
        "reached_target": None,
        "curve": [],
        "pieces": None,
        "complete": False,
        "invocations": [],
        # The replay buffer is most of it (the reference's capacity: 1e6 transitions a worker).
        "state_bytes": int(sum(x.nbytes for x in jax.tree.leaves(state))),
    }
    saved = Path(args.resume) / sampler if args.resume else None
    if saved is not None:
        state, record = _restore(saved, state, record, n)
    if score_only and not record["curve"]:
        raise SystemExit(
            f"--time-budget 0: {saved} holds no saved {sampler} run to score; train one first"
        )
    if not score_only:  # an invocation is a stretch of training
        record["invocations"].append(
            {
                "start_epoch": len(record["curve"]),
                "compile_s": compile_s,
                "warp_first_launch_s": first_launch_s,
                "beside": args.beside,
            }
        )
    curve, reached = record["curve"], record["reached_target"]
    wall = curve[-1]["wall_s"] if curve else 0.0
    this_call = 0.0
    for e in range(len(curve), len(curve) if score_only else t_cfg.epochs):
        t0 = time.perf_counter()
        state, m = compiled(state, epoch_keys(e))
        m = jax.device_get(m)
        dt = time.perf_counter() - t0
        wall += dt
        this_call += dt
        success = np.asarray(m["test_success_rate"], dtype=float)
        row = {
            "epoch": e + 1,
            "env_steps_per_seed": float(np.asarray(m["env_steps"])[0]),
            "wall_s": wall,
            "epoch_s": dt,
            "test_success_median": float(np.median(success)),
            "test_success_per_seed": success.tolist(),
            "critic_loss_median": float(np.median(m["critic_loss"])),
            # the sampler's checks of its approximations, e.g. dtgsh's low-rank certificate
            **{k: np.asarray(v, float).tolist() for k, v in m.items() if k.startswith("sampler_")},
        }
        curve.append(row)
        print(
            f"  epoch {e + 1:3d}  success median {row['test_success_median']:.3f} "
            f"{[round(v, 2) for v in success.tolist()]}  {dt:.2f} s",
            flush=True,
        )
        if reached is None and row["test_success_median"] >= args.target:
            reached = {
                "epoch": e + 1,
                "wall_s": wall,
                "env_steps_per_seed": row["env_steps_per_seed"],
            }
        record.update(
            reached_target=reached, throughput=_throughput(curve, t_cfg, d.episode_length, n)
        )
        on_epoch(record)
        if args.time_budget is not None and this_call > args.time_budget:
            break
    if not score_only:
        record["invocations"][-1]["memory"] = _common.device_memory()
        if saved is not None:
            _save(saved, state, record)
    if args.gymnasium_eval:
        # A list, kept across --resume: each call's last epoch scored, so a resumed run's file
        # still holds the earlier calls' evaluations.
        record.setdefault("gymnasium_evals", []).append(
            {"epoch": len(curve), **_gymnasium_eval(args, trainer, state, n)}
        )
        if saved is not None:
            _save_record(saved, record)

    throughput = _throughput(curve, t_cfg, d.episode_length, n)
    epoch_s = throughput["epoch_s_median"]
    rollout_steps = t_cfg.num_envs * d.episode_length * n
    pieces = None
    if not (args.no_pieces or score_only):  # a scoring call times nothing
        one = jax.tree.map(lambda x: x[0], state) if n == 1 else state
        pieces = _pieces(train.make_cycle_pieces(cfg, env), one, jax.random.key(1), n)
        cycle_s = pieces["rollout"]["median_s"] + pieces["grad_steps"]["median_s"]
        parts_s = t_cfg.cycles_per_epoch * cycle_s + pieces["evaluate"]["median_s"]
        throughput.update(
            env_steps_per_s_rollout_alone=rollout_steps / pieces["rollout"]["median_s"],
            grad_steps_per_s_alone=t_cfg.grad_steps_per_cycle
            * n
            / pieces["grad_steps"]["median_s"],
            sum_of_pieces_s=parts_s,
            loop_overhead=epoch_s / parts_s - 1.0,
        )
    record.update(pieces=pieces, throughput=throughput, complete=True)
    return record


def _markdown(args, payload, runs):
    t = runs[0]["config"]["train"]
    rows = []
    for r in runs:
        fin, tp, hit = r["curve"][-1], r["throughput"], r["reached_target"]
        rows.append(
            [
                r["sampler"] + ("" if r.get("complete", True) else " (partial)"),
                f"{r['compile_s']:.1f} s"
                + (
                    f" + {r['warp_first_launch_s']:.1f} s Warp first launch"
                    if r.get("warp_first_launch_s") is not None
                    else ""
                ),
                f"{fin['test_success_median']:.3f} (epoch {fin['epoch']}, {fin['wall_s']:.1f} s)",
                f"{hit['wall_s']:.1f} s / epoch {hit['epoch']} / {hit['env_steps_per_seed']:.0f}"
                if hit
                else "not reached",
                _common.fmt_time(tp["epoch_s_median"]),
                f"{tp['env_steps_per_s_in_training']:,.0f}",
                f"{tp['env_steps_per_s_rollout_alone']:,.0f}" if r["pieces"] else "-",
                f"{tp['grad_steps_per_s_in_training']:,.1f}",
                f"{tp['grad_steps_per_s_alone']:,.1f}" if r["pieces"] else "-",
                f"{100 * tp['loop_overhead']:.1f} %" if "loop_overhead" in tp else "-",
            ]
        )
    return "\n".join(
        [
            f"# Training benchmark: {args.env} on {payload['device']['device_kind']}",
            "",
            f"Command: `{payload['command']}`  ",
            f"Versions: {payload['versions']}  ",
            f"Date: {payload['date']}  ",
            f"Env options: {runs[0]['env_options'] or 'none (reference physics)'}",
            "",
            f"{args.seeds} seed(s) vmapped in one program per sampler; per epoch "
            f"{t['cycles_per_epoch']} cycles x ({t['num_envs']} episodes of "
            f"{runs[0]['episode_length']} steps, {t['grad_steps_per_cycle']} gradient steps of "
            f"batch {t['batch_size']}); {t['n_test_episodes']} test episodes.",
            *_memory_lines(runs),
            "",
            _common.markdown_table(
                [
                    "sampler",
                    "compile",
                    "final median test success",
                    f"to median success >= {args.target} (wall / epoch / env steps per seed)",
                    "epoch (median)",
                    "env steps/s in training",
                    "env steps/s rollout alone",
                    "grad steps/s in training",
                    "grad steps/s alone",
                    "loop overhead",
                ],
                rows,
            ),
            "",
            "Throughputs count all seeds. 'In training' divides an epoch's env (or gradient) "
            "steps by the whole epoch's time, the other work included; 'alone' times that piece "
            "by itself on the final state. Loop overhead = epoch time / (cycles x (rollout + "
            "gradient steps) + evaluation) - 1.",
            *_invocation_lines(runs),
            *_gymnasium_lines(runs),
        ]
    )


def _memory_lines(runs) -> list[str]:
    gib = lambda n: f"{n / 2**30:.2f} GiB"
    lines = []
    for r in runs:
        if "state_bytes" not in r:  # a run saved before the field existed
            continue
        line = f"{r['sampler']}: state {gib(r['state_bytes'])} (all seeds, replay included)"
        mem = r["invocations"][-1].get("memory") if r["invocations"] else None
        if mem and "peak_bytes_in_use" in mem:
            line += f"; device peak {gib(mem['peak_bytes_in_use'])}"
            if "bytes_limit" in mem:
                line += f" of {gib(mem['bytes_limit'])}"
        lines.append(line + ".")
    return ["", "Memory: " + " ".join(lines)] if lines else []


def _invocation_lines(runs) -> list[str]:
    """Where each invocation of a resumed run started, and what shared the device with it."""
    lines = []
    for r in runs:
        calls = r.get("invocations", [])
        if len(calls) < 2 and not any(c.get("beside") for c in calls):
            continue
        parts = [
            f"from epoch {c['start_epoch']} (compile or cache load {c['compile_s']:.1f} s"
            + (f"; beside {c['beside']}" if c.get("beside") else "; the device alone")
            + ")"
            for c in calls
        ]
        lines.append(f"- {r['sampler']}: " + ", ".join(parts))
    if not lines:
        return []
    return ["", "Invocations of the run (training seconds add up over them):", "", *lines]


def _gymnasium_lines(runs) -> list[str]:
    rows = []
    for r in runs:
        for g in r.get("gymnasium_evals", ()):
            fin = r["curve"][g["epoch"] - 1]
            for physics, res in g["physics"].items():
                rates = ", ".join(f"{v:.2f}" for v in res["success_per_seed"])
                rows.append([r["sampler"], g["epoch"], f"{fin['test_success_median']:.3f}",
                             physics, g["episodes"],
                             f"{res['success_median']:.3f} ({rates})"])  # fmt: skip
    if not rows:
        return []
    gym_id = next(r["gymnasium_evals"][0]["gym_id"] for r in runs if r.get("gymnasium_evals"))
    return [
        "",
        f"Each call's final policies in gymnasium-robotics' own env ({gym_id}, C MuJoCo on the "
        "host CPU), under its own physics and under the port's presets applied to its model:",
        "",
        _common.markdown_table(
            [
                "sampler",
                "epoch",
                "MJX test success (median)",
                "physics",
                "episodes a seed",
                "success (median; seeds)",
            ],
            rows,
        ),
    ]


def _plot(payload, path):
    try:
        import matplotlib
    except ImportError:
        return
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = payload["seeds"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for r in payload["runs"]:
        _common.plot_success(axes, r["curve"], f"{r['sampler']} (median)", band=seeds > 1)
    _common.style_success_axes(axes)
    axes[0].legend(loc="lower right")
    band = ", band = min-max over seeds" if seeds > 1 else ""
    kind = payload["device"]["device_kind"]
    fig.suptitle(f"{payload['env']} on {kind} ({seeds} seeds{band})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_only(path: str) -> tuple[dict, Path]:
    import json

    json_path = Path(path)
    try:
        payload = json.loads(json_path.read_text())
    except (OSError, ValueError) as err:
        raise SystemExit(f"--plot-only {path}: not a readable JSON file ({err})") from None
    if payload.get("benchmark") != "train":
        raise SystemExit(f"--plot-only {path}: not a train.py results file")
    _plot(payload, json_path.with_suffix(".png"))
    return payload, json_path


def run(argv=None) -> tuple[dict, Path]:
    """Trains and writes the results as ``main`` does; returns the payload and JSON path."""
    import jax

    from jaxher.cli import parse_pairs

    args = _args(argv)
    if args.plot_only:
        return _plot_only(args.plot_only)
    if args.resume:
        try:  # before any compile: a run that cannot be saved should not start
            import orbax.checkpoint  # noqa: F401
        except ImportError as err:
            raise SystemExit(f"--resume needs orbax-checkpoint ({err}); install it") from None
    if args.compile_cache:
        jax.config.update("jax_compilation_cache_dir", args.compile_cache)
    backend = jax.default_backend()
    names = [s.strip() for s in args.sampler.split(",") if s.strip()]
    if not names:
        raise SystemExit(f"--sampler needs at least one name, got {args.sampler!r}")
    physics = parse_pairs(args.env_option, "--env-option").get("physics")
    name = _common.run_name("train", args.env, "-".join(names), physics, tag=args.tag)

    def write(runs):
        payload = _common.metadata(
            benchmark="train", env=args.env, seeds=args.seeds, target=args.target, runs=runs
        )
        payload["versions"].update(_common.versions(("mujoco-mjx", "brax")))
        md = _markdown(args, payload, runs)
        json_path, _ = _common.write_results(args.out, name, payload, md)
        return payload, md, json_path

    runs = []
    for sampler in names:  # results are rewritten after every epoch: a cut-off run keeps them
        runs.append(_run_one(args, backend, sampler, lambda r, done=list(runs): write([*done, r])))
    payload, md, json_path = write(runs)
    if not args.no_plot:
        _plot(payload, json_path.with_suffix(".png"))
    print(md)
    print(f"wrote {json_path}")
    return payload, json_path


def main(argv=None) -> int:
    run(argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
