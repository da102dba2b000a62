"""The Fetch ports' parity criteria against gymnasium-robotics, defined once.

``tests/test_fetch.py`` asserts them; ``benchmarks/presets.py`` reports them for candidate
physics settings. Both read them from here, so a setting that the benchmark marks "passes"
is one that the tests accept.

Two checks decide whether a physics setting of a Fetch port is faithful:

- the trajectory check (open loop, :func:`envs.reference.lockstep`): from the reference's
  reset with :data:`TRAJECTORY_SEED`, :data:`TRAJECTORY_STEPS` uniform random actions; the
  gripper stays within :data:`GRIP_ATOL` of the reference's and the object within
  :data:`OBJECT_ATOL`, at every step;
- the scripted check (closed loop, :mod:`envs.fetch.scripted`): the hand-written controller's
  success over :data:`SCRIPTED_EPISODES` episodes (reset seeds from :data:`SCRIPTED_SEED0`) in
  the port and in the reference; the chi-square two-proportion test
  (:func:`success_p_value`) must not reject equal rates at :data:`SCRIPTED_ALPHA`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from envs._checks import is_int

__all__ = [
    "GRIP_ATOL",
    "OBJECT_ATOL",
    "SCRIPTED_ALPHA",
    "SCRIPTED_EPISODES",
    "SCRIPTED_SEED0",
    "TRAJECTORY_SEED",
    "TRAJECTORY_STEPS",
    "scripted_seeds",
    "success_p_value",
]

TRAJECTORY_SEED = 7
TRAJECTORY_STEPS = 6
# The gripper drifts ~0.3 mm per step from the reference's. Measured cause: on the same ported
# model MJX's weld-row reference acceleration differs from C's once the arm moves (identical
# efc_pos, J and D; aref differs by ~0.1%), a MJX-vs-C difference, not a port edit; C on the
# ported model follows the reference within 0.15 mm (torso and head fixed, box gripper).
GRIP_ATOL = 3e-3  # m
# Objects at rest stay within float32 noise of the reference's while untouched.
OBJECT_ATOL = 1e-3  # m

SCRIPTED_SEED0 = 10_000
SCRIPTED_EPISODES = 100
SCRIPTED_ALPHA = 1e-3


def scripted_seeds(episodes: int = SCRIPTED_EPISODES) -> range:
    """The reset seeds of the scripted-controller check's ``episodes`` episodes, from
    :data:`SCRIPTED_SEED0` (the test and ``benchmarks/presets.py`` reset the same envs)."""
    if not (is_int(episodes) and episodes >= 1):
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    return range(SCRIPTED_SEED0, SCRIPTED_SEED0 + episodes)


def success_p_value(a: Sequence[int], b: Sequence[int]) -> float:
    """The chi-square two-proportion test's p-value for equal success rates.

    Pearson's chi-square test of homogeneity on the 2 x 2 table of successes and failures,
    with Yates' continuity correction (Yates, 1934, "Contingency tables involving small
    numbers and the chi-square test": each |observed - expected| less 0.5, not below 0;
    ``scipy.stats.chi2_contingency``'s default for one degree of freedom).

    Args:
      a: successes (0 / 1) of one setting, one per episode.
      b: successes (0 / 1) of the other.

    Returns:
      The p-value; 1.0 when the table has an empty column (both always succeed, or both
      always fail: nothing to tell apart).

    Raises:
      ValueError: for an empty ``a`` or ``b``, or a value other than 0 and 1.
    """
    from scipy import stats

    table = []
    for label, outcomes in (("a", a), ("b", b)):
        outcomes = np.asarray(outcomes)
        if outcomes.ndim != 1 or outcomes.size == 0 or not np.isin(outcomes, (0, 1)).all():
            raise ValueError(f"{label} must be a non-empty sequence of 0 / 1, got {outcomes}")
        table.append([int(outcomes.sum()), int(outcomes.size - outcomes.sum())])
    table = np.array(table)
    if not np.all(table.sum(0) > 0):
        return 1.0
    return float(stats.chi2_contingency(table)[1])
