"""Side by side on one machine: SB3 DDPG + HER on its CPU cores against jaxher on its GPU.

    python benchmarks/side_by_side.py --sb3-env FetchPush-v4 --sb3-seeds 3 --sb3-budget 420 \\
        -- --env FetchPush --env-option physics=fast --seeds 3 --time-budget 300

Everything after ``--`` goes to ``benchmarks/train.py`` (our run, on the default JAX
device, in fresh run directories: a temporary ``--runs`` unless one is given, so that both
sides start from scratch at the same time). Before it starts, ``--sb3-seeds`` processes of
``benchmarks/sb3_her.py`` are launched on the same machine, one seed each with
``--sb3-threads`` torch threads, so both sides train at the same time on disjoint hardware
(the JAX job keeps one host thread busy feeding the GPU; its compile also uses host cores,
before its clock starts). When both are done, the curves are put on one time axis: for each
success level, the training seconds until the *median over seeds* first reaches it, and
their ratio. Both sides' seconds are training time: ours excludes compilation, SB3's
excludes its evaluation episodes.

Writes ``<out>/side-by-side-<run>-<device>.json`` / ``.md`` (the SB3 curves inside; ``<run>``
is ``benchmarks/train.py``'s run name, tag included) next to that script's files; the per-seed
SB3 JSON go to ``--sb3-out``. ``--render JSON`` rewrites a stored file's comparison and table
from the curves in it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

LEVELS = (0.2, 0.5, 0.8, 0.9, 0.95)


def _args(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ours = argv[argv.index("--") + 1 :] if "--" in argv else []
    mine = argv[: argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sb3-env", default="FetchPush-v4")
    p.add_argument("--sb3-python", default=sys.executable, help="interpreter with torch and SB3")
    p.add_argument("--sb3-seeds", type=int, default=3)
    p.add_argument("--sb3-threads", type=int, default=4)
    p.add_argument("--sb3-budget", type=float, default=420.0, help="SB3 training seconds")
    p.add_argument("--sb3-eval-every", type=float, default=30.0)
    p.add_argument("--sb3-eval-episodes", type=int, default=50)
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    p.add_argument(
        "--sb3-out",
        default=None,
        help="folder for the per-seed SB3 JSON, rewritten after each evaluation (default: a "
        "temporary folder; their curves are in the side-by-side file anyway)",
    )
    p.add_argument(
        "--render",
        metavar="JSON",
        default=None,
        help="recompute the comparison and Markdown of a stored side-by-side JSON; runs nothing",
    )
    args = p.parse_args(mine)
    if args.render and ours:
        p.error("--render runs nothing: give no train.py arguments after '--'")
    if args.sb3_seeds < 1 or args.sb3_threads < 1:
        p.error(
            f"--sb3-seeds and --sb3-threads must be >= 1, got {args.sb3_seeds}, {args.sb3_threads}"
        )
    if "--out" in ours:
        p.error("give --out before '--' (it is passed on to benchmarks/train.py)")
    return args, [*ours, "--out", args.out]


def first_time(curve, level):
    """Seconds of the first ``(seconds, success)`` point at or above ``level``; else None."""
    return next((t for t, s in curve if s >= level), None)


def median_curve(per_seed):
    """Median over seeds at each evaluation index (up to the shortest seed's curve), timed
    at the slowest seed's seconds at that index."""
    n = min(len(c) for c in per_seed)
    return [
        (max(c[i][0] for c in per_seed), statistics.median(c[i][1] for c in per_seed))
        for i in range(n)
    ]


def compare(ours, sb3, levels=LEVELS):
    """Rows for the levels either side reached, plus the highest level both reached when it is
    at least the lowest of ``levels`` (below that it is the untrained policy's noise: FetchPush
    meets 5-7 % of its goals at reset).

    Each row has the seconds to the level on each side (None: not reached) and, where one
    side never reached it, a bound instead of a ratio: that side's last evaluation time,
    so ``sb3_over_ours_at_least`` (or ``_at_most``) says how far apart they were at least.
    """
    best_common = min(max((s for _, s in ours), default=0.0), max((s for _, s in sb3), default=0.0))
    best_common = math.floor(best_common * 1000) / 1000  # rounded down: both reach it
    ours_end = ours[-1][0] if ours else None
    sb3_end = sb3[-1][0] if sb3 else None
    rows = []
    extra = {best_common} if best_common >= min(levels) else set()
    for level in sorted({*levels, *extra}):
        a, b = first_time(ours, level), first_time(sb3, level)
        if level > 0 and (a is not None or b is not None):
            row = {
                "level": level,
                "ours_s": a,
                "sb3_s": b,
                "sb3_over_ours": b / a if a and b else None,
            }
            if a and b is None and sb3_end:
                row["sb3_over_ours_at_least"] = sb3_end / a  # SB3 ran sb3_end s without it
            if b and a is None and ours_end:
                row["sb3_over_ours_at_most"] = b / ours_end
            rows.append(row)
    return rows


def _ratio(row) -> str:
    if row["sb3_over_ours"] is not None:
        return f"{row['sb3_over_ours']:.2g}x"
    if row.get("sb3_over_ours_at_least") is not None:
        return f"> {row['sb3_over_ours_at_least']:.2g}x"
    if row.get("sb3_over_ours_at_most") is not None:
        return f"< {row['sb3_over_ours_at_most']:.2g}x"
    return "-"


def _markdown(payload) -> str:
    ours, sb3 = payload["ours"], payload["sb3"]

    def fmt(v, spec="{:.0f} s", missing="not reached"):
        return missing if v is None else spec.format(v)

    sb3_end = sb3["median_curve"][-1][0] if sb3["median_curve"] else None

    rows = [
        [
            f"{r['level']:.2f}",
            fmt(r["ours_s"]),
            fmt(r["sb3_s"], missing=f"not in {sb3_end:.0f} s" if sb3_end else "not reached"),
            _ratio(r),
        ]
        for r in payload["comparison"]
    ]
    return "\n".join(
        [
            f"# Side by side: {ours['env']} ({ours['device']}) vs SB3 DDPG + HER on "
            f"{sb3['env']} (CPU)",
            "",
            f"Command: `{payload['command']}`  ",
            f"Versions: {payload['versions']}  ",
            f"Date: {payload['date']}  ",
            f"Host: {payload['device']['host_cpu']}, {payload['device']['host_cpu_count']} logical "
            "CPUs, shared by both sides at the same time",
            "",
            f"Ours: {ours['seeds']} vmapped seeds, median test success; "
            f"{ours['env_steps_per_s']:,.0f} env steps/s in training (all seeds); compile "
            f"{ours['compile_s']:.0f} s (not counted). Results file: `{ours['file']}`.  ",
            f"SB3: {sb3['seeds']} processes (one seed each, {sb3['threads']} torch threads, one "
            f"env), median test success over {sb3['eval_episodes']} episodes per seed; "
            f"{sb3['env_steps_per_s']:,.0f} env steps/s per process; last point "
            f"{sb3['median_curve'][-1][1]:.2f} at {sb3['median_curve'][-1][0]:.0f} s"
            if sb3["median_curve"]
            else "SB3: no evaluation point",
            "",
            _common.markdown_table(
                [
                    "median success >=",
                    f"jaxher ({ours['device']}) s",
                    "SB3 (CPU) s",
                    "SB3 / jaxher",
                ],
                rows,
            ),
            "",
            "Seconds are training time on each side (ours: epochs after compile; SB3: training "
            "with its evaluation episodes excluded), to the first evaluation at or above the "
            "level, so each is an upper bound within one evaluation interval. 'Not in T s': "
            "that side's last evaluation, at T s, had not reached the level, so the ratio is a "
            "bound ('> ', '< '), not a measurement. A level that an "
            "untrained policy already reaches (FetchPush: the ~5-7% of goals met at reset) "
            "says nothing about learning.",
            *(["", payload["note"]] if payload.get("note") else []),
        ]
    )


def main(argv=None) -> int:
    args, train_argv = _args(argv)
    if args.render:
        return render(args.render)
    from benchmarks import train

    tmp = Path(args.sb3_out or tempfile.mkdtemp(prefix="sb3-"))
    tmp.mkdir(parents=True, exist_ok=True)
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        CUDA_VISIBLE_DEVICES="",
        OMP_NUM_THREADS=str(args.sb3_threads),
    )
    procs = []
    for seed in range(args.sb3_seeds):
        cmd = [
            args.sb3_python,
            str(Path(__file__).with_name("sb3_her.py")),
            "--env",
            args.sb3_env,
            "--seed",
            str(seed),
            "--threads",
            str(args.sb3_threads),
            "--time-budget",
            str(args.sb3_budget),
            "--eval-every",
            str(args.sb3_eval_every),
            "--eval-episodes",
            str(args.sb3_eval_episodes),
            "--out",
            str(tmp),
            "--json-only",
        ]
        log = open(Path(tempfile.gettempdir()) / f"sb3-seed{seed}.log", "w")
        procs.append((subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT), log))
    runs = None if "--runs" in train_argv else tempfile.TemporaryDirectory(prefix="sbs-")
    try:
        payload, json_path = train.run([*train_argv, *(["--runs", runs.name] if runs else [])])
    finally:
        if runs is not None:
            runs.cleanup()
        for p, log in procs:
            try:
                p.wait(timeout=args.sb3_budget * 1.5 + 120)
            except subprocess.TimeoutExpired:
                p.kill()
            log.close()
    sb3_runs = []
    for seed in range(args.sb3_seeds):
        path = tmp / f"sb3-her-{args.sb3_env.lower()}-seed{seed}-cpu.json"
        if path.exists():
            sb3_runs.append(json.loads(path.read_text()))
        else:
            log = Path(tempfile.gettempdir()) / f"sb3-seed{seed}.log"
            print(f"SB3 seed {seed} left no results; its log ends:", file=sys.stderr)
            print(log.read_text()[-3000:], file=sys.stderr)
    out = assemble(payload, json_path.name, sb3_runs, args.sb3_env)
    out["versions"].update(_common.versions(("mujoco-mjx",)))
    return _write(args.out, out, json_path.stem)


def assemble(train_payload, train_file: str, sb3_runs, sb3_env: str) -> dict:
    """The side-by-side payload from a ``benchmarks/train.py`` payload (its first run) and
    the per-seed payloads of ``benchmarks/sb3_her.py``."""
    run = train_payload["runs"][0]
    ours_curve = [(c["wall_s"], c["test_success_median"]) for c in run["curve"]]
    sb3_curves = [[(c["train_s"], c["test_success"]) for c in r["curve"]] for r in sb3_runs]
    sb3_median = median_curve(sb3_curves) if sb3_curves and all(sb3_curves) else []
    out = _common.metadata(
        benchmark="side_by_side",
        ours={
            "env": train_payload["env"],
            "device": train_payload["device"]["device_kind"],
            "seeds": train_payload["seeds"],
            "sampler": run["sampler"],
            "compile_s": run["compile_s"],
            "env_steps_per_s": run["throughput"]["env_steps_per_s_in_training"],
            "curve": ours_curve,
            "file": train_file,
        },
        sb3={
            "env": sb3_env,
            "seeds": len(sb3_runs),
            "threads": sb3_runs[0]["threads"] if sb3_runs else None,
            "eval_episodes": sb3_runs[0]["eval_episodes"] if sb3_runs else None,
            "env_steps_per_s": statistics.median(
                r["curve"][-1]["env_steps_per_s"] for r in sb3_runs if r["curve"]
            )
            if any(r["curve"] for r in sb3_runs)
            else 0.0,
            "median_curve": sb3_median,
            "runs": sb3_runs,
        },
        comparison=compare(ours_curve, sb3_median),
    )
    if sb3_runs:
        out["sb3"]["versions"] = sb3_runs[0]["versions"]
    return out


def _write(out_dir, out: dict, train_stem: str) -> int:
    # train-<env>-<sampler>[-physics][-tag]-<device>: the same run name, so a tagged run's
    # side by side does not overwrite another's.
    slug = out["device"]["slug"]
    name = train_stem.removeprefix("train-").removesuffix(f"-{slug}")
    md = _markdown(out)
    path, _ = _common.write_results(out_dir, f"side-by-side-{name}", out, md)
    print(md)
    print(f"wrote {path}")
    return 0


def render(path: str) -> int:
    """Recomputes the comparison and the Markdown of a stored side-by-side JSON from the
    curves inside it (after a change to ``compare`` or the table), keeping its metadata."""
    path = Path(path)
    out = json.loads(path.read_text())
    ours_curve = [tuple(p) for p in out["ours"]["curve"]]
    sb3_median = [tuple(p) for p in out["sb3"]["median_curve"]]
    out["comparison"] = compare(ours_curve, sb3_median)
    path.write_text(json.dumps(out, indent=2, sort_keys=False) + "\n")
    path.with_suffix(".md").write_text(_markdown(out).rstrip() + "\n")
    print(f"rewrote {path} and its .md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
