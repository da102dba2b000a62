"""Contact fidelity of Fetch physics settings: the scripted controller's closed-loop success.

    python benchmarks/presets.py --task FetchPush \\
        --settings ls_iterations=4 ls_iterations=2 iterations=6,ls_iterations=4   # ~3 min each

The object tasks' physics presets are chosen by the test
``tests/test_fetch.py::test_scripted_success_matches_reference``: the hand-written feedback
controller of :mod:`envs.fetch.scripted` drives 100 episodes of gymnasium-robotics' own env
(C MuJoCo) and of the MJX port, and the two success rates must agree (chi-square
two-proportion test, alpha = 1e-3; the criteria of both checks are :mod:`envs.fetch.parity`'s,
which the tests and this script share). Pushing a block into place depends on every contact the
gripper, block and table make, so it is where cheaper solver settings show first (the
trajectory test, free gripper motion, barely moves). This runs that comparison for several
settings of the port at once: each setting is ``--physics`` (a preset) with the ``k=v``
overrides given (``iterations``, ``ls_iterations``, ``n_substeps``, ``timestep``,
``contacts``; ``envs.make``'s options), on the same reset seeds as the test, so that
settings can also be compared episode by episode (the episodes whose outcome differs from
the first setting's: contact-rich pushes are chaotic, so even float rounding flips some),
and the trajectory test's check of each setting (the gripper and object over six random
actions from a reference state, ``tests/test_fetch.py::test_trajectory_matches_reference``).

The port runs MJX's JAX code, one env at a time under ``jit`` (what the test runs; on a GPU
the same code runs vmapped in float32 too). The per-step time it records is this machine's,
one world, for orientation only: a CPU time says little about a batched GPU step, where
``benchmarks/envs.py`` measures the settings. Writes ``<out>/presets-<task>-<device>.json``
/ ``.md`` after every setting.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

TASKS = ("FetchPush", "FetchPickAndPlace")
OPTIONS = ("iterations", "ls_iterations", "n_substeps", "timestep", "contacts")


def parse_setting(text: str) -> dict:
    """``"iterations=10,ls_iterations=4"`` -> ``{"iterations": 10, "ls_iterations": 4}``
    (``""`` or ``"preset"``: no overrides); ValueError names a bad key and the allowed ones."""
    if text in ("", "preset"):
        return {}
    out = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or key not in OPTIONS:
            raise ValueError(
                f"setting {text!r}: {item!r} is not k=v with k one of {', '.join(OPTIONS)}"
            )
        if key == "contacts":
            out[key] = value
        elif key == "timestep":
            out[key] = float(value)
        else:
            try:
                out[key] = int(value)
            except ValueError:
                raise ValueError(f"setting {text!r}: {key} must be an int, got {value!r}") from None
    return out


def trajectory_error(task: str, env, step) -> dict:
    """The trajectory check's largest gripper and object distances from the reference (m)
    and its verdict (:mod:`envs.fetch.parity`)."""
    import numpy as np

    from envs import reference
    from envs.fetch import parity

    ref = reference.make_reference(task).unwrapped
    grip = obj = 0.0
    for state, want, _, _ in reference.lockstep(
        ref, env, step, parity.TRAJECTORY_STEPS, seed=parity.TRAJECTORY_SEED
    ):
        got = np.asarray(state.obs["observation"])
        grip = max(grip, float(np.abs(got[:3] - want["observation"][:3]).max()))
        obj = max(obj, float(np.abs(got[3:6] - want["observation"][3:6]).max()))
    ref.close()
    passes = grip <= parity.GRIP_ATOL and obj <= parity.OBJECT_ATOL
    return {"grip_m": grip, "object_m": obj, "passes": passes}


def measure_setting(task: str, physics: str, overrides: dict, seeds: range) -> dict:
    """The scripted controller's success (one episode per reset seed of ``seeds``, the
    reference's) and the trajectory test in the port under ``physics`` + ``overrides``, with
    its compile and per-step CPU time."""
    import jax
    import jax.numpy as jnp

    import envs
    from envs.fetch import scripted

    env = envs.make(task, physics=physics, **overrides)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    t0 = time.perf_counter()
    state = step(reset(jax.random.key(0)), jnp.zeros(env.action_size))
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    seconds = [0.0]

    def timed_step(state, action):
        t = time.perf_counter()
        state = jax.block_until_ready(step(state, action))
        seconds[0] += time.perf_counter() - t
        return state

    successes = scripted.port_successes(task, reset, timed_step, seeds)
    opt = env.mj_model.opt
    return {
        "successes": successes,
        "trajectory": trajectory_error(task, env, step),
        "compile_s": compile_s,
        "step_ms": 1e3 * seconds[0] / (len(seeds) * scripted.EPISODE_STEPS),
        "physics": {
            "n_substeps": env.config.n_substeps,
            "timestep": env.config.timestep,
            "iterations": int(opt.iterations),
            "ls_iterations": int(opt.ls_iterations),
            "contacts": env.config.contacts,
        },
    }


def render(payload: dict) -> str:
    from envs.fetch import parity

    ref = payload["reference"]
    rows = [
        [
            r["label"],
            r["physics"]["n_substeps"],
            r["physics"]["timestep"],
            f"{r['physics']['iterations']} / {r['physics']['ls_iterations']}",
            r["physics"]["contacts"],
            f"{r['success']:.2f}",
            f"{r['p_value']:.3g}",
            "passes" if r["p_value"] > parity.SCRIPTED_ALPHA else "fails",
            r["differs_from_first"],
            f"{1e3 * r['trajectory']['grip_m']:.2f} / {1e3 * r['trajectory']['object_m']:.2f} "
            f"mm, {'passes' if r['trajectory']['passes'] else 'fails'}",
            f"{r['step_ms']:.1f}",
        ]
        for r in payload["settings"]
    ]
    header = ["setting", "substeps", "timestep", "Newton / line-search iterations", "contacts",
              "port success", "p vs reference", f"test (alpha {parity.SCRIPTED_ALPHA:g})",
              "episodes differing from the first setting",
              "trajectory test: gripper / object error", "CPU ms / step (one world)"]  # fmt: skip
    return "\n".join(
        [
            f"# Scripted-controller parity of physics settings: {payload['task']}",
            "",
            f"Command: `{payload['command']}`  ",
            f"Date: {payload['date']}; jax {payload['versions'].get('jax')}, mujoco "
            f"{payload['versions'].get('mujoco')}; ran on {payload['device']['device_kind']}.",
            "",
            f"{payload['episodes']} episodes each, reset seeds {parity.SCRIPTED_SEED0}..., the "
            f"same seeds for every setting; gymnasium-robotics' own env (C MuJoCo, its physics): "
            f"{sum(ref) / len(ref):.2f}. Base preset: `{payload['physics']}`. The trajectory "
            f"test: the largest gripper / object distance from the reference over "
            f"{parity.TRAJECTORY_STEPS} random actions from its reset with seed "
            f"{parity.TRAJECTORY_SEED} (passes within {1e3 * parity.GRIP_ATOL:g} / "
            f"{1e3 * parity.OBJECT_ATOL:g} mm). The last column is one world "
            "stepped under `jit` on this machine's CPU, for orientation only (not a GPU "
            "figure; `benchmarks/envs.py` times settings batched on a GPU).",
            "",
            _common.markdown_table(header, rows),
            "",
        ]
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="FetchPush", choices=TASKS)
    parser.add_argument("--physics", default="fast", help="the preset the settings start from")
    parser.add_argument(
        "--settings", nargs="+", default=["preset", "ls_iterations=4", "ls_iterations=2"],
        help="comma-separated k=v overrides per setting ('preset': none); keys: "
        + ", ".join(OPTIONS),
    )  # fmt: skip
    parser.add_argument(
        "--episodes", type=int, default=None,
        help="per setting (default: the parity test's, envs.fetch.parity.SCRIPTED_EPISODES)",
    )  # fmt: skip
    parser.add_argument("--quick", action="store_true", help="2 episodes, one setting (smoke)")
    parser.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    args = parser.parse_args(argv)
    if args.quick:
        args.settings, args.episodes = args.settings[:1], 2
    if args.episodes is not None and args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    import envs

    try:  # every setting checked before anything compiles
        settings = [(text, parse_setting(text)) for text in args.settings]
        for _, overrides in settings:
            envs.make_config(args.task, physics=args.physics, **overrides)
    except ValueError as err:
        parser.error(str(err))
    from envs.fetch import parity, scripted

    if args.episodes is None:
        args.episodes = parity.SCRIPTED_EPISODES
    seeds = parity.scripted_seeds(args.episodes)
    ref = scripted.reference_successes(args.task, seeds)
    print(f"{args.task} reference: {sum(ref) / len(ref):.2f}", flush=True)
    done = []
    for text, overrides in settings:
        r = measure_setting(args.task, args.physics, overrides, seeds)
        first = done[0]["successes"] if done else r["successes"]
        done.append(
            {
                "label": text,
                "overrides": overrides,
                **r,
                "success": sum(r["successes"]) / args.episodes,
                "p_value": parity.success_p_value(ref, r["successes"]),
                "differs_from_first": sum(
                    a != b for a, b in zip(first, r["successes"], strict=True)
                ),
            }
        )
        print(
            f"{text}: success {done[-1]['success']:.2f} (p {done[-1]['p_value']:.3g}), "
            f"{r['step_ms']:.1f} ms / step on this CPU",
            flush=True,
        )
        payload = _common.metadata(
            benchmark="presets",
            task=args.task,
            physics=args.physics,
            episodes=args.episodes,
            reference=ref,
            settings=done,
        )
        name = _common.run_name("presets", args.task)
        paths = _common.write_results(args.out, name, payload, render(payload))
    print(f"wrote {paths[0]} and {paths[1]}")


if __name__ == "__main__":
    main()
