"""Test-session setup: XLA's CPU settings and a persistent compilation cache for the tests.

CPU compiles of MJX programs are most of the suite's time. Two settings cut them:

- ``--xla_cpu_use_fusion_emitters=false``: XLA's older loop-fusion code generator compiles
  MJX programs faster than the MLIR fusion emitters that jaxlib 0.10 / 0.11 use by default
  (``benchmarks/results/xla-cpu-cpu.md``; README, "Tests"). A compiler setting, not a code
  path: the programs are the ones users run, their float32 rounding may differ, and every
  tolerance in the suite holds either way (the whole suite passed with and without it).
  Appended to ``XLA_FLAGS`` before JAX starts its backend, unless ``XLA_FLAGS`` already
  sets it (``XLA_FLAGS=--xla_cpu_use_fusion_emitters=true`` runs the suite on the
  default); the tests' subprocesses inherit it.
- One compilation cache for the whole session, shared by the pytest-xdist workers (they
  inherit this process's environment): tests that build the same program (the CLI tests
  train identical tiny configs in fresh trainers) load it instead of compiling it again,
  whichever worker compiled it first. (A measured run with one cache per worker had no
  program in common between the two, so today the hits are within a worker.) It lives in a
  temporary directory that the process that made it removes at the end, so nothing leaks
  between CI runs.
"""

from __future__ import annotations

import os
import shutil
import tempfile

from jaxher.cli import FUSION_EMITTERS, xla_compiler_options  # imports no jax

# The CLI's own rule on a CPU: the option off unless XLA_FLAGS already names it.
if xla_compiler_options("cpu", os.environ.get("XLA_FLAGS", "")):
    flags = f"{os.environ.get('XLA_FLAGS', '')} --{FUSION_EMITTERS}=false"
    os.environ["XLA_FLAGS"] = flags.strip()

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
