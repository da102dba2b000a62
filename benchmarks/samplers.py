"""Cost of one minibatch of every registered replay sampler, on the default JAX device.

    PYTHONPATH=. python benchmarks/samplers.py [--out benchmarks/results] [--quick]
        [--samplers her,dtgsh,dtgsh-lowrank]

For each sampler of :func:`jaxher.samplers.registered` (default options, plus the
``VARIANTS`` below, e.g. DTGSH with its low-rank k-DPP; Fetch-like
sizes: T = 50, obs 25, goal 3, action 4) on a full buffer of random-walk episodes, times
one jitted ``sample`` call, and ``sample`` + ``update`` per step of a jitted ``lax.scan``
of 10 steps carrying the sampler state (the per-gradient-step cost in the learner, where
prioritised samplers write their TD errors back in place) at batch 256 and at a
large batch (4864 = 19 x 256, the reference's 19 workers in one batch), and for samplers
with ``Sampler.sample_ahead`` the same per step when ``AHEAD`` batches are drawn in one
call before their updates (the learner's ``train.sample_ahead``). Reports each as a
ratio to the ``her`` sampler and to one DDPG gradient step (actor and critic 3 x 256
ReLU, Adam; :mod:`jaxher.ddpg`) at the same batch size. The buffer holds 20,000 episodes
(the reference's 1e6 transitions) or 2,000 with ``--quick``, which also uses a smaller
timing budget.

Writes ``<out>/samplers-<device>.json`` (raw numbers, metadata) and ``.md`` after each
sampler, so a run cut short (e.g. by a time limit) keeps the samplers it finished
(``complete`` false, the ones measured listed). ``her``, the ratios' baseline, runs first,
then the ``VARIANTS``, then the rest;
``--samplers`` runs a subset (``her`` is always added).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # checkout root

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import _common
from jaxher import samplers
from jaxher.config import DDPGConfig
from jaxher.ddpg import make_ddpg
from jaxher.networks import make_networks
from jaxher.normalizer import make_input_normalizer
from jaxher.replay import make_episode_buffer
from jaxher.types import Episode

T, OBS, GOAL, ACT = 50, 25, 3, 4
BATCHES = (256, 19 * 256)
SCAN_STEPS = 10  # sample + update steps per timed call
AHEAD = 40  # batches one Sampler.sample_ahead call draws ("auto" at 40 steps a cycle)
# Non-default options worth timing beside the defaults: label -> (sampler, options).
VARIANTS = {"dtgsh-lowrank": ("dtgsh", {"kernel": "lowrank", "rank": 24})}


def compute_reward(achieved_goal, desired_goal):
    d = jnp.linalg.norm(achieved_goal - desired_goal, axis=-1)
    return -(d > 0.05).astype(jnp.float32)


def random_episodes(rng: np.random.Generator, n: int) -> Episode:
    """Fetch-like episodes: the object goal random-walks in a 0.3 m box, with rests."""
    steps = rng.normal(0.0, 0.01, (n, T, GOAL)) * (rng.uniform(size=(n, T, 1)) < 0.5)
    start = rng.uniform(0.0, 0.3, (n, 1, GOAL)) + np.array([1.15, 0.6, 0.42])
    ag = np.concatenate([start, start + np.cumsum(steps, axis=1)], axis=1)
    return Episode(
        obs=jnp.asarray(rng.normal(size=(n, T + 1, OBS)), jnp.float32),
        achieved_goal=jnp.asarray(ag, jnp.float32),
        desired_goal=jnp.asarray(
            rng.uniform(0, 0.3, (n, GOAL)) + np.array([1.15, 0.6, 0.42]), jnp.float32
        ),
        action=jnp.asarray(rng.uniform(-1, 1, (n, T, ACT)), jnp.float32),
        success=jnp.zeros((n,), jnp.float32),
    )


def filled(sampler, capacity_episodes: int, rng: np.random.Generator, chunk: int = 500):
    """A full buffer and the sampler state after inserting every episode."""
    buf = make_episode_buffer(
        capacity=capacity_episodes * T,
        episode_length=T,
        obs_size=OBS,
        goal_size=GOAL,
        action_size=ACT,
    )

    @jax.jit
    def add(state, s_state, episodes, key):
        state, slots = buf.add(state, episodes, key)
        return state, sampler.on_add(s_state, state, slots, episodes)

    state, s_state = buf.init(), sampler.init(buf.spec)
    for i in range(0, capacity_episodes, chunk):  # capacity is a multiple of chunk
        state, s_state = add(state, s_state, random_episodes(rng, chunk), jax.random.key(i))
    return state, s_state


def ddpg_step():
    """One DDPG gradient step (reference networks and optimiser), jitted."""
    cfg = DDPGConfig()
    networks = make_networks(OBS, GOAL, ACT, hidden_sizes=cfg.hidden_sizes, max_u=cfg.max_u)
    normalizer = make_input_normalizer(OBS, GOAL)
    gamma = 1.0 - 1.0 / T
    ddpg = make_ddpg(networks, normalizer, cfg, gamma=gamma, clip_return=1.0 / (1.0 - gamma))
    learner = ddpg.init(jax.random.key(0))
    stats = normalizer.init()
    step = jax.jit(lambda lr, batch: ddpg.update(lr, stats, batch)[0])
    return learner, step


def write(
    out: str,
    meta: dict,
    names: list[str],
    results: dict[str, dict],
    ddpg_times: dict[int, dict],
    capacity: int,
) -> tuple[str, str, str]:
    """Writes the JSON and Markdown of the samplers measured so far (``results``, in the
    order of ``names``); returns both paths and the Markdown."""
    done = [n for n in names if n in results]
    rows = []
    for name in done:
        for batch_size in BATCHES:
            t = results[name][batch_size]["sample_update"]["median_s"]
            her_t = results["her"][batch_size]["sample_update"]["median_s"]
            d = ddpg_times[batch_size]["median_s"]
            ahead = results[name][batch_size].get("sample_ahead")
            ahead_cells = (
                [_common.fmt_time(ahead["median_s"]), f"{ahead['median_s'] / d:.2f}"]
                if ahead
                else ["-", "-"]
            )
            rows.append(
                [
                    name,
                    batch_size,
                    _common.fmt_time(results[name][batch_size]["sample"]["median_s"]),
                    _common.fmt_time(t),
                    f"{t / her_t:.2f}",
                    f"{t / d:.2f}",
                    *ahead_cells,
                    ", ".join(
                        f"{c} {v:.3g}"
                        for c, v in results[name][batch_size].get("checks", {}).items()
                    )
                    or "-",
                ]
            )
    complete = len(done) == len(names)
    payload = {
        **meta,
        "sizes": {"obs": OBS, "goal": GOAL, "action": ACT, "T": T},
        "complete": complete,
        "samplers_requested": names,
        "ddpg_step": {str(b): v for b, v in ddpg_times.items()},
        "samplers": {n: {str(b): v for b, v in results[n].items()} for n in done},
    }
    dev = meta["device"]
    status = (
        []
        if complete
        else [
            f"**Partial**: {len(done)} of the {len(names)} samplers requested were measured "
            f"({', '.join(done)}); the run stopped before "
            f"{', '.join(n for n in names if n not in results)}.",
            "",
        ]
    )
    md = "\n".join(
        [
            f"# Replay samplers: cost of one minibatch ({dev['device_kind']})",
            "",
            f"Command: `{meta['command']}`  ",
            f"Date: {meta['date']}; jax {meta['versions']['jax']}; buffer {capacity} episodes of "
            f"T = {T} (obs {OBS}, goal {GOAL}, action {ACT}); default sampler options, and "
            + ", ".join(f"{k} = {b} with {o}" for k, (b, o) in VARIANTS.items())
            + ".",
            "",
            *status,
            "`sample`: median wall time of one jitted call. `sample + update`: per step of a",
            f"jitted lax.scan of {SCAN_STEPS} steps carrying the sampler state (what the learner",
            "pays per gradient step). Ratios use the latter; `x ddpg step` is relative to one",
            "jitted DDPG gradient step (3 x 256 actor and critic, Adam) at the same batch",
            "size. `checks`: the sampler's own checks of its approximations on these goals",
            "(`Sampler.diagnose`; `dpp_certificate` <= 1: the low-rank k-DPP draws as exactly",
            f"as the exact kernel). `{AHEAD} ahead`: per step of one `Sampler.sample_ahead`",
            f"call drawing {AHEAD} batches, then their {AHEAD} updates (what the learner pays",
            f"with `train.sample_ahead = {AHEAD}`; `-`: samplers whose update reads the TD",
            "errors have none). DDPG step: "
            + ", ".join(
                f"B = {b}: {_common.fmt_time(v['median_s'])}" for b, v in ddpg_times.items()
            )
            + ".",
            "",
            _common.markdown_table(
                [
                    "sampler",
                    "batch",
                    "sample",
                    "sample + update",
                    "x her",
                    "x ddpg step",
                    f"{AHEAD} ahead",
                    "x ddpg step",
                    "checks",
                ],
                rows,
            ),
        ]
    )
    json_path, md_path = _common.write_results(out, "samplers", payload, md)
    return str(json_path), str(md_path), md


def order(selected: str | None) -> list[str]:
    """The samplers to time, ``her`` first, then the variants, then the registered rest.

    Raises:
      ValueError: for a name that is neither registered nor a variant (listing both).
    """
    rest = [n for n in samplers.registered() if n != "her"]
    allowed = ["her", *VARIANTS, *rest]
    if selected is None:
        return allowed
    names = [n.strip() for n in selected.split(",") if n.strip()]
    unknown = [n for n in names if n not in allowed]
    if unknown or not names:
        what = f"unknown {', '.join(map(repr, unknown))}" if unknown else "no names given"
        raise ValueError(f"--samplers: {what}; allowed: {', '.join(allowed)}")
    return [n for n in allowed if n == "her" or n in names]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    parser.add_argument("--quick", action="store_true", help="2,000-episode buffer, short budget")
    parser.add_argument(
        "--samplers",
        default=None,
        metavar="A,B",
        help="comma-separated subset (registered samplers and variants); her always runs",
    )
    args = parser.parse_args(argv)
    try:
        names = order(args.samplers)
    except ValueError as e:
        parser.error(str(e))
    capacity = 2_000 if args.quick else 20_000
    budget = 0.5 if args.quick else 2.0
    rng = np.random.default_rng(0)
    learner, step = ddpg_step()
    meta = _common.metadata(quick=args.quick, capacity_episodes=capacity, episode_length=T)
    results: dict[str, dict] = {}
    ddpg_times: dict[int, dict] = {}
    keys = [jax.random.key(i) for i in range(8)]
    for name in names:
        base, options = VARIANTS.get(name, (name, {}))
        sampler = samplers.make(base, compute_reward=compute_reward, **options)
        state, s_state = filled(sampler, capacity, rng)
        results[name] = {}
        for batch_size in BATCHES:
            sample = jax.jit(lambda k, b, s, n=batch_size, smp=sampler: smp.sample(k, b, s, n))

            def sample_update(k, b, s, n=batch_size, smp=sampler):
                # SCAN_STEPS (sample, update) steps in one lax.scan carrying the sampler
                # state, as the learner does (in-place updates, no per-call state copy);
                # the reward sum keeps every batch alive, rewards stand in for TD errors.
                def body(carry, kk):
                    s, acc = carry
                    batch = smp.sample(kk, b, s, n)
                    return (smp.update(s, batch, batch.reward), acc + batch.reward.sum()), None

                (s, acc), _ = jax.lax.scan(body, (s, 0.0), jax.random.split(k, SCAN_STEPS))
                return s, acc

            def ahead_update(k, b, s, n=batch_size, smp=sampler):
                # AHEAD batches in one call, then their updates in a scan (the learner's
                # train.sample_ahead); the reward sum keeps every batch alive.
                batches = smp.sample_ahead(jax.random.split(k, AHEAD), b, s, n)

                def body(s, batch):
                    return smp.update(s, batch, batch.reward), None

                s, _ = jax.lax.scan(body, s, batches)
                return s, batches.reward.sum()

            sample_update = jax.jit(sample_update)
            args_list = [(k, state, s_state) for k in keys]
            r_sample = _common.time_call(sample, args_list, budget_s=budget)
            r_full = _common.per_unit(
                _common.time_call(sample_update, args_list, budget_s=budget), SCAN_STEPS
            )
            r_ahead = (
                _common.per_unit(
                    _common.time_call(jax.jit(ahead_update), args_list[:3], budget_s=budget),
                    AHEAD,
                )
                if sampler.sample_ahead is not None
                else None
            )
            # the sampler's own checks of its approximations on these goals (Sampler.diagnose;
            # dtgsh-lowrank: its certificate, <= 1 when the draw is as exact as dtgsh's)
            checks = jax.jit(lambda k, b, s, n=batch_size, smp=sampler: smp.diagnose(k, b, s, n))(
                keys[0], state, s_state
            )
            results[name][batch_size] = {
                "sample": r_sample,
                "sample_update": r_full,
                **({"sample_ahead": {**r_ahead, "steps": AHEAD}} if r_ahead else {}),
                "checks": {c: float(v) for c, v in checks.items()},
            }
            if batch_size not in ddpg_times:
                batches = [sample(k, state, s_state) for k in keys[:2]]
                ddpg_times[batch_size] = _common.time_call(
                    step, [(learner, b) for b in batches], budget_s=budget
                )
            print(
                f"{name:6s} B={batch_size:5d} sample {_common.fmt_time(r_sample['median_s'])}"
                f"  sample+update {_common.fmt_time(r_full['median_s'])}"
                + (f"  {AHEAD} ahead {_common.fmt_time(r_ahead['median_s'])}" if r_ahead else ""),
                flush=True,
            )
        del state, s_state
        json_path, md_path, md = write(args.out, meta, names, results, ddpg_times, capacity)
    print(md)
    print(f"wrote {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
