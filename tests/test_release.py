"""A release anyone can install: the sdist and the wheel build, and the wheel works on its own.

The wheel is installed into a fresh venv with ``--no-deps --no-index``; the
venv finds the dependencies through a ``.pth`` file naming this venv's
``site-packages`` (Python appends such a path but runs no ``.pth`` file in
it, so this venv's editable casml stays off the path).  Then the fresh
venv's ``casml`` runs from an empty folder: no checkout on ``sys.path``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import tarfile
import tomllib
import venv
import zipfile
from pathlib import Path

import pytest

import casml

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dist(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(ROOT)],
        check=True,
        capture_output=True,
    )
    return out


@pytest.fixture(scope="module")
def installed(dist: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bin folder of a fresh venv holding the wheel and nothing else of casml."""
    root = tmp_path_factory.mktemp("venv")
    venv.create(root, with_pip=False)
    python = root / "bin" / "python"
    purelib = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    (Path(purelib) / "casml-test-dependencies.pth").write_text(
        sysconfig.get_paths()["purelib"] + "\n"
    )
    wheel = next(dist.glob("casml-*.whl"))
    subprocess.run(
        [python, "-m", "pip", "install", "--no-deps", "--no-index", "--quiet", str(wheel)],
        check=True,
        capture_output=True,
    )
    return root / "bin"


def _run(bin_dir: Path, *args: str, cwd: Path) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSAFEPATH")}
    done = subprocess.run(
        [str(bin_dir / args[0]), *args[1:]], cwd=cwd, env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_sdist_and_the_wheel_hold_the_package_and_its_data(dist: Path) -> None:
    wheel = zipfile.ZipFile(next(dist.glob("casml-*.whl")))
    names = set(wheel.namelist())
    assert {"casml/__init__.py", "casml/configs/smoke.yaml", "casml/py.typed"} <= names
    assert "casml/backends/assets/nao_h25_left_arm.xml" in names
    assert "casml/configs/dataset/nao_arm.npz" in names
    metadata = wheel.read(f"casml-{casml.__version__}.dist-info/METADATA").decode()
    assert f"Version: {casml.__version__}" in metadata
    assert "License-Expression: BSD-3-Clause" in metadata and "Classifier: " in metadata
    assert "Project-URL: " in metadata and "Provides-Extra: lerobot" in metadata
    with tarfile.open(next(dist.glob("casml-*.tar.gz"))) as sdist:
        members = {m.split("/", 1)[1] for m in sdist.getnames() if "/" in m}
    assert {"pyproject.toml", "configs/smoke.yaml", "casml_core/__init__.py", "LICENSE"} <= members


def test_the_version_is_kept_in_one_place() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "casml.__version__"}
    assert f"## [{casml.__version__}]" in (ROOT / "CHANGELOG.md").read_text()


def test_the_installed_wheel_runs_a_shipped_config(installed: Path, tmp_path: Path) -> None:
    assert _run(installed, "casml", "--version", cwd=tmp_path).split() == [
        "casml",
        casml.__version__,
    ]
    where = _run(installed, "python", "-c", "import casml; print(casml.__file__)", cwd=tmp_path)
    assert Path(where.strip()).is_relative_to(installed.parent)  # the wheel, not the checkout
    listed = _run(installed, "casml", "examples", cwd=tmp_path)
    assert "smoke" in listed.split() and "paper/fig4" in listed.split()
    out = _run(installed, "casml", "run", "--example", "smoke", "--out", "smoke", cwd=tmp_path)
    assert "position" in out and (tmp_path / "smoke" / "results.json").is_file()
