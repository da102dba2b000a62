"""MJX ports of the gymnasium-robotics Shadow Dexterous Hand tasks (Plappert et al., 2018,
"Multi-Goal Reinforcement Learning: Challenging Robotics Environments and Request for
Research"): HandReach and the block, egg and pen HandManipulate tasks."""

from envs.hand.base import HandConfig, HandEnv, HandManipulateEnv, HandReachEnv, HandTask
from envs.hand.tasks import (
    HandManipulateBlockFull,
    HandManipulateBlockRotateParallel,
    HandManipulateBlockRotateXYZ,
    HandManipulateBlockRotateZ,
    HandManipulateEggFull,
    HandManipulateEggRotate,
    HandManipulatePenFull,
    HandManipulatePenRotate,
    HandReach,
)

__all__ = [
    "HandConfig",
    "HandEnv",
    "HandManipulateBlockFull",
    "HandManipulateBlockRotateParallel",
    "HandManipulateBlockRotateXYZ",
    "HandManipulateBlockRotateZ",
    "HandManipulateEggFull",
    "HandManipulateEggRotate",
    "HandManipulateEnv",
    "HandManipulatePenFull",
    "HandManipulatePenRotate",
    "HandReach",
    "HandReachEnv",
    "HandTask",
]
