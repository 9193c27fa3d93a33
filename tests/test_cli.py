"""The ``casml`` command: sub-commands, exit codes 0/2/1, clean messages on stderr."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import yaml

import casml
import casml.runs.cli
from casml.runs.cli.app import main

ROOT = Path(__file__).resolve().parents[1]

TINY = """\
experiment: {kind: approximation, n_instances: 2, n_train: 3}
policies: {policy: {kind: random, n_steps: 12, seed: 0}}
model: {preset: paper, retrieval: {name: radius, radius: 0.01}}
logging: {rerun: {enabled: false}, progress: false}
executor: {backend: sequential, n_jobs: 1}
figure_formats: []
"""


@pytest.fixture(autouse=True)
def builtins_only(monkeypatch):
    """Run every command with the built-ins only (each command builds its own manager)."""
    monkeypatch.setenv("CASML_DISABLE_PLUGINS", "1")


@pytest.fixture
def tiny(tmp_path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY + f"output: {tmp_path / 'out'}\n")
    return path


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"casml {casml.__version__}"


@pytest.mark.parametrize(
    "argv",
    [[], ["fly"], ["run"], ["validate"], ["schema", "--indent", "x"], ["run", "c.yaml", "--bogus"]],
    ids=[
        "nothing",
        "unknown-command",
        "run-no-config",
        "validate-no-config",
        "bad-int",
        "bad-flag",
    ],
)
def test_bad_usage_exits_2(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "usage: casml" in err and "error:" in err and "Traceback" not in err


def test_validate_good_config(tiny, capsys):
    assert main(["validate", str(tiny)]) == 0
    out = capsys.readouterr().out
    assert (
        "valid (approximation experiment on mujoco; model casml (radius, cosine, casml, hmm)" in out
    )
    assert main(["validate", str(tiny), "--quiet"]) == 0
    assert capsys.readouterr().out == ""


def test_validate_show_prints_a_resolved_config_that_validates(tiny, tmp_path, capsys):
    assert main(["validate", str(tiny), "--show", "--set", "model.scoring.n_states=3"]) == 0
    resolved = yaml.safe_load(capsys.readouterr().out)
    assert resolved["model"]["scoring"] == {
        **casml.CASML.paper().get_config()["scoring"],
        "n_states": 3,
    }
    again = tmp_path / "resolved.yaml"
    again.write_text(yaml.safe_dump(resolved))
    assert main(["validate", str(again), "--quiet"]) == 0
    # and the JSON Schema that `casml schema` prints accepts it, every default filled in
    import jsonschema

    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    jsonschema.Draft202012Validator(schema).validate(resolved)


def test_validate_bad_config_exits_2_naming_every_field(tiny, capsys):
    code = main(
        ["validate", str(tiny), "--set", "model.retrieval.radius=-1", "--set", "seed=minus"]
    )
    assert code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err
    assert err.startswith("casml validate: invalid configuration in")
    assert "model.retrieval.radius" in err and "seed" in err and "(2 problems)" in err
    assert "Traceback" not in err and "pydantic" not in err


def test_validate_unreadable_and_invalid_yaml(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "none.yaml")]) == 2
    assert "cannot read the config file" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiment: {kind: approximation\n")
    assert main(["validate", str(bad)]) == 2
    assert "invalid YAML" in capsys.readouterr().err


def test_bad_override_syntax_exits_2(tiny, capsys):
    assert main(["validate", str(tiny), "--set", "model.retrieval.radius"]) == 2
    assert "override 'model.retrieval.radius' has no '='" in capsys.readouterr().err


def test_every_problem_of_the_overrides_at_once(tiny, capsys):
    code = main(["validate", str(tiny), "--set", "nonsense", "--set", "model.retrieval.radius=-1"])
    assert code == 2
    err = capsys.readouterr().err
    assert "(2 problems)" in err and "nonsense" in err and "model.retrieval.radius" in err


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("a: &a [*a]\n", "recursive YAML alias"),
        ("a: " + "[" * 3000 + "]" * 3000 + "\n", "nested too deeply"),
    ],
    ids=["recursive-alias", "deep"],
)
def test_yaml_that_cannot_be_a_config_exits_2(tmp_path, capsys, text, words):
    path = tmp_path / "r.yaml"
    path.write_text(text)
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert words in err and "RecursionError" not in err


def test_validate_reads_the_policy_file(tiny, tmp_path, capsys):
    (tmp_path / "garbage.csv").write_text("a,b,c\nx,y,z\n")
    config = tmp_path / "file.yaml"
    config.write_text(
        tiny.read_text().replace(
            "{kind: random, n_steps: 12, seed: 0}", "{kind: file, path: garbage.csv}"
        )
    )
    assert main(["validate", str(config)]) == 2
    err = capsys.readouterr().err
    assert "policies.policy.path (line 2): unusable policy file" in err and "garbage.csv" in err


def test_schema_prints_the_json_schema(capsys):
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["title"] == "casml run config"
    assert {"experiment", "backend", "policies", "model"} <= set(schema["properties"])


def test_plugins_lists_strategies_backends_and_parameters(capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("casml  (builtin; casml.plugins.table)")
    assert (
        "retrieval strategy 'radius'  (casml.plugins.strategies.retrieval:RadiusRetrieval)" in out
    )
    assert "radius: float | RelativeDistance = default 0.001  Retrieval radius (> 0)." in out
    assert "rho: float = default 0.97" in out
    assert "covariance_type: {'full', 'diag', 'spherical', 'tied'} = default 'full'" in out
    assert "backend 'mujoco'  (casml.backends.mujoco_nao:MujocoNaoBackend)" in out
    assert "servo_noise: float = default" in out


def test_plugins_json(capsys):
    assert main(["plugins", "--json"]) == 0
    (builtin,) = json.loads(capsys.readouterr().out)
    kinds = {(s["kind"], s["name"]) for s in builtin["contributions"]}
    assert ("scoring", "hmm") in kinds and ("retrieval", "knn") in kinds
    assert ("model", "casml") in kinds and ("experiment", "radius_sweep") in kinds
    knn = next(s for s in builtin["contributions"] if s["name"] == "knn")
    assert knn["params"][0] == {
        "name": "k",
        "type": "int",
        "required": False,
        "default": 5,
        "description": "Number of nearest cases to retrieve (a count, >= 1).",
    }


def test_run_with_a_bad_config_exits_2(tiny, capsys):
    assert main(["run", str(tiny), "--set", "model.reuse.rho=3"]) == 2
    assert "model.reuse.rho" in capsys.readouterr().err


def test_run_out_that_is_a_file_exits_2(tiny, tmp_path, capsys):
    taken = tmp_path / "taken.txt"
    taken.write_text("x")
    assert main(["run", str(tiny), "--out", str(taken)]) == 2
    err = capsys.readouterr().err
    assert "output" in err and "existing file" in err


@pytest.mark.parametrize("how", ["--out", "--set"])
def test_run_out_under_a_file_exits_2(tiny, tmp_path, capsys, how):
    taken = tmp_path / "taken.txt"
    taken.write_text("x")
    target = taken / "sub"
    args = ["--out", str(target)] if how == "--out" else ["--set", f"output={target}"]
    assert main(["run", str(tiny), "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert "output" in err and f"{taken} is a file" in err and "NotADirectoryError" not in err


def test_run_output_dir_under_a_file_is_a_config_error(tiny, tmp_path):
    taken = tmp_path / "taken.txt"
    taken.write_text("x")
    with pytest.raises(casml.ConfigError, match="is a file"):
        casml.run(str(tiny), output_dir=taken / "sub", quiet=True)


def test_run_succeeds_and_writes_results(tiny, tmp_path, capsys):
    out = tmp_path / "elsewhere"
    assert main(["run", str(tiny), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"results in {out}" in printed and "position" in printed and " mm" in printed
    assert (out / "results.json").is_file()
    # -q hides the bars and the info messages, not the result
    assert main(["run", str(tiny), "--out", str(out), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.out == printed and captured.err == ""
    assert main(["run", str(tiny), "--out", str(out), "--quiet", "--no-summary"]) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""


def test_failed_run_exits_1_naming_the_plugin(tiny, tmp_path, capsys, monkeypatch):
    """An installed observer plugin that raises: the command's own manager loaded it."""
    site = tmp_path / "site"
    dist = site / "casml_faulty-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: casml-faulty\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[casml]\nfaulty-sink = casml_faulty_sink\n")
    (site / "casml_faulty_sink.py").write_text(
        "import casml\n\n@casml.hookimpl\ndef casml_run_start(units):\n"
        "    raise RuntimeError('disk full')\n"
    )
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.delenv("CASML_DISABLE_PLUGINS")
    assert main(["run", str(tiny), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "plugin 'faulty-sink'" in err and "disk full" in err and "Traceback" not in err


def test_disable_plugins_flag(tiny, capsys, monkeypatch):
    monkeypatch.delenv("CASML_DISABLE_PLUGINS")
    assert main(["--disable-plugins", "plugins", "--json"]) == 0
    assert [p["name"] for p in json.loads(capsys.readouterr().out)] == ["casml"]


@pytest.mark.slow
def test_console_script(tiny):
    """The installed ``casml`` entry point: exit codes and stderr in a real process."""
    exe = Path(sys.executable).with_name("casml")
    done = subprocess.run([str(exe), "--version"], capture_output=True, text=True, check=False)
    assert (done.returncode, done.stdout.strip()) == (0, f"casml {casml.__version__}")
    done = subprocess.run(
        [str(exe), "validate", str(tiny), "--set", "experiment.n_instances=0"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2
    assert "experiment.n_instances" in done.stderr and "Traceback" not in done.stderr


# -- set-up and the command line (issue 12) --------------------------------------------------


def _fresh(code: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, *args, "-c", code], capture_output=True, text=True, check=False
    )


@pytest.mark.slow
def test_importing_the_command_loads_no_heavy_module():
    """``casml --help`` imports the standard library only (measured: ~0.1 s, was ~2.5 s)."""
    heavy = ("numpy", "scipy", "sklearn", "pydantic", "matplotlib", "hmmlearn", "yaml", "tqdm")
    code = f"import sys, casml.runs.cli; print(sorted(m for m in {heavy!r} if m in sys.modules))"
    done = _fresh(code)
    assert (done.returncode, done.stdout.strip(), done.stderr) == (0, "[]", "")


@pytest.mark.slow
def test_approximate_and_rollout_stay_the_functions_when_imported_lazily():
    code = (
        "import sys, types, casml\n"
        "assert 'casml.learner.approximate' not in sys.modules and 'numpy' not in sys.modules\n"
        "assert isinstance(casml.rollout, types.FunctionType)\n"  # resolves casml.rollout
        "import casml.learner.approximate, casml.sources.simulation\n"  # bind no casml.<function>
        "from casml import approximate_many, sample_trajectories\n"
        "mod = sys.modules['casml.learner.approximate']\n"
        "assert casml.approximate is mod.approximate and approximate_many is mod.approximate_many\n"
        "assert casml.rollout is sys.modules['casml.sources.simulation'].rollout\n"
        "print('ok')\n"
    )
    done = _fresh(code)
    assert (done.returncode, done.stdout.strip(), done.stderr) == (0, "ok", "")


@pytest.mark.slow
def test_python_dash_m_casml(tiny):
    run = [sys.executable, "-m", "casml"]
    done = subprocess.run([*run, "--version"], capture_output=True, text=True, check=False)
    assert (done.returncode, done.stdout.strip()) == (0, f"casml {casml.__version__}")
    done = subprocess.run(
        [*run, "validate", str(tiny), "--set", "seed=-1"], capture_output=True, text=True
    )
    assert done.returncode == 2 and "seed" in done.stderr


@pytest.mark.slow
def test_closed_standard_output_ends_quietly_with_141():
    """``casml schema | head``: the reader leaves before the writer is done."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "casml", "schema", "--indent", "40"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.read(10)
    proc.stdout.close()  # long before the schema (over 64 KiB at this indent) is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141
    assert err == ""


class _ClosedPipe:
    """A standard output whose reader has gone."""

    def write(self, text: str) -> int:
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self) -> None:
        raise BrokenPipeError(32, "Broken pipe")


def test_closed_standard_output_in_process(monkeypatch, capsys):
    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    assert main(["plugins"]) == 141
    assert capsys.readouterr().err == ""


def test_common_options_after_the_command(tiny, capsys, monkeypatch):
    monkeypatch.delenv("CASML_DISABLE_PLUGINS")
    assert main(["plugins", "--json", "--disable-plugins"]) == 0
    assert [p["name"] for p in json.loads(capsys.readouterr().out)] == ["casml"]
    assert main(["validate", str(tiny), "-q", "-v", "--disable-plugins"]) == 0
    assert "casml: debug: plugins: casml (builtin)" in capsys.readouterr().err
    assert main(["validate", str(tiny), "--log-level", "WARNING", "--disable-plugins"]) == 0

    def broken(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr("casml.runs.cli.app._cmd_schema", broken)
    assert main(["schema", "--traceback"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "RuntimeError: a bug" in err and "--traceback for" not in err
    assert main(["--traceback", "schema"]) == 1
    assert "Traceback" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("raised", "message"),
    [
        (RuntimeError("a bug"), "failed: RuntimeError: a bug (run with --traceback for details)"),
        (casml.CasmlError("the folder holds another run"), "failed: the folder holds another run"),
        (PermissionError(13, "Permission denied", "/out/x"), "failed: Permission denied: /out/x"),
        (casml.PluginLoadError("p", "cannot import"), "plugin 'p': cannot import"),
    ],
    ids=["bug", "casml-error", "os-error", "plugin"],
)
def test_only_unexpected_errors_suggest_the_traceback(raised, message, capsys, monkeypatch):
    def fail(args):
        raise raised

    monkeypatch.setattr("casml.runs.cli.app._cmd_schema", fail)
    assert main(["schema"]) == 1
    assert capsys.readouterr().err == f"casml schema: {message}\n"


def test_warnings_are_one_message_line(capsys, monkeypatch):
    from casml.plugins.sinks.rerun import RerunStreamWarning

    def warn(args):
        message = "logging.rerun.connect: the viewer went away"
        warnings.warn(message, RerunStreamWarning, stacklevel=1)
        warnings.warn("something foreign", UserWarning, stacklevel=1)
        return 0

    monkeypatch.setattr("casml.runs.cli.app._cmd_schema", warn)
    assert main(["schema"]) == 0
    assert capsys.readouterr().err == (
        "casml: warning: logging.rerun.connect: the viewer went away\n"
        "casml: warning: UserWarning: something foreign\n"
    )
    assert main(["schema", "--log-level", "error"]) == 0
    assert capsys.readouterr().err == ""
    import logging

    assert not logging.getLogger("casml").handlers  # the command put everything back
    assert warnings.showwarning is not casml.runs.cli.app._show_warning


def test_plugins_prints_readable_types(capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert "servo_drift: tuple[float, float, float, float, float] = default" in out
    assert "Annotated" not in out and "FieldInfo" not in out


# -- clean standard streams (issue 13) -------------------------------------------------------


@pytest.mark.slow
def test_building_the_pybullet_backend_prints_nothing():
    """PyBullet's import prints 'pybullet build time: ...' from C (on stderr since 3.0.9)."""
    pytest.importorskip("pybullet")
    code = (
        "import numpy as np, casml\n"
        "with casml.make_backend('pybullet') as arm:\n"
        "    arm.reset(seed=0)\n"
        "    arm.step([0.0, 0.0, 0.004])\n"
        "    arm.forward_kinematics(np.zeros(5))\n"
        "print('done')\n"
    )
    done = _fresh(code)
    assert (done.returncode, done.stdout, done.stderr) == (0, "done\n", "")


def test_quiet_stdout_discards_file_descriptor_writes_and_restores_them(capfd):
    import os

    from casml.backends._quiet import quiet_stdout

    os.write(1, b"before\n")
    with quiet_stdout(stderr=True):
        os.write(1, b"C-level stdout\n")
        os.write(2, b"C-level stderr\n")
    with quiet_stdout():
        os.write(2, b"stderr stays\n")
    os.write(1, b"after\n")
    assert capfd.readouterr() == ("before\nafter\n", "stderr stays\n")


def test_run_overwrite_writes_into_a_folder_casml_did_not_make(tiny, tmp_path, capsys):
    """The refusal says 'casml run --overwrite'; the flag exists."""
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("kept")
    assert main(["run", str(tiny), "--out", str(out), "-q"]) == 1
    err = capsys.readouterr().err
    assert "not a casml run folder" in err and "--overwrite" in err and "Traceback" not in err
    assert main(["run", str(tiny), "--out", str(out), "-q", "--overwrite"]) == 0
    assert (out / "results.json").is_file() and (out / "notes.txt").read_text() == "kept"


def test_switching_a_strategy_on_the_command_line_says_what_it_dropped(tiny, capsys):
    assert main(["validate", str(tiny), "--set", "model.retrieval.name=knn"]) == 0
    captured = capsys.readouterr()
    assert "model casml (knn, " in captured.out
    assert captured.err == (
        "casml: override model.retrieval.name=knn: dropped model.retrieval.radius (0.01), a "
        "parameter of the retrieval strategy 'radius' that 'knn' does not take\n"
    )
    assert main(["validate", str(tiny), "-q", "--set", "model.retrieval.name=knn"]) == 0
    assert capsys.readouterr() == ("", "")  # -q: no info messages
    argv = ["validate", str(tiny), "--set", "model.retrieval={name: knn, k: 3}", "--show"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert yaml.safe_load(captured.out)["model"]["retrieval"]["k"] == 3 and captured.err == ""


def test_progress_is_plain_lines_off_a_terminal_and_a_resume_says_so(tiny, tmp_path, capsys):
    """Standard error here is no terminal (a log file, CI): no tqdm carriage returns."""
    out = tmp_path / "progress"
    argv = ["run", str(tiny), "--out", str(out), "--set", "logging.progress=true", "--no-summary"]
    assert main(argv) == 0
    lines = capsys.readouterr().err.splitlines()
    assert "\r" not in "".join(lines)
    assert [line.rpartition(" [")[0] for line in lines] == [
        "approximation: 0/2 units (0%)",
        "approximation: 1/2 units (50%), failures 0",
        "approximation: 2/2 units (100%), failures 0",
    ]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"casml: resuming {out}: 2 of 2 units already done\n")
    assert "approximation: 2/2 units (100%)" in err
    assert main([*argv, "-q"]) == 0  # no bar, no info message
    assert capsys.readouterr().err == ""


def test_a_run_in_which_no_unit_completes_exits_1_and_says_why(tmp_path, capsys):
    """Issue 19's command: one held-out sequence per unit, none approximated to its end."""
    out = tmp_path / "none"
    argv = ["run", str(ROOT / "configs" / "dataset" / "example.yaml"), "--out", str(out), "-q"]
    argv += ["--set", "experiment.split=groups", "--set", "experiment.n_test=1"]
    argv += ["--set", "experiment.max_attempts=2", "--set", "logging.rerun.enabled=false"]
    assert main(argv) == 1
    captured = capsys.readouterr()
    assert "units  n = 2 units, 0 complete; 4 failed attempts, retried" in captured.out
    assert "no unit completed" in captured.err and "NoPrediction" in captured.err
    assert "max_attempts" in captured.err and str(out / "units") in captured.err


def test_the_summary_of_a_sweep_is_per_radius(tmp_path, capsys):
    """Issue 19: one line per group, not one mean over every radius."""
    config = tmp_path / "sweep.yaml"
    config.write_text(
        TINY.replace("kind: approximation", "kind: radius_sweep, radii: [0.005, 0.01]")
        + f"output: {tmp_path / 'out'}\n"
    )
    assert main(["run", str(config), "-q"]) == 0
    out = capsys.readouterr().out.splitlines()
    groups = [line for line in out if line.startswith("  r0.0")]
    assert [g.split()[0] for g in groups] == ["r0.005", "r0.01"]
    assert all("(n = 2 units" in g for g in groups)
    assert any(line.startswith("  all groups  (n = 4 units") for line in out)
    assert sum(line.strip().startswith("position") for line in out) == 2
