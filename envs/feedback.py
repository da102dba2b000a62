"""The feedback laws of the ports' scripted controllers (:mod:`envs.fetch.scripted`,
:mod:`envs.panda.scripted`): numpy, stateless, one robot's tunings passed in.

Positions are world-frame ``(3,)`` arrays: ``grip`` the end effector (gripper), ``obj`` the
object, ``goal`` the desired goal. Actions are position-control actions in ``[-1, 1]``: a
displacement of the end-effector target (``gain`` actions per metre of error), then the
gripper entries, if the robot has any.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pick_and_place", "push", "towards"]


def towards(gain: float, grip: np.ndarray, target: np.ndarray, *gripper: float) -> np.ndarray:
    """The action moving ``grip`` to ``target`` (``gain`` per metre, clipped), then ``gripper``."""
    return np.clip(np.append(gain * (target - grip), gripper), -1.0, 1.0)


def push(
    grip: np.ndarray,
    obj: np.ndarray,
    goal: np.ndarray,
    *,
    gain: float,
    behind: float,
    in_place_along: float,
    in_place_across: float,
    push_dz: float,
    far: float,
    hover: float,
    approach_along: float,
    gripper: tuple[float, ...] = (),
) -> np.ndarray:
    """Go behind the object (opposite the goal), lower, then push it along the goal direction,
    steering it back onto the line to the goal.

    Args:
      behind: distance behind the object to line up at (m).
      in_place_along, in_place_across: the grip is in place to push when it is more than
        ``-in_place_along`` behind the object and within ``in_place_across`` of the line.
      push_dz: height of the push above the object's centre (m).
      far: beyond this from the lining-up point the grip travels at ``hover`` above the
        object, unless it is already more than ``-approach_along`` behind it.
      gripper: the gripper entries of every action.
    """
    to_goal = goal[:2] - obj[:2]
    dist = np.linalg.norm(to_goal)
    u = to_goal / max(dist, 1e-6)
    side = np.array([-u[1], u[0]])
    rel = grip[:2] - obj[:2]
    along, across = rel @ u, rel @ side
    start = obj[:2] - behind * u
    if along < in_place_along and abs(across) < in_place_across:
        # In place: push, steering the object back onto the line to the goal.
        target_xy = grip[:2] + min(dist, 0.05) * u - 0.5 * across * side
        return towards(gain, grip, np.append(target_xy, obj[2] + push_dz), *gripper)
    away = np.linalg.norm(grip[:2] - start) > far
    z = obj[2] + hover if away and along > approach_along else obj[2] + push_dz
    return towards(gain, grip, np.append(start, z), *gripper)


def pick_and_place(
    grip: np.ndarray,
    obj: np.ndarray,
    width: float,
    goal: np.ndarray,
    *,
    gain: float,
    hold_width: float,
    hover: float,
    hold_radius: float = 0.02,
) -> np.ndarray:
    """Open above the object, descend, close, carry it to the goal (action ``(4,)``, the last
    entry the gripper: 1 opens, -1 closes).

    Args:
      width: the finger opening; the object counts as held within ``hold_radius`` of the
        grip with the opening below ``hold_width``.
      hover: height above the object to line up at (m).
    """
    rel = obj - grip
    holding = np.linalg.norm(rel) < hold_radius and width < hold_width
    if holding:
        return towards(gain, grip, goal, -1.0)
    if np.linalg.norm(rel[:2]) > 0.01:
        return towards(gain, grip, np.append(obj[:2], obj[2] + hover), 1.0)
    if rel[2] < -0.005:
        return towards(gain, grip, obj, 1.0)
    return np.array([0.0, 0.0, 0.0, -1.0])
