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
from casml.hooks.manager import PluginManager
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
    ] == ["knn", "local_regression", "all", "uniform"]  # the default preset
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
        ["expected a number > 0", "-0.001", "metres"],
        10,
    ),
    (
        "wrong-type",
        ("n_instances: 3", "n_instances: three"),
        None,
        "experiment.n_instances",
        ["expected an integer, got 'three' (a string)", "Model instances"],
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
        "misspelt-strategy",
        ("name: radius,", "name: raduis,"),
        None,
        "model.retrieval.name",
        ["unknown retrieval strategy 'raduis' (did you mean 'radius'?)", "'knn'"],
        10,
    ),
    (
        "strategy-name-in-capitals",
        ("name: hmm,", "name: HMM,"),
        None,
        "model.scoring.name",
        ["unknown scoring strategy 'HMM' (did you mean 'hmm'?)"],
        13,
    ),
    (
        "misspelt-backend",
        ("name: mujoco", "name: MuJoCo"),
        None,
        "backend.name",
        ["unknown backend 'MuJoCo' (did you mean 'mujoco'?)"],
        6,
    ),
    (
        "key-of-another-kind",
        ("n_train: 4", "n_train: 4\n  radii: [0.001]"),
        None,
        "experiment.radii",
        [
            "unknown key: 'radii' belongs to the experiment kind 'radius_sweep' (select it with "
            "kind: radius_sweep), not to 'approximation'"
        ],
        5,
    ),
    (
        "key-of-another-strategy",
        ("{name: radius, radius: 0.001}", "{name: radius, k: 3}"),
        None,
        "model.retrieval.k",
        ["'k' belongs to the retrieval strategy 'knn' (select it with name: knn)"],
        10,
    ),
    (
        "experiment-as-a-name",
        ("kind: approximation\n  n_instances: 3\n  n_train: 4", "approximation"),
        None,
        "experiment",
        [
            "expected a mapping {kind: ..., ...} selecting an experiment kind",
            "got 'approximation'; write {kind: approximation, ...}",
        ],
        1,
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
        "timestep-not-dividing-the-cycle",
        ("name: mujoco", "name: mujoco\n  physics_timestep: 0.0015"),
        None,
        "backend.physics_timestep",
        ["must divide the 0.02 s cycle (got 0.0015)"],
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
        ["expected a list of at least 1 item, got none; expected: Retrieval radii"],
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
    assert "(4 problems)" in str(error) and str(error.errors[0]) in str(error)
    assert isinstance(error, ValueError)


def test_sections_without_name_take_the_default(tmp_path, manager):
    bare = "experiment: {kind: approximation}\npolicies: {policy: {kind: scripted, name: lift}}\n"
    config = casml.load_config(
        write(tmp_path, bare), ["model.retrieval.k=20"], plugin_manager=manager
    )
    assert config.model.retrieval.model_dump() == {
        "name": "knn",
        "k": 20,
        "state_scale": "standardize",
    }  # the default preset's section, changed
    text = bare + "model: {preset: paper}\n"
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
    message = error.errors[0].message
    assert "'k' belongs to the retrieval strategy 'knn' (select it with name: knn)" in message
    assert "the keys here are: radius, " in message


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
    with pytest.raises(ConfigError, match="sequence of 'KEY=VALUE' strings"):
        parse_overrides("a=1")


def test_apply_overrides_does_not_mutate_its_input():
    data = {"model": {"scoring": {"name": "hmm"}}}
    result, touched = apply_overrides(data, ["model.scoring.n_states=4"])
    assert data == {"model": {"scoring": {"name": "hmm"}}}
    assert result["model"]["scoring"] == {"name": "hmm", "n_states": 4}
    assert touched == {("model", "scoring", "n_states")}


# -- paths -----------------------------------------------------------------------------------------


def test_policy_file_is_read_relative_to_the_config(tmp_path, manager, monkeypatch):
    from casml.policies.files import save_actions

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


# -- YAML that cannot be a config ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "path"),
    [
        ("a: &a [*a]\n", "a[0]"),
        ("a: &a {b: *a}\n", "a.b"),
        ("x: 1\ny: &y [1, [2, *y]]\n", "y[1][1]"),
    ],
    ids=["list", "mapping", "nested"],
)
def test_recursive_alias_is_a_config_error(tmp_path, manager, text, path):
    (issue,) = errors_of(write(tmp_path, text), manager).errors
    assert issue.path == path and "recursive YAML alias" in issue.message
    assert issue.line == text.count("\n")


def test_alias_expansion_is_capped(tmp_path, manager):
    """A 'billion laughs' document stops at MAX_YAML_VALUES instead of expanding 10**10 values."""
    from casml.schemas.loading import MAX_YAML_VALUES

    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 10)]
    (issue,) = errors_of(write(tmp_path, "\n".join(lines) + "\n"), manager).errors
    assert f"more than {MAX_YAML_VALUES:,} values" in issue.message and "aliases" in issue.message
    assert issue.path.startswith("a") and issue.line is not None


def test_aliases_that_repeat_a_value_still_work(tmp_path, manager):
    text = replace(
        GOOD, "kind: approximation\n  n_instances: 3\n  n_train: 4", "kind: generalization"
    )
    text = replace(
        text,
        "  policy: {kind: random, n_steps: 10, seed: 1}\n",
        "  policy: &p {kind: random, n_steps: 10, seed: 1}\n  train: [*p, *p]\n",
    )
    config = casml.load_config(write(tmp_path, text), plugin_manager=manager)
    assert config.policies.train == [config.policies.policy] * 2


@pytest.mark.parametrize(("depth", "words"), [(150, "nested more than 100"), (3000, "too deeply")])
def test_deep_nesting_is_a_config_error(tmp_path, manager, depth, words):
    path = write(tmp_path, "a: " + "[" * depth + "]" * depth + "\n")
    (issue,) = errors_of(path, manager).errors
    assert words in issue.message


@pytest.mark.parametrize(
    ("text", "path", "words", "line"),
    [
        ("1: foo\n", "1", "YAML reads 1 as an integer", 16),
        ("model2: 1\n~: 3\n", "~", "YAML reads ~ as null", 17),
        ("true: 1\n", "true", "as a boolean", 16),
    ],
    ids=["int", "null", "bool"],
)
def test_keys_that_are_no_names(tmp_path, manager, text, path, words, line):
    issues = {i.path: i for i in errors_of(write(tmp_path, GOOD + text), manager).errors}
    assert words in issues[path].message and "config keys are names" in issues[path].message
    assert issues[path].line == line


def test_a_key_that_is_no_name_inside_a_section(tmp_path, manager):
    text = replace(
        GOOD, "  scoring: {name: hmm, n_states: 2}\n", "  scoring: {name: hmm}\n  ~: 3\n"
    )
    (issue,) = errors_of(write(tmp_path, text), manager).errors
    assert (issue.path, issue.line) == ("model.~", 14)  # the key's line, not model's (9)


def test_a_section_that_is_no_mapping_says_so(tmp_path, manager):
    text = replace(
        GOOD, "model:\n  retrieval: {name: radius, radius: 0.001}\n", "model: [radius]\n"
    )
    text = replace(text, "  reuse: {name: cosine, rho: 0.97}\n", "")
    text = replace(text, "  retention: {name: casml, tau: 0.005, sigma: 0.001}\n", "")
    text = replace(text, "  scoring: {name: hmm, n_states: 2}\n", "")
    (issue,) = errors_of(write(tmp_path, text), manager).errors
    assert issue.path == "model" and issue.line == 9
    assert "expected a mapping {name: ..., ...} selecting a model" in issue.message
    assert "got ['radius']" in issue.message
    assert "ModelConfig" not in issue.message and "dictionary" not in issue.message


# -- every problem at once -------------------------------------------------------------------------


def test_duplicate_keys_are_listed_with_the_other_problems(tmp_path, manager):
    text = replace(GOOD, "radius: 0.001", "radius: -1") + "seed: 4\n"
    error = errors_of(write(tmp_path, text), manager, ["experiment.n_train=0"])
    assert [(i.path, i.line) for i in error.errors] == [
        ("experiment.n_train", None),
        ("model.retrieval.radius", 10),
        ("seed", 16),
    ]
    assert "duplicate key" in error.errors[2].message


def test_a_malformed_override_does_not_hide_the_others(tmp_path, manager):
    error = errors_of(
        write(tmp_path, GOOD), manager, ["nonsense", "model.retrieval.radius=-1", "seed.x=1"]
    )
    issues = {i.path: i.message for i in error.errors}
    assert set(issues) == {"nonsense", "model.retrieval.radius", "seed"}
    assert "has no '='" in issues["nonsense"]
    assert "expected a number > 0" in issues["model.retrieval.radius"]
    assert "set by an override" in issues["model.retrieval.radius"]
    assert "not a section" in issues["seed"]


def test_a_problem_that_follows_from_an_override_says_so(tmp_path, manager):
    error = errors_of(write(tmp_path, GOOD), manager, ["experiment.kind=radius_sweep"])
    issues = {i.path: i for i in error.errors}
    radii = issues["experiment.radii"]
    assert "required" in radii.message and "after the override of experiment.kind" in radii.message
    assert radii.line is None  # not the file's line of the experiment section
    # keys of the file that neither the old strategy nor the new one has
    text = replace(GOOD, "radius: 0.001}", "radius: 0.001, raduis: 1}")
    error = errors_of(write(tmp_path, text), manager, ["model.retrieval.name=knn"])
    (issue,) = error.errors
    assert issue.path == "model.retrieval.raduis"
    assert "unknown key" in issue.message and "after the override of model.retrieval.name" in (
        issue.message
    )


@pytest.mark.parametrize(
    ("overrides", "words"),
    [
        (5, "got int 5"),
        (1.5, "got float 1.5"),
        ("seed=1", "got the string 'seed=1'"),
        (b"seed=1", "got the string b'seed=1'"),
        ([1, "seed=1"], "override 1 (int) is not a 'KEY=VALUE' string"),
    ],
    ids=["int", "float", "str", "bytes", "non-string-item"],
)
def test_overrides_of_another_type(tmp_path, manager, overrides, words):
    (issue,) = errors_of(write(tmp_path, GOOD), manager, overrides).errors
    assert issue.path == "overrides" and words in issue.message
    assert "'KEY=VALUE' strings" in issue.message and "mapping" in issue.message


def test_overrides_as_any_sequence_or_mapping(tmp_path, manager):
    path = write(tmp_path, GOOD)
    for overrides in (("seed=5",), np.array(["seed=5"]), {"seed": 5}, iter(["seed=5"])):
        assert casml.load_config(path, overrides, plugin_manager=manager).seed == 5
    for empty in (None, [], {}, ()):
        assert casml.load_config(path, empty, plugin_manager=manager).seed == 3


# -- values of the wrong type ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("old", "new", "path", "words"),
    [
        ("seed: 3", "seed: true", "seed", "expected an integer, got True (a boolean"),
        ("seed: 3", "seed: yes", "seed", "YAML reads true/false, yes/no and on/off as booleans"),
        ("seed: 3", "seed: '3'", "seed", "got '3' (a string: write the number without quotes)"),
        ("n_states: 2", "n_states: true", "model.scoring.n_states", "expected an integer"),
        ("n_states: 2", "n_states: '5'", "model.scoring.n_states", "expected an integer"),
        ("radius: 0.001", "radius: '0.001'", "model.retrieval.radius", "expected a number"),
        ("rho: 0.97", "rho: false", "model.reuse.rho", "expected a number, got False"),
        ("n_jobs: 1", "n_jobs: on", "executor.n_jobs", "expected an integer"),
        ("seed: 1}", "seed: '1'}", "policies.policy.seed", "expected an integer"),
        (
            "name: mujoco",
            "name: mujoco\n  start_pose: [0.8, 0.3, true, -1.3, 0]",
            "backend.start_pose[2]",
            "expected a number, got True",
        ),
    ],
)
def test_no_coercion_from_booleans_and_strings(tmp_path, manager, old, new, path, words):
    (issue,) = errors_of(write(tmp_path, replace(GOOD, old, new)), manager).errors
    assert issue.path == path and words in issue.message


def test_numbers_still_read_as_before(tmp_path, manager):
    text = replace(GOOD, "radius: 0.001", "radius: 1")  # an int for a float
    text = replace(text, "rho: 0.97", "rho: 1e-1")  # YAML 1.2 float (PyYAML alone: a string)
    text = replace(text, "tau: 0.005", "tau: 5E-3")
    text = replace(text, "n_states: 2", "n_states: 2.0")  # integral: JSON Schema's integer
    config = casml.load_config(
        write(tmp_path, text),
        ["model.retention.sigma=2e-3", "seed=7", "logging.progress=false"],
        plugin_manager=manager,
    )
    assert config.model.retrieval.radius == 1.0 and config.model.reuse.rho == 0.1
    assert config.model.retention.tau == 0.005 and config.model.retention.sigma == 0.002
    assert config.model.scoring.n_states == 2 and type(config.model.scoring.n_states) is int
    assert (config.seed, config.logging.progress) == (7, False)
    assert (
        validate_config({**yaml.safe_load(GOOD), "seed": np.int64(4)}, plugin_manager=manager).seed
        == 4
    )


def test_every_scalar_field_is_strict(manager):
    """Every int, float and bool field of every section rejects booleans and strings."""
    import typing

    from pydantic import BaseModel, TypeAdapter

    models, stack = {}, [build_run_config(manager)]
    while stack:  # every section class reachable from the RunConfig
        item = stack.pop()
        if isinstance(item, type) and issubclass(item, BaseModel):
            if item.__name__ not in models:
                models[item.__name__] = item
                stack.extend(info.annotation for info in item.model_fields.values())
            continue
        stack.extend(typing.get_args(item))
    checked = []
    for model in models.values():
        for name, info in model.model_fields.items():
            options = typing.get_args(info.annotation) or (info.annotation,)
            scalars = [a for a in options if a is not type(None)]
            if len(scalars) != 1 or scalars[0] not in (int, float, bool):
                continue
            kind = scalars[0]
            adapter = TypeAdapter(typing.Annotated[(info.annotation, *info.metadata)])
            bad = [1, "yes", "true"] if kind is bool else [True, False, "1", "1.0"]
            for value in bad:
                with pytest.raises(ValueError):
                    adapter.validate_python(value)
            checked.append(f"{model.__name__}.{name}")
    assert "RunConfig.seed" in checked and "ScoringHmmSection.n_states" in checked
    assert "BackendMujocoSection.servo_noise" in checked and "LoggingConfig.progress" in checked
    assert len(checked) >= 30


# -- paths -----------------------------------------------------------------------------------------


def test_output_under_a_file(tmp_path, manager):
    (tmp_path / "taken").write_text("x")
    text = GOOD + f"output: {tmp_path / 'taken' / 'sub' / 'run'}\n"
    (issue,) = errors_of(write(tmp_path, text), manager).errors
    assert issue.path == "output" and issue.line == 16
    assert f"{tmp_path / 'taken'} is a file" in issue.message
    (issue,) = errors_of(
        write(tmp_path, GOOD), manager, [f"output={tmp_path / 'taken' / 'x'}"]
    ).errors
    assert issue.path == "output" and "is a file" in issue.message and issue.line is None
    fine = casml.load_config(
        write(tmp_path, GOOD), [f"output={tmp_path / 'new' / 'deep'}"], plugin_manager=manager
    )
    assert fine.output.endswith("deep")


@pytest.mark.parametrize(
    ("content", "words"),
    [
        ("a,b,c\nx,y,z\n", "not numeric"),
        ("", "at least one row"),
        ("nan,0,0\n", "finite"),
        ("dx,dy,dz\n0,0,0\n\n0.001,nan,0\n", "data row 2 (line 4) holds NaN or inf"),
    ],
    ids=["garbage", "empty", "nan", "nan-line"],
)
def test_policy_file_contents_are_checked(tmp_path, manager, content, words):
    (tmp_path / "acts.csv").write_text(content)
    text = replace(GOOD, "{kind: random, n_steps: 10, seed: 1}", "{kind: file, path: acts.csv}")
    (issue,) = errors_of(write(tmp_path, text), manager).errors
    assert (issue.path, issue.line) == ("policies.policy.path", 8)
    assert "unusable policy file" in issue.message and "acts.csv" in issue.message
    assert words in issue.message


def test_a_policy_of_another_dimension_than_the_backend_is_refused(tmp_path, manager):
    """A 2-column policy file for the 3-D Nao arm: a config error naming both sides."""
    (tmp_path / "acts.csv").write_text("0.001,0\n0,0.001\n")
    text = replace(GOOD, "{kind: random, n_steps: 10, seed: 1}", "{kind: file, path: acts.csv}")
    (issue,) = errors_of(write(tmp_path, text), manager).errors
    assert issue.path == "policies.policy"
    assert "2 column(s)" in issue.message and "3 columns" in issue.message
    assert "the backend 'mujoco'" in issue.message


# -- the JSON Schema accepts what load_config accepts ----------------------------------------------


AGREEMENT = [
    # id, dotted key, value (None: delete the key), accepted
    ("backend-empty", "backend", {}, True),
    ("backend-no-name", "backend", {"servo_noise": 0.0}, True),
    ("backend-pybullet-no-name", "backend", {"position_gain": 0.5}, False),
    ("backend-pybullet", "backend", {"name": "pybullet", "position_gain": 0.5}, True),
    ("retrieval-empty", "model.retrieval", {}, True),
    # a section without name is the default preset's strategy (knn), changed
    ("retrieval-no-name", "model.retrieval", {"k": 3}, True),
    ("retrieval-radius-key-no-name", "model.retrieval", {"radius": 0.01}, False),
    ("retrieval-knn", "model.retrieval", {"name": "knn", "k": 3}, True),
    ("reuse-empty", "model.reuse", {}, True),
    ("model-empty", "model", {}, True),
    ("no-model", "model", None, True),
    ("no-backend", "backend", None, True),
    ("experiment-no-kind", "experiment", {"n_instances": 3}, False),
    ("policy-no-kind", "policies.policy", {"n_steps": 3, "seed": 0}, False),
    ("seed-true", "seed", True, False),
    ("seed-string", "seed", "5", False),
    ("seed-integral-float", "seed", 5.0, True),
    ("n-states-true", "model.scoring.n_states", True, False),
    ("n-states-string", "model.scoring.n_states", "5", False),
    ("radius-int", "model.retrieval.radius", 1, True),
    ("radius-string", "model.retrieval.radius", "0.1", False),
    ("progress-int", "logging.progress", 1, False),
    ("start-pose-bool", "backend.start_pose", [0.8, 0.3, True, -1.3, 0.0], False),
    ("n-jobs-every-core", "executor.n_jobs", -1, True),
    ("n-jobs-zero", "executor.n_jobs", 0, False),
    ("n-jobs-minus-two", "executor.n_jobs", -2, False),
]


@pytest.mark.parametrize(
    ("key", "value", "accepted"), [c[1:] for c in AGREEMENT], ids=[c[0] for c in AGREEMENT]
)
def test_schema_and_load_config_agree(tmp_path, manager, schema, key, value, accepted):
    data = yaml.safe_load(GOOD)
    *parents, last = key.split(".")
    node = data
    for part in parents:
        node = node.setdefault(part, {})
    if value is None:
        node.pop(last, None)
    else:
        node[last] = value
    path = write(tmp_path, yaml.safe_dump(data))
    try:
        casml.load_config(path, plugin_manager=manager)
        loaded = True
    except ConfigError:
        loaded = False
    in_schema = jsonschema.Draft202012Validator(schema).is_valid(data)
    assert (loaded, in_schema) == (accepted, accepted)


def test_random_policies_take_a_workspace_or_null():
    override = "policies.policy={kind: random, n_steps: 30, seed: 1, workspace: %s}"
    config = casml.load_config(ROOT / "configs/smoke.yaml", overrides=[override % "null"])
    assert config.policies.policy.workspace is None
    default = casml.load_config(ROOT / "configs/smoke.yaml", overrides=[override % "0.04"])
    assert default.policies.policy.workspace == 0.04
    with pytest.raises(ConfigError) as info:
        casml.load_config(ROOT / "configs/smoke.yaml", overrides=[override % "-1"])
    assert [issue.path for issue in info.value.errors] == ["policies.policy.workspace"]


@pytest.mark.parametrize("path", [None, b"configs/smoke.yaml", 3])
def test_load_config_names_a_path_that_is_not_one(path):
    with pytest.raises(ConfigError) as info:
        casml.load_config(path)
    assert [issue.path for issue in info.value.errors] == ["path"]


@pytest.mark.parametrize("url", ["http://127.0.0.1:9876/proxy", "rerun+http:///proxy", "viewer"])
def test_a_rerun_url_is_checked_with_the_config(url):
    with pytest.raises(ConfigError) as info:
        casml.load_config(ROOT / "configs/smoke.yaml", overrides=[f"logging.rerun.connect={url}"])
    assert [issue.path for issue in info.value.errors] == ["logging.rerun.connect"]
    assert "expected a Rerun gRPC URL" in str(info.value)
    good = "rerun+http://127.0.0.1:9876/proxy"
    override = f"logging.rerun.connect={good}"
    config = casml.load_config(ROOT / "configs/smoke.yaml", overrides=[override])
    assert config.logging.rerun.connect == good


# -- issue 12: set-up and the command line -----------------------------------------------------


@pytest.mark.parametrize(("n_jobs", "ok"), [(-1, True), (1, True), (0, False), (-2, False)])
def test_n_jobs_takes_minus_one_for_every_core(tmp_path, manager, n_jobs, ok):
    path = write(tmp_path, GOOD)
    overrides = [f"executor.n_jobs={n_jobs}"]
    if ok:
        config = casml.load_config(path, overrides, plugin_manager=manager)
        assert config.executor.n_jobs == n_jobs
        return
    (issue,) = errors_of(path, manager, overrides).errors
    assert issue.path == "executor.n_jobs" and "-1 for one per CPU core" in issue.message


def test_an_override_that_switches_the_strategy_drops_the_old_ones_keys(tmp_path, manager, caplog):
    path = write(tmp_path, GOOD)
    with caplog.at_level("INFO", logger="casml"):
        config = casml.load_config(path, ["model.retrieval.name=knn"], plugin_manager=manager)
    assert config.model.retrieval.name == "knn" and config.model.retrieval.k == 5
    (record,) = caplog.records
    assert record.name.startswith("casml.") and record.levelname == "INFO"
    assert record.getMessage() == (
        "override model.retrieval.name=knn: dropped model.retrieval.radius (0.001), a parameter "
        "of the retrieval strategy 'radius' that 'knn' does not take"
    )
    # a key the new strategy has too is kept; one set by an override is the user's, so an error
    text = replace(GOOD, "name: mujoco", "name: mujoco\n  servo_noise: 0.0\n  servo_frequency: 300")
    config = casml.load_config(
        write(tmp_path, text), ["backend.name=pybullet"], plugin_manager=manager
    )
    assert config.backend.name == "pybullet" and config.backend.servo_noise == 0.0
    (issue,) = errors_of(
        path, manager, ["model.retrieval.radius=0.002", "model.retrieval.name=knn"]
    ).errors
    assert issue.path == "model.retrieval.radius" and "set by an override" in issue.message
    # a section without name: its default strategy (the default preset's, knn) is the old one
    no_name = write(tmp_path, replace(GOOD, "{name: radius, radius: 0.001}", "{k: 3}"))
    config = casml.load_config(no_name, ["model.retrieval.name=radius"], plugin_manager=manager)
    assert config.model.retrieval.name == "radius"


def test_a_mapping_override_replaces_the_whole_section(tmp_path, manager):
    path = write(tmp_path, replace(GOOD, "model:\n", "model:\n  preset: paper\n"))
    config = casml.load_config(path, ["model.retrieval={name: knn, k: 3}"], plugin_manager=manager)
    assert (config.model.retrieval.name, config.model.retrieval.k) == ("knn", 3)
    config = casml.load_config(path, ["model.scoring={n_states: 4}"], plugin_manager=manager)
    assert config.model.scoring.n_states == 4 and config.model.scoring.name == "hmm"


def test_the_error_counts_its_problems_in_words(tmp_path, manager):
    path = write(tmp_path, GOOD)
    assert "(1 problem):" in str(errors_of(path, manager, ["seed=-1"]))
    assert "(2 problems):" in str(errors_of(path, manager, ["seed=-1", "model.reuse.rho=3"]))
