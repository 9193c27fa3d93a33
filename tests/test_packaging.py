"""The four folders form one ``casml`` namespace, and the core stays simulator-free."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed_in_pyproject():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    roots = {folder: name for name, folder in config["package-dir"].items()}
    found = set()
    for folder, name in roots.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            relative = init.parent.relative_to(ROOT / folder).parts
            if not any(part.startswith(".") or part == "__pycache__" for part in relative):
                found.add(".".join((name, *relative)))
    assert found <= set(config["packages"]), f"add to [tool.setuptools] packages: {found}"


def test_importing_casml_loads_no_simulator_or_viewer():
    code = (
        "import sys, casml; casml.CASML; casml.metrics; casml.approximate; "
        "print(sorted(m for m in ('mujoco', 'pybullet', 'rerun') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_public_names_resolve():
    import casml

    for name in (
        "Trajectory",
        "CASML",
        "CaseBase",
        "Successors",
        "NoPrediction",
        "metrics",
        "approximate",
        "ConfigError",
    ):
        assert getattr(casml, name) is not None


def test_functions_named_like_their_modules_stay_functions():
    code = (
        "import casml.approximate, casml.rollout, casml; "
        "from casml.approximate import approximate_many; "
        "print(type(casml.approximate).__name__, type(casml.rollout).__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["function", "function"]
