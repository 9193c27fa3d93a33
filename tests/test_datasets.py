"""Recorded data sets: the .npz and CSV layouts, Minari, the source and the ``dataset`` kind."""

from __future__ import annotations

import doctest
import json
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import casml
from casml import datasets
from casml.datasets import Dataset, DatasetError, DatasetSource
from casml.errors import ConfigError
from casml.experiments import unit_seed
from casml.schemas.loading import validate_config
from casml.testing.sources import check_source

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "configs" / "dataset"

NAO = casml.SpaceInfo(
    3,
    3,
    state_names=("x", "y", "z"),
    state_units=("m",) * 3,
    action_names=("dx", "dy", "dz"),
    action_units=("m",) * 3,
    action_low=(-0.004,) * 3,
    action_high=(0.004,) * 3,
    action_is_displacement=True,
)


def grouped_episodes(runs: int = 6, n_states: int = 25) -> tuple[list[casml.Trajectory], list[int]]:
    """Two action sequences of the synthetic benchmark, ``runs`` noisy runs each; the
    last run of each is cut short (episodes of three lengths)."""
    episodes: list[casml.Trajectory] = []
    groups: list[int] = []
    for g, seed in enumerate((11, 12)):
        train, _ = datasets.synthetic_benchmark(n_train=runs, n_states=n_states, seed=seed)
        last = train[-1]
        cut = max(1, (n_states - 1) * 2 // 3 - g)
        train[-1] = casml.Trajectory(last.states[: cut + 1], last.actions[:cut])
        episodes += train
        groups += [g] * len(train)
    return episodes, groups


def same_episodes(a: Any, b: Any) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x.states, y.states) and np.array_equal(x.actions, y.actions)
        for x, y in zip(a, b, strict=True)
    )


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip_keeps_everything(tmp_path: Path, suffix: str) -> None:
    rng = np.random.default_rng(0)
    episodes = [
        casml.Trajectory(rng.normal(size=(n + 1, 3)), rng.normal(size=(n, 2))) for n in (1, 7, 4)
    ]
    meta = casml.SpaceInfo(
        3,
        2,
        state_names=("cos_theta", "sin_theta", "omega]"),
        state_units=("", "", "rad/s"),
        action_names=("torque", "brake"),
        action_units=("N m", ""),
        state_low=(-10, -10, -np.inf),
        state_high=(10, 10, np.inf),
        action_high=(np.inf, 3.5),
    )
    path = datasets.save(
        tmp_path / f"data{suffix}", episodes, meta, groups=[4, 2, 4], step_seconds=0.05
    )
    data = datasets.load(path)
    assert same_episodes(data, episodes)  # bit for bit: CSV cells are repr(float)
    assert data.metadata == meta
    assert data.groups.tolist() == [4, 2, 4]
    assert data.step_seconds == 0.05
    assert data.lengths.tolist() == [1, 7, 4]
    assert data.name == str(path)
    again = datasets.save(tmp_path / f"again{suffix}", data)  # a Dataset keeps its own metadata
    assert again.read_bytes() == path.read_bytes()


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip_with_defaults(tmp_path: Path, suffix: str) -> None:
    episodes, _ = datasets.synthetic_benchmark(n_train=3, n_states=6)
    data = datasets.load(datasets.save(tmp_path / f"d{suffix}", episodes))
    assert same_episodes(data, episodes)
    assert data.metadata == casml.SpaceInfo(3, 3)
    assert data.groups is None and data.step_seconds is None


def test_the_csv_layout(tmp_path: Path) -> None:
    episodes = [
        casml.Trajectory([[0.0, 1.0], [0.5, 1.5]], [[0.25]]),
        casml.Trajectory([[1.0, 0.0], [1.0, 0.5], [2.0, 0.5]], [[1.0], [-1.0]]),
    ]
    meta = casml.SpaceInfo(
        2,
        1,
        state_names=("x", "v"),
        state_units=("m", "m/s"),
        action_names=("f",),
        action_units=("N",),
        state_low=(-5, -5),
        state_high=(5, 5),
        action_is_displacement=False,
    )
    path = datasets.save(tmp_path / "d.csv", episodes, meta, groups=[0, 1], step_seconds=0.1)
    assert path.read_text().splitlines() == [
        "# format_version: 1",
        "# action_is_displacement: false",
        "# step_seconds: 0.1",
        "# state_low: -5.0, -5.0",
        "# state_high: 5.0, 5.0",
        "episode,step,action_sequence_id,state.x [m],state.v [m/s],action.f [N]",
        "0,0,0,0.0,1.0,0.25",
        "0,1,0,0.5,1.5,",
        "1,0,1,1.0,0.0,1.0",
        "1,1,1,1.0,0.5,-1.0",
        "1,2,1,2.0,0.5,",
    ]


def test_a_hand_written_csv_needs_no_metadata_lines(tmp_path: Path) -> None:
    path = tmp_path / "hand.csv"
    path.write_text(
        "episode, step, state.theta [rad], state.omega, action.torque [N m]\n"
        "7, 0, 0.1, 0, 1\n7, 1, 0.2, 0.1, 1\n7, 2, 0.35, 0.15,\n"
        "\n"
        "3, 0, 0, 0, -1\n3, 1, -0.1, -0.1,\n"
    )
    data = datasets.load(path)
    assert data.lengths.tolist() == [2, 1]  # file order, whatever the episode numbers
    assert data.metadata.state_names == ("theta", "omega")
    assert data.metadata.state_units == ("rad", "")
    assert data.metadata.action_units == ("N m",)
    assert not data.metadata.action_is_displacement
    assert data.groups is None


def test_save_refuses_what_it_cannot_write(tmp_path: Path) -> None:
    episodes, _ = datasets.synthetic_benchmark(n_train=2, n_states=4)
    with pytest.raises(ValueError, match=r"unknown data set format '.txt'"):
        datasets.save(tmp_path / "d.txt", episodes)
    with pytest.raises(ValueError, match="at least one episode"):
        datasets.save(tmp_path / "d.npz", [])
    bracket = casml.SpaceInfo(3, 3, state_units=("m", "[m]", "m"))
    with pytest.raises(ValueError, match=r"state_units.*save to .npz instead"):
        datasets.save(tmp_path / "d.csv", episodes, bracket)
    assert not (tmp_path / "d.csv").exists()
    with pytest.raises(ValueError, match=r"declares .state_dim, action_dim. .2, 3."):
        datasets.save(tmp_path / "d.npz", episodes, casml.SpaceInfo(2, 3))
    with pytest.raises(ValueError, match="one id per episode"):
        datasets.save(tmp_path / "d.npz", episodes, groups=[1])


def test_save_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    episodes, _ = datasets.synthetic_benchmark(n_train=2, n_states=4)
    path = datasets.save(tmp_path / "d.npz", episodes)
    before = path.read_bytes()

    def broken(*args: Any, **kwargs: Any) -> None:
        raise OSError("disk full")

    monkeypatch.setattr("os.replace", broken)
    with pytest.raises(OSError, match="disk full"):
        datasets.save(path, episodes[:1])
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["d.npz"]  # no temporary file left


def test_files_are_data_not_pickles(tmp_path: Path) -> None:
    episodes, groups = grouped_episodes(runs=2, n_states=5)
    path = datasets.save(tmp_path / "d.npz", episodes, NAO, groups=groups)
    with zipfile.ZipFile(path) as archive, np.load(path, allow_pickle=False) as npz:
        assert sorted(archive.namelist()) == sorted(f"{k}.npy" for k in npz.files)
        assert npz["states"].dtype == np.float64 and npz["state_names"].dtype.kind == "U"
        assert npz["format_version"].shape == () and int(npz["format_version"]) == 1
        assert npz["episode_lengths"].tolist() == [e.n_steps for e in episodes]
        assert npz["action_sequence_id"].tolist() == groups


# --------------------------------------------------------------------------- bad .npz files
def good_arrays() -> dict[str, Any]:
    return {
        "format_version": np.array(1),
        "states": np.arange(14, dtype=float).reshape(7, 2),  # episodes of 2 and 3 actions
        "actions": np.ones((5, 1)),
        "episode_lengths": np.array([2, 3]),
        "state_names": np.array(["p", "q"]),
    }


def write_npz(path: Path, **changes: Any) -> Path:
    arrays = good_arrays()
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    np.savez(path, **arrays)
    return path


def nan_at(row: int, col: int) -> np.ndarray:
    states = good_arrays()["states"].copy()
    states[row, col] = np.nan
    return states


BAD_NPZ = [
    ("missing states", {"states": None}, "states", None, "missing array"),
    ("missing version", {"format_version": None}, "format_version", None, "missing array"),
    (
        "unknown version",
        {"format_version": np.array(2)},
        "format_version",
        None,
        "unknown format version 2",
    ),
    ("version not int", {"format_version": np.array(1.0)}, "format_version", None, "an integer"),
    (
        "typo",
        {"episode_length": np.array([5])},
        "episode_length",
        None,
        "did you mean 'episode_lengths'",
    ),
    ("bool states", {"states": np.zeros((7, 2), dtype=bool)}, "states", None, "dtype bool"),
    ("text states", {"states": np.full((7, 2), "1")}, "states", None, "real numbers"),
    ("1-D states", {"states": np.zeros(7)}, "states", None, "2-D array"),
    ("pickled", {"actions": np.array([object()] * 5).reshape(5, 1)}, "actions", None, "unpickling"),
    ("NaN", {"states": nan_at(4, 1)}, "states", 4, "nan in column 'q' \\(episode 1, step 1\\)"),
    (
        "inf action",
        {"actions": np.array([[1.0], [1], [np.inf], [1], [1]])},
        "actions",
        2,
        "episode 1, step 0",
    ),
    (
        "empty episode",
        {"episode_lengths": np.array([5, 0])},
        "episode_lengths",
        1,
        "episode 1 has 0 actions",
    ),
    (
        "no episode",
        {"episode_lengths": np.array([], dtype=int)},
        "episode_lengths",
        None,
        "no episode",
    ),
    (
        "float lengths",
        {"episode_lengths": np.array([2.0, 3.0])},
        "episode_lengths",
        None,
        "integer",
    ),
    (
        "sum",
        {"episode_lengths": np.array([2, 2])},
        "actions",
        None,
        "5 rows, but episode_lengths add up to 4",
    ),
    ("states rows", {"states": np.zeros((8, 2))}, "states", None, "8 rows"),
    (
        "names vs dim",
        {"state_names": np.array(["p", "q", "r"])},
        "state_names",
        None,
        "3 entries for the 2 state columns",
    ),
    ("names bytes", {"state_names": np.array([b"p", b"q"])}, "state_names", None, "unicode"),
    ("names bad", {"state_names": np.array(["p", "q,r"])}, "state_names", None, "comma"),
    ("names twice", {"state_names": np.array(["p", "P"])}, "state_names", None, "distinct"),
    (
        "groups",
        {"action_sequence_id": np.array([1, 2, 3])},
        "action_sequence_id",
        None,
        "one integer per episode \\(2\\)",
    ),
    ("step seconds", {"step_seconds": np.array(-0.1)}, "step_seconds", None, "> 0"),
    ("flag", {"action_is_displacement": np.array(1)}, "action_is_displacement", None, "a bool"),
    ("bound NaN", {"state_low": np.array([0.0, np.nan])}, "state_low", 1, "NaN"),
    (
        "bound shape",
        {"action_high": np.array([1.0, 2.0])},
        "action_high",
        None,
        "expected 1 numbers",
    ),
    (
        "low > high",
        {"state_low": np.array([0.0, 5.0]), "state_high": np.array([1.0, 4.0])},
        "state_low",
        None,
        "<= state_high",
    ),
    (
        "outside bounds",
        {"state_high": np.array([100.0, 10.0])},
        "states",
        5,
        "11.0 in column 'q' \\(episode 1, step 2\\) is above state_high 10.0",
    ),
]


@pytest.mark.parametrize(
    ("changes", "field", "row", "message"), [c[1:] for c in BAD_NPZ], ids=[c[0] for c in BAD_NPZ]
)
def test_a_bad_npz_is_refused_naming_file_field_and_row(
    tmp_path: Path, changes: dict[str, Any], field: str, row: int | None, message: str
) -> None:
    path = write_npz(tmp_path / "bad.npz", **changes)
    with pytest.raises(DatasetError, match=message) as info:
        datasets.load(path)
    error = info.value
    assert str(error).startswith(f"{path}: {field}")
    assert (error.path, error.field, error.row) == (str(path), field, row)
    if row is not None:
        assert f"row {row}" in str(error)


def test_the_good_npz_of_those_tests_loads(tmp_path: Path) -> None:
    data = datasets.load(write_npz(tmp_path / "good.npz"))
    assert data.lengths.tolist() == [2, 3] and data.metadata.state_names == ("p", "q")


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"not a zip archive", "not a readable .npz archive"), (None, "holds a single array")],
)
def test_a_file_that_is_no_npz_archive_is_refused(
    tmp_path: Path, content: bytes | None, message: str
) -> None:
    path = tmp_path / "bad.npz"
    if content is None:
        with path.open("wb") as fh:
            np.save(fh, np.zeros(3))
    else:
        path.write_bytes(content)
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}: file: {message}"):
        datasets.load(path)


def test_load_names_unknown_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"d\.txt: file: unknown data set format '\.txt'"):
        datasets.load(tmp_path / "d.txt")
    with pytest.raises(FileNotFoundError, match=r"missing.npz: no such data set file"):
        datasets.load(tmp_path / "missing.npz")


# --------------------------------------------------------------------------- bad CSV files
HEADER = "episode,step,state.x [m],state.y [m],action.dx [m]\n"
GOOD_ROWS = "0,0,0,0,1\n0,1,1,0,1\n0,2,2,0,\n1,0,5,5,-1\n1,1,4,5,\n"

BAD_CSV = [
    ("non-numeric", HEADER + "0,0,0,abc,1\n0,1,1,0,\n", "state.y [m]", 2, "'abc' is not a number"),
    ("nan", HEADER + "0,0,0,0,1\n0,1,nan,0,\n", "state.x [m]", 3, "values must be finite"),
    ("episode not int", HEADER + "0.5,0,0,0,1\n", "episode", 2, "'0.5' is not an integer"),
    ("no step column", "episode,state.x,action.dx\n0,0,1\n0,1,\n", "header", 1, "no column 'step'"),
    ("no action column", "episode,step,state.x\n0,0,1\n", "header", 1, "no action column"),
    ("no state column", "episode,step,action.u\n0,0,1\n", "header", 1, "no state column"),
    ("unknown column", "episode,step,x,action.u\n", "header", 1, "column 3 'x' is none of"),
    ("column twice", "episode,step,step,state.x,action.u\n", "header", 1, "'step' given twice"),
    (
        "names twice",
        "episode,step,state.x,state.X,action.u\n0,0,1,1,1\n",
        "state_names",
        1,
        "distinct",
    ),
    ("short row", HEADER + "0,0,0,0\n", "row", 2, "4 cells, the header has 5 columns"),
    (
        "last row acts",
        HEADER + "0,0,0,0,1\n0,1,1,0,1\n",
        "action",
        3,
        "the last row of episode 0 has actions",
    ),
    (
        "goes on",
        HEADER + "0,0,0,0,1\n0,1,1,0,\n0,2,2,0,\n",
        "action",
        3,
        "episode 0 goes on after a row without actions",
    ),
    (
        "partial",
        "episode,step,state.x,action.a,action.b\n0,0,0,1,\n",
        "action.b",
        2,
        "empty, while other action cells",
    ),
    ("step gap", HEADER + "0,0,0,0,1\n0,2,1,0,\n", "step", 3, "step 2 follows step 0 in episode 0"),
    ("step start", HEADER + "0,1,0,0,1\n", "step", 2, "episode 0 starts at step 1"),
    (
        "split episode",
        HEADER + "0,0,0,0,1\n0,1,1,0,\n1,0,0,0,1\n1,1,1,0,\n0,0,0,0,1\n0,1,0,0,\n",
        "episode",
        6,
        "episode 0 appears again after episode 1",
    ),
    (
        "one state",
        HEADER + "0,0,0,0,1\n0,1,1,0,\n1,0,3,3,\n",
        "step",
        4,
        "episode 1 has one state and no action",
    ),
    ("header only", HEADER, "row", 1, "no data row after the header"),
    ("empty", "", "header", None, "no header and no data"),
    (
        "meta key",
        "# format: 1\n" + HEADER + GOOD_ROWS,
        "metadata",
        None,
        "unknown metadata key \\(line 1\\) 'format' \\(did you mean 'format_version'",
    ),
    (
        "meta version",
        "# format_version: 2\n" + HEADER + GOOD_ROWS,
        "format_version",
        1,
        "unknown format version '2'",
    ),
    (
        "meta flag",
        "# action_is_displacement: yes\n" + HEADER + GOOD_ROWS,
        "action_is_displacement",
        1,
        "expected true or false",
    ),
    (
        "meta bounds",
        "# state_low: 0, 0, 0\n" + HEADER + GOOD_ROWS,
        "state_low",
        1,
        "3 numbers for 2 columns",
    ),
    ("meta no colon", "# hello\n" + HEADER + GOOD_ROWS, "metadata", 1, "expected '# key: value'"),
    (
        "outside",
        "# state_high: 4, 10\n" + HEADER + GOOD_ROWS,
        "state.x",
        6,
        "5.0 in column 'x' \\(episode 1, step 0\\) is above state_high 4.0",
    ),
    (
        "group changes",
        "episode,step,action_sequence_id,state.x,action.u\n0,0,3,0,1\n0,1,4,1,\n",
        "action_sequence_id",
        3,
        "4 in episode 0, whose first row has 3",
    ),
]


@pytest.mark.parametrize(
    ("text", "field", "line", "message"), [c[1:] for c in BAD_CSV], ids=[c[0] for c in BAD_CSV]
)
def test_a_bad_csv_is_refused_naming_file_field_and_line(
    tmp_path: Path, text: str, field: str, line: int | None, message: str
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DatasetError, match=message) as info:
        datasets.load(path)
    error = info.value
    assert str(error).startswith(f"{path}: {field}")
    assert (error.field, error.line) == (field, line)
    if line is not None:
        assert f"line {line}" in str(error)


def test_the_good_csv_of_those_tests_loads(tmp_path: Path) -> None:
    path = tmp_path / "good.csv"
    path.write_text("# state_high: 5, 10\n" + HEADER + GOOD_ROWS)
    data = datasets.load(path)
    assert data.lengths.tolist() == [2, 1] and data.metadata.state_high == (5.0, 10.0)


# --------------------------------------------------------------------------- the Dataset class
def test_split_by_episodes_and_by_groups() -> None:
    episodes, groups = grouped_episodes(runs=5, n_states=6)
    data = Dataset(episodes, NAO, groups=groups)
    train, test = data.split_indices(3, seed=1)
    assert len(test) == 3 and sorted({*train, *test}) == list(range(10))
    assert np.array_equal(data.split_indices(3, seed=1)[1], test)  # one seed, one split
    assert any(not np.array_equal(data.split_indices(3, seed=s)[1], test) for s in range(2, 6))
    assert len(data.split_indices(test_fraction=0.25, seed=0)[1]) == 3  # ceil(2.5)
    assert len(data.split_indices(seed=0)[1]) == 2  # default 0.2
    train, test = data.split_indices(1, seed=4, by="groups")
    assert len(test) == 5 and len({groups[k] for k in test}) == 1
    assert not {groups[k] for k in train} & {groups[k] for k in test}
    _, te = data.split(1, seed=4, by="groups")
    assert same_episodes(te, [episodes[k] for k in test]) and te.metadata == NAO
    assert te.groups.tolist() == [groups[k] for k in test]
    assert data.group_members() == {0: [0, 1, 2, 3, 4], 1: [5, 6, 7, 8, 9]}


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_test": 10}, "holding out 10 of its 10 episodes leaves none"),
        ({"n_test": 2, "by": "groups"}, "2 of its 2 action sequences"),
        ({"n_test": 0}, "n_test must be an integer >= 1"),
        ({"n_test": 2, "test_fraction": 0.5}, "not both"),
        ({"test_fraction": 1.0}, "test_fraction must be in"),
        ({"by": "runs"}, "by must be"),
    ],
)
def test_split_refuses_impossible_splits(kwargs: dict[str, Any], message: str) -> None:
    episodes, groups = grouped_episodes(runs=5, n_states=6)
    with pytest.raises(ValueError, match=message):
        Dataset(episodes, groups=groups).split(**kwargs)


def test_split_by_groups_needs_groups() -> None:
    episodes, _ = grouped_episodes(runs=2, n_states=6)
    with pytest.raises(ValueError, match=r"by='groups' needs .*action_sequence_id"):
        Dataset(episodes, name="plain").split(1, by="groups")


def test_a_dataset_checks_what_it_is_given() -> None:
    a = casml.Trajectory(np.zeros((3, 2)), np.zeros((2, 1)))
    b = casml.Trajectory(np.zeros((3, 3)), np.zeros((2, 1)))
    with pytest.raises(
        ValueError, match=r"episode 1 has .state_dim, action_dim. .3, 1., episode 0 .2, 1."
    ):
        Dataset([a, b])
    with pytest.raises(ValueError, match="episode 0 is a tuple"):
        Dataset([(a.states, a.actions)])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="step_seconds must be finite and > 0"):
        Dataset([a], step_seconds=0.0)
    with pytest.raises(ValueError, match="groups must be integers"):
        Dataset([a], groups=[0.5])
    data = Dataset([a, a], groups=[1.0, 2.0])
    assert data.groups.dtype == np.int64 and not data.groups.flags.writeable
    assert "2 episodes of 2 to 2 steps, 2 action sequences" in repr(data)


def test_the_digest_follows_the_content() -> None:
    episodes, groups = grouped_episodes(runs=2, n_states=6)
    data = Dataset(episodes, NAO, groups=groups)
    assert data.digest() == Dataset(list(episodes), NAO, groups=groups).digest()
    assert data.digest() != Dataset(episodes, NAO).digest()
    assert data.digest() != Dataset(episodes, groups=groups).digest()
    assert data.digest() != Dataset(episodes[:-1], NAO, groups=groups[:-1]).digest()


def test_the_synthetic_benchmark_keeps_its_names() -> None:
    from casml.datasets.synthetic import smooth_actions, synthetic_benchmark

    assert datasets.synthetic_benchmark is synthetic_benchmark
    assert datasets.smooth_actions is smooth_actions
    train, held = synthetic_benchmark(n_train=2, n_states=5, seed=0)
    assert len(train) == 2 and held.n_steps == 4


def test_the_docstring_examples_run() -> None:
    import casml.datasets.dataset
    import casml.datasets.source

    for module in (casml.datasets, casml.datasets.dataset, casml.datasets.source):
        result = doctest.testmod(module, raise_on_error=False)
        assert result.failed == 0, module.__name__
        assert result.attempted > 0, module.__name__


# --------------------------------------------------------------------------- the source
@pytest.fixture()
def data_file(tmp_path: Path) -> Path:
    episodes, groups = grouped_episodes(runs=4, n_states=8)
    return datasets.save(tmp_path / "runs.npz", episodes, NAO, groups=groups, step_seconds=0.02)


def test_the_dataset_source_passes_check_source(data_file: Path) -> None:
    for check in check_source(lambda: DatasetSource(data_file), n=5, seed=3):
        check()
    for check in check_source(DatasetSource(datasets.load(data_file), replace=True), n=12):
        check()


def test_the_dataset_source_draws_episodes_of_the_data_set(data_file: Path) -> None:
    data = datasets.load(data_file)
    with DatasetSource(data_file) as source:
        assert source.metadata == NAO
        drawn = source.sample(8, seed=0)  # all of them, in a seeded order
        assert sorted(id(e) for e in drawn) == sorted(id(e) for e in source.dataset.episodes)
        assert same_episodes(drawn, source.sample(8, seed=0))
        assert not same_episodes(drawn, source.sample(8, seed=1))
        with pytest.raises(
            ValueError, match="cannot draw 9 episodes without replacement from its 8"
        ):
            source.sample(9, seed=0)
    with pytest.raises(RuntimeError, match="closed"):
        source.sample(1, seed=0)
    assert len(DatasetSource(data, replace=True).sample(20, seed=0)) == 20
    with pytest.raises(ValueError, match="Dataset or a path"):
        DatasetSource(data.episodes)  # type: ignore[arg-type]


def test_the_dataset_source_is_registered() -> None:
    from casml.registry import builtin_registry

    assert builtin_registry().load("source", "dataset", "source") is DatasetSource
    assert isinstance(DatasetSource(Dataset(grouped_episodes(2, 4)[0])), casml.TrajectorySource)


# --------------------------------------------------------------------------- Minari
MINARI_ID = "casml/pendulum/random-v0"


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory: pytest.TempPathFactory, record_random_minari: Any) -> Path:
    root = tmp_path_factory.mktemp("minari")
    with pytest.warns(UserWarning):
        record_random_minari(root, "Pendulum-v1", MINARI_ID, n_episodes=6, max_episode_steps=40)
    return root


def test_a_local_minari_dataset_by_id_or_folder(
    minari_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = datasets.load(f"minari:{MINARI_ID}", minari_root=minari_root)
    assert data.name == f"minari:{MINARI_ID}"
    assert len(data) == 6 and data.lengths.tolist() == [40] * 6
    meta = data.metadata
    assert (meta.state_dim, meta.action_dim) == (3, 1)
    assert meta.state_low == (-1.0, -1.0, -8.0) and meta.state_high == (1.0, 1.0, 8.0)
    assert meta.action_low == (-2.0,) and meta.action_high == (2.0,)
    assert meta.state_names == ("s0", "s1", "s2") and not meta.action_is_displacement
    from minari import MinariDataset

    recorded = MinariDataset(minari_root / MINARI_ID / "data")
    for episode, raw in zip(data, recorded.iterate_episodes(), strict=True):
        assert np.array_equal(episode.states, raw.observations.astype(np.float64))
        assert np.array_equal(episode.actions, raw.actions.astype(np.float64))
        assert np.allclose(episode.states[:, 0] ** 2 + episode.states[:, 1] ** 2, 1, atol=1e-5)
    for folder in (minari_root / MINARI_ID, minari_root / MINARI_ID / "data"):
        assert same_episodes(datasets.load(folder), data)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(minari_root))
    assert same_episodes(datasets.load(f"minari:{MINARI_ID}"), data)
    for check in check_source(lambda: DatasetSource(f"minari:{MINARI_ID}"), n=4):
        check()


def test_a_model_learns_from_a_minari_dataset(minari_root: Path) -> None:
    data = datasets.load(f"minari:{MINARI_ID}", minari_root=minari_root)
    train, test = data.split(1, seed=0)
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 8}, random_state=0).fit(train.episodes)
    held = test[0]
    batch = casml.approximate_many(
        model,
        held.actions[:10],
        4,
        np.random.default_rng(0),
        initial_states=np.repeat(held.states[:1], 4, 0),
    )
    assert batch.complete.any()
    metrics = casml.metrics.evaluate(
        batch.states[np.flatnonzero(batch.complete)[0]],
        [held.states[:11]],
        action_is_displacement=False,
    )
    assert set(metrics) == {"minmax", "delta", "position"}


def test_a_minari_dataset_that_is_not_local_is_refused(tmp_path: Path) -> None:
    root = tmp_path / "nowhere"
    with pytest.raises(DatasetError, match="no local Minari dataset 'D4RL/door/human-v2'") as info:
        datasets.load("minari:D4RL/door/human-v2", minari_root=root)
    message = str(info.value)
    assert "never downloads" in message and str(root) in message
    assert info.value.field == "dataset_id"
    assert not root.exists()  # nothing created, nothing fetched
    with pytest.raises(DatasetError, match="empty; write minari:<dataset_id>"):
        datasets.load("minari:", minari_root=root)
    with pytest.raises(DatasetError, match="not a Minari dataset folder"):
        datasets.load(tmp_path)


def test_a_minari_dataset_there_lists_the_local_ones(minari_root: Path) -> None:
    with pytest.raises(DatasetError, match=f"local datasets there: {MINARI_ID}"):
        datasets.load("minari:casml/pendulum/random-v1", minari_root=minari_root)


def test_minari_spaces_other_than_box_are_refused(
    tmp_path: Path, record_random_minari: Any
) -> None:
    with pytest.warns(UserWarning):
        record_random_minari(
            tmp_path, "CartPole-v1", "casml/cartpole-v0", n_episodes=1, max_episode_steps=5
        )
    with pytest.raises(
        DatasetError, match=r"action_space: Discrete.2. is a Discrete space; casml reads Box"
    ):
        datasets.load("minari:casml/cartpole-v0", minari_root=tmp_path)


# --------------------------------------------------------------------------- the dataset kind
def dataset_config(data: Path | str, **experiment: Any) -> dict[str, Any]:
    return {
        "experiment": {
            "kind": "dataset",
            "data": str(data),
            "n_test": 4,
            "n_instances": 2,
            **experiment,
        },
        "model": {"retrieval": {"name": "radius", "radius": 0.01}},
        "logging": {"rerun": {"enabled": False}, "progress": False},
        "executor": {"backend": "sequential", "n_jobs": 1},
        "seed": 0,
    }


@pytest.fixture()
def runs_file(tmp_path: Path) -> Path:
    episodes, groups = grouped_episodes(runs=6, n_states=25)
    return datasets.save(tmp_path / "runs.npz", episodes, NAO, groups=groups, step_seconds=0.02)


def records_of(out: Path) -> list[dict[str, Any]]:
    document = json.loads((out / "results.json").read_text())
    return [json.loads((out / p).read_text()) for p in document["files"]["units"]]


def test_the_dataset_kind_end_to_end(tmp_path: Path, runs_file: Path) -> None:
    result = casml.run(dataset_config(runs_file), output_dir=tmp_path / "out", quiet=True)
    out = tmp_path / "out"
    document = json.loads((out / "results.json").read_text())
    assert document["experiment"] == "dataset" and document["backend"] is None
    assert set(document["metrics"]) == {"action", "minmax", "delta", "position"}
    assert document["space"]["state_names"] == ["x", "y", "z"]
    assert document["space"]["step_seconds"] == 0.02
    records = records_of(out)
    episodes, groups = grouped_episodes(runs=6, n_states=25)
    _, test = Dataset(episodes, groups=groups).split_indices(4, seed=unit_seed(0, 3))
    targets = sorted({f"seq{k // 6}" for k in test.tolist()})
    assert sorted({r["group"] for r in records}) == targets
    assert len(records) == 2 * len(targets) == result.n_units
    assert [r["unit"] for r in records][: len(targets)] == [f"{t}/i00" for t in targets]
    for record in records:
        assert sorted(record["runs"]) == [
            k for k in test.tolist() if f"seq{k // 6}" == record["group"]
        ]
        assert record["n_train_episodes"] == 8 and record["n_test_episodes"] == 4
    complete = [r for r in records if r["complete"]]
    assert complete, "the synthetic runs are easy: some approximation should complete"
    for name in ("action", "minmax", "delta", "position"):
        values = [r["metrics"][name] for r in complete]
        assert document["metrics"][name]["mean"] == pytest.approx(np.mean(values))
        assert 0 <= document["metrics"][name]["mean"] < 0.05  # metres
    header = (out / "dataset.csv").read_text().splitlines()[0].split(",")
    assert header[:6] == ["unit", "group", "instance", "complete", "attempts", "failures"]
    assert {"n_runs", "n_steps", "n_train_episodes", "position", "learn_s"} <= set(header)
    assert {p.name for p in result.figures} == {"dataset_metrics.png", "dataset_trajectory.png"}
    again = casml.run(dataset_config(runs_file), output_dir=out, quiet=True)  # resumed
    assert again.n_computed == 0 and again.metrics == result.metrics


def test_the_dataset_kind_is_seeded(tmp_path: Path, runs_file: Path) -> None:
    config = dataset_config(runs_file, n_train=5, n_instances=3, max_attempts=3)
    first = casml.run(config, output_dir=tmp_path / "a", quiet=True)
    second = casml.run(config, output_dir=tmp_path / "b", quiet=True)

    def strip(out: Path) -> list[dict[str, Any]]:  # timings, and the hashes that cover them
        return [
            {k: v for k, v in r.items() if k not in ("timings", "hashes")} for r in records_of(out)
        ]

    assert strip(tmp_path / "a") == strip(tmp_path / "b")
    assert first.metrics == second.metrics
    other = casml.run({**config, "seed": 1}, output_dir=tmp_path / "c", quiet=True)
    assert other.metrics != first.metrics


def test_a_reused_model_gives_the_result_of_a_fresh_one(runs_file: Path) -> None:
    from casml.experiments import dataset as kind_module
    from casml.registry import builtin_registry

    config = validate_config(dataset_config(runs_file)).model_dump(mode="json")
    kind = kind_module.DatasetExperiment()
    units = kind.plan(config, builtin_registry())
    last = [u for u in units if u.data["instance"] == 0][-1]
    kind_module._model_cache.clear()
    fresh = kind.run_unit(last, builtin_registry())
    for unit in units:
        if unit.data["instance"] == 0 and unit is not last:
            kind.run_unit(unit, builtin_registry())
    reused = kind.run_unit(last, builtin_registry())
    assert reused.record["timings"]["learn_s"] == 0.0
    assert {k: v for k, v in reused.record.items() if k != "timings"} == {
        k: v for k, v in fresh.record.items() if k != "timings"
    }
    for name, array in fresh.arrays.items():
        assert np.array_equal(array, reused.arrays[name]), name


def test_the_dataset_kind_on_actions_that_are_not_displacements(
    tmp_path: Path, minari_root: Path
) -> None:
    config = dataset_config(
        f"minari:{MINARI_ID}", n_test=2, n_instances=1, minari_root=str(minari_root)
    )
    config["model"] = {"retrieval": {"name": "knn", "k": 8}}
    result = casml.run(config, output_dir=tmp_path / "out", quiet=True)
    document = json.loads(result.results_json.read_text())
    assert set(document["metrics"]) == {"minmax", "delta", "position"}
    assert "action" in document["metrics_absent"]
    records = records_of(tmp_path / "out")
    assert len(records) == 2  # two held-out episodes, each its own target
    assert all(r["group"] == r["target"] == f"ep{r['runs'][0]}" for r in records)


def test_a_split_by_groups_holds_out_whole_sequences(tmp_path: Path, runs_file: Path) -> None:
    config = dataset_config(runs_file, split="groups", n_test=1, n_instances=1, start="model")
    casml.run(config, output_dir=tmp_path / "out", quiet=True)
    (record,) = records_of(tmp_path / "out")
    assert record["n_runs"] == 6 and record["n_train_episodes"] == 6 and record["start"] == "model"
    assert {k // 6 for k in record["runs"]} == {int(record["group"][3:])}


@pytest.mark.parametrize(
    ("experiment", "path", "message"),
    [
        ({"n_test": 12}, "experiment.n_test", "holding out 12 of its 12 episodes"),
        ({"split": "groups", "n_test": 2}, "experiment.n_test", "2 of its 2 action sequences"),
        ({"n_train": 9}, "experiment.n_train", "9 training episodes asked for, but .* leaves 8"),
        ({"n_test": 2, "test_fraction": 0.5}, "experiment.test_fraction", "not both"),
        ({"test_fraction": 1.5}, "experiment.test_fraction", "less than 1"),
        ({"data": "no_such.npz"}, "experiment.data", "no such data set"),
        ({"data": "minari:"}, "experiment.data", "expected minari:<dataset_id>"),
        ({"minari_root": "no_such_folder"}, "experiment.minari_root", "no such folder"),
        ({"start": "anywhere"}, "experiment.start", "held_out"),
    ],
)
def test_the_dataset_kind_names_config_errors(
    runs_file: Path, experiment: dict[str, Any], path: str, message: str
) -> None:
    config = dataset_config(runs_file)
    config["experiment"].update(experiment)
    with pytest.raises(ConfigError, match=message) as info:
        casml.run(config, quiet=True)
    assert [issue.path for issue in info.value.errors] == [path]


def test_the_dataset_kind_needs_groups_for_a_split_by_groups(tmp_path: Path) -> None:
    episodes, _ = grouped_episodes(runs=3, n_states=8)
    plain = datasets.save(tmp_path / "plain.npz", episodes, NAO)
    with pytest.raises(ConfigError, match="by='groups' needs") as info:
        casml.run(dataset_config(plain, split="groups", n_test=1), quiet=True)
    assert info.value.errors[0].path == "experiment.split"


def test_the_dataset_kind_refuses_a_bad_file_naming_it(tmp_path: Path) -> None:
    bad = write_npz(tmp_path / "bad.npz", states=nan_at(4, 1))
    with pytest.raises(ConfigError) as info:
        casml.run(dataset_config(bad), quiet=True)
    (issue,) = info.value.errors
    assert issue.path == "experiment.data"
    assert issue.message.startswith(f"{bad}: states, row 4: nan in column 'q'")


def test_the_dataset_kind_takes_no_backend(runs_file: Path) -> None:
    config = dataset_config(runs_file)
    config["backend"] = {"name": "mujoco"}
    with pytest.raises(ConfigError, match="takes no backend section"):
        validate_config(config)


def test_an_edited_data_file_changes_the_run(tmp_path: Path, runs_file: Path) -> None:
    casml.run(dataset_config(runs_file, n_instances=1), output_dir=tmp_path / "out", quiet=True)
    episodes, groups = grouped_episodes(runs=6, n_states=25)
    shifted = [casml.Trajectory(e.states + 1e-4, e.actions) for e in episodes]
    datasets.save(runs_file, shifted, NAO, groups=groups, step_seconds=0.02)
    with pytest.raises(casml.CasmlError, match="different configuration"):
        casml.run(dataset_config(runs_file, n_instances=1), output_dir=tmp_path / "out", quiet=True)


# --------------------------------------------------------------------------- the example, the docs
def test_the_example_dataset_and_config() -> None:
    data = datasets.load(EXAMPLE / "nao_arm.npz")
    assert len(data) == 32 and sorted(set(data.groups.tolist())) == [0, 1, 2, 3]
    assert sorted(set(data.lengths.tolist())) == [68, 74, 80, 120]
    assert data.metadata.state_names == ("x", "y", "z") and data.metadata.action_is_displacement
    assert data.step_seconds == 0.02
    assert (EXAMPLE / "nao_arm.npz").stat().st_size < 200_000
    config = casml.load_config(EXAMPLE / "example.yaml")
    assert config.experiment.kind == "dataset"
    assert Path(config.experiment.data) == (EXAMPLE / "nao_arm.npz").resolve()


@pytest.mark.slow
def test_the_example_config_runs(tmp_path: Path) -> None:
    result = casml.run(EXAMPLE / "example.yaml", output_dir=tmp_path / "out", quiet=True)
    assert result.n_units == 8 and result.n_incomplete == 0
    assert result.metrics["position"]["mean"] < 0.03
