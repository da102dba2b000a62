"""Type-safe checks of env config values (the ``Config.__post_init__`` validators use them).

A bool is not a number here and a number is not a bool: ``True > 0`` and ``1 == True`` hold
in Python, so a plain comparison would let ``distance_threshold=True`` or ``n_substeps=True``
through, and a string reaches the comparison as a raw ``TypeError``.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

__all__ = ["check_int", "check_positive", "is_finite_number", "is_int"]


def is_int(value: Any) -> bool:
    """``value`` is a Python int and not a bool."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_finite_number(value: Any) -> bool:
    """``value`` is a real number (int, float or NumPy scalar), not a bool, not inf or nan,
    and representable as a float."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


def check_positive(name: str, value: Any, *, optional: bool = False) -> None:
    """Raises ValueError unless ``value`` is a finite number > 0 (or None if ``optional``);
    the message names ``name``, the bad value and what is allowed."""
    if optional and value is None:
        return
    if not (is_finite_number(value) and value > 0):
        allowed = "None or a finite number > 0" if optional else "a finite number > 0"
        raise ValueError(f"{name} must be {allowed}, got {value!r}")


def check_int(name: str, value: Any, lo: int, *, optional: bool = False) -> None:
    """Raises ValueError unless ``value`` is an int >= ``lo``, not a bool (or None if
    ``optional``); the message names ``name``, the bad value and what is allowed."""
    if optional and value is None:
        return
    if not (is_int(value) and value >= lo):
        allowed = f"None or an int >= {lo}" if optional else f"an int >= {lo}"
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
