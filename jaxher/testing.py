"""Helpers for testing: trace counting (no-retrace checks) and refused imports (checks that
code runs without a package that is installed here)."""

from __future__ import annotations

import functools
import importlib.abc
import sys
from collections.abc import Callable, Iterable
from typing import Any

import jax

__all__ = ["TraceCounter", "count_traces", "refuse_imports"]


class TraceCounter:
    """Wraps ``fn`` so that every *trace* (not every call) increments ``count``.

    Python side effects run only while JAX traces, so ``count`` is the number of times
    the wrapped function was (re)compiled under ``jax.jit``.

        counter = TraceCounter(fn)
        f = jax.jit(counter)
        f(x); f(x2)            # same shapes and dtypes
        assert counter.count == 1
    """

    def __init__(self, fn: Callable[..., Any]):
        self.fn = fn
        self.count = 0
        functools.update_wrapper(self, fn)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self.count += 1
        return self.fn(*args, **kwargs)


def count_traces(fn: Callable[..., Any], *calls: tuple, **jit_kwargs: Any) -> int:
    """Jits ``fn``, calls it with each argument tuple in ``calls``, returns the trace count."""
    counter = TraceCounter(fn)
    jitted = jax.jit(counter, **jit_kwargs)
    for args in calls:
        jax.block_until_ready(jitted(*args))
    return counter.count


class _Refuse(importlib.abc.MetaPathFinder):
    def __init__(self, top_level: frozenset[str], reason: str):
        self.top_level, self.reason = top_level, reason

    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in self.top_level:
            raise ModuleNotFoundError(f"No module named {name!r} ({self.reason})", name=name)
        return None


def refuse_imports(top_level: Iterable[str], reason: str = "refused") -> None:
    """Makes every later import of the named top-level packages (and their submodules) raise
    ``ModuleNotFoundError``, as on a machine without them; for a fresh process (a subprocess
    test), since modules imported already stay importable.

    Args:
      top_level: top-level module names, e.g. ``{"mujoco", "brax"}``.
      reason: said in the error after the module's name.
    """
    sys.meta_path.insert(0, _Refuse(frozenset(top_level), reason))
