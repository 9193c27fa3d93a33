"""``casml fit``, ``casml sample``, ``casml inspect`` and docs/own-robot.md (issue 9, part 4).

The five commands of docs/own-robot.md run exactly as written, in a temporary
folder, and print what the page shows; the Gymnasium config of the page
fits and samples; every bad input exits 2 with a message naming it.
"""

from __future__ import annotations

import json
import os
import re
import shlex
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import casml
from casml import datasets
from casml.learner.model_file import read_header
from casml.runs.cli.app import main

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "own-robot.md"
NAO_DATA = ROOT / "configs" / "dataset" / "nao_arm.npz"
SEED = int(os.environ.get("CASML_TEST_SEED", "0"))  # the suite's seed (conftest prints it)

TINY = """\
experiment: {kind: approximation, n_instances: 2, n_train: 3, max_attempts: 3}
policies: {policy: {kind: random, n_steps: 12, seed: 0}}
model: {retrieval: {name: knn, k: 5}}
logging: {rerun: {enabled: false}, progress: false}
executor: {backend: sequential, n_jobs: 1}
"""


@pytest.fixture(autouse=True)
def builtins_only(monkeypatch):
    """Every command with the built-ins only (each command builds its own manager)."""
    monkeypatch.setenv("CASML_DISABLE_PLUGINS", "1")


def cli(capsys: Any, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


# --------------------------------------------------------------------------- the page
def section(title: str) -> str:
    text = DOC.read_text(encoding="utf-8")
    start = text.index(f"## {title}")
    end = text.find("\n## ", start + 1)
    return text[start : end if end >= 0 else None]


def blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"^ *```{language}\n(.*?)^ *```", text, flags=re.S | re.M)


def console(text: str) -> list[tuple[str, list[str]]]:
    """``(command, expected output lines)`` of every ``$ `` line of the console blocks."""
    commands: list[tuple[str, list[str]]] = []
    for block in blocks(text, "console"):
        for line in block.splitlines():
            if line.startswith("$ "):
                commands.append((line[2:], []))
            else:
                commands[-1][1].append(line)
    return commands


def normalised(line: str) -> str:
    return re.sub(r"learned in [0-9.]+ s", "learned in ... s", line.rstrip())


def assert_prints(expected: list[str], out: str) -> None:
    """Each shown line (``...`` skips any) appears in the output, in order."""
    actual = [normalised(line) for line in out.splitlines()]
    at = 0
    for line in expected:
        if line.strip() == "...":
            continue
        want = normalised(line)
        assert want in actual[at:], f"{want!r} not printed (after line {at}):\n{out}"
        at = actual.index(want, at) + 1


def run_page_commands(commands: list[tuple[str, list[str]]], capsys: Any) -> None:
    for command, expected in commands:
        argv = shlex.split(command)
        assert argv[0] == "casml", command
        code, out, err = cli(capsys, *argv[1:])
        assert code == 0, (command, err)
        assert_prints(expected, out)


def test_the_five_commands_from_a_csv_to_a_sampled_trajectory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    page = section("From a CSV of recorded motions to a sampled trajectory")
    (model_yaml,) = blocks(page, "yaml")
    (tmp_path / "model.yaml").write_text(model_yaml)
    (snippet,) = blocks(page, "python")
    exec(snippet.replace('"configs/dataset/nao_arm.npz"', repr(str(NAO_DATA))), {})
    commands = console(page)
    assert len(commands) == 5
    run_page_commands(commands, capsys)
    samples = datasets.load("samples.csv")
    plan = casml.policies.load_actions("plan.csv")
    assert len(samples) > 0 and all(np.array_equal(e.actions, plan) for e in samples)
    assert samples.groups.tolist() == [0] * len(samples)
    assert samples.metadata.state_names == ("x", "y", "z")
    assert samples.step_seconds == pytest.approx(0.02)
    # the same command writes the same file
    first = Path("samples.csv").read_bytes()
    assert cli(capsys, *shlex.split(commands[3][0])[1:])[0] == 0
    assert Path("samples.csv").read_bytes() == first


def test_from_a_gymnasium_id_to_a_model_in_one_config(tmp_path, monkeypatch, capsys):
    pytest.importorskip("gymnasium")
    monkeypatch.chdir(tmp_path)
    page = section("From a Gymnasium id to a model in one config")
    (config,) = blocks(page, "yaml")
    (tmp_path / "pendulum.yaml").write_text(config)
    (snippet,) = blocks(page, "python")
    exec(snippet, {})
    commands = console(page)
    assert [c.split()[1] for c, _ in commands] == ["fit", "sample"]
    run_page_commands(commands, capsys)
    header = read_header("pendulum.npz")
    assert header["metadata"]["state_names"] == ["cos_theta", "sin_theta", "theta_dot"]
    assert header["step_seconds"] == pytest.approx(0.05)
    assert header["info"]["backend"]["id"] == "Pendulum-v1"
    assert len(datasets.load("swings.npz")) > 0


# --------------------------------------------------------------------------- casml fit
@pytest.fixture
def data_file(tmp_path) -> Path:
    return datasets.save(tmp_path / "runs.npz", datasets.load(NAO_DATA).subset(range(8)))


def model_yaml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "model.yaml"
    path.write_text(text)
    return path


def test_fit_from_a_data_set(tmp_path, capsys, data_file):
    config = model_yaml(
        tmp_path, "model:\n  preset: paper\n  retrieval: {name: radius, radius: 0.005}\nseed: 3\n"
    )
    out = tmp_path / "m.npz"
    code, printed, _ = cli(
        capsys, "fit", str(data_file), "--config", str(config), "--out", str(out)
    )
    assert code == 0 and printed.startswith(f"{out}: ")
    model = casml.load_model(out)
    assert model.get_config()["retrieval"] == {"name": "radius", "radius": 0.005}
    assert model.random_state == 3
    header = read_header(out)
    assert header["info"]["source"] == "data set" and header["info"]["data"] == str(data_file)
    assert header["info"]["digest"] == datasets.load(data_file).digest()
    assert header["metadata"]["action_is_displacement"] is True
    # the same model as from Python
    data = datasets.load(data_file)
    direct = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.005}, random_state=3)
    direct.fit(data.episodes)
    S = np.concatenate([e.states[:-1] for e in data.episodes])
    A = np.concatenate([e.actions for e in data.episodes])
    assert np.array_equal(direct.successors_batch(S, A).probs, model.successors_batch(S, A).probs)
    # --seed and --set
    code, _, _ = cli(
        capsys,
        *("fit", str(data_file), "--config", str(config), "--out", str(out)),
        *("--seed", "5", "--set", "model.retrieval.radius=0.01", "-q"),
    )
    model = casml.load_model(out)
    assert code == 0 and model.random_state == 5
    assert model.get_config()["retrieval"]["radius"] == 0.01


def test_fit_with_the_default_model_and_a_run_config_as_model_file(tmp_path, capsys, data_file):
    out = tmp_path / "m.npz"
    assert cli(capsys, "fit", str(data_file), "--out", str(out), "-q")[0] == 0
    assert casml.load_model(out).get_config() == casml.CASML().get_config()
    run_config = model_yaml(tmp_path, TINY)  # a run config serves: its model is read
    code, _, err = cli(
        capsys, "fit", str(data_file), "--config", str(run_config), "--out", str(out)
    )
    assert code == 0 and "ignored: executor, experiment, logging, policies" in err
    assert casml.load_model(out).get_config()["retrieval"] == {"name": "knn", "k": 5}


def test_fit_from_a_run_config_is_its_first_units_model(tmp_path, capsys):
    pytest.importorskip("mujoco")
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY + f"seed: {SEED}\n")
    out = tmp_path / "fit.npz"
    code, printed, err = cli(capsys, "fit", str(config), "--out", str(out))
    assert code == 0, err
    assert "sampling the training data of unit i00" in err
    assert "3 episodes (3-D states, 3-D actions)" in printed
    run = casml.run(
        {**casml.load_config(config).model_dump(), "save_models": True},
        output_dir=tmp_path / "run",
        quiet=True,
    )
    unit = run.output_dir / "units" / "i00.npz"
    fitted, kept = casml.load_model(out), casml.load_model(unit)
    for name in ("states", "actions", "deltas"):
        assert np.array_equal(getattr(fitted.case_base, name), getattr(kept.case_base, name))
    assert fitted.random_state == kept.random_state
    one, two = read_header(out), read_header(unit)
    assert {**one, "info": None} == {**two, "info": None}
    assert one["info"]["unit"] == "i00" and one["info"]["source"] == "run config"
    with np.load(out) as a, np.load(unit) as b:
        for name in a.files:
            if name != "header":
                assert np.array_equal(a[name], b["model." + name]), name


def test_fit_refusals(tmp_path, capsys, data_file):
    out = tmp_path / "m.npz"
    code, _, err = cli(capsys, "fit", str(tmp_path / "none.npz"), "--out", str(out))
    assert code == 2 and "none.npz: no such data set file" in err
    bad = tmp_path / "bad.csv"
    bad.write_text("episode,step,state.x\n0,0,1.0\n")
    code, _, err = cli(capsys, "fit", str(bad), "--out", str(out))
    assert code == 2 and err.startswith(f"casml fit: {bad}: ")
    config = model_yaml(tmp_path, "model:\n  retrieval: {name: radius, radius: -1}\n")
    code, _, err = cli(capsys, "fit", str(data_file), "--config", str(config), "--out", str(out))
    assert code == 2 and "model.retrieval.radius (line 2)" in err and str(config) in err
    config = model_yaml(tmp_path, "modle: {}\n")
    code, _, err = cli(capsys, "fit", str(data_file), "--config", str(config), "--out", str(out))
    assert code == 2 and "did you mean 'model'" in err
    config = model_yaml(tmp_path, "model: {name: knn_gaussian, k: 3}\n")  # a baseline saves too
    baseline = tmp_path / "knn.npz"
    code, _, err = cli(
        capsys, "fit", str(data_file), "--config", str(config), "--out", str(baseline)
    )
    assert code == 0 and casml.load_model(baseline).get_params()["k"] == 3
    code, _, err = cli(capsys, "fit", str(data_file), "--set", "model.x=1", "--out", str(out))
    assert code == 2 and "--set: needs --config" in err
    code, _, err = cli(capsys, "fit", "minari:none/none-v0", "--out", str(out))
    assert code == 2 and "never downloads" in err
    assert code == 2 and cli(capsys, "fit", str(data_file))[0] == 2  # --out is required
    dataset_kind = tmp_path / "kind.yaml"
    dataset_kind.write_text(f"experiment: {{kind: dataset, data: {data_file}, n_test: 2}}\n")
    code, _, err = cli(capsys, "fit", str(dataset_kind), "--out", str(out))
    assert code == 2 and f"casml fit {data_file} --config {dataset_kind}" in err
    assert not out.exists()


# --------------------------------------------------------------------------- casml sample
@pytest.fixture
def arm(tmp_path, capsys, data_file) -> Path:
    config = model_yaml(tmp_path, "model:\n  preset: paper\n  retrieval: {name: knn, k: 6}\n")
    out = tmp_path / "arm.npz"
    assert cli(capsys, "fit", str(data_file), "--config", str(config), "--out", str(out))[0] == 0
    return out


def plan(
    tmp_path: Path, actions: np.ndarray | None = None, names: Any = ("dx", "dy", "dz")
) -> Path:
    if actions is None:
        actions = datasets.load(NAO_DATA)[0].actions[:30]
    return casml.policies.save_actions(tmp_path / "plan.csv", actions, names)


def test_sample_writes_seeded_samples_as_a_data_set(tmp_path, capsys, arm):
    actions = plan(tmp_path)
    out = tmp_path / "s.npz"
    code, printed, _ = cli(
        capsys, "sample", str(arm), "--actions", str(actions), "-n", "12", "--out", str(out)
    )
    assert code == 0 and re.match(rf"{re.escape(str(out))}: \d+ of 12 approximations", printed)
    samples = datasets.load(out)
    model = casml.load_model(arm)
    batch = casml.approximate_many(
        model, casml.policies.load_actions(actions), 12, np.random.default_rng(0)
    )
    expected = batch.trajectories()
    assert len(samples) == len(expected)
    assert all(np.array_equal(a.states, b.states) for a, b in zip(samples, expected, strict=True))
    first = out.read_bytes()
    cli(capsys, "sample", str(arm), "--actions", str(actions), "-n", "12", "--out", str(out))
    assert out.read_bytes() == first
    cli(
        capsys,
        *("sample", str(arm), "--actions", str(actions), "-n", "12", "--out", str(out)),
        "--seed",
        "1",
    )
    assert out.read_bytes() != first


def test_sample_writes_lerobot_and_minari_datasets(tmp_path, capsys, arm):
    pytest.importorskip("pyarrow")
    minari = pytest.importorskip("minari")
    actions = plan(tmp_path)
    base = ("sample", str(arm), "--actions", str(actions), "-n", "6")
    code, printed, err = cli(capsys, *base, "--out", str(tmp_path / "nao"), "--format", "lerobot")
    assert code == 0 and printed.startswith(f"{tmp_path / 'nao'}: "), err
    lerobot = datasets.load(f"lerobot:{tmp_path / 'nao'}")
    samples = datasets.load(str(tmp_path / "nao"))
    assert lerobot.step_seconds == 0.02 and lerobot.metadata.state_units == ("m",) * 3
    assert all(np.array_equal(a.states, b.states) for a, b in zip(lerobot, samples, strict=True))
    code, _, err = cli(
        capsys, *base, "--out", "minari:casml/nao/samples-v0", "--minari-root", str(tmp_path)
    )
    assert code == 0, err
    dataset = minari.MinariDataset(tmp_path / "casml/nao/samples-v0" / "data")
    assert dataset.total_episodes == len(lerobot)
    first = next(dataset.iterate_episodes())
    assert np.array_equal(first.observations, lerobot[0].states)
    code, _, err = cli(capsys, *base, "--out", str(tmp_path / "x.npz"), "--format", "csv")
    assert code == 2 and "is not a csv target" in err
    code, _, err = cli(capsys, *base, "--out", str(tmp_path / "x.npz"), "--fps", "10")
    assert code == 2 and "--fps is for a LeRobot dataset" in err
    code, _, err = cli(capsys, *base, "--out", "lerobot:" + str(tmp_path / "nao"))
    assert code == 2 and "--out: " in err and "already exists" in err


def test_sample_refusals(tmp_path, capsys, arm):
    out = tmp_path / "s.npz"
    two = plan(tmp_path, np.zeros((4, 2)), None)
    code, _, err = cli(capsys, "sample", str(arm), "--actions", str(two), "--out", str(out))
    assert code == 2 and "--actions:" in err and str(two) in err
    wrong_names = plan(tmp_path, np.zeros((4, 3)), ("a", "b", "c"))
    code, _, err = cli(capsys, "sample", str(arm), "--actions", str(wrong_names), "--out", str(out))
    assert code == 2 and "dx" in err
    actions = plan(tmp_path)
    truncated = tmp_path / "cut.npz"
    truncated.write_bytes(arm.read_bytes()[:500])
    code, _, err = cli(
        capsys, "sample", str(truncated), "--actions", str(actions), "--out", str(out)
    )
    assert code == 2 and f"{truncated}: file: not a complete .npz archive" in err
    code, _, err = cli(
        capsys, "sample", str(arm), "--actions", str(actions), "-n", "0", "--out", str(out)
    )
    assert code == 2 and "-n must be >= 1" in err
    far = plan(tmp_path, np.full((5, 3), 0.003) * [[1, -1, 1]])
    config = model_yaml(tmp_path, "model:\n  retrieval: {name: radius, radius: 0.000001}\n")
    tiny = tmp_path / "tiny.npz"
    cli(capsys, "fit", str(NAO_DATA), "--config", str(config), "--out", str(tiny), "-q")
    code, _, err = cli(
        capsys, "sample", str(tiny), "--actions", str(far), "-n", "3", "--out", str(out)
    )
    assert code == 1 and "casml sample: failed: none of the 3 approximations" in err
    assert not out.exists()


# --------------------------------------------------------------------------- casml inspect
def test_inspect_a_model(tmp_path, capsys, arm):
    code, printed, _ = cli(capsys, "inspect", str(arm))
    assert code == 0
    header = read_header(arm)
    n_cases = header["state"]["n_cases"]
    assert f"{arm}: casml model (format 1, written by casml {casml.__version__})" in printed
    assert "states   3-D: x [m], y [m], z [m]" in printed
    assert "(displacements)" in printed and f"cases    {n_cases:,} of" in printed
    assert "retrieval  knn (k=6)" in printed and "2 HMM states fitted" in printed
    assert "data bounds (observed states)" in printed
    code, printed, _ = cli(capsys, "inspect", str(arm), "--json")
    report = json.loads(printed)
    assert report["kind"] == "model" and report["n_cases"] == n_cases
    assert report["strategies"]["retrieval"] == {"name": "knn", "k": 6}
    assert report["hmm_states"] == 2 and report["state_dim"] == 3
    assert report["names"]["action"] == ["dx", "dy", "dz"]
    assert report["data_bounds"] == header["state"]["data_bounds"]
    assert report["state_scale"] is None


def test_inspect_a_standardized_model_and_a_data_set(tmp_path, capsys, data_file):
    config = model_yaml(
        tmp_path, "model:\n  retrieval: {name: knn, k: 4, state_scale: standardize}\n"
    )
    out = tmp_path / "m.npz"
    cli(capsys, "fit", str(data_file), "--config", str(config), "--out", str(out), "-q")
    report = json.loads(cli(capsys, "inspect", str(out), "--json")[1])
    assert len(report["state_scale"]) == 3 and report["state_scale_pending"] is False
    assert "(fixed)" in cli(capsys, "inspect", str(out))[1]
    code, printed, _ = cli(capsys, "inspect", str(data_file), "--json")
    report = json.loads(printed)
    assert code == 0 and report["kind"] == "dataset" and report["n_episodes"] == 8
    assert report["metadata"]["state_names"] == ["x", "y", "z"]


def test_inspect_refusals(tmp_path, capsys):
    code, _, err = cli(capsys, "inspect", str(tmp_path / "none.npz"))
    assert code == 2 and "none.npz" in err
    other = tmp_path / "other.npz"
    np.savez(other, weights=np.zeros(3))
    code, _, err = cli(capsys, "inspect", str(other))
    assert code == 2 and "nor is it a saved model" in err


def test_the_new_commands_load_nothing_heavy_for_help(capsys):
    for command in ("fit", "sample", "inspect"):
        assert main([command, "--help"]) == 0
        assert "usage: casml " + command in capsys.readouterr().out


def test_the_readme_shows_the_same_five_commands():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    part = readme[readme.index("## Your own robot") :]
    block = part.split("```sh\n", 1)[1].split("```", 1)[0]
    shown = [line.split("#")[0].strip() for line in block.splitlines() if line.strip()]
    page = console(section("From a CSV of recorded motions to a sampled trajectory"))
    assert shown == [command for command, _ in page]
