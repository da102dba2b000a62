"""The four gymnasium-robotics Fetch tasks (v4), constants from their ``__init__``."""

from __future__ import annotations

from envs.fetch.base import REACH_PHYSICS, FetchEnv, FetchTask

__all__ = ["FetchPickAndPlace", "FetchPush", "FetchReach", "FetchSlide"]

_ROBOT_AT_TABLE = (
    ("robot0:slide0", (0.405,)),
    ("robot0:slide1", (0.48,)),
    ("robot0:slide2", (0.0,)),
)
_ROBOT_AT_SLIDE = (
    ("robot0:slide0", (0.05,)),
    ("robot0:slide1", (0.48,)),
    ("robot0:slide2", (0.0,)),
)


class FetchReach(FetchEnv):
    """Move the gripper to a goal position (gymnasium-robotics ``FetchReach-v4``)."""

    PHYSICS = REACH_PHYSICS
    task = FetchTask(
        xml="fetch/reach.xml",
        has_object=False,
        block_gripper=True,
        gripper_extra_height=0.2,
        target_in_the_air=True,
        target_offset=(0.0, 0.0, 0.0),
        obj_range=0.15,
        target_range=0.15,
        initial_qpos=(("robot0:slide0", (0.4049,)), *_ROBOT_AT_TABLE[1:]),
    )


class FetchPush(FetchEnv):
    """Push a box to a goal on the table (gymnasium-robotics ``FetchPush-v4``)."""

    task = FetchTask(
        xml="fetch/push.xml",
        has_object=True,
        block_gripper=True,
        gripper_extra_height=0.0,
        target_in_the_air=False,
        target_offset=(0.0, 0.0, 0.0),
        obj_range=0.15,
        target_range=0.15,
        initial_qpos=(*_ROBOT_AT_TABLE, ("object0:joint", (1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0))),
    )


class FetchSlide(FetchEnv):
    """Hit a puck so that it slides to a goal out of reach (``FetchSlide-v4``)."""

    task = FetchTask(
        xml="fetch/slide.xml",
        has_object=True,
        block_gripper=True,
        gripper_extra_height=-0.02,
        target_in_the_air=False,
        target_offset=(0.4, 0.0, 0.0),
        obj_range=0.1,
        target_range=0.3,
        initial_qpos=(*_ROBOT_AT_SLIDE, ("object0:joint", (1.7, 1.1, 0.41, 1.0, 0.0, 0.0, 0.0))),
    )


class FetchPickAndPlace(FetchEnv):
    """Grasp a box and move it to a goal on or above the table (``FetchPickAndPlace-v4``)."""

    task = FetchTask(
        xml="fetch/pick_and_place.xml",
        has_object=True,
        block_gripper=False,
        gripper_extra_height=0.2,
        target_in_the_air=True,
        target_offset=(0.0, 0.0, 0.0),
        obj_range=0.15,
        target_range=0.15,
        initial_qpos=(*_ROBOT_AT_TABLE, ("object0:joint", (1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0))),
    )
