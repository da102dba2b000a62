"""One task's learning curves from several training-benchmark files, on common axes.

    python benchmarks/curves.py \\
        benchmarks/results/train-handmanipulateblockrotatexyz-*-nvidia-h200.json \\
        [--out benchmarks/results]

Each ``benchmarks/train.py`` invocation writes its own file (one or more samplers, one card,
runs that may have been continued over several calls). This reads any number of them for
one env, in the current format or an earlier one (the same ``curve`` keys), and writes
``<out>/curves-<env>.{json,md,png}``: median test success (band: min-max over seeds) against
env steps per seed, and against training seconds only where every file ran on the same card
(seconds on different cards are not comparable); the median of each run at the largest env
step count that every run reached (the fair comparison of runs of different lengths); and, where
DTGSH's paper reports the task, its final success (Table 1, 50 epochs) beside ours. Nothing is
measured here: every figure comes from the files named in the output.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

# Final mean success +- std after 50 epochs of 16 CPU workers: Dai et al., "Diversity-based
# Trajectory and Goal Selection with Hindsight Experience Replay" (DTGSH), PRICAI 2021,
# Table 1. Published figures to set ours against, not results of this project.
PUBLISHED = {
    "FetchPush": {"her": (1.00, 0.00), "hebp": (1.00, 0.00), "cher": (1.00, 0.00),
                  "dtgsh": (1.00, 0.00)},
    "FetchPickAndPlace": {"her": (0.89, 0.03), "hebp": (0.91, 0.03), "cher": (0.91, 0.04),
                          "dtgsh": (0.94, 0.01)},
    "HandManipulateEggFull": {"her": (0.11, 0.01), "hebp": (0.14, 0.02), "cher": (0.15, 0.01),
                              "dtgsh": (0.17, 0.03)},
    "HandManipulateBlockRotateXYZ": {"her": (0.55, 0.04), "hebp": (0.59, 0.02),
                                     "cher": (0.54, 0.04), "dtgsh": (0.62, 0.02)},
    "HandManipulatePenRotate": {"her": (0.15, 0.02), "hebp": (0.20, 0.03), "cher": (0.17, 0.03),
                                "dtgsh": (0.21, 0.02)},
}  # fmt: skip
# The reference's env steps at 50 epochs if it kept OpenAI baselines' HER cycle (50 cycles of
# 2 episodes a worker an epoch), 16 workers: the paper gives epochs and workers only.
REFERENCE_EPISODES = 50 * 50 * 2 * 16


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("files", nargs="+", help="benchmarks/train.py JSON files of one env")
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    return p.parse_args(argv)


def load(paths) -> tuple[str, list[dict]]:
    """``(env, runs)`` of the files: each run with its sampler, card, curve and source file.

    Raises:
      SystemExit: for a file that is not a training benchmark, or files of different envs.
    """
    envs, runs = {}, []
    for path in map(Path, paths):
        try:
            payload = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise SystemExit(f"{path}: not a readable JSON file ({err})") from None
        if payload.get("benchmark") != "train":
            raise SystemExit(
                f"{path}: benchmark is {payload.get('benchmark')!r}, expected 'train' "
                "(a file written by benchmarks/train.py)"
            )
        envs[path.name] = payload["env"]
        for r in payload["runs"]:
            if not r["curve"]:
                continue
            runs.append(
                {
                    "sampler": r["sampler"],
                    "device": payload["device"]["device_kind"],
                    # MJX's JAX code or MuJoCo Warp: the same physics, at different speeds
                    "impl": (r.get("env_options") or {}).get("impl", "jax"),
                    "file": path.name,
                    "episode_length": r["episode_length"],
                    "curve": r["curve"],
                    # What shared the device in any of the run's calls, where a file says.
                    "beside": sorted(
                        {i["beside"] for i in r.get("invocations", []) if i.get("beside")}
                    ),
                }
            )
    if len(set(envs.values())) != 1:
        raise SystemExit(f"the files are of different envs: {envs}; give one env's files")
    if not runs:
        raise SystemExit(f"no epochs in {list(envs)}")
    return next(iter(envs.values())), runs


def at_env_steps(curve, steps: float) -> dict | None:
    """The last epoch of ``curve`` at or below ``steps`` env steps a seed (None: none is)."""
    below = [c for c in curve if c["env_steps_per_seed"] <= steps]
    return below[-1] if below else None


def first_reaching(curve, success: float) -> dict | None:
    """The first epoch of ``curve`` whose median test success is >= ``success`` (None: none)."""
    return next((c for c in curve if c["test_success_median"] >= success), None)


def summarise(env: str, runs: list[dict]) -> dict:
    common = min(r["curve"][-1]["env_steps_per_seed"] for r in runs)
    published = PUBLISHED.get(env, {})
    rows = []
    for r in runs:
        fin, eq = r["curve"][-1], at_env_steps(r["curve"], common)
        pub = published.get(r["sampler"])
        hit = None if pub is None else first_reaching(r["curve"], pub[0])
        rows.append(
            {
                "sampler": r["sampler"],
                "device": r["device"],
                "impl": r["impl"],
                "beside": r["beside"],
                "file": r["file"],
                "epochs": fin["epoch"],
                "env_steps_per_seed": fin["env_steps_per_seed"],
                "training_s": fin["wall_s"],
                "final_median": fin["test_success_median"],
                "final_per_seed": fin["test_success_per_seed"],
                "at_common_steps_median": None if eq is None else eq["test_success_median"],
                "at_common_steps_epoch": None if eq is None else eq["epoch"],
                "published": None if pub is None else {"mean": pub[0], "std": pub[1]},
                # Where the run first matched the published final figure: the paper's claim
                # in this run's epochs, seconds and env steps.
                "reached_published": None
                if hit is None
                else {k: hit[k] for k in ("epoch", "wall_s", "env_steps_per_seed")},
            }
        )
    return {
        "env": env,
        "common_env_steps_per_seed": common,
        "reference_env_steps_per_seed": REFERENCE_EPISODES * runs[0]["episode_length"],
        "one_card": len({r["device"] for r in runs}) == 1,
        "one_impl": len({r["impl"] for r in runs}) == 1,
        "runs": rows,
    }


def markdown(summary: dict) -> str:
    s = summary
    rows = [
        [
            r["sampler"],
            r["device"],
            r["impl"],
            "; ".join(r["beside"]) or "alone",
            r["epochs"],
            f"{r['env_steps_per_seed'] / 1e6:.2f}M",
            f"{r['training_s']:.0f} s",
            f"{r['final_median']:.3f} ({', '.join(f'{v:.2f}' for v in r['final_per_seed'])})",
            "-" if r["at_common_steps_epoch"] is None  # its first epoch is already beyond
            else f"{r['at_common_steps_median']:.3f} (epoch {r['at_common_steps_epoch']})",
            "-" if r["published"] is None
            else f"{r['published']['mean']:.2f} +- {r['published']['std']:.2f}",
            _reached(r),
            f"`{r['file']}`",
        ]
        for r in s["runs"]
    ]  # fmt: skip
    seconds = (
        "Training seconds compare across rows (one card) that had the same company."
        if s["one_card"]
        else "The rows ran on different cards: compare them per env step only."
    )
    return "\n".join(
        [
            f"# Learning curves: {s['env']}",
            "",
            "Median test success over the vmapped seeds of each run, read from the files "
            f"named below. {seconds}",
            "",
            _common.markdown_table(
                [
                    "sampler",
                    "card",
                    "MJX impl",
                    "device shared with",
                    "epochs",
                    "env steps a seed",
                    "training",
                    "final median (seeds)",
                    f"median at {s['common_env_steps_per_seed'] / 1e6:.2f}M env steps a seed",
                    "DTGSH Table 1 (50 epochs)",
                    "first median >= Table 1's mean (epoch, training, env steps a seed)",
                    "file",
                ],
                rows,
            ),
            "",
            "DTGSH's figures are its final success after 50 epochs of 16 CPU workers, "
            f"~{s['reference_env_steps_per_seed'] / 1e6:.1f}M env steps if it kept baselines' "
            "cycle (50 cycles of 2 episodes a worker an epoch); published, not measured here.",
        ]
    )


def _reached(row: dict) -> str:
    hit = row["reached_published"]
    if hit is None:
        return "-" if row["published"] is None else "not reached"
    steps = hit["env_steps_per_seed"] / 1e6
    return f"epoch {hit['epoch']}, {hit['wall_s']:.0f} s, {steps:.2f}M"


def plot(summary: dict, runs: list[dict], path: Path) -> bool:
    try:
        import matplotlib
    except ImportError:
        return False
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Seconds on different cards are not comparable: then the env steps panel alone.
    panels = 2 if summary["one_card"] else 1
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels + 2.8, 3.6), squeeze=False)
    axes = axes[0]
    for r in runs:
        tags = [] if summary["one_impl"] else [r["impl"]]
        tags += [] if summary["one_card"] else [r["device"]]
        label = r["sampler"] + (f" ({', '.join(tags)})" if tags else "")
        colour = _common.plot_success(axes, r["curve"], label)
        pub = PUBLISHED.get(summary["env"], {}).get(r["sampler"])
        if pub is not None:  # where the paper's figure stands: after its 50 epochs
            x = summary["reference_env_steps_per_seed"]
            axes[0].errorbar(x, pub[0], yerr=pub[1], color=colour, marker="x", capsize=3)
    _common.style_success_axes(axes)
    # Beside the panels: with six runs a legend inside covers the curves' middle.
    axes[-1].legend(
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        fontsize=8,
        title="x: DTGSH Table 1, 50 epochs",
        title_fontsize=7,
    )
    sep = " " if panels == 2 else "\n"
    fig.suptitle(f"{summary['env']}{sep}(median of seeds, band = min-max)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return True


def run(argv=None) -> Path:
    args = _args(argv)
    env, runs = load(args.files)
    summary = summarise(env, runs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = _common.run_name("curves", env)
    payload = {"benchmark": "curves", "command": _common.command_line(), **summary}
    (out / f"{name}.json").write_text(json.dumps(payload, indent=1) + "\n")
    md = markdown(summary)
    (out / f"{name}.md").write_text(md + "\n")
    plot(summary, runs, out / f"{name}.png")
    print(md)
    return out / f"{name}.json"


if __name__ == "__main__":
    run()
