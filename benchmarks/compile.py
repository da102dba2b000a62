"""Compile time of one training epoch, test episodes in a separate or a shared rollout.

    python benchmarks/compile.py --env FetchReach --env-option physics=fast [--seeds 3] \\
        [--set train.num_envs=512 ...] [--out benchmarks/results]

An epoch program holds the env step once per rollout it contains: with
``train.test_rollout="separate"`` the cycles' rollout and the test episodes' rollout are
two copies, with ``"shared"`` one (see :class:`jaxher.config.TrainConfig`). The env step
(an MJX ``mjx.step`` loop for the Fetch and Hand tasks) dominates the program, so this
measures what sharing saves. In one run on the default JAX device, for each mode: the
lowering and XLA compile time of ``jit(vmap(run_epoch))`` over ``--seeds`` seeds (the
program ``benchmarks/train.py`` runs), and with ``--rollout`` those of the cycles' rollout
alone. The run is resolved by ``jaxher.presets.resolve`` (``--preset``, then ``--set`` and
``--env-option``). Every program is compiled from scratch: the persistent compilation cache
is switched off.

Writes ``<out>/compile-<env>[-<physics>][-<tag>]-<device>.json`` / ``.md`` after each mode
(a FetchPush epoch compiles for minutes on a GPU: a run stopped in the second keeps the
first, ``complete`` false).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

MODES = ("separate", "shared")


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="FetchReach")
    _common.add_preset_argument(p)
    _common.add_override_arguments(p)
    p.add_argument("--seeds", type=int, default=1, help="seeds vmapped in the epoch program")
    _common.add_tag_argument(p)
    p.add_argument(
        "--rollout",
        action="store_true",
        help="also compile the cycles' rollout alone (one more compile per mode)",
    )
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error(f"--seeds must be >= 1, got {args.seeds}")
    _common.check_tag(p, args.tag)
    return args


def measure(cfg, env, seeds: int, rollout: bool) -> dict:
    """Lower + compile times of the epoch program (and of the cycles' rollout) for ``cfg``."""
    import jax

    from jaxher.train import make_cycle_pieces, make_train

    trainer = make_train(cfg, env)
    keys = jax.random.split(jax.random.key(0), seeds)
    # Shapes only: nothing runs but the compiles.
    states = jax.eval_shape(jax.vmap(trainer.init), keys)
    _, epoch = _common.timed_compile(jax.vmap(trainer.run_epoch), states, keys)
    alone = None
    if rollout:
        rollout_fn = jax.vmap(make_cycle_pieces(cfg, env).rollout)
        _, alone = _common.timed_compile(rollout_fn, states, keys)
    return {
        "test_rollout": trainer.derived.test_rollout,
        "rollout_envs": trainer.derived.rollout_envs,
        "epoch": epoch,
        "rollout": alone,
    }


def _markdown(payload) -> str:
    t = payload["sizes"]
    rows = [
        [
            r["test_rollout"],
            f"{r['rollout_envs']:,}",
            f"{r['epoch']['lower_s']:.1f} s",
            f"{r['epoch']['compile_s']:.1f} s",
            f"{r['rollout']['compile_s']:.1f} s" if r["rollout"] else "-",
        ]
        for r in payload["modes"]
    ]
    total = lambda e: e["lower_s"] + e["compile_s"]
    if len(payload["modes"]) == len(MODES):
        sep, shared = (payload["modes"][i]["epoch"] for i in (0, 1))
        summary = (
            f"Shared / separate: XLA compile {shared['compile_s'] / sep['compile_s']:.2f}, "
            f"lower + compile {total(shared) / total(sep):.2f}. Each program is compiled once, "
            "from scratch (no persistent cache), in this one run."
        )
    else:
        done = [r["test_rollout"] for r in payload["modes"]]
        summary = (
            f"**Partial**: only {', '.join(done)} was compiled; the run stopped before "
            f"{', '.join(m for m in MODES if m not in done)}, so there is no ratio."
        )
    return "\n".join(
        [
            f"# Epoch compile time: {payload['env_name']} on {payload['device']['device_kind']}",
            "",
            f"Command: `{payload['command']}`  ",
            f"Versions: {payload['versions']}  ",
            f"Date: {payload['date']}  ",
            f"Env options: {payload['env_options']}",
            "",
            f"{payload['seeds']} seed(s) vmapped; {t['num_envs']} envs, "
            f"{t['n_test_episodes']} test episodes, {t['cycles_per_epoch']} cycles of "
            f"{t['grad_steps_per_cycle']} gradient steps (batch {t['batch_size']}) an epoch.",
            "",
            _common.markdown_table(
                [
                    "test episodes",
                    "rollout envs",
                    "epoch: lower",
                    "epoch: XLA compile",
                    "the rollout alone: XLA compile",
                ],
                rows,
            ),
            "",
            summary,
            *(["", payload["note"]] if payload.get("note") else []),
        ]
    )


def main(argv=None) -> int:
    args = _args(argv)
    import jax

    # Compiles from scratch; restored after, for a caller in the same process (the tests).
    cached = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        return _run(args)
    finally:
        jax.config.update("jax_enable_compilation_cache", cached)


def _run(args) -> int:
    import envs
    from jaxher.config import with_overrides

    try:
        plan = _common.run_plan(args)
    except ValueError as err:
        raise SystemExit(f"compile.py: {err}") from None
    env_options, base = dict(plan.env_options), plan.config
    env = envs.make(args.env, **env_options)
    t = base.train
    fields = ("num_envs", "n_test_episodes", "cycles_per_epoch", "grad_steps_per_cycle")
    sizes = {k: getattr(t, k) for k in (*fields, "batch_size")}
    name = _common.run_name("compile", args.env, env_options.get("physics"), tag=args.tag)
    modes = []
    for mode in MODES:
        cfg = with_overrides(base, {"train.test_rollout": mode})
        row = measure(cfg, env, args.seeds, args.rollout)
        alone = (
            f"; rollout alone: compile {row['rollout']['compile_s']:.1f} s" if args.rollout else ""
        )
        print(
            f"{mode:9s} epoch: lower {row['epoch']['lower_s']:.1f} s, compile "
            f"{row['epoch']['compile_s']:.1f} s{alone}",
            flush=True,
        )
        modes.append(row)
        payload = _common.metadata(
            benchmark="compile",
            env_name=args.env,
            env_options=env_options,
            seeds=args.seeds,
            sizes=sizes,
            modes=modes,
            complete=len(modes) == len(MODES),
        )
        payload["versions"].update(_common.versions(("mujoco-mjx",)))
        md = _markdown(payload)
        path, _ = _common.write_results(args.out, name, payload, md)
    print(md)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
