"""Imports ``mujoco.mjx`` without the two lines it prints when warp-lang is not installed.

MJX 3.11's ``mujoco/mjx/warp/__init__.py`` tries ``import warp`` at import time and, where
that fails, prints ``Failed to import warp: No module named 'warp'`` and the same for
``mujoco_warp`` to stdout. warp-lang is our optional ``[warp]`` extra, so in the default
install every ``import envs`` (through ``brax.envs.base``, which imports MJX) printed what
reads as an error though nothing is wrong; a run that asks for ``impl="warp"`` without
warp-lang gets its own error that says what to install (:func:`envs.impl.check_options`).
Only those two exact lines are dropped: anything else the import prints, including the
same lines with another cause (warp-lang installed but failing to load), reaches stdout as
before.
"""

from __future__ import annotations

import contextlib
import io
import sys

__all__ = ["WARP_ABSENT_LINES", "drop_warp_absent_lines", "import_mjx"]

WARP_ABSENT_LINES = (
    "Failed to import warp: No module named 'warp'",
    "Failed to import mujoco_warp: No module named 'warp'",
)


def drop_warp_absent_lines(text: str) -> str:
    """``text`` less the lines equal to one of :data:`WARP_ABSENT_LINES`."""
    kept = [
        line
        for line in text.splitlines(keepends=True)
        if line.rstrip("\n") not in WARP_ABSENT_LINES
    ]
    return "".join(kept)


def import_mjx() -> None:
    """Imports ``mujoco.mjx`` once, holding back only :data:`WARP_ABSENT_LINES` from what it
    prints (a no-op where it is already imported: the lines were printed then, if at all).
    What it printed is written out even where the import raises."""
    if "mujoco.mjx" in sys.modules:
        return
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            import mujoco.mjx  # noqa: F401
    finally:
        sys.stdout.write(drop_warp_absent_lines(printed.getvalue()))
