"""Trained policies as small files: the actor and the input normaliser of one seed.

A policy directory holds ``policy.msgpack`` (the actor's flax params and the normaliser's
statistics, :mod:`flax.serialization`) and ``policy.json`` (what is needed to rebuild and
use them: env, sizes, normaliser constants, and how the policy was trained and scored).
Nothing of the critic, the optimiser or the replay buffer is kept, so a 3 x 256 actor is
about half a megabyte.

    policy = jaxher.pretrained.load("FetchPush")          # shipped with the package
    policy = jaxher.pretrained.load("runs/push/policy")   # or any exported directory
    act = jaxher.pretrained.actor_fn(policy)              # (obs, goal) -> action, jitted
    action = act(state.obs["observation"], state.obs["desired_goal"])

Policies shipped in the package live in ``jaxher/policies/<name>/``; :func:`available`
lists them. :func:`export` writes one from a run directory.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

__all__ = [
    "Policy",
    "act",
    "actor_fn",
    "as_states",
    "available",
    "episode_program",
    "export",
    "export_seeds",
    "from_run",
    "load",
    "policy_meta",
    "save",
]

FORMAT = 1
"""Version of the files' layout; :func:`load` refuses others."""

_PACKAGED = Path(__file__).parent / "policies"
_PARAMS = "policy.msgpack"
_META = "policy.json"
_REQUIRED = ("env", "obs_size", "goal_size", "action_size", "hidden_sizes", "max_u",
             "norm_eps", "norm_clip", "clip_obs")  # fmt: skip


class Policy(NamedTuple):
    """A deterministic goal-conditioned policy ``pi(o, g)`` and what it was trained on."""

    actor: Any  # flax params of the actor (no seed axis)
    stats: Any  # jaxher.normalizer.InputStats of observation and goal
    meta: Mapping[str, Any]  # env, env_options, sizes, normaliser constants, provenance


def available() -> tuple[str, ...]:
    """Names of the policies shipped in the package, sorted."""
    if not _PACKAGED.is_dir():
        return ()
    return tuple(sorted(p.name for p in _PACKAGED.iterdir() if (p / _META).is_file()))


def _networks(meta: Mapping[str, Any]):
    from jaxher.networks import make_networks
    from jaxher.normalizer import make_input_normalizer

    normalizer = make_input_normalizer(
        meta["obs_size"],
        meta["goal_size"],
        eps=meta["norm_eps"],
        clip_range=meta["norm_clip"],
        clip_raw=meta["clip_obs"],
    )
    networks = make_networks(
        meta["obs_size"],
        meta["goal_size"],
        meta["action_size"],
        hidden_sizes=tuple(meta["hidden_sizes"]),
        max_u=meta["max_u"],
    )
    return normalizer, networks


def _template(meta: Mapping[str, Any]):
    import jax

    normalizer, networks = _networks(meta)
    actor, _ = networks.init(jax.random.PRNGKey(0))
    return {"actor": actor, "stats": normalizer.init()}


def act(policy: Policy, obs: Any, goal: Any) -> Any:
    """``pi(o, g)``: the deterministic action for observations ``(..., obs_size)`` and
    goals ``(..., goal_size)``; pure, so it can be jitted, vmapped or closed over.

    Raises:
      ValueError: when ``obs`` or ``goal`` does not end in the policy's sizes.
    """
    meta = policy.meta
    for what, x, size in (("obs", obs, meta["obs_size"]), ("goal", goal, meta["goal_size"])):
        if x.shape[-1:] != (size,):
            raise ValueError(
                f"{what} has shape {tuple(x.shape)}; {meta['env']}'s policy takes (..., {size})"
            )
    normalizer, networks = _networks(meta)
    o, g = normalizer.normalize(policy.stats, obs, goal)
    return networks.actor(policy.actor, o, g)


def actor_fn(policy: Policy) -> Callable[[Any, Any], Any]:
    """:func:`act` of ``policy`` as a jitted ``(obs, goal) -> action``."""
    import jax

    return jax.jit(lambda obs, goal: act(policy, obs, goal))


def episode_program(
    env: Any, policy: Policy, num_envs: int, fields: tuple[str, ...] | None = None
) -> Callable:
    """A jitted ``(actor, stats, key, tasks=None) -> result``: one episode of ``num_envs``
    envs under the deterministic policy, in one vmapped (on a CPU, for MJX envs,
    ``lax.map``-ped) rollout; with ``tasks`` ``(num_envs, d)``, from those task vectors
    (``env.task_space``, e.g. a grid of goals).

    Args:
      env: the policy's env (``envs.make(policy.meta["env"], ...)``).
      policy: its sizes and normaliser constants (the arrays are the program's arguments,
        so one program serves every policy of the same shapes).
      num_envs: envs side by side.
      fields: names of ``State.pipeline_state`` fields to keep at every step (e.g.
        :func:`envs.render.state_fields`); None keeps none.

    Returns:
      The program. Its result is each env's final ``is_success`` (``(num_envs,)``), and
      with ``fields`` first ``(fields, obs)``: the kept fields and the goal dicts of the
      reset and every step, time axis first (``(T + 1, num_envs, ...)``); see
      :func:`as_states`.
    """
    import jax
    import jax.numpy as jnp

    from envs.base import default_batching, over_envs
    from jaxher import xla

    batching = default_batching(env)
    reset, step = over_envs(env.reset, batching), over_envs(env.step, batching)
    meta = policy.meta

    def snapshot(s):
        return {k: getattr(s.pipeline_state, k) for k in fields}, s.obs

    def episode(actor, stats, key, tasks=None):
        pi = Policy(actor, stats, meta)
        keys = jax.random.split(key, num_envs)
        s0 = reset(keys) if tasks is None else reset(keys, tasks)

        def body(s, _):
            s = step(s, act(pi, s.obs["observation"], s.obs["desired_goal"]))
            return s, (snapshot(s) if fields else None)

        last, steps = jax.lax.scan(body, s0, None, length=env.episode_length)
        if not fields:
            return last.info["is_success"]
        first = jax.tree.map(lambda x: x[None], snapshot(s0))
        frames = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), first, steps)
        return frames, last.info["is_success"]

    return jax.jit(episode, compiler_options=xla.compiler_options(jax.default_backend()))


def as_states(fields: Mapping[str, Any], obs: Mapping[str, Any]) -> Any:
    """The ``(fields, obs)`` of :func:`episode_program` (host arrays) as states that
    :func:`envs.render.render` reads (``.pipeline_state.<field>`` and ``.obs``)."""
    from types import SimpleNamespace

    return SimpleNamespace(pipeline_state=SimpleNamespace(**fields), obs=dict(obs))


def policy_meta(config: Any, derived: Any) -> dict[str, Any]:
    """The meta a :class:`Policy` needs to act: the env's name, the sizes and the
    normaliser constants of a run's ``config`` (:class:`jaxher.Config`) and its
    ``derived`` options (``Trainer.derived``)."""
    ddpg = config.ddpg
    return {
        "env": config.train.env,
        "obs_size": derived.obs_size,
        "goal_size": derived.goal_size,
        "action_size": derived.action_size,
        "hidden_sizes": list(ddpg.hidden_sizes),
        "max_u": ddpg.max_u,
        "norm_eps": ddpg.norm_eps,
        "norm_clip": ddpg.norm_clip,
        "clip_obs": ddpg.clip_obs,
    }


def save(directory: str | os.PathLike, actor: Any, stats: Any, meta: Mapping[str, Any]) -> Path:
    """Writes a policy directory (created if absent; its two files replaced).

    Args:
      directory: where ``policy.msgpack`` and ``policy.json`` go.
      actor, stats: the actor's params and the normaliser's ``InputStats`` (no seed axis).
      meta: at least ``env``, the sizes, ``hidden_sizes``, ``max_u`` and the normaliser
        constants (``norm_eps``, ``norm_clip``, ``clip_obs``); anything else JSON-able
        (training command, card, scores) is kept as given.

    Returns:
      The directory.

    Raises:
      ValueError: when ``meta`` lacks a required key or the arrays do not fit it.
    """
    import flax.serialization
    import jax
    import numpy as np

    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise ValueError(f"meta lacks {missing}; required: {list(_REQUIRED)}")
    tree = {"actor": jax.device_get(actor), "stats": jax.device_get(stats)}
    template = _template(meta)
    got = jax.tree.map(np.shape, tree)
    want = jax.tree.map(np.shape, template)
    if jax.tree.structure(got) != jax.tree.structure(want) or got != want:
        raise ValueError(f"the arrays do not fit {meta['env']}'s meta: {got} against {want}")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    body = dict(meta, format=FORMAT, hidden_sizes=list(meta["hidden_sizes"]))
    tmp = out / (_PARAMS + ".tmp")
    tmp.write_bytes(flax.serialization.to_bytes(tree))
    tmp.replace(out / _PARAMS)
    tmp = out / (_META + ".tmp")
    tmp.write_text(json.dumps(body, indent=2, sort_keys=True) + "\n")
    tmp.replace(out / _META)
    return out


def load(name_or_path: str | os.PathLike) -> Policy:
    """A policy by its packaged name (see :func:`available`) or its directory.

    Raises:
      FileNotFoundError: when it is neither, naming the packaged policies.
      ValueError: when the files are of another format or do not fit their meta.
    """
    import flax.serialization
    import jax
    import numpy as np

    path = Path(name_or_path)
    if not (path / _META).is_file():
        packaged = _PACKAGED / str(name_or_path)
        if (packaged / _META).is_file() and os.sep not in str(name_or_path):
            path = packaged
        else:
            raise FileNotFoundError(
                f"no policy at {str(name_or_path)!r}: not a directory holding {_META} nor "
                f"a packaged policy; packaged: {list(available())}"
            )
    meta = json.loads((path / _META).read_text())
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: policy format {meta.get('format')!r}, expected {FORMAT}")
    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise ValueError(f"{path / _META} lacks {missing}")
    template = _template(meta)
    try:
        tree = flax.serialization.from_bytes(template, (path / _PARAMS).read_bytes())
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path / _PARAMS} does not fit its meta: {e}") from e
    # from_bytes takes the stored arrays whatever their shapes: compare them here
    got, want = (jax.tree.map(np.shape, t) for t in (tree, template))
    if jax.tree.structure(got) != jax.tree.structure(want) or got != want:
        raise ValueError(f"{path / _PARAMS} does not fit its meta: {got} against {want}")
    return Policy(actor=tree["actor"], stats=tree["stats"], meta=meta)


def _final_success(run_dir: Path, n_seeds: int) -> list[float]:
    summary = json.loads((run_dir / "summary.json").read_text())
    rates = (summary.get("final") or {}).get("test_success_rate")
    if not isinstance(rates, list) or len(rates) != n_seeds:
        return [math.nan] * n_seeds
    return [float(r) for r in rates]


def export(
    run_dir: str | os.PathLike,
    directory: str | os.PathLike | None = None,
    *,
    seed: int | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Writes the policy of one seed of a run's newest intact checkpoint.

    Args:
      run_dir: a run directory (``jaxher train`` / ``runner.start``).
      directory: where to write (default ``<run_dir>/policy``).
      seed: which of the run's seeds (its value, e.g. ``0``); default the seed with the
        highest final test success (the first of equals).
      extra: JSON-able facts to keep in the meta (e.g. ``{"card": "H100"}``).

    Returns:
      The directory written.

    Raises:
      ValueError: when ``seed`` is not one of the run's seeds.
    """
    from jaxher import runner

    run_dir = Path(run_dir)
    plan = runner.read_plan(run_dir)
    seeds = list(plan.seeds)
    if seed is not None and seed not in seeds:
        raise ValueError(f"seed {seed!r} is not one of the run's seeds {seeds}")
    rates = _final_success(run_dir, len(seeds))
    if seed is None:
        ranked = [(-r if not math.isnan(r) else math.inf, i) for i, r in enumerate(rates)]
        index = min(ranked)[1]
    else:
        index = seeds.index(seed)
    policy = _seed_policy(run_dir, *runner.load(run_dir), index, rates)
    meta = {**policy.meta, **(extra or {})}
    return save(directory or run_dir / "policy", policy.actor, policy.stats, meta)


SEEDS_DIR = "policies"
"""Where :func:`export_seeds` writes a run's policies by default: ``<run_dir>/policies``."""


def export_seeds(
    run_dir: str | os.PathLike,
    directory: str | os.PathLike | None = None,
    *,
    loaded: tuple[Any, Any, Any] | None = None,
) -> tuple[Path, ...]:
    """Writes every seed's policy of a run, ``<directory>/seed-<s>`` for seed ``s``, each as
    :func:`export` writes one (``jaxher eval --pretrained DIR``, :func:`load`).

    Args:
      run_dir: a run directory.
      directory: default ``<run_dir>/policies``.
      loaded: as for :func:`from_run`.

    Returns:
      The directories written, in the run's seed order.

    Raises:
      FileNotFoundError: when the directory holds no run or no checkpoint.
    """
    out = Path(directory) if directory is not None else Path(run_dir) / SEEDS_DIR
    return tuple(
        save(out / f"seed-{policy.meta['seed']}", *policy)
        for policy in from_run(run_dir, loaded=loaded)
    )


def from_run(
    run_dir: str | os.PathLike, *, loaded: tuple[Any, Any, Any] | None = None
) -> tuple[Policy, ...]:
    """The policies of every seed of a run's newest intact checkpoint, in the run's seed
    order, each with the meta :func:`export` would write (the checkpoint is read once).

    Args:
      run_dir: a run directory.
      loaded: the run's ``(plan, trainer, state)`` already in memory (those of
        :func:`jaxher.runner.load`, or a ``RunResult``'s at the end of training), so that
        the checkpoint is not read; default its newest intact checkpoint.

    Raises:
      FileNotFoundError: when the directory holds no run or no checkpoint.
    """
    from jaxher import runner

    run_dir = Path(run_dir)
    plan, trainer, state = runner.load(run_dir) if loaded is None else loaded
    rates = _final_success(run_dir, len(plan.seeds))
    return tuple(
        _seed_policy(run_dir, plan, trainer, state, i, rates) for i in range(len(plan.seeds))
    )


def _seed_policy(run_dir: Path, plan, trainer, state, index: int, rates) -> Policy:
    """Seed ``index``'s :class:`Policy` of a loaded run (``runner.load``)."""
    import jax

    pick = lambda tree: jax.tree.map(lambda x: x[index], tree)
    d = trainer.derived
    summary = json.loads((run_dir / "summary.json").read_text())
    meta = {
        **policy_meta(plan.config, d),
        "env_options": dict(plan.env_options),
        "seed": plan.seeds[index],
        "sampler": plan.config.train.sampler,
        "preset": plan.preset,
        "epochs": int(jax.device_get(state.epoch)[index]),
        "env_steps": int(jax.device_get(state.episodes)[index]) * d.episode_length,
        "test_success_rate": rates[index],
        "device": summary.get("device"),
        "train_s": sum(float(i.get("train_s") or 0) for i in summary.get("invocations", [])),
    }
    gym = summary.get("gymnasium")
    if isinstance(gym, Mapping):
        meta["gymnasium"] = gym
    return Policy(pick(state.learner.actor), pick(state.stats), meta)
