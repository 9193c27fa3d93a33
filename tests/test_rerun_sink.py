"""The Rerun sink: real runs written to .rrd and read back with rerun's own reader."""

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

from casml.hooks.manager import PluginManager
from casml.runs.runner import RERUN_PLUGIN_NAME, run

rerun_chunk = pytest.importorskip("rerun.chunk")

from casml.backends.nao_model import arm_link_points as nao_arm_links  # noqa: E402
from casml.plugins.sinks import rerun as rerun_sink  # noqa: E402
from casml.plugins.sinks.rerun import RerunSink, RerunStreamWarning  # noqa: E402

N_TRAIN = 6
NAO = SimpleNamespace(  # the Nao arm's spaces, as its backend declares them
    state_names=("x", "y", "z"),
    state_units=("m", "m", "m"),
    action_names=("dx", "dy", "dz"),
    action_units=("m", "m", "m"),
    action_is_displacement=True,
)


class NaoSink(RerunSink):
    """The sink as the runner builds it once it passes the backend's metadata."""

    def __init__(self, path: Path, **kwargs: Any) -> None:
        kwargs.setdefault("metadata", NAO)
        super().__init__(path, **kwargs)


def config(seed: int, enabled: bool = True, rollouts: str = "lines") -> dict[str, Any]:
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
        "logging": {
            "rerun": {"enabled": enabled, "path": "rec/run.rrd", "rollouts": rollouts},
            "progress": False,
        },
        "executor": {"backend": "sequential", "n_jobs": 1},
        "figure_formats": [],  # the recording is checked here; figures: test_replot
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
        "logging": {"rerun": {"enabled": True, "rollouts": "lines"}, "progress": False},
        "executor": {"backend": "sequential", "n_jobs": 1},
        "figure_formats": [],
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
    """Column ``name`` of the entity's chunks that have it (static ones have no timelines)."""
    return [v for chunk in entities[path] if name in chunk for v in chunk[name]]


def record_run(cfg: dict[str, Any], out: Path) -> tuple[Any, dict, list[dict]]:
    manager = PluginManager(load_entrypoints=False)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(rerun_sink, "RerunSink", NaoSink)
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


def bars(entities: dict, path: str) -> dict[int, float]:
    """A static bar chart of per-unit values, as {unit index: value}."""
    assert "unit" not in entities[path][0] and "step" not in entities[path][0]  # static
    ((x,),) = column(entities, path, "BarChart:abscissa")
    ((y,),) = column(entities, path, "BarChart:values")
    return dict(zip(map(int, x["buffer"]), y["buffer"], strict=True))


def test_case_and_failure_series(any_run: tuple) -> None:
    result, entities, records = any_run
    assert bars(entities, "/stats/n_cases") == {r["index"]: float(r["n_cases"]) for r in records}
    failures = bars(entities, "/stats/failures")
    assert failures == {r["index"]: float(r["failures"]) for r in records}
    document = json.loads(result.results_json.read_text())
    assert sum(failures.values()) == document["failures"] == result.failures


def test_failures_are_markers_where_they_happened_and_text_in_the_log(failing: tuple) -> None:
    """Issue 19: 77 overlapping labels buried the 3-D view; the text is in the failure log."""
    result, entities, records = failing
    for record in records:
        path = f"/units/{record['unit']}/failures"
        arrays = unit_arrays(result, record["unit"])
        if not record["failures"]:
            assert path not in entities
            continue
        assert column(entities, path, "Points3D:labels") == []
        (positions,) = column(entities, path, "Points3D:positions")
        np.testing.assert_allclose(positions, arrays["failure_states"], rtol=1e-6, atol=1e-7)
        texts = [t for (t,) in column(entities, f"{path}/log", "TextLog:text")]
        expected = [
            f"attempt {a}: no candidate at step {int(s)}"
            for a, s in enumerate(arrays["failure_steps"])
        ]
        assert sorted(texts) == sorted(expected) and len(texts) == record["failures"]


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
    assert bars(entities, "/metrics/position") == {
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
    values = bars(entities, "/metrics/position")
    assert values == {r["index"]: r["metrics"]["position"] for r in complete}
    (summary,) = column(entities, "/summary", "TextDocument:text")
    mean = result.metrics["position"]["mean"]
    assert f"{mean * 1e3:.4f}" in summary[0]


def test_disabled_sink_writes_nothing(tmp_path: Path) -> None:
    manager = PluginManager(load_entrypoints=False)
    result = run(config(0, enabled=False), output_dir=tmp_path, plugin_manager=manager)
    assert result.recording is None
    assert not list(tmp_path.rglob("*.rrd"))


# ----------------------------------------------------------------- every dimension, blueprint


def blueprint_views(path: Path) -> dict[str, tuple[str, list[str]]]:
    """The recording's blueprint: view name -> (view class, content queries)."""
    reader = rerun_chunk.RrdReader(path)
    (store,) = reader.blueprints()
    fields: dict[str, dict[str, list]] = defaultdict(dict)
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith(("ViewBlueprint:", "ViewContents:")):
                fields[chunk.entity_path][name] = batch.column(name).to_pylist()[0]
    views = {}
    for entity, values in fields.items():
        if "ViewBlueprint:display_name" in values:
            (name,) = values["ViewBlueprint:display_name"]
            (kind,) = values["ViewBlueprint:class_identifier"]
            queries = fields.get(f"{entity}/ViewContents", {}).get("ViewContents:query", [])
            views[name] = (kind, queries)
    return views


def test_every_state_and_action_dimension_is_a_time_series(recorded: tuple) -> None:
    result, entities, records = recorded
    for record in records:
        base = f"/units/{record['unit']}"
        arrays = unit_arrays(result, record["unit"])
        sampled = arrays["sampled_states"].reshape(N_TRAIN, 16, 3)  # one length: 15 steps
        for k, name in enumerate("xyz"):
            path = f"{base}/sampled/series/{name}"
            assert column(entities, path, "step") == list(range(16))
            values = np.array(column(entities, path, "Scalars:scalars"))  # (step, trajectory)
            np.testing.assert_allclose(values, sampled[:, :, k].T, rtol=0, atol=1e-12)
            (names,) = column(entities, path, "SeriesLines:names")
            assert names == [f"sampled {i}" for i in range(N_TRAIN)]
            if record["complete"]:
                path = f"{base}/approximated/series/{name}"
                values = np.array(column(entities, path, "Scalars:scalars"))
                np.testing.assert_allclose(values[:, 0], arrays["approximated"][:, k], atol=1e-12)
                rows = column(entities, f"{base}/candidates/series/{name}", "Scalars:scalars")
                counts = np.diff(arrays["cand_offsets"])
                split = np.split(arrays["cand_states"][:, k], np.cumsum(counts)[:-1])
                for row, step in zip(rows, split, strict=True):  # the step's, then its last again
                    np.testing.assert_allclose(row[: len(step)], step, atol=1e-12)
                    np.testing.assert_allclose(row[len(step) :], step[-1], atol=1e-12)
        if record["complete"]:
            for k, name in enumerate(("dx", "dy", "dz")):
                path = f"{base}/approximated/actions/{name}"
                assert column(entities, path, "step") == list(range(15))
                values = np.array(column(entities, path, "Scalars:scalars"))
                np.testing.assert_allclose(values[:, 0], arrays["actions"][:, k], atol=1e-12)


def test_the_plan_names_each_unit_index(recorded: tuple) -> None:
    _, entities, records = recorded
    (plan,) = column(entities, "/plan", "TextDocument:text")
    for record in records:
        assert f"| {record['index']} | {record['unit']} |" in plan[0]


def test_the_blueprint_goes_with_the_recording(recorded: tuple) -> None:
    result, _, records = recorded
    views = blueprint_views(result.recording)
    units = [r["unit"] for r in records]
    assert views["sampled: 3-D"][0] == "3D"
    # the hand's path and the arm the backend's IK poses along it (Cartesian control)
    expected = {f"+ /units/{u}/sampled{arm}" for u in units for arm in ("", "/arm")}
    assert set(views["sampled: 3-D"][1]) == expected
    approx = set(views["approximated: 3-D"][1])
    assert {f"+ /units/{u}/candidates" for u in units} <= approx
    for role in ("sampled", "approximated"):
        for name in "xyz":
            kind, queries = views[f"{role}: {name} (m)"]
            assert kind == "TimeSeries"
            assert {f"+ /units/{u}/{role}/series/{name}/**" for u in units} <= set(queries)
    assert not any(name.startswith("reference") for name in views)  # no reference role here
    # the run's results are static bar charts: they show whatever the timeline
    assert views["cases retained, per unit"] == ("BarChart", ["+ /stats/n_cases"])
    assert views["failures, per unit"] == ("BarChart", ["+ /stats/failures"])
    for name in records[0]["metrics"]:
        assert views[f"{name}, per unit"] == ("BarChart", [f"+ /metrics/{name}"])
    assert views["config"] == ("TextDocument", ["+ /config"])
    assert views["action dx (m)"][0] == "TimeSeries"


def drive_states(
    sink: RerunSink,
    states: np.ndarray,
    *,
    failures: list[tuple[int, np.ndarray]] = (),  # type: ignore[assignment]
    candidates: Any = None,
    action_dim: int | None = None,
) -> None:
    """One unit through the sink's hooks: sampled trajectories, failures, an approximation."""
    n_steps = states.shape[1] - 1
    action_dim = states.shape[2] if action_dim is None else action_dim
    sink.casml_run_start(config={"seed": 0}, output_dir=sink.path.parent, units=["u0"])
    for k, s in enumerate(states[1:]):
        sink.casml_trajectory(
            unit="u0",
            role="sampled",
            index=k,
            states=s,
            actions=np.zeros((n_steps, action_dim)),
            candidates=None,
        )
    for attempt, (step, state) in enumerate(failures):
        sink.casml_prediction_failure(unit="u0", attempt=attempt, step=step, state=state)
    sink.casml_trajectory(
        unit="u0",
        role="approximated",
        index=0,
        states=states[0],
        actions=np.ones((n_steps, action_dim)),
        candidates=candidates,
    )
    record = {"n_cases": 4, "failures": len(failures), "metrics": {"position": 0.1}}
    sink.casml_unit_finished(unit="u0", record=record)
    sink.casml_run_end(result=fake_result())


def spatial_entities(entities: dict) -> set[str]:
    return {
        path
        for path, chunks in entities.items()
        if any(name.split(":")[0] in ("LineStrips3D", "Points3D") for c in chunks for name in c)
    }


def test_a_seven_dimensional_state_is_seven_time_series(tmp_path: Path, rng) -> None:
    from casml import SuccessorsBatch

    names = ["q0", "q1", "q2", "q3", "q4", "grip", "load"]
    units = ["rad"] * 5 + ["m", ""]  # "" is no unit, as casml.learner.protocols.SpaceInfo writes it
    metadata = {"state_names": names, "state_units": units, "action_names": ["u", "v"]}
    states = rng.normal(size=(4, 9, 7))  # an approximation and 3 sampled, 8 steps
    counts = np.array([2, 1, 3, 1, 1, 2, 1, 1])
    cand = rng.normal(size=(counts.sum(), 7))
    offsets = np.concatenate([[0], np.cumsum(counts)])
    probs = np.ones(len(cand)) / 2
    batch = SuccessorsBatch(cand, probs, np.log(probs), np.zeros(len(cand), int), offsets)
    failed = [(2, rng.normal(size=7)), (2, rng.normal(size=7)), (0, rng.normal(size=7))]
    sink = RerunSink(tmp_path / "r.rrd", metadata=metadata, rollouts="lines")
    drive_states(sink, states, failures=failed, candidates=batch, action_dim=2)
    entities = read_rrd(sink.path)
    for k, name in enumerate(names):
        values = np.array(column(entities, f"/units/u0/sampled/series/{name}", "Scalars:scalars"))
        np.testing.assert_allclose(values, states[1:, :, k].T)
        values = column(entities, f"/units/u0/approximated/series/{name}", "Scalars:scalars")
        np.testing.assert_allclose(np.ravel(values), states[0, :, k])
        path = f"/units/u0/candidates/series/{name}"
        rows = column(entities, path, "Scalars:scalars")  # a row per step, 3 wide
        assert column(entities, path, "step") == list(range(8))
        for row, step in zip(rows, np.split(cand[:, k], np.cumsum(counts)[:-1]), strict=True):
            expected = np.concatenate([step, np.repeat(step[-1], 3 - len(step))])
            np.testing.assert_array_equal(row, expected)  # shorter: the last one again
        path = f"/units/u0/failures/series/{name}"
        assert column(entities, path, "step") == [0, 2]  # the steps that failed
        np.testing.assert_allclose(
            column(entities, path, "Scalars:scalars"),
            [[failed[2][1][k]] * 2, [failed[0][1][k], failed[1][1][k]]],
        )
    assert {f"/units/u0/approximated/actions/{a}" for a in "uv"} <= entities.keys()
    assert not spatial_entities(entities)  # no position dimensions, no 3-D
    path = "/units/u0/failures/log"
    logged = zip(
        column(entities, path, "step"), column(entities, path, "TextLog:text"), strict=True
    )
    expected = [(s, [f"attempt {a}: no candidate at step {s}"]) for a, s in enumerate([2, 2, 0])]
    assert sorted(logged) == sorted(expected)  # one entry per failure, at the step that failed
    views = blueprint_views(sink.path)
    assert not any(kind == "3D" for kind, _ in views.values())
    for role in ("sampled", "approximated"):
        titled = {n for n in views if n.startswith(f"{role}: ")}
        expected = {
            f"{role}: {n} ({u})" if u else f"{role}: {n}" for n, u in zip(names, units, strict=True)
        }
        assert titled == expected


@pytest.mark.parametrize(
    ("metadata", "spatial"),
    [
        (None, False),  # x0, x1, x2: no positions known
        ({"state_names": "xyz", "state_units": ["rad"] * 3}, False),  # not in metres
        ({"state_names": ["x", "y", "z"], "state_units": ["m"] * 3}, True),
        ({"position_dims": [2, 0, 1]}, True),  # the caller says so
    ],
)
def test_3d_only_for_three_position_dimensions(
    tmp_path: Path, rng, metadata: Any, spatial: bool
) -> None:
    if metadata is not None and isinstance(metadata.get("state_names"), str):
        metadata = {**metadata, "state_names": list(metadata["state_names"])}
    states = rng.normal(size=(3, 6, 3))
    sink = RerunSink(tmp_path / "r.rrd", metadata=metadata)
    drive_states(sink, states, failures=[(1, states[0, 1])])
    entities = read_rrd(sink.path)
    expected = {
        "/units/u0/sampled",
        "/units/u0/approximated",
        "/units/u0/approximated/state",
        "/units/u0/failures",
    }
    assert spatial_entities(entities) == (expected if spatial else set())
    names = ["x", "y", "z"] if metadata and "state_names" in metadata else ["x0", "x1", "x2"]
    assert all(f"/units/u0/sampled/series/{n}" in entities for n in names)
    if metadata and "position_dims" in metadata:
        (strip,) = column(entities, "/units/u0/approximated", "LineStrips3D:strips")
        np.testing.assert_allclose(strip[0], states[0][:, [2, 0, 1]], rtol=1e-6)


def test_metadata_as_an_object_and_checked_against_the_states(tmp_path: Path, rng) -> None:
    sink = RerunSink(tmp_path / "r.rrd", metadata=NAO)
    with pytest.raises(
        ValueError, match="2 state dimensions, the run's metadata or first trajectory 3"
    ):
        drive_states(sink, rng.normal(size=(2, 4, 2)))
    sink.close(publish=False)
    with pytest.raises(ValueError, match="three distinct indices"):
        RerunSink(
            tmp_path / "r.rrd",
            metadata={"state_names": ["a", "b", "c"], "position_dims": (0, 1, 1)},
        )
    with pytest.raises(ValueError, match=r"metadata\.state_names must be a sequence"):
        RerunSink(tmp_path / "r.rrd", metadata={"state_names": "xyz"})


@pytest.mark.parametrize("as_dict", [False, True])
def test_a_space_info_is_metadata(tmp_path: Path, rng, as_dict: bool) -> None:
    import casml

    space = casml.SpaceInfo(
        state_dim=3,
        action_dim=3,
        state_names=("x", "y", "z"),
        state_units=("m",) * 3,
        action_names=("dx", "dy", "dz"),
        action_units=("m",) * 3,
        action_is_displacement=True,
    )
    sink = RerunSink(tmp_path / "r.rrd", metadata=space.to_dict() if as_dict else space)
    drive_states(sink, rng.normal(size=(2, 4, 3)))
    entities = read_rrd(sink.path)
    assert "/units/u0/sampled/series/y" in entities and "/units/u0/sampled/actions/dz" in entities
    assert "/units/u0/approximated" in spatial_entities(entities)
    default = casml.SpaceInfo(state_dim=2, action_dim=1)  # s0, s1 with "" units
    sink = RerunSink(tmp_path / "s.rrd", metadata=default)
    drive_states(sink, rng.normal(size=(2, 4, 2)), action_dim=1)
    views = blueprint_views(sink.path)
    assert {"sampled: s0", "sampled: s1", "action a0"} <= views.keys()  # no unit, no "()"


def test_nao_arm_links_follow_the_arm_model() -> None:
    from casml.backends.nao_model import load_arm_model

    model = load_arm_model()
    q = np.array([[0.0] * 5, [0.8, 0.3, -1.2, -1.3, 0.0]])
    links = nao_arm_links(q)
    assert links.shape == (2, 7, 3)
    np.testing.assert_allclose(links[:, 0], 0.0)  # the torso frame's origin
    np.testing.assert_allclose(links[0, -1], model.zero_pose_effector, atol=1e-4)
    np.testing.assert_allclose(links[1, -1], model.forward(q[1]))
    np.testing.assert_allclose(links[:, 1], [model.joints[0].origin] * 2)  # the shoulder
    lengths = np.linalg.norm(np.diff(links, axis=1), axis=2)
    np.testing.assert_allclose(lengths[0], lengths[1], atol=1e-12)  # rigid links
    with pytest.raises(ValueError, match=r"shape \(n_steps \+ 1, 5\)"):
        nao_arm_links(np.zeros((3, 3)))


def test_the_arm_is_logged_per_step_from_joint_angles(tmp_path: Path, rng) -> None:
    names = ["LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll", "LWristYaw"]
    metadata = {"state_names": names, "state_units": ["rad"] * 5}
    states = rng.uniform(-0.5, 0.5, size=(3, 6, 5))  # joint-angle states: the arm is known
    sink = RerunSink(
        tmp_path / "r.rrd", metadata=metadata, arm_links=nao_arm_links, rollouts="lines"
    )
    drive_states(sink, states)
    entities = read_rrd(sink.path)
    for role, trajectories in (("approximated", states[:1]), ("sampled", states[1:])):
        path = f"/units/u0/{role}/arm"
        assert column(entities, path, "step") == list(range(6))
        per_step = column(entities, path, "LineStrips3D:strips")
        assert [len(strips) for strips in per_step] == [len(trajectories)] * 6
        expected = [nao_arm_links(s) for s in trajectories]
        for t, strips in enumerate(per_step):
            for logged, links in zip(strips, expected, strict=True):
                np.testing.assert_allclose(logged, links[t], rtol=1e-6, atol=1e-7)
    assert spatial_entities(entities) == {"/units/u0/approximated/arm", "/units/u0/sampled/arm"}
    views = blueprint_views(sink.path)
    assert views["approximated: 3-D"] == ("3D", ["+ /units/u0/approximated/arm"])


def test_hand_positions_log_no_arm(tmp_path: Path, rng) -> None:
    sink = RerunSink(tmp_path / "r.rrd", metadata=NAO, arm_links=lambda states: None)
    drive_states(sink, rng.normal(size=(2, 4, 3)))
    assert not any(path.endswith("/arm") for path in read_rrd(sink.path))
    bad = RerunSink(tmp_path / "s.rrd", metadata=NAO, arm_links=lambda s: np.zeros((2, 3)))
    with pytest.raises(ValueError, match="arm_links must return an array of shape"):
        drive_states(bad, rng.normal(size=(2, 4, 3)))
    bad.close(publish=False)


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


@pytest.mark.slow
def test_a_failed_run_keeps_the_last_whole_recording(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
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
    monkeypatch.setattr(rerun_sink, "RerunSink", NaoSink)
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
    assert bars(entities, "/stats/n_cases") == {r["index"]: float(r["n_cases"]) for r in records}
    assert "/summary" in entities  # the file got everything


def test_unreachable_viewer_does_not_stall(tmp_path: Path) -> None:
    sink = NaoSink(tmp_path / "r.rrd", connect=f"rerun+http://127.0.0.1:{closed_port()}/proxy")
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
    sink = NaoSink(tmp_path / "r.rrd", connect=url, flush_timeout=2.0)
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
        sink = NaoSink(tmp_path / "r.rrd", connect=f"rerun+http://127.0.0.1:{port}/proxy")
        with warnings.catch_warnings():
            warnings.simplefilter("error", RerunStreamWarning)
            sink.casml_run_start(config={"seed": 0}, output_dir=tmp_path, units=["u0"])
            assert sink.streaming
            drive(sink)
    finally:
        viewer.disconnect()
    assert_complete(sink.path)


def test_malformed_connect_url_is_refused_before_any_work(tmp_path: Path) -> None:
    sink = NaoSink(tmp_path / "r.rrd", connect="http://127.0.0.1:9876/proxy")
    with pytest.raises(ValueError, match=r"logging\.rerun\.connect.*scheme"):
        sink.casml_run_start(config={"seed": 0}, output_dir=tmp_path, units=["u0"])
    assert sink.recording is None


# ----------------------------------------------------------------- planning: candidates per step
def planning_config(out: Path, backend: dict[str, Any], task: dict[str, Any]) -> dict[str, Any]:
    """A small planning run: CEM (12 candidates, horizon 4) on the model, random beside it."""
    return {
        "experiment": {
            "kind": "planning",
            "task": task,
            "explore_episodes": 1,
            "episodes": 2,
            "planners": [
                {
                    "planner": {
                        "name": "cem",
                        "n_candidates": 20,
                        "horizon": 4,
                        "iterations": 2,
                        "n_elites": 4,
                    }
                },
                {"planner": {"name": "random"}},
            ],
        },
        "backend": backend,
        "model": {
            "retrieval": {"name": "knn", "k": 3},
            "reuse": {"name": "local_linear"},
            "retention": {"name": "casml", "tau": 1e-9, "sigma": 1e-9},
        },
        "executor": {"backend": "sequential"},
        "logging": {"rerun": {"enabled": True}, "progress": False},
        "figure_formats": [],
        "seed": 0,
        "output": str(out),
    }


def strips_per_step(entities: dict, path: str) -> list[list[np.ndarray]]:
    """A line-strip entity's strips, one list per logged step (in step order)."""
    name = next(k for c in entities[path] for k in c if k.endswith(":strips"))
    steps = column(entities, path, "step")
    per_step = column(entities, path, name)
    ordered = [per_step[i] for i in np.argsort(steps, kind="stable")]
    return [[np.array(strip) for strip in strips] for strips in ordered]


@pytest.fixture(scope="module")
def pendulum_plans(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    out = tmp_path_factory.mktemp("plans") / "pendulum"
    cfg = planning_config(
        out,
        {"name": "gymnasium", "id": "Pendulum-v1", "max_episode_steps": 10},
        {"name": "gym"},
    )
    result = casml_run(cfg)
    return result, read_rrd(result.recording), unit_arrays(result, "cem/model/s00")


def casml_run(cfg: dict[str, Any]) -> Any:
    manager = PluginManager(load_entrypoints=False)
    return run(cfg, output_dir=Path(cfg["output"]), plugin_manager=manager)


def test_planning_keeps_the_last_episodes_candidates(pendulum_plans: tuple) -> None:
    _, _, arrays = pendulum_plans
    # record_plans = 1: the last planned episode (episode 2; 0 is exploration), 10 steps
    assert arrays["plan_episodes"].tolist() == [2] and arrays["plan_steps"].tolist() == [10]
    assert arrays["plan_candidates"].shape == (10, 16, 5, 3)  # 16 of 20 shown, horizon 4
    assert arrays["plan_returns"].shape == (10, 16) and arrays["plan_best"].tolist() == [0] * 10
    assert np.all(np.diff(arrays["plan_returns"], axis=1) <= 0)  # best first
    # every candidate starts at the state it was planned from: the executed one
    lengths = arrays["lengths"]
    start = int(lengths[:2].sum() + 2)  # episodes 0 and 1 before: 11 states each
    executed = arrays["states"][start : start + 11]
    for t in range(10):
        np.testing.assert_array_equal(
            arrays["plan_candidates"][t, :, 0], np.tile(executed[t], (16, 1))
        )


def test_candidates_and_executed_path_per_control_step_in_2d(pendulum_plans: tuple) -> None:
    result, entities, arrays = pendulum_plans
    base = "/units/cem/model/s00/plans/series"
    lengths = arrays["lengths"]
    start = int(lengths[:2].sum() + 2)
    executed = arrays["states"][start : start + 11]
    for k, name in enumerate(["cos_theta", "sin_theta", "theta_dot"]):
        per_step = strips_per_step(entities, f"{base}/{name}/e2/candidates")
        assert len(per_step) == 10 and all(len(strips) == 16 for strips in per_step)
        for t, strips in enumerate(per_step):
            for j, strip in enumerate(strips):
                assert strip.shape == (5, 2)
                np.testing.assert_array_equal(strip[:, 0], t + np.arange(5))  # x: control step
                np.testing.assert_allclose(
                    strip[:, 1], arrays["plan_candidates"][t, j, :, k], rtol=1e-6
                )
        paths = strips_per_step(entities, f"{base}/{name}/e2/executed")
        assert [len(p[0]) for p in paths] == list(range(1, 12))  # the path so far, per step
        np.testing.assert_allclose(paths[-1][0][:, 1], executed[:, k], rtol=1e-6)
    colors = column(entities, f"{base}/theta_dot/e2/candidates", "LineStrips2D:colors")
    radii = column(entities, f"{base}/theta_dot/e2/candidates", "LineStrips2D:radii")
    best = rerun_sink._COLORS["best"]
    packed = (best[0] << 24) | (best[1] << 16) | (best[2] << 8) | best[3]
    for step_colors, step_radii in zip(colors, radii, strict=True):
        assert [c == packed for c in step_colors] == [True] + [False] * 15  # the best, highlighted
        assert step_radii[0] < step_radii[1] < 0  # UI points: the best wider
    # each dimension's plot draws values upwards, four times as wide (10 + 5 steps) as tall
    for k, name in enumerate(["cos_theta", "sin_theta", "theta_dot"]):
        (scale,) = column(entities, f"{base}/{name}/e2", "Transform3D:scale")
        values = np.concatenate([executed[:, k], arrays["plan_candidates"][..., k].ravel()])
        expected = -15 / (4 * (values.max() - values.min()))
        np.testing.assert_allclose(scale, [[1.0, expected, 1.0]], rtol=1e-6)
    assert not any("/random/s00/plans" in path for path in entities)  # a baseline has no plans
    views = blueprint_views(result.recording)
    kind, queries = views["plans: theta_dot (rad/s)"]
    assert kind == "2D" and "+ /units/cem/model/s00/plans/series/theta_dot/**" in queries
    assert "plans: 3-D" not in views  # no position dimensions


def test_nao_plans_are_3d_line_strips(tmp_path: Path) -> None:
    cfg = planning_config(
        tmp_path / "nao",
        {"name": "mujoco", "control": "cartesian"},
        {"name": "reach", "max_steps": 5, "min_distance": 0.02, "max_distance": 0.04},
    )
    cfg["experiment"]["record_plans"] = 2
    cfg["model"]["reuse"] = {"name": "cosine", "rho": 0.0, "adaptation": "action_offset"}
    result = casml_run(cfg)
    entities, arrays = read_rrd(result.recording), unit_arrays(result, "cem/model/s00")
    assert arrays["plan_episodes"].tolist() == [1, 2]
    cuts = np.cumsum(arrays["plan_steps"])[:-1]
    for e, candidates in zip((1, 2), np.split(arrays["plan_candidates"], cuts), strict=True):
        base = f"/units/cem/model/s00/plans/3d/e{e}"
        per_step = strips_per_step(entities, f"{base}/candidates")
        assert len(per_step) == len(candidates)
        for t, strips in enumerate(per_step):
            assert len(strips) == 16
            np.testing.assert_allclose(np.stack(strips), candidates[t], rtol=1e-6)
        paths = strips_per_step(entities, f"{base}/executed")
        assert [len(p[0]) for p in paths] == list(range(1, len(candidates) + 2))
    views = blueprint_views(result.recording)
    assert views["plans: 3-D"] == (
        "3D",
        [f"+ /units/{u}/plans/3d/**" for u in ("cem/model/s00", "random/s00")],
    )


@pytest.mark.parametrize("cap", [2, None])
def test_max_trajectories_bounds_the_sampled_strips_per_unit(tmp_path: Path, cap: Any) -> None:
    """Issue 19: fig5 wrote 125 MB; the sink logs the first ``cap`` rollouts of a unit."""
    states = np.cumsum(np.full((6, 5, 3), 0.001), axis=1)  # 1 approximated + 5 sampled
    sink = NaoSink(tmp_path / "r.rrd", max_trajectories=cap, rollouts="lines")
    drive_states(sink, states)
    (strips,) = column(read_rrd(tmp_path / "r.rrd"), "/units/u0/sampled", "LineStrips3D:strips")
    assert len(strips) == (5 if cap is None else cap)
    with pytest.raises(ValueError, match="max_trajectories must be at least 1"):
        NaoSink(tmp_path / "s.rrd", max_trajectories=0)


def test_the_actions_of_one_open_loop_policy_are_logged_once(tmp_path: Path) -> None:
    """Every sampled trajectory of the paper's kinds shares its actions: one series, not 50."""
    states = np.cumsum(np.full((4, 5, 3), 0.001), axis=1)
    drive_states(NaoSink(tmp_path / "r.rrd"), states)  # three sampled, equal (zero) actions
    entities = read_rrd(tmp_path / "r.rrd")
    (rows,) = [c for c in entities["/units/u0/sampled/actions/dx"] if "Scalars:scalars" in c]
    assert all(len(row) == 1 for row in rows["Scalars:scalars"])


# ----------------------------------------------------------------- issue 19: what a viewer shows


@pytest.fixture(scope="module")
def banded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, dict, list[dict]]:
    """The easy run with the default ``rollouts: band``."""
    return record_run(config(0, rollouts="band"), tmp_path_factory.mktemp("band"))


SERIES = ("Scalars:scalars", "Measurements:values", "Measurements:variances")


def test_no_time_series_row_is_empty_padded_or_zero(any_run: tuple, banded: tuple) -> None:
    """Issue 19: a '48-52 reports' badge and a row of points at 0 m on every per-dimension view.

    Rerun's time series take their number of series from the first row and
    draw a shorter row's missing values at 0; a NaN pads a line.  So every
    point series (candidates, failures) has one value per row, and no value
    of any per-dimension series is NaN or outside the unit's stored states.
    """
    for result, entities, records in (any_run, banded):
        for record in records:
            arrays = unit_arrays(result, record["unit"])
            stored = [arrays["sampled_states"], arrays["failure_states"]]
            if record["complete"]:
                stored += [arrays["approximated"], arrays["cand_states"]]
            stored_values = np.concatenate([a.reshape(-1, 3) for a in stored if a.size])
            low, high = stored_values.min(axis=0), stored_values.max(axis=0)
            base = f"/units/{record['unit']}"
            for path in entities:
                if not path.startswith(base) or "/series/" not in path:
                    continue
                k = "xyz".index(path.split("/series/")[1][0])
                rows = [r for name in SERIES for r in column(entities, path, name)]
                assert rows and all(len(r) for r in rows), path
                values = np.concatenate(rows)
                assert np.isfinite(values).all(), path
                if "/candidates/" in path or "/failures/" in path:
                    assert len({len(r) for r in rows}) == 1, path  # one width
                if "variances" not in path and "/band" not in path:
                    assert low[k] - 1e-9 <= values.min() and values.max() <= high[k] + 1e-9, path


def test_rollouts_are_a_mean_and_a_5_95_band_by_default(banded: tuple) -> None:
    """Issue 19: 2,500 sampled lines made a dense blob; the band takes every rollout."""
    result, entities, records = banded
    for record in records:
        base = f"/units/{record['unit']}/sampled"
        arrays = unit_arrays(result, record["unit"])
        sampled = arrays["sampled_states"].reshape(N_TRAIN, 16, 3)
        for k, name in enumerate("xyz"):
            mean = np.ravel(column(entities, f"{base}/series/{name}", "Scalars:scalars"))
            np.testing.assert_allclose(mean, sampled[:, :, k].mean(axis=0), atol=1e-12)
            mid = np.ravel(column(entities, f"{base}/series/{name}/band", "Measurements:values"))
            var = column(entities, f"{base}/series/{name}/band", "Measurements:variances")
            half = np.sqrt(np.ravel(var))  # Rerun draws value ± sqrt(variance)
            low, high = np.percentile(sampled[:, :, k], [5, 95], axis=0)
            np.testing.assert_allclose(mid - half, low, atol=1e-12)
            np.testing.assert_allclose(mid + half, high, atol=1e-12)
            (widths,) = column(entities, f"{base}/series/{name}/band", "Measurements:widths")
            assert widths == [0.0]  # the band only: its midpoint is no line
        (strips,) = column(entities, base, "LineStrips3D:strips")  # the mean path only
        assert len(strips) == 1
        np.testing.assert_allclose(strips[0], sampled.mean(axis=0), rtol=1e-6, atol=1e-7)


def test_rollouts_of_different_lengths_need_no_padding(tmp_path: Path, rng) -> None:
    """A shorter rollout's line ends where it does; a step's band is over the rollouts there."""
    lengths = [3, 7, 5]
    rollouts = [np.cumsum(rng.uniform(0.001, 0.002, size=(n, 3)), axis=0) for n in lengths]
    for mode in ("lines", "band"):
        sink = NaoSink(tmp_path / f"{mode}.rrd", rollouts=mode)
        sink.casml_run_start(config={"seed": 0}, output_dir=tmp_path, units=["u0"])
        for i, s in enumerate(rollouts):
            sink.casml_trajectory(
                unit="u0",
                role="sampled",
                index=i,
                states=s,
                actions=np.zeros((len(s) - 1, 3)),
                candidates=None,
            )
        sink.casml_unit_finished(unit="u0", record={"n_cases": 1, "failures": 0, "metrics": {}})
        sink.casml_run_end(result=fake_result())
        entities = read_rrd(sink.path)
        rows = column(entities, "/units/u0/sampled/series/x", "Scalars:scalars")
        assert column(entities, "/units/u0/sampled/series/x", "step") == list(range(7))
        if mode == "lines":  # longest first: the rows shrink as rollouts end
            assert [len(r) for r in rows] == [3, 3, 3, 2, 2, 1, 1]
            assert rows[4] == [rollouts[1][4, 0], rollouts[2][4, 0]]
            (names,) = column(entities, "/units/u0/sampled/series/x", "SeriesLines:names")
            assert names == ["sampled 1", "sampled 2", "sampled 0"]
        else:
            expected = [np.mean([s[t, 0] for s in rollouts if len(s) > t]) for t in range(7)]
            np.testing.assert_allclose(np.ravel(rows), expected, atol=1e-15)
    with pytest.raises(ValueError, match="rollouts must be one of"):
        NaoSink(tmp_path / "s.rrd", rollouts="blob")


def test_a_cartesian_run_shows_the_arm_posed_by_the_backends_ik(
    recorded: tuple, banded: tuple
) -> None:
    """Issue 19: Cartesian runs logged no arm; their hand positions now pose one per step."""
    from casml.backends.nao_arm import NaoArmBackend

    links = NaoArmBackend.link_points_for({"state_names": ["x", "y", "z"]})
    assert links is not None
    for (result, entities, records), role in (
        (recorded, "sampled"),
        (banded, "sampled"),
        (banded, "approximated"),
    ):
        for record in records:
            arrays = unit_arrays(result, record["unit"])
            if role == "approximated":
                if not record["complete"]:
                    continue
                paths = [arrays["approximated"]]
            elif result is banded[0]:
                paths = [arrays["sampled_states"].reshape(N_TRAIN, 16, 3).mean(axis=0)]
            else:
                paths = list(arrays["sampled_states"].reshape(N_TRAIN, 16, 3))
            path = f"/units/{record['unit']}/{role}/arm"
            assert column(entities, path, "step") == list(range(16))
            per_step = column(entities, path, "LineStrips3D:strips")
            assert [len(strips) for strips in per_step] == [len(paths)] * 16
            for t, strips in enumerate(per_step):
                for strip, hand in zip(strips, paths, strict=True):
                    strip = np.asarray(strip)
                    assert strip.shape == (7, 3)
                    np.testing.assert_allclose(strip[0], 0.0, atol=1e-7)  # from the torso
                    assert np.linalg.norm(strip[-1] - hand[t]) < 1e-3  # to the hand (< 1 mm)
            np.testing.assert_allclose(
                np.asarray(per_step[-1][0]), links(paths[0])[-1], rtol=1e-6, atol=1e-7
            )
