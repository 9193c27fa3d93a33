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


# --------------------------------------------------------------------------- item 2
PLANNING = Path(__file__).resolve().parents[1] / "configs" / "planning"


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("experiment.planners.0.planner.horizon=100000000", "horizon"),
        ("experiment.planners.0.planner.n_candidates=1000000000", "n_candidates"),
        ("experiment.planners.0.planner.iterations=1000000000", "iterations"),
        ("experiment.task.max_steps=1000000000", "max_steps"),
    ],
)
def test_planning_counts_are_bounded(override: str, field: str) -> None:
    with pytest.raises(ConfigError, match=rf"\.{field}\b.*less than or equal"):
        casml.load_config(PLANNING / "pendulum.yaml", [override])


def test_value_iteration_counts_are_bounded() -> None:
    from casml.planning import ValueIterationPlanner

    for field in ("grid_levels", "max_states", "n_actions", "n_neighbors", "max_iterations"):
        with pytest.raises(ConfigError, match=rf"planner\.{field}"):
            ValueIterationPlanner(**{field: 10**9})


def test_planned_memory_is_checked_before_the_run_naming_the_field() -> None:
    # 10^6 sequences x 101 steps x 4 floats: about 18 GiB, each bound alone passes
    overrides = [
        "experiment.planners.0.planner.n_candidates=1000000",
        "experiment.planners.0.planner.horizon=100",
    ]
    with pytest.raises(ConfigError, match=r"planner\.n_candidates.*GiB.*n_candidates, horizon"):
        casml.load_config(PLANNING / "pendulum.yaml", overrides)
    grid = ["experiment.planners.0.planner.grid_levels=1000"]
    grid.append("experiment.planners.0.planner.max_states=1000000")
    with pytest.raises(ConfigError, match=r"planner\.max_states.*GiB.*grid_levels"):
        casml.load_config(PLANNING / "pendulum_value_iteration.yaml", grid)


def test_a_planner_refuses_its_memory_before_allocating() -> None:
    from casml.planning import CEMPlanner
    from casml.testing.planning import IntegratorDynamics, TargetTask

    planner = CEMPlanner(n_candidates=1_000_000, horizon=10_000, iterations=1, n_elites=1)
    with pytest.raises(ValueError, match=r"cem would need about .* GiB.*n_candidates, horizon"):
        planner.plan(np.zeros(2), IntegratorDynamics(), TargetTask(), np.random.default_rng(0))


def test_reach_distances_must_be_ordered() -> None:
    overrides = ["experiment.task.min_distance=0.5", "experiment.task.max_distance=0.1"]
    with pytest.raises(ConfigError, match=r"experiment\.task: min_distance .* max_distance"):
        casml.load_config(PLANNING / "nao_reach.yaml", overrides)


# --------------------------------------------------------------------------- item 6
def _walk(n: int = 20, scale: float = 1.0) -> casml.Trajectory:
    actions = np.random.default_rng(0).normal(0.0, 0.01, (n, 3))
    return casml.Trajectory(np.vstack([np.zeros(3), np.cumsum(actions, axis=0)]) * scale, actions)


@pytest.mark.parametrize("name", ["knn", "radius"])
@pytest.mark.parametrize("value", [1e-160, 1e-320, 1e200])
def test_state_scales_are_bounded(name: str, value: float) -> None:
    retrieval = {"name": name, "state_scale": [value] * 3}
    retrieval |= {"k": 3} if name == "knn" else {"radius": 0.01}
    with pytest.raises(ConfigError, match=r"retrieval\.state_scale: each scale must lie in"):
        casml.CASML.paper(retrieval=retrieval).fit([_walk()])


def test_scaled_coordinates_are_checked() -> None:
    # each bound alone holds: states of 1e130 m, a scale of 1e-30, but 1e160 once scaled
    retrieval = {"name": "knn", "k": 3, "state_scale": [1e-30] * 3}
    with pytest.raises(ValueError, match=r"retrieval\.state_scale: .* magnitude 6\.4e\+157"):
        casml.CASML.paper(retrieval=retrieval).fit([_walk(scale=1e130)])
    retrieval["state_scale"] = [1e-3] * 3
    model = casml.CASML.paper(retrieval=retrieval).fit([_walk()])
    far = np.array([1e149, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"the query divided by the scale .* 1e\+152"):
        model.successors(far, np.zeros(3))
    with pytest.raises(ValueError, match=r"one of the queries divided by the scale"):
        model.successors_batch(far[None], np.zeros((1, 3)))


# --------------------------------------------------------------------------- item 7
@pytest.fixture(scope="module")
def line_env():
    from casml.envs import ModelEnv, ModelVectorEnv

    actions = np.full((12, 3), 0.1)
    states = np.vstack([np.zeros(3), np.cumsum(actions, axis=0)])
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 1}, retention={"name": "casml", "tau": 0.0, "sigma": 0.0}
    ).fit([casml.Trajectory(states, actions)])
    return ModelEnv(model), ModelVectorEnv(model, num_envs=2)


@pytest.mark.parametrize(
    ("action", "what"),
    [
        (np.array([True, False, True]), "booleans"),
        (["0.1", "0.1", "0.1"], "text"),
        (np.array([0.1, 0.1, 0.1]) + 1j, "complex numbers"),
    ],
    ids=["bool", "str", "complex"],
)
def test_model_env_refuses_non_real_input_naming_the_argument(line_env, action, what) -> None:
    env, vector = line_env
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"^action must be a numeric array .*{what}"):
        env.step(action)
    with pytest.raises(ValueError, match=rf"^options\['state'\] must .*{what}"):
        env.reset(options={"state": action})
    vector.reset(seed=0)
    with pytest.raises(ValueError, match=rf"^actions must be a numeric array .*{what}"):
        vector.step(np.array([action, action]))
    assert env.step(np.array([0.1, 0.1, 0.1]))[0].shape == (3,)  # real input still steps


# --------------------------------------------------------------------------- item 8
@pytest.mark.parametrize(
    "dataset_id",
    ["../outside/secret/ds-v0", "ns/../../outside/secret/ds-v0", "./ds-v0", "ns\\..\\ds-v0"],
)
def test_minari_ids_cannot_leave_the_root(tmp_path, monkeypatch, dataset_id: str) -> None:
    from casml.datasets import DatasetError
    from casml.datasets.minari import data_folder

    root = tmp_path / "root"
    (root / "ns").mkdir(parents=True)
    secret = tmp_path / "outside" / "secret" / "ds-v0" / "data"
    secret.mkdir(parents=True)
    (secret / "metadata.json").write_text("{}")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    with pytest.raises(DatasetError, match=r"dataset_id.*is not a dataset name"):
        data_folder(f"minari:{dataset_id}")
    (root / "link-v0").symlink_to(secret.parent)
    with pytest.raises(DatasetError, match=r"leads outside the root"):
        data_folder("minari:link-v0")
    assert data_folder(secret.parent) == secret  # by path: the user's own choice


def test_an_overlong_minari_id_is_a_clear_error(tmp_path) -> None:
    from casml.datasets import DatasetError
    from casml.datasets.minari import data_folder

    with pytest.raises(DatasetError, match=r"dataset_id.*300 characters long.*at most 200"):
        data_folder("minari:" + "a" * 297 + "-v0", root=tmp_path)


# --------------------------------------------------------------------------- item 10
SMOKE = Path(__file__).resolve().parents[1] / "configs" / "smoke.yaml"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("model.x=" + "[" * 5000 + "]" * 5000, r"model\.x: override value .* nested too deeply"),
        ("model.x=" + "{a: " * 5000 + "}" * 5000, r"model\.x: override value .* nested too"),
        ("a." * 5000 + "b=1", r"override key of 5001 parts: .* at most 100 levels"),
    ],
    ids=["list", "mapping", "key"],
)
def test_deeply_nested_overrides_are_a_clear_error(override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        casml.load_config(SMOKE, [override])


# --------------------------------------------------------------------------- item 11
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize("label", ["..", ".", ".hidden"])
def test_labels_that_name_folders_cannot_climb(label: str) -> None:
    import yaml

    compare = CONFIGS / "compare" / "pendulum.yaml"
    n_models = len(yaml.safe_load(compare.read_text())["experiment"]["models"])
    labels = ", ".join([f"'{label}'", *(f"m{i}" for i in range(1, n_models))])
    with pytest.raises(ConfigError, match=r"experiment\.labels: labels are .* starting with"):
        casml.load_config(compare, [f"experiment.labels=[{labels}]"])
    with pytest.raises(ConfigError, match=r"experiment\.planners\[0\]\.label"):
        casml.load_config(
            CONFIGS / "planning" / "pendulum.yaml", [f"experiment.planners.0.label='{label}'"]
        )


def _pendulum_run(tmp_path: Path, out: Path) -> Path:
    path = tmp_path / "run.yaml"
    path.write_text(
        textwrap.dedent(
            f"""\
            experiment: {{kind: approximation, n_instances: 2, n_train: 5}}
            backend: {{name: gymnasium, id: Pendulum-v1}}
            policies: {{policy: {{kind: uniform, n_steps: 50, seed: 0}}}}
            model: {{retrieval: {{name: knn, k: 3}}}}
            executor: {{backend: sequential}}
            logging: {{progress: false, rerun: {{enabled: true, path: rerun/run.rrd}}}}
            seed: 0
            output: {out}
            """
        )
    )
    return path


def test_a_link_in_the_output_folder_cannot_move_the_recording_outside(tmp_path) -> None:
    pytest.importorskip("rerun", reason="the Rerun sink needs rerun-sdk")
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / "rerun").symlink_to(elsewhere)
    with pytest.raises(ConfigError, match=r"logging\.rerun\.path: .* outside the output folder"):
        casml.run(casml.load_config(_pendulum_run(tmp_path, out)), overwrite=True)
    assert list(elsewhere.iterdir()) == []


@pytest.fixture
def full_disk(tmp_path: Path):
    """A 64 KiB tmpfs: a real file system that fills up (needs root and mount; else skipped)."""
    import shutil
    import subprocess

    folder = tmp_path / "small"
    folder.mkdir()
    mount = shutil.which("mount")
    done = mount and subprocess.run(
        [mount, "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True
    )
    if not done or done.returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    yield folder
    subprocess.run(["umount", str(folder)], check=True)


def test_a_full_disk_is_reported_as_such_not_as_rerun_s_writer_message(tmp_path, full_disk):
    import errno

    pytest.importorskip("rerun", reason="the Rerun sink needs rerun-sdk")
    config = casml.load_config(_pendulum_run(tmp_path, full_disk / "out"))
    with pytest.raises(OSError) as caught:
        casml.run(config)
    assert caught.value.errno == errno.ENOSPC, caught.value
    assert "File-writer" not in str(caught.value)


# --------------------------------------------------------------------------- items 3, 4, 9
def _npy_header(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    import io

    from numpy.lib import format as npy_format

    buffer = io.BytesIO()
    npy_format.write_array_header_1_0(
        buffer, {"descr": dtype, "fortran_order": False, "shape": shape}
    )
    return buffer.getvalue()


def _rewrite(src: Path, dst: Path, replace: dict[str, tuple[bytes, int]]) -> None:
    """Copy an archive, replacing members by a header plus that many zero bytes (deflated)."""
    import zipfile

    with zipfile.ZipFile(src) as old, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as new:
        for info in old.infolist():
            name = info.filename.removesuffix(".npy")
            if name not in replace:
                new.writestr(info.filename, old.read(info))
                continue
            head, zeros = replace[name]
            with new.open(info.filename, "w", force_zip64=True) as member:
                member.write(head)
                chunk = bytes(8 * 2**20)
                for start in range(0, zeros, len(chunk)):
                    member.write(chunk[: min(len(chunk), zeros - start)])


def _peak_bytes(call) -> tuple[int, BaseException | None]:
    import tracemalloc

    tracemalloc.start()
    try:
        call()
        caught = None
    except Exception as exc:  # the test looks at it
        caught = exc
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, caught


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("model") / "walk.npz"
    casml.CASML.paper(retrieval={"name": "knn", "k": 3}).fit([_walk()]).save(path)
    return path


def _edit_header(src: Path, dst: Path, edit) -> None:
    """Copy a saved model with its JSON header changed by ``edit(header)``."""
    import json

    from casml.learner.model_file import read_header

    header = read_header(src)
    edit(header)
    raw = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    import io

    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, raw)
    data = buffer.getvalue()
    _rewrite(src, dst, {"header": (data, 0)})


BOMB_ROWS = 3_000_000  # x 3 float64: 72 MB of zeros (past the 64 MiB read freely), 70 kB deflated


def test_a_zip_bomb_in_a_model_file_is_refused_before_it_is_read(saved_model, tmp_path) -> None:
    from casml.errors import ModelFileError

    shape = (BOMB_ROWS, 3)
    forged = tmp_path / "forged.npz"  # the header agrees with the bomb: both forged
    _edit_header(
        saved_model, forged, lambda h: h["arrays"]["case_deltas"].update(shape=list(shape))
    )
    bomb = tmp_path / "bomb.npz"
    _rewrite(forged, bomb, {"case_deltas": (_npy_header(shape), BOMB_ROWS * 3 * 8)})
    assert bomb.stat().st_size < 2_000_000
    peak, caught = _peak_bytes(lambda: casml.load_model(bomb))
    assert isinstance(caught, ModelFileError), caught
    assert "case_deltas" in str(caught) and "zip bomb" in str(caught)
    assert peak < 20_000_000, f"{peak:,} bytes allocated before the refusal"
    # the header honest, the member not: refused on the header's shape, before reading
    lying = tmp_path / "lying.npz"
    _rewrite(saved_model, lying, {"case_deltas": (_npy_header(shape), 0)})
    peak, caught = _peak_bytes(lambda: casml.load_model(lying))
    assert isinstance(caught, ModelFileError) and "case_deltas" in str(caught), caught
    assert peak < 20_000_000, f"{peak:,} bytes allocated before the refusal"


def test_a_zip_bomb_in_a_dataset_is_refused_before_it_is_read(tmp_path) -> None:
    from casml import datasets
    from casml.datasets import DatasetError

    path = tmp_path / "data.npz"
    datasets.save(path, [_walk(), _walk()])
    bomb = tmp_path / "bomb.npz"
    _rewrite(path, bomb, {"states": (_npy_header((BOMB_ROWS, 3)), BOMB_ROWS * 3 * 8)})
    peak, caught = _peak_bytes(lambda: datasets.load(bomb))
    assert isinstance(caught, DatasetError), caught
    assert "states" in str(caught)
    assert peak < 20_000_000, f"{peak:,} bytes allocated before the refusal"


def _npy(array: np.ndarray) -> bytes:
    import io

    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, array)
    return buffer.getvalue()


def _space(state_dim: int, action_dim: int) -> dict:
    """A header's ``metadata``: a SpaceInfo's fields, the bounds left out (unbounded)."""
    from casml.learner.protocols import SpaceInfo

    data = SpaceInfo(state_dim, action_dim).to_dict()
    return {k: v for k, v in data.items() if not k.endswith(("_low", "_high"))}


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda h: h.update(state_dim=10**7), "state_dim", "expected 1 to 10,000"),
        (lambda h: h.update(action_dim=10**9), "action_dim", "expected 1 to 10,000"),
        (lambda h: h.update(metadata=[1, 2]), "metadata", "expected null or a JSON object"),
        (lambda h: h.update(metadata={"x": 1}), "metadata", "not a casml.SpaceInfo"),
        (lambda h: h.update(metadata=_space(4, 3)), "metadata", "describes 4-D states"),
        (lambda h: h.update(step_seconds="fast"), "step_seconds", "expected null or a number"),
        (lambda h: h.update(info=[]), "info", "expected a JSON object"),
    ],
    ids=[
        "state_dim",
        "action_dim",
        "metadata-list",
        "metadata-dict",
        "metadata-dims",
        "step",
        "info",
    ],
)
def test_the_whole_model_header_is_checked_on_load(saved_model, tmp_path, edit, field, message):
    from casml.errors import ModelFileError

    bad = tmp_path / "bad.npz"
    _edit_header(saved_model, bad, edit)
    peak, caught = _peak_bytes(lambda: casml.load_model(bad))
    assert isinstance(caught, ModelFileError), caught
    assert f": {field}: {message}" in str(caught), caught
    assert peak < 20_000_000


def test_a_transition_matrix_must_be_stochastic(saved_model, tmp_path) -> None:
    from casml.errors import ModelFileError

    bad = tmp_path / "bad.npz"
    _rewrite(
        saved_model, bad, {"scoring.transmat": (_npy(np.array([[2.0, -1.0], [-1.0, 2.0]])), 0)}
    )
    with pytest.raises(
        ModelFileError, match=r"scoring.*transmat.*probabilities must lie in \[0, 1\]"
    ):
        casml.load_model(bad)


# --------------------------------------------------------------------------- item 5
@pytest.mark.parametrize(
    ("change", "says"),
    [
        (lambda r: r.update(failures="4"), "'failures' is '4': input should be a valid integer"),
        (
            lambda r: r["metrics"].update(action="abc"),
            "'metrics.action' is 'abc': expected a number",
        ),
        (
            lambda r: r["timings"].update(total_s=True),
            "'timings.total_s' is True: expected a number",
        ),
        (lambda r: r.update(n_cases=-3), "'n_cases' is -3: input should be greater than"),
    ],
    ids=["failures", "metric", "timing", "n_cases"],
)
def test_a_forged_record_with_a_recomputed_hash_is_an_unfinished_unit(
    tmp_path, caplog, change, says
):
    import json
    import logging

    from casml.runs.storage import UnitStore
    from casml.utils.hashing import HASHES, record_digest

    store = UnitStore(tmp_path / "out", "abc123", {"seed": 0})
    store.open()
    try:
        record = {
            "unit": "i00",
            "group": "all",
            "complete": True,
            "failures": 0,
            "n_cases": 5,
            "metrics": {"action": 0.1},
            "timings": {"total_s": 1.0},
        }
        store.write("i00", record, {"approximated": np.zeros((3, 2))})
        path = tmp_path / "out" / "units" / "i00.json"
        forged = json.loads(path.read_text())
        change(forged)
        forged[HASHES]["record"] = record_digest(forged)  # anyone can recompute it
        path.write_text(json.dumps(forged))
        with caplog.at_level(logging.WARNING, logger="casml"):
            assert store.load("i00") is None
        assert f"{path} is not a unit record ({says}" in caplog.text, caplog.text
        assert not path.exists()  # discarded: recomputed by the next run
    finally:
        store.close()


# --------------------------------------------------------------------------- item 10 (CSV)
def test_a_csv_with_100k_columns_is_refused_at_its_header(tmp_path) -> None:
    from casml import datasets
    from casml.datasets import DatasetError

    n = 100_000
    path = tmp_path / "wide.csv"
    header = ["episode", "step", *(f"state.s{i}" for i in range(n)), "action.a"]
    rows = [["0", "0", *["0"] * n, "0.1"], ["0", "1", *["0.1"] * n, ""]]
    path.write_text("\n".join(",".join(r) for r in [header, *rows]) + "\n")
    with pytest.raises(DatasetError, match=r"wide\.csv.*line 1.*100,000 state columns.*10,000"):
        datasets.load(path)


def test_a_csv_value_beyond_the_magnitude_bound_names_file_and_line(tmp_path) -> None:
    from casml import datasets
    from casml.datasets import DatasetError

    path = tmp_path / "huge.csv"
    path.write_text("episode,step,state.x,action.a\n0,0,0.0,0.1\n0,1,1e300,\n")
    with pytest.raises(DatasetError, match=r"huge\.csv.*line 3.*'1e300'.*magnitudes up to 1e\+150"):
        datasets.load(path)


# --------------------------------------------------------------------------- item 11 (temporaries)
def test_temporaries_of_a_killed_writer_are_removed_by_the_next_write(tmp_path) -> None:
    import os
    import signal
    import subprocess
    import time

    from casml.utils.files import STALE_UNOWNED_SECONDS, atomic_write_bytes

    target = tmp_path / "arm.npz"
    killed = subprocess.run(  # a writer killed between its temporary file and the rename
        [
            sys.executable,
            "-c",
            "import os, signal, sys; from pathlib import Path; from casml.utils import files; "
            "fd, tmp = files._temporary(Path(sys.argv[1])); os.write(fd, b'half'); "
            "print(tmp, flush=True); os.kill(os.getpid(), signal.SIGKILL)",
            str(target),
        ],
        capture_output=True,
        text=True,
    )
    assert killed.returncode == -signal.SIGKILL
    left = Path(killed.stdout.strip())
    assert left.exists() and left.name.startswith(".arm.npz.casml-tmp-")
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        host = left.name.split("-")[3]  # this host's tag, as the killed writer wrote it
        writing = tmp_path / f".arm.npz.casml-tmp-{live.pid}-{host}-abc"
        writing.write_bytes(b"a live writer's")
        old = tmp_path / ".arm.npz.casml-tmp-k3j2h1"  # an older casml's: no writer named
        old.write_bytes(b"old")
        past = time.time() - STALE_UNOWNED_SECONDS - 60
        os.utime(old, (past, past))
        recent = tmp_path / ".arm.npz.casml-tmp-q9w8e7"
        recent.write_bytes(b"recent")
        mine = tmp_path / ".other.npz.casml-tmp-1-00000000-x"  # another file's: not touched
        mine.write_bytes(b"other")
        atomic_write_bytes(target, b"model")
        assert target.read_bytes() == b"model"
        assert not left.exists() and not old.exists()
        assert writing.exists() and recent.exists() and mine.exists()
        assert sorted(p.name for p in tmp_path.iterdir() if "casml-tmp" in p.name) == sorted(
            [writing.name, recent.name, mine.name]
        )
    finally:
        live.kill()
        live.wait()


def test_a_write_error_names_the_file(tmp_path, full_disk) -> None:
    import errno

    from casml.utils.files import atomic_write_bytes

    target = full_disk / "model.npz"
    with pytest.raises(OSError) as caught:
        atomic_write_bytes(target, bytes(200_000))
    assert caught.value.errno == errno.ENOSPC and caught.value.filename == str(target)
    assert not [p for p in full_disk.iterdir() if "casml-tmp" in p.name]


@pytest.mark.parametrize("unit", ["../escape", "a/../../escape", "a//b", "./i00"])
def test_the_unit_store_keeps_every_unit_inside_units(tmp_path, unit: str) -> None:
    from casml.errors import CasmlError
    from casml.runs.storage import UnitStore

    store = UnitStore(tmp_path / "out", "abc123", {"seed": 0})
    store.open()
    try:
        record = {"unit": unit, "group": "g", "complete": True, "metrics": None, "timings": {}}
        with pytest.raises(CasmlError, match=r"unit id .* plain name"):
            store.write(unit, record, {"a": np.zeros(2)})
    finally:
        store.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_the_security_docs_examples_run_and_the_readme_links_them() -> None:
    import contextlib
    import io
    import re

    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "security.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks
    out = io.StringIO()
    with contextlib.chdir(root), contextlib.redirect_stdout(out):
        for i, code in enumerate(blocks):
            exec(compile(code, f"docs/security.md:block{i}", "exec"), {})  # our own docs
    assert out.getvalue().startswith("header - no 'header' array")
    assert "(docs/security.md)" in (root / "README.md").read_text(encoding="utf-8")
