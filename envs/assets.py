"""The gymnasium-robotics MuJoCo assets and the MjSpec edits that make them run under MJX.

The XML files are read from the installed ``gymnasium_robotics`` package, located with
:func:`importlib.util.find_spec` so that the package (which eagerly imports its multi-agent
module, pettingzoo and every env class) is never imported. Every edit is a small function
on a :class:`mujoco.MjSpec`; the task modules compose them and say why each one is needed.
Nothing here runs at import time.
"""

from __future__ import annotations

import importlib.util
import pathlib
from collections.abc import Iterable, Sequence

import mujoco
import numpy as np

from envs._checks import check_int, check_positive

__all__ = [
    "JACOBIANS",
    "REFERENCE_PHYSICS",
    "asset_path",
    "assets_dir",
    "box_from_mesh_geom",
    "check_physics_options",
    "delete_joints_fix_bodies",
    "element_id",
    "joint_address",
    "load_spec",
    "map_state",
    "prism_mesh_vertices",
    "reset_weld_data",
    "set_physics",
    "zero_margins",
]

REFERENCE_PHYSICS = {
    "timestep": 0.002,
    "n_substeps": 20,
    "iterations": None,
    "ls_iterations": None,
    "jacobian": "auto",
}
"""The "reference" physics preset: gymnasium-robotics' settings for every Fetch and Hand task
(20 x 0.002 s per control step; the XML's solver settings)."""

# MjSpec's jacobian option by name (mjtJacobian order).
JACOBIANS = {"dense": 0, "sparse": 1, "auto": 2}


def assets_dir() -> pathlib.Path:
    """Directory ``gymnasium_robotics/envs/assets`` of the installed package (not imported).

    Raises:
      ModuleNotFoundError: if gymnasium-robotics is not installed.
      FileNotFoundError: if the package has no ``envs/assets`` directory.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(
            "gymnasium-robotics is not installed; jaxher reads its MuJoCo XML assets "
            "(pip install gymnasium-robotics==1.4.2)"
        )
    for location in spec.submodule_search_locations:
        path = pathlib.Path(location) / "envs" / "assets"
        if path.is_dir():
            return path
    raise FileNotFoundError(
        f"no envs/assets directory under {list(spec.submodule_search_locations)}"
    )


def asset_path(relative: str) -> pathlib.Path:
    """Path of an asset file, e.g. ``asset_path("fetch/push.xml")``; raises if missing."""
    path = assets_dir() / relative
    if not path.is_file():
        raise FileNotFoundError(f"gymnasium-robotics asset {relative!r} not found at {path}")
    return path


def load_spec(relative: str) -> mujoco.MjSpec:
    """Parses a gymnasium-robotics XML (includes and mesh paths resolved) into an MjSpec."""
    return mujoco.MjSpec.from_file(str(asset_path(relative)))


def zero_margins(spec: mujoco.MjSpec) -> None:
    """Sets every geom margin (and gap) to 0.

    MJX implements no contact margin for (plane, mesh) pairs and the Fetch robot geoms
    carry margin 0.001; a zero margin also keeps box-box contacts from being generated
    1 mm before touching, which MJX would otherwise pay for in every substep.
    """
    for geom in spec.geoms:
        geom.margin = 0.0
        geom.gap = 0.0


def reset_weld_data(spec: mujoco.MjSpec, compiled: mujoco.MjModel) -> None:
    """Reproduces gymnasium-robotics ``reset_mocap_welds`` in the spec.

    The reference overwrites ``eq_data[:7]`` of every weld with ``(0, 0, 0, 0, 0, 0, 1)``
    (anchor 0, relative position 0, quaternion w 1) after loading, keeping the compiled
    quaternion x, y, z and torque scale. Writing the full 11 values makes the relative pose
    "specified", so the compiler keeps it instead of recomputing it from qpos0.
    """
    for i, eq in enumerate(spec.equalities):
        if eq.type == mujoco.mjtEq.mjEQ_WELD:
            data = np.array(compiled.eq_data[i], dtype=np.float64)
            data[:7] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
            eq.data = data


def delete_joints_fix_bodies(
    spec: mujoco.MjSpec,
    joints: Iterable[str],
    model: mujoco.MjModel,
    data: mujoco.MjData,
) -> None:
    """Deletes ``joints`` and pins their bodies at the pose they have in ``data``.

    Each body that owned a deleted joint gets the local pose (relative to its parent) it has
    in ``data`` (``model`` is the model ``data`` belongs to, with the same body names, and
    ``data`` must hold the kinematics of its qpos), so the
    kinematic tree is unchanged at that configuration and the body becomes rigidly attached
    to its parent.
    """
    for name in joints:
        joint = spec.joint(name)
        if joint is None:
            raise ValueError(f"joint {name!r} not in the spec")
        body = joint.parent
        spec.delete(joint)
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body.name)
        pid = model.body_parentid[bid]
        parent_quat_inv = np.empty(4)
        mujoco.mju_negQuat(parent_quat_inv, data.xquat[pid])
        local_pos = np.empty(3)
        mujoco.mju_rotVecQuat(local_pos, data.xpos[bid] - data.xpos[pid], parent_quat_inv)
        local_quat = np.empty(4)
        mujoco.mju_mulQuat(local_quat, parent_quat_inv, data.xquat[bid])
        body.pos = local_pos
        body.quat = local_quat


def box_from_mesh_geom(spec: mujoco.MjSpec, compiled: mujoco.MjModel, name: str) -> None:
    """Replaces the mesh geom ``name`` by the box of its mesh's bounding box (same frame).

    The box is the compiled geom's axis-aligned bounding box in the geom frame (MuJoCo's
    ``geom_aabb``), placed at the compiled geom pose in the body frame. Box-box and
    box-plane are MJX's cheapest colliders; a mesh costs a convex-hull search per pair.
    """
    gid = mujoco.mj_name2id(compiled, mujoco.mjtObj.mjOBJ_GEOM, name)
    if gid < 0:
        raise ValueError(f"geom {name!r} not in the model")
    centre, half = compiled.geom_aabb[gid, :3], compiled.geom_aabb[gid, 3:]
    offset = np.empty(3)
    mujoco.mju_rotVecQuat(offset, centre, compiled.geom_quat[gid])
    geom = spec.geom(name)
    geom.type = mujoco.mjtGeom.mjGEOM_BOX
    geom.meshname = ""
    geom.pos = compiled.geom_pos[gid] + offset
    geom.quat = compiled.geom_quat[gid]
    geom.size = half


def prism_mesh_vertices(radius: float, half_height: float, sides: int) -> np.ndarray:
    """Vertices ``(2 * sides, 3)`` of a right prism whose ``sides``-gon is inscribed in the circle.

    Used for cylinders: MJX has no cylinder-box or cylinder-mesh collider. The corners lie
    on the cylinder, so the flats are at most ``radius * (1 - cos(pi / sides))`` inside it
    (0.48 mm for radius 0.025 and 16 sides).
    """
    angles = 2.0 * np.pi * np.arange(sides) / sides
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=-1)
    top = np.concatenate([ring, np.full((sides, 1), half_height)], axis=-1)
    bottom = np.concatenate([ring, np.full((sides, 1), -half_height)], axis=-1)
    return np.concatenate([top, bottom], axis=0)


def check_physics_options(config) -> None:
    """Validates a task config's physics fields (``n_substeps``, ``timestep``, ``iterations``,
    ``ls_iterations``, ``jacobian``); ValueError names the bad value and the allowed ones."""
    check_int("n_substeps", config.n_substeps, 1)
    check_positive("timestep", config.timestep)
    for name in ("iterations", "ls_iterations"):
        check_int(name, getattr(config, name), 1, optional=True)
    if not isinstance(config.jacobian, str) or config.jacobian not in JACOBIANS:
        raise ValueError(f"jacobian must be one of {sorted(JACOBIANS)}, got {config.jacobian!r}")


def set_physics(
    spec: mujoco.MjSpec, config, integrator: int = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
) -> None:
    """Sets a task config's solver settings (``timestep``, ``iterations``, ``ls_iterations``,
    ``jacobian``, as :func:`check_physics_options` validates them); ``None`` keeps the XML's
    value.

    The default integrator is implicitfast: MJX does not implement Euler's implicit joint
    damping ("eulerdamp"), and MJX Euler without it diverged on the Fetch arm (damping
    50-1000, armature 1-100) within two steps; implicitfast integrates damping implicitly.
    """
    spec.option.timestep = config.timestep
    spec.option.integrator = integrator
    if config.iterations is not None:
        spec.option.iterations = config.iterations
    if config.ls_iterations is not None:
        spec.option.ls_iterations = config.ls_iterations
    if config.jacobian is not None:
        spec.option.jacobian = JACOBIANS[config.jacobian]


def check_names(kind: str, names: Sequence[str], allowed: Sequence[str]) -> None:
    """Raises ValueError naming any of ``names`` that is not in ``allowed``."""
    bad = [n for n in names if n not in allowed]
    if bad:
        raise ValueError(f"unknown {kind} {bad}; allowed: {list(allowed)}")


_OBJ = {
    "body": mujoco.mjtObj.mjOBJ_BODY,
    "site": mujoco.mjtObj.mjOBJ_SITE,
    "joint": mujoco.mjtObj.mjOBJ_JOINT,
}
# qpos and qvel widths of a joint, by mjtJoint: free, ball, slide, hinge.
_JOINT_WIDTHS = {0: (7, 6), 1: (4, 3), 2: (1, 1), 3: (1, 1)}


def element_id(model: mujoco.MjModel, kind: str, name: str) -> int:
    """Id of the ``kind`` ("body", "site" or "joint") called ``name``; ValueError if absent."""
    idx = mujoco.mj_name2id(model, _OBJ[kind], name)
    if idx < 0:
        raise ValueError(f"{kind} {name!r} not in the model")
    return int(idx)


def joint_address(model: mujoco.MjModel, name: str) -> tuple[int, int]:
    """(qpos address, dof address) of joint ``name``; ValueError if absent."""
    jid = element_id(model, "joint", name)
    return int(model.jnt_qposadr[jid]), int(model.jnt_dofadr[jid])


def map_state(
    src_model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, dst_model: mujoco.MjModel
) -> tuple[np.ndarray, np.ndarray]:
    """Copies the joints of ``dst_model`` by name from a state of ``src_model``.

    Starts a port from a reference state: joints the port deleted are dropped; a joint of
    ``dst_model`` missing from ``src_model`` raises ValueError.
    """
    dst_qpos = dst_model.qpos0.copy()
    dst_qvel = np.zeros(dst_model.nv)
    for j in range(dst_model.njnt):
        name = mujoco.mj_id2name(dst_model, mujoco.mjtObj.mjOBJ_JOINT, j)
        nq, nv = _JOINT_WIDTHS[int(dst_model.jnt_type[j])]
        sq, sv = joint_address(src_model, name)
        dq, dv = int(dst_model.jnt_qposadr[j]), int(dst_model.jnt_dofadr[j])
        dst_qpos[dq : dq + nq] = qpos[sq : sq + nq]
        dst_qvel[dv : dv + nv] = qvel[sv : sv + nv]
    return dst_qpos, dst_qvel
