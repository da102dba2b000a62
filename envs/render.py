"""Pictures and videos of env states: C MuJoCo's offscreen renderer for the MuJoCo ports,
a small numpy drawing for the Point toys.

    import envs, envs.render
    env = envs.make("FetchReach")
    state = jax.jit(env.reset)(jax.random.key(0))
    frames = envs.render.render(env, state)                 # (1, 480, 480, 3) uint8
    envs.render.write_video("reach.mp4", frames, fps=25)

What is drawn. The ports simulate an edited model (visual-only geoms deleted, meshes
replaced by boxes, joints pinned; :mod:`envs.fetch.base`, :mod:`envs.hand.base`), so the
pictures use gymnasium-robotics' own, unedited model of the task: its joints are set by
name from the port's ``qpos`` (the port's pinned joints keep their settled values), the
mocap from the port's, and the goal is drawn as gymnasium-robotics' ``_render_callback``
draws it: Fetch moves the ``target0`` sphere to the goal; HandReach moves the five
``target<i>`` spheres to the goal's fingertips and the ``finger<i>`` ones to the achieved
tips; HandManipulate puts the translucent ``target`` copy of the object at the goal pose
(0.15 m to the side when the task ignores the position) and shows ``object_hidden``. The
default view is gymnasium-robotics' default camera of the task. Jaco and Panda are drawn
with the port's own model (Panda's with its visual-only geoms, which the simulated model
leaves out): the goal site at the goal (Jaco, PandaReach), or panda-gym's translucent
targets where the port's mocap bodies place them (the other Panda tasks; panda-gym's
default view).

Shapes. A state's leading axes (none for one state, ``(T,)`` for a rollout, ``(B,)`` for a
batch of envs, ``(T, B)`` for a rollout of a batch) give the frames: :func:`render` returns
``(F, H, W, 3)`` uint8, F the product of the leading axes (1 for one state); with
``grid=True`` the last leading axis is a batch of envs, tiled into one picture (:func:`tile`)
per index of the others, so ``(T, B)`` states give ``(T, rows * H, cols * W, 3)``.

OpenGL. MuJoCo renders offscreen through EGL (a GPU, or Mesa's llvmpipe on a CPU) or
OSMesa (Mesa's software renderer, Debian / Ubuntu package ``libosmesa6``). A ``MUJOCO_GL``
set by the user is used as it is; otherwise the first of ``egl``, ``osmesa`` that can make
a context (tried in a child process, since a failed attempt would leave PyOpenGL bound to
that platform) is chosen and written to ``MUJOCO_GL`` before the first renderer is made.
:func:`gl_backend` tells which; :func:`gl_unavailable` why none works.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import subprocess
import sys
import warnings
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "GL_BACKENDS",
    "VIDEO_SUFFIXES",
    "RenderUnavailable",
    "gl_backend",
    "gl_unavailable",
    "render",
    "state_fields",
    "supported",
    "tile",
    "write_image",
    "write_video",
]

GL_BACKENDS = ("egl", "osmesa")
"""Offscreen OpenGL backends tried, in order, when ``MUJOCO_GL`` is not set."""

VIDEO_SUFFIXES = (".mp4", ".gif")
"""Video files :func:`write_video` writes: H.264 MP4 (imageio-ffmpeg) or an animated GIF."""

_MAX_SIZE = 8192  # pixels a side; MuJoCo's offscreen buffer is sized to the request
_PROBE_TIMEOUT_S = 60

# gymnasium-robotics' default cameras (fetch_env.py, shadow_dexterous_hand/hand_env.py).
_FETCH_CAMERA = {"distance": 2.5, "azimuth": 132.0, "elevation": -14.0, "lookat": (1.3, 0.75, 0.55)}
_HAND_CAMERA = {"distance": 0.5, "azimuth": 55.0, "elevation": -25.0, "lookat": (1.0, 0.96, 0.14)}
_JACO_CAMERA = {"distance": 1.4, "azimuth": 150.0, "elevation": -25.0, "lookat": (0.4, 0.0, 0.1)}
# panda-gym's default view (RobotTaskEnv: distance 1.4, yaw 45, pitch -30 at the origin)
_PANDA_CAMERA = {"distance": 1.4, "azimuth": 135.0, "elevation": -30.0, "lookat": (0.0, 0.0, 0.0)}
_CAMERA_KEYS = ("distance", "azimuth", "elevation", "lookat")
_HAND_IGNORED_POSITION_SHIFT = 0.15  # manipulate.py: the target moves aside by 0.15 m in x


class RenderUnavailable(RuntimeError):
    """No OpenGL backend can render offscreen here; the message says what was tried."""


# --- OpenGL backend ---------------------------------------------------------------------

_PROBE = """
import os, sys
os.environ["MUJOCO_GL"] = sys.argv[1]
import mujoco
m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
r = mujoco.Renderer(m, 8, 8)
r.update_scene(mujoco.MjData(m))
r.render()
r.close()
"""


def _probe(backend: str, user: bool = False) -> str | None:
    """None if ``backend`` renders a frame in a fresh interpreter, else why not (one line);
    ``user``: the user's own choice, tried with their ``PYOPENGL_PLATFORM`` too."""
    unset = ("MUJOCO_GL",) if user else ("MUJOCO_GL", "PYOPENGL_PLATFORM")
    env = {k: v for k, v in os.environ.items() if k not in unset}
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE, backend],
            env=env,
            capture_output=True,
            text=True,
            timeout=_PROBE_TIMEOUT_S,
            # no fds to close lets Python spawn the child with posix_spawn instead of fork,
            # which JAX warns about once its threads run
            close_fds=False,
        )
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"{type(err).__name__}: {err}"
    if done.returncode == 0:
        return None
    lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit status {done.returncode}"


@functools.cache
def _resolve() -> tuple[str | None, str]:
    """(backend, "") or (None, why none works); decided once a process."""
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    if user in ("disable", "disabled", "off", "false", "0"):
        return None, f"MUJOCO_GL={user!r} disables rendering"
    if user:  # the user's choice, or none: a failure here says so rather than trying others
        why = _probe(user, user=True)
        if why is None:
            return user, ""
        return None, f"MUJOCO_GL={user!r} (set in the environment) cannot render: {why}"
    tried = []
    for backend in GL_BACKENDS:
        why = _probe(backend)
        if why is None:
            return backend, ""
        tried.append(f"{backend}: {why}")
    return None, (
        "no offscreen OpenGL backend works here (tried "
        + "; ".join(tried)
        + "). Install Mesa's EGL (libegl1 libgl1-mesa-dri) or OSMesa (libosmesa6), or set "
        "MUJOCO_GL to a backend that works"
    )


def _gl_context_class(backend: str):
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend == "cgl":
        from mujoco.cgl import GLContext
    else:  # glfw, glx, wgl and mujoco's "on" spellings: a (hidden) window
        from mujoco.glfw import GLContext
    return GLContext


@functools.cache
def _install() -> str:
    """Makes ``mujoco.Renderer`` use the resolved backend; returns its name.

    mujoco picks its GL context class from ``MUJOCO_GL`` when it is first imported. The
    envs import mujoco long before anything renders, usually with ``MUJOCO_GL`` unset
    (mujoco's default is a GLFW window, which a headless machine cannot open), so the
    backend chosen here replaces that class in the module ``mujoco.Renderer`` reads it from,
    as setting ``MUJOCO_GL`` before the import would have done. PyOpenGL binds its platform
    (``PYOPENGL_PLATFORM``) when first imported; mujoco's egl / osmesa modules set it.
    """
    backend, why = _resolve()
    if backend is None:
        raise RenderUnavailable(why)
    os.environ["MUJOCO_GL"] = backend  # child processes and later imports agree
    try:
        context = _gl_context_class(backend)
    except (ImportError, AttributeError, OSError) as err:
        raise RenderUnavailable(
            f"MUJOCO_GL={backend!r} cannot be loaded ({type(err).__name__}: {err}); "
            f"PYOPENGL_PLATFORM={os.environ.get('PYOPENGL_PLATFORM')!r}"
        ) from None
    from mujoco.rendering.classic import gl_context

    gl_context.GLContext = context
    return backend


def gl_backend() -> str:
    """The OpenGL backend renders go through (``MUJOCO_GL``), chosen on the first call.

    Raises:
      RenderUnavailable: when none works; the message names what was tried and why.
    """
    return _install()


def gl_unavailable() -> str | None:
    """None when offscreen rendering works here, else the reason (for skips and messages)."""
    try:
        _install()
    except RenderUnavailable as err:
        return str(err)
    return None


# --- checks -------------------------------------------------------------------------------


def _check_size(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an int in [1, {_MAX_SIZE}], got {value!r}")
    if not 1 <= value <= _MAX_SIZE:
        raise ValueError(f"{name} must be an int in [1, {_MAX_SIZE}], got {value!r}")
    return int(value)


def _check_cols(cols: Any, n: int) -> int:
    if cols is None:
        return max(1, math.ceil(math.sqrt(n)))
    if isinstance(cols, bool) or not isinstance(cols, int | np.integer) or cols < 1:
        raise ValueError(f"cols must be a positive int or None, got {cols!r}")
    return int(min(cols, max(n, 1)))


def supported(env: Any) -> str:
    """Which drawing :func:`render` uses for ``env`` (an env or its class, e.g.
    ``envs.spec(name).resolve()``, so that it can be checked before building anything):
    ``"fetch"``, ``"hand_reach"``, ``"hand_manipulate"``, ``"jaco"``, ``"panda"`` or
    ``"point"``.

    Raises:
      ValueError: for any other env, naming the supported families.
    """
    from envs.fetch.base import FetchEnv
    from envs.hand.base import HandManipulateEnv, HandReachEnv
    from envs.jaco.base import JacoEnv
    from envs.panda.base import PandaEnv

    cls = env if isinstance(env, type) else type(env)
    for family, kind in (
        (FetchEnv, "fetch"),
        (HandReachEnv, "hand_reach"),
        (HandManipulateEnv, "hand_manipulate"),
        (JacoEnv, "jaco"),
        (PandaEnv, "panda"),
    ):
        if issubclass(cls, family):
            return kind
    from envs.point import PointPush, PointReach  # only when needed: no MuJoCo in it

    if issubclass(cls, PointReach | PointPush):
        return "point"
    raise ValueError(
        f"cannot render {cls.__name__}: render supports the Fetch*, Hand*, Jaco*, Panda* and "
        "Point* envs"
    )


def state_fields(env: Any) -> tuple[str, ...]:
    """The ``pipeline_state`` attributes :func:`render` reads for ``env`` (or its class),
    besides ``obs["desired_goal"]`` and ``obs["achieved_goal"]``: what a rollout that is
    only to be drawn needs to keep of each step."""
    return ("agent", "puck") if supported(env) == "point" else ("qpos", "mocap_pos", "mocap_quat")


# --- the scene of a MuJoCo port --------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Scene:
    """What turns a port's state into the reference model's data (built once an env)."""

    model: Any  # gymnasium-robotics' unedited XML's MjModel, or Jaco's / Panda's own (copied)
    base_qpos: np.ndarray  # (nq,) values of the joints the port lacks
    dst: np.ndarray  # qpos indices in the reference model ...
    src: np.ndarray  # ... filled from these of the port's qpos
    copy_mocap: bool  # the models have the same mocap bodies
    goal_sites: np.ndarray  # sites placed at goal points (Fetch, HandReach), or empty
    achieved_sites: np.ndarray  # sites placed at achieved points (HandReach), or empty
    site_frames: np.ndarray  # (n, 4, 3): world position and rotation of each site's body
    target_qadr: int  # qpos address of "target:joint" (HandManipulate), else -1
    target_shift: float  # x offset of the drawn target (manipulate.py)
    hidden_geom: int  # "object_hidden" geom (HandManipulate), else -1
    camera: Mapping[str, Any]


def _qpos_map(port: Any, ref: Any) -> tuple[np.ndarray, np.ndarray]:
    import mujoco

    from envs.assets import _JOINT_WIDTHS

    dst, src = [], []
    for j in range(ref.njnt):
        name = mujoco.mj_id2name(ref, mujoco.mjtObj.mjOBJ_JOINT, j)
        k = mujoco.mj_name2id(port, mujoco.mjtObj.mjOBJ_JOINT, name)
        if k < 0:
            continue  # pinned or deleted in the port: keeps its base value
        width = _JOINT_WIDTHS[int(ref.jnt_type[j])][0]
        dst.extend(range(ref.jnt_qposadr[j], ref.jnt_qposadr[j] + width))
        src.extend(range(port.jnt_qposadr[k], port.jnt_qposadr[k] + width))
    return np.array(dst, np.int64), np.array(src, np.int64)


def _site_ids(model: Any, names: Sequence[str]) -> np.ndarray:
    from envs.assets import element_id

    return np.array([element_id(model, "site", n) for n in names], np.int64)


def _site_frames(model: Any, data: Any, sites: np.ndarray) -> np.ndarray:
    """Pose of each site's body, for placing the site at a world point through site_pos;
    the marker sites hang off static bodies, so one configuration gives it for all."""
    frames = np.zeros((len(sites), 4, 3))
    for i, s in enumerate(sites):
        body = int(model.site_bodyid[s])
        if int(model.body_weldid[body]) != 0:
            raise ValueError(f"site {model.site(int(s)).name!r} does not hang off a static body")
        frames[i, 0] = data.xpos[body]
        frames[i, 1:] = data.xmat[body].reshape(3, 3)
    return frames


_SCENES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _scene_for(env: Any) -> _Scene:
    """The env's :class:`_Scene`, kept while the env lives (a Hand model compiles in ~1 s)."""
    try:
        return _SCENES[env]
    except KeyError:
        pass
    except TypeError:  # not weakly referenceable: built every time
        return _build_scene(env)
    scene = _SCENES[env] = _build_scene(env)
    return scene


def _build_scene(env: Any) -> _Scene:
    import mujoco

    from envs import assets

    kind = supported(env)
    if kind == "jaco":
        # The port's own model (its meshes are kept, visual only) with its goal site.
        model, base = env.mj_model, env.mj_model.qpos0.copy()
        goal_sites, achieved_sites = ("goal",), ()
        camera = _JACO_CAMERA
    elif kind == "panda":
        from envs.panda.base import build_model

        # The port's model with the geoms that collide with nothing (the links' meshes, the
        # ghost targets at the port's mocap), which the simulated one leaves out.
        model = build_model(env.scene, env.config, visual=True)
        base = model.qpos0.copy()
        goal_sites, achieved_sites = ("goal",) if not env.scene.objects else (), ()
        if env.scene.objects:
            model.site_rgba[assets.element_id(model, "site", "goal"), 3] = 0.0
        camera = _PANDA_CAMERA
    elif kind == "fetch":
        from envs.fetch.base import settle_reference

        # The reference's own setup: its model and the settled values of the joints the
        # port pins (base slides, torso lift, head).
        settled = settle_reference(env.task)
        model, base = settled.model, settled.data.qpos.copy()
        goal_sites, achieved_sites = ("target0",), ()
        camera = _FETCH_CAMERA
    else:
        model = assets.load_spec(env.task.xml).compile()
        base = model.qpos0.copy()
        goal_sites = tuple(f"target{i}" for i in range(5)) if kind == "hand_reach" else ()
        achieved_sites = tuple(f"finger{i}" for i in range(5)) if kind == "hand_reach" else ()
        camera = _HAND_CAMERA
    data = mujoco.MjData(model)
    data.qpos[:] = base
    mujoco.mj_kinematics(model, data)
    goal_ids, achieved_ids = _site_ids(model, goal_sites), _site_ids(model, achieved_sites)
    dst, src = _qpos_map(env.mj_model, model)
    target_qadr = hidden = -1
    shift = 0.0
    if kind == "hand_manipulate":
        target_qadr = assets.joint_address(model, "target:joint")[0]
        hidden = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object_hidden")
        shift = _HAND_IGNORED_POSITION_SHIFT if env.task.target_position == "ignore" else 0.0
    return _Scene(
        model=model,
        base_qpos=base,
        dst=dst,
        src=src,
        copy_mocap=model.nmocap == env.mj_model.nmocap,
        goal_sites=goal_ids,
        achieved_sites=achieved_ids,
        site_frames=_site_frames(model, data, np.concatenate([goal_ids, achieved_ids])),
        target_qadr=int(target_qadr),
        target_shift=shift,
        hidden_geom=int(hidden),
        camera=camera,
    )


def _camera(scene: _Scene, camera: Any):
    """An ``mujoco.MjvCamera`` or camera id for ``Renderer.update_scene``."""
    import mujoco

    model = scene.model
    names = [model.camera(i).name for i in range(model.ncam)]
    if isinstance(camera, mujoco.MjvCamera):
        return camera
    if camera is None or isinstance(camera, Mapping):
        given = dict(camera or {})
        unknown = sorted(set(given) - set(_CAMERA_KEYS))
        if unknown:
            raise ValueError(
                f"unknown camera key(s) {unknown}; a free camera takes {list(_CAMERA_KEYS)}"
            )
        view = {**scene.camera, **given}
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.distance = float(view["distance"])
        cam.azimuth = float(view["azimuth"])
        cam.elevation = float(view["elevation"])
        cam.lookat[:] = np.asarray(view["lookat"], np.float64).reshape(3)
        return cam
    allowed = f"None, a dict of {list(_CAMERA_KEYS)}, an MjvCamera, or one of {names}"
    if isinstance(camera, str):
        if camera not in names:
            raise ValueError(f"camera {camera!r} is not in the model; allowed: {allowed}")
        return names.index(camera)
    if isinstance(camera, int | np.integer) and not isinstance(camera, bool):
        if not -1 <= camera < model.ncam:
            raise ValueError(f"camera id {camera} not in [-1, {model.ncam}); allowed: {allowed}")
        return int(camera)
    raise ValueError(f"camera must be {allowed}, got {camera!r}")


def _place_sites(model: Any, sites: np.ndarray, frames: np.ndarray, points: np.ndarray) -> None:
    # site_xpos = body_xpos + body_xmat @ site_pos, solved for site_pos (the reference writes
    # goal - (site_xpos - site_pos), the same for its unrotated bodies).
    for s, frame, point in zip(sites, frames, points, strict=True):
        model.site_pos[s] = frame[1:].T @ (point - frame[0])
        model.site_sameframe[s] = 0  # a site compiled at its body's origin ignores site_pos


def _render_mujoco(env, arrays, camera, width, height) -> np.ndarray:
    import copy

    import mujoco

    _install()
    scene = _scene_for(env)
    model = copy.copy(scene.model)  # its site_pos / geom_rgba are written per frame
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    if scene.hidden_geom >= 0:
        model.geom_rgba[scene.hidden_geom, 3] = 1.0
    cam = _camera(scene, camera)
    data = mujoco.MjData(model)
    n_goal = len(scene.goal_sites)
    frames = np.empty((len(arrays["qpos"]), height, width, 3), np.uint8)
    renderer = mujoco.Renderer(model, height=height, width=width)
    try:
        for i, qpos in enumerate(arrays["qpos"]):
            data.qpos[:] = scene.base_qpos
            data.qpos[scene.dst] = qpos[scene.src]
            if scene.copy_mocap and model.nmocap:
                data.mocap_pos[:] = arrays["mocap_pos"][i]
                data.mocap_quat[:] = arrays["mocap_quat"][i]
            goal = arrays["goal"][i]
            if n_goal:
                _place_sites(
                    model, scene.goal_sites, scene.site_frames[:n_goal], goal.reshape(n_goal, 3)
                )
            if len(scene.achieved_sites):
                _place_sites(
                    model,
                    scene.achieved_sites,
                    scene.site_frames[n_goal:],
                    arrays["achieved"][i].reshape(-1, 3),
                )
            if scene.target_qadr >= 0:
                target = goal.astype(np.float64)
                target[0] += scene.target_shift
                data.qpos[scene.target_qadr : scene.target_qadr + 7] = target
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            renderer.render(out=frames[i])
    finally:
        renderer.close()  # now: freeing at interpreter exit fails once EGL is unloaded
    return frames


# --- the Point toys ---------------------------------------------------------------------------

_BACKGROUND = (245, 245, 245)
_ARENA = (200, 200, 200)
_GOAL = (220, 40, 40)
_AGENT = (40, 90, 220)
_PUCK = (90, 90, 90)


def _disc(img: np.ndarray, centre_px: np.ndarray, radius_px: float, colour) -> None:
    h, w = img.shape[:2]
    yy, xx = np.ogrid[:h, :w]
    inside = (xx - centre_px[0]) ** 2 + (yy - centre_px[1]) ** 2 <= radius_px**2
    img[inside] = colour


def _render_point(env, arrays, camera, width, height) -> np.ndarray:
    if camera is not None:
        raise ValueError(
            f"the Point envs are drawn from above; camera must be None, got {camera!r}"
        )
    config = env.config
    box = float(config.box)
    margin = 0.05 * min(width, height)
    scale = (min(width, height) - 2 * margin) / (2 * box)
    origin = np.array([width / 2, height / 2])

    def px(xy):  # world (x right, y up) to pixels (x right, y down)
        return origin + scale * np.array([xy[0], -xy[1]])

    agent_r = float(getattr(config, "agent_radius", 0.04 * box))
    puck_r = getattr(config, "puck_radius", None)
    goal_r = float(config.distance_threshold)
    frames = np.empty((len(arrays["agent"]), height, width, 3), np.uint8)
    for i in range(len(frames)):
        img = frames[i]
        img[:] = _BACKGROUND
        lo, hi = px((-box, box)).astype(int), px((box, -box)).astype(int)
        img[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1] = _ARENA
        img[lo[1] + 2 : hi[1] - 1, lo[0] + 2 : hi[0] - 1] = _BACKGROUND
        _disc(img, px(arrays["goal"][i]), max(goal_r * scale, 3.0), _GOAL)
        if puck_r is not None:
            _disc(img, px(arrays["puck"][i]), max(float(puck_r) * scale, 2.0), _PUCK)
        _disc(img, px(arrays["agent"][i]), max(agent_r * scale, 2.0), _AGENT)
    return frames


# --- public API ---------------------------------------------------------------------------------


def _arrays(kind: str, states: Any) -> tuple[dict[str, np.ndarray], tuple[int, ...]]:
    """The host arrays the drawing reads, leading axes flattened, and those axes."""
    try:
        obs, pipeline = states.obs, states.pipeline_state
        goal = np.asarray(obs["desired_goal"])
    except (AttributeError, KeyError, TypeError):
        raise ValueError(
            "states must be env States (.pipeline_state and .obs['desired_goal']), got "
            f"{type(states).__name__}"
        ) from None
    lead = goal.shape[:-1]
    n = int(np.prod(lead, dtype=np.int64))
    out = {"goal": goal.reshape(n, goal.shape[-1]).astype(np.float64)}
    if kind == "point":
        out["agent"] = np.asarray(pipeline.agent).reshape(n, 2)
        out["puck"] = np.asarray(pipeline.puck).reshape(n, 2)
    else:
        qpos = np.asarray(pipeline.qpos)
        if qpos.shape[:-1] != lead:
            raise ValueError(
                f"states' qpos has leading axes {qpos.shape[:-1]} but their goals {lead}"
            )
        out["qpos"] = qpos.reshape(n, -1).astype(np.float64)
        mocap_pos, mocap_quat = np.asarray(pipeline.mocap_pos), np.asarray(pipeline.mocap_quat)
        out["mocap_pos"] = mocap_pos.reshape(n, *mocap_pos.shape[len(lead) :])
        out["mocap_quat"] = mocap_quat.reshape(n, *mocap_quat.shape[len(lead) :])
        achieved = np.asarray(obs["achieved_goal"])
        out["achieved"] = achieved.reshape(n, achieved.shape[-1]).astype(np.float64)
    return out, lead


def render(
    env: Any,
    states: Any,
    *,
    camera: Any = None,
    width: int = 480,
    height: int = 480,
    grid: bool = False,
    cols: int | None = None,
) -> np.ndarray:
    """Pictures of env states, the goal drawn as gymnasium-robotics draws it.

    Args:
      env: the env the states are of: a Fetch*, Hand*, Jaco* or Panda* port (any of their
        registered names, Dense variants and ``impl`` included) or a Point* toy.
      states: one ``State`` or a pytree of them with leading axes (a rollout ``(T,)``, a
        batch ``(B,)``, or both ``(T, B)``), e.g. ``jax.vmap(env.reset)(keys)``; anything
        with ``.obs`` and the ``.pipeline_state`` attributes of :func:`state_fields` will do.
      camera: MuJoCo ports: None (gymnasium-robotics' default view), a dict overriding some
        of its ``distance`` / ``azimuth`` / ``elevation`` / ``lookat``, a camera name or id
        of the task's model (``-1``: the free camera) or a ``mujoco.MjvCamera``. Point
        envs: None only.
      width, height: pixels of one picture (one tile with ``grid``).
      grid: treat the last leading axis as envs and tile them into one picture per index
        of the other axes (``cols`` columns, default ``ceil(sqrt(B))``).
      cols: columns of the grid (``grid`` only).

    Returns:
      uint8 ``(F, H, W, 3)``: F the product of the leading axes (1 for one state), or with
      ``grid`` the product of all but the last, and ``(H, W)`` that of the grid.

    Raises:
      ValueError: for an unsupported env, a bad size, camera or ``cols``, or states whose
        axes do not fit; RenderUnavailable: when a MuJoCo env cannot be drawn here (no
        OpenGL backend; see :func:`gl_unavailable`).
    """
    kind = supported(env)
    width, height = _check_size("width", width), _check_size("height", height)
    if not isinstance(grid, bool):
        raise ValueError(f"grid must be a bool, got {grid!r}")
    if cols is not None and not grid:
        raise ValueError("cols applies to grid=True only")
    arrays, lead = _arrays(kind, states)
    if grid and not lead:
        raise ValueError("grid=True needs states with a leading env axis, got one state")
    if grid:
        _check_cols(cols, lead[-1])
    draw = _render_point if kind == "point" else _render_mujoco
    frames = draw(env, arrays, camera, width, height)
    if not grid:
        return frames
    frames = frames.reshape(*lead, height, width, 3)
    tiled = tile(frames, cols)
    return tiled.reshape(-1, *tiled.shape[-3:])


def tile(frames: Any, cols: int | None = None) -> np.ndarray:
    """Pictures side by side: ``(..., N, H, W, C)`` -> ``(..., rows * H, cols * W, C)``.

    Args:
      frames: pictures with the tile axis fourth from last (e.g. ``(T, B, H, W, 3)``).
      cols: tiles a row (default ``ceil(sqrt(N))``, at most N); rows fill left to right and
        the last row's missing tiles are black.

    Returns:
      The tiled array, of ``frames``' dtype.

    Raises:
      ValueError: when ``frames`` has fewer than four axes or ``cols`` is not a positive int.
    """
    frames = np.asarray(frames)
    if frames.ndim < 4:
        raise ValueError(f"frames must be (..., N, H, W, C), got shape {frames.shape}")
    *lead, n, h, w, c = frames.shape
    cols = _check_cols(cols, n)
    rows = math.ceil(n / cols)
    pad = rows * cols - n
    if pad:
        blank = np.zeros((*lead, pad, h, w, c), frames.dtype)
        frames = np.concatenate([frames, blank], axis=len(lead))
    k = len(lead)
    frames = frames.reshape(*lead, rows, cols, h, w, c)
    # (..., rows, cols, h, w, c) -> (..., rows, h, cols, w, c)
    order = (*range(k), k, k + 2, k + 1, k + 3, k + 4)
    return frames.transpose(order).reshape(*lead, rows * h, cols * w, c)


def _check_frames(frames: Any) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] < 1:
        raise ValueError(f"frames must be (T >= 1, H, W, 3), got shape {frames.shape}")
    if frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8, got {frames.dtype}")
    return frames


def _check_suffix(path: Path, allowed: Sequence[str]) -> str:
    suffix = path.suffix.lower()
    if suffix not in allowed:
        raise ValueError(f"{str(path)!r}: the file name must end in one of {list(allowed)}")
    return suffix


def write_video(path: str | os.PathLike, frames: Any, fps: float = 25.0) -> Path:
    """Writes frames as a video: H.264 MP4 through imageio-ffmpeg, or an animated GIF.

    Args:
      path: the file, ending in one of :data:`VIDEO_SUFFIXES` (its directory is created).
      frames: uint8 ``(T, H, W, 3)``, e.g. from :func:`render`. Odd sizes are padded by one
        black row / column (H.264 in yuv420p needs even sizes).
      fps: frames a second (a Fetch / Hand step is 0.04 s: 25 is real time).

    Returns:
      The path written.

    Raises:
      ValueError: for another suffix, bad frames or fps; ImportError: when the video
        backend is missing (``pip install "jaxher[render]"``).
    """
    path = Path(path)
    suffix = _check_suffix(path, VIDEO_SUFFIXES)
    frames = _check_frames(frames)
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not 0 < fps <= 1000:
        raise ValueError(f"fps must be a number in (0, 1000], got {fps!r}")
    try:
        import imageio.v2 as imageio
    except ImportError as err:
        raise ImportError(
            f'write_video needs imageio: pip install "jaxher[render]" ({err})'
        ) from None
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        import imageio.v3 as iio

        # Pillow's GIF writer: duration in milliseconds a frame, loop=0 repeats forever
        iio.imwrite(path, frames, plugin="pillow", extension=".gif", duration=1000.0 / fps, loop=0)
        return path
    try:
        import imageio_ffmpeg  # noqa: F401  (imageio's FFMPEG format needs it)
    except ImportError as err:
        raise ImportError(
            f'writing {suffix} needs imageio-ffmpeg: pip install "jaxher[render]" ({err})'
        ) from None
    _, h, w, _ = frames.shape
    frames = np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)))
    with warnings.catch_warnings():
        # imageio-ffmpeg starts ffmpeg with fork + exec; JAX warns about any fork once its
        # threads run, but an exec right after the fork is safe.
        warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
        # macro_block_size=1: the padding above already fits yuv420p; imageio's default
        # (16) would rescale every other size.
        with imageio.get_writer(
            path, format="FFMPEG", fps=fps, codec="libx264", quality=8, macro_block_size=1
        ) as writer:
            for frame in frames:
                writer.append_data(frame)
    return path


def write_image(path: str | os.PathLike, frame: Any) -> Path:
    """Writes one picture ``(H, W, 3)`` uint8 (or the first of ``(T, H, W, 3)``) as PNG.

    Raises:
      ValueError: for a name not ending in ``.png`` or a bad array.
    """
    path = Path(path)
    _check_suffix(path, (".png",))
    frame = np.asarray(frame)
    frames = _check_frames(frame[None] if frame.ndim == 3 else frame)
    try:
        import imageio.v2 as imageio
    except ImportError as err:
        raise ImportError(
            f'write_image needs imageio: pip install "jaxher[render]" ({err})'
        ) from None
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(path, frames[0], format="PNG")
    return path
