"""The four folders form one ``casml`` namespace, and the core stays simulator-free."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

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


@pytest.mark.slow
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


@pytest.mark.slow
def test_functions_named_like_their_modules_stay_functions():
    code = (
        "import casml.learner.approximate, casml.sources.simulation, casml; "
        "from casml.learner.approximate import approximate_many; "
        "print(type(casml.approximate).__name__, type(casml.rollout).__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["function", "function"]


# --------------------------------------------------------------------------- set-up: Makefile, lock


def _make_variable(name: str) -> str:
    text = (ROOT / "Makefile").read_text().replace("\\\n", " ")
    found = re.search(rf"^{name}\s*[:?]?=(.*)$", text, re.MULTILINE)
    assert found, f"Makefile: no variable {name}"
    return " ".join(found.group(1).split())


def _lock() -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        name, sep, version = line.partition("==")
        assert sep and version, f"requirements.lock: {line!r} is not a name==version pin"
        assert canonicalize_name(name) not in pins, f"requirements.lock pins {name} twice"
        pins[canonicalize_name(name)] = version
    return pins


def _assert_pinned_within(requirements: list[str], extra: str = "") -> None:
    pins = _lock()
    for text in requirements:
        req = Requirement(text)
        if req.marker is not None and not req.marker.evaluate({"extra": extra}):
            continue
        name = canonicalize_name(req.name)
        assert name in pins, f"{text!r} is not pinned in requirements.lock: run make lock"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"requirements.lock pins {req.name}=={pins[name]}, outside {text!r}: run make lock"
        )


def test_the_lock_pins_the_build_dependencies():
    """Installed once from the lock, they let --no-build-isolation work offline."""
    assert {"setuptools", "wheel", "pip"} <= set(_lock())
    _assert_pinned_within(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    )


def test_the_lock_pins_every_dependency_that_run_and_test_install():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    _assert_pinned_within(project["dependencies"])
    for extra in _make_variable("TEST_EXTRAS").split(","):
        _assert_pinned_within(project["optional-dependencies"][extra], extra)


def test_every_install_of_the_package_goes_through_the_one_install_command():
    install = _make_variable("INSTALL")
    assert "--no-build-isolation" in install and "editable_mode=strict" in install
    recipes = [line.strip() for line in (ROOT / "Makefile").read_text().splitlines()]
    editable = [line for line in recipes if " -e " in line]
    assert editable and all(line.startswith("$(INSTALL) ") for line in editable), editable


def test_the_module_list_covers_every_source_folder():
    """A new module in a folder the list misses would stay unlinked until make clean."""
    package_dir = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert set(_make_variable("SOURCES").split()) == set(package_dir["package-dir"].values())


def test_ci_runs_exactly_the_readme_test_command():
    commands = [
        line.strip()
        for line in (ROOT / ".ci" / "run").read_text().splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]
    assert commands[-1] == "make test"
    readme = (ROOT / "README.md").read_text()
    block = readme.split("```sh\n", 1)[1].split("```", 1)[0].splitlines()
    assert [line.split("#")[0].strip() for line in block[:2]] == ["make run", "make test"]


OLD = 1_000_000_000.0  # 2001: every sandbox file is made this old after each make call


@pytest.fixture
def sandbox(tmp_path: Path) -> Path:
    """The Makefile over a fake venv whose tools log their arguments instead of installing."""
    if shutil.which("make") is None:
        pytest.skip("needs GNU make")
    shutil.copy(ROOT / "Makefile", tmp_path)
    for name in ("pyproject.toml", "requirements.lock"):
        (tmp_path / name).write_text("")
    for folder in _make_variable("SOURCES").split():
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "__init__.py").write_text("")
    (tmp_path / "build" / "__editable__.casml-0.1.0-py3-none-any").mkdir(parents=True)
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    for tool in ("python", "casml"):
        (bin_dir / tool).write_text(f'#!/bin/sh\necho "{tool} $*" >> "{tmp_path / "log"}"\n')
        (bin_dir / tool).chmod(0o755)
    return tmp_path


def _make(sandbox: Path, target: str) -> list[str]:
    """Run ``make target``; return the commands the fake tools received."""
    log = sandbox / "log"
    log.unlink(missing_ok=True)
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    subprocess.run(["make", target], cwd=sandbox, env=env, check=True, capture_output=True)
    calls = log.read_text().splitlines() if log.exists() else []
    for path in sandbox.rglob("*"):  # what the test changes next is then the newest file
        os.utime(path, (OLD, OLD))
    return calls


def _installs(calls: list[str]) -> list[str]:
    return [call for call in calls if " install " in call]


def test_make_installs_once_and_again_only_when_the_package_changed(sandbox):
    test_install = f"-e .[{_make_variable('TEST_EXTRAS')}]"
    first = _installs(_make(sandbox, "setup"))
    assert len(first) == 2
    assert first[0].endswith("install -c requirements.lock pip setuptools wheel")
    assert "--no-build-isolation" in first[1] and "-c requirements.lock" in first[1]
    assert first[1].endswith(test_install)
    assert _make(sandbox, "setup") == []
    # the test set-up holds the runtime one
    assert _make(sandbox, "run") == ["casml run configs/paper/fig4.yaml"]
    # an edited module, byte code, a stray file: the links still hold
    (sandbox / "plugins" / "__init__.py").write_text("x = 1\n")
    (sandbox / "plugins" / "__pycache__").mkdir()
    (sandbox / "plugins" / "__pycache__" / "x.cpython-311.pyc").write_bytes(b"")
    (sandbox / "plugins" / "notes.txt").write_text("")
    assert _make(sandbox, "setup") == []
    # a new module, then its removal: the strict editable install relinks
    (sandbox / "plugins" / "new.py").write_text("")
    assert [call.endswith(test_install) for call in _installs(_make(sandbox, "setup"))] == [True]
    (sandbox / "plugins" / "new.py").unlink()
    assert len(_installs(_make(sandbox, "setup"))) == 1
    # make run installs the runtime dependencies only, without the dev tools
    (sandbox / "pyproject.toml").write_text("# changed\n")
    run = _installs(_make(sandbox, "run"))
    assert len(run) == 1 and run[0].endswith(" -e .") and "--no-build-isolation" in run[0]
    # a new lock reinstalls the build tools too
    (sandbox / "requirements.lock").write_text("# changed\n")
    assert len(_installs(_make(sandbox, "setup"))) == 2
    # the link tree removed
    shutil.rmtree(sandbox / "build")
    assert len(_installs(_make(sandbox, "setup"))) == 1


def test_make_lock_keeps_the_build_tools_pinned(sandbox):
    calls = _make(sandbox, "lock")
    assert any("--no-build-isolation" in call and " -e ." in call for call in calls)
    freeze = [call for call in calls if " freeze " in call]
    assert len(freeze) == 1 and "--all" in freeze[0].split()  # pip, setuptools, wheel included
