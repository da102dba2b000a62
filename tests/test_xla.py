"""jaxher.xla: the compile options per backend, their words, the compile cache."""

from __future__ import annotations

import os

import pytest

from jaxher import xla


def test_compiler_options_per_backend_leave_what_xla_flags_names():
    both = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}
    assert xla.compiler_options("cpu", "") == both
    assert xla.compiler_options("cpu", "--xla_force_host_platform_device_count=2") == both
    assert xla.compiler_options("cpu", "--xla_cpu_use_fusion_emitters=true") == {
        "xla_backend_optimization_level": 1
    }
    assert xla.compiler_options("cpu", "--xla_backend_optimization_level=3") == {
        "xla_cpu_use_fusion_emitters": False
    }
    named = "--xla_backend_optimization_level=3 --xla_cpu_use_fusion_emitters=true"
    assert xla.compiler_options("cpu", named) == {}
    assert xla.compiler_options("gpu", "") == {"xla_gpu_deterministic_ops": True}
    assert xla.compiler_options("gpu", "--xla_gpu_deterministic_ops=false") == {}
    assert xla.compiler_options("tpu", "") == {}


def test_compiler_options_read_xla_flags_from_the_environment(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_deterministic_ops=false")
    assert xla.compiler_options("gpu") == {}
    monkeypatch.delenv("XLA_FLAGS")
    assert xla.compiler_options("gpu") == xla.GPU_COMPILER_OPTIONS


def test_the_gpu_option_is_one_this_jaxlib_knows():
    import jax
    import jax.numpy as jnp

    # A name XLA no longer had would fail every GPU compile ("No such compile option"); the
    # option set parses on any backend, so a CPU compile checks the name.
    f = jax.jit(lambda x: x @ x, compiler_options=xla.GPU_COMPILER_OPTIONS)
    assert float(f(jnp.ones((2, 2))).sum()) == 8.0
    with pytest.raises(Exception, match="No such compile option"):
        jax.jit(lambda x: x + 1, compiler_options={"xla_gpu_no_such_option": True})(1.0)


def test_every_option_is_described_with_how_to_turn_it_off():
    for backend, off in (("cpu", "--xla_backend_optimization_level=3"),
                         ("gpu", "--xla_gpu_deterministic_ops=false")):  # fmt: skip
        said = xla.describe(xla.compiler_options(backend, ""))
        assert off in said, said
    assert "deterministic ops (one result per seed" in xla.describe(xla.GPU_COMPILER_OPTIONS)
    assert xla.describe({}) == "XLA's defaults"


def test_xla_flags_with_writes_the_options_as_xla_reads_them():
    both = xla.compiler_options("cpu", "")
    assert xla.xla_flags_with(both, "") == (
        "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=1"
    )
    assert xla.xla_flags_with(both, " --a=1 ").startswith("--a=1 --xla_cpu_use_fusion")
    assert xla.xla_flags_with({}, "--a=1") == "--a=1"


def test_compile_cache_dir_resolution():
    default = os.path.join(os.path.expanduser("~"), ".cache", "jaxher", "xla")
    assert xla.compile_cache_dir(None, {}) == default
    assert xla.compile_cache_dir(None, {"JAXHER_COMPILE_CACHE": "/x"}) == "/x"
    assert xla.compile_cache_dir("/y", {"JAXHER_COMPILE_CACHE": "/x"}) == "/y"
    assert xla.compile_cache_dir("none", {"JAXHER_COMPILE_CACHE": "/x"}) is None
    assert xla.compile_cache_dir(None, {"JAXHER_COMPILE_CACHE": "None"}) is None


def test_the_kernel_cache_points_warp_at_the_directory_before_it_initialises(tmp_path, monkeypatch):
    import sys
    import types

    for name in ("WARP_CACHE_PATH", xla.KERNEL_CACHE_ENV):  # restored after the test
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    assert xla.enable_kernel_cache(None) is None  # Warp's own default, nothing set
    assert "WARP_CACHE_PATH" not in os.environ
    got = xla.enable_kernel_cache(str(tmp_path / "run" / "warp"))
    assert got == str(tmp_path / "run" / "warp") and os.path.isdir(got)
    assert os.environ["WARP_CACHE_PATH"] == got
    monkeypatch.setenv(xla.KERNEL_CACHE_ENV, str(tmp_path / "env"))
    assert xla.enable_kernel_cache(None) == str(tmp_path / "env")
    # an imported, not yet initialised Warp gets its config set too; an initialised one: refused
    warp = types.SimpleNamespace(config=types.SimpleNamespace(kernel_cache_dir=None),
                                 context=types.SimpleNamespace(runtime=None))  # fmt: skip
    monkeypatch.setitem(sys.modules, "warp", warp)
    assert xla.enable_kernel_cache(str(tmp_path / "w")) == warp.config.kernel_cache_dir
    warp.context.runtime = object()
    with pytest.raises(ValueError, match="Warp is initialised already"):
        xla.enable_kernel_cache(str(tmp_path / "w"))


def test_an_unusable_kernel_cache_is_refused_by_name(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.raises(ValueError, match=r"--kernel-cache '.*a-file/warp' cannot be created"):
        xla.enable_kernel_cache(str(blocker / "warp"))
