"""The documentation site (mkdocs.yml, docs/) builds with ``mkdocs build --strict``.

The API pages are read from the sources by mkdocstrings' griffe, statically, so the build
imports neither jax nor MuJoCo; this file imports neither either.
"""

from __future__ import annotations

import importlib.util
import pathlib
import subprocess
import sys

import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / "mkdocs.yml"


def _nav_pages(nav) -> list[str]:
    """Every page of a mkdocs nav (a list of {title: page or [sub-nav]} or bare pages)."""
    pages: list[str] = []
    for entry in nav:
        items = entry.values() if isinstance(entry, dict) else [entry]
        for item in items:
            if isinstance(item, list):
                pages += _nav_pages(item)
            elif not str(item).startswith(("http://", "https://")):
                pages.append(str(item))
    return pages


def test_every_page_of_the_nav_exists():
    config = yaml.safe_load(CONFIG.read_text())
    docs = ROOT / config.get("docs_dir", "docs")
    pages = _nav_pages(config["nav"])
    assert "index.md" in pages and "reproducibility.md" in pages
    missing = [p for p in pages if not (docs / p).is_file()]
    assert not missing, f"mkdocs.yml's nav names pages that {docs} lacks: {missing}"


@pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None,
    reason='mkdocs is not installed (it comes with pip install -e ".[test]")',
)
def test_docs_build_strict(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    output = proc.stdout + proc.stderr
    print(output)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{output}"
    assert (tmp_path / "index.html").is_file()
    assert (tmp_path / "api" / "training" / "index.html").is_file()
