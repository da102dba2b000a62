"""Training benchmark: success against env steps and wall-clock, and the loop's overhead.

    python benchmarks/train.py --env PointReach                    # CPU-sized defaults
    PYTHONPATH=. python benchmarks/train.py --env FetchReach --seeds 3 --target 0.95

One run on the default JAX device:

1. builds the run exactly as ``jaxher train`` would (the backend's defaults, then
   ``--set`` overrides), with ``--seeds`` seeds vmapped in one program;
2. compiles one epoch ahead of time (compile time reported apart);
3. trains epoch by epoch, recording test success against env steps and against training
   wall-clock, and the time to reach ``--target`` median success;
4. times the pieces of a cycle on their own on the final state — the rollout of
   ``num_envs`` envs, the cycle's gradient steps (sampler batch + DDPG update), the
   evaluation episodes — so that ``epoch time / sum of the pieces`` shows the overhead of
   composing them inside one jitted epoch.

Writes ``benchmarks/results/train-<env>-<sampler>-<device>.json`` / ``.md`` and a plot
``.png`` (success vs env steps and vs seconds) when matplotlib is available.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="PointReach")
    p.add_argument("--sampler", default="her")
    p.add_argument("--seeds", type=int, default=1, help="seeds vmapped in one program")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--target", type=float, default=0.9, help="median test success to time")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    p.add_argument("--env-option", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="stop training after this many seconds of wall-clock",
    )
    return p.parse_args(argv)


def _config(args, backend):
    from jaxher.cli import _parse_pairs, backend_defaults
    from jaxher.config import Config, with_overrides

    overrides = {"train.env": args.env, "train.sampler": args.sampler}
    overrides.update(backend_defaults(backend, args.env))
    if args.epochs is not None:
        overrides["train.epochs"] = args.epochs
    overrides.update(_parse_pairs(args.overrides, "--set"))
    return with_overrides(Config(), overrides), _parse_pairs(args.env_option, "--env-option")


def _pieces(parts, state, key, n_seeds):
    """Standalone timings of one cycle's rollout, its gradient steps and the evaluation."""
    import jax

    from jaxher import acting, train

    cfg, d = parts.cfg, parts.derived

    def roll(st, k):
        act = functools.partial(train._explore, parts, st)
        return acting.rollout(parts.env, act, k, cfg.train.num_envs, d.episode_length)

    def grads(st, k):
        return train._grad_steps(parts, st, k)

    def evaluate(st, k):
        return train._evaluate(parts, st, k)

    out = {}
    keys = [(state, k) for k in jax.random.split(key, 4)]
    if n_seeds > 1:
        keys = [(state, jax.random.split(k, n_seeds)) for _, k in keys]
    for name, fn in (("rollout", roll), ("grad_steps", grads), ("evaluate", evaluate)):
        f = jax.jit(jax.vmap(fn) if n_seeds > 1 else fn)
        out[name] = _common.time_call(f, keys, warmup=2, min_repeats=5, budget_s=2.0)
    return out


def main(argv=None) -> int:
    import jax
    import numpy as np

    import envs
    from jaxher import train
    from jaxher.train import make_train

    args = _args(argv)
    backend = jax.default_backend()
    cfg, env_options = _config(args, backend)
    env = envs.make(cfg.train.env, **env_options)
    trainer = make_train(cfg, env)
    parts = train._build(cfg, env)
    n = args.seeds
    t_cfg, d = cfg.train, trainer.derived

    seeds = jax.random.split(jax.random.key(0), n)
    k_init, k_run = jax.vmap(jax.random.split, out_axes=1)(seeds)
    init = jax.jit(jax.vmap(trainer.init))
    run_epoch = jax.vmap(trainer.run_epoch)
    state = init(k_init)
    epoch_keys = lambda e: jax.vmap(jax.random.fold_in, in_axes=(0, None))(k_run, e)

    t0 = time.perf_counter()
    compiled = jax.jit(run_epoch, donate_argnums=0).lower(state, epoch_keys(0)).compile()
    compile_s = time.perf_counter() - t0
    print(
        f"{t_cfg.env}/{t_cfg.sampler} on {backend}: {n} seed(s), compile {compile_s:.1f} s",
        flush=True,
    )

    curve, wall, reached = [], 0.0, None
    for e in range(t_cfg.epochs):
        t0 = time.perf_counter()
        state, m = compiled(state, epoch_keys(e))
        m = jax.device_get(m)
        dt = time.perf_counter() - t0
        wall += dt
        success = np.asarray(m["test_success_rate"], dtype=float)
        row = {
            "epoch": e + 1,
            "env_steps_per_seed": float(np.asarray(m["env_steps"])[0]),
            "wall_s": wall,
            "epoch_s": dt,
            "test_success_median": float(np.median(success)),
            "test_success_per_seed": success.tolist(),
            "critic_loss_median": float(np.median(m["critic_loss"])),
        }
        curve.append(row)
        print(
            f"epoch {e + 1:3d}  success median {row['test_success_median']:.3f} "
            f"{[round(s, 2) for s in success.tolist()]}  {dt:.2f} s",
            flush=True,
        )
        if reached is None and row["test_success_median"] >= args.target:
            reached = {
                "epoch": e + 1,
                "wall_s": wall,
                "env_steps_per_seed": row["env_steps_per_seed"],
            }
        if args.time_budget is not None and wall > args.time_budget:
            break

    epoch_times = sorted(r["epoch_s"] for r in curve)
    epoch_s = epoch_times[len(epoch_times) // 2]
    env_steps_epoch = t_cfg.cycles_per_epoch * t_cfg.num_envs * d.episode_length * n
    grad_steps_epoch = t_cfg.cycles_per_epoch * t_cfg.grad_steps_per_cycle * n
    pieces = _pieces(
        parts, jax.tree.map(lambda x: x[0], state) if n == 1 else state, jax.random.key(1), n
    )
    parts_s = (
        t_cfg.cycles_per_epoch * (pieces["rollout"]["median_s"] + pieces["grad_steps"]["median_s"])
        + pieces["evaluate"]["median_s"]
    )
    throughput = {
        "epoch_s_median": epoch_s,
        "env_steps_per_s_in_training": env_steps_epoch / epoch_s,
        "grad_steps_per_s_in_training": grad_steps_epoch / epoch_s,
        "env_steps_per_s_rollout_alone": t_cfg.num_envs
        * d.episode_length
        * n
        / pieces["rollout"]["median_s"],
        "grad_steps_per_s_alone": t_cfg.grad_steps_per_cycle * n / pieces["grad_steps"]["median_s"],
        "sum_of_pieces_s": parts_s,
        "loop_overhead": epoch_s / parts_s - 1.0,
    }
    payload = _common.metadata(
        benchmark="train",
        env=t_cfg.env,
        env_options=env_options,
        sampler=t_cfg.sampler,
        seeds=n,
        config=__import__("dataclasses").asdict(cfg),
        compile_s=compile_s,
        target=args.target,
        reached_target=reached,
        curve=curve,
        pieces=pieces,
        throughput=throughput,
    )
    payload["versions"].update(_common.versions(("mujoco-mjx", "brax")))
    dev = payload["device"]["slug"]
    fin = curve[-1]
    md = [
        f"# Training benchmark: {t_cfg.env} / {t_cfg.sampler} "
        f"on {payload['device']['device_kind']}",
        "",
        f"Command: `{payload['command']}`  ",
        f"Versions: {payload['versions']}  ",
        f"Date: {payload['date']}",
        "",
        f"{n} seed(s) vmapped; per epoch {t_cfg.cycles_per_epoch} cycles x ({t_cfg.num_envs} "
        f"episodes of {d.episode_length} steps, {t_cfg.grad_steps_per_cycle} gradient steps "
        f"of batch {t_cfg.batch_size}); {t_cfg.n_test_episodes} test episodes.",
        "",
        _common.markdown_table(
            ["quantity", "value"],
            [
                ["compile (one epoch)", f"{compile_s:.1f} s"],
                [
                    "final median test success",
                    f"{fin['test_success_median']:.3f} "
                    f"(epoch {fin['epoch']}, {fin['wall_s']:.1f} s)",
                ],
                [
                    f"time to median success >= {args.target}",
                    f"{reached['wall_s']:.1f} s (epoch {reached['epoch']}, "
                    f"{reached['env_steps_per_seed']:.0f} env steps per seed)"
                    if reached
                    else "not reached",
                ],
                ["epoch time (median)", _common.fmt_time(epoch_s)],
                [
                    "env steps/s in training (all seeds)",
                    f"{throughput['env_steps_per_s_in_training']:,.0f}",
                ],
                [
                    "env steps/s, rollout alone",
                    f"{throughput['env_steps_per_s_rollout_alone']:,.0f}",
                ],
                [
                    "grad steps/s in training (all seeds)",
                    f"{throughput['grad_steps_per_s_in_training']:,.1f}",
                ],
                ["grad steps/s alone", f"{throughput['grad_steps_per_s_alone']:,.1f}"],
                [
                    "loop overhead (epoch / sum of pieces - 1)",
                    f"{100 * throughput['loop_overhead']:.1f} %",
                ],
            ],
        ),
        "",
        "Env steps/s in training counts every env step of the epoch over the whole epoch's "
        "time (gradient steps and evaluation included); 'alone' times the piece by itself.",
    ]
    name = f"train-{t_cfg.env}-{t_cfg.sampler}".lower()
    json_path, md_path = _common.write_results(args.out, name, payload, "\n".join(md))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
        per_seed = np.array([r["test_success_per_seed"] for r in curve])
        steps = [r["env_steps_per_seed"] for r in curve]
        secs = [r["wall_s"] for r in curve]
        for ax, x, label in (
            (a, steps, "env steps per seed"),
            (b, secs, "training wall-clock (s)"),
        ):
            ax.plot(x, np.median(per_seed, axis=1), label="median")
            if n > 1:
                ax.fill_between(
                    x,
                    per_seed.min(axis=1),
                    per_seed.max(axis=1),
                    alpha=0.25,
                    label="min-max over seeds",
                )
            ax.set_xlabel(label)
            ax.set_ylabel("test success rate")
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        a.legend(loc="lower right")
        fig.suptitle(f"{t_cfg.env} / {t_cfg.sampler} on {payload['device']['device_kind']}")
        fig.tight_layout()
        fig.savefig(Path(args.out) / f"{name}-{dev}.png", dpi=110)
    except ImportError:
        pass
    print(md_path.read_text())
    print(f"wrote {json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
