"""Type checkers resolve the ``casml`` namespace (the strict editable install maps the folders)."""

from __future__ import annotations

import subprocess
import sys

import pytest

SNIPPET = """
import casml
import casml.backends
import casml.plugins
import casml.schemas
from casml.learner.model import CASML
from casml.backends import Backend
from casml.plugins.strategies.retrieval import RadiusRetrieval
model: CASML = CASML(retrieval=RadiusRetrieval(radius=0.01))
"""


@pytest.mark.slow
def test_mypy_resolves_casml_imports(tmp_path):
    snippet = tmp_path / "uses_casml.py"
    snippet.write_text(SNIPPET)
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "mypy",
            "--follow-imports=skip",
            "--no-incremental",
            "--cache-dir",
            str(tmp_path / "cache"),
            "--config-file",
            "",
            str(snippet),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert "import-not-found" not in result.stdout, result.stdout
    assert "Cannot find implementation" not in result.stdout, result.stdout
    assert result.returncode == 0, result.stdout
