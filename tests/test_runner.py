"""The runner end to end on the real MuJoCo backend, with tiny configs."""

from __future__ import annotations

import csv
import json
import os
import shutil
import stat
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import casml
from casml.errors import CasmlError
from casml.experiments import unit_seed
from casml.metrics.paper import METRICS
from casml.registry import builtin_registry
from casml.runs.runner import run

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def tiny_config(seed: int, **changes: Any) -> dict[str, Any]:
    """Three model instances of a 20-step random policy, 8 rollouts each."""
    config: dict[str, Any] = {
        "experiment": {"kind": "approximation", "n_instances": 3, "n_train": 8, "max_attempts": 4},
        "backend": {"name": "mujoco"},
        "policies": {"policy": {"kind": "random", "n_steps": 20, "seed": 3}},
        "model": {"retrieval": {"name": "radius", "radius": 0.002}},
        "logging": {"rerun": {"enabled": False}, "progress": False},
        "executor": {"backend": "sequential", "n_jobs": 1},
        "seed": seed,
    }
    for dotted, value in changes.items():
        *path, last = dotted.split("__")
        node = config
        for key in path:
            node = node.setdefault(key, {})
        node[last] = value
    return config


def unit_records(out: Path) -> list[dict[str, Any]]:
    results = json.loads((out / "results.json").read_text())
    return [json.loads((out / p).read_text()) for p in results["files"]["units"]]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory, seed: int) -> casml.RunResult:
    """The tiny config's run, once per module: read it, or copy its folder (:func:`copy_of`)."""
    return run(tiny_config(seed), output_dir=tmp_path_factory.mktemp("tiny") / "out")


def copy_of(result: casml.RunResult, out: Path) -> Path:
    """A copy of a finished run's folder at ``out`` (which may exist, empty)."""
    shutil.copytree(result.output_dir, out, dirs_exist_ok=True)
    return out


def test_results_json_matches_unit_records(tiny_run: casml.RunResult) -> None:
    result = tiny_run
    document = json.loads(result.results_json.read_text())
    records = unit_records(result.output_dir)
    assert [r["unit"] for r in records] == ["i00", "i01", "i02"]
    complete = [r for r in records if r["complete"]]
    assert complete, "no instance completed; the tiny config should be easy"
    for name in METRICS:
        values = np.array([r["metrics"][name] for r in complete])
        assert document["metrics"][name]["mean"] == float(np.mean(values))
        assert document["metrics"][name]["std"] == float(np.std(values))
        assert result.metrics[name] == document["metrics"][name]
    assert document["failures"] == sum(r["failures"] for r in records) == result.failures
    assert document["n_cases"]["mean"] == float(np.mean([r["n_cases"] for r in records]))
    assert document["config"]["experiment"]["n_instances"] == 3
    assert document["versions"]["numpy"] == np.__version__
    assert "mujoco" in document["versions"]
    assert result.n_units == result.n_computed == 3
    assert set(document["timings"]) >= {"wall_s", "units_s", "unit_mean_sample_s"}


def test_csv_and_figures(tiny_run: casml.RunResult) -> None:
    result = tiny_run
    units_csv, groups_csv = result.csvs
    rows = list(csv.DictReader(units_csv.open()))
    assert [r["unit"] for r in rows] == ["i00", "i01", "i02"]
    records = unit_records(result.output_dir)
    for row, record in zip(rows, records, strict=True):
        assert int(row["n_cases"]) == record["n_cases"]
        if record["complete"]:
            assert float(row["position"]) == pytest.approx(record["metrics"]["position"])
        else:
            assert row["position"] == ""
    groups = list(csv.DictReader(groups_csv.open()))
    assert len(groups) == 1 and groups[0]["group"] == "all"
    names = sorted(p.name for p in result.figures)
    assert names == ["fig4a_metrics.png", "fig4b_trajectory.png"]
    import matplotlib.image

    for path in result.figures:
        assert path.read_bytes()[:8] == PNG_MAGIC
        assert matplotlib.image.imread(path).ndim == 3


@pytest.mark.slow
def test_same_seed_same_results_any_n_jobs(tmp_path: Path, seed: int) -> None:
    one = run(tiny_config(seed), output_dir=tmp_path / "one")
    two = run(
        tiny_config(seed, executor__backend="loky", executor__n_jobs=2),
        output_dir=tmp_path / "two",
    )
    assert one.metrics == two.metrics
    assert one.n_cases == two.n_cases and one.failures == two.failures
    for a, b in zip(unit_records(tmp_path / "one"), unit_records(tmp_path / "two"), strict=True):
        assert a["metrics"] == b["metrics"] and a["failure_steps"] == b["failure_steps"]
    other = run(tiny_config(seed + 1), output_dir=tmp_path / "other")
    assert other.metrics != one.metrics


def test_resume_computes_only_missing_units(
    tmp_path: Path, seed: int, tiny_run: casml.RunResult
) -> None:
    copy_of(tiny_run, tmp_path)  # the first run
    before = json.loads((tmp_path / "results.json").read_text())
    (tmp_path / "units" / "i01.json").unlink()  # killed before i01 was committed
    (tmp_path / "units" / ".i02.json.casml-tmp-x1y2z3").write_text('{"unit": "i02", "partial')
    (tmp_path / "units" / "i02.json").unlink()
    (tmp_path / "units" / "i02.npz").write_bytes(b"truncated")
    second = run(tiny_config(seed), output_dir=tmp_path)
    assert second.n_computed == 2
    after = json.loads(second.results_json.read_text())
    assert after["metrics"] == before["metrics"]
    assert not list((tmp_path / "units").glob(".*.casml-tmp-*"))
    third = run(tiny_config(seed), output_dir=tmp_path)
    assert third.n_computed == 0
    assert json.loads(third.results_json.read_text())["metrics"] == before["metrics"]


def test_outputs_respect_the_umask_and_cleanup_spares_user_files(tmp_path: Path, seed: int) -> None:
    user_files = [
        tmp_path / "notes.tmp-backup.csv",  # the old marker, in a user's own name
        tmp_path / "project" / ".data.casml-tmp-copy",  # casml's marker, outside its folders
    ]
    for path in user_files:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("keep me")
    stale = tmp_path / ".results.json.casml-tmp-abc123"
    stale.write_text("{")
    # a folder of the user's own files is casml's only when asked (issue 12)
    result = run(tiny_config(seed), output_dir=tmp_path, overwrite=True)
    assert all(path.read_text() == "keep me" for path in user_files)
    assert not stale.exists()
    umask = os.umask(0o022)
    os.umask(umask)
    for path in [result.results_json, *sorted((tmp_path / "units").iterdir())]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask, path


def test_changed_config_is_refused(tmp_path: Path, seed: int, tiny_run: casml.RunResult) -> None:
    copy_of(tiny_run, tmp_path)  # the first run
    changed = tiny_config(seed)
    changed["model"]["retrieval"]["radius"] = 0.003
    # the count is of the units finished under the folder's own config, not the new one
    with pytest.raises(CasmlError, match=r"holds 3 finished unit\(s\).*model\.retrieval\.radius"):
        run(changed, output_dir=tmp_path)
    (tmp_path / "units" / "i01.json").unlink()
    with pytest.raises(CasmlError, match=r"holds 2 finished unit\(s\)"):
        run(changed, output_dir=tmp_path)
    run(tiny_config(seed), output_dir=tmp_path)  # the folder's own config resumes it
    # executor and logging do not change results: the folder is reused
    again = run(tiny_config(seed, logging__progress=True), output_dir=tmp_path, quiet=True)
    assert again.n_computed == 0


def test_radius_sweep_groups_and_figures(tmp_path: Path, seed: int) -> None:
    config = tiny_config(seed)
    config["experiment"] = {
        "kind": "radius_sweep",
        "radii": [0.001, 0.005],
        "n_instances": 2,
        "n_train": 8,
        "max_attempts": 3,
    }
    result = run(config, output_dir=tmp_path)
    assert list(result.groups) == ["r0.001", "r0.005"]
    records = unit_records(tmp_path)
    assert [r["unit"] for r in records] == ["r0.001/i00", "r0.005/i00", "r0.001/i01", "r0.005/i01"]
    for label, group in result.groups.items():
        members = [r for r in records if r["group"] == label]
        assert group["failures"] == sum(r["failures"] for r in members)
        assert group["n_cases"]["mean"] == float(np.mean([r["n_cases"] for r in members]))
        assert group["radius"] == members[0]["radius"]
    # same training data for every radius of one instance (paired design)
    arrays = [np.load(tmp_path / "units" / f"{r['unit']}.npz") for r in records[:2]]
    assert np.array_equal(arrays[0]["sampled_states"], arrays[1]["sampled_states"])
    assert sorted(p.name for p in result.figures) == [
        "fig5a_metrics_vs_radius.png",
        "fig5b_failures_cases.png",
    ]
    assert len(list(csv.DictReader(result.csvs[1].open()))) == 2


def test_generalization_with_the_paper_policies(tmp_path: Path, seed: int) -> None:
    config = casml.load_config(REPO / "configs" / "paper" / "fig6_7.yaml").model_dump(mode="json")
    config["experiment"].update(n_approximations=2, n_reference=3)
    config["policies"]["train"] = config["policies"]["train"][:4]
    config["logging"] = {"rerun": {"enabled": False}, "progress": False}
    config["executor"] = {"backend": "sequential", "n_jobs": 1}
    config["seed"] = seed
    result = run(config, output_dir=tmp_path)
    records = unit_records(tmp_path)
    assert [r["unit"] for r in records] == ["a00", "a01"]
    assert all(r["n_sampled"] == 4 and r["n_reference"] == 3 for r in records)
    a0, a1 = (np.load(tmp_path / "units" / f"a0{i}.npz") for i in range(2))
    assert np.array_equal(a0["reference_states"], a1["reference_states"])  # shared by all units
    assert not np.array_equal(a0["sampled_states"], a1["sampled_states"])
    assert len(a0["train_lengths"]) == 4
    assert sorted(p.name for p in result.figures) == ["fig6_deviation.png", "fig7_metrics.png"]


def test_pybullet_backend_runs_the_same_experiment(tmp_path: Path, seed: int) -> None:
    pytest.importorskip("pybullet")
    config = tiny_config(seed, experiment__n_instances=2, experiment__n_train=5)
    config["backend"] = {"name": "pybullet"}
    result = run(config, output_dir=tmp_path)
    document = json.loads(result.results_json.read_text())
    assert document["backend"] == "pybullet" and "pybullet" in document["versions"]
    assert result.n_units == 2


def test_seed_rule_is_independent_of_the_plan(seed: int) -> None:
    config = casml.load_config(REPO / "configs" / "smoke.yaml").model_dump(mode="json")
    kind = builtin_registry().load("experiment", "approximation")()
    small_config = {**config, "experiment": {**config["experiment"], "n_instances": 2}}
    small = kind.plan(small_config, builtin_registry())
    large = kind.plan(config, builtin_registry())
    assert [u.id for u in small] == [u.id for u in large[:2]]
    a = unit_seed(seed, 0, 1).generate_state(2)
    assert np.array_equal(a, np.random.SeedSequence(seed, spawn_key=(0, 1)).generate_state(2))


@pytest.mark.slow
def test_smoke_config_runs_from_its_file(tmp_path: Path) -> None:
    source = REPO / "configs" / "smoke.yaml"
    copy = tmp_path / "smoke.yaml"
    shutil.copy(source, copy)
    result = casml.run(copy, output_dir=tmp_path / "out", quiet=True)
    assert result.kind == "approximation" and result.n_units == 3
    assert result.recording is not None and result.recording.is_file()


def test_a_workers_warnings_are_issued_again_in_the_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 19: a GP ConvergenceWarning in a loky worker printed raw, with its source line."""
    import warnings

    from casml.errors import ConvergenceWarning
    from casml.runs import executor

    def warns(unit: Any, registry: Any) -> str:
        warnings.warn("gp: the hyperparameter fit reported: ...", ConvergenceWarning, stacklevel=1)
        return f"outcome of {unit}"

    monkeypatch.setattr(executor, "run_unit", warns)
    monkeypatch.setattr(executor, "_worker_registry", lambda spec: None)
    with warnings.catch_warnings(record=True) as shown:  # the worker's side: caught, not shown
        warnings.simplefilter("always")
        result = executor._run_in_worker("u0", executor.PluginSpec())  # type: ignore[arg-type]
    assert shown == [] and result[0] == "outcome of u0"
    with pytest.warns(ConvergenceWarning, match="gp: the hyperparameter fit"):  # the run's side
        assert list(executor._reissue(iter([result]))) == ["outcome of u0"]
