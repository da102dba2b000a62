"""Replay samplers: ``make(name, **options) -> Sampler``.

    >>> from jaxher import samplers
    >>> sampler = samplers.make("her", compute_reward=env.compute_reward)  # doctest: +SKIP

Every sampler takes the keyword options ``compute_reward`` (the env's), ``strategy`` and
``replay_k`` (hindsight relabelling, :mod:`jaxher.her`) plus its own.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from jaxher.samplers import cher, dtgsh, hebp, hgr, per
from jaxher.samplers.base import Sampler, SamplerState
from jaxher.samplers.cher import make_cher_sampler
from jaxher.samplers.dtgsh import make_dtgsh_sampler
from jaxher.samplers.hebp import make_hebp_sampler
from jaxher.samplers.her import make_her_sampler
from jaxher.samplers.hgr import make_hgr_sampler
from jaxher.samplers.per import make_per_sampler

__all__ = [
    "COMMON_OPTIONS",
    "SAMPLERS",
    "Sampler",
    "SamplerState",
    "can_sample_ahead",
    "make",
    "options",
    "registered",
    "task_options",
]

SAMPLERS: dict[str, Callable[..., Sampler]] = {
    "her": make_her_sampler,
    "dtgsh": make_dtgsh_sampler,
    "hebp": make_hebp_sampler,
    "per": make_per_sampler,
    "hgr": make_hgr_sampler,
    "cher": make_cher_sampler,
}


_TASK_TABLES = {"dtgsh": dtgsh, "hebp": hebp, "per": per, "hgr": hgr, "cher": cher}


def task_options(name: str, env_name: str) -> dict[str, Any]:
    """The reference's per-task options of sampler ``name`` for ``env_name`` (often ``{}``).

    E.g. ``task_options("dtgsh", "HandManipulateBlockRotateXYZ")`` gives the rotation-only
    goals, sigma 0.1 and no clip of the DTGSH runs. :func:`jaxher.train.make_train` applies
    these under the user's ``train.sampler_options``.
    """
    if name not in SAMPLERS:
        raise ValueError(f"unknown sampler {name!r}; allowed: {', '.join(registered())}")
    module = _TASK_TABLES.get(name)
    return module.options_for(env_name) if module is not None else {}


def registered() -> tuple[str, ...]:
    """Names accepted by :func:`make`, sorted."""
    return tuple(sorted(SAMPLERS))


COMMON_OPTIONS = ("compute_reward", "strategy", "replay_k")  # every sampler's, first


def options(name: str) -> tuple[str, ...]:
    """The keyword options of sampler ``name``: :data:`COMMON_OPTIONS`, then its own."""
    if name not in SAMPLERS:
        raise ValueError(f"unknown sampler {name!r}; allowed: {', '.join(registered())}")
    return tuple(
        p.name
        for p in inspect.signature(SAMPLERS[name]).parameters.values()
        if p.kind is inspect.Parameter.KEYWORD_ONLY
    )


def make(name: str, **options_: Any) -> Sampler:
    """Builds the sampler registered as ``name`` with keyword ``options_``.

    Raises:
      ValueError: for an unknown name or option (naming the allowed ones), a
        ``compute_reward`` that is not callable, or a bad value.
    """
    allowed = options(name)
    unknown = sorted(set(options_) - set(allowed))
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for sampler {name!r}; "
            f"allowed: {', '.join(allowed)}"
        )
    if not callable(options_.get("compute_reward")):
        raise ValueError(
            f"sampler {name!r} needs compute_reward=env.compute_reward (a callable), got "
            f"{options_.get('compute_reward')!r}"
        )
    return SAMPLERS[name](**options_)


def can_sample_ahead(name: str) -> bool:
    """Whether sampler ``name`` has ``Sampler.sample_ahead`` (its ``update`` only counts
    steps, so a cycle's minibatches can be drawn before its gradient steps): ``her``,
    ``dtgsh``, ``hebp`` and ``cher``; not ``per`` and ``hgr``, whose priorities follow
    each step's TD errors."""
    if name not in SAMPLERS:
        raise ValueError(f"unknown sampler {name!r}; allowed: {', '.join(registered())}")
    return SAMPLERS[name](compute_reward=_no_reward).sample_ahead is not None


def _no_reward(achieved_goal, desired_goal):
    raise AssertionError("can_sample_ahead builds a sampler it never calls")
