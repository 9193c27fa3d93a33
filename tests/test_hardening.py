"""Issue 20: what an adversary's config, model file, dataset or record could do, refused.

Each test reproduces one of the issue's findings on the real code path (a
config through :func:`casml.load_config`, a file through the real readers)
and checks that casml now refuses it with an error that names the field,
file or argument, before any harm (an import, an allocation, a write).
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import casml
from casml.errors import ConfigError

# --------------------------------------------------------------------------- item 1
gym = pytest.importorskip("gymnasium", reason="the optional extra casml[gym] is not installed")


def _gym_config(tmp_path: Path, env_id: str) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(
        textwrap.dedent(
            f"""\
            experiment: {{kind: approximation, n_instances: 1, n_train: 1}}
            backend: {{name: gymnasium, id: "{env_id}"}}
            policies: {{policy: {{kind: uniform, n_steps: 5, seed: 0}}}}
            output: {tmp_path / "out"}
            """
        )
    )
    return path


@pytest.fixture
def evil_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[str, Path]:
    """An importable module (on sys.path, as the working folder is under ``python -m``)."""
    name = f"casml_evil_{tmp_path.name.replace('-', '_')}"
    marker = tmp_path / "imported"
    (tmp_path / f"{name}.py").write_text(
        f"import pathlib\npathlib.Path({str(marker)!r}).write_text('ran')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("CASML_GYM_MODULES", raising=False)
    yield name, marker
    sys.modules.pop(name, None)


def test_config_cannot_import_a_module_through_a_gym_id(tmp_path, evil_module) -> None:
    name, marker = evil_module
    with pytest.raises(ConfigError, match=r"backend\.id.*import the module .*CASML_GYM_MODULES"):
        casml.load_config(_gym_config(tmp_path, f"{name}:Pendulum-v1"))
    assert not marker.exists() and name not in sys.modules
    with pytest.raises(ValueError, match=r"backend\.id"):
        casml.make_backend("gymnasium", id="this:Pendulum-v1")
    assert "this" not in sys.modules


def test_module_ids_behind_the_environment_opt_in(tmp_path, evil_module, monkeypatch) -> None:
    name, marker = evil_module
    monkeypatch.setenv("CASML_GYM_MODULES", f"other, {name}")
    config = casml.load_config(_gym_config(tmp_path, f"{name}:Pendulum-v1"))
    assert config.backend.id == f"{name}:Pendulum-v1"
    assert marker.exists()  # the user allowed it: gymnasium.make imported it
