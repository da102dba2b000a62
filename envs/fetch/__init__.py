"""MJX ports of the gymnasium-robotics Fetch tasks (Plappert et al., 2018, "Multi-Goal
Reinforcement Learning: Challenging Robotics Environments and Request for Research")."""

from envs.fetch.base import FetchConfig, FetchEnv, FetchTask
from envs.fetch.tasks import FetchPickAndPlace, FetchPush, FetchReach, FetchSlide

__all__ = [
    "FetchConfig",
    "FetchEnv",
    "FetchPickAndPlace",
    "FetchPush",
    "FetchReach",
    "FetchSlide",
    "FetchTask",
]
