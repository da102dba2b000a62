"""XLA compile options and the persistent compilation cache of jaxher's programs.

``jaxher train`` / ``eval`` / ``reproduce`` (and :func:`jaxher.runner.start`) compile their
programs with :func:`compiler_options`:

- on a CPU, XLA's older loop-fusion code generator and LLVM -O1 for the generated code: the
  MJX and learner programs compile markedly faster than under XLA's defaults, at run times
  within noise (``benchmarks/xla_cpu.py``; figures in ``docs/results.md``);
- on a GPU, XLA's deterministic ops (``xla_gpu_deterministic_ops``: no atomics in scatters,
  no timing-based autotuning), so that a fresh compile gives the same result for a seed
  (``docs/reproducibility.md``).

An option that ``$XLA_FLAGS`` already names is left to it, so
``XLA_FLAGS=--xla_gpu_deterministic_ops=false`` restores XLA's default. Your own
``jax.jit`` of a trainer's functions gets the same programs with
``compiler_options=jaxher.xla.compiler_options(jax.default_backend())``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

__all__ = [
    "COMPILE_CACHE_ENV",
    "CPU_COMPILER_OPTIONS",
    "GPU_COMPILER_OPTIONS",
    "KERNEL_CACHE_ENV",
    "compile_cache_dir",
    "compiler_options",
    "describe",
    "enable_compile_cache",
    "enable_kernel_cache",
    "xla_flags_with",
]

COMPILE_CACHE_ENV = "JAXHER_COMPILE_CACHE"
"""Environment variable naming the persistent compile cache directory (``none``: off)."""
KERNEL_CACHE_ENV = "JAXHER_KERNEL_CACHE"
"""Environment variable naming MuJoCo Warp's kernel cache directory (unset: Warp's own)."""

# XLA's CPU option that selects the MLIR fusion emitters (jaxlib 0.10 / 0.11's default) over
# the older loop-fusion code generator; an unknown option fails the compile by name.
FUSION_EMITTERS = "xla_cpu_use_fusion_emitters"
# XLA's optimisation level for LLVM's pass pipeline over the code it generates (default 3).
BACKEND_OPT_LEVEL = "xla_backend_optimization_level"
# Deterministic implementations of the ops that otherwise use atomics, and no autotuning.
DETERMINISTIC_OPS = "xla_gpu_deterministic_ops"

CPU_COMPILER_OPTIONS: dict[str, Any] = {FUSION_EMITTERS: False, BACKEND_OPT_LEVEL: 1}
"""A CPU's options: the older loop-fusion code generator (faster MJX compiles) and LLVM -O1
(LLVM's code generation is most of a learner compile there; the matmuls are library calls)."""

GPU_COMPILER_OPTIONS: dict[str, Any] = {DETERMINISTIC_OPS: True}
"""A GPU's option: one result per seed, also from a fresh compile."""

_WORDS = {
    FUSION_EMITTERS: "fusion emitters off",
    BACKEND_OPT_LEVEL: "LLVM -O{}",
    DETERMINISTIC_OPS: "deterministic ops",
}


def compiler_options(backend: str, xla_flags: str | None = None) -> dict[str, Any]:
    """XLA compile options of jaxher's programs on ``backend``.

    Args:
      backend: ``jax.default_backend()`` (``"cpu"``, ``"gpu"``, ...).
      xla_flags: the process's ``$XLA_FLAGS`` (default: read from the environment); an
        option it names is left to it.

    Returns:
      :data:`CPU_COMPILER_OPTIONS` on a CPU, :data:`GPU_COMPILER_OPTIONS` on a GPU, ``{}``
      elsewhere, less the options ``xla_flags`` names. Float32 rounding differs between
      settings, so a run is deterministic per device *and* setting.
    """
    if xla_flags is None:
        xla_flags = os.environ.get("XLA_FLAGS", "")
    options = {"cpu": CPU_COMPILER_OPTIONS, "gpu": GPU_COMPILER_OPTIONS}.get(backend, {})
    return {k: v for k, v in options.items() if k not in xla_flags}


def xla_flags_with(options: Mapping[str, Any], xla_flags: str) -> str:
    """``xla_flags`` with ``--name=value`` appended for each of ``options``: the same settings
    for a process that sets ``$XLA_FLAGS`` before JAX starts (e.g. a test session)."""
    flags = [xla_flags.strip()] if xla_flags.strip() else []
    for name, value in options.items():
        flags.append(f"--{name}={str(value).lower() if isinstance(value, bool) else value}")
    return " ".join(flags)


def describe(options: Mapping[str, Any]) -> str:
    """``options`` in words, for a run's header ("" for none)."""
    if not options:
        return "XLA's defaults"
    said = ", ".join(_WORDS.get(k, f"{k}={{}}").format(v) for k, v in options.items())
    if DETERMINISTIC_OPS in options:
        why, example = "one result per seed in a fresh compile too", f"{DETERMINISTIC_OPS}=false"
    else:
        why, example = "faster compiles", f"{BACKEND_OPT_LEVEL}=3"
    return f"{said} ({why}; XLA_FLAGS=--{example} restores XLA's default)"


def _cache_choice(flag: str | None, environ: Mapping[str, str]) -> tuple[str | None, str]:
    if flag is not None:
        value, source = flag, "--compile-cache"
    elif environ.get(COMPILE_CACHE_ENV) is not None:
        value, source = environ[COMPILE_CACHE_ENV], f"${COMPILE_CACHE_ENV} ="
    else:
        value = os.path.join(os.path.expanduser("~"), ".cache", "jaxher", "xla")
        source = "the default compile cache"
    return (None if value.lower() == "none" else value), source


def compile_cache_dir(flag: str | None, environ: Mapping[str, str] = os.environ) -> str | None:
    """The persistent compile cache directory: ``flag`` if given, else
    ``$JAXHER_COMPILE_CACHE``, else ``~/.cache/jaxher/xla``; ``"none"`` (from either) is None."""
    return _cache_choice(flag, environ)[0]


def enable_compile_cache(flag: str | None) -> str | None:
    """Points JAX's persistent cache at :func:`compile_cache_dir` (created) before anything
    compiles; returns it (None: no cache).

    Raises:
      ValueError: naming where the directory came from, when it cannot be created or written.
    """
    directory, origin = _cache_choice(flag, os.environ)
    if directory is None:
        return None
    source = f"{origin} {directory!r}"
    fix = f"give a writable directory or 'none' (--compile-cache or ${COMPILE_CACHE_ENV})"
    _writable(directory, source, fix)
    import jax

    jax.config.update("jax_compilation_cache_dir", directory)
    return directory


def _writable(directory: str, source: str, fix: str) -> None:
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{source} cannot be created ({err.strerror}); {fix}") from None
    if not os.access(directory, os.W_OK):
        raise ValueError(f"{source} is not writable; {fix}")


def enable_kernel_cache(flag: str | None, environ: Mapping[str, str] = os.environ) -> str | None:
    """Points MuJoCo Warp's kernel cache at ``flag`` (else ``$JAXHER_KERNEL_CACHE``; neither:
    Warp's own, ``~/.cache/warp``), created, before Warp builds its kernels; returns it.

    Warp builds the kernels of a model at their first launch (about a minute for a port,
    against seconds once cached) and reads ``$WARP_CACHE_PATH`` (or ``warp.config.
    kernel_cache_dir``) when it initialises: a cache shipped beside a run's results spares a
    fresh machine those builds.

    Raises:
      ValueError: naming the directory when it cannot be created or written, or when Warp
        was initialised already (its kernels go where it was pointed then).
    """
    if flag is not None:
        directory, origin = flag, "--kernel-cache"
    elif environ.get(KERNEL_CACHE_ENV):
        directory, origin = environ[KERNEL_CACHE_ENV], f"${KERNEL_CACHE_ENV} ="
    else:
        return None
    source = f"{origin} {directory!r}"
    fix = f"give a writable directory (--kernel-cache or ${KERNEL_CACHE_ENV})"
    _writable(directory, source, fix)
    directory = os.path.abspath(directory)
    import sys

    warp = sys.modules.get("warp")
    if warp is not None and getattr(getattr(warp, "context", None), "runtime", None) is not None:
        raise ValueError(f"{source}: Warp is initialised already; set the cache before it runs")
    os.environ["WARP_CACHE_PATH"] = directory
    if warp is not None and hasattr(warp, "config"):
        warp.config.kernel_cache_dir = directory
    return directory
