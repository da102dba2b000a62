"""Presets and the one resolve step of a run: preset -> user overrides -> derived options.

    plan = jaxher.presets.resolve("FetchPush", seeds=3)        # on a GPU: the "fast" preset
    plan = jaxher.presets.resolve("FetchPush", preset="reference", overrides={"train.epochs": 5})
    print(plan.describe())

A :class:`Plan` is everything a run needs besides its directory: the validated
:class:`~jaxher.config.Config`, the env options, the seeds vmapped together and the preset it
came from. It is printed in ``jaxher train``'s header and stored in the run's
``config.json``; :mod:`jaxher.runner` trains it.

Presets (:data:`PRESETS`):

``auto`` (default)
    ``cpu`` on a CPU backend, ``fast`` on an accelerator.
``cpu``
    The quick demo: on the pure-JAX toy tasks a schedule that learns in well under a minute
    on two cores; on an MJX task a smoke-sized run (MJX costs milliseconds a physics step on
    a CPU, and its envs are stepped one after the other there, see ``train.env_batching``).
``fast``
    The fastest configuration that passes the ports' parity checks, for one GPU: 512 envs a
    seed (a cycle is ``T`` sequential env steps, so more envs buy wall-clock until the step's
    latency stops being the bound), 4 cycles an epoch, ``40 x 512 / 38 = 539`` gradient steps
    of batch ``19 x 256`` a cycle (the reference's replay ratio), target networks updated
    every 40 gradient steps as in the reference's cycle, the reference's 190 test episodes
    and 19 workers' buffers; MuJoCo Warp (``impl="warp"``) when ``warp-lang`` is installed;
    the ``"fast"`` physics preset where it passed its task-level checks
    (:data:`FAST_PHYSICS_VALIDATED`, evidence in ``docs/envs.md``), the reference physics
    elsewhere.
``reference``
    The published setup: one epoch of 19 MPI workers (38 episodes a cycle, 40 gradient steps
    of batch 19 x 256, 50 cycles, 10 for FetchReach; :mod:`jaxher.config`), reference physics,
    MJX's JAX code.
``smoke``
    Toy sizes for any env (one short epoch): checks that a configuration runs, learns nothing.

Every value stays overridable: ``overrides`` (``--set``) win over the preset, env options
(``--env-option``) over the preset's.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from collections.abc import Mapping, Sequence
from typing import Any

from jaxher.config import Config, largest_env_batch, with_overrides

__all__ = [
    "FAST_PHYSICS_VALIDATED",
    "PRESETS",
    "Plan",
    "preset_sizes",
    "resolve",
    "resolve_preset",
    "warp_installed",
]

PRESETS: dict[str, str] = {
    "auto": "cpu on a CPU backend, fast on an accelerator",
    "cpu": "quick CPU demo sizes (smoke-sized on MJX tasks)",
    "fast": "512 envs a seed, the reference's replay ratio, MuJoCo Warp and validated physics",
    "reference": "the published setup: 19 workers' sizes, reference physics, MJX's JAX code",
    "smoke": "toy sizes for any env: one short epoch that checks a configuration runs",
}
"""Preset names and what each is."""

_CHECKED = (
    "FetchPush",
    "FetchPickAndPlace",
    "HandManipulateBlockRotateXYZ",
    "HandManipulatePenRotate",
)
FAST_PHYSICS_VALIDATED: frozenset[str] = frozenset([*_CHECKED, *(f"{n}Dense" for n in _CHECKED)])
"""Envs whose ``physics="fast"`` preset passed a task-level check (FetchPush and
FetchPickAndPlace: the scripted controllers succeed alike in gymnasium-robotics and in the
port; FetchPickAndPlace, HandManipulateBlockRotateXYZ and HandManipulatePenRotate: trained
policies score alike in gymnasium-robotics under its physics and under the preset;
``docs/envs.md``). The ``fast`` training preset uses the reference physics on every other env."""

WORKERS = 19
"""MPI workers of the published HER runs, whose sizes the ``reference`` and ``fast`` presets
keep (:mod:`jaxher.config`)."""
FAST_ENVS = 512
"""Envs a seed of the ``fast`` preset."""


def warp_installed() -> bool:
    """Whether ``warp-lang`` (MuJoCo Warp's runtime) is importable; nothing is imported."""
    return importlib.util.find_spec("warp") is not None


def resolve_preset(preset: str, backend: str) -> str:
    """``preset`` with ``"auto"`` resolved for ``backend``.

    Raises:
      ValueError: for an unknown preset, naming the allowed ones.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; allowed: {', '.join(PRESETS)}")
    if preset == "auto":
        return "cpu" if backend == "cpu" else "fast"
    return preset


def _is_toy(env: str) -> bool:
    """A pure-JAX toy task (no simulator): every env that is not a MuJoCo model."""
    from envs.mjx_base import MjxGoalEnv

    return not issubclass(_env_class(env), MjxGoalEnv)


def _env_class(env: str) -> Any:
    import envs

    return envs.spec(env).resolve()


def preset_sizes(preset: str, env: str) -> dict[str, Any]:
    """The config overrides of a (resolved, not ``"auto"``) preset for ``env``."""
    reach = env.startswith("FetchReach")
    if preset == "cpu":
        if _is_toy(env):
            return {
                "train.num_envs": 16,
                "train.cycles_per_epoch": 10,
                "train.grad_steps_per_cycle": 16,
                "train.batch_size": 256,
                "train.n_test_episodes": 100,
                "train.epochs": 15,
                "replay.capacity": 100_000,
                "ddpg.hidden_sizes": (64, 64),
            }
        return {
            "train.num_envs": 2,
            "train.cycles_per_epoch": 2,
            "train.grad_steps_per_cycle": 4,
            "train.n_test_episodes": 2,
            "train.epochs": 1,
            "replay.capacity": 10_000,
        }
    if preset == "smoke":
        return {
            "train.num_envs": 2,
            "train.cycles_per_epoch": 1,
            "train.grad_steps_per_cycle": 2,
            "train.batch_size": 64,  # DTGSH's and CHER's batches are multiples of their k = 64
            "train.n_test_episodes": 2,
            "train.epochs": 1,
            "replay.capacity": 2_000,
            "ddpg.hidden_sizes": (16, 16),
        }
    sizes = {
        "train.batch_size": 256 * WORKERS,
        "train.n_test_episodes": 10 * WORKERS,
        "replay.capacity": 1_000_000 * WORKERS,
    }
    if preset == "reference":
        return {
            **sizes,
            "train.num_envs": 2 * WORKERS,
            "train.cycles_per_epoch": 10 if reach else 50,
        }
    # fast: FAST_ENVS a seed, gradient steps scaled to keep the reference's replay ratio
    # (40 steps of its 2 x WORKERS episodes), targets at the reference's pace of 40 steps.
    return {
        **sizes,
        "train.num_envs": FAST_ENVS,
        "train.cycles_per_epoch": 2 if reach else 4,
        "train.grad_steps_per_cycle": round(40 * FAST_ENVS / (2 * WORKERS)),
        "train.target_update_every": 40,
    }


def _preset_env_options(preset: str, env: str) -> tuple[dict[str, Any], dict[str, str]]:
    """The env options of a resolved preset and notes on what it chose, by option name."""
    if preset != "fast" or _is_toy(env):
        return {}, {}
    cls, options, notes = _env_class(env), {}, {}
    fields = {f.name for f in dataclasses.fields(cls.Config)}
    if "fast" in getattr(cls, "PHYSICS", {}):
        if env in FAST_PHYSICS_VALIDATED:
            options["physics"] = "fast"
        else:
            notes["physics"] = (
                f"{env}: reference physics (its 'fast' physics preset has not passed a "
                "task-level check; see docs/envs.md)"
            )
    if "impl" in fields:
        if warp_installed():
            options["impl"] = "warp"
            notes["impl"] = (
                "MuJoCo Warp: a seed's run is not repeated bit for bit, its atomics run in any "
                "order (--warp-deterministic run-to-run orders them; docs/reproducibility.md); "
                "--env-option impl=jax for MJX's JAX code"
            )
        else:
            notes["impl"] = (
                "MJX's JAX code: MuJoCo Warp is several times faster on a GPU; install it with "
                "pip install -e '.[warp]'"
            )
    return options, notes


@dataclasses.dataclass(frozen=True)
class Plan:
    """A resolved run: what :mod:`jaxher.runner` trains, printed and stored with the run.

    Attributes:
      config: the validated config (sampler options resolved: the task's defaults under the
        user's).
      env_options: ``envs.make`` options of ``config.train.env`` (MuJoCo Warp's ``naconmax``
        filled in for the worlds that one batched call steps).
      seeds: the PRNG seeds trained together, vmapped in one program.
      preset: the resolved preset name.
      backend: the JAX backend it was resolved for.
      notes: what the preset chose and why, one line each.
    """

    config: Config
    env_options: Mapping[str, Any]
    seeds: tuple[int, ...] = (0,)
    preset: str = "cpu"
    backend: str = "cpu"
    notes: tuple[str, ...] = ()

    def __post_init__(self):
        if not isinstance(self.config, Config):
            raise ValueError(f"Plan.config must be a jaxher Config, got {self.config!r}")
        seeds = self.seeds
        if (
            not isinstance(seeds, tuple)
            or not seeds
            or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)
        ):
            raise ValueError(f"Plan.seeds must be a non-empty tuple of ints, got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"Plan.seeds must be distinct, got {seeds}")
        bad = [s for s in seeds if not -(2**63) <= s < 2**63]
        if bad:
            raise ValueError(f"seeds must be in [-2**63, 2**63) (jax.random.key), got {bad}")

    def with_epochs(self, epochs: int) -> Plan:
        """A copy that trains ``epochs`` epochs in all."""
        return dataclasses.replace(
            self, config=with_overrides(self.config, {"train.epochs": epochs})
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``config.json``); :meth:`from_dict` inverts it."""
        from jaxher.rundir import config_to_dict

        return {
            "config": config_to_dict(self.config),
            "env_options": dict(self.env_options),
            "seeds": list(self.seeds),
            "preset": self.preset,
            "backend": self.backend,
            "notes": list(self.notes),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Plan:
        from jaxher.rundir import config_from_dict

        return cls(
            config=config_from_dict(d["config"]),
            env_options=dict(d.get("env_options", {})),
            seeds=tuple(d["seeds"]),
            preset=d.get("preset", "cpu"),
            backend=d.get("backend", "cpu"),
            notes=tuple(d.get("notes", ())),
        )

    def same_run(self, other: Plan) -> bool:
        """Whether ``other`` trains the same run (up to its number of epochs)."""
        a, b = self.to_dict(), other.to_dict()
        for d in (a, b):
            d["config"]["train"].pop("epochs")
            d.pop("notes")
            d.pop("backend")
        return a == b

    def describe(self, derived: Any = None) -> str:
        """The plan in a few lines (``derived``: the trainer's :class:`~jaxher.config.Derived`
        adds the episode length, replay ratio and batching)."""
        cfg, t, r = self.config, self.config.train, self.config.replay
        options = ", ".join(f"{k}={v}" for k, v in self.env_options.items()) or "defaults"
        seeds = ", ".join(map(str, self.seeds))
        lines = [
            f"env {t.env} ({options}), sampler {t.sampler}, preset {self.preset}, "
            f"backend {self.backend}, seeds {seeds}",
        ]
        per_cycle = f"per cycle {t.num_envs} episodes"
        ratio = ""
        if derived is not None:
            per_cycle += f" of {derived.episode_length} steps"
            ratio = f" (replay ratio {derived.replay_ratio:.1f})"
        target = f", targets every {t.target_update_every} steps" if t.target_update_every else ""
        lines.append(
            f"  {t.epochs} epochs x {t.cycles_per_epoch} cycles; {per_cycle}, "
            f"{t.grad_steps_per_cycle} gradient steps of batch {t.batch_size}{ratio}{target}"
        )
        lines.append(
            f"  buffer {r.capacity} transitions ({r.replacement}), relabel {r.strategy} "
            f"(k={r.replay_k}), networks {cfg.ddpg.hidden_sizes}, {t.n_test_episodes} test "
            "episodes an epoch"
            + (
                f" ({derived.test_rollout} rollout), envs batched by {derived.batching}"
                if derived is not None
                else ""
            )
        )
        if t.sampler_options:
            lines.append(f"  sampler options {dict(t.sampler_options)}")
        if t.shards > 1:
            lines.append(
                f"  {t.shards} data-parallel shards: per shard {t.num_envs // t.shards} envs, "
                f"batch {t.batch_size // t.shards}, {t.n_test_episodes // t.shards} test episodes"
            )
        lines += [f"  note: {n}" for n in self.notes]
        if _is_toy(t.env):
            lines.append(f"  ({t.env} is a pure-JAX toy task: the CPU demo, not a robot)")
        return "\n".join(lines)


def _round_to(value: int, multiple: int) -> int:
    return -(-value // multiple) * multiple


def resolve(
    env: str = "PointReach",
    *,
    preset: str = "auto",
    sampler: str | None = None,
    seeds: int | Sequence[int] = 1,
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
    env_options: Mapping[str, Any] | None = None,
    backend: str | None = None,
    devices: int = 1,
) -> Plan:
    """Resolves a run once: preset sizes -> ``sampler`` -> ``overrides`` -> derived options.

    Args:
      env: registered env name (:func:`envs.registered`).
      preset: one of :data:`PRESETS`.
      sampler: replay sampler name (default: the config's, ``"her"``); ``overrides`` may set
        ``train.sampler`` too.
      seeds: how many seeds to train together (``seed, seed + 1, ...``), or the seeds.
      seed: the first seed when ``seeds`` is a count.
      overrides: dotted config keys (:func:`jaxher.config.with_overrides`), applied over the
        preset; ``train.shards`` defaults to ``devices``.
      env_options: ``envs.make`` options, over the preset's.
      backend: the JAX backend (default ``jax.default_backend()``).
      devices: local devices the shards will run on (the preset's sizes are rounded up to
        multiples of the shards).

    Returns:
      The :class:`Plan`.

    Raises:
      ValueError: for an unknown env, preset, sampler, config key or env option, or a bad
        value, naming the allowed ones; nothing is built or compiled.
    """
    import envs

    if backend is None:
        import jax

        backend = jax.default_backend()
    if not isinstance(env, str) or env not in envs.registered():
        raise ValueError(f"unknown env {env!r}; allowed: {', '.join(envs.registered())}")
    name = resolve_preset(preset, backend)
    user = dict(overrides or {})
    shards = user.get("train.shards", devices)
    sizes = preset_sizes(name, env)
    if isinstance(shards, int) and not isinstance(shards, bool) and shards > 1:
        for key in ("train.num_envs", "train.batch_size", "train.n_test_episodes"):
            if key in sizes:
                sizes[key] = _round_to(sizes[key], shards)
        sizes["train.shards"] = shards
    values: dict[str, Any] = {"train.env": env, **sizes}
    if sampler is not None:
        values["train.sampler"] = sampler
    values.update(user)
    cfg = with_overrides(Config(), values)
    if cfg.train.env != env:
        raise ValueError(f"train.env {cfg.train.env!r} differs from the env {env!r} given")
    from jaxher.train import sampler_options

    cfg = with_overrides(cfg, {"train.sampler_options": sampler_options(cfg)})
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {seeds}")
        seed_list = tuple(range(seed, seed + seeds))
    else:
        seed_list = tuple(seeds)
    options, notes_by_option = _preset_env_options(name, env)
    options.update(env_options or {})
    # a note on a choice the caller's env options replaced would describe another run
    notes = [t for k, t in notes_by_option.items() if k not in (env_options or {})]
    if options.get("impl") == "warp" and cfg.train.shards > 1:
        raise ValueError(
            f"impl='warp' runs on one device; got train.shards = {cfg.train.shards} "
            "(train on one device, or use impl='jax')"
        )
    from envs import impl as mjx_impl

    # One batched Warp call steps the rollout's envs (the tests' too when they share it) of
    # every seed trained together.
    worlds = len(seed_list) * largest_env_batch(cfg.train)
    options = mjx_impl.with_naconmax(env, options, worlds)
    envs.make_config(env, **options)  # validates the options without building the model
    return Plan(cfg, options, seed_list, name, backend, tuple(notes))


def epochs_for(plan: Plan, env_steps_per_seed: float, episode_length: int) -> int:
    """Epochs of ``plan``'s sizes that collect at least ``env_steps_per_seed`` env steps a seed."""
    t = plan.config.train
    per_epoch = t.cycles_per_epoch * t.num_envs * episode_length
    return max(1, math.ceil(env_steps_per_seed / per_epoch - 1e-9))
