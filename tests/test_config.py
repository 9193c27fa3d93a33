"""Run configs: validation messages, YAML lines, overrides, round trips, JSON Schema, docs."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml

import casml
from casml.errors import ConfigError
from casml.plugins.manager import PluginManager
from casml.schemas import build_run_config, json_schema
from casml.schemas.loading import apply_overrides, parse_overrides, validate_config
from casml.schemas.reference import config_reference

ROOT = Path(__file__).resolve().parents[1]

GOOD = """\
experiment:
  kind: approximation
  n_instances: 3
  n_train: 4
backend:
  name: mujoco
policies:
  policy: {kind: random, n_steps: 10, seed: 1}
model:
  retrieval: {name: radius, radius: 0.001}
  reuse: {name: cosine, rho: 0.97}
  retention: {name: casml, tau: 0.005, sigma: 0.001}
  scoring: {name: hmm, n_states: 2}
executor: {backend: sequential, n_jobs: 1}
seed: 3
"""


@pytest.fixture(scope="module")
def manager() -> PluginManager:
    """A plugin manager with the built-ins only."""
    return PluginManager(load_entrypoints=False)


def write(folder: Path, text: str, name: str = "run.yaml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def replace(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new)


def errors_of(path: Path, manager: PluginManager, overrides=None) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        casml.load_config(path, overrides, plugin_manager=manager)
    return info.value


# -- the good config -------------------------------------------------------------------------------


def test_good_config_loads_with_defaults(tmp_path, manager):
    config = casml.load_config(write(tmp_path, GOOD), plugin_manager=manager)
    assert isinstance(config, build_run_config(manager))
    assert config.experiment.kind == "approximation"
    assert config.experiment.max_attempts == 10
    assert config.model.retrieval.radius == 0.001
    assert config.model.scoring.covariance_type == "full"
    assert config.logging.rerun.enabled is True
    assert config.output == str(Path("results") / "run")  # results/<config file stem>


def test_missing_model_and_backend_take_defaults(tmp_path, manager):
    text = "experiment: {kind: approximation}\npolicies: {policy: {kind: scripted, name: lift}}\n"
    config = casml.load_config(write(tmp_path, text), plugin_manager=manager)
    assert config.backend.name == "mujoco"
    assert [
        getattr(config.model, k).name for k in ("retrieval", "reuse", "retention", "scoring")
    ] == [
        "radius",
        "cosine",
        "casml",
        "hmm",
    ]
    # the model section's defaults are the learner's: a CASML built from it has the default config
    assert casml.CASML.from_config(config.model).get_config() == casml.CASML().get_config()


# -- bad configs: each names its field -------------------------------------------------------------

BAD = [
    # id, edit of GOOD (old, new) or full text, overrides, path named, words in the message, line
    (
        "unknown-strategy",
        ("name: radius,", "name: nearest,"),
        None,
        "model.retrieval.name",
        ["unknown retrieval strategy 'nearest'", "'knn'", "'radius'"],
        10,
    ),
    (
        "negative-radius",
        ("radius: 0.001", "radius: -0.001"),
        None,
        "model.retrieval.radius",
        ["greater than 0", "-0.001", "metres"],
        10,
    ),
    (
        "wrong-type",
        ("n_instances: 3", "n_instances: three"),
        None,
        "experiment.n_instances",
        ["valid integer", "'three'"],
        3,
    ),
    (
        "extra-key",
        ("tau: 0.005,", "tau: 0.005, tua: 1,"),
        None,
        "model.retention.tua",
        ["unknown key", "tau", "sigma"],
        12,
    ),
    (
        "missing-section",
        ("policies:\n  policy: {kind: random, n_steps: 10, seed: 1}\n", ""),
        None,
        "policies",
        ["required, but missing"],
        None,
    ),
    (
        "rho-out-of-range",
        ("rho: 0.97", "rho: 1.2"),
        None,
        "model.reuse.rho",
        ["less than or equal to 1", "1.2"],
        11,
    ),
    (
        "unknown-backend",
        ("name: mujoco", "name: gazebo"),
        None,
        "backend.name",
        ["unknown backend 'gazebo'", "'mujoco'", "'pybullet'"],
        6,
    ),
    (
        "bad-override-syntax",
        None,
        ["model.retrieval.radius"],
        "model.retrieval.radius",
        ["no '='", "KEY=VALUE"],
        None,
    ),
    (
        "override-unknown-key",
        None,
        ["model.scoring.n_state=3"],
        "model.scoring.n_state",
        ["unknown key", "did you mean 'n_states'", "set by an override"],
        None,
    ),
    ("override-through-value", None, ["seed.value=3"], "seed", ["not a section"], None),
    (
        "unknown-experiment",
        ("kind: approximation", "kind: approximate"),
        None,
        "experiment.kind",
        ["unknown experiment kind 'approximate'", "'radius_sweep'"],
        2,
    ),
    (
        "unknown-policy-kind",
        ("{kind: random,", "{kind: randm,"),
        None,
        "policies.policy.kind",
        ["unknown policy kind 'randm'"],
        8,
    ),
    (
        "unknown-scripted-policy",
        ("{kind: random, n_steps: 10, seed: 1}", "{kind: scripted, name: fly}"),
        None,
        "policies.policy.name",
        ["unknown scripted policy 'fly'"],
        8,
    ),
    (
        "missing-policy-file",
        ("{kind: random, n_steps: 10, seed: 1}", "{kind: file, path: none.csv}"),
        None,
        "policies.policy.path",
        ["no such file", "none.csv"],
        8,
    ),
    ("negative-seed", ("seed: 3", "seed: -1"), None, "seed", ["greater than or equal to 0"], 15),
    (
        "backend-parameter",
        ("name: mujoco", "name: mujoco\n  servo_noise: -0.1"),
        None,
        "backend.servo_noise",
        ["greater than or equal to 0", "rad"],
        7,
    ),
    (
        "dask-needs-scheduler",
        ("backend: sequential,", "backend: dask,"),
        None,
        "executor.scheduler_address",
        ["required when executor.backend is 'dask'"],
        14,
    ),
    (
        "executor-backend",
        ("backend: sequential,", "backend: threads,"),
        None,
        "executor.backend",
        ["'loky'", "'dask'", "'sequential'"],
        14,
    ),
    (
        "strategy-section-not-mapping",
        ("retrieval: {name: radius, radius: 0.001}", "retrieval: radius"),
        None,
        "model.retrieval",
        ["expected a mapping {name: ..., ...}", "'radius'"],
        10,
    ),
    (
        "strategy-name-not-a-string",
        ("{name: radius, radius: 0.001}", "{name: 5, radius: 0.001}"),
        None,
        "model.retrieval.name",
        ["unknown retrieval strategy 5", "'knn'"],
        10,
    ),
    (
        "empty-radii",
        ("kind: approximation", "kind: radius_sweep\n  radii: []"),
        None,
        "experiment.radii",
        ["at least 1 item"],
        3,
    ),
    (
        "generalization-needs-train",
        ("kind: approximation\n  n_instances: 3\n  n_train: 4", "kind: generalization"),
        None,
        "policies.train",
        ["at least one training policy"],
        5,
    ),
    (
        "sweep-needs-radius",
        None,
        ["experiment={kind: radius_sweep, radii: [0.001]}", "model.retrieval={name: knn}"],
        "model.retrieval.name",
        ["has no radius"],
        None,
    ),
]


@pytest.mark.parametrize(
    ("edit", "overrides", "path", "words", "line"),
    [case[1:] for case in BAD],
    ids=[case[0] for case in BAD],
)
def test_bad_config_names_its_field(tmp_path, manager, edit, overrides, path, words, line):
    text = GOOD if edit is None else replace(GOOD, *edit)
    error = errors_of(write(tmp_path, text), manager, overrides)
    issues = {issue.path: issue for issue in error.errors}
    assert path in issues, f"{path} not among {list(issues)}: {error}"
    issue = issues[path]
    for word in words:
        assert word in issue.message, f"{word!r} not in {issue.message!r}"
    assert issue.line == line
    message = str(error)
    assert path in message and "pydantic" not in message and "Traceback" not in message


def test_at_least_twelve_distinct_bad_configs():
    assert len({case[3] for case in BAD}) >= 12


def test_unreadable_file(tmp_path, manager):
    missing = tmp_path / "nowhere.yaml"
    error = errors_of(missing, manager)
    assert "cannot read the config file" in str(error) and "nowhere.yaml" in str(error)
    assert errors_of(tmp_path, manager).errors[0].message.startswith("cannot read")  # a folder


def test_invalid_yaml_reports_line_and_column(tmp_path, manager):
    path = write(tmp_path, "experiment:\n  kind: [approximation\nseed: 1\n")
    (issue,) = errors_of(path, manager).errors
    assert issue.message.startswith("invalid YAML") and "column" in issue.message
    assert issue.line == 3


def test_duplicate_key_is_an_error(tmp_path, manager):
    path = write(tmp_path, GOOD + "seed: 4\n")
    (issue,) = errors_of(path, manager).errors
    assert (issue.path, issue.line) == ("seed", 16) and "duplicate key" in issue.message


@pytest.mark.parametrize("text", ["", "- 1\n- 2\n", "just text\n"], ids=["empty", "list", "scalar"])
def test_document_must_be_a_mapping(tmp_path, manager, text):
    (issue,) = errors_of(write(tmp_path, text), manager).errors
    assert (
        issue.path == "" and "expected a mapping of sections (experiment, backend" in issue.message
    )


def test_output_path_that_is_a_file(tmp_path, manager):
    (tmp_path / "taken").write_text("x")
    text = GOOD + f"output: {tmp_path / 'taken'}\n"
    (issue,) = errors_of(write(tmp_path, text), manager).errors
    assert issue.path == "output" and "existing file" in issue.message and issue.line == 16


def test_every_problem_is_listed_at_once(tmp_path, manager):
    text = replace(GOOD, "radius: 0.001", "radius: -1")
    text = replace(text, "rho: 0.97", "rho: 2")
    text = replace(text, "n_train: 4", "n_train: 0")
    error = errors_of(write(tmp_path, text), manager, ["seed=-5"])
    assert [i.path for i in error.errors] == [
        "seed",  # an override: no line, listed first
        "experiment.n_train",
        "model.retrieval.radius",
        "model.reuse.rho",
    ]
    assert [i.line for i in error.errors] == [None, 4, 10, 11]
    assert "4 problem(s)" in str(error) and str(error.errors[0]) in str(error)
    assert isinstance(error, ValueError)


def test_sections_without_name_take_the_default(tmp_path, manager):
    text = "experiment: {kind: approximation}\npolicies: {policy: {kind: scripted, name: lift}}\n"
    config = casml.load_config(
        write(tmp_path, text),
        ["model.scoring.n_states=5", "backend.servo_noise=0", "model.retrieval.radius=0.02"],
        plugin_manager=manager,
    )
    assert (config.model.scoring.name, config.model.scoring.n_states) == ("hmm", 5)
    assert (config.backend.name, config.backend.servo_noise) == ("mujoco", 0)
    assert config.model.retrieval.radius == 0.02
    error = errors_of(write(tmp_path, text), manager, ["model.retrieval.k=3"])
    assert error.errors[0].path == "model.retrieval.k"
    assert "the keys here are: radius, name" in error.errors[0].message


# -- overrides -------------------------------------------------------------------------------------


def test_override_values_are_parsed_as_yaml(tmp_path, manager):
    config = casml.load_config(
        write(tmp_path, GOOD),
        [
            "model.scoring.n_states=5",
            "model.scoring.covariance_type=diag",
            "logging.rerun.enabled=false",
            "experiment.n_reference=null",
            "model.retrieval={name: knn, k: 3}",
            "output=elsewhere/out",
        ],
        plugin_manager=manager,
    )
    assert config.model.scoring.n_states == 5
    assert config.model.scoring.covariance_type == "diag"
    assert config.logging.rerun.enabled is False
    assert config.experiment.n_reference is None
    assert (config.model.retrieval.name, config.model.retrieval.k) == ("knn", 3)
    assert config.output == "elsewhere/out"


def test_override_list_items_and_new_sections(tmp_path, manager):
    text = replace(
        GOOD, "kind: approximation\n  n_instances: 3\n  n_train: 4", "kind: generalization"
    )
    text = replace(
        text,
        "  policy: {kind: random, n_steps: 10, seed: 1}\n",
        "  policy: {kind: random, n_steps: 10, seed: 1}\n"
        "  train:\n    - {kind: scripted, name: lift}\n",
    )
    config = casml.load_config(
        write(tmp_path, text),
        {
            "policies.train[0].name": "lift",
            "policies.train.0.kind": "scripted",
            "logging.rerun.path": "r.rrd",
        },
        plugin_manager=manager,
    )
    assert config.policies.train[0].name == "lift"
    assert config.logging.rerun.path == "r.rrd"
    error = errors_of(write(tmp_path, text), manager, ["policies.train[4].name=lift"])
    assert error.errors[0].path == "policies.train[4]" and "no item 4" in error.errors[0].message


def test_parse_overrides_reports_every_malformed_one():
    with pytest.raises(ConfigError) as info:
        parse_overrides(["a.b=1", "novalue", "bad..key=2", "x=[1, 2"])
    assert [i.path for i in info.value.errors] == ["novalue", "bad..key", "x"]
    assert parse_overrides(["a.b[1].c= 0.5 "]) == [(("a", "b", 1, "c"), 0.5, "a.b[1].c")]
    with pytest.raises(ConfigError, match="list of KEY=VALUE"):
        parse_overrides("a=1")


def test_apply_overrides_does_not_mutate_its_input():
    data = {"model": {"scoring": {"name": "hmm"}}}
    result, touched = apply_overrides(data, ["model.scoring.n_states=4"])
    assert data == {"model": {"scoring": {"name": "hmm"}}}
    assert result["model"]["scoring"] == {"name": "hmm", "n_states": 4}
    assert touched == {("model", "scoring", "n_states")}


# -- paths -----------------------------------------------------------------------------------------


def test_policy_file_is_read_relative_to_the_config(tmp_path, manager, monkeypatch):
    from casml.policies import save_actions

    folder = tmp_path / "configs"
    (folder / "data").mkdir(parents=True)
    save_actions(folder / "data" / "acts.csv", np.full((5, 3), 0.001))
    text = replace(
        GOOD, "{kind: random, n_steps: 10, seed: 1}", "{kind: file, path: data/acts.csv}"
    )
    path = write(folder, text)
    monkeypatch.chdir(tmp_path)  # elsewhere
    config = casml.load_config(path, plugin_manager=manager)
    assert Path(config.policies.policy.path) == (folder / "data" / "acts.csv").resolve()


# -- round trips -----------------------------------------------------------------------------------


def test_model_dump_round_trips(tmp_path, manager):
    config = casml.load_config(write(tmp_path, GOOD), plugin_manager=manager)
    run_config = build_run_config(manager)
    assert run_config.model_validate(config.model_dump()) == config
    dumped = yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
    again = casml.load_config(write(tmp_path, dumped, "resolved.yaml"), plugin_manager=manager)
    assert again == config


def test_validate_config_takes_mappings(manager):
    data = yaml.safe_load(GOOD)
    config = validate_config(data, plugin_manager=manager)
    assert config.seed == 3
    data["model"]["retrieval"]["radius"] = 0
    with pytest.raises(ConfigError) as info:
        validate_config(data, plugin_manager=manager, source="a dict")
    assert info.value.errors[0].path == "model.retrieval.radius"
    assert "in a dict" in str(info.value)


def test_run_config_pickles():
    import pickle

    from casml.schemas import RunConfig

    config = RunConfig.model_validate(yaml.safe_load(GOOD))
    assert pickle.loads(pickle.dumps(config)) == config


# -- JSON Schema and docs --------------------------------------------------------------------------

SHIPPED = sorted((ROOT / "configs").rglob("*.yaml"))


@pytest.fixture(scope="module")
def schema(manager) -> dict:
    return json_schema(manager)


def test_schema_is_valid_json_schema(schema):
    jsonschema.Draft202012Validator.check_schema(schema)
    json.dumps(schema)
    assert schema["$schema"].endswith("2020-12/schema")


def test_schema_describes_every_field(schema):
    undocumented = [
        f"{name}.{key}"
        for name, definition in [("<root>", schema), *schema["$defs"].items()]
        for key, prop in definition.get("properties", {}).items()
        if not prop.get("description")
    ]
    assert not undocumented


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_config_validates_against_the_schema(path, schema, manager):
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator(schema).validate(data)
    casml.load_config(path, plugin_manager=manager)


def test_shipped_configs_exist():
    assert len(SHIPPED) >= 1


def test_schema_rejects_what_load_config_rejects(schema):
    validator = jsonschema.Draft202012Validator(schema)
    data = yaml.safe_load(GOOD)
    assert validator.is_valid(data)
    for edit in (
        ("model", "retrieval", "radius", -1.0),
        ("model", "retrieval", "extra", 1),
        ("model", "scoring", "name", "nope"),
        ("backend", "name", None, "gazebo"),
    ):
        bad = yaml.safe_load(GOOD)
        node = bad
        *keys, last, value = [k for k in edit if k is not None] if edit[2] is None else edit
        for key in keys:
            node = node[key]
        node[last] = value
        assert not validator.is_valid(bad), edit


def test_configs_doc_is_up_to_date(manager):
    committed = (ROOT / "docs" / "configs.md").read_text(encoding="utf-8")
    assert committed == config_reference(manager), (
        "docs/configs.md is stale: run `python -m casml.schemas.reference docs`"
    )
