"""Helpers for testing jitted code: trace counting (no-retrace checks)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax

__all__ = ["TraceCounter", "count_traces"]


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
