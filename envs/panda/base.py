"""panda-gym's Franka Emika Panda on MJX: the robot, its controller and the scene.

The model is the Panda description panda-gym 3.0.7 loads, ``franka_panda/panda.urdf`` of
PyBullet's data package (``pybullet_data`` of ``pybullet==3.2.7``, Apache 2.0), whose URDF and
collision meshes ship unchanged with jaxher (``envs/panda/assets/franka_panda``, see
:func:`panda_dir`; neither PyBullet nor panda-gym is needed or imported), loaded by MuJoCo's
URDF importer with the base at panda-gym's ``(-0.6, 0, 0)`` and edited by :func:`build_model`:

1. Inertia as PyBullet computes it. PyBullet ignores the URDF's inertia tensors (every
   link says ``0.1 I``) unless ``URDF_USE_INERTIA_FROM_FILE`` is passed, which panda-gym
   does not: each link gets the inertia of a solid box of its URDF mass spanning its
   collision mesh's bounding box plus Bullet's 4 mm collision margin on each side, at the
   URDF's inertial origin; a massless link (``panda_link8``, the grasp target) gets none
   (``tests/test_panda.py`` checks the values against ``pybullet.getDynamicsInfo``).
2. PyBullet's position motors (``POSITION_CONTROL``, panda-gym's forces: 87 N m on joints
   1-4, 12 on joint 5, 120 on joints 6-7, 170 N on each finger; the URDF's effort limits,
   12 N m on joints 6-7 and 20 N on the fingers, bound nothing in PyBullet and are
   dropped). Bullet's motor (``btMultiBodyJointMotor``) is a velocity constraint: each
   substep it drives the joint velocity to ``kp (q* - q) / dt`` with ``kp = 0.1`` (its
   velocity gain ``kd = 1`` cancels the current velocity) by an impulse within ``force
   dt``, all the arm's motors solved together by projected Gauss-Seidel. The port solves
   the same box-constrained problem before each physics step (:func:`motor_torques`: the
   9 dofs' inertia and free acceleration from the last step's data, :func:`box_pgs` with
   PyBullet's 50 sweeps) and applies the impulses as torques of joint motor actuators
   (``ctrl`` in N m and N) for that step; from PyBullet's states a physics step gives
   PyBullet's joint velocities to 0.03 rad/s. Rigid, not a servo: no stiffness or damping
   for an integrator to treat, so C MuJoCo and MJX step it alike.
3. Collisions: the links' meshes are visual only (MJX's mesh colliders cost a convex-hull
   search per pair); the hand and each finger collide as the box of their collision mesh's
   bounds. PyBullet collides the convex hulls of all links; in panda-gym's tasks the arm
   above the hand does not reach the table or the objects in the workspace.
4. Friction: Bullet multiplies the two bodies' lateral frictions (0.5 by default, 1.0 on
   the fingers as panda-gym sets them), MuJoCo takes the larger geom's: the geoms carry
   values whose maxima give Bullet's products (finger-object 0.5, object-table 0.25,
   finger-table 0.5). Slide's puck (0.04 in panda-gym) has geom priority with 0.02, its
   product with the table: its contact with the fingers gets 0.02 where Bullet has 0.04.
   Bullet's soft finger contacts (URDF stiffness 30,000, damping 1,000) and the fingers'
   spinning friction (0.001) are not modelled.
5. panda-gym's scene: a plane (a thin box) 0.4 m below the table top, the table (top at
   ``z = 0``; Slide's longer table), the task's objects on free joints (Slide's cylinder
   puck as a :data:`PUCK_SIDES`-gon prism mesh of its size and mass: MJX has no
   cylinder-box collider), and the targets as
   mocap bodies with visual geoms only (panda-gym's ghost bodies); a ``goal`` site for
   :mod:`envs.render`.
6. Time: PyBullet's 2 ms step, 20 substeps an env step (0.04 s), integrator Euler
   (Bullet's semi-implicit step; the model has no damping, so implicitfast would add
   nothing).
7. Joint limits and contacts near rigid, as Bullet's (its limits and contacts are hard
   constraints): ``solref`` of two physics steps (MuJoCo's stiffest stable time constant)
   and ``solimp`` up to 0.99 on every joint limit and colliding geom. At MuJoCo's defaults
   (0.02 s, 0.95) the 170 N finger motors open the fingers to 0.15 m past their 0.08 m
   limit and close them to 1.2 cm on a 4 cm cube.

Not matched (different physics engines): Bullet's link damping (0.04 on every link's
velocity), its contact model, and its solving of the motors together with the contacts and
joint limits (MuJoCo's constraint solver acts on the motors' torques after them); the
end-effector trajectories agree within the tolerances ``tests/test_panda.py`` measures.

The controller follows ``panda_gym.envs.robots.panda.Panda.set_action``: the action is
clipped to ``[-1, 1]``; ``"ee"`` control moves the end-effector target by ``0.05 a[:3]`` m
from the current end-effector position (its height clipped at 0) and turns it into arm
targets with PyBullet's inverse kinematics for the gripper pointing down (:mod:`envs.panda.
ik`); ``"joints"`` control moves the arm targets by ``0.05 a[:7]`` rad from the current
angles. With the gripper free, the last action entry changes the finger opening by
``0.2 a[-1]`` m (each finger gets half); a blocked gripper (Reach, Push, Slide) is held
closed.
"""

from __future__ import annotations

import dataclasses
import pathlib
import re
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs import assets
from envs import impl as mjx_impl
from envs._checks import check_positive, is_int
from envs.base import (
    State,
    TaskSpace,
    distance_reward,
    distance_success,
    goal_obs,
    make_task_space,
)
from envs.mjx_base import MjxGoalEnv
from envs.panda import ik
from envs.rotations import quat2mat

__all__ = [
    "ARM_JOINTS",
    "BASE",
    "CONTROLS",
    "FINGER_JOINTS",
    "JOINT_FORCES",
    "MOTOR_SWEEPS",
    "NEUTRAL",
    "Motors",
    "PandaConfig",
    "PandaEnv",
    "PandaScene",
    "arm_inertia",
    "box_pgs",
    "build_model",
    "motor_torques",
    "motors",
    "panda_dir",
    "quat_to_euler",
    "weight_torques",
]

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
JOINT_FORCES = (87.0, 87.0, 87.0, 87.0, 12.0, 120.0, 120.0, 170.0, 170.0)
"""panda-gym's motor forces (N m, N), arm joints 1-7 then the fingers."""
NEUTRAL = (0.00, 0.41, 0.00, -1.85, 0.00, 2.26, 0.79, 0.00, 0.00)
"""panda-gym's neutral joint values, the start of every episode."""
BASE = (-0.6, 0.0, 0.0)
EE_BODY = "panda_grasptarget"
"""PyBullet's link 11, panda-gym's end effector: 0.105 m along the hand's axis."""
EE_DOWN = (0.0, 1.0, 0.0, 0.0)
"""The IK's target orientation, w first: panda-gym's ``(x, y, z, w) = (1, 0, 0, 0)``."""
CONTROLS = ("ee", "joints")
MOTOR_SWEEPS = 50
"""Projected Gauss-Seidel sweeps of the motor solve (:func:`box_pgs`): PyBullet's
``numSolverIterations``."""
PUCK_SIDES = 32
"""Sides of the prism mesh that stands in for Slide's cylinder puck."""
BULLET_MOTOR_KP = 0.1  # pybullet's default positionGain
BULLET_MARGIN = 0.004  # Bullet's collision margin per side of a link's bounds (m)
_ROBOT_BITS = (2, 0)  # hand and fingers: touch the table and the objects, not each other
_OBJECT_BITS = (1, 3)
_TABLE_BITS = (1, 2)


def panda_dir() -> pathlib.Path:
    """The Panda description's folder: ``panda.urdf`` and ``meshes/collision/*.obj``.

    A copy of ``pybullet_data/franka_panda`` from ``pybullet==3.2.7`` (its ``LICENSE.txt``
    beside it), less the visual meshes, which the URDF's ``<visual>`` elements name and
    :func:`build_model` never uses: it draws the collision meshes
    (``tests/test_panda.py`` checks the copy against the installed package, byte for byte,
    and that both give the same model)."""
    return pathlib.Path(__file__).resolve().parent / "assets" / "franka_panda"


class PandaObject(NamedTuple):
    """One object of a scene (panda-gym's ``create_box`` / ``create_cylinder``)."""

    name: str
    shape: str  # "box" (half-size ``size``) or "cylinder" (radius ``size``, height ``size``)
    size: float
    mass: float
    friction: float  # panda-gym's lateral friction of the object (Bullet's default 0.5)


class PandaScene(NamedTuple):
    """What distinguishes the tasks' scenes (constants of :mod:`envs.panda.tasks`)."""

    table_length: float
    table_x: float
    objects: tuple[PandaObject, ...]
    block_gripper: bool
    distance_threshold: float
    episode_length: int


@dataclasses.dataclass(frozen=True)
class PandaConfig:
    """Options of a Panda env.

    Attributes:
      dense: dense reward ``-d`` instead of sparse ``-(d > threshold)``.
      control: ``"ee"`` (end-effector displacement, panda-gym's default) or ``"joints"``.
      distance_threshold: success radius (m); None: the task's (panda-gym's).
      episode_length: time limit T; None: the task's (50, Stack 100).
      n_substeps, timestep: physics steps per env step and their length (0.04 s a step).
      iterations, ls_iterations: solver iterations; None keeps MuJoCo's (100 / 50).
      jacobian: ``"auto"``, ``"dense"`` or ``"sparse"``.
      impl, naconmax, njmax: the MJX implementation's options (:mod:`envs.impl`).
    """

    dense: bool = False
    control: str = "ee"
    distance_threshold: float | None = None
    episode_length: int | None = None
    n_substeps: int = 20
    timestep: float = 0.002
    iterations: int | None = None
    ls_iterations: int | None = None
    jacobian: str = "auto"
    impl: str = "jax"
    naconmax: int | None = None
    njmax: int | None = None

    def __post_init__(self):
        if not isinstance(self.dense, bool):
            raise ValueError(f"dense must be a bool, got {self.dense!r}")
        if self.control not in CONTROLS:
            raise ValueError(f"control must be one of {', '.join(CONTROLS)}, got {self.control!r}")
        if self.distance_threshold is not None:
            check_positive("distance_threshold", self.distance_threshold)
        if self.episode_length is not None and not (
            is_int(self.episode_length) and self.episode_length >= 1
        ):
            raise ValueError(f"episode_length must be a positive int, got {self.episode_length!r}")
        assets.check_physics_options(self)
        mjx_impl.check_options(self)


def _urdf_spec(root: pathlib.Path | None = None) -> mujoco.MjSpec:
    """MuJoCo's import of ``root/panda.urdf`` (default :func:`panda_dir`), visuals left out."""
    root = panda_dir() if root is None else root
    text = (root / "panda.urdf").read_text().replace("package://", "")
    # the <visual> elements name meshes/visual/*, which are not shipped; the importer would
    # drop their geoms anyway (discardvisual)
    text = re.sub(r"\s*<visual>.*?</visual>", "", text, flags=re.S)
    compiler = (
        f'<mujoco><compiler meshdir="{root}" discardvisual="true" fusestatic="false"/></mujoco>'
    )
    text = re.sub(r"<robot[^>]*>", '<robot name="panda">' + compiler, text, count=1)
    return mujoco.MjSpec.from_string(text)


def _mesh_bounds(compiled: mujoco.MjModel, gid: int) -> tuple[np.ndarray, np.ndarray]:
    """The bounds of mesh geom ``gid``'s vertices in its body's frame."""
    mesh = compiled.geom_dataid[gid]
    start = compiled.mesh_vertadr[mesh]
    verts = compiled.mesh_vert[start : start + compiled.mesh_vertnum[mesh]]
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, compiled.geom_quat[gid])
    verts = verts @ rot.reshape(3, 3).T + compiled.geom_pos[gid]
    return verts.min(0), verts.max(0)


def build_model(scene: PandaScene, config: PandaConfig, visual: bool = False) -> mujoco.MjModel:
    """The MJX-ready model of ``scene`` (the edits of the module docstring).

    With ``visual`` the geoms that collide with nothing (the links' meshes, the targets)
    are kept, for :mod:`envs.render`; the simulated model leaves them out (MuJoCo's
    ``discardvisual``), which changes no body, joint or dynamics."""
    spec = _urdf_spec()
    spec.worldbody.first_body().pos = BASE
    compiled = spec.compile()
    geoms = [g for g in spec.geoms]
    for i, geom in enumerate(geoms):
        body = mujoco.mj_id2name(compiled, mujoco.mjtObj.mjOBJ_BODY, compiled.geom_bodyid[i])
        lo, hi = _mesh_bounds(compiled, i)
        b = spec.body(body)
        mass = float(compiled.body_mass[compiled.geom_bodyid[i]])
        if mass > 0:  # 1. Bullet's inertia: the box of the bounds plus its margin
            ext = hi - lo + 2 * BULLET_MARGIN
            b.explicitinertial = True
            b.mass = mass
            b.iquat = [1.0, 0.0, 0.0, 0.0]
            b.fullinertia = [np.nan] * 6
            b.inertia = (
                mass
                / 12.0
                * np.array(
                    [
                        ext[1] ** 2 + ext[2] ** 2,
                        ext[0] ** 2 + ext[2] ** 2,
                        ext[0] ** 2 + ext[1] ** 2,
                    ]
                )
            )
        geom.contype, geom.conaffinity, geom.group = 0, 0, 2
        geom.mass = 0.0
        geom.rgba = [0.9, 0.9, 0.9, 1.0] if "finger" not in body else [0.3, 0.3, 0.3, 1.0]
        if body == "panda_hand" or "finger" in body:  # 3. hand and fingers collide as boxes
            b.add_geom(name=f"{body}_box", type=mujoco.mjtGeom.mjGEOM_BOX, pos=(lo + hi) / 2,
                       size=(hi - lo) / 2, mass=0.0, group=3, contype=_ROBOT_BITS[0],
                       conaffinity=_ROBOT_BITS[1],
                       friction=[0.5 if "finger" in body else 0.25, 0.005, 0.0001])  # fmt: skip
    for b in spec.bodies:  # 1. Bullet gives a massless link no inertia (the URDF says 0.1 I)
        if b.name != "world" and b.mass == 0:
            b.explicitinertial, b.inertia, b.fullinertia = True, [0.0] * 3, [np.nan] * 6
    for joint in spec.joints:  # 2. the URDF's efforts bound nothing in PyBullet
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
    for name, force in zip((*ARM_JOINTS, *FINGER_JOINTS), JOINT_FORCES, strict=True):
        spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gaintype=mujoco.mjtGain.mjGAIN_FIXED, gainprm=[1.0] + [0] * 9,
                          biastype=mujoco.mjtBias.mjBIAS_NONE, ctrllimited=True,
                          ctrlrange=[-force, force])  # fmt: skip
    world = spec.worldbody
    world.add_geom(name="plane", type=mujoco.mjtGeom.mjGEOM_BOX, size=[3.0, 3.0, 0.01],
                   pos=[0, 0, -0.41], rgba=[0.15, 0.15, 0.15, 1], contype=_TABLE_BITS[0],
                   conaffinity=_TABLE_BITS[1], friction=[0.25, 0.005, 0.0001])  # fmt: skip
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX,
                   size=[scene.table_length / 2, 0.35, 0.2], pos=[scene.table_x, 0, -0.2],
                   rgba=[0.95, 0.95, 0.95, 1], contype=_TABLE_BITS[0],
                   conaffinity=_TABLE_BITS[1], friction=[0.25, 0.005, 0.0001])  # fmt: skip
    world.add_light(pos=[0, 0, 1.5], dir=[0, 0, -1], diffuse=[0.7, 0.7, 0.7])
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    world.add_site(name="goal", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.02] * 3, group=0,
                   rgba=[0.1, 0.9, 0.1, 0.3])  # fmt: skip
    for obj in scene.objects:
        shape, size = _geom_shape(obj)
        body = world.add_body(name=obj.name, pos=[0, 0, size[-1]])
        body.add_freejoint(name=obj.name)
        product = 0.5 * obj.friction  # Bullet's product with the table's 0.5
        mesh = ""
        if shape == mujoco.mjtGeom.mjGEOM_CYLINDER:  # MJX has no cylinder-box collider
            mesh = f"{obj.name}_prism"
            verts = assets.prism_mesh_vertices(size[0], size[1], PUCK_SIDES)
            spec.add_mesh(name=mesh, uservert=verts.ravel())
        body.add_geom(name=obj.name, type=mujoco.mjtGeom.mjGEOM_MESH if mesh else shape,
                      meshname=mesh, size=size, mass=obj.mass,
                      rgba=[0.1, 0.9, 0.1, 1.0], contype=_OBJECT_BITS[0],
                      conaffinity=_OBJECT_BITS[1], friction=[product, 0.005, 0.0001],
                      priority=1 if obj.friction != 0.5 else 0)  # fmt: skip
        target = world.add_body(name=obj.name.replace("object", "target"), mocap=True,
                                pos=[0, 0, size[-1]])  # fmt: skip
        target.add_geom(type=shape, size=size, rgba=[0.1, 0.9, 0.1, 0.3], contype=0,
                        conaffinity=0)  # fmt: skip
    assets.zero_margins(spec)
    # 7. near-rigid joint limits and contacts, as Bullet's: at MuJoCo's default softness
    # the 170 N finger motors push 3 cm through the limits and into a grasped cube
    stiff_ref, stiff_imp = [2 * config.timestep, 1.0], [0.9, 0.99, 0.001, 0.5, 2.0]
    for joint in spec.joints:
        joint.solref_limit, joint.solimp_limit = stiff_ref, stiff_imp
    for geom in spec.geoms:
        if geom.contype or geom.conaffinity:
            geom.solref, geom.solimp = stiff_ref, stiff_imp
    # Euler: Bullet's semi-implicit step, and with no damping in the model C MuJoCo and MJX
    # integrate it alike
    assets.set_physics(spec, config, integrator=mujoco.mjtIntegrator.mjINT_EULER)
    spec.compiler.discardvisual = not visual
    return spec.compile()


def _geom_shape(obj: PandaObject) -> tuple[int, list[float]]:
    if obj.shape == "box":
        return mujoco.mjtGeom.mjGEOM_BOX, [obj.size] * 3
    if obj.shape == "cylinder":  # PyBullet's height is the whole height
        return mujoco.mjtGeom.mjGEOM_CYLINDER, [obj.size, obj.size / 2]
    raise ValueError(f"unknown object shape {obj.shape!r}; allowed: box, cylinder")


def quat_to_euler(q: jax.Array) -> jax.Array:
    """PyBullet's ``getEulerFromQuaternion`` of ``q`` (w first): ``(roll, pitch, yaw)`` with
    ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw])


class Motors(NamedTuple):
    """The model constants of the motor solve (:func:`motors`), over the motors' dofs."""

    qpos: np.ndarray  # (k,) the motor joints' qpos addresses
    dofs: np.ndarray  # (k,) their dof addresses
    bodies: np.ndarray  # (b,) the bodies with mass those dofs move
    root: int  # the bodies' tree root: cdof's linear part is at its subtree_com
    moves: np.ndarray  # (b, k) 1.0 where the dof is on the body's path to the root
    mass: np.ndarray  # (b,)
    inertia: np.ndarray  # (b, 3) principal moments, axes ximat's columns
    force: np.ndarray  # (k,) the motor forces (N m, N)


def motors(m: mujoco.MjModel, joints: tuple[str, ...], forces: tuple[float, ...]) -> Motors:
    """The :class:`Motors` of single-dof ``joints`` of one tree of ``m``, with ``forces``."""
    jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in joints]
    dofs = np.array([m.jnt_dofadr[j] for j in jid])
    root = int(m.body_rootid[m.dof_bodyid[dofs[0]]])
    bodies, moves = [], []
    for b in range(1, m.nbody):
        if m.body_rootid[b] != root or m.body_mass[b] == 0:
            continue
        path, a = set(), b
        while a != 0:
            path.add(a)
            a = int(m.body_parentid[a])
        row = np.array([float(m.dof_bodyid[v] in path) for v in dofs])
        if row.any():
            bodies.append(b)
            moves.append(row)
    bodies = np.array(bodies)
    return Motors(np.array([m.jnt_qposadr[j] for j in jid]), dofs, bodies, root,
                  np.array(moves), m.body_mass[bodies].copy(), m.body_inertia[bodies].copy(),
                  np.asarray(forces, np.float64))  # fmt: skip


def arm_inertia(mo: Motors, d: mjx.Data) -> jax.Array:
    """The joint-space inertia matrix ``M`` (k x k) of the motor dofs at ``d``'s kinematics.

    ``M = sum_b m_b Jp_b^T Jp_b + Jr_b^T R_b I_b R_b^T Jr_b`` over the bodies the dofs move,
    with each body's Jacobians at its centre of mass (``mjx.jac``'s, from ``cdof`` and
    ``subtree_com``) and ``R_b`` its inertial frame (``ximat``): public ``mjx.Data`` fields
    only, so it works on MJX's JAX code and on MuJoCo Warp. Equals C MuJoCo's ``mj_fullM``
    block of those dofs (the arm has no armature).
    """
    jp, jr = _com_jacobians(mo, d)
    rot = d.ximat[mo.bodies].reshape(-1, 3, 3)
    inertia = jnp.einsum("bij,bj,bkj->bik", rot, jnp.asarray(mo.inertia, jp.dtype), rot)
    mass = jnp.asarray(mo.mass, jp.dtype)
    return jnp.einsum("b,bni,bmi->nm", mass, jp, jp) + jnp.einsum(
        "bni,bij,bmj->nm", jr, inertia, jr
    )


def _com_jacobians(mo: Motors, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """(b, k, 3) linear and angular Jacobians of the motors' bodies at their centres of mass."""
    cdof = d.cdof[mo.dofs]  # (k, 6): angular, then linear at the root's subtree_com
    ang, lin = cdof[:, :3], cdof[:, 3:]
    off = d.xipos[mo.bodies] - d.subtree_com[mo.root]
    moves = jnp.asarray(mo.moves, cdof.dtype)[:, :, None]
    return moves * (lin[None] + jnp.cross(ang[None], off[:, None])), moves * ang[None]


def weight_torques(mo: Motors, d: mjx.Data, gravity: jax.Array) -> jax.Array:
    """(k,) the motor dofs' ``qfrc_bias`` at rest (their bodies' weight, ``-sum_b m_b Jp_b^T
    g``) at ``d``'s kinematics."""
    jp, _ = _com_jacobians(mo, d)
    return -jnp.einsum("b,bni,i->n", jnp.asarray(mo.mass, jp.dtype), jp, gravity)


def box_pgs(a: jax.Array, b: jax.Array, bound: jax.Array, sweeps: int = MOTOR_SWEEPS):
    """Projected Gauss-Seidel for ``a x = b`` within ``|x_i| <= bound_i``, from ``x = 0``.

    Row by row, ``x_i <- clip(x_i + (b_i - a_i . x) / a_ii, -bound_i, bound_i)``, ``sweeps``
    times: Bullet's solver for its joint-motor rows (``btMultiBodyJointMotor``, rows in joint
    order, no warm start). For symmetric positive definite ``a`` it converges to the
    minimiser of ``x^T a x / 2 - b^T x`` over the box.

    Args:
      a: (k, k) symmetric positive definite.
      b: (k,) right-hand side.
      bound: (k,) non-negative bounds.
      sweeps: passes over the rows (static).

    Returns:
      (k,) the solution ``x``.
    """
    n = b.shape[-1]
    # scalars, not vectors: the sweep is elementwise arithmetic that XLA fuses into one loop
    rows = [[a[i, j] for j in range(n)] for i in range(n)]
    inv_diag = [1.0 / a[i, i] for i in range(n)]
    bounds = [bound[i] for i in range(n)]

    def sweep(_, x):
        x = list(x)
        for i in range(n):
            r = b[i] - sum(rows[i][j] * x[j] for j in range(n))
            x[i] = jnp.clip(x[i] + r * inv_diag[i], -bounds[i], bounds[i])
        return tuple(x)

    x = jax.lax.fori_loop(0, sweeps, sweep, tuple(jnp.zeros_like(b[i]) for i in range(n)))
    return jnp.stack(x)


def motor_torques(
    mo: Motors, d: mjx.Data, target: jax.Array, dt: float, sweeps: int = MOTOR_SWEEPS
) -> jax.Array:
    """The torques of Bullet's position motors over the next physics step of ``d``.

    Bullet's ``btMultiBodyJointMotor`` (``POSITION_CONTROL``, position gain ``kp = 0.1``,
    velocity gain ``kd = 1``) is a velocity constraint per joint: over a step of ``dt`` the
    joint velocity goes to ``v* = kp (q* - q) / dt`` with an impulse ``|lambda_i| <=
    force_i dt``, all motors solved together by projected Gauss-Seidel. Here: ``v + dt a +
    M^-1 lambda = v*`` with ``M`` the motor dofs' inertia (:func:`arm_inertia`), ``a =
    M^-1 (qfrc_passive - qfrc_bias)`` their free acceleration, ``lambda`` by
    :func:`box_pgs`; the torque ``lambda / dt`` applied for the step gives that velocity.

    ``d`` holds the previous physics step's dynamics: ``mjx.step`` leaves the kinematics,
    ``qfrc_bias`` and ``qfrc_passive`` of the state it started from, one step (2 ms) before
    ``d.qpos``; the motor re-aims at ``v*`` every step, so the lag does not accumulate.

    Args:
      mo: the motors (:func:`motors`).
      d: the data (kinematics and dynamics as the last ``mjx.step`` or forward left them).
      target: (k,) the joint targets ``q*``.
      dt: the physics step (s).
      sweeps: :func:`box_pgs` sweeps.

    Returns:
      (k,) the joint torques (N m, N), within the motor forces.
    """
    inv_m = jnp.linalg.inv(arm_inertia(mo, d))
    free = d.qfrc_passive[mo.dofs] - d.qfrc_bias[mo.dofs]
    v_star = BULLET_MOTOR_KP * (target - d.qpos[mo.qpos]) / dt
    rhs = v_star - d.qvel[mo.dofs] - dt * inv_m @ free
    impulse = box_pgs(inv_m, rhs, jnp.asarray(mo.force * dt, rhs.dtype), sweeps)
    return impulse / dt


class PandaEnv(MjxGoalEnv):
    """A panda-gym task on MJX (subclasses set :attr:`scene` and the task's parts).

    Observation: the end effector's position and linear velocity (6), the finger opening
    (1) unless the gripper is blocked, then the task's part (:meth:`_task_obs`); panda-gym's
    order. ``State.pipeline_state`` is the ``mjx.Data``; ``obs["desired_goal"]`` carries
    the goal.
    """

    Config: ClassVar[type] = PandaConfig
    PHYSICS: ClassVar[dict] = {"reference": {}}
    WARP_NJMAX: ClassVar[int] = 256
    WARP_CONTACTS_PER_WORLD: ClassVar[int] = 48
    scene: ClassVar[PandaScene]

    def __init__(self, config: PandaConfig):
        super().__init__(config)
        m = self.mj_model
        jid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
        self._arm_q = np.array([m.jnt_qposadr[jid(n)] for n in ARM_JOINTS])
        self._arm_v = np.array([m.jnt_dofadr[jid(n)] for n in ARM_JOINTS])
        self._finger_q = np.array([m.jnt_qposadr[jid(n)] for n in FINGER_JOINTS])
        self._objects = [
            (int(m.jnt_qposadr[jid(o.name)]), int(m.jnt_dofadr[jid(o.name)]))
            for o in self.scene.objects
        ]
        self.chain = ik.chain(m, EE_BODY)
        self.motors = motors(m, (*ARM_JOINTS, *FINGER_JOINTS), JOINT_FORCES)
        home = m.qpos0.copy()
        home[np.r_[self._arm_q, self._finger_q]] = NEUTRAL
        self._home = home

    def _build_model(self, config: PandaConfig) -> mujoco.MjModel:
        return build_model(self.scene, config)

    def init_data(self, qpos: jax.Array, qvel: jax.Array) -> mjx.Data:
        """MJX data at ``(qpos, qvel)`` after a whole forward pass (the first step's motors
        read its ``qfrc_bias``; the pass includes the kinematics)."""
        return mjx.forward(self.mjx_model, self._data_at(qpos, qvel))

    @property
    def threshold(self) -> float:
        """The success radius (m): ``config.distance_threshold``, or the task's own."""
        t = self.config.distance_threshold
        return self.scene.distance_threshold if t is None else t

    # --- sizes --------------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return 6 + (0 if self.scene.block_gripper else 1) + 12 * len(self.scene.objects)

    @property
    def goal_size(self) -> int:
        return 3 * max(1, len(self.scene.objects))

    @property
    def action_size(self) -> int:
        arm = 3 if self.config.control == "ee" else 7
        return arm + (0 if self.scene.block_gripper else 1)

    @property
    def episode_length(self) -> int:
        t = self.config.episode_length
        return self.scene.episode_length if t is None else t

    # --- goal functions -----------------------------------------------------------------
    def _distance(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        return jnp.linalg.norm(achieved_goal - desired_goal, axis=-1)

    def compute_reward(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """``-(d > threshold)`` (sparse) or ``-d`` (dense), float32 (panda-gym's)."""
        d = self._distance(achieved_goal, desired_goal)
        return distance_reward(d, self.threshold, self.config.dense)

    def compute_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """1.0 where ``d < threshold``, float32."""
        return distance_success(self._distance(achieved_goal, desired_goal), self.threshold)

    # --- observation --------------------------------------------------------------------
    def ee(self, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """The end effector's world position and linear velocity (PyBullet's link 11)."""
        p, _, jl, _ = ik.jacobians(self.chain, d.qpos[self._arm_q])
        return p, jl @ d.qvel[self._arm_v]

    def _object_obs(self, d: mjx.Data, i: int) -> jax.Array:
        """Object ``i``'s position, Euler angles, linear and angular velocity (world)."""
        qa, va = self._objects[i]
        quat = d.qpos[qa + 3 : qa + 7]
        return jnp.concatenate([
            d.qpos[qa : qa + 3], quat_to_euler(quat), d.qvel[va : va + 3],
            quat2mat(quat) @ d.qvel[va + 3 : va + 6],  # MuJoCo's is in the body frame
        ])  # fmt: skip

    def _task_obs(self, d: mjx.Data) -> jax.Array:
        parts = [self._object_obs(d, i) for i in range(len(self.scene.objects))]
        return jnp.concatenate(parts) if parts else jnp.zeros((0,))

    def _achieved(self, d: mjx.Data) -> jax.Array:
        if not self.scene.objects:
            return self.ee(d)[0]
        return jnp.concatenate([d.qpos[qa : qa + 3] for qa, _ in self._objects])

    def _obs(self, d: mjx.Data, goal: jax.Array) -> dict:
        pos, vel = self.ee(d)
        robot = [pos, vel]
        if not self.scene.block_gripper:
            robot.append(jnp.sum(d.qpos[self._finger_q])[None])
        obs = jnp.concatenate([*robot, self._task_obs(d)]).astype(jnp.float32)
        return goal_obs(obs, self._achieved(d).astype(jnp.float32), goal.astype(jnp.float32))

    # --- dynamics -----------------------------------------------------------------------
    def targets(self, d: mjx.Data, action: jax.Array) -> jax.Array:
        """The 9 joint targets panda-gym's ``set_action`` computes for ``action`` at ``d``."""
        a = jnp.clip(action, -1.0, 1.0)
        q = d.qpos[self._arm_q]
        if self.config.control == "ee":
            pos = self.ee(d)[0]
            target = pos + a[:3] * 0.05
            target = target.at[2].set(jnp.maximum(0.0, target[2]))
            arm = ik.dls_ik(self.chain, q, target, jnp.asarray(EE_DOWN))
        else:
            arm = q + a[:7] * 0.05
        if self.scene.block_gripper:
            width = jnp.zeros(())
        else:
            width = jnp.sum(d.qpos[self._finger_q]) + a[-1] * 0.2
        return jnp.concatenate([arm, jnp.stack([width / 2, width / 2])])

    def step(self, state: State, action: jax.Array) -> State:
        """The joint targets of ``action`` (:meth:`targets`), then ``n_substeps`` physics
        steps with Bullet's motors driving the joints to them (:meth:`motor_substep`)."""
        d = state.pipeline_state
        target = self.targets(d, self._check_action(action)).astype(jnp.float32)
        d = jax.lax.fori_loop(
            0, self.config.n_substeps, lambda _, x: self.motor_substep(x, target), d
        )
        return self._transition(state, self._kinematics(d))

    def motor_substep(self, d: mjx.Data, target: jax.Array) -> mjx.Data:
        """One ``mjx.step`` of ``d`` with ``ctrl`` the motors' torques towards ``target``
        (:func:`motor_torques`; the actuators are joint motors, ctrl in N m and N)."""
        tau = motor_torques(self.motors, d, target, self.config.timestep)
        return mjx.step(self.mjx_model, d.replace(ctrl=tau.astype(d.ctrl.dtype)))

    # --- resets -------------------------------------------------------------------------
    @property
    def task_space(self) -> TaskSpace:
        return make_task_space(*self._task_box())

    def _task_box(self) -> tuple[tuple, tuple, tuple]:
        raise NotImplementedError

    def _sample_task(self, rng: jax.Array) -> jax.Array:
        """The task's own distribution (default: uniform in the box)."""
        return self.task_space.uniform(rng, ())

    def _start(self, task: jax.Array) -> tuple[list[jax.Array], jax.Array]:
        """``(object positions, goal)`` of an episode from its task vector."""
        raise NotImplementedError

    def _targets(self, d: mjx.Data, goal: jax.Array) -> dict[str, jax.Array]:
        """The ``mjx.Data`` fields that show ``goal``: the target bodies (mocap) at the goal
        positions, 3 entries each (none for Reach: :mod:`envs.render` draws its goal site)."""
        n = len(self.scene.objects)
        return {"mocap_pos": d.mocap_pos.at[:n].set(goal.reshape(n, 3))} if n else {}

    def reset(self, rng: jax.Array, task: jax.Array | None = None) -> State:
        """An episode from ``task`` (clipped to :attr:`task_space`) or, when None, from the
        task's own distribution: the arm at :data:`NEUTRAL`, at rest, objects at rest."""
        task = self._sample_task(rng) if task is None else self.task_space.clip(task)
        objects, goal = self._start(task)
        qpos = jnp.asarray(self._home, jnp.float32)
        for (qa, _), pos in zip(self._objects, objects, strict=True):
            qpos = qpos.at[qa : qa + 7].set(jnp.concatenate([pos, jnp.array([1.0, 0.0, 0.0, 0.0])]))
        d = self._data_at(qpos, jnp.zeros(self.mj_model.nv))
        d = self._kinematics(d.replace(ctrl=jnp.zeros_like(d.ctrl), **self._targets(d, goal)))
        # at rest qfrc_bias is the arm's weight: the first step's motors read it
        bias = weight_torques(self.motors, d, self.mjx_model.opt.gravity)
        d = d.replace(qfrc_bias=d.qfrc_bias.at[self.motors.dofs].set(bias))
        return self.state_from_data(d, goal)
