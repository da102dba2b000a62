"""jaxher environments: MJX ports of the gymnasium-robotics tasks and pure-JAX toy tasks.

    >>> import envs
    >>> env = envs.make("PointReach")
    >>> envs.registered()  # doctest: +ELLIPSIS
    (...)

Importing this package registers names only; nothing is built, compiled or loaded until
:func:`make` is called.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from typing import Any

from envs.base import GoalEnv, State, goal_obs

__all__ = ["EnvSpec", "GoalEnv", "State", "goal_obs", "make", "register", "registered", "spec"]


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """A registered environment: a ``GoalEnv`` class (or ``"module:Class"``) and defaults.

    Attributes:
      name: registry name, e.g. ``"FetchPush"``.
      entry_point: the ``GoalEnv`` subclass, or its import path ``"package.module:Class"``
        (resolved lazily so that importing :mod:`envs` loads no simulator).
      defaults: config field values this name sets on top of ``Class.Config()``.
      description: one line for listings.
      reference: the gymnasium id of the env this one ports (e.g. ``"FetchPush-v4"``;
        ``"module:id"`` when a package other than gymnasium-robotics registers it, e.g.
        ``"panda_gym:PandaPush-v3"``), for :mod:`envs.reference`; None for envs of our own.
    """

    name: str
    entry_point: Any
    defaults: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    description: str = ""
    reference: str | None = None

    def resolve(self) -> type[GoalEnv]:
        if isinstance(self.entry_point, str):
            module, _, attr = self.entry_point.partition(":")
            return getattr(importlib.import_module(module), attr)
        return self.entry_point


_REGISTRY: dict[str, EnvSpec] = {}


def register(
    name: str,
    entry_point: Any,
    *,
    description: str = "",
    reference: str | None = None,
    overwrite: bool = False,
    **defaults: Any,
) -> EnvSpec:
    """Registers an environment under ``name`` so that :func:`make` can build it.

    Args:
      name: the registry name.
      entry_point: a ``GoalEnv`` subclass with a ``Config`` dataclass, or ``"module:Class"``.
      description: one line shown by listings.
      reference: the gymnasium id of the env this one ports, if any (``EnvSpec.reference``).
      overwrite: replace an existing registration instead of raising.
      **defaults: config values for this name (checked against ``Class.Config`` at make time).

    Returns:
      The stored :class:`EnvSpec`.

    Raises:
      ValueError: if ``name`` is already registered and ``overwrite`` is false.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"env name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"env {name!r} is already registered; pass overwrite=True to replace it")
    entry = EnvSpec(name, entry_point, dict(defaults), description, reference)
    _REGISTRY[name] = entry
    return entry


def registered() -> tuple[str, ...]:
    """Names of every registered environment, sorted."""
    return tuple(sorted(_REGISTRY))


def spec(name: str) -> EnvSpec:
    """The :class:`EnvSpec` registered as ``name``; ``ValueError`` names the known ones."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown env {name!r}; registered envs: {', '.join(registered())}"
        ) from None


def make_config(name: str, **overrides: Any) -> Any:
    """The resolved config :func:`make` would use (validated, nothing built).

    ``physics=PRESET`` (for envs whose class defines ``PHYSICS``) expands to the preset's
    config values; explicit overrides win over them.
    """
    entry = spec(name)
    cls = entry.resolve()
    fields = {f.name for f in dataclasses.fields(cls.Config)}
    preset = {}
    if "physics" in overrides:
        overrides = dict(overrides)
        choice = overrides.pop("physics")
        presets = getattr(cls, "PHYSICS", {})
        if not isinstance(choice, str) or choice not in presets:
            allowed = ", ".join(map(repr, sorted(presets))) or "none (this env has no presets)"
            raise ValueError(f"physics must be one of {allowed} for env {name!r}, got {choice!r}")
        preset = dict(presets[choice])
    values = {**entry.defaults, **preset, **overrides}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for env {name!r}; "
            f"allowed: {', '.join(sorted(fields))}"
        )
    try:
        return cls.Config(**values)
    except ValueError as err:  # the Config validators; name the env unless they already do
        message = str(err)
        if message.startswith(f"{cls.__name__}."):
            raise
        raise ValueError(f"{name}: {message}") from None


def make(name: str, **overrides: Any) -> GoalEnv:
    """Builds the environment registered as ``name``.

    Args:
      name: a name from :func:`registered`.
      **overrides: values for fields of the env's ``Config`` (e.g. ``dense=True``), and
        ``physics=PRESET`` for a named group of them (e.g. ``physics="fast"`` for Fetch).

    Returns:
      The environment, ready to ``jax.jit(env.reset)`` / ``jax.jit(env.step)``.

    Raises:
      ValueError: for an unknown name, an unknown option or an invalid option value
        (e.g. ``"FetchPush: distance_threshold must be a finite number > 0, got 'abc'"``),
        before any model is built; the message names the bad value and the allowed ones.
    """
    cls = spec(name).resolve()
    return cls(make_config(name, **overrides))


def _register_builtin() -> None:
    from envs import _registrations  # noqa: F401  (pure name registrations)


_register_builtin()
