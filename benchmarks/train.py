"""Training benchmark: success against env steps and seconds, and the training loop's overhead.

    python benchmarks/train.py --env PointReach                    # CPU: the cpu preset
    PYTHONPATH=. python benchmarks/train.py --env FetchPush --sampler her,dtgsh --seeds 3
    PYTHONPATH=. python benchmarks/train.py --env FetchPush --seeds 3 --target 0.95 \
        --variant fast: --variant n1024:train.num_envs=1024,train.grad_steps_per_cycle=1078

Each ``--sampler`` (several: one after the other, the same seeds, side by side in one file)
and, with ``--variant NAME:KEY=VALUE[,KEY=VALUE...]`` (repeatable; ``NAME:`` alone is the
preset's own run), each variant of its overrides, applied after ``--set``, is resolved by
:func:`jaxher.presets.resolve` and trained by :mod:`jaxher.runner` in
``<runs>/<env>-<sampler>[-<variant>]``, where a rerun with the same arguments continues it:
a sweep of sizes for the time to ``--target``, side by side on one card. Then the
cycle's rollout, gradient steps and evaluation are timed alone on the final state: the
epoch against the sum of its pieces is the cost of composing them in one jitted epoch.
Writes ``<out>/train-<env>-<samplers>[-<physics>][-<tag>]-<device>.json`` / ``.md`` after
every epoch, and the curves' ``.png``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

RATES = ("env_steps_per_s_in_training", "env_steps_per_s_rollout_alone")
RATES += ("grad_steps_per_s_in_training", "grad_steps_per_s_alone")


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="PointReach")
    p.add_argument("--sampler", type=_common.name_list, default=["her"], help="S[,S...]")
    p.add_argument("--seeds", type=int, default=1, help="seeds vmapped in one program")
    p.add_argument("--epochs", type=int, default=None, help="epochs in all (default: preset's)")
    p.add_argument("--target", type=float, default=None, help="stop at this median success")
    _common.add_preset_argument(p)
    _common.add_override_arguments(p)
    p.add_argument("--time-budget", type=float, default=None, help="training s a sampler")
    p.add_argument("--gymnasium-eval", type=int, default=0, metavar="EPISODES")
    p.add_argument("--runs", default=str(_common.REPO_ROOT / "runs" / "bench"), metavar="DIR")
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    _common.add_tag_argument(p)
    p.add_argument("--no-pieces", action="store_true", help="time no pieces alone")
    p.add_argument("--no-plot", action="store_true", help="write no .png")
    p.add_argument(
        "--variant", action="append", default=[], metavar="NAME:KEY=VALUE[,KEY=VALUE...]",
        help="a run per variant and sampler, its overrides after --set (NAME: alone: none)",
    )  # fmt: skip
    args = p.parse_args(argv)
    _common.check_tag(p, args.tag)
    args.variants = [_variant(p, text) for text in args.variant]
    names = [name for name, _ in args.variants]
    if len(set(names)) < len(names):
        p.error(f"--variant names must differ, got {', '.join(names)}")
    return args


def _variant(parser, text: str) -> tuple[str, list[str]]:
    """``NAME:KEY=VALUE[,KEY=VALUE...]`` as ``(NAME, ["KEY=VALUE", ...])``, checked."""
    name, sep, rest = text.partition(":")
    if not sep or not name or _common.slugify(name) != name:
        parser.error(
            f"--variant expects NAME:KEY=VALUE[,KEY=VALUE...] with NAME of lower-case letters, "
            f"digits and '-', got {text!r}"
        )
    pairs = [pair for pair in rest.split(",") if pair]
    for pair in pairs:
        key, eq, _ = pair.partition("=")
        if not eq or not key:
            parser.error(f"--variant {name}: expects KEY=VALUE pairs, got {pair!r}")
    return name, pairs


def _with_pieces(record, result) -> dict:
    """The record with each piece of a cycle timed alone on ``result``'s final state (every
    seed in one program, as in training) and the loop overhead they show (None: no pieces)."""
    one_shard = record["config"]["train"]["shards"] == 1  # make_cycle_pieces times one shard
    if result is None or result.state is None or not record["curve"] or not one_shard:
        return {**record, "pieces": None}
    import jax

    from jaxher import runner, xla
    from jaxher.train import make_cycle_pieces

    trainer, n, tp = result.trainer, len(record["seeds"]), record["throughput"]
    t = trainer.config.train
    options = xla.compiler_options(jax.default_backend())
    keys = [(result.state, jax.random.split(k, n)) for k in jax.random.split(jax.random.key(1), 4)]
    pieces = {}
    for name, fn in make_cycle_pieces(trainer.config, trainer.env)._asdict().items():
        f = jax.jit(runner.over_seeds(fn, n, trainer.derived.batching), compiler_options=options)
        pieces[name] = _common.time_call(f, keys, warmup=2, min_repeats=5, budget_s=2.0)
    s = {k: v["median_s"] for k, v in pieces.items()}
    parts_s = t.cycles_per_epoch * (s["rollout"] + s["grad_steps"]) + s["evaluate"]
    tp["env_steps_per_s_rollout_alone"] = n * t.num_envs * record["episode_length"] / s["rollout"]
    tp["grad_steps_per_s_alone"] = n * t.grad_steps_per_cycle / s["grad_steps"]
    tp.update(sum_of_pieces_s=parts_s, loop_overhead=tp["epoch_s_median"] / parts_s - 1)
    return {**record, "pieces": pieces}


def _label(record) -> str:
    """A run's name in the table and the plot: its sampler, then its variant if any."""
    return " ".join(x for x in (record["sampler"], record.get("variant")) if x)


def _row(r, target) -> list:
    tp, hit, fin = r["throughput"], r["reached_target"], r["curve"][-1] if r["curve"] else None
    compiled = "-" if r["compile_s"] is None else f"{r['compile_s']:.1f} s"
    if r["warp_first_launch_s"] is not None:
        compiled += f" + {r['warp_first_launch_s']:.1f} s Warp first launch"
    status = f"{r['status']}, {len(r['invocations'])} call(s)"
    cells = [_label(r) + ("" if r["complete"] else " (partial)"), status, compiled]
    cells.append(fin and f"{fin['test_success_median']:.3f} (epoch {fin['epoch']})")
    reach = hit and f"{hit['wall_s']:.1f} s / epoch {hit['epoch']}"
    cells.append(reach or ("not reached" if target is not None else None))
    cells.append(tp and _common.fmt_time(tp["epoch_s_median"]))
    cells += [f"{tp[k]:,.1f}" if k in tp else None for k in RATES]
    cells.append("loop_overhead" in tp and f"{100 * tp['loop_overhead']:.1f} %")
    gym = [f"{p} {x['median']:.3f}" for g in r["gymnasium_evals"] for p, x in g["physics"].items()]
    return [c or "-" for c in [*cells, "; ".join(gym)]]


def _markdown(payload) -> str:
    runs, target = payload["runs"], payload["target"]
    t, r0 = runs[0]["config"]["train"], runs[0]
    reach = f"median >= {'--target' if target is None else target} (training s / epoch)"
    header = ["sampler", "status", "compile", "final median test success", reach, "epoch (median)"]
    header += [*(k.replace("_", " ") for k in RATES), "loop overhead", "gymnasium-robotics"]
    title = f"Training benchmark: {payload['env']} on {payload['device']['device_kind']}"
    sizes = (
        f"{payload['seeds']} seed(s) vmapped in one program per sampler; per epoch "
        f"{t['cycles_per_epoch']} cycles x ({t['num_envs']} episodes of {r0['episode_length']} "
        f"steps, {t['grad_steps_per_cycle']} gradient steps of batch {t['batch_size']}); "
        f"{t['n_test_episodes']} test episodes."
    )
    table = _common.markdown_table(header, [_row(r, target) for r in runs])
    notes = (
        "Throughputs count all seeds: 'in training' over the whole epoch, 'alone' each piece by "
        "itself; loop overhead = epoch / (cycles x (rollout + gradient steps) + evaluation) - 1."
    )
    options = f"Preset {r0['preset']}, env options {r0['env_options']}"
    return "\n".join(
        [*_common.markdown_header(title, payload), options, "", sizes, "", table, "", notes]
    )


def _with_sets(args, pairs: list[str]):
    """``args`` with ``pairs`` after its ``--set`` pairs (a later pair wins)."""
    return argparse.Namespace(**{**vars(args), "overrides": [*args.overrides, *pairs]})


def run(argv=None) -> tuple[dict, Path]:
    """Trains and writes the results; returns the payload and the JSON file."""
    args = _args(argv)
    fixed = {} if args.epochs is None else {"train.epochs": args.epochs}
    variants = args.variants or [(None, [])]
    runs = [(s, name, pairs) for s in args.sampler for name, pairs in variants]
    dirs = [Path(args.runs) / "-".join(x for x in (args.env, s, name) if x) for s, name, _ in runs]
    options = {k: vars(args)[k] for k in ("target", "time_budget", "gymnasium_eval")}
    finish = lambda record, result: _with_pieces(record, None if args.no_pieces else result)

    def write(records):
        for record, (_, variant, pairs) in zip(records, runs, strict=False):
            record.update(variant=variant, variant_overrides=pairs)
        payload = _common.metadata(benchmark="train", env=args.env, seeds=args.seeds)
        payload.update(target=args.target, runs=records)
        payload["versions"].update(_common.versions(("mujoco-mjx", "brax", "warp-lang")))
        return payload, _common.write_results(args.out, name, payload, _markdown(payload))[0]

    try:  # every sampler's plan is resolved before anything compiles
        plans = [
            _common.run_plan(_with_sets(args, pairs), fixed, sampler=s) for s, _, pairs in runs
        ]
        physics = plans[0].env_options.get("physics")
        name = _common.run_name("train", args.env, *args.sampler, physics, tag=args.tag)
        records = _common.train_plans(plans, dirs, write, finish=finish, **options)
    except (ValueError, FileNotFoundError) as err:
        raise SystemExit(f"train.py: {err}") from None
    payload, json_path = write(records)
    if not args.no_plot and all(r["curve"] for r in records):
        title = f"{args.env} on {payload['device']['device_kind']} ({args.seeds} seed(s))"
        labels = [_label(r) for r in records]
        _common.plot_runs(records, json_path.with_suffix(".png"), labels, title)
    print(_markdown(payload))
    print(f"wrote {json_path}")
    return payload, json_path


if __name__ == "__main__":
    run()
