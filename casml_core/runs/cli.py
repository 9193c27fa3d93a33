"""The ``casml`` command: run, validate, schema, plugins, fit, sample, inspect.

``python -m casml`` is the same command.

Exit codes: 0 success, 2 bad usage, an invalid config or an input file that
cannot be read (a data set, a saved model, an action file), 1 a failed run (a
plugin that cannot load, an error during the run), 130 interrupted, 141 when
standard output was closed early (``casml schema | head``: 128 + SIGPIPE,
what a shell reports for any program stopped that way).  Errors are printed
to standard error as one message, without a traceback (``--traceback`` shows
it); only an unexpected error, a bug, suggests ``--traceback``.

What casml says while it works goes through the standard :mod:`logging`
module, logger ``"casml"``; the command gives it a handler on standard error
(the library never does), at level INFO (``-q``: WARNING; ``-v``: DEBUG;
``-vv``: other libraries' messages too; ``--log-level``: any), and turns
warnings into ``casml: warning: <message>`` lines.

This module imports only the standard library at first: ``casml --help``
loads no numpy, pydantic or scikit-learn.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
import traceback
import types
import typing
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TextIO

from casml import __version__

__all__ = [
    "EXIT_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_STDOUT_CLOSED",
    "EXIT_USAGE",
    "build_parser",
    "main",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_STDOUT_CLOSED = 141
"""128 + SIGPIPE: the reader of standard output went away (``casml schema | head``)."""

LOG_LEVELS = ("debug", "info", "warning", "error")

_log = logging.getLogger("casml")


class _Parser(argparse.ArgumentParser):
    """An argparse parser whose usage errors raise instead of exiting."""

    def error(self, message: str) -> Any:
        raise _UsageError(self, message)


class _InputError(Exception):
    """A file named on the command line cannot be read (exit code 2, like a bad config)."""


class _UsageError(Exception):
    def __init__(self, parser: argparse.ArgumentParser, message: str) -> None:
        super().__init__(message)
        self.parser = parser


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``casml`` command."""
    parser = _Parser(
        prog="casml",
        description="Learn a robot's dynamics with CASML and reproduce the paper's experiments.",
    )
    parser.add_argument("--version", action="version", version=f"casml {__version__}")
    _common_options(parser, after_command=False)
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True

    def add_command(name: str, help: str) -> argparse.ArgumentParser:
        sub = commands.add_parser(name, help=help, description=help[:1].upper() + help[1:] + ".")
        _common_options(sub, after_command=True)
        return sub

    def overrides(sub: argparse.ArgumentParser) -> None:
        sub.add_argument(
            "--set",
            dest="overrides",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="override a config value, e.g. --set model.retrieval.radius=0.002 "
            "(VALUE is read as YAML; repeatable)",
        )

    run = add_command("run", "run the experiment a config describes")
    run.add_argument("config", metavar="CONFIG", help="YAML run config")
    overrides(run)
    run.add_argument("--out", metavar="DIR", help="output folder (default: the config's 'output')")
    run.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress bars and no info messages (the summary is still printed)",
    )
    run.add_argument(
        "--no-summary", action="store_true", help="do not print the summary of the results"
    )
    run.add_argument(
        "--overwrite",
        action="store_true",
        help="write into an output folder that is not a casml run folder, replacing files of "
        "casml's names there",
    )

    validate = add_command("validate", "check a config and report every problem")
    validate.add_argument("config", metavar="CONFIG", help="YAML run config")
    overrides(validate)
    validate.add_argument(
        "--show", action="store_true", help="print the resolved config (every default filled in)"
    )
    validate.add_argument(
        "-q", "--quiet", action="store_true", help="print nothing when valid (errors only)"
    )

    schema = add_command("schema", "print the JSON Schema of run configs")
    schema.add_argument("--indent", type=int, default=2, help="JSON indentation (default 2)")

    plugins = add_command(
        "plugins", "list plugins, their strategies and backends, and their parameters"
    )
    plugins.add_argument("--json", action="store_true", help="print JSON instead of text")

    fit = add_command("fit", "learn a model from a data set or a robot and save it to a file")
    fit.add_argument(
        "data",
        metavar="DATA",
        help="a data set (.npz or .csv, docs/datasets.md), a Minari dataset (minari:<id> or its "
        "folder) or a run config (.yaml) whose experiment samples a backend",
    )
    fit.add_argument(
        "--config",
        metavar="MODEL.yaml",
        help="YAML file with a 'model:' section like a run config's (and optionally 'seed:'); "
        "default: the run config's model for a run config, else casml's defaults",
    )
    overrides(fit)
    fit.add_argument(
        "--out", metavar="MODEL.npz", required=True, help="the model file to write (.npz)"
    )
    fit.add_argument(
        "--seed",
        type=int,
        metavar="N",
        help="the model's random_state (default: the config's seed; for a run config, what its "
        "first unit uses)",
    )
    fit.add_argument(
        "--minari-root", metavar="DIR", help="folder of local Minari datasets for minari:<id>"
    )
    fit.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")

    sample = add_command(
        "sample", "approximate an action sequence through a saved model, many times"
    )
    sample.add_argument("model", metavar="MODEL", help="a saved model (casml fit --out)")
    sample.add_argument(
        "--actions",
        metavar="FILE",
        required=True,
        help="the action sequence: .csv (one action per row, an optional header naming the "
        "actions) or .npy",
    )
    sample.add_argument(
        "-n", type=int, default=100, metavar="N", help="approximations to draw (default 100)"
    )
    sample.add_argument(
        "--seed", type=int, default=0, metavar="N", help="seed of every draw (default 0)"
    )
    sample.add_argument(
        "--out",
        metavar="SAMPLES",
        required=True,
        help="the samples, as a data set: .npz or .csv by the suffix (casml.datasets.load reads "
        "it); complete approximations only",
    )
    sample.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")

    plot = add_command("plot", "redraw the figures of a finished run from its folder")
    plot.add_argument("run_dir", metavar="RUN_DIR", help="the output folder of a finished run")
    plot.add_argument(
        "--format",
        dest="formats",
        action="append",
        choices=("png", "svg", "pdf"),
        metavar="FORMAT",
        help="file format of the figures: png, svg or pdf (repeatable; default: the run's "
        "figure_formats)",
    )
    plot.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")

    inspect = add_command("inspect", "describe a saved model (or a data set)")
    inspect.add_argument(
        "file", metavar="FILE", help="a saved model, a run unit's .npz holding one, or a data set"
    )
    inspect.add_argument("--json", action="store_true", help="print JSON instead of text")
    return parser


def _common_options(parser: argparse.ArgumentParser, *, after_command: bool) -> None:
    """The options every command takes, before the command's name or after it.

    After it (``casml run c.yaml --traceback``) they default to
    ``argparse.SUPPRESS``, so a sub-command that does not repeat an option
    leaves the value given before it alone; ``-v`` after the command counts
    into its own ``verbose_after`` (added to ``verbose`` by :func:`main`).
    """
    suppress: dict[str, Any] = {"default": argparse.SUPPRESS} if after_command else {}
    group = parser.add_argument_group("options of every command") if after_command else parser
    group.add_argument(
        "--disable-plugins",
        action="store_true",
        help="do not load third-party plugins (same as CASML_DISABLE_PLUGINS=1)",
        **suppress,
    )
    group.add_argument(
        "--traceback",
        action="store_true",
        help="show the traceback of an error",
        **suppress,
    )
    group.add_argument(
        "-v",
        "--verbose",
        action="count",
        dest="verbose_after" if after_command else "verbose",
        help="say more: -v debug messages, -vv other libraries' messages too",
        **({"default": 0} if not after_command else suppress),
    )
    group.add_argument(
        "--log-level",
        type=str.lower,
        choices=LOG_LEVELS,
        metavar="LEVEL",
        help=f"level of casml's messages on standard error: {', '.join(LOG_LEVELS)} "
        "(default info; -q warning, -v debug)",
        **({"default": None} if not after_command else suppress),
    )


def _manager(args: argparse.Namespace) -> Any:
    """The command's one plugin manager (built once per invocation, like pytest's)."""
    manager = getattr(args, "_manager", None)
    if manager is None:
        from casml.hooks.manager import PluginManager

        manager = PluginManager(load_entrypoints=not args.disable_plugins)
        args._manager = manager
        if _log.isEnabledFor(logging.DEBUG):
            plugins = [f"{p.name} ({p.origin})" for p in manager.list_plugins()]
            _log.debug("plugins: %s", ", ".join(plugins) or "none")
    return manager


@contextlib.contextmanager
def _plugins_disabled(disabled: bool) -> Iterator[None]:
    """Tell worker processes a run starts to skip third-party plugins too, if asked."""
    if not disabled:
        yield
        return
    previous_env = os.environ.get("CASML_DISABLE_PLUGINS")
    os.environ["CASML_DISABLE_PLUGINS"] = "1"
    try:
        yield
    finally:
        if previous_env is None:
            os.environ.pop("CASML_DISABLE_PLUGINS", None)
        else:
            os.environ["CASML_DISABLE_PLUGINS"] = previous_env


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``casml`` command.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code: 0 success, 2 bad usage or config, 1 a failed run.
    """
    parser = build_parser()
    try:
        try:
            args = parser.parse_args(argv)
        except _UsageError as exc:
            exc.parser.print_usage(sys.stderr)
            print(f"{exc.parser.prog}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except SystemExit as exc:  # --help and --version
            sys.stdout.flush()
            return exc.code if isinstance(exc.code, int) else EXIT_OK
    except BrokenPipeError:
        return _stdout_closed()
    args.verbose += getattr(args, "verbose_after", 0)
    handler = {
        "run": _cmd_run,
        "validate": _cmd_validate,
        "schema": _cmd_schema,
        "plugins": _cmd_plugins,
        "fit": _cmd_fit,
        "sample": _cmd_sample,
        "inspect": _cmd_inspect,
        "plot": _cmd_plot,
    }[args.command]
    with _logging_to_stderr(_log_level(args), others=args.verbose >= 2):
        return _dispatch(handler, args)


def _dispatch(handler: Any, args: argparse.Namespace) -> int:
    """Run a command; turn what it raises into a message and an exit code."""
    from casml.errors import CasmlError, ConfigError, PluginLoadError

    command = f"casml {args.command}"
    try:
        with _plugins_disabled(args.disable_plugins):
            code = handler(args)
        sys.stdout.flush()  # a closed pipe raises here, not at exit
        return int(code)
    except BrokenPipeError:
        return _stdout_closed()
    except (ConfigError, _InputError) as exc:
        print(f"{command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (CasmlError, OSError) as exc:  # expected: a message that says what to fix
        if args.traceback:
            traceback.print_exception(exc)
        failed = "" if isinstance(exc, PluginLoadError) else "failed: "
        print(f"{command}: {failed}{_describe_expected(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as exc:  # a bug: the traceback is worth having
        if args.traceback:
            traceback.print_exception(exc)
        hint = "" if args.traceback else " (run with --traceback for details)"
        print(f"{command}: failed: {type(exc).__name__}: {exc}{hint}", file=sys.stderr)
        return EXIT_FAILED


def _describe_expected(exc: BaseException) -> str:
    """The message of an expected error: casml's own, or a file system error by its file."""
    if isinstance(exc, OSError) and exc.strerror:
        names = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
        return exc.strerror + (f": {' -> '.join(names)}" if names else "")
    return str(exc)


def _stdout_closed() -> int:
    """Standard output's reader went away (``casml schema | head``): stop quietly.

    As pip and tox do: standard output is pointed at the null device, so that
    flushing it at exit raises no second ``BrokenPipeError``.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # not a file descriptor (captured, replaced)
        pass
    return EXIT_STDOUT_CLOSED


def _log_level(args: argparse.Namespace) -> int:
    """The level of the ``casml`` logger: ``--log-level``, else by ``-v`` and ``-q``."""
    if args.log_level is not None:
        return int(getattr(logging, args.log_level.upper()))
    if args.verbose:
        return logging.DEBUG
    if getattr(args, "quiet", False):
        return logging.WARNING
    return logging.INFO


class _Formatter(logging.Formatter):
    """``casml: <message>`` for info, ``casml: warning: <message>`` and so on for the others."""

    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno == logging.INFO else f"{record.levelname.lower()}: "
        ours = record.name == "casml" or record.name.startswith("casml.")
        text = f"casml: {level}{'' if ours else record.name + ': '}{record.getMessage()}"
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info)
        return text


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    """``warnings.showwarning`` for the command: one ``casml: warning:`` line, no source line."""
    ours = category.__module__.partition(".")[0] == "casml"
    _log.warning("%s%s", "" if ours else f"{category.__name__}: ", message)
    _log.debug("(the warning above was issued at %s:%d)", filename, lineno)


@contextlib.contextmanager
def _logging_to_stderr(level: int, *, others: bool = False) -> Iterator[None]:
    """Give the ``casml`` logger (and, with ``others``, the root logger) a stderr handler.

    Warnings are shown through it; everything is put back on exit, so that
    :func:`main` can be called again in the same process.
    """
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter())
    target = logging.getLogger() if others else _log
    saved = (_log.level, target.level, warnings.showwarning)
    target.addHandler(handler)
    _log.setLevel(level)
    if others:
        target.setLevel(level)
    warnings.showwarning = _show_warning
    try:
        yield
    finally:
        warnings.showwarning = saved[2]
        target.removeHandler(handler)
        _log.setLevel(saved[0])
        target.setLevel(saved[1])


# -- commands ------------------------------------------------------------------------------------


def _cmd_run(args: argparse.Namespace) -> int:
    from casml.errors import ConfigError, ConfigIssue
    from casml.schemas.loading import load_config
    from casml.schemas.run import output_problem

    manager = _manager(args)
    config = load_config(args.config, args.overrides, plugin_manager=manager)
    output_dir = None
    if args.out is not None:
        output_dir = Path(args.out)
        problem = output_problem(output_dir)
        if problem is not None:
            raise ConfigError(
                [ConfigIssue("output", f"--out {args.out}: {problem[1]}")],
                source="the command line",
            )
    from casml.runs.runner import run

    result = run(
        config,
        output_dir=output_dir,
        quiet=args.quiet,
        plugin_manager=manager,
        overwrite=args.overwrite,
    )
    if not args.no_summary:
        _print_result(result, sys.stdout)
    return EXIT_OK


def _print_result(result: Any, out: TextIO) -> None:
    print(f"results in {result.output_dir}", file=out)
    units = set((result.space or {}).get("state_units") or ())
    if units == {"m"}:  # the Nao arm: millimetres read best
        scale, unit = 1000.0, " mm"
    else:  # mixed or unknown units: the state's own, named where they agree
        scale, unit = 1.0, (f" {units.pop()}" if len(units) == 1 else "")
    # fractions (coverage, the share of held-out transitions predicted) have no unit
    from casml.metrics import FRACTION_METRICS as fractions

    width = max((len(name) for name in result.metrics or {}), default=9)
    for name, summary in (result.metrics or {}).items():
        mean, std = summary.get("mean"), summary.get("std")
        if mean is None:
            print(f"  {name:<{width}} no complete approximation", file=out)
        elif name in fractions:
            print(f"  {name:<{width}} {mean:9.3f}  (std {std:.3f})", file=out)
        else:
            print(
                f"  {name:<{width}} {mean * scale:9.3f}{unit}  (std {std * scale:.3f}{unit})",
                file=out,
            )
    print(
        f"  failures  {result.failures}  (units without a complete approximation: "
        f"{result.n_incomplete} of {result.n_units})",
        file=out,
    )


def _cmd_validate(args: argparse.Namespace) -> int:
    from casml.schemas.loading import load_config

    config = load_config(args.config, args.overrides, plugin_manager=_manager(args))
    if args.show:
        import yaml

        print(yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False), end="")
    elif not args.quiet:
        model = config.model
        # the strategies of a model (sections with a name); a model's scalars are not named
        values = [getattr(model, k) for k in type(model).model_fields if k != "name"]
        parts = [v.name for v in values if isinstance(getattr(v, "name", None), str)]
        described = model.name + (f" ({', '.join(parts)})" if parts else "")
        where = f" on {config.backend.name}" if config.backend is not None else ""
        print(
            f"{args.config}: valid ({config.experiment.kind} experiment{where}; "
            f"model {described}; output {config.output})"
        )
    return EXIT_OK


def _cmd_schema(args: argparse.Namespace) -> int:
    from casml.schemas.export import json_schema

    print(json.dumps(json_schema(_manager(args)), indent=args.indent))
    return EXIT_OK


def _cmd_plugins(args: argparse.Namespace) -> int:
    manager = _manager(args)
    listing = [_plugin_entry(info) for info in manager.list_plugins()]
    if args.json:
        print(json.dumps(listing, indent=2, default=repr))
        return EXIT_OK
    for entry in listing:
        origin = entry["origin"] + (f", {entry['distribution']}" if entry["distribution"] else "")
        print(f"{entry['name']}  ({origin}; {entry['module']})")
        if entry["hooks"]:
            print(f"  hooks: {', '.join(entry['hooks'])}")
        for item in entry["contributions"]:
            print(f"  {item['what']} {item['name']!r}  ({item['target']})")
            if item.get("unavailable"):
                print(f"    parameters unavailable: {item['unavailable']}")
            else:
                _print_params(item["params"])
    return EXIT_OK


def _print_params(params: list[dict[str, Any]]) -> None:
    if not params:
        print("    (no parameters)")
    for param in params:
        default = "required" if param["required"] else f"default {param['default']!r}"
        description = f"  {param['description']}" if param["description"] else ""
        print(f"    {param['name']}: {param['type']} = {default}{description}")


def _type_name(annotation: Any) -> str:
    """A parameter's type as a reader writes it: ``tuple[float, float]``, ``int | None``.

    Constraints (``Annotated[float, Ge(0)]``) are left to the description,
    which states them in words and units.
    """
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin is Literal:
        return "{" + ", ".join(repr(a) for a in args) + "}"
    if annotation is type(None) or annotation is None:
        return "None"
    if origin is typing.Union or origin is types.UnionType:  # None last, as one writes it
        ordered = sorted(args, key=lambda a: a is type(None))
        return " | ".join(_type_name(a) for a in ordered)
    if origin is not None and args:
        name = getattr(origin, "__name__", None) or str(origin).replace("typing.", "")
        inner = ", ".join("..." if a is Ellipsis else _type_name(a) for a in args)
        return f"{name}[{inner}]"
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def _params_of(model: Any) -> list[dict[str, Any]]:
    params = []
    for name, info in model.model_fields.items():
        default = None if info.is_required() else info.get_default(call_default_factory=True)
        params.append(
            {
                "name": name,
                "type": _type_name(info.annotation),
                "required": info.is_required(),
                "default": default,
                "description": info.description or "",
            }
        )
    return params


def _target_name(entry: Any) -> str:
    if isinstance(entry.target, str):
        return entry.target
    return f"{entry.target.__module__}.{entry.target.__qualname__}"


def _plugin_entry(info: Any) -> dict[str, Any]:
    from casml.registry import KINDS

    contributions = []
    for entry in info.entries:
        item: dict[str, Any] = {
            "kind": entry.kind,
            "what": KINDS[entry.kind].what if entry.kind in KINDS else entry.kind,
            "name": entry.name,
            "target": _target_name(entry),
        }
        try:
            params = entry.params_model()
            item["params"] = _params_of(params) if params is not None else []
        except Exception as exc:  # a missing simulator is worth reporting, not failing on
            item["unavailable"] = f"{type(exc).__name__}: {exc}"
        contributions.append(item)
    return {
        "name": info.name,
        "origin": info.origin,
        "module": info.module,
        "distribution": info.distribution,
        "hooks": list(info.hooks),
        "contributions": contributions,
    }


# -- casml fit, sample, inspect -----------------------------------------------------------------

_RUN_CONFIG_SUFFIXES = (".yaml", ".yml")


def _is_model_file(path: Path) -> bool:
    """Whether ``path`` is a ``.npz`` holding a saved model (a ``header`` array)."""
    if path.suffix.lower() != ".npz" or not path.is_file():
        return False
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
    except (zipfile.BadZipFile, OSError):
        return False
    return bool({"header.npy", "model.header.npy"} & names)


def _model_section_file(path: str, overrides: Sequence[str], manager: Any) -> tuple[dict, Any]:
    """The validated ``model`` section (a dict) and ``seed`` of a MODEL.yaml file.

    A run config serves too: its other sections are ignored.
    """
    from pydantic import ValidationError, create_model

    from casml.errors import ConfigError, ConfigIssue
    from casml.schemas.issues import issues_from_error
    from casml.schemas.loading import apply_overrides, read_yaml
    from casml.schemas.run import build_run_config
    from casml.schemas.sections import Section

    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ConfigError([ConfigIssue("", f"cannot read {path}: {reason}")], source=path) from None
    data, lines = read_yaml(text, path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            [ConfigIssue("", f"expected a mapping with a 'model' section, got {data!r}", 1)],
            source=path,
        )
    if overrides:
        data, _ = apply_overrides(data, list(overrides))
    run_config = build_run_config(manager)
    ignored = sorted(k for k in data if k in run_config.model_fields and k not in ("model", "seed"))
    if ignored:
        _log.info(
            "%s: casml fit reads its model and seed only (ignored: %s)", path, ", ".join(ignored)
        )
    data = {k: v for k, v in data.items() if k not in ignored}
    fields = run_config.model_fields
    model_field: Any = (fields["model"].annotation, fields["model"])
    root = create_model("ModelFile", __base__=Section, model=model_field, seed=(int | None, None))
    try:
        validated = root.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(issues_from_error(exc, root, lines=lines), source=path) from None
    return validated.model.model_dump(), validated.seed  # type: ignore[attr-defined]


def _fit_run_config(
    args: argparse.Namespace, manager: Any
) -> tuple[list[Any], dict[str, Any], tuple[dict[str, Any], int], dict[str, Any]]:
    """Sample a run config's training data as its first unit does; its model section and seed."""
    from casml.errors import ConfigError, ConfigIssue
    from casml.experiments.base import int_seed, make_backend, unit_seed
    from casml.experiments.paper import STREAM_MODEL, space_of
    from casml.schemas.loading import load_config

    overrides = [] if args.config is not None else args.overrides
    config = load_config(args.data, overrides, plugin_manager=manager)
    resolved = config.model_dump(mode="json")
    registry = manager.registry
    kind_name = resolved["experiment"]["kind"]
    kind = registry.load("experiment", kind_name, "experiment.kind")()
    if not callable(getattr(kind, "sample", None)) or "backend" not in kind.sections:
        raise ConfigError(
            [
                ConfigIssue(
                    "experiment.kind",
                    f"casml fit learns from a run config whose experiment samples a backend "
                    f"(approximation, radius_sweep, generalization); {kind_name!r} does not"
                    + (
                        f": give its data set instead (casml fit {resolved['experiment']['data']}"
                        f" --config {args.data})"
                        if kind_name == "dataset"
                        else ""
                    ),
                )
            ],
            source=args.data,
        )
    unit = kind.plan(resolved, registry)[0]
    _log.info("sampling the training data of unit %s of %s", unit.id, args.data)
    from threadpoolctl import threadpool_limits

    backend = make_backend(unit.sections["backend"], registry)
    try:
        space = space_of(backend)
        with threadpool_limits(limits=1):
            _, sampled, _, _ = kind.sample(unit, backend)
    finally:
        backend.close()
    data = unit.data
    model_seq = unit_seed(unit.seed, STREAM_MODEL, data["group_index"], data["instance"])
    random_state = int_seed(model_seq.spawn(2)[0])
    info = {
        "source": "run config",
        "data": str(args.data),
        "experiment": kind_name,
        "unit": unit.id,
        "backend": unit.sections["backend"],
        "n_episodes": len(sampled),
    }
    return sampled, space, (unit.sections["model"], random_state), info


def _cmd_fit(args: argparse.Namespace) -> int:
    import time

    from casml.errors import ConfigError, ConfigIssue

    manager = _manager(args)
    registry = manager.registry
    t0 = time.perf_counter()
    is_run_config = Path(args.data).suffix.lower() in _RUN_CONFIG_SUFFIXES
    episodes: list[Any]
    space: dict[str, Any]
    if is_run_config:
        episodes, space, (section, random_state), info = _fit_run_config(args, manager)
    else:
        from casml import datasets

        try:
            data = datasets.load(args.data, minari_root=args.minari_root)
        except (datasets.DatasetError, FileNotFoundError) as exc:
            raise _InputError(str(exc)) from None
        episodes = list(data.episodes)
        space = {**data.metadata.to_dict(), "step_seconds": data.step_seconds}
        section, random_state = {"name": "casml"}, 0
        info = {
            "source": "data set",
            "data": str(args.data),
            "digest": data.digest(),
            "n_episodes": len(episodes),
        }
    if args.config is not None:
        section, seed = _model_section_file(args.config, args.overrides, manager)
        if seed is not None:
            random_state = seed
    elif args.overrides and not is_run_config:
        raise ConfigError(
            [ConfigIssue("--set", "needs --config MODEL.yaml (the file it overrides)")],
            source="the command line",
        )
    if args.seed is not None:
        random_state = args.seed
    from casml.experiments.base import build_model
    from casml.learner.model_file import save_model

    name = section.get("name", "casml")
    model = build_model(section, registry, random_state=int(random_state))
    if not callable(getattr(model, "get_state", None)):
        raise ConfigError(
            [
                ConfigIssue(
                    "model.name",
                    f"the model {name!r} cannot be saved to a file (its class "
                    f"{type(model).__name__} has no get_state); casml fit needs one that can",
                )
            ],
            source=args.config or args.data,
        )
    if is_run_config:  # as the unit learns: one BLAS thread, so the bits are the unit's
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            model.fit(episodes)
    else:
        model.fit(episodes)
    learned = time.perf_counter() - t0
    # no timing in the file: the same data and config write the same bytes
    info = {**info, "model": section, "random_state": int(random_state)}
    out = save_model(model, args.out, name=name, metadata=space, info=info)
    if not args.quiet:
        n_cases = len(model.case_base_) if hasattr(model, "case_base_") else None
        learned_from = (
            f"{int(model.n_observations_):,} experiences in "
            if hasattr(model, "n_observations_")
            else ""
        )
        cases = f"{n_cases:,} cases from " if n_cases is not None else ""
        print(
            f"{out}: {cases}{learned_from}{len(episodes):,} episodes "
            f"({model.state_dim_}-D states, {model.action_dim_}-D actions), learned in "
            f"{learned:.1f} s"
        )
    return EXIT_OK


def _read_model(path: str, manager: Any) -> tuple[Any, dict]:
    from casml.errors import ModelFileError
    from casml.learner.model_file import load_model, read_header

    try:
        header = read_header(path)
        return load_model(path, registry=manager.registry), header
    except (ModelFileError, FileNotFoundError) as exc:
        raise _InputError(str(exc)) from None


def _space_of_header(header: Mapping[str, Any]) -> Any:
    from casml.learner.protocols import SpaceInfo

    data = header.get("metadata")
    if not isinstance(data, dict):
        return SpaceInfo(header["state_dim"], header["action_dim"])
    return SpaceInfo.from_dict(data)


def _cmd_sample(args: argparse.Namespace) -> int:
    import numpy as np

    from casml.learner.approximate import approximate_many
    from casml.policies import load_actions

    if args.n < 1:
        raise _InputError(f"-n must be >= 1, got {args.n}")
    manager = _manager(args)
    model, header = _read_model(args.model, manager)
    space = _space_of_header(header)
    names = space.action_names if isinstance(header.get("metadata"), dict) else None
    try:
        actions = load_actions(args.actions, action_names=names)
    except (ValueError, FileNotFoundError) as exc:
        raise _InputError(f"--actions: {exc}") from None
    if actions.shape[1] != model.action_dim_:
        raise _InputError(
            f"--actions: {args.actions} holds {actions.shape[1]}-D actions; the model's are "
            f"{model.action_dim_}-D"
        )
    batch = approximate_many(model, actions, args.n, np.random.default_rng(args.seed))
    complete = batch.trajectories(actions)
    failed = batch.failed_at[batch.failed_at >= 0]
    if not complete:
        from casml.errors import NoPrediction

        steps = ", ".join(str(int(s)) for s in np.unique(failed)[:10])
        raise NoPrediction(
            f"none of the {args.n} approximations of {args.actions} completed: each met a state "
            f"and action with no similar case (at steps {steps}); nothing written"
        )
    from casml import datasets

    states = np.concatenate([t.states for t in complete])
    low, high = space.state_bounds
    if ((states < low) | (states > high)).any():
        _log.warning(
            "the samples leave the model's declared state bounds; %s is written without them",
            args.out,
        )
        space = type(space)(**{**space.to_dict(), "state_low": (), "state_high": ()})
    try:
        out = datasets.save(
            args.out,
            complete,
            space,
            groups=np.zeros(len(complete), dtype=np.int64),
            step_seconds=header.get("step_seconds"),
        )
    except ValueError as exc:
        raise _InputError(f"--out: {exc}") from None
    if not args.quiet:
        print(
            f"{out}: {len(complete)} of {args.n} approximations of {len(actions)} steps "
            f"complete ({len(failed)} failed: no similar case)"
        )
    return EXIT_OK


def _bounds_lines(names: Sequence[str], units: Sequence[str], low: Any, high: Any) -> list[str]:
    width = max(len(n) for n in names)
    lines = []
    for name, unit, lo, hi in zip(names, units, low, high, strict=True):
        unit = f" {unit}" if unit else ""
        lines.append(f"    {name:<{width}}  {lo:.6g} .. {hi:.6g}{unit}")
    return lines


def _describe_model(path: str, header: dict[str, Any]) -> dict[str, Any]:
    """What ``casml inspect`` reports of a saved model, as JSON-able data."""
    import numpy as np

    space = _space_of_header(header)
    state = header.get("state") or {}
    report: dict[str, Any] = {
        "file": path,
        "kind": "model",
        "model": header["model"],
        "format_version": header["format_version"],
        "casml_version": header.get("casml_version"),
        "state_dim": header["state_dim"],
        "action_dim": header["action_dim"],
        "metadata": header.get("metadata"),
        "step_seconds": header.get("step_seconds"),
        "info": header.get("info") or {},
    }
    if header["model"] != "casml":
        report["state"] = state
        return report
    params = state.get("params", {})
    scoring = (state.get("strategies") or {}).get("scoring") or {}
    scale: Any = None
    if "state_scale" in header["arrays"]:
        prefix = "model." if not _npz_has(path, "header") else ""
        with np.load(path, allow_pickle=False) as npz:
            scale = npz[prefix + "state_scale"].tolist()
    report.update(
        {
            "n_cases": state.get("n_cases"),
            "n_observations": state.get("n_observations"),
            "n_episodes": state.get("n_episodes"),
            "strategies": {
                k: params.get(k)
                for k in ("retrieval", "reuse", "retention", "scoring", "revision")
                if k != "revision" or k in params  # a model without revision: no key
            },
            "random_state": params.get("random_state"),
            "brute_force_threshold": params.get("brute_force_threshold"),
            "hmm_states": scoring.get("n_components"),
            "state_scale": scale,
            "state_scale_pending": state.get("state_scale_pending"),
            "data_bounds": state.get("data_bounds"),
            "names": {
                "state": list(space.state_names),
                "state_units": list(space.state_units),
                "action": list(space.action_names),
                "action_units": list(space.action_units),
            },
        }
    )
    return report


def _npz_has(path: str, name: str) -> bool:
    import zipfile

    with zipfile.ZipFile(path) as archive:
        return f"{name}.npy" in archive.namelist()


def _print_model(report: dict[str, Any], out: TextIO) -> None:
    def dims(what: str, names: Sequence[str], units: Sequence[str]) -> str:
        parts = [f"{n} [{u}]" if u else n for n, u in zip(names, units, strict=True)]
        return f"  {what:<8} {len(names)}-D: {', '.join(parts)}"

    print(
        f"{report['file']}: {report['model']} model (format {report['format_version']}, "
        f"written by casml {report['casml_version']})",
        file=out,
    )
    meta = report.get("metadata") or {}
    if "names" in report:
        names = report["names"]
        print(dims("states", names["state"], names["state_units"]), file=out)
        displacement = " (displacements)" if meta.get("action_is_displacement") else ""
        print(dims("actions", names["action"], names["action_units"]) + displacement, file=out)
    else:
        print(f"  states   {report['state_dim']}-D\n  actions  {report['action_dim']}-D", file=out)
    if report.get("step_seconds"):
        print(f"  step     {report['step_seconds']:g} s", file=out)
    if report["model"] != "casml":
        print(f"  state    {json.dumps(report['state'])[:200]}", file=out)
        return
    n_cases, n_obs = report["n_cases"], report["n_observations"]
    share = f" ({n_cases / n_obs:.1%})" if n_obs else ""
    print(
        f"  cases    {n_cases:,} of {n_obs:,} experiences{share}, "
        f"{report['n_episodes']:,} episodes (their first states: the initial states)",
        file=out,
    )
    for kind, config in report["strategies"].items():
        config = dict(config or {})
        name = config.pop("name", "?")
        params = ", ".join(f"{k}={v!r}" for k, v in config.items())
        extra = (
            f"; {report['hmm_states']} HMM states fitted"
            if kind == "scoring" and report["hmm_states"]
            else ""
        )
        print(f"  {kind:<10} {name} ({params}){extra}", file=out)
    print(f"  random_state {report['random_state']}", file=out)
    if report["state_scale"] is not None:
        status = "provisional until the first query" if report["state_scale_pending"] else "fixed"
        values = ", ".join(f"{v:.6g}" for v in report["state_scale"])
        print(f"  state scale  {values} ({status})", file=out)
    bounds = report.get("data_bounds") or {}
    names = report["names"]
    if bounds.get("state_low") is not None:
        print("  data bounds (observed states)", file=out)
        for line in _bounds_lines(
            names["state"], names["state_units"], bounds["state_low"], bounds["state_high"]
        ):
            print(line, file=out)
    if bounds.get("action_low") is not None:
        print("  data bounds (case actions)", file=out)
        for line in _bounds_lines(
            names["action"], names["action_units"], bounds["action_low"], bounds["action_high"]
        ):
            print(line, file=out)
    info = report.get("info") or {}
    if info.get("data"):
        print(f"  learned from {info.get('source', 'data')} {info['data']}", file=out)


def _describe_dataset(path: str, data: Any) -> dict[str, Any]:
    import numpy as np

    meta = data.metadata
    states = np.concatenate([e.states for e in data.episodes])
    actions = np.concatenate([e.actions for e in data.episodes])
    lengths = data.lengths
    return {
        "file": path,
        "kind": "dataset",
        "n_episodes": len(data),
        "n_steps": int(lengths.sum()),
        "episode_lengths": {
            "min": int(lengths.min()),
            "mean": float(lengths.mean()),
            "max": int(lengths.max()),
        },
        "n_action_sequences": None if data.groups is None else len(set(data.groups.tolist())),
        "state_dim": meta.state_dim,
        "action_dim": meta.action_dim,
        "metadata": {
            k: [None if isinstance(x, float) and not np.isfinite(x) else x for x in v]
            if isinstance(v, list)
            else v
            for k, v in meta.to_dict().items()
        },
        "step_seconds": data.step_seconds,
        "data_bounds": {
            "state_low": states.min(axis=0).tolist(),
            "state_high": states.max(axis=0).tolist(),
            "action_low": actions.min(axis=0).tolist(),
            "action_high": actions.max(axis=0).tolist(),
        },
    }


def _print_dataset(report: dict[str, Any], out: TextIO) -> None:
    meta, lengths = report["metadata"], report["episode_lengths"]
    sequences = report["n_action_sequences"]
    spread = (
        f"{lengths['min']}"
        if lengths["min"] == lengths["max"]
        else f"{lengths['min']} to {lengths['max']}"
    )
    grouped = ""
    if sequences is not None:
        grouped = f"; {sequences} action sequence{'' if sequences == 1 else 's'}"
    print(
        f"{report['file']}: data set of {report['n_episodes']:,} episodes, "
        f"{report['n_steps']:,} steps (episodes of {spread} steps{grouped})",
        file=out,
    )
    for what, key in (("states", "state"), ("actions", "action")):
        names, units = meta[f"{key}_names"], meta[f"{key}_units"]
        parts = [f"{n} [{u}]" if u else n for n, u in zip(names, units, strict=True)]
        extra = " (displacements)" if key == "action" and meta["action_is_displacement"] else ""
        print(f"  {what:<8} {len(names)}-D: {', '.join(parts)}{extra}", file=out)
    if report.get("step_seconds"):
        print(f"  step     {report['step_seconds']:g} s", file=out)
    bounds = report["data_bounds"]
    for key in ("state", "action"):
        print(f"  data bounds ({key}s)", file=out)
        for line in _bounds_lines(
            meta[f"{key}_names"],
            meta[f"{key}_units"],
            bounds[f"{key}_low"],
            bounds[f"{key}_high"],
        ):
            print(line, file=out)


def _cmd_plot(args: argparse.Namespace) -> int:
    from casml.runs.runner import NotARunFolder, replot

    try:
        paths = replot(args.run_dir, formats=args.formats, plugin_manager=_manager(args))
    except NotARunFolder as exc:
        raise _InputError(str(exc)) from None
    if not args.quiet:
        for path in paths:
            print(path)
    return EXIT_OK


def _cmd_inspect(args: argparse.Namespace) -> int:
    from casml.errors import ModelFileError
    from casml.learner.model_file import read_header

    path = Path(args.file)
    if _is_model_file(path):
        try:
            header = read_header(path)
        except ModelFileError as exc:
            raise _InputError(str(exc)) from None
        report = _describe_model(str(path), header)
        printer = _print_model
    else:
        from casml import datasets

        try:
            data = datasets.load(path)
        except (datasets.DatasetError, FileNotFoundError) as exc:
            if path.suffix.lower() == ".npz" and path.is_file():
                raise _InputError(f"{exc} (nor is it a saved model: no 'header' array)") from None
            raise _InputError(str(exc)) from None
        report = _describe_dataset(str(path), data)
        printer = _print_dataset
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        printer(report, sys.stdout)
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
