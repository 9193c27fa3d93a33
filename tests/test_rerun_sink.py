"""The Rerun sink: a real run written to .rrd and read back with rerun's own reader."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from casml.plugins.manager import PluginManager
from casml.runner import RERUN_PLUGIN_NAME, run

rerun_chunk = pytest.importorskip("rerun.chunk")

N_TRAIN = 6


def config(seed: int, enabled: bool = True) -> dict[str, Any]:
    return {
        "experiment": {
            "kind": "approximation",
            "n_instances": 3,
            "n_train": N_TRAIN,
            "max_attempts": 6,
        },
        "backend": {"name": "mujoco"},
        "policies": {"policy": {"kind": "random", "n_steps": 15, "seed": 5}},
        "model": {"retrieval": {"name": "radius", "radius": 0.0015}},
        "logging": {"rerun": {"enabled": enabled, "path": "rec/run.rrd"}, "progress": False},
        "executor": {"backend": "sequential", "n_jobs": 1},
        "seed": seed,
    }


def read_rrd(path: Path) -> dict[str, list[dict[str, list]]]:
    """Every chunk of the recording as Python lists, by entity path."""
    entities: dict[str, list[dict[str, list]]] = defaultdict(list)
    for chunk in rerun_chunk.RrdReader(path).stream():
        entities[chunk.entity_path].append(chunk.to_record_batch().to_pydict())
    return entities


def column(entities: dict, path: str, name: str) -> list:
    return [v for chunk in entities[path] for v in chunk[name]]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, dict, list[dict]]:
    out = tmp_path_factory.mktemp("rerun")
    manager = PluginManager(load_entrypoints=False)
    result = run(config(0), output_dir=out, plugin_manager=manager)
    assert not manager.has_plugin(RERUN_PLUGIN_NAME)  # removed after the run
    document = json.loads(result.results_json.read_text())
    records = [json.loads((out / p).read_text()) for p in document["files"]["units"]]
    return result, read_rrd(result.recording), records


def test_recording_is_written_where_configured(recorded: tuple) -> None:
    result, _, _ = recorded
    assert result.recording.name == "run.rrd" and result.recording.parent.name == "rec"
    assert result.recording.stat().st_size > 0


def test_config_is_a_text_document(recorded: tuple) -> None:
    _, entities, _ = recorded
    (text,) = column(entities, "/config", "TextDocument:text")
    assert "kind: approximation" in text[0] and f"n_train: {N_TRAIN}" in text[0]


def test_sampled_and_approximated_line_strips(recorded: tuple) -> None:
    _, entities, records = recorded
    for record in records:
        base = f"/units/{record['unit']}"
        (strips,) = column(entities, f"{base}/sampled", "LineStrips3D:strips")
        assert len(strips) == N_TRAIN and all(len(s) == 16 for s in strips)
        if record["complete"]:
            (approx,) = column(entities, f"{base}/approximated", "LineStrips3D:strips")
            assert len(approx) == 1 and len(approx[0]) == 16
            steps = column(entities, f"{base}/candidates", "step")
            assert steps == list(range(15))
            radii = column(entities, f"{base}/candidates", "Points3D:radii")
            assert all(len(r) >= 1 for r in radii)
        else:
            assert f"{base}/approximated" not in entities


def test_candidates_match_the_stored_successors(recorded: tuple) -> None:
    result, entities, records = recorded
    record = next(r for r in records if r["complete"])
    arrays = np.load(result.output_dir / "units" / f"{record['unit']}.npz")
    positions = column(entities, f"/units/{record['unit']}/candidates", "Points3D:positions")
    counts = np.diff(arrays["cand_offsets"])
    assert [len(p) for p in positions] == counts.tolist()
    flat = np.array([x for p in positions for x in p])
    np.testing.assert_allclose(flat, arrays["cand_states"], rtol=0, atol=1e-7)  # float32


def test_case_and_failure_series(recorded: tuple) -> None:
    _, entities, records = recorded
    units = column(entities, "/stats/n_cases", "unit")
    cases = [v[0] for v in column(entities, "/stats/n_cases", "Scalars:scalars")]
    assert dict(zip(units, cases, strict=True)) == {
        r["index"]: float(r["n_cases"]) for r in records
    }
    failures = [v[0] for v in column(entities, "/stats/failures", "Scalars:scalars")]
    assert sorted(failures) == sorted(float(r["failures"]) for r in records)
    for record in records:
        if record["failures"]:
            labels = column(entities, f"/units/{record['unit']}/failures", "Points3D:labels")
            assert len(labels[0]) == record["failures"]


def test_metrics_series_and_summary(recorded: tuple) -> None:
    result, entities, records = recorded
    complete = [r for r in records if r["complete"]]
    values = [v[0] for v in column(entities, "/metrics/position", "Scalars:scalars")]
    assert sorted(values) == sorted(r["metrics"]["position"] for r in complete)
    (summary,) = column(entities, "/summary", "TextDocument:text")
    mean = result.metrics["position"]["mean"]
    assert f"{mean * 1e3:.4f}" in summary[0]


def test_disabled_sink_writes_nothing(tmp_path: Path) -> None:
    manager = PluginManager(load_entrypoints=False)
    result = run(config(0, enabled=False), output_dir=tmp_path, plugin_manager=manager)
    assert result.recording is None
    assert not list(tmp_path.rglob("*.rrd"))
