"""The package's public API: every exported name resolves; importing it has no side effects."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import pytest

import jaxher


def test_every_exported_name_resolves():
    for name in jaxher.__all__:
        assert getattr(jaxher, name) is not None, name
    assert jaxher.make_train is jaxher.train.make_train
    assert jaxher.runner.start and jaxher.presets.resolve and jaxher.samplers.make
    assert set(jaxher.__all__) <= set(dir(jaxher))


def test_import_loads_nothing_heavy():
    code = (
        "import sys, jaxher; "
        "print(sorted(m for m in ('jax', 'flax', 'mujoco', 'brax', 'envs') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


@pytest.mark.slow
def test_the_gpu_install_line_resolves():
    """`pip install -e ".[cuda,warp]"` (README) resolves against the package index: a dry run
    (needs the network; it fetches the CUDA wheels' metadata, a few minutes)."""
    root = pathlib.Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--dry-run", "-e", ".[cuda,warp]"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "jax-cuda13-plugin" in out.stdout and "warp-lang" in out.stdout
