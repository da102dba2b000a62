"""Names of the built-in environments (strings only: nothing is imported or built here)."""

from __future__ import annotations

# Tasks add themselves here as their modules land, e.g.
# register("FetchPush", "envs.fetch.push:FetchPush", description="...")
from envs import register

_FETCH = {
    "FetchReach": "move the gripper to a goal position",
    "FetchPush": "push a box to a goal on the table",
    "FetchSlide": "slide a puck to a goal out of reach",
    "FetchPickAndPlace": "grasp a box and move it to a goal on or above the table",
}
for _name, _what in _FETCH.items():
    register(
        _name,
        f"envs.fetch.tasks:{_name}",
        description=f"gymnasium-robotics {_name}-v4 on MJX: {_what} (sparse reward)",
        reference=f"{_name}-v4",
    )
    register(
        f"{_name}Dense",
        f"envs.fetch.tasks:{_name}",
        description=f"gymnasium-robotics {_name}Dense-v4 on MJX: {_what} (dense reward)",
        reference=f"{_name}Dense-v4",
        dense=True,
    )
register(
    "PointReach",
    "envs.point:PointReach",
    description="pure-JAX 2-D point reaching a goal (tests, CPU demo)",
)
register(
    "PointPush",
    "envs.point:PointPush",
    description="pure-JAX 2-D point pushing a puck to a goal",
)

# name -> (class in envs.hand.tasks, what it asks). HandManipulate{Block,Egg,Pen} are the
# reference's aliases of the Full variants.
_HAND = {
    "HandReach": ("HandReach", "move the fingertips to target positions"),
    "HandManipulateBlockRotateZ": ("HandManipulateBlockRotateZ", "rotate a block about z"),
    "HandManipulateBlockRotateParallel": (
        "HandManipulateBlockRotateParallel",
        "rotate a block about z and by an axis-aligned turn",
    ),
    "HandManipulateBlockRotateXYZ": ("HandManipulateBlockRotateXYZ", "rotate a block freely"),
    "HandManipulateBlockFull": ("HandManipulateBlockFull", "move and rotate a block"),
    "HandManipulateBlock": ("HandManipulateBlockFull", "move and rotate a block"),
    "HandManipulateEggRotate": ("HandManipulateEggRotate", "rotate an egg freely"),
    "HandManipulateEggFull": ("HandManipulateEggFull", "move and rotate an egg"),
    "HandManipulateEgg": ("HandManipulateEggFull", "move and rotate an egg"),
    "HandManipulatePenRotate": ("HandManipulatePenRotate", "rotate a pen (own axis ignored)"),
    "HandManipulatePenFull": ("HandManipulatePenFull", "move and rotate a pen"),
    "HandManipulatePen": ("HandManipulatePenFull", "move and rotate a pen"),
}
for _name, (_cls, _what) in _HAND.items():
    _version = "v3" if _name == "HandReach" else "v1"
    register(
        _name,
        f"envs.hand.tasks:{_cls}",
        description=f"gymnasium-robotics {_name}-{_version} on MJX: {_what} (sparse reward)",
        reference=f"{_name}-{_version}",
    )
    register(
        f"{_name}Dense",
        f"envs.hand.tasks:{_cls}",
        description=f"gymnasium-robotics {_name}Dense-{_version} on MJX: {_what} (dense reward)",
        reference=f"{_name}Dense-{_version}",
        dense=True,
    )

_JACO = {
    "JacoReach": "move the grip site to a target box (threshold 0.08 m)",
    "JacoPick": "lift a ball from the table to a goal above it (threshold 0.01 m)",
    "JacoPlace": "put a ball held in the hand on a target box",
    "JacoPickAndPlace": "pick a ball from the table and put it on a target box",
}
for _name, _what in _JACO.items():
    register(_name, f"envs.jaco.tasks:{_name}", description=f"Kinova Jaco on MJX: {_what}")
    register(f"{_name}Dense", f"envs.jaco.tasks:{_name}",
             description=f"Kinova Jaco on MJX: {_what} (dense reward)", dense=True)  # fmt: skip

_PANDA = {
    "PandaReach": "move the end effector to a goal",
    "PandaPush": "push a cube to a goal on the table",
    "PandaSlide": "slide a puck to a goal out of reach",
    "PandaPickAndPlace": "pick a cube and move it to a goal on or above the table",
    "PandaStack": "stack two cubes at a goal",
    "PandaFlip": "turn a cube to a goal orientation",
}
for _name, _what in _PANDA.items():
    register(_name, f"envs.panda.tasks:{_name}",
             description=f"panda-gym {_name}-v3 on MJX: {_what} (sparse reward)",
             reference=f"panda_gym:{_name}-v3")  # fmt: skip
    register(f"{_name}Dense", f"envs.panda.tasks:{_name}",
             description=f"panda-gym {_name}Dense-v3 on MJX: {_what} (dense reward)",
             reference=f"panda_gym:{_name}Dense-v3", dense=True)  # fmt: skip
