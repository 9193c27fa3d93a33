"""The plugin manager: built-ins, inline plugins, entry points, errors by name, observer hooks."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from pydantic import Field

import casml
from casml.errors import ConfigError, PluginLoadError, RegistryConflict
from casml.hooks.manager import PluginManager
from casml.learner.strategies import Params, Strategy
from casml.plugins.strategies import BUILTIN_REVISIONS, BUILTIN_STRATEGIES
from casml.plugins.strategies.retrieval import RadiusRetrieval
from casml.registry import KINDS, KindSpec, Registration, Registry, builtin_registry
from casml.schemas import build_run_config, json_schema
from casml.schemas.loading import validate_config
from casml.schemas.reference import hooks_reference

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _no_env_blocking(monkeypatch):
    monkeypatch.delenv("CASML_DISABLE_PLUGINS", raising=False)


@pytest.fixture
def manager() -> PluginManager:
    """A fresh manager with third-party plugins blocked."""
    return PluginManager(load_entrypoints=False)


class EveryCase(Strategy):
    """Retrieve every case (a test strategy)."""

    kind = "retrieval"
    name = "every"

    class Params(Params):
        limit: int = Field(100, ge=1, description="Most cases to retrieve (>= 1).")

    def retrieve(self, case_base, state):
        return np.arange(min(len(case_base), self.params.limit))

    def retrieve_batch(self, case_base, states):
        n = min(len(case_base), self.params.limit)
        return np.repeat(np.arange(len(states)), n), np.tile(np.arange(n), len(states))


class Contributor:
    @casml.hookimpl
    def casml_register(self, registry):
        registry.add_retrieval(EveryCase)


MINIMAL = {
    "experiment": {"kind": "approximation"},
    "policies": {"policy": {"kind": "random", "n_steps": 5, "seed": 0}},
}


def make_distribution(folder: Path, name: str, entry_points: dict[str, str], modules: dict) -> None:
    """A distribution with entry points of group ``casml`` in ``folder`` (to put on sys.path)."""
    dist = folder / f"{name.replace('-', '_')}-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    lines = "".join(f"{k} = {v}\n" for k, v in entry_points.items())
    (dist / "entry_points.txt").write_text(f"[casml]\n{lines}")
    for module, source in modules.items():
        (folder / f"{module}.py").write_text(textwrap.dedent(source))


# -- built-ins -------------------------------------------------------------------------------------


def test_builtins_are_registered_explicitly(manager):
    (info,) = manager.list_plugins()
    assert (info.name, info.origin, info.module) == ("casml", "builtin", "casml.plugins.table")
    strategies = [e.load() for e in info.entries if KINDS[e.kind].strategy]
    assert set(strategies) == set(BUILTIN_STRATEGIES) | set(BUILTIN_REVISIONS)
    assert manager.registry.names("retrieval") == ["knn", "radius"]
    assert manager.registry.owner("scoring", "hmm") == "casml"
    assert {"mujoco", "pybullet"} <= set(manager.registry.names("backend"))
    assert "casml" in manager.registry.names("model")
    assert {"approximation", "generalization", "radius_sweep"} <= set(
        manager.registry.names("experiment")
    )
    assert {e.plugin for e in manager.registry} == {"casml"}
    assert info.hooks == ("casml_register",)


def test_builtin_registry_is_what_the_manager_builds_first(manager):
    """The same casml_register fills both; the built-in table needs no pluggy at all."""
    names = [(e.kind, e.name, e.plugin) for e in builtin_registry()]
    assert names == [(e.kind, e.name, e.plugin) for e in manager.registry]
    with pytest.raises(RuntimeError, match="frozen"):
        builtin_registry().add("backend", "mine", "pkg.mod:Arm")


def test_a_conflict_names_both_owners_for_every_kind():
    registry = Registry()
    for kind in KINDS:
        first = Registration("first", registry)
        target = "pkg.mod:Thing"
        if KINDS[kind].strategy:
            target = type("S", (RadiusRetrieval,), {"kind": kind, "name": "thing"})
        first.add(kind, target, "thing")
        first.commit()
        with pytest.raises(RegistryConflict) as info:
            Registration("second", registry).add(kind, target, "thing")
        message = str(info.value)
        assert "'thing' from plugin 'second' is already registered by plugin 'first'" in message
        assert (info.value.owner, info.value.plugin, info.value.kind) == ("first", "second", kind)


def test_lazy_entries_import_on_first_load(tmp_path, monkeypatch):
    (tmp_path / "casml_lazy_probe.py").write_text("class Arm:\n    name = 'probe'\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry = Registry()
    entry = registry.add("model", "probe", "casml_lazy_probe:Arm", plugin="probe")
    assert entry.lazy and "casml_lazy_probe" not in sys.modules
    assert registry.load("model", "probe").__name__ == "Arm"
    assert not entry.lazy
    sys.modules.pop("casml_lazy_probe", None)
    with pytest.raises(ValueError, match="'module:attribute'"):
        registry.add("model", "bad", "no_colon_here")


def test_a_new_kind_is_one_table_entry():
    registry = Registry({**KINDS, "widget": KindSpec("widget", "widget")})
    registration = Registration("mine", registry)
    registration.add_widget("pkg.widgets:Knob", "knob")
    registration.commit()
    assert registry.names("widget") == ["knob"] and registry.owner("widget", "knob") == "mine"
    with pytest.raises(casml.ConfigError, match=r"unknown widget 'knop'.*did you mean 'knob'"):
        registry.get("widget", "knop")


def test_unknown_names_suggest_the_closest(manager):
    with pytest.raises(ConfigError, match=r"did you mean 'radius'"):
        manager.registry.get("retrieval", "raduis", "model.retrieval")
    with pytest.raises(ConfigError, match=r"did you mean 'hmm'"):
        casml.CASML.paper(scoring="HMM").fit([casml.Trajectory(np.zeros((2, 3)), np.zeros((1, 3)))])


# -- inline plugins --------------------------------------------------------------------------------


def test_inline_plugin_contributes_a_strategy_to_the_model_and_schema(manager):
    generation = manager.generation
    assert manager.register(Contributor(), "contrib") == "contrib"
    assert manager.generation > generation
    assert manager.registry.names("retrieval") == ["every", "knn", "radius"]
    assert manager.registry.owner("retrieval", "every") == "contrib"
    config = validate_config(
        {**MINIMAL, "model": {"retrieval": {"name": "every", "limit": 3}}}, plugin_manager=manager
    )
    assert config.model.retrieval.limit == 3
    with pytest.raises(ConfigError) as info:
        validate_config(
            {**MINIMAL, "model": {"retrieval": {"name": "every", "limit": 0}}},
            plugin_manager=manager,
        )
    assert info.value.errors[0].path == "model.retrieval.limit"
    assert "RetrievalEverySection" in json_schema(manager)["$defs"]
    # and the built-in schema knows nothing of it
    assert "RetrievalEverySection" not in json_schema()["$defs"]
    assert (
        "RetrievalEverySection" not in json_schema(PluginManager(load_entrypoints=False))["$defs"]
    )


def test_plugin_strategy_in_a_model(manager):
    manager.register(Contributor(), "contrib")
    states = np.cumsum(np.full((11, 3), 0.001), axis=0)
    actions = np.full((10, 3), 0.001)
    spec = {"name": "every", "limit": 50}
    model = casml.CASML.paper(retrieval=spec, registry=manager.registry).fit(
        [casml.Trajectory(states, actions)]
    )
    assert model.get_config()["retrieval"] == {"name": "every", "limit": 50}
    assert len(model.successors(states[0], actions[0]).states) >= 1
    # the registry is a parameter: clone keeps it (a shared table, not copied)
    from sklearn.base import clone

    assert clone(model).registry is manager.registry
    # without the registry the name is unknown, and the message lists what exists
    with pytest.raises(ConfigError, match="unknown retrieval strategy 'every'; registered"):
        casml.CASML.paper(retrieval=spec).fit([casml.Trajectory(states, actions)])


RUN = {
    "experiment": {"kind": "approximation", "n_instances": 2, "n_train": 3},
    "policies": {"policy": {"kind": "random", "n_steps": 12, "seed": 0}},
    "model": {"retrieval": {"name": "every", "limit": 50}},
    "logging": {"rerun": {"enabled": False}, "progress": False},
    "figure_formats": [],
}


def test_run_builds_the_model_with_the_given_manager(manager, tmp_path):
    """casml.run(config, plugin_manager=pm) uses pm's strategies, and no one else does."""
    manager.register(Contributor(), "contrib")
    config = validate_config(
        {**RUN, "executor": {"backend": "sequential"}, "output": str(tmp_path / "seq")},
        plugin_manager=manager,
    )
    result = casml.run(config, plugin_manager=manager, quiet=True)
    assert result.n_computed == 2 and result.metrics["position"]["mean"] is not None
    # a run without it builds its own manager, which has no 'every' strategy
    with pytest.raises(ConfigError, match="unknown retrieval strategy 'every'"):
        casml.run(config, quiet=True, output_dir=tmp_path / "default")


def test_runs_in_two_threads_with_different_managers(tmp_path):
    """Each run owns its manager: no process-wide swap for the other thread to see."""
    import threading

    with_every = PluginManager(load_entrypoints=False)
    with_every.register(Contributor(), "contrib")
    plain = PluginManager(load_entrypoints=False)
    configs = {
        "every": (RUN, with_every),
        "radius": ({**RUN, "model": {"retrieval": {"name": "radius", "radius": 0.01}}}, plain),
    }
    results: dict[str, object] = {}
    start = threading.Barrier(2)

    def work(label):
        data, manager = configs[label]
        config = validate_config(
            {**data, "executor": {"backend": "sequential"}, "output": str(tmp_path / label)},
            plugin_manager=manager,
        )
        start.wait()
        try:
            results[label] = casml.run(config, plugin_manager=manager, quiet=True)
        except Exception as exc:  # reported below
            results[label] = exc

    threads = [threading.Thread(target=work, args=(label,)) for label in configs]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=300)
    for label, result in results.items():
        assert isinstance(result, casml.RunResult), (label, result)
        import json

        resolved = json.loads(result.results_json.read_text())["config"]
        assert resolved["model"]["retrieval"]["name"] == label
    assert with_every.registry.names("retrieval") != plain.registry.names("retrieval")


def test_run_with_an_in_process_plugin_runs_its_units_here(manager, tmp_path):
    """Worker processes cannot load a plugin given to register(): the units run in-process."""
    manager.register(Contributor(), "contrib")
    config = validate_config(
        {**RUN, "executor": {"backend": "loky", "n_jobs": 2}, "output": str(tmp_path / "loky")},
        plugin_manager=manager,
    )
    with pytest.warns(UserWarning, match=r"plugin\(s\) 'contrib', registered in this process only"):
        parallel = casml.run(config, plugin_manager=manager, quiet=True)
    sequential = casml.run(
        config.model_copy(
            update={"executor": config.executor.model_copy(update={"backend": "sequential"})}
        ),
        plugin_manager=manager,
        quiet=True,
        output_dir=tmp_path / "seq",
    )
    assert parallel.metrics == sequential.metrics


def test_only_used_in_process_plugins_keep_a_run_in_process(manager):
    from casml.runs.runner import _in_process_plugins

    manager.register(Contributor(), "contrib")
    builtin = validate_config(MINIMAL, plugin_manager=manager).model_dump(mode="json")
    assert _in_process_plugins(manager, builtin) == []
    every = validate_config(
        {**MINIMAL, "model": {"retrieval": {"name": "every"}}}, plugin_manager=manager
    ).model_dump(mode="json")
    assert _in_process_plugins(manager, every) == ["contrib"]


def test_workers_use_the_given_managers_entry_point_choice(distributions):
    """A worker builds its manager from the run's PluginSpec: no entry point if the run had none."""
    from casml.runs.executor import PluginSpec, _worker_registry

    registry = _worker_registry(PluginSpec(load_entrypoints=False))
    assert registry.names("retrieval") == ["knn", "radius"]
    assert _worker_registry(PluginSpec(load_entrypoints=False)) is registry  # once per worker
    with pytest.raises(PluginLoadError, match="badplug"):
        _worker_registry(PluginSpec(load_entrypoints=True))
    blocked = _worker_registry(PluginSpec(load_entrypoints=True, blocked=("badplug",)))
    assert "wide" in blocked.names("retrieval")


@pytest.mark.slow
def test_a_bare_model_loads_no_plugin(distributions, tmp_path):
    """CASML().fit, make_backend and the built-in schema work beside a broken installed plugin."""
    import os
    import subprocess

    script = textwrap.dedent(
        """
        import sys
        import numpy as np
        import casml
        from casml.schemas import RunConfig

        states = np.cumsum(np.full((11, 3), 0.001), axis=0)
        model = casml.CASML(retrieval="radius").fit(
            [casml.Trajectory(states, np.full((10, 3), 0.001))])
        with casml.make_backend("mujoco") as arm:
            arm.reset(seed=0)
        RunConfig.model_validate({"experiment": {"kind": "approximation"},
            "policies": {"policy": {"kind": "random", "n_steps": 5, "seed": 0}}})
        print(len(model.case_base), "casml.hooks.manager" in sys.modules, "pluggy" in sys.modules)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(distributions)}
    env.pop("CASML_DISABLE_PLUGINS", None)
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr[-3000:]
    n_cases, manager_imported, pluggy_imported = done.stdout.split()
    assert int(n_cases) >= 1
    assert manager_imported == "False" and pluggy_imported == "False"


def test_duplicate_strategy_names_both_plugins(manager):
    class Clash:
        @casml.hookimpl
        def casml_register(self, registry):
            registry.add_retrieval(EveryCase)  # fine
            registry.add_strategy(type("Radius2", (RadiusRetrieval,), {}))  # named "radius"

    with pytest.raises(PluginLoadError) as info:
        manager.register(Clash(), "clash")
    assert info.value.plugin == "clash"
    assert "'radius'" in str(info.value) and "'casml'" in str(info.value)
    # nothing of a failed plugin stays behind
    assert not manager.has_plugin("clash")
    assert manager.registry.names("retrieval") == ["knn", "radius"]


def test_duplicate_plugin_name(manager):
    manager.register(Contributor(), "contrib")
    with pytest.raises(PluginLoadError, match="contrib"):
        manager.register(Contributor(), "contrib")


def test_wrong_kind_is_refused(manager):
    class Wrong:
        @casml.hookimpl
        def casml_register(self, registry):
            registry.add_scoring(EveryCase)

    with pytest.raises(PluginLoadError, match="kind 'retrieval', not 'scoring'") as info:
        manager.register(Wrong(), "wrong")
    assert info.value.plugin == "wrong"


def test_register_hook_that_raises(manager):
    class Broken:
        @casml.hookimpl
        def casml_register(self, registry):
            raise RuntimeError("no GPU here")

    with pytest.raises(PluginLoadError) as info:
        manager.register(Broken(), "broken")
    assert info.value.plugin == "broken"
    assert "casml_register failed: RuntimeError: no GPU here" in str(info.value)


@pytest.mark.parametrize(
    ("exc", "words"),
    [
        (SystemExit(3), "SystemExit: it called sys.exit(3)"),
        (GeneratorExit("closed"), "GeneratorExit: closed"),
    ],
    ids=["sys.exit", "base-exception"],
)
def test_register_hook_that_exits_is_named(manager, exc, words):
    class Exiting:
        @casml.hookimpl
        def casml_register(self, registry):
            raise exc

    with pytest.raises(PluginLoadError) as info:
        manager.register(Exiting(), "exiting")
    assert info.value.plugin == "exiting" and words in str(info.value)
    assert not manager.has_plugin("exiting")


def test_keyboard_interrupt_in_a_plugin_is_not_swallowed(manager):
    class Interrupted:
        @casml.hookimpl
        def casml_register(self, registry):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        manager.register(Interrupted(), "interrupted")


def test_misspelled_hook_fails_check_pending(manager):
    class Typo:
        @casml.hookimpl
        def casml_run_strat(self, config):
            pass

    manager.register(Typo(), "typo")
    with pytest.raises(PluginLoadError) as info:
        manager.check_pending()
    assert info.value.plugin == "typo" and "casml_run_strat" in str(info.value)


def test_hook_with_an_unknown_argument_is_refused(manager):
    class BadArgs:
        @casml.hookimpl
        def casml_unit_finished(self, unit, recrod):
            pass

    with pytest.raises(PluginLoadError, match="recrod") as info:
        manager.register(BadArgs(), "badargs")
    assert info.value.plugin == "badargs"


def test_plugin_backend_with_params_model(manager):
    from casml.backends import BaseParams

    class ToyParams(BaseParams):
        speed: float = Field(1.0, gt=0, description="Speed, m/s (> 0).")

    class ToyPlugin:
        @casml.hookimpl
        def casml_register(self, registry):
            registry.add_backend("toy", "toy_robot:ToyBackend", params_model=ToyParams)

    manager.register(ToyPlugin(), "toy")
    assert "toy" in manager.registry.names("backend")
    assert manager.registry.owner("backend", "toy") == "toy"
    assert manager.registry.get("backend", "toy").params_model() is ToyParams
    config = validate_config({**MINIMAL, "backend": {"name": "toy"}}, plugin_manager=manager)
    assert config.backend.speed == 1.0
    with pytest.raises(ConfigError) as info:
        validate_config(
            {**MINIMAL, "backend": {"name": "toy", "speed": -1}}, plugin_manager=manager
        )
    assert info.value.errors[0].path == "backend.speed"
    with pytest.raises(PluginLoadError, match="'toy' from plugin 'again' is already registered"):
        manager.register(ToyPlugin(), "again")


def test_make_backend_builds_the_given_registrys_backends(manager):
    """casml.make_backend resolves names in the registry given, else in the built-in one."""

    class Alias:
        @casml.hookimpl
        def casml_register(self, registry):
            registry.add_backend("quiet_arm", "casml.backends.mujoco_nao:MujocoNaoBackend")

    manager.register(Alias(), "alias")
    with casml.make_backend("quiet_arm", registry=manager.registry, servo_noise=0.0) as arm:
        assert arm.reset(seed=0).shape == (3,)
    with pytest.raises(ValueError, match=r"unknown backend 'quiet_arm'.*'mujoco'"):
        casml.make_backend("quiet_arm")
    manager.unregister("alias")
    with pytest.raises(ValueError, match=r"unknown backend 'quiet_arm'.*'mujoco'"):
        casml.make_backend("quiet_arm", registry=manager.registry)


def test_unregister_removes_contributions(manager):
    manager.register(Contributor(), "contrib")
    before = build_run_config(manager)
    manager.unregister("contrib")
    assert manager.registry.names("retrieval") == ["knn", "radius"]
    assert build_run_config(manager) is not before
    with pytest.raises(KeyError, match="nothing"):
        manager.unregister("nothing")


def test_observer_only_plugin_keeps_the_schema(manager):
    class Quiet:
        @casml.hookimpl
        def casml_run_end(self, result):
            pass

    schema_class = build_run_config(manager)
    manager.register(Quiet(), "quiet")
    manager.unregister("quiet")
    assert build_run_config(manager) is schema_class


# -- observer hooks --------------------------------------------------------------------------------


class Recorder:
    def __init__(self):
        self.calls = []

    @casml.hookimpl
    def casml_run_start(self, config, output_dir, units):
        self.calls.append(("run_start", config, output_dir, tuple(units)))

    @casml.hookimpl
    def casml_trajectory(self, unit, role, index, states, actions, candidates):
        self.calls.append(("trajectory", unit, role, index, states.shape, candidates))

    @casml.hookimpl
    def casml_prediction_failure(self, unit, step):  # fewer arguments than the spec
        self.calls.append(("failure", unit, step))

    @casml.hookimpl
    def casml_unit_finished(self, unit, record):
        self.calls.append(("unit", unit, record))

    @casml.hookimpl
    def casml_run_end(self, result):
        self.calls.append(("end", result))


def test_facade_calls_every_observer_hook(manager, tmp_path):
    recorder = Recorder()
    manager.register(recorder, "recorder")
    manager.run_start(config="cfg", output_dir=tmp_path, units=["u0", "u1"])
    manager.trajectory(
        unit="u0", role="sampled", index=2, states=np.zeros((4, 3)), actions=np.zeros((3, 3))
    )
    manager.prediction_failure(unit="u0", attempt=1, step=7, state=np.zeros(3))
    manager.unit_finished(unit="u0", record={"n_cases": 5})
    manager.run_end(result="done")
    assert recorder.calls == [
        ("run_start", "cfg", tmp_path, ("u0", "u1")),
        ("trajectory", "u0", "sampled", 2, (4, 3), None),
        ("failure", "u0", 7),
        ("unit", "u0", {"n_cases": 5}),
        ("end", "done"),
    ]
    info = next(i for i in manager.list_plugins() if i.name == "recorder")
    assert info.origin == "registered" and "casml_trajectory" in info.hooks


def test_observer_that_raises_is_named(manager):
    class Fine:
        @casml.hookimpl
        def casml_unit_finished(self, unit):
            pass

    class Faulty:
        @casml.hookimpl
        def casml_unit_finished(self, unit, record):
            return record["missing"]

    manager.register(Fine(), "fine")
    manager.register(Faulty(), "faulty")
    with pytest.raises(PluginLoadError) as info:
        manager.unit_finished(unit="u", record={})
    assert info.value.plugin == "faulty"
    assert "hook casml_unit_finished raised KeyError" in str(info.value)


# -- entry points ----------------------------------------------------------------------------------


@pytest.fixture
def distributions(tmp_path, monkeypatch):
    """Two distributions on sys.path: a working plugin 'goodplug' and a broken one 'badplug'."""
    make_distribution(
        tmp_path,
        "casml-goodplug",
        {"goodplug": "casml_goodplug_mod"},
        {
            "casml_goodplug_mod": """
                import casml
                from casml.plugins.strategies.retrieval import RadiusRetrieval

                class WideRadius(RadiusRetrieval):
                    name = "wide"

                @casml.hookimpl
                def casml_register(registry):
                    registry.add_retrieval(WideRadius)
            """
        },
    )
    make_distribution(tmp_path, "casml-badplug", {"badplug": "casml_badplug_missing_module"}, {})
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for name in ("casml_goodplug_mod",):
        sys.modules.pop(name, None)


def test_entry_point_that_calls_sys_exit_is_reported_by_name(tmp_path, monkeypatch, capsys):
    from casml.runs.cli.app import main

    make_distribution(
        tmp_path,
        "casml-exiter",
        {"exiter": "casml_exiter_mod"},
        {"casml_exiter_mod": "raise SystemExit(3)\n"},
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(PluginLoadError) as info:
        PluginManager()
    assert info.value.plugin == "exiter" and "sys.exit(3)" in str(info.value)
    assert "CASML_DISABLE_PLUGINS=exiter" in str(info.value)  # how to skip it
    assert main(["plugins"]) == 1  # not 3, and not silent
    err = capsys.readouterr().err
    assert "plugin 'exiter'" in err and "SystemExit" in err
    assert main(["--disable-plugins", "plugins"]) == 0


def test_broken_entry_point_is_reported_by_name(distributions):
    with pytest.raises(PluginLoadError) as info:
        PluginManager()
    assert info.value.plugin == "badplug"
    assert "failed to import entry point 'casml_badplug_missing_module'" in str(info.value)
    assert "ModuleNotFoundError" in str(info.value)


@pytest.mark.parametrize("value", ["badplug", "badplug, other"])
def test_environment_blocks_plugins_by_name(distributions, monkeypatch, value):
    monkeypatch.setenv("CASML_DISABLE_PLUGINS", value)
    manager = PluginManager()
    assert manager.is_blocked("badplug") and not manager.has_plugin("badplug")
    info = next(i for i in manager.list_plugins() if i.name == "goodplug")
    assert info.origin == "entry point" and info.distribution == "casml-goodplug 1.0"
    assert manager.registry.owner("retrieval", "wide") == "goodplug"


@pytest.mark.parametrize("value", ["1", "all", "true"])
def test_environment_disables_every_third_party_plugin(distributions, monkeypatch, value):
    monkeypatch.setenv("CASML_DISABLE_PLUGINS", value)
    assert [i.name for i in PluginManager().list_plugins()] == ["casml"]


def test_argument_disables_third_party_plugins(distributions):
    assert [i.name for i in PluginManager(load_entrypoints=False).list_plugins()] == ["casml"]
    manager = PluginManager(blocked=["badplug"])
    assert manager.has_plugin("goodplug")
    assert (manager.load_entrypoints, manager.blocked) == (True, ("badplug",))


def test_a_given_manager_is_the_only_one_used(distributions, tmp_path):
    """load_config, validate_config and json_schema use the manager given, and build none.

    Building one would load every entry point, the broken 'badplug' among them.
    """
    manager = PluginManager(load_entrypoints=False)
    config = casml.load_config(ROOT / "configs" / "smoke.yaml", ["seed=4"], plugin_manager=manager)
    assert config.seed == 4
    validate_config(MINIMAL, plugin_manager=manager)
    json_schema(manager)
    with pytest.raises(ConfigError):
        casml.load_config(tmp_path / "missing.yaml", plugin_manager=manager)
    # without one: the built-ins only, still no entry point
    assert casml.load_config(ROOT / "configs" / "smoke.yaml").seed == 0
    json_schema()


# -- docs ------------------------------------------------------------------------------------------


def test_hooks_doc_is_up_to_date():
    committed = (ROOT / "docs" / "hooks.md").read_text(encoding="utf-8")
    assert committed == hooks_reference(), (
        "docs/hooks.md is stale: run `python -m casml.schemas.reference docs`"
    )
