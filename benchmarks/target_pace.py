"""Does the target networks' pace matter when a cycle is scaled up? Three runs side by side.

    python benchmarks/target_pace.py [--epochs 25] [--seeds 3]     # ~6 min on 2 CPU cores

The same data and the same gradient steps three ways, on a small-arena PointPush (a puck
pushed by a point in a 0.8 x 0.8 box: learnable on a CPU in minutes, unlike the default 2 x 2
arena), with the reference's batch 256 and replay ratio:

- ``reference``: one reference worker's cycle, 2 episodes then 40 gradient steps, one target
  update per cycle (every 40 steps);
- ``big cycle``: 13x the cycle, 26 episodes then 520 gradient steps, one target update per
  cycle (every 520 steps), i.e. what scaling ``num_envs`` and ``grad_steps_per_cycle`` alone
  does;
- ``big cycle, targets every 40``: the same with ``train.target_update_every = 40``.

Every run collects ~100 episodes and takes ~2,000 gradient steps per epoch. Each is the
``cpu`` preset of :mod:`jaxher.presets` under the sizes above, ``--seeds`` seeds vmapped,
trained by :mod:`jaxher.runner` in ``<runs>/<variant>`` (default: a temporary directory).
Writes ``<out>/target-pace-pointpush-<device>.json`` / ``.md`` (and a ``.png`` with
matplotlib).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

ENV_OPTIONS = {"box": 0.4, "min_goal_distance": 0.15, "max_step": 0.05}
FIXED = {"replay.capacity": 1_000_000, "train.n_test_episodes": 100, "train.batch_size": 256}
VARIANTS = (
    ("reference", {"train.num_envs": 2, "train.cycles_per_epoch": 50,
                   "train.grad_steps_per_cycle": 40}),
    ("big cycle", {"train.num_envs": 26, "train.cycles_per_epoch": 4,
                   "train.grad_steps_per_cycle": 520}),
    ("big cycle, targets every 40", {"train.num_envs": 26, "train.cycles_per_epoch": 4,
                                     "train.grad_steps_per_cycle": 520,
                                     "train.target_update_every": 40}),
)  # fmt: skip


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--epochs", type=int, default=25)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    p.add_argument("--runs", default=None, metavar="DIR", help="where the run directories go")
    args = p.parse_args(argv)
    if args.epochs < 1 or args.seeds < 1:
        p.error(f"--epochs and --seeds must be >= 1, got {args.epochs}, {args.seeds}")
    return args


def _markdown(payload) -> str:
    rows = []
    for r in payload["runs"]:
        t = r["config"]["train"]
        every = t["target_update_every"] or t["grad_steps_per_cycle"]
        curve = r["curve"]
        marks = [c for c in curve if c["epoch"] % 5 == 0]
        fin = curve[-1]
        rows.append([
            r["variant"],
            f"{t['num_envs']} / {t['grad_steps_per_cycle']}",
            every,
            int(fin["env_steps_per_seed"]),
            fin["epoch"] * t["cycles_per_epoch"] * t["grad_steps_per_cycle"],
            " / ".join(f"{c['test_success_median']:.2f}" for c in marks),
            ", ".join(f"{v:.2f}" for v in fin["test_success_per_seed"]),
        ])  # fmt: skip
    return "\n".join([
        f"# Target-network pace: PointPush (0.8 x 0.8 arena) on {payload['device']['device_kind']}",
        "",
        f"Command: `{payload['command']}`  ",
        f"Versions: {payload['versions']}  ",
        f"Date: {payload['date']}",
        "",
        f"{payload['seeds']} seeds vmapped per run; batch 256; env options {ENV_OPTIONS}.",
        "",
        _common.markdown_table(
            ["run", "episodes / gradient steps per cycle", "target update every (steps)",
             "env steps per seed", "gradient steps", "median test success every 5 epochs",
             "final success per seed"],
            rows,
        ),
        "",
        "Same replay ratio, data and gradient steps in every run; only the cycle's size and "
        "the target's pace differ.",
    ])  # fmt: skip


def _plan(args, overrides):
    from jaxher import presets

    sizes = {**FIXED, "train.epochs": args.epochs, **overrides}
    return presets.resolve(
        "PointPush", preset="cpu", seeds=args.seeds, overrides=sizes, env_options=ENV_OPTIONS
    )


def main(argv=None) -> int:
    args = _args(argv)
    plans = [(variant, _plan(args, overrides)) for variant, overrides in VARIANTS]
    runs = []
    with tempfile.TemporaryDirectory(prefix="target-pace-") as tmp:
        root = Path(args.runs or tmp)
        for variant, plan in plans:
            run_dir = root / re.sub(r"[^a-z0-9]+", "-", variant)
            result = _common.train_run(plan, run_dir)
            record = _common.run_record(plan, run_dir, summary=result.summary)
            runs.append({"variant": variant, **record})
            print(f"{variant}: final median {record['curve'][-1]['test_success_median']:.2f}")
        payload = _common.metadata(
            benchmark="target_pace", seeds=args.seeds, env_options=ENV_OPTIONS, runs=runs
        )
        payload["versions"].update(_common.versions(("mujoco-mjx",)))
        md = _markdown(payload)
        json_path, _ = _common.write_results(args.out, "target-pace-pointpush", payload, md)
        png = json_path.with_suffix(".png")
        _common.plot_runs(runs, png, [r["variant"] for r in runs], "PointPush, 0.8 x 0.8 arena")
    print(md)
    print(f"wrote {json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
