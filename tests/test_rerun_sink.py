"""The Rerun sink: a real run written to .rrd and read back with rerun's own reader."""

from __future__ import annotations

import json
import socket
import threading
import time
import warnings
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from casml.plugins.manager import PluginManager
from casml.runner import RERUN_PLUGIN_NAME, run

rerun_chunk = pytest.importorskip("rerun.chunk")

from casml.plugins.rerun_sink import RerunSink, RerunStreamWarning  # noqa: E402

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


def failing_config(seed: int) -> dict[str, Any]:
    """A 68-step scripted reach with a 1 mm retrieval radius: some steps find no case.

    With seed 0 one unit completes after failures, one completes without and
    one runs out of attempts (the fixture checks that there are both kinds).
    """
    return {
        "experiment": {"kind": "approximation", "n_instances": 3, "n_train": 10, "max_attempts": 5},
        "backend": {"name": "mujoco"},
        "policies": {"policy": {"kind": "scripted", "name": "reach_forward"}},
        "model": {
            "retrieval": {"name": "radius", "radius": 0.001},
            "reuse": {"name": "cosine", "rho": 0.97},
            "retention": {"name": "casml", "tau": 0.005, "sigma": 0.001},
        },
        "logging": {"rerun": {"enabled": True}, "progress": False},
        "executor": {"backend": "sequential", "n_jobs": 1},
        "seed": seed,
    }


def closed_port() -> int:
    """A local TCP port nothing listens on (bound, then released)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def read_rrd(path: Path) -> dict[str, list[dict[str, list]]]:
    """Every chunk of the recording as Python lists, by entity path."""
    entities: dict[str, list[dict[str, list]]] = defaultdict(list)
    for chunk in rerun_chunk.RrdReader(path).stream():
        entities[chunk.entity_path].append(chunk.to_record_batch().to_pydict())
    return entities


def column(entities: dict, path: str, name: str) -> list:
    return [v for chunk in entities[path] for v in chunk[name]]


def record_run(cfg: dict[str, Any], out: Path) -> tuple[Any, dict, list[dict]]:
    manager = PluginManager(load_entrypoints=False)
    result = run(cfg, output_dir=out, plugin_manager=manager)
    assert not manager.has_plugin(RERUN_PLUGIN_NAME)  # removed after the run
    document = json.loads(result.results_json.read_text())
    records = [json.loads((out / p).read_text()) for p in document["files"]["units"]]
    assert result.recording is not None
    return result, read_rrd(result.recording), records


def unit_arrays(result: Any, unit: str) -> dict[str, np.ndarray]:
    with np.load(result.output_dir / "units" / f"{unit}.npz") as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, dict, list[dict]]:
    """An easy run: every unit completes without a failure."""
    return record_run(config(0), tmp_path_factory.mktemp("rerun"))


@pytest.fixture(scope="module")
def failing(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, dict, list[dict]]:
    """A run with prediction failures, complete units and an incomplete one."""
    result, entities, records = record_run(failing_config(0), tmp_path_factory.mktemp("fail"))
    document = json.loads(result.results_json.read_text())
    assert document["failures"] > 0 and document["n_incomplete"] >= 1  # the premise
    assert any(r["complete"] and r["failures"] for r in records)
    return result, entities, records


@pytest.fixture(scope="module", params=["recorded", "failing"])
def any_run(request: pytest.FixtureRequest) -> tuple[Any, dict, list[dict]]:
    """Each of the two recordings in turn."""
    return request.getfixturevalue(request.param)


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


def series(entities: dict, path: str) -> dict[int, float]:
    """A scalar series on the ``unit`` timeline, as {unit index: value}."""
    units = column(entities, path, "unit")
    values = [v[0] for v in column(entities, path, "Scalars:scalars")]
    return dict(zip(units, values, strict=True))


def test_case_and_failure_series(any_run: tuple) -> None:
    result, entities, records = any_run
    assert series(entities, "/stats/n_cases") == {r["index"]: float(r["n_cases"]) for r in records}
    failures = series(entities, "/stats/failures")
    assert failures == {r["index"]: float(r["failures"]) for r in records}
    document = json.loads(result.results_json.read_text())
    assert sum(failures.values()) == document["failures"] == result.failures


def test_failures_are_labelled_points_where_they_happened(failing: tuple) -> None:
    result, entities, records = failing
    for record in records:
        path = f"/units/{record['unit']}/failures"
        arrays = unit_arrays(result, record["unit"])
        if not record["failures"]:
            assert path not in entities
            continue
        (labels,) = column(entities, path, "Points3D:labels")
        (positions,) = column(entities, path, "Points3D:positions")
        expected = [
            f"attempt {a}: no candidate at step {int(s)}"
            for a, s in enumerate(arrays["failure_steps"])
        ]
        assert labels == expected and len(labels) == record["failures"]
        np.testing.assert_allclose(positions, arrays["failure_states"], rtol=1e-6, atol=1e-7)


def test_incomplete_units_have_no_approximation(failing: tuple) -> None:
    result, entities, records = failing
    incomplete = [r for r in records if not r["complete"]]
    assert incomplete
    for record in incomplete:
        base = f"/units/{record['unit']}"
        assert record["failures"] == 5  # every attempt failed
        for part in ("approximated", "approximated/state", "candidates"):
            assert f"{base}/{part}" not in entities
        assert f"{base}/sampled" in entities and f"{base}/record" in entities
    assert series(entities, "/metrics/position") == {
        r["index"]: r["metrics"]["position"] for r in records if r["complete"]
    }
    (summary,) = column(entities, "/summary", "TextDocument:text")
    assert f"failures: {result.failures}; incomplete units: {len(incomplete)}" in summary[0]


def test_strip_positions_are_the_stored_trajectories(any_run: tuple) -> None:
    result, entities, records = any_run
    for record in records:
        base = f"/units/{record['unit']}"
        arrays = unit_arrays(result, record["unit"])
        split = np.cumsum(arrays["sampled_lengths"])[:-1]
        sampled = np.split(arrays["sampled_states"], split)
        (strips,) = column(entities, f"{base}/sampled", "LineStrips3D:strips")
        assert len(strips) == len(sampled)
        for logged, stored in zip(strips, sampled, strict=True):
            np.testing.assert_allclose(logged, stored, rtol=1e-6, atol=1e-7)  # float32
        if record["complete"]:
            (approx,) = column(entities, f"{base}/approximated", "LineStrips3D:strips")
            np.testing.assert_allclose(approx[0], arrays["approximated"], rtol=1e-6, atol=1e-7)
            states = column(entities, f"{base}/approximated/state", "Points3D:positions")
            assert column(entities, f"{base}/approximated/state", "step") == list(
                range(len(arrays["approximated"]))
            )
            np.testing.assert_allclose(
                np.concatenate(states), arrays["approximated"], rtol=1e-6, atol=1e-7
            )


def test_candidate_radii_grow_with_probability(any_run: tuple) -> None:
    result, entities, records = any_run
    for record in (r for r in records if r["complete"]):
        arrays = unit_arrays(result, record["unit"])
        radii = column(entities, f"/units/{record['unit']}/candidates", "Points3D:radii")
        r = np.concatenate(radii).astype(float)
        p = arrays["cand_probs"]
        assert r.shape == p.shape and p.max() - p.min() > 0.1  # a spread to compare over
        order = np.argsort(p, kind="stable")
        assert np.all(np.diff(r[order]) >= 0)  # monotone in probability ...
        much_likelier = p[:, None] > p[None, :] + 1e-3
        assert np.all((r[:, None] > r[None, :])[much_likelier])  # ... and strictly so
        np.testing.assert_allclose(r, 0.0002 + 0.0018 * p, rtol=1e-6)  # 0.2 mm to 2 mm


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


# ----------------------------------------------------------------- streaming to a viewer


def fake_result() -> SimpleNamespace:
    return SimpleNamespace(groups={}, failures=0, n_incomplete=0)


def drive(sink: RerunSink) -> None:
    """One tiny run through the sink's hooks."""
    sink.casml_run_start(config={"seed": 0}, output_dir=sink.path.parent, units=["u0"])
    states = np.arange(15.0).reshape(5, 3)
    sink.casml_trajectory(
        unit="u0", role="sampled", index=0, states=states, actions=np.zeros((4, 3)), candidates=None
    )
    sink.casml_unit_finished(unit="u0", record={"n_cases": 4, "failures": 0, "metrics": {}})
    sink.casml_run_end(result=fake_result())


def assert_complete(path: Path) -> None:
    entities = read_rrd(path)
    (strips,) = column(entities, "/units/u0/sampled", "LineStrips3D:strips")
    np.testing.assert_array_equal(strips[0], np.arange(15.0).reshape(5, 3))
    assert "/summary" in entities and "/stats/n_cases" in entities


def test_the_recording_appears_whole_or_not_at_all(tmp_path: Path) -> None:
    """Until the run ends, the recording is a hidden temporary file; an older one stays."""
    path = tmp_path / "r.rrd"
    path.write_bytes(b"the previous run's recording")
    sink = RerunSink(path)
    sink.casml_run_start(config={"seed": 0}, output_dir=tmp_path, units=["u0"])
    (partial,) = tmp_path.glob(".r.rrd.casml-tmp-*")
    assert path.read_bytes() == b"the previous run's recording"  # a kill here loses nothing
    sink.casml_unit_finished(unit="u0", record={"n_cases": 4, "failures": 0, "metrics": {}})
    sink.casml_run_end(result=fake_result())
    assert not partial.exists()
    assert "/summary" in read_rrd(path)


def test_a_failed_run_keeps_the_last_whole_recording(tmp_path: Path) -> None:
    import casml
    from casml.errors import PluginLoadError

    result, entities, _ = record_run(config(0), tmp_path)
    stale = result.recording.with_name(".run.rrd.casml-tmp-999999")  # a killed run's leftover
    stale.write_bytes(b"partial")

    class Boom:
        @casml.hookimpl
        def casml_unit_finished(self, unit, record):
            raise RuntimeError("observer down")

    manager = PluginManager(load_entrypoints=False)
    manager.register(Boom(), "boom")
    with pytest.raises(PluginLoadError, match="boom"):
        run(config(0), output_dir=tmp_path / "again", plugin_manager=manager)
    assert not list((tmp_path / "again" / "rec").glob(".run.rrd.casml-tmp-*"))
    assert not (tmp_path / "again" / "rec" / "run.rrd").exists()
    run(config(0), output_dir=tmp_path, plugin_manager=PluginManager(load_entrypoints=False))
    assert not stale.exists()
    assert read_rrd(result.recording).keys() == entities.keys()  # resumed: every unit again


def test_unreachable_viewer_warns_and_the_run_stands(tmp_path: Path) -> None:
    url = f"rerun+http://127.0.0.1:{closed_port()}/proxy"
    cfg = config(0)
    cfg["logging"]["rerun"]["connect"] = url
    started = time.perf_counter()
    with pytest.warns(RerunStreamWarning, match=r"logging\.rerun\.connect") as caught:
        result, entities, records = record_run(cfg, tmp_path)
    elapsed = time.perf_counter() - started
    (warning,) = [w for w in caught if w.category is RerunStreamWarning]
    assert url in str(warning.message) and str(result.recording) in str(warning.message)
    assert elapsed < 15  # rerun alone would retry the absent viewer for ~16 s more
    assert len(records) == 3 and result.results_json.is_file()
    assert series(entities, "/stats/n_cases") == {r["index"]: float(r["n_cases"]) for r in records}
    assert "/summary" in entities  # the file got everything


def test_unreachable_viewer_does_not_stall(tmp_path: Path) -> None:
    sink = RerunSink(tmp_path / "r.rrd", connect=f"rerun+http://127.0.0.1:{closed_port()}/proxy")
    started = time.perf_counter()
    with pytest.warns(RerunStreamWarning, match="no Rerun viewer at"):
        drive(sink)
    assert time.perf_counter() - started < 3
    assert not sink.streaming and sink.recording is None
    assert_complete(sink.path)


@pytest.fixture
def not_a_viewer() -> Iterator[int]:
    """A local port that accepts TCP connections and closes them at once."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    server.settimeout(0.05)  # so that the thread sees ``stop`` soon
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield int(server.getsockname()[1])
    stop.set()
    thread.join(5)
    server.close()


def test_viewer_failing_mid_stream_warns_at_the_end(tmp_path: Path, not_a_viewer: int) -> None:
    url = f"rerun+http://127.0.0.1:{not_a_viewer}/proxy"
    sink = RerunSink(tmp_path / "r.rrd", connect=url, flush_timeout=2.0)
    started = time.perf_counter()
    with pytest.warns(RerunStreamWarning, match=r"streaming to the Rerun viewer at .* failed"):
        drive(sink)
    assert time.perf_counter() - started < 10
    assert sink.recording is None
    assert_complete(sink.path)


def test_reachable_viewer_is_streamed_to_without_warning(tmp_path: Path) -> None:
    import rerun as rr

    port = closed_port()
    viewer = rr.RecordingStream("casml_test_viewer")
    viewer.serve_grpc(grpc_port=port)  # a gRPC server as a viewer runs it
    try:
        sink = RerunSink(tmp_path / "r.rrd", connect=f"rerun+http://127.0.0.1:{port}/proxy")
        with warnings.catch_warnings():
            warnings.simplefilter("error", RerunStreamWarning)
            sink.casml_run_start(config={"seed": 0}, output_dir=tmp_path, units=["u0"])
            assert sink.streaming
            drive(sink)
    finally:
        viewer.disconnect()
    assert_complete(sink.path)


def test_malformed_connect_url_is_refused_before_any_work(tmp_path: Path) -> None:
    sink = RerunSink(tmp_path / "r.rrd", connect="http://127.0.0.1:9876/proxy")
    with pytest.raises(ValueError, match=r"logging\.rerun\.connect.*scheme"):
        sink.casml_run_start(config={"seed": 0}, output_dir=tmp_path, units=["u0"])
    assert sink.recording is None
