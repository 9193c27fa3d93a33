"""The docs site: every public name in the API reference, the gallery runs, offline links."""

from __future__ import annotations

import re
import runpy
import zlib
from pathlib import Path

import pytest

import casml

DOCS = Path(__file__).resolve().parents[1] / "docs"
GALLERY = sorted((DOCS / "gallery").glob("*.py"))


def test_every_public_name_is_in_the_api_reference() -> None:
    text = (DOCS / "api" / "index.rst").read_text(encoding="utf-8")
    listed = set(re.findall(r"^   ([A-Za-z_][\w.]*)$", text, re.MULTILINE))
    missing = sorted(set(casml.__all__) - {"__version__"} - listed)
    assert not missing, f"add to docs/api/index.rst: {missing}"
    assert "__version__" in text


def test_every_guide_is_in_the_toctree() -> None:
    index = (DOCS / "index.md").read_text(encoding="utf-8")
    entries = set(re.findall(r"^([\w/.-]+)$", index, re.MULTILINE))
    guides = {p.stem for p in DOCS.glob("*.md")} - {"index", "changelog"}
    assert guides <= entries, f"add to docs/index.md: {sorted(guides - entries)}"


@pytest.mark.parametrize("name", ["numpy", "sklearn", "gymnasium", "python"])
def test_the_offline_inventories_are_sphinx_inventories(name: str) -> None:
    raw = (DOCS / "_intersphinx" / f"{name}.inv").read_bytes()
    header = raw.split(b"\n", 4)
    assert header[0] == b"# Sphinx inventory version 2"
    lines = zlib.decompress(header[4]).decode().splitlines()
    assert len(lines) > 20
    assert all(len(line.split(" ", 4)) == 5 for line in lines)
    wanted = {
        "numpy": "numpy.ndarray py:class",
        "sklearn": "sklearn.mixture.GaussianMixture py:class",
        "gymnasium": "gymnasium.spaces.Box py:class",
        "python": "bltin-boolean-values std:label",
    }[name]
    assert any(line.startswith(wanted) for line in lines)


def test_there_are_four_to_six_gallery_examples() -> None:
    assert 4 <= len(GALLERY) <= 6
    for script in GALLERY:
        title = script.read_text(encoding="utf-8").split('"""')[1].strip().splitlines()
        assert len(title) > 2 and set(title[1]) == {"="}, f"{script.name}: no gallery title"


@pytest.mark.slow
@pytest.mark.parametrize("script", GALLERY, ids=[p.stem for p in GALLERY])
def test_the_gallery_examples_run(script: Path, tmp_path: Path, monkeypatch) -> None:
    """``make docs`` runs them; CI's docs build does not, this test does."""
    import matplotlib

    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    runpy.run_path(str(script), run_name="__main__")
