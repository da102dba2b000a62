"""MJX implementations of the ports' physics: MJX's JAX code or MuJoCo Warp.

``envs.make("FetchPush", impl="warp", naconmax=32 * N)`` steps the same ported model with
MuJoCo Warp (``mjx.put_model(m, impl="warp")``; needs ``warp-lang``, ``pip install -e
".[warp]"``) instead of MJX's JAX implementation. Why: on the ported Fetch model Warp with
C MuJoCo's primitive box-box collider follows C MuJoCo (float64) to 7e-6 rad over 10 env
steps where MJX's JAX code is 1e-3 away (``benchmarks/results/warp-physics-cpu.md``), and
on a GPU it steps the ported models several times faster (measured: docs/results.md).

Warp's buffers are sized up front (MuJoCo's names):

- ``naconmax``: contacts of **all** worlds stepped together in one batched call (all
  ``num_envs`` of a rollout, times the seeds when ``train`` is vmapped over seeds); the
  contact arrays of a batched Warp ``Data`` are one shared pool, not one per world;
- ``njmax``: constraint rows of one world.

A step that needs more sets the world's ``overflow`` flag and drops what did not fit;
:func:`overflow` reads the flag, and the envs report it in ``info["physics_overflow"]``.

Warp's ``Data`` is made per world inside the batching ``vmap`` and its shared leaves have
no env axis, so batched tree operations on env states go through
:func:`envs.base.select_envs`, which leaves them alone.

The Fetch and Hand tasks take ``impl``. A vmapped ``lax.while_loop`` must not carry Warp's
``Data`` (MJX 3.11 leaks tracers of its empty buffers out of the loop: an
``UnexpectedTracerError`` when the program runs); the Hand reset's loop of settle attempts
carries the integration variables instead (:meth:`envs.hand.base.HandManipulateEnv.reset`).

Warp's kernels sum forces and hand out contact and constraint rows with atomic operations,
whose order on a GPU varies from launch to launch, so by default a Warp run does not repeat
itself bit for bit (``docs/reproducibility.md``). :func:`set_warp_determinism` turns on
warp-lang's deterministic atomics (1.15 and later) for the whole process.
"""

from __future__ import annotations

import copy
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from envs._checks import is_int

__all__ = [
    "IMPLS",
    "WARP_DETERMINISM",
    "check_options",
    "check_warp_determinism",
    "forward_kinematics",
    "impl_model",
    "make_data",
    "overflow",
    "overflow_info",
    "set_warp_determinism",
    "warp_determinism",
    "with_naconmax",
]

IMPLS = ("jax", "warp")

WARP_DETERMINISM = ("off", "run-to-run", "gpu-to-gpu")
"""The modes of :func:`set_warp_determinism`: warp-lang's ``DeterministicMode`` members
``NOT_GUARANTEED``, ``RUN_TO_RUN`` (bit-exact repeats on one GPU architecture) and
``GPU_TO_GPU`` (also across architectures)."""
_WARP_MODE_NAMES = ("NOT_GUARANTEED", "RUN_TO_RUN", "GPU_TO_GPU")
# MuJoCo Warp's sensor kernels, left as they are: the tactile sensor's kernel takes the max
# and the sum of one array, a pattern warp-lang's deterministic mode rejects when it builds
# the module; the envs' models have no sensors whose kernels use atomics (impl_model checks)
_WARP_UNCOVERED_MODULES = ("mujoco.mjx.third_party.mujoco_warp._src.sensor",)
_WARP_ATOMIC_SENSORS = ("mjSENS_TOUCH", "mjSENS_TACTILE", "mjSENS_CONTACT")


def check_options(config: Any) -> None:
    """Validates ``config.impl``, ``config.naconmax`` and ``config.njmax`` (ValueError that
    names the bad value and the allowed ones)."""
    impl, naconmax, njmax = config.impl, config.naconmax, config.njmax
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {', '.join(map(repr, IMPLS))}, got {impl!r}")
    if impl == "jax":
        if naconmax is not None or njmax is not None:
            raise ValueError(
                "naconmax / njmax size MuJoCo Warp's buffers and need impl='warp'; got "
                f"naconmax={naconmax!r}, njmax={njmax!r} with impl='jax'"
            )
        return
    if naconmax is None:
        raise ValueError(
            "impl='warp' needs naconmax: the contacts of all worlds stepped together "
            "(e.g. 32 x num_envs x seeds for Fetch); see envs.impl"
        )
    for name, value in (("naconmax", naconmax), ("njmax", njmax)):
        if value is not None and not (is_int(value) and value >= 1):
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        raise ValueError("impl='warp' needs warp-lang: pip install -e '.[warp]'")


def impl_model(mj_model: mujoco.MjModel, impl: str) -> mujoco.MjModel:
    """The ``MjModel`` handed to MJX for ``impl``: ``mj_model`` itself for ``"jax"``; for
    ``"warp"`` a copy with ``mjDSBL_NATIVECCD`` set.

    Why the flag: MJX-Warp 3.11 collides box-box pairs by CCD unless it is set, and CCD
    makes one contact where a tilted Fetch finger box rests on the table and C MuJoCo's
    box-box collider makes four (the arm leaves C by 1e-2 rad in 10 env steps); with the
    flag Warp uses the primitive collider, as C does (C's own results are bit-identical
    with and without it on the Fetch model). ``benchmarks/warp_physics.py`` measured both.
    """
    if impl == "jax":
        return mj_model
    if warp_determinism() != "off":
        _check_covered(mj_model)
    m = copy.copy(mj_model)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
    return m


def set_warp_determinism(mode: str) -> str:
    """Sets warp-lang's deterministic atomics for every MuJoCo Warp kernel of the process.

    Warp rewrites a kernel's floating-point atomic sums into a sort and a fixed-order reduce
    and its atomic counters (MuJoCo Warp's contact and constraint slots) into a count, a scan
    and a replay (warp-lang 1.15's deterministic execution; on a CPU, where Warp's kernels run
    serially and repeat anyway, the results are unchanged). The mode is set in
    ``warp.config.deterministic`` (modules created later) and in the ``deterministic``
    option of each module loaded already (MuJoCo Warp's, loaded with ``mujoco.mjx``), which
    rebuilds their kernels at the next launch under the mode's own cache entries. Left out:
    MuJoCo Warp's sensor kernels (the tactile sensor's mixes a max and a sum on one array,
    which the mode rejects); a Warp env whose model has touch, tactile or contact sensors,
    or energy on (the sensor kernels with atomics), is refused while a mode is on.

    Process-wide, as XLA's flags are: call it before the envs are stepped, once per process.

    Args:
      mode: one of :data:`WARP_DETERMINISM`.

    Returns:
      The mode set before.

    Raises:
      ValueError: naming ``mode`` and the allowed ones; or, for a mode other than ``"off"``,
        when warp-lang is missing or older than 1.15.
    """
    wp = _warp_with_modes(mode)
    if wp is None:
        return "off"
    before = warp_determinism()
    value = getattr(wp.DeterministicMode, _WARP_MODE_NAMES[WARP_DETERMINISM.index(mode)])
    wp.config.deterministic = value
    from warp._src import context  # the loaded modules: warp-lang has no public listing

    for name, module in list(context.user_modules.items()):
        if name in _WARP_UNCOVERED_MODULES:
            continue
        if module.options.get("deterministic") != value:
            module.options["deterministic"] = value
            module.mark_modified()
    return before


def check_warp_determinism(mode: str) -> None:
    """Raises ValueError unless :func:`set_warp_determinism` can set ``mode`` here: naming
    ``mode`` and the allowed ones, or, for a mode other than ``"off"``, the warp-lang found."""
    _warp_with_modes(mode)


def warp_determinism() -> str:
    """The process's :func:`set_warp_determinism` mode (``"off"`` without warp-lang >= 1.15)."""
    wp = _warp_with_modes("off")
    if wp is None:
        return "off"
    return WARP_DETERMINISM[_WARP_MODE_NAMES.index(wp.config.deterministic.name)]


def _warp_with_modes(mode: str):
    """warp-lang's module where it has deterministic modes (1.15 and later), else None;
    ValueError for a ``mode`` not in :data:`WARP_DETERMINISM`, or other than ``"off"``
    without such a warp-lang."""
    if mode not in WARP_DETERMINISM:
        raise ValueError(
            f"Warp determinism must be one of {', '.join(map(repr, WARP_DETERMINISM))}, "
            f"got {mode!r}"
        )
    from mujoco.mjx import warp as mjx_warp

    wp = None
    if mjx_warp.WARP_INSTALLED:
        import warp as wp
    if wp is not None and hasattr(wp, "DeterministicMode"):
        return wp
    if mode != "off":
        found = "not installed" if wp is None else f"warp-lang {wp.__version__}"
        raise ValueError(
            f"Warp determinism {mode!r} needs warp-lang >= 1.15 ({found}): "
            "pip install 'warp-lang>=1.15,<1.16'"
        )
    return None


def _check_covered(m: mujoco.MjModel) -> None:
    """Raises ValueError when ``m`` needs a kernel that :func:`set_warp_determinism` leaves
    out (touch, tactile or contact sensors, energy)."""
    names = [mujoco.mjtSensor(t).name for t in m.sensor_type]
    found = sorted({n for n in names if n in _WARP_ATOMIC_SENSORS})
    if m.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_ENERGY):
        found.append("energy")
    if found:
        raise ValueError(
            f"Warp determinism {warp_determinism()!r} does not cover MuJoCo Warp's sensor "
            f"kernels, which this model needs ({', '.join(found)}): set_warp_determinism('off')"
            " or impl='jax'"
        )


def make_data(
    m: mujoco.MjModel, mjx_model: mjx.Model, config: Any, njmax_default: int | None = None
) -> mjx.Data:
    """Fresh ``mjx.Data`` for ``config.impl`` (``m`` is :func:`impl_model`'s model; Warp's
    ``make_data`` takes the ``MjModel``, MJX's JAX one the ``mjx.Model``). ``njmax_default``
    is the task's row budget where ``config.njmax`` is None (MuJoCo Warp's own guess, 64 for
    Fetch, is below the 83 rows C MuJoCo met with a finger pushing the block)."""
    if config.impl == "jax":
        return mjx.make_data(mjx_model)
    njmax = config.njmax if config.njmax is not None else njmax_default
    return mjx.make_data(m, impl="warp", naconmax=config.naconmax, njmax=njmax)


def forward_kinematics(mjx_model: mjx.Model, d: mjx.Data) -> mjx.Data:
    """Positions and the centres of mass the Jacobians read, for data whose ``qpos`` was
    written: MJX's ``kinematics`` + ``com_pos``; ``com_pos`` has no Warp entry point in MJX
    3.11, so Warp runs its whole ``forward``."""
    if mjx_model.impl == mjx.Impl.WARP:
        return mjx.forward(mjx_model, d)
    return mjx.com_pos(mjx_model, mjx.kinematics(mjx_model, d))


def overflow(d: mjx.Data) -> jax.Array:
    """``True`` where MuJoCo Warp dropped contacts or constraint rows in the last step
    (its per-world ``overflow`` flag); always ``False`` for MJX's JAX implementation."""
    flag = getattr(d._impl, "overflow", None)
    if flag is None:
        return jnp.zeros((), bool)
    return jnp.asarray(flag) != 0


def overflow_info(impl: str, d: mjx.Data) -> dict[str, jax.Array]:
    """The env ``info`` entry of :func:`overflow` for ``impl``: ``{"physics_overflow": ...}``
    on Warp, ``{}`` on MJX's JAX code (which has no buffers to overflow)."""
    return {"physics_overflow": overflow(d)} if impl == "warp" else {}


def with_naconmax(name: str, options: dict[str, Any], worlds: int) -> dict[str, Any]:
    """``options`` (``envs.make`` overrides for env ``name``) with ``naconmax`` filled in for
    ``impl="warp"`` when absent: the task's ``WARP_CONTACTS_PER_WORLD`` x ``worlds``, the
    worlds that one batched call steps (envs of a rollout x seeds vmapped together)."""
    if options.get("impl") != "warp" or "naconmax" in options:
        return options
    import envs

    per_world = getattr(envs.spec(name).resolve(), "WARP_CONTACTS_PER_WORLD", None)
    if per_world is None:
        return options  # not a Warp-capable task: envs.make names the unknown option
    return {**options, "naconmax": per_world * worlds}
