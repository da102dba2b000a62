"""The gymnasium-robotics Hand tasks (Reach v3, Manipulate v1): constants of their ids."""

from __future__ import annotations

from envs.hand.base import HandManipulateEnv, HandReachEnv, HandTask

__all__ = [
    "HandManipulateBlockFull",
    "HandManipulateBlockRotateParallel",
    "HandManipulateBlockRotateXYZ",
    "HandManipulateBlockRotateZ",
    "HandManipulateEggFull",
    "HandManipulateEggRotate",
    "HandManipulatePenFull",
    "HandManipulatePenRotate",
    "HandReach",
]

_BLOCK = "hand/manipulate_block.xml"
_EGG = "hand/manipulate_egg.xml"
_PEN = "hand/manipulate_pen.xml"


class HandReach(HandReachEnv):
    """Move the fingertips to target positions (``HandReach-v3``)."""

    task = HandTask(xml="hand/reach.xml", episode_length=50)


class HandManipulateBlockRotateZ(HandManipulateEnv):
    """Rotate a block about z to a target (``HandManipulateBlockRotateZ-v1``)."""

    task = HandTask(xml=_BLOCK, target_position="ignore", target_rotation="z")


class HandManipulateBlockRotateParallel(HandManipulateEnv):
    """Rotate a block about z and by an axis-aligned turn (``...RotateParallel-v1``)."""

    task = HandTask(xml=_BLOCK, target_position="ignore", target_rotation="parallel")


class HandManipulateBlockRotateXYZ(HandManipulateEnv):
    """Rotate a block to any target orientation (``HandManipulateBlockRotateXYZ-v1``)."""

    task = HandTask(xml=_BLOCK, target_position="ignore", target_rotation="xyz")


class HandManipulateBlockFull(HandManipulateEnv):
    """Move and rotate a block to a target pose (``HandManipulateBlock[Full]-v1``)."""

    task = HandTask(xml=_BLOCK, target_position="random", target_rotation="xyz")


class HandManipulateEggRotate(HandManipulateEnv):
    """Rotate an egg to any target orientation (``HandManipulateEggRotate-v1``)."""

    task = HandTask(xml=_EGG, target_position="ignore", target_rotation="xyz")


class HandManipulateEggFull(HandManipulateEnv):
    """Move and rotate an egg to a target pose (``HandManipulateEggFull-v1``, ``...Egg-v1``)."""

    task = HandTask(xml=_EGG, target_position="random", target_rotation="xyz")


_PEN_TASK = dict(
    xml=_PEN,
    target_rotation="xyz",
    randomize_initial_rotation=False,
    ignore_z_target_rotation=True,
    distance_threshold=0.05,
)


class HandManipulatePenRotate(HandManipulateEnv):
    """Rotate a pen to a target orientation, its own axis ignored (``...PenRotate-v1``)."""

    task = HandTask(target_position="ignore", **_PEN_TASK)


class HandManipulatePenFull(HandManipulateEnv):
    """Move and rotate a pen to a target pose (``HandManipulatePenFull-v1``, ``...Pen-v1``)."""

    task = HandTask(target_position="random", **_PEN_TASK)
