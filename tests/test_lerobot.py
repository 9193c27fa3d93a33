"""LeRobot datasets: both layouts read from real parquet files, written and read back, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import casml
from casml import datasets
from casml.datasets import DatasetError
from casml.datasets.lerobot import is_lerobot_folder, load_lerobot, parse_source, save_lerobot

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex"]
LENGTHS = (5, 3, 7)  # frames per episode


def _features(version: str) -> dict:
    names = {"motors": JOINTS} if version == "v2.0" else JOINTS
    vector = {"dtype": "float32", "shape": [4], "names": names}
    scalar = {"dtype": "int64", "shape": [1], "names": None}
    return {
        "observation.state": vector,
        "action": vector,
        "observation.velocity": {"dtype": "float32", "shape": [2], "names": ["v0", "v1"]},
        "observation.images.top": {"dtype": "video", "shape": [96, 96, 3], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": scalar,
        "episode_index": scalar,
        "index": scalar,
        "task_index": scalar,
    }


def _episode_table(episode: int, n: int, first: int) -> pa.Table:
    rng = np.random.default_rng(episode)
    vec = pa.list_(pa.float32())  # LeRobot's datasets.Sequence of float32
    return pa.table(
        {
            "observation.state": pa.array(rng.normal(size=(n, 4)).astype(np.float32).tolist(), vec),
            "action": pa.array(rng.normal(size=(n, 4)).astype(np.float32).tolist(), vec),
            "observation.velocity": pa.array(
                rng.normal(size=(n, 2)).astype(np.float32).tolist(), vec
            ),
            "timestamp": pa.array(np.arange(n, dtype=np.float32) / 30),
            "frame_index": pa.array(np.arange(n, dtype=np.int64)),
            "episode_index": pa.array(np.full(n, episode, dtype=np.int64)),
            "index": pa.array(np.arange(first, first + n, dtype=np.int64)),
            "task_index": pa.array(np.zeros(n, dtype=np.int64)),
        }
    )


def _info(version: str, data_path: str) -> dict:
    return {
        "codebase_version": version,
        "robot_type": "so100",
        "total_episodes": len(LENGTHS),
        "total_frames": sum(LENGTHS),
        "total_tasks": 1,
        "chunks_size": 1000,
        "fps": 30,
        "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": data_path,
        "video_path": None,
        "features": _features(version),
    }


def write_v2(root: Path, version: str = "v2.1") -> list[pa.Table]:
    """One parquet per episode, as LeRobot v2.x writes them."""
    tables, first = [], 0
    for episode, n in enumerate(LENGTHS):
        table = _episode_table(episode, n, first)
        path = root / f"data/chunk-000/episode_{episode:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        tables.append(table)
        first += n
    template = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    (root / "meta").mkdir(parents=True)
    (root / "meta/info.json").write_text(json.dumps(_info(version, template)))
    return tables


def write_v3(root: Path) -> list[pa.Table]:
    """Episodes 0 and 2 in one file, episode 1 in a file of another chunk (rows shuffled)."""
    tables, first = [], 0
    for episode, n in enumerate(LENGTHS):
        tables.append(_episode_table(episode, n, first))
        first += n
    shared = pa.concat_tables([tables[2], tables[0]])
    shared = shared.take(np.random.default_rng(0).permutation(shared.num_rows))
    for chunk, table in ((0, shared), (1, tables[1])):
        path = root / f"data/chunk-{chunk:03d}/file-000.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
    template = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    (root / "meta").mkdir(parents=True)
    (root / "meta/info.json").write_text(json.dumps(_info("v3.0", template)))
    return tables


def _column(table: pa.Table, name: str) -> np.ndarray:
    return np.asarray(table.column(name).to_pylist(), dtype=np.float64)


@pytest.mark.parametrize("writer", [write_v2, write_v3, lambda r: write_v2(r, "v2.0")])
def test_both_layouts_read_as_episodes(tmp_path: Path, writer) -> None:
    tables = writer(tmp_path / "so100")
    data = datasets.load(f"lerobot:{tmp_path / 'so100'}")
    assert len(data) == 3 and data.lengths.tolist() == [n - 1 for n in LENGTHS]
    for episode, table in zip(data, tables, strict=True):
        np.testing.assert_array_equal(episode.states, _column(table, "observation.state"))
        np.testing.assert_array_equal(episode.actions, _column(table, "action")[:-1])
        assert episode.states.dtype == np.float64
    assert data.metadata.state_names == tuple(JOINTS) == data.metadata.action_names
    assert data.step_seconds == pytest.approx(1 / 30) and data.groups is None
    assert data.name == f"lerobot:{tmp_path / 'so100'}"
    assert is_lerobot_folder(tmp_path / "so100")
    assert datasets.load(tmp_path / "so100").digest() == data.digest()  # the folder alone


def test_the_state_and_action_features_are_chosen(tmp_path: Path) -> None:
    tables = write_v3(tmp_path / "ds")
    data = datasets.load(f"lerobot:{tmp_path / 'ds'}?state=observation.state,observation.velocity")
    assert data.metadata.state_names == (*JOINTS, "v0", "v1")
    expected = np.hstack(
        [_column(tables[1], "observation.state"), _column(tables[1], "observation.velocity")]
    )
    np.testing.assert_array_equal(data[1].states, expected)
    swapped = load_lerobot(tmp_path / "ds", state="action", action=["observation.velocity"])
    np.testing.assert_array_equal(swapped[0].states, _column(tables[0], "action"))
    assert swapped.metadata.action_dim == 2
    assert parse_source("lerobot:a?b/ds?action=x,y") == (Path("a?b/ds"), None, ("x", "y"))


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_casml_episodes_written_and_read_back_to_the_bit(tmp_path: Path, version: str) -> None:
    episodes, _ = datasets.synthetic_benchmark(n_train=4, n_states=12, seed=2)
    episodes[1] = casml.Trajectory(episodes[1].states[:6], episodes[1].actions[:5])
    meta = casml.SpaceInfo(
        3,
        3,
        state_names=("x", "y", "z"),
        state_units=("m",) * 3,
        state_low=(-1, -1, -1),
        action_is_displacement=True,
    )
    out = datasets.save(
        f"lerobot:{tmp_path / 'nao'}",
        episodes,
        meta,
        groups=[0, 0, 1, 1],
        step_seconds=0.02,
        codebase_version=version,
    )
    assert out == tmp_path / "nao" and not list(tmp_path.glob(".*"))  # no staging folder left
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == version and info["fps"] == 50
    assert info["total_frames"] == sum(len(e.states) for e in episodes)
    data = datasets.load(f"lerobot:{out}")
    assert data.metadata == meta and data.groups.tolist() == [0, 0, 1, 1]
    for a, b in zip(data, episodes, strict=True):
        assert np.array_equal(a.states, b.states) and np.array_equal(a.actions, b.actions)
    swapped = load_lerobot(out, state="action", action="observation.state")  # not as written
    assert swapped.metadata.state_names == meta.action_names
    assert swapped.metadata.state_units == ("",) * 3 and not swapped.metadata.action_is_displacement
    with pytest.raises(ValueError, match="already exists"):
        save_lerobot(out, episodes, fps=50)
    save_lerobot(out, episodes[:2], fps=10, overwrite=True, codebase_version=version)
    assert len(datasets.load(out)) == 2 and datasets.load(out).step_seconds == 0.1
    with pytest.raises(ValueError, match="frame rate"):
        save_lerobot(tmp_path / "no_fps", episodes)


def test_a_written_dataset_trains_a_model_through_the_source(tmp_path: Path) -> None:
    episodes, _ = datasets.synthetic_benchmark(n_train=6, n_states=20, seed=1)
    save_lerobot(tmp_path / "bench", episodes, fps=50)
    with datasets.DatasetSource(f"lerobot:{tmp_path / 'bench'}") as source:
        sample = source.sample(4, seed=0)
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 3}).fit(sample)
    assert len(model.case_base) > 0


# --------------------------------------------------------------------------- bad input
def _edit_info(root: Path, edit) -> None:
    info = json.loads((root / "meta/info.json").read_text())
    edit(info)
    (root / "meta/info.json").write_text(json.dumps(info))


def _rewrite(path: Path, edit) -> None:
    pq.write_table(edit(pq.read_table(path)), path)


def _fail(root: Path, match: str, **kwargs) -> DatasetError:
    with pytest.raises(DatasetError, match=match) as caught:
        load_lerobot(root, **kwargs)
    return caught.value


def test_a_missing_feature_is_named(tmp_path: Path) -> None:
    write_v2(tmp_path)
    error = _fail(tmp_path, "no feature 'observation.joints'", state="observation.joints")
    assert error.field == "features.observation.joints" and error.path.endswith("info.json")
    _edit_info(tmp_path, lambda info: info["features"].pop("action"))
    _fail(tmp_path, r"info\.json: features\.action: no feature 'action'; the dataset has")


def test_a_declared_feature_without_a_column_is_named(tmp_path: Path) -> None:
    write_v2(tmp_path)
    file = tmp_path / "data/chunk-000/episode_000001.parquet"
    _rewrite(file, lambda t: t.drop_columns(["action"]))
    error = _fail(tmp_path, "no such column")
    assert (error.path, error.field) == (str(file), "action")


def test_ragged_episodes_are_refused(tmp_path: Path) -> None:
    write_v2(tmp_path)
    file = tmp_path / "data/chunk-000/episode_000002.parquet"
    # a frame missing in the middle of an episode
    _rewrite(file, lambda t: t.filter(pa.array(np.arange(t.num_rows) != 3)))
    error = _fail(tmp_path, r"episode 2 is ragged: its frame 3 has frame_index 4")
    assert (error.path, error.field) == (str(file), "frame_index")


def test_ragged_vectors_are_refused(tmp_path: Path) -> None:
    write_v3(tmp_path)
    file = tmp_path / "data/chunk-001/file-000.parquet"

    def shorten(table: pa.Table) -> pa.Table:
        rows = table.column("observation.state").to_pylist()
        rows[2] = rows[2][:3]
        column = pa.array(rows, pa.list_(pa.float32()))
        return table.set_column(
            table.column_names.index("observation.state"), "observation.state", column
        )

    _rewrite(file, shorten)
    error = _fail(tmp_path, r"row 2: holds 3 values where info.json declares shape \[4\]")
    assert (error.path, error.field, error.row) == (str(file), "observation.state", 2)


def test_wrong_dtypes_are_refused(tmp_path: Path) -> None:
    write_v2(tmp_path)
    file = tmp_path / "data/chunk-000/episode_000000.parquet"

    def as_text(table: pa.Table) -> pa.Table:
        column = pa.array([[str(v) for v in row] for row in table.column("action").to_pylist()])
        return table.set_column(table.column_names.index("action"), "action", column)

    _rewrite(file, as_text)
    _fail(tmp_path, r"episode_000000\.parquet: action: holds list<\w+: string>; .* numbers")
    _rewrite(
        file,
        lambda t: t.set_column(
            t.column_names.index("frame_index"),
            "frame_index",
            t.column("frame_index").cast(pa.float64()),
        ),
    )
    _fail(tmp_path, r"frame_index: holds double; expected integers")
    _edit_info(tmp_path, lambda info: info["features"]["observation.state"].update(dtype="video"))
    _fail(tmp_path, r"features\.observation\.state\.dtype: 'video'")
    _edit_info(
        tmp_path,
        lambda info: info["features"]["observation.state"].update(dtype="float32", shape=[2, 2]),
    )
    _fail(tmp_path, r"features\.observation\.state\.shape: \[2, 2\]; .* flat vector")


def test_a_file_that_is_not_parquet_is_named(tmp_path: Path) -> None:
    write_v3(tmp_path)
    file = tmp_path / "data/chunk-001/file-000.parquet"
    file.write_bytes(b"episode_index,frame_index\n0,0\n")
    error = _fail(tmp_path, "not a parquet file casml can read")
    assert (error.path, error.field) == (str(file), "file")


def test_bad_values_and_folders_are_refused(tmp_path: Path) -> None:
    _fail(tmp_path, r"meta/info\.json: no such file")
    write_v2(tmp_path)
    _edit_info(tmp_path, lambda info: info.update(codebase_version="v1.6"))
    _fail(tmp_path, r"codebase_version: 'v1\.6'; this casml reads LeRobot datasets of version")
    _edit_info(
        tmp_path, lambda info: info.update(codebase_version="v2.1", data_path="d/{x}.parquet")
    )
    _fail(tmp_path, r"data_path: no data file matches 'd/\{x\}\.parquet'")
    _edit_info(tmp_path, lambda info: info.pop("data_path"))
    file = tmp_path / "data/chunk-000/episode_000001.parquet"

    def poison(table: pa.Table) -> pa.Table:
        rows = table.column("action").to_pylist()
        rows[1][0] = float("nan")
        column = pa.array(rows, pa.list_(pa.float32()))
        return table.set_column(table.column_names.index("action"), "action", column)

    _rewrite(file, poison)
    assert _fail(tmp_path, "non-finite").row == 1
    _rewrite(file, lambda t: t.slice(0, 1))
    _fail(tmp_path, "episode 1 has one frame")
    with pytest.raises(DatasetError, match="unknown option 'states'"):
        datasets.load(f"lerobot:{tmp_path}?states=x")


def test_the_dataset_kind_learns_from_a_lerobot_folder(tmp_path: Path) -> None:
    episodes, _ = datasets.synthetic_benchmark(n_train=5, n_states=15, seed=3)
    save_lerobot(tmp_path / "runs", episodes, fps=50)
    config = tmp_path / "run.yaml"
    config.write_text(
        "experiment: {kind: dataset, data: 'lerobot:runs?state=observation.state', n_test: 1}\n"
        "model: {retrieval: {name: radius, radius: 0.01}}\n"
        "logging: {rerun: {enabled: false}, progress: false}\n"
        "executor: {backend: sequential}\n"
    )
    loaded = casml.load_config(config)
    assert loaded.experiment.data == f"lerobot:{tmp_path / 'runs'}?state=observation.state"
    result = casml.run(loaded, output_dir=tmp_path / "out", quiet=True)
    assert result.n_units == 1
