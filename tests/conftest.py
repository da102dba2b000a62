"""Test-session setup: a persistent XLA compilation cache shared by the tests.

Several tests build the same small programs (the CLI tests train identical tiny configs in
fresh trainers); a session-wide cache turns the repeated CPU compiles into cache hits. The
cache lives in a temporary directory removed at the end of the session, so no state leaks
between CI runs.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import jax

_CACHE = tempfile.mkdtemp(prefix="jaxher-xla-cache-")
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE  # inherited by CLI subprocesses
os.environ["JAXHER_COMPILE_CACHE"] = _CACHE  # the CLI's own default (else ~/.cache/jaxher)
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_sessionfinish(session, exitstatus):
    shutil.rmtree(_CACHE, ignore_errors=True)
