"""``casml plot RUN_DIR`` redraws a finished run's figures, recomputing nothing (issue 12, 15)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from casml.runs.cli.app import main
from casml.runs.runner import NotARunFolder, replot, run

# tests/test_runner.py's tiny_config: three model instances of a 20-step random policy
TINY_CONFIG = {
    "experiment": {"kind": "approximation", "n_instances": 3, "n_train": 8, "max_attempts": 4},
    "backend": {"name": "mujoco"},
    "policies": {"policy": {"kind": "random", "n_steps": 20, "seed": 3}},
    "model": {"retrieval": {"name": "radius", "radius": 0.002}},
    "logging": {"rerun": {"enabled": False}, "progress": False},
    "executor": {"backend": "sequential", "n_jobs": 1},
    "seed": 0,
}


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    out = tmp_path_factory.mktemp("run")
    result = run(TINY_CONFIG, output_dir=out)
    names = sorted(p.relative_to(out).as_posix() for p in result.figures)
    assert names and all(n.endswith(".png") for n in names)
    return out, names


def _units_mtimes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in (out / "units").rglob("*") if p.is_file()}


def test_plot_recreates_deleted_figures(finished, capsys) -> None:
    out, names = finished
    units_before = _units_mtimes(out)
    results_before = (out / "results.json").read_bytes()
    shutil.rmtree(out / "figures")
    assert main(["plot", str(out)]) == 0
    printed = capsys.readouterr().out.split()
    assert sorted(Path(p).relative_to(out).as_posix() for p in printed) == names
    assert all((out / n).stat().st_size > 0 for n in names)
    assert _units_mtimes(out) == units_before  # nothing recomputed or rewritten
    assert (out / "results.json").read_bytes() == results_before


def test_plot_format_svg_writes_beside_png(finished) -> None:
    out, names = finished
    shutil.rmtree(out / "figures")
    assert main(["plot", str(out), "--format", "png", "--format", "svg", "-q"]) == 0
    for name in names:
        assert (out / name).is_file()
        assert (out / name).with_suffix(".svg").is_file()


def test_figure_formats_of_a_run_are_drawn_and_kept_by_plot(finished, tmp_path) -> None:
    out, names = finished
    again = tmp_path / "again"
    shutil.copytree(out, again)
    results_before = json.loads((again / "results.json").read_text())
    # a finished run with other formats: the figures are redrawn, no unit is recomputed
    result = run({**TINY_CONFIG, "figure_formats": ["svg", "pdf"]}, output_dir=again)
    assert result.n_computed == 0
    assert sorted(p.relative_to(again).with_suffix(".png").as_posix() for p in result.figures) == (
        names
    )
    assert all(p.suffix == ".svg" for p in result.figures)
    for name in names:
        assert (again / name).with_suffix(".pdf").is_file()
    after = json.loads((again / "results.json").read_text())
    assert after["config_hash"] == results_before["config_hash"]  # not part of the hash
    assert after["config"]["figure_formats"] == ["svg", "pdf"]
    # casml plot without --format draws the run's own formats
    shutil.rmtree(again / "figures")
    assert main(["plot", str(again), "-q"]) == 0
    assert all((again / n).with_suffix(".svg").is_file() for n in names)
    assert not any((again / n).is_file() for n in names)  # no png: not one of its formats


def test_replot_function_returns_the_figures(finished) -> None:
    out, names = finished
    paths = replot(out, formats=("pdf",))
    assert sorted(p.relative_to(out).with_suffix(".png").as_posix() for p in paths) == names
    assert all(p.suffix == ".pdf" and p.is_file() for p in paths)


def test_plot_refuses_a_folder_that_is_not_a_finished_run(tmp_path, capsys) -> None:
    empty = tmp_path / "not-a-run"
    empty.mkdir()
    assert main(["plot", str(empty)]) == 2
    err = capsys.readouterr().err
    assert str(empty) in err and "results.json" in err
    (empty / "results.json").write_text(json.dumps({"metrics": {}}))
    assert main(["plot", str(empty)]) == 2
    assert str(empty) in capsys.readouterr().err
    (empty / "results.json").write_text("{not json")
    with pytest.raises(NotARunFolder, match="not readable JSON"):
        replot(empty)


def test_plot_refuses_a_run_with_a_missing_unit(finished, tmp_path, capsys) -> None:
    out, _ = finished
    copy = tmp_path / "copy"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns(".casml.lock"))
    next((copy / "units").glob("*.json")).unlink()
    assert main(["plot", str(copy)]) == 2
    err = capsys.readouterr().err
    assert str(copy) in err and "missing or damaged" in err


def test_no_figure_formats_draws_no_figures_and_plot_draws_them_later(tmp_path) -> None:
    out = tmp_path / "bare"
    result = run({**TINY_CONFIG, "figure_formats": []}, output_dir=out)
    assert result.figures == [] and not list((out / "figures").glob("*"))
    assert json.loads((out / "results.json").read_text())["files"]["figures"] == []
    paths = replot(out)  # the run drew none: casml plot draws png
    assert paths and all(p.suffix == ".png" and p.is_file() for p in paths)


def test_an_unknown_figure_format_is_named_with_its_line(tmp_path, capsys) -> None:
    config = tmp_path / "formats.yaml"
    config.write_text("experiment: {kind: approximation}\nfigure_formats: [png, gif]\n")
    assert main(["validate", str(config)]) == 2
    err = capsys.readouterr().err
    assert "figure_formats[1] (line 2): Input should be 'png', 'svg' or 'pdf' (got 'gif')" in err
