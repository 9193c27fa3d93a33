"""Fixtures for the Python blocks of README.md and docs/*.md, which pytest-markdown-docs runs.

Every ``python`` block of those pages is a test (``--markdown-docs`` in
pyproject's ``addopts``), run as written, the way a reader runs it: from a
fresh folder that holds a link to the repository's ``configs/`` (the pages
name ``configs/...`` paths relative to a clone), with the built-in plugins
only.  A block marked ``continuation`` runs after the blocks before it, in
their namespace; ``fixture:NAME`` gives a block what the page made before it
by other means (a console command).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent
_PAGE_FOLDERS: dict[Path, Path] = {}


@pytest.fixture(autouse=True)
def page_folder(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Run a page's blocks in one folder of their own (per page and test process).

    pytest-markdown-docs sets up a block's ``fixture:`` names before the
    autouse fixtures, so the fixtures below ask for this one by name.
    """
    if request.node.get_closest_marker("markdown-docs") is None:
        return
    page = Path(request.node.path)
    folder = _PAGE_FOLDERS.get(page)
    if folder is None:
        folder = _PAGE_FOLDERS[page] = tmp_path_factory.mktemp(page.stem)
        (folder / "configs").symlink_to(ROOT / "configs", target_is_directory=True)
    monkeypatch.chdir(folder)
    monkeypatch.setenv("CASML_DISABLE_PLUGINS", "1")


@pytest.fixture
def own_robot_files(page_folder: None, capsys: pytest.CaptureFixture[str]) -> None:
    """docs/own-robot.md's ``motions.csv``, ``plan.csv`` and ``arm.npz``, as its commands make them.

    The page's first Python block writes the two CSVs from the shipped data
    set, and ``casml fit motions.csv --config model.yaml --out arm.npz``
    learns the model, with the page's own ``model.yaml`` (the first YAML
    block of its CSV section).
    """
    import re

    from casml import datasets
    from casml.policies.files import save_actions
    from casml.runs.cli.app import main

    page = (ROOT / "docs" / "own-robot.md").read_text(encoding="utf-8")
    section = page[page.index("## From a CSV of recorded motions") :]
    (model_yaml, *_) = re.findall(r"^ *```yaml\n(.*?)^ *```", section, flags=re.S | re.M)
    Path("model.yaml").write_text(model_yaml, encoding="utf-8")
    data = datasets.load("configs/dataset/nao_arm.npz")
    datasets.save("motions.csv", data)
    save_actions("plan.csv", data[0].actions, data.metadata.action_names)
    code = main(["fit", "motions.csv", "--config", "model.yaml", "--out", "arm.npz"])
    assert code == 0, capsys.readouterr().err


@pytest.fixture
def example_plugin(page_folder: None, monkeypatch: pytest.MonkeyPatch) -> Any:
    """docs/plugins.md's example package, importable as a reader who installed it has it."""
    monkeypatch.syspath_prepend(str(ROOT / "docs" / "examples" / "casml-example-plugin" / "src"))
    import casml_example_plugin

    return casml_example_plugin


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The pages' blocks are in the slow lane: several run whole experiments (loky workers)."""
    for item in items:
        if item.get_closest_marker("markdown-docs") is not None:
            item.add_marker(pytest.mark.slow)
