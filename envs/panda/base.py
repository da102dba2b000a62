"""panda-gym's Franka Emika Panda on MJX: the robot, its controller and the scene.

The model is the Panda description panda-gym 3.0.7 loads, ``franka_panda/panda.urdf`` of
PyBullet's data package (``pybullet_data``, shipped by ``pybullet==3.2.7``; read from the
installed package, neither PyBullet nor panda-gym is imported), loaded by MuJoCo's URDF
importer with the base at panda-gym's ``(-0.6, 0, 0)`` and edited by :func:`build_model`:

1. Inertia as PyBullet computes it. PyBullet ignores the URDF's inertia tensors (every
   link says ``0.1 I``) unless ``URDF_USE_INERTIA_FROM_FILE`` is passed, which panda-gym
   does not: each link gets the inertia of a solid box of its URDF mass spanning its
   collision mesh's bounding box plus Bullet's 4 mm collision margin on each side, at the
   URDF's inertial origin (``tests/test_panda.py`` checks the values against
   ``pybullet.getDynamicsInfo``).
2. PyBullet's position motors (``POSITION_CONTROL``, panda-gym's forces: 87 N m on joints
   1-4, 12 on joint 5, 120 on joints 6-7, 170 N on each finger). Bullet's motor is a
   velocity constraint: each substep it drives the joint velocity to
   ``kp (q* - q) / dt`` with ``kp = 0.1`` (its velocity gain ``kd = 1`` cancels the current
   velocity), within the force limit, solving all the arm's motors together. A MuJoCo
   position servo of stiffness ``0.1 / dt * kv`` and damping ``kv`` limited to the motor
   force has that velocity as its fixed point; :data:`SERVO_KV` was chosen by the
   end-effector trajectories it gives against PyBullet's. While the limit binds, C MuJoCo
   leaves a clamped servo's damping out of implicit integration and MJX's JAX code keeps
   it, so the model integrates with Euler (edit 6), where the two agree.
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
6. Time: PyBullet's 2 ms step, 20 substeps an env step (0.04 s), integrator Euler.

Not matched (different physics engines): Bullet's link damping (0.04 on every link's
velocity), its iterative constraint solver and contact model; trajectories agree within the
tolerances ``tests/test_panda.py`` measures.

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
import importlib.util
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
    "NEUTRAL",
    "PandaConfig",
    "PandaEnv",
    "PandaScene",
    "build_model",
    "panda_dir",
    "quat_to_euler",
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
SERVO_KV = 300.0
"""Damping of the arm's position servos (N m s; the fingers' a tenth), stiffness
``0.1 / timestep * SERVO_KV``: of 30, 100, 300 and 1,000, the value whose end-effector
trajectory under 50 random actions stays closest to PyBullet's on average."""
PUCK_SIDES = 32
"""Sides of the prism mesh that stands in for Slide's cylinder puck."""
BULLET_MOTOR_KP = 0.1  # pybullet's default positionGain
BULLET_MARGIN = 0.004  # Bullet's collision margin per side of a link's bounds (m)
_ROBOT_BITS = (2, 0)  # hand and fingers: touch the table and the objects, not each other
_OBJECT_BITS = (1, 3)
_TABLE_BITS = (1, 2)


def panda_dir() -> pathlib.Path:
    """``pybullet_data/franka_panda`` of the installed ``pybullet`` (not imported)."""
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(
            "the Panda tasks read panda-gym's Panda model from PyBullet's data package: "
            "pip install 'pybullet==3.2.7'"
        )
    path = pathlib.Path(next(iter(spec.submodule_search_locations))) / "franka_panda"
    if not (path / "panda.urdf").is_file():
        raise FileNotFoundError(f"no panda.urdf in {path}: pybullet 3.2.7 ships it there")
    return path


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


def _urdf_spec() -> mujoco.MjSpec:
    root = panda_dir()
    text = (root / "panda.urdf").read_text().replace("package://", "")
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


def build_model(scene: PandaScene, config: PandaConfig) -> mujoco.MjModel:
    """The MJX-ready model of ``scene`` (the edits of the module docstring)."""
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
    for name, force in zip((*ARM_JOINTS, *FINGER_JOINTS), JOINT_FORCES, strict=True):
        kv = SERVO_KV if name in ARM_JOINTS else SERVO_KV / 10
        kp = BULLET_MOTOR_KP / config.timestep * kv
        spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gaintype=mujoco.mjtGain.mjGAIN_FIXED, gainprm=[kp] + [0] * 9,
                          biastype=mujoco.mjtBias.mjBIAS_AFFINE, biasprm=[0, -kp, -kv] + [0] * 7,
                          forcelimited=True, forcerange=[-force, force])  # fmt: skip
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
    # Euler: no implicit actuator damping, which C MuJoCo and MJX treat differently for a
    # clamped servo (see the module docstring)
    assets.set_physics(spec, config, integrator=mujoco.mjtIntegrator.mjINT_EULER)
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
        home = m.qpos0.copy()
        home[np.r_[self._arm_q, self._finger_q]] = NEUTRAL
        self._home = home

    def _build_model(self, config: PandaConfig) -> mujoco.MjModel:
        return build_model(self.scene, config)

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
        """Sets the joint targets of ``action`` (:meth:`targets`), ``n_substeps`` physics steps."""
        d = state.pipeline_state
        ctrl = self.targets(d, self._check_action(action))
        d = self._substeps(d.replace(ctrl=ctrl.astype(jnp.float32)))
        return self._transition(state, self._kinematics(d))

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

    def reset(self, rng: jax.Array, task: jax.Array | None = None) -> State:
        """An episode from ``task`` (clipped to :attr:`task_space`) or, when None, from the
        task's own distribution: the arm at :data:`NEUTRAL`, at rest, objects at rest."""
        task = self._sample_task(rng) if task is None else self.task_space.clip(task)
        objects, goal = self._start(task)
        qpos = jnp.asarray(self._home, jnp.float32)
        for (qa, _), pos in zip(self._objects, objects, strict=True):
            qpos = qpos.at[qa : qa + 7].set(jnp.concatenate([pos, jnp.array([1.0, 0.0, 0.0, 0.0])]))
        d = mjx_impl.make_data(self._impl_model, self.mjx_model, self.config, self.WARP_NJMAX)
        n = max(1, len(self.scene.objects))
        targets = goal.reshape(n, 3)
        d = d.replace(
            qpos=qpos,
            qvel=jnp.zeros_like(d.qvel),
            ctrl=jnp.asarray(NEUTRAL, jnp.float32),
            mocap_pos=d.mocap_pos.at[:n].set(targets) if self.scene.objects else d.mocap_pos,
        )
        return self.state_from_data(self._kinematics(d), goal)
