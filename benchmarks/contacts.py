"""Which geom pairs gymnasium-robotics' own Fetch envs touch (C MuJoCo, CPU), per task and policy.

    python benchmarks/contacts.py [--episodes 800] [--scripted-episodes 300]   # ~20 min, 2 cores

The port's collision filter (``envs.fetch.base.build_model``) decides which geom pairs MJX
checks every substep; MJX's JAX code computes the contacts of every such pair and solves
every constraint row they make, touching or not, so a pair the task never touches costs
each physics step for nothing. This counts, over every substep of whole episodes of the
reference env (``gymnasium.make``, its own model and physics), the contacts at penetration
(``dist < 0``; the reference's 1 mm margins make earlier, inactive ones) by geom pair: the
episodes in which a pair touched and the substeps it touched in. Policies: uniform random
actions, and the scripted controllers of ``envs.fetch.scripted`` where a task has one (they
push a block into place and pick one up, so they press the gripper into the table and hold
the block, which random actions rarely do).

Each row also says whether the port checks the pair under ``contacts="all"`` and under
``contacts="touched"`` (``FetchConfig.contacts``): a pair the reference touched that a port
option does not check is a contact that option cannot make. Geoms are named as the reference
names them, an unnamed one by its body (``body:table0``); robot links the port removes or
replaces keep their reference names. Writes ``<out>/contacts-<device>.json`` / ``.md``
(the device only says where the script ran: these are C MuJoCo's contacts, not timings).
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _common

# Tasks and their scripted controller (None: random actions only).
TASKS = {
    "FetchReach": None,
    "FetchPush": "push",
    "FetchSlide": None,
    "FetchPickAndPlace": "pick_and_place",
}
CONTACT_OPTIONS = ("all", "touched")


def port_pairs(task: str, contacts: str) -> set[tuple[str, str]]:
    """The geom pairs the port of ``task`` checks under ``contacts``, labelled as the
    reference labels its geoms (the port keeps the names of the geoms it keeps)."""
    import envs
    from envs.fetch.base import contact_pairs

    return set(contact_pairs(envs.make(task, contacts=contacts).mj_model))


def count_contacts(task: str, policy: str, episodes: int, seed: int) -> dict:
    """Touching pairs over every substep of ``episodes`` reference episodes of ``task`` under
    ``policy`` (``"random"`` or a function name of :mod:`envs.fetch.scripted`)."""
    import mujoco
    import numpy as np

    from envs import reference
    from envs.fetch import scripted
    from envs.fetch.base import geom_label

    env = reference.make_reference(task)
    raw = env.unwrapped
    model, data = raw.model, raw.data
    labels = [geom_label(model, g) for g in range(model.ngeom)]
    substeps = collections.Counter()
    in_episode: set[tuple[str, str]] = set()
    episode_counts = collections.Counter()
    most = 0

    def step(action):  # the reference's _mujoco_step, one substep at a time
        nonlocal most
        for _ in range(raw.n_substeps):
            mujoco.mj_step(model, data)
            most = max(most, data.ncon)
            touching = {
                tuple(sorted((labels[c.geom1], labels[c.geom2])))
                for c in data.contact[: data.ncon]
                if c.dist < 0
            }
            substeps.update(touching)
            in_episode.update(touching)

    raw._mujoco_step = step
    rng = np.random.default_rng(seed)
    act = getattr(scripted, policy) if policy != "random" else None
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        in_episode.clear()
        done = False
        while not done:
            action = rng.uniform(-1.0, 1.0, 4) if act is None else act(obs)
            obs, _, terminated, truncated, _ = env.step(np.asarray(action, np.float32))
            done = terminated or truncated
        episode_counts.update(in_episode)
    env.close()
    total = int(raw.n_substeps) * episodes * int(env.spec.max_episode_steps)
    return {
        "episodes": episodes,
        "substeps": total,
        "max_contacts": most,
        "pairs": {f"{a} | {b}": [episode_counts[(a, b)], substeps[(a, b)]] for a, b in substeps},
    }


def _rows(task: str, policy: str, counts: dict, checked: dict[str, set]) -> list[dict]:
    touched = {tuple(k.split(" | ")) for k in counts["pairs"]}
    rows = []
    for pair in sorted(touched | set().union(*checked.values())):
        episodes, substeps = counts["pairs"].get(" | ".join(pair), [0, 0])
        rows.append(
            {
                "task": task,
                "policy": policy,
                "pair": list(pair),
                "episodes": episodes,
                "substeps": substeps,
                **{f"port_{c}": pair in checked[c] for c in CONTACT_OPTIONS},
            }
        )
    return rows


def render(payload: dict) -> str:
    """Markdown of a results payload (one table per task and policy, then the checks)."""
    lines = [
        "# Contacts of gymnasium-robotics' Fetch envs by geom pair (C MuJoCo)",
        "",
        f"Command: `{payload['command']}`  ",
        f"Date: {payload['date']}; mujoco {payload['versions'].get('mujoco')}, "
        f"gymnasium-robotics {payload['gymnasium_robotics']}; ran on "
        f"{payload['device']['device_kind']} (C MuJoCo's contacts, not timings).",
        "",
        "Per task and policy: the episodes in which a geom pair touched (dist < 0 at some "
        "substep), the substeps in which it did, and whether the port checks the pair under "
        '`contacts="all"` / `"touched"`. Pairs only the port checks appear with zeros.',
    ]
    for run in payload["runs"]:
        lines += [
            "",
            f"## {run['task']}, {run['policy']} ({run['episodes']} episodes, "
            f"{run['substeps']:,} substeps; at most {run['max_contacts']} contacts at once)",
            "",
        ]
        body = [
            [
                " / ".join(r["pair"]),
                r["episodes"],
                f"{r['substeps']:,}",
                *("yes" if r[f"port_{c}"] else "no" for c in CONTACT_OPTIONS),
            ]
            for r in sorted(run["rows"], key=lambda r: (-r["substeps"], r["pair"]))
        ]
        header = ["pair", "episodes", "substeps", 'port "all"', 'port "touched"']
        lines.append(_common.markdown_table(header, body))
    lines += ["", "## What the port options leave out", ""]
    for c in CONTACT_OPTIONS:
        missed = sorted(
            {
                f"{' / '.join(r['pair'])} ({r['task']})"
                for run in payload["runs"]
                for r in run["rows"]
                if r["episodes"] and not r[f"port_{c}"]
            }
        )
        lines.append(f'- `contacts="{c}"` does not check pairs the reference touched: '
                     + (", ".join(missed) if missed else "none"))  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--episodes", type=int, default=800, help="random-action episodes")
    parser.add_argument(
        "--scripted-episodes", type=int, default=300, help="episodes of each scripted controller"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--quick", action="store_true", help="2 episodes of FetchReach (a smoke run)"
    )
    parser.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    args = parser.parse_args(argv)
    if args.quick:
        args.tasks, args.episodes, args.scripted_episodes = ["FetchReach"], 2, 2
    if args.episodes < 1 or args.scripted_episodes < 0:
        parser.error(
            f"--episodes must be >= 1 and --scripted-episodes >= 0, got {args.episodes}, "
            f"{args.scripted_episodes}"
        )
    runs = []
    for task in args.tasks:
        checked = {c: port_pairs(task, c) for c in CONTACT_OPTIONS}
        policies = [("random", args.episodes)]
        if TASKS[task] and args.scripted_episodes:
            policies.append((TASKS[task], args.scripted_episodes))
        for policy, episodes in policies:
            t0 = time.perf_counter()
            counts = count_contacts(task, policy, episodes, args.seed)
            runs.append(
                {
                    "task": task,
                    "policy": policy,
                    "seconds": time.perf_counter() - t0,
                    **{k: counts[k] for k in ("episodes", "substeps", "max_contacts")},
                    "rows": _rows(task, policy, counts, checked),
                }
            )
            print(
                f"{task}, {policy}: {episodes} episodes in {runs[-1]['seconds']:.0f} s", flush=True
            )
            payload = _common.metadata(
                benchmark="contacts",
                gymnasium_robotics=_common._version("gymnasium-robotics"),
                runs=runs,
            )
            paths = _common.write_results(args.out, "contacts", payload, render(payload))
    print(f"wrote {paths[0]} and {paths[1]}")


if __name__ == "__main__":
    main()
