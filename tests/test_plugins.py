"""The plugin manager: built-ins, inline plugins, entry points, errors by name, observer hooks."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from pydantic import Field

import casml
from casml.errors import ConfigError, PluginLoadError
from casml.plugins import BUILTIN_STRATEGIES, get_strategy_registry
from casml.plugins.manager import (
    PluginManager,
    get_plugin_manager,
    set_plugin_manager,
)
from casml.plugins.retrieval import RadiusRetrieval
from casml.schemas import build_run_config, json_schema
from casml.schemas.loading import validate_config
from casml.schemas.reference import hooks_reference
from casml.strategies import Params, Strategy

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
    assert (info.name, info.origin, info.module) == ("casml", "builtin", "casml.plugins.builtin")
    assert set(info.strategies) == set(BUILTIN_STRATEGIES)
    assert manager.strategies.names("retrieval") == ["knn", "radius"]
    assert manager.strategies.owner("scoring", "hmm") == "casml"
    assert manager.backends.names() == ["mujoco", "pybullet"]
    assert info.hooks == ("casml_register",)


def test_strategy_registry_comes_from_the_default_manager():
    assert get_strategy_registry() is get_plugin_manager().strategies


def test_set_plugin_manager_replaces_and_restores(manager):
    previous = set_plugin_manager(manager)
    try:
        assert get_plugin_manager() is manager
    finally:
        set_plugin_manager(previous)
    assert get_plugin_manager() is previous


# -- inline plugins --------------------------------------------------------------------------------


def test_inline_plugin_contributes_a_strategy_to_the_model_and_schema(manager):
    generation = manager.generation
    assert manager.register(Contributor(), "contrib") == "contrib"
    assert manager.generation == generation + 1
    assert manager.strategies.names("retrieval") == ["every", "knn", "radius"]
    assert manager.strategies.owner("retrieval", "every") == "contrib"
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
    # and the process-wide schema knows nothing of it
    assert (
        "RetrievalEverySection" not in json_schema(PluginManager(load_entrypoints=False))["$defs"]
    )


def test_plugin_strategy_in_a_model(manager):
    manager.register(Contributor(), "contrib")
    previous = set_plugin_manager(manager)
    try:
        states = np.cumsum(np.full((11, 3), 0.001), axis=0)
        actions = np.full((10, 3), 0.001)
        model = casml.CASML(retrieval={"name": "every", "limit": 50}).fit(
            [casml.Trajectory(states, actions)]
        )
        assert model.get_config()["retrieval"] == {"name": "every", "limit": 50}
        assert len(model.successors(states[0], actions[0]).states) >= 1
    finally:
        set_plugin_manager(previous)


RUN = {
    "experiment": {"kind": "approximation", "n_instances": 2, "n_train": 3},
    "policies": {"policy": {"kind": "random", "n_steps": 12, "seed": 0}},
    "model": {"retrieval": {"name": "every", "limit": 50}},
    "logging": {"rerun": {"enabled": False}, "progress": False},
}


def test_run_builds_the_model_with_the_given_manager(manager, tmp_path):
    """casml.run(config, plugin_manager=pm) uses pm's strategies, not the process-wide ones."""
    from casml.plugins.manager import current_plugin_manager

    manager.register(Contributor(), "contrib")
    before = current_plugin_manager()
    config = validate_config(
        {**RUN, "executor": {"backend": "sequential"}, "output": str(tmp_path / "seq")},
        plugin_manager=manager,
    )
    result = casml.run(config, plugin_manager=manager, quiet=True)
    assert result.n_computed == 2 and result.metrics["position"]["mean"] is not None
    assert current_plugin_manager() is before  # restored
    # the process-wide manager has no 'every' strategy
    with pytest.raises(ConfigError, match="unknown retrieval strategy 'every'"):
        casml.run(config, quiet=True, output_dir=tmp_path / "default")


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
    from casml.runner import _in_process_plugins

    manager.register(Contributor(), "contrib")
    builtin = validate_config(MINIMAL, plugin_manager=manager).model_dump(mode="json")
    assert _in_process_plugins(manager, builtin) == []
    every = validate_config(
        {**MINIMAL, "model": {"retrieval": {"name": "every"}}}, plugin_manager=manager
    ).model_dump(mode="json")
    assert _in_process_plugins(manager, every) == ["contrib"]


def test_workers_use_the_given_managers_entry_point_choice(tmp_path):
    """A loky run with PluginManager(load_entrypoints=False) never loads a broken entry point."""
    import os
    import subprocess

    site = tmp_path / "site"
    make_distribution(site, "casml-broken", {"broken": "casml_broken_missing"}, {})
    script = tmp_path / "run.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import casml
            from casml.plugins.manager import PluginManager

            manager = PluginManager(load_entrypoints=False)
            config = casml.load_config(
                {str(ROOT / "configs" / "smoke.yaml")!r},
                ["experiment.n_instances=2", "experiment.n_train=3",
                 "logging.rerun.enabled=false", "executor.backend=loky", "executor.n_jobs=2",
                 "output={tmp_path / "out"}"],
                plugin_manager=manager,
            )
            print("computed", casml.run(config, plugin_manager=manager, quiet=True).n_computed)
            """
        )
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    env.pop("CASML_DISABLE_PLUGINS", None)
    done = subprocess.run(
        [sys.executable, str(script)],
        capture_output=True,
        text=True,
        env=env,
        check=False,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "computed 2" in done.stdout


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
    assert manager.strategies.names("retrieval") == ["knn", "radius"]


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
    assert manager.backends.names() == ["mujoco", "pybullet", "toy"]
    assert manager.backend_params_model("toy") is ToyParams
    config = validate_config({**MINIMAL, "backend": {"name": "toy"}}, plugin_manager=manager)
    assert config.backend.speed == 1.0
    with pytest.raises(ConfigError) as info:
        validate_config(
            {**MINIMAL, "backend": {"name": "toy", "speed": -1}}, plugin_manager=manager
        )
    assert info.value.errors[0].path == "backend.speed"
    with pytest.raises(PluginLoadError, match="'toy' from plugin 'again' is already registered"):
        manager.register(ToyPlugin(), "again")


def test_make_backend_builds_the_current_managers_backends(manager):
    """casml.make_backend resolves names in the process-wide manager, and only there."""

    class Alias:
        @casml.hookimpl
        def casml_register(self, registry):
            registry.add_backend("quiet_arm", "casml.backends.mujoco_nao:MujocoNaoBackend")

    manager.register(Alias(), "alias")
    previous = set_plugin_manager(manager)
    try:
        assert casml.backends.get_backend_registry() is manager.backends
        with casml.make_backend("quiet_arm", servo_noise=0.0) as arm:
            assert arm.reset(seed=0).shape == (3,)
        manager.unregister("alias")
        with pytest.raises(ValueError, match=r"unknown backend 'quiet_arm'.*'mujoco'"):
            casml.make_backend("quiet_arm")
    finally:
        set_plugin_manager(previous)
    assert "quiet_arm" not in casml.backends.get_backend_registry().names()


def test_unregister_removes_contributions(manager):
    manager.register(Contributor(), "contrib")
    before = build_run_config(manager)
    manager.unregister("contrib")
    assert manager.strategies.names("retrieval") == ["knn", "radius"]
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
                from casml.plugins.retrieval import RadiusRetrieval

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
    from casml.cli import main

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
    previous = set_plugin_manager(None)
    try:
        assert main(["plugins"]) == 1  # not 3, and not silent
    finally:
        set_plugin_manager(previous)
    err = capsys.readouterr().err
    assert "plugin 'exiter'" in err and "SystemExit" in err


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
    assert manager.strategies.owner("retrieval", "wide") == "goodplug"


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
    """load_config, validate_config and json_schema never create the process-wide manager.

    Creating it would load every entry point, the broken 'badplug' among them.
    """
    from casml.plugins.manager import current_plugin_manager

    previous = set_plugin_manager(None)
    try:
        manager = PluginManager(load_entrypoints=False)
        config = casml.load_config(
            ROOT / "configs" / "smoke.yaml", ["seed=4"], plugin_manager=manager
        )
        assert config.seed == 4
        validate_config(MINIMAL, plugin_manager=manager)
        json_schema(manager)
        with pytest.raises(ConfigError):
            casml.load_config(tmp_path / "missing.yaml", plugin_manager=manager)
        assert current_plugin_manager() is None
    finally:
        set_plugin_manager(previous)


def test_the_suite_ignores_plugins_installed_in_the_environment(tmp_path):
    """With a broken plugin on PYTHONPATH, the tests that load entry points still pass.

    conftest.py sets CASML_DISABLE_PLUGINS=1 and hides the entry points
    installed before the session from the tests that delete the variable.
    """
    import os
    import subprocess

    if os.environ.get("CASML_TEST_NESTED"):
        pytest.skip("already inside the nested run")
    site = tmp_path / "site"
    make_distribution(site, "casml-broken", {"broken": "casml_broken_missing"}, {})
    env = {**os.environ, "PYTHONPATH": str(site), "CASML_TEST_NESTED": "1"}
    env.pop("CASML_DISABLE_PLUGINS", None)
    selected = "entry_point or environment or default_manager or manager_is_the_only or good_config"
    done = subprocess.run(
        [
            *(sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"),
            *("tests/test_plugins.py", "tests/test_config.py", "tests/test_example_plugin.py"),
            *("-k", f"({selected} or example) and not ignores_plugins_installed"),
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        check=False,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert " passed" in done.stdout and "skipped" not in done.stdout


# -- docs ------------------------------------------------------------------------------------------


def test_hooks_doc_is_up_to_date():
    committed = (ROOT / "docs" / "hooks.md").read_text(encoding="utf-8")
    assert committed == hooks_reference(), (
        "docs/hooks.md is stale: run `python -m casml.schemas.reference docs`"
    )
