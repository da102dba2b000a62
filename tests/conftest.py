"""Test-session setup: XLA's CPU settings and a persistent compilation cache for the tests.

CPU compiles (of MJX programs and of the learner) are most of the suite's time. Two settings
cut them:

- ``jaxher train``'s own CPU compiler options (``jaxher.xla.CPU_COMPILER_OPTIONS``): XLA's
  older loop-fusion code generator (``--xla_cpu_use_fusion_emitters=false``) and LLVM -O1
  (``--xla_backend_optimization_level=1``), measured in ``benchmarks/results/xla-cpu-cpu.md``
  (``docs/reproducibility.md``). Compiler settings, not code paths: the programs are the
  ones users run, their float32 rounding may differ, and every tolerance in the suite
  holds either way.
  Appended to ``XLA_FLAGS`` before JAX starts its backend, each unless ``XLA_FLAGS`` already
  names it (``XLA_FLAGS="--xla_cpu_use_fusion_emitters=true
  --xla_backend_optimization_level=3"`` runs the suite on XLA's defaults); the tests'
  subprocesses inherit it.
- One compilation cache for the whole session, shared by the pytest-xdist workers (they
  inherit this process's environment): tests that build the same program (the CLI tests
  train identical tiny configs in fresh trainers) load it instead of compiling it again,
  whichever worker compiled it first. It lives in a
  temporary directory that the process that made it removes at the end, so nothing leaks
  between CI runs.
"""

from __future__ import annotations

import os
import shutil
import tempfile

from jaxher.xla import compiler_options, xla_flags_with  # imports no jax

# The CLI's own rule on a CPU: each option unless XLA_FLAGS already names it.
if _options := compiler_options("cpu", os.environ.get("XLA_FLAGS", "")):
    os.environ["XLA_FLAGS"] = xla_flags_with(_options, os.environ.get("XLA_FLAGS", ""))

import jax  # after XLA_FLAGS is set

_OWNER = "JAXHER_TEST_XLA_CACHE" not in os.environ
if _OWNER:
    os.environ["JAXHER_TEST_XLA_CACHE"] = tempfile.mkdtemp(prefix="jaxher-xla-cache-")
_CACHE = os.environ["JAXHER_TEST_XLA_CACHE"]
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE  # inherited by CLI subprocesses
os.environ["JAXHER_COMPILE_CACHE"] = _CACHE  # the CLI's own default (else ~/.cache/jaxher)
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_sessionfinish(session, exitstatus):
    if _OWNER:  # the main pytest process, after every worker has finished
        shutil.rmtree(_CACHE, ignore_errors=True)
