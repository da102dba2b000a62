"""``import envs`` prints nothing: MJX's "Failed to import warp" lines are held back where
warp-lang is simply not installed (:mod:`envs._quiet_mjx`), and nothing else is."""

from __future__ import annotations

import importlib.util
import os
import pathlib
import subprocess
import sys

import pytest

from envs import _quiet_mjx

ROOT = pathlib.Path(__file__).resolve().parents[1]

_FAKE_MJX = """
print("Failed to import warp: No module named 'warp'")
print("before")
print("Failed to import mujoco_warp: No module named 'warp'")
print("Failed to import warp: libcuda.so.1: cannot open shared object file")
if RAISE:
    raise ImportError("fake mjx failed")
"""

# Loads _quiet_mjx by path so that the fake ``mujoco`` below is the only MuJoCo imported.
_IMPORT_FAKE = f"""
import importlib.util, sys
spec = importlib.util.spec_from_file_location("q", {str(ROOT / "envs" / "_quiet_mjx.py")!r})
q = importlib.util.module_from_spec(spec)
spec.loader.exec_module(q)
q.import_mjx()
print("imported", "mujoco.mjx" in sys.modules)
"""


def _run(code: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env={**os.environ, "JAX_PLATFORMS": "cpu", **env},
    )


def test_drop_warp_absent_lines_drops_only_the_two_lines():
    text = (
        "a\n"
        "Failed to import warp: No module named 'warp'\n"
        "Failed to import warp: No module named 'warp' (extra)\n"
        "Failed to import mujoco_warp: No module named 'warp'\n"
        "Failed to import mujoco_warp: RuntimeError\n"
        "b"
    )
    assert _quiet_mjx.drop_warp_absent_lines(text) == (
        "a\n"
        "Failed to import warp: No module named 'warp' (extra)\n"
        "Failed to import mujoco_warp: RuntimeError\n"
        "b"
    )
    assert _quiet_mjx.drop_warp_absent_lines("") == ""


@pytest.mark.parametrize("raises", [False, True])
def test_import_mjx_passes_other_output_through_even_when_the_import_fails(tmp_path, raises):
    (tmp_path / "mujoco" / "mjx").mkdir(parents=True)
    (tmp_path / "mujoco" / "__init__.py").write_text("")
    (tmp_path / "mujoco" / "mjx" / "__init__.py").write_text(f"RAISE = {raises}\n{_FAKE_MJX}")
    out = _run(_IMPORT_FAKE, PYTHONPATH=str(tmp_path))
    expected = "before\nFailed to import warp: libcuda.so.1: cannot open shared object file\n"
    if raises:
        assert out.returncode != 0
        assert "fake mjx failed" in out.stderr
        assert out.stdout == expected
    else:
        assert out.returncode == 0, out.stderr[-3000:]
        assert out.stdout == expected + "imported True\n"


@pytest.mark.skipif(importlib.util.find_spec("warp") is not None, reason="warp-lang is installed")
def test_import_envs_prints_nothing_without_warp():
    out = _run("import envs, jaxher.cli")
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout == ""
