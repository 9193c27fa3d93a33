"""The run's output folder (issue 12): one run at a time, checked units, signals, bounds.

Every test here failed before its fix: two runs into one folder were both
accepted, an edited or damaged unit was used or aborted the run, SIGTERM left
loky workers behind, ``logging.rerun.path`` could leave the folder, a foreign
folder was overwritten, and counts had no upper bound.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

import casml
from casml.errors import CasmlError, ConfigError
from casml.hooks.manager import PluginManager
from casml.runs.lock import LOCK_NAME, FolderLock
from casml.runs.runner import run
from casml.runs.storage import UnitStore

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "smoke.yaml"


def paths_of(exc: ConfigError) -> list[str]:
    return [issue.path for issue in exc.errors]


def tiny_config(seed: int, **changes: Any) -> dict[str, Any]:
    """Three model instances of a 20-step random policy (tests/test_runner.py's tiny config)."""
    config: dict[str, Any] = {
        "experiment": {"kind": "approximation", "n_instances": 3, "n_train": 8, "max_attempts": 4},
        "backend": {"name": "mujoco"},
        "policies": {"policy": {"kind": "random", "n_steps": 20, "seed": 3}},
        "model": {"retrieval": {"name": "radius", "radius": 0.002}},
        "logging": {"rerun": {"enabled": False}, "progress": False},
        "executor": {"backend": "sequential", "n_jobs": 1},
        "figure_formats": [],  # what a folder holds is checked here; figures: test_replot
        "seed": seed,
    }
    for dotted, value in changes.items():
        *path, last = dotted.split("__")
        node = config
        for key in path:
            node = node.setdefault(key, {})
        node[last] = value
    return config


class Messages(logging.Handler):
    """The records of the ``casml`` logger (attached to it, whatever propagates to root)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def warnings(self) -> list[str]:
        return [r.getMessage() for r in self.records if r.levelno >= logging.WARNING]


@pytest.fixture
def messages() -> Iterator[Messages]:
    handler = Messages()
    logger = logging.getLogger("casml")
    logger.addHandler(handler)
    try:
        yield handler
    finally:
        logger.removeHandler(handler)


def wait_for(condition: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


# -- item 5: the recording stays inside the output folder --------------------------------------


@pytest.mark.parametrize(
    ("path", "says"),
    [
        ("/tmp/elsewhere.rrd", "an absolute path"),
        ("../sibling.rrd", "'..'"),
        ("rec/../../up.rrd", "'..'"),
        ("~/home.rrd", "home folder"),
        ("C:\\\\runs\\\\x.rrd", "an absolute path"),
        ("run.json", "ending in .rrd"),
        ("units/i00.json", "ending in .rrd"),
    ],
)
def test_a_recording_path_outside_the_folder_is_a_config_error(path: str, says: str) -> None:
    with pytest.raises(ConfigError) as info:
        casml.load_config(SMOKE, overrides=[f"logging.rerun.path={path}"])
    assert paths_of(info.value) == ["logging.rerun.path"]
    message = str(info.value)
    assert "inside the run's output folder" in message or "ending in .rrd" in message
    assert says in message


@pytest.mark.parametrize("path", ["recording.rrd", "rerun/run.rrd", "a/./b.rrd"])
def test_a_recording_path_inside_the_folder_is_fine(path: str) -> None:
    config = casml.load_config(SMOKE, overrides=[f"logging.rerun.path={path}"])
    assert config.logging.rerun.path == path


# -- item 7: counts have upper bounds ---------------------------------------------------------


def random_policy(n_steps: Any) -> str:
    return f"policies.policy={{kind: random, seed: 1, n_steps: {n_steps}}}"


@pytest.mark.parametrize("n_steps", [1_000_001, 100_000_000_000])
def test_a_random_policy_has_at_most_a_million_steps(n_steps: int) -> None:
    with pytest.raises(ConfigError) as info:
        casml.load_config(SMOKE, overrides=[random_policy(n_steps)])
    assert paths_of(info.value) == ["policies.policy.n_steps"]
    assert "less than or equal to 1000000" in str(info.value)
    config = casml.load_config(SMOKE, overrides=[random_policy(1_000_000)])
    assert config.policies.policy.n_steps == 1_000_000


def test_n_jobs_has_an_upper_bound() -> None:
    with pytest.raises(ConfigError) as info:
        casml.load_config(SMOKE, overrides=["executor.n_jobs=100000"])
    assert paths_of(info.value) == ["executor.n_jobs"]
    assert casml.load_config(SMOKE, overrides=["executor.n_jobs=1024"]).executor.n_jobs == 1024


def test_the_planned_size_is_checked_before_any_work(tmp_path: Path, seed: int) -> None:
    # each count is within its own bound, their product is not: 100,000 units x 100,014
    # trajectories x 1,000,001 states x 3 x 8 bytes (about 218 PiB)
    config = tiny_config(
        seed,
        experiment__n_instances=100_000,
        experiment__n_train=100_000,
        experiment__n_reference=10,
    )
    config["policies"]["policy"]["n_steps"] = 1_000_000
    out = tmp_path / "out"
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as info:
        run(config, output_dir=out)
    assert time.perf_counter() - t0 < 5  # before the plan makes a million actions
    assert paths_of(info.value) == ["experiment"]
    message = str(info.value)
    for name in (
        "experiment.n_instances",
        "experiment.n_train",
        "experiment.n_reference",
        "experiment.max_attempts",
        "policies.policy.n_steps",
        "state_dim 3",
        "PiB",
        "32.0 GiB",
    ):
        assert name in message, name
    assert not out.exists()


def test_planned_bytes_counts_units_trajectories_states_and_dimensions() -> None:
    from casml.runs.plan_size import planned_bytes

    config = tiny_config(0, experiment__n_reference=5)
    total, formula = planned_bytes(config, 3, state_dim=3)
    assert total == 3 * (8 + 5 + 4) * 21 * 3 * 8
    assert "experiment.n_train 8 + experiment.n_reference 5 + experiment.max_attempts 4" in formula
    # a scripted or file policy counts by its actions; an unknown state_dim as 1
    config["policies"]["policy"] = {"kind": "scripted", "name": "reach_forward"}
    total, formula = planned_bytes(config, 2, [np.zeros((99, 3))])
    assert total == 2 * 17 * 100 * 1 * 8 and "the policies' actions" in formula
    # before the plan, units are counted from the config: instances x radii
    config["experiment"].update(kind="radius_sweep", radii=[0.001, 0.002, 0.003])
    total, formula = planned_bytes(config, inputs=[np.zeros((99, 3))])
    assert total == 3 * 3 * 17 * 100 * 8
    assert "experiment.n_instances × experiment.radii" in formula


# -- item 1: one run at a time in a folder -----------------------------------------------------

HOLDER = r"""
import json, sys, time
from pathlib import Path
import casml
from casml.hooks.manager import PluginManager

config, out, gate = json.loads(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])

class Hold:
    @casml.hookimpl
    def casml_unit_finished(self, unit, record):
        (gate / "holding").write_text("x")
        deadline = time.monotonic() + 120
        while not (gate / "release").exists() and time.monotonic() < deadline:
            time.sleep(0.02)

manager = PluginManager(load_entrypoints=False)
manager.register(Hold(), "hold")
result = casml.run(config, output_dir=out, quiet=True, plugin_manager=manager)
print(json.dumps({"n_computed": result.n_computed}))
"""


@pytest.mark.slow
def test_a_second_process_is_refused_while_a_run_holds_the_folder(
    tmp_path: Path, seed: int
) -> None:
    out, gate = tmp_path / "out", tmp_path / "gate"
    gate.mkdir()
    first = tiny_config(seed, logging__rerun__enabled=True)
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, json.dumps(first), str(out), str(gate)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(lambda: (gate / "holding").exists(), 120, "the first run's first unit")
        partial = list(out.glob(".recording.rrd.casml-tmp-*"))
        assert partial, "the first run records to a temporary file while it works"
        other = tiny_config(seed + 1)  # another config: its start-up would delete the first's
        for config in (other, first):
            with pytest.raises(CasmlError) as info:
                run(config, output_dir=out)
            message = str(info.value)
            assert str(out) in message and f"process {holder.pid}" in message
            assert "in use by another casml run" in message
        assert all(p.exists() for p in partial), "the refused run touched the first's files"
        (gate / "release").write_text("x")
        stdout, stderr = holder.communicate(timeout=120)
    finally:
        (gate / "release").write_text("x")
        if holder.poll() is None:
            holder.kill()
            holder.wait()
    assert holder.returncode == 0, stderr
    assert json.loads(stdout.splitlines()[-1]) == {"n_computed": 3}
    assert (out / "recording.rrd").is_file()
    assert (out / LOCK_NAME).read_text() == ""  # released: emptied, never deleted
    again = run(first, output_dir=out)  # the folder's own config resumes it: all there
    assert again.n_computed == 0


def test_a_second_thread_is_refused_while_a_run_holds_the_folder(tmp_path: Path, seed: int) -> None:
    holding, release = threading.Event(), threading.Event()
    outcome: dict[str, Any] = {}

    class Hold:
        @casml.hookimpl
        def casml_unit_finished(self, unit: str, record: dict[str, Any]) -> None:
            holding.set()
            release.wait(60)

    def first() -> None:
        manager = PluginManager(load_entrypoints=False)
        manager.register(Hold(), "hold")
        try:
            outcome["result"] = run(tiny_config(seed), output_dir=tmp_path, plugin_manager=manager)
        except BaseException as exc:  # reported by the assertion below
            outcome["error"] = exc

    thread = threading.Thread(target=first)
    thread.start()
    try:
        assert holding.wait(60)
        with pytest.raises(CasmlError, match=r"in use by another casml run \(process \d+ \(this"):
            run(tiny_config(seed + 1), output_dir=tmp_path)
    finally:
        release.set()
        thread.join(60)
    assert "error" not in outcome, outcome.get("error")
    assert outcome["result"].n_computed == 3


def test_the_lock_is_released_when_a_run_fails(tmp_path: Path, seed: int) -> None:
    class Fail:
        @casml.hookimpl
        def casml_unit_finished(self, unit: str, record: dict[str, Any]) -> None:
            raise RuntimeError("observer failed")

    manager = PluginManager(load_entrypoints=False)
    manager.register(Fail(), "fail")
    with pytest.raises(Exception, match="observer failed"):
        run(tiny_config(seed), output_dir=tmp_path, plugin_manager=manager)
    with FolderLock(tmp_path) as lock:  # free again
        assert lock.held
        with pytest.raises(CasmlError, match="this process"):
            FolderLock(tmp_path).acquire()
    assert run(tiny_config(seed), output_dir=tmp_path).n_computed == 2  # one unit was kept


def test_run_json_is_created_exclusively(tmp_path: Path) -> None:
    store = UnitStore(tmp_path, "0123456789abcdef", {"seed": 0})
    store.open()
    try:
        manifest = json.loads((tmp_path / "run.json").read_text())
    finally:
        store.close()
    assert manifest["format"] == "casml-run" and manifest["format_version"] == 1
    assert manifest["config_hash"] == "0123456789abcdef"
    from casml.utils.files import create_json

    with pytest.raises(FileExistsError):
        create_json(tmp_path / "run.json", {"config_hash": "other"})
    assert json.loads((tmp_path / "run.json").read_text()) == manifest
    assert not [p for p in tmp_path.iterdir() if "casml-tmp" in p.name]


# -- items 2 and 3: a unit's files are checked before they are trusted --------------------------


@pytest.fixture(scope="module")
def finished_once(tmp_path_factory: pytest.TempPathFactory, seed: int) -> dict[str, Any]:
    """One finished tiny run of the module (read only: :func:`finished` copies it)."""
    out = tmp_path_factory.mktemp("finished") / "out"
    config = tiny_config(seed)
    result = run(config, output_dir=out)
    records = {u: json.loads((out / "units" / f"{u}.json").read_text()) for u in UNITS}
    return {"out": out, "config": config, "result": result, "records": records}


@pytest.fixture
def finished(finished_once: dict[str, Any], tmp_path: Path) -> dict[str, Any]:
    """A finished tiny run: its folder (this test's copy, to damage), config and unit records."""
    out = tmp_path / "out"
    shutil.copytree(finished_once["out"], out)
    return {**finished_once, "out": out}


UNITS = ("i00", "i01", "i02")


def resumed(finished: dict[str, Any], messages: Messages, n: int, *names: str) -> Any:
    """Run again: ``n`` units recomputed, each warning naming one of ``names``."""
    out = finished["out"]
    again = run(finished["config"], output_dir=out)
    assert again.n_computed == n
    assert again.metrics == finished["result"].metrics  # the recomputed units are the same
    found = messages.warnings()
    assert len(found) == len(names), found
    for name, message in zip(names, found, strict=True):
        assert str(out / "units" / name) in message and "recomputing it" in message, message
    for unit in UNITS:  # whole again, and trusted by the next run
        assert UnitStore(out, again_hash(out), {}).load(unit) is not None
    return again


def again_hash(out: Path) -> str:
    return json.loads((out / "run.json").read_text())["config_hash"]


def test_an_edited_number_in_a_record_is_recomputed(finished: dict, messages: Messages) -> None:
    path = finished["out"] / "units" / "i01.json"
    record = json.loads(path.read_text())
    record["metrics"]["position"] *= 0.5  # a "better" result, edited in
    path.write_text(json.dumps(record, indent=2))
    resumed(finished, messages, 1, "i01.json")
    assert "was changed after it was written" in messages.warnings()[0]
    assert json.loads(path.read_text())["metrics"] == finished["records"]["i01"]["metrics"]


def test_another_units_npz_copied_over_is_recomputed(finished: dict, messages: Messages) -> None:
    units = finished["out"] / "units"
    shutil.copy(units / "i00.npz", units / "i01.npz")
    resumed(finished, messages, 1, "i01.npz")
    assert "does not hold the arrays its record was written with" in messages.warnings()[0]


def test_another_units_record_copied_over_is_recomputed(finished: dict, messages: Messages) -> None:
    units = finished["out"] / "units"
    shutil.copy(units / "i00.json", units / "i02.json")
    shutil.copy(units / "i00.npz", units / "i02.npz")
    resumed(finished, messages, 1, "i02.json")
    assert "holds the record of unit 'i00', not of 'i02'" in messages.warnings()[0]


def test_a_record_without_hashes_is_recomputed(finished: dict, messages: Messages) -> None:
    path = finished["out"] / "units" / "i00.json"
    record = json.loads(path.read_text())
    del record["hashes"]  # as casml wrote them before
    path.write_text(json.dumps(record))
    resumed(finished, messages, 1, "i00.json")
    assert "has no content hashes" in messages.warnings()[0]


def discarded(finished: dict[str, Any], messages: Messages, unit: str, name: str) -> str:
    """The store refuses ``unit``: None, its files deleted, one warning naming ``name``."""
    out = finished["out"]
    assert UnitStore(out, again_hash(out), {}).load(unit) is None
    assert not (out / "units" / f"{unit}.json").exists()
    assert not (out / "units" / f"{unit}.npz").exists()
    (warning,) = messages.warnings()
    assert str(out / "units" / name) in warning and "recomputing it" in warning, warning
    return warning


# Each damage is checked where it is caught, the unit store, in the fast lane; the whole
# resumed run (the unit recomputed to the same metrics, the folder trusted again) once there
# and for every damage in the slow lane: those runs differ only in the file damaged.
DAMAGED_NPZ = [
    (b"", "File is not a zip file"),
    (b"PK\x03\x04 not really a zip archive", "BadZipFile"),
    ("truncate", "damaged"),
    (b"garbage, neither zip nor npy", "File is not a zip file"),
    ("pickle", "numpy would have to unpickle it"),
]


def damage_npz(path: Path, damage: Any) -> None:
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "pickle":
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        arrays["approximated"] = np.array([{"a": 1}, None], dtype=object)
        np.savez(path, **arrays)
    else:
        path.write_bytes(damage)


def first_fast_rest_slow(cases: list[tuple[Any, str]]) -> list[Any]:
    return [cases[0], *(pytest.param(*case, marks=pytest.mark.slow) for case in cases[1:])]


@pytest.mark.parametrize(("damage", "says"), DAMAGED_NPZ)
def test_a_damaged_npz_is_discarded(
    finished: dict, messages: Messages, damage: Any, says: str
) -> None:
    damage_npz(finished["out"] / "units" / "i02.npz", damage)
    warning = discarded(finished, messages, "i02", "i02.npz")
    assert says in warning and "allow_pickle" not in warning, warning


@pytest.mark.parametrize(("damage", "says"), first_fast_rest_slow(DAMAGED_NPZ))
def test_a_damaged_npz_is_recomputed(
    finished: dict, messages: Messages, damage: Any, says: str
) -> None:
    damage_npz(finished["out"] / "units" / "i02.npz", damage)
    resumed(finished, messages, 1, "i02.npz")
    warning = messages.warnings()[0]
    assert says in warning and "allow_pickle" not in warning, warning


WRONG_RECORDS = [
    ("{", "is not readable JSON"),
    ("[1, 2, 3]", "a JSON list, not an object"),
    ('{"unit": "i01"}', "no 'group'"),
    ("metrics", "'metrics' is 'oops', expected dict or null"),
    ("complete", "'complete' is 'yes', expected bool"),
]


def write_wrong_record(finished: dict[str, Any], content: str) -> None:
    if content == "metrics":
        content = json.dumps({**finished["records"]["i01"], "metrics": "oops"})
    elif content == "complete":
        content = json.dumps({**finished["records"]["i01"], "complete": "yes"})
    (finished["out"] / "units" / "i01.json").write_text(content)


@pytest.mark.parametrize(("content", "says"), WRONG_RECORDS)
def test_a_record_of_the_wrong_structure_is_discarded(
    finished: dict, messages: Messages, content: str, says: str
) -> None:
    write_wrong_record(finished, content)
    assert says in discarded(finished, messages, "i01", "i01.json")  # not a bare TypeError


@pytest.mark.parametrize(("content", "says"), first_fast_rest_slow(WRONG_RECORDS))
def test_a_record_of_the_wrong_structure_is_recomputed(
    finished: dict, messages: Messages, content: str, says: str
) -> None:
    write_wrong_record(finished, content)
    resumed(finished, messages, 1, "i01.json")  # not a bare TypeError or KeyError
    assert says in messages.warnings()[0]


def test_a_missing_npz_is_recomputed(finished: dict, messages: Messages) -> None:
    (finished["out"] / "units" / "i00.npz").unlink()
    resumed(finished, messages, 1, "i00.npz")
    assert "is missing" in messages.warnings()[0]


def test_a_unit_killed_before_its_record_is_recomputed_quietly(
    finished: dict, messages: Messages
) -> None:
    (finished["out"] / "units" / "i01.json").unlink()  # killed between .npz and .json
    resumed(finished, messages, 1)


# -- item 6: a folder casml did not make is not overwritten -----------------------------------


def test_a_folder_of_the_users_files_is_refused(tmp_path: Path, seed: int) -> None:
    (tmp_path / "results.json").write_text('{"mine": true}')
    (tmp_path / "approximation.csv").write_text("my,own\n")
    with pytest.raises(CasmlError) as info:
        run(tiny_config(seed), output_dir=tmp_path)
    message = str(info.value)
    assert str(tmp_path) in message and "not a casml run folder" in message
    assert "--overwrite" in message and "overwrite=True" in message and "--out" in message
    assert (tmp_path / "results.json").read_text() == '{"mine": true}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["approximation.csv", "results.json"]


def test_a_foreign_run_json_is_refused(tmp_path: Path, seed: int) -> None:
    (tmp_path / "run.json").write_text('{"name": "my own run"}')
    with pytest.raises(CasmlError, match="is not a casml manifest"):
        run(tiny_config(seed), output_dir=tmp_path)
    assert (tmp_path / "run.json").read_text() == '{"name": "my own run"}'


def test_overwrite_writes_into_a_foreign_folder(
    tmp_path: Path, seed: int, messages: Messages
) -> None:
    (tmp_path / "results.json").write_text('{"mine": true}')
    (tmp_path / "notes.txt").write_text("kept")
    result = run(tiny_config(seed), output_dir=tmp_path, overwrite=True)
    assert result.n_computed == 3
    assert "mine" not in json.loads((tmp_path / "results.json").read_text())
    assert (tmp_path / "notes.txt").read_text() == "kept"
    assert any("overwrite=True" in m for m in messages.warnings())
    # a casml run folder from now on: no flag needed to resume it
    assert run(tiny_config(seed), output_dir=tmp_path).n_computed == 0


def test_an_empty_or_missing_folder_and_a_casml_folder_need_no_flag(
    tmp_path: Path, seed: int
) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run(tiny_config(seed), output_dir=empty).n_computed == 3
    assert run(tiny_config(seed), output_dir=empty).n_computed == 0
    assert run(tiny_config(seed), output_dir=tmp_path / "new" / "folder").n_computed == 3
    # a manifest of a newer casml is refused, naming the file
    manifest = json.loads((empty / "run.json").read_text())
    (empty / "run.json").write_text(json.dumps({**manifest, "format_version": 99}))
    with pytest.raises(CasmlError, match=r"run\.json has format version 99"):
        run(tiny_config(seed), output_dir=empty)


# -- item 4: SIGTERM is an interrupt, and no worker outlives the run --------------------------


def group_members(pgid: int) -> list[int]:
    """PIDs of the live processes of process group ``pgid`` (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...: comm may hold spaces, so split after its ")"
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            found.append(int(entry.name))
    return found


def start_loky_run(tmp_path: Path, seed: int) -> tuple[subprocess.Popen, Path, dict[str, Any]]:
    """``casml run`` of 8 units of about a second each on 2 loky workers, in its own group."""
    config = tiny_config(
        seed,
        experiment__n_instances=8,
        experiment__n_train=40,
        executor__backend="loky",
        executor__n_jobs=2,
        logging__rerun__enabled=True,
    )
    config["policies"]["policy"]["n_steps"] = 200
    path, out = tmp_path / "run.yaml", tmp_path / "out"
    path.write_text(yaml.safe_dump(config))
    command = "from casml.runs.cli import main; raise SystemExit(main())"
    process = subprocess.Popen(
        [sys.executable, "-c", command, "run", str(path), "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the workers' too
    )
    return process, out, config


def kept_units(out: Path) -> list[str]:
    return sorted(p.stem for p in (out / "units").glob("i*.json"))


def stop_in_flight(process: subprocess.Popen, out: Path, signum: int) -> str:
    """Wait for the first finished unit (others are in flight), send ``signum``, wait."""
    try:
        wait_for(lambda: kept_units(out) or process.poll() is not None, 180, "a finished unit")
        assert process.poll() is None, process.communicate()
        assert len(group_members(process.pid)) >= 3, "the run and its two workers"
        os.kill(process.pid, signum)
        _, stderr = process.communicate(timeout=60)
        # the workers follow their parent within a second or so
        wait_for(lambda: not group_members(process.pid), 20, "the workers to end")
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        for pid in group_members(process.pid):  # only this test's own processes
            os.kill(pid, signal.SIGKILL)
    return stderr


def check_resumable(out: Path, config: dict[str, Any], kept: list[str]) -> None:
    assert kept and len(kept) < 8, kept
    before = {u: json.loads((out / "units" / f"{u}.json").read_text()) for u in kept}
    resumed = run(
        {**config, "executor": {"backend": "sequential", "n_jobs": 1}}, output_dir=out, quiet=True
    )
    assert resumed.n_units == 8 and resumed.n_computed == 8 - len(kept)
    for unit, record in before.items():  # kept, not recomputed
        assert json.loads((out / "units" / f"{unit}.json").read_text()) == record
    assert not list(out.rglob(".*casml-tmp-*"))


@pytest.mark.slow
def test_sigterm_stops_a_run_cleanly_and_leaves_no_worker(tmp_path: Path, seed: int) -> None:
    process, out, config = start_loky_run(tmp_path, seed)
    stderr = stop_in_flight(process, out, signal.SIGTERM)
    # handled like Ctrl-C: KeyboardInterrupt, the run's clean-up, exit 130
    assert process.returncode == 130, stderr
    assert "interrupted" in stderr
    assert (out / LOCK_NAME).read_text() == ""  # released by the clean-up
    assert not list(out.glob(".recording.rrd.casml-tmp-*"))  # the partial recording dropped
    assert not (out / "results.json").exists()
    check_resumable(out, config, kept_units(out))


@pytest.mark.slow
def test_sigkill_of_the_run_leaves_no_worker_and_no_lock(tmp_path: Path, seed: int) -> None:
    process, out, config = start_loky_run(tmp_path, seed)
    stop_in_flight(process, out, signal.SIGKILL)
    assert process.returncode == -signal.SIGKILL
    check_resumable(out, config, kept_units(out))  # the kernel dropped the lock


def test_the_sigterm_handler_is_restored_after_a_run(tmp_path: Path, seed: int) -> None:
    seen: list[Any] = []

    class Look:
        @casml.hookimpl
        def casml_run_start(self) -> None:
            seen.append(signal.getsignal(signal.SIGTERM))

    def mine(signum: int, frame: Any) -> None:
        raise AssertionError("not during the test")

    previous = signal.signal(signal.SIGTERM, mine)
    try:
        manager = PluginManager(load_entrypoints=False)
        manager.register(Look(), "look")
        run(tiny_config(seed), output_dir=tmp_path, plugin_manager=manager)
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert seen and seen[0] is not mine  # casml's, during the run


def test_a_sigterm_during_a_run_raises_keyboard_interrupt_and_keeps_units(
    tmp_path: Path, seed: int
) -> None:
    class Term:
        @casml.hookimpl
        def casml_unit_finished(self, unit: str) -> None:
            if unit == "i01":
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)  # delivered here, in the main thread

    manager = PluginManager(load_entrypoints=False)
    manager.register(Term(), "term")
    with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
        run(tiny_config(seed), output_dir=tmp_path, plugin_manager=manager)
    assert kept_units(tmp_path) == ["i00", "i01"]
    assert run(tiny_config(seed), output_dir=tmp_path).n_computed == 1
