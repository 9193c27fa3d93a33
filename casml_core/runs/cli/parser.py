"""The ``casml`` command's argument parser: every subcommand and its options."""

from __future__ import annotations

import argparse
from typing import Any

from casml import __version__
from casml.runs.cli.common import LOG_LEVELS

__all__ = ["build_parser"]


class _Parser(argparse.ArgumentParser):
    """An argparse parser whose usage errors raise instead of exiting."""

    def error(self, message: str) -> Any:
        raise _UsageError(self, message)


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

    def config_or_example(sub: argparse.ArgumentParser) -> None:
        one = sub.add_mutually_exclusive_group(required=True)
        one.add_argument("config", metavar="CONFIG", nargs="?", help="YAML run config")
        one.add_argument(
            "--example",
            metavar="NAME",
            help="instead of CONFIG, an example config shipped with casml (casml examples "
            "lists them: smoke, paper/fig4, ...)",
        )

    run = add_command("run", "run the experiment a config describes")
    config_or_example(run)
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
        help="start afresh instead of resuming: delete the finished units and figures of a "
        "casml run folder (whatever its config), or write into a folder that is not a casml "
        "run folder, replacing files of casml's names there",
    )

    validate = add_command("validate", "check a config and report every problem")
    config_or_example(validate)
    overrides(validate)
    validate.add_argument(
        "--show", action="store_true", help="print the resolved config (every default filled in)"
    )
    validate.add_argument(
        "-q", "--quiet", action="store_true", help="print nothing when valid (errors only)"
    )

    examples = add_command(
        "examples", "list the example configs shipped with casml (casml run --example NAME)"
    )
    examples.add_argument("--paths", action="store_true", help="print each config's file too")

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
        help="the samples, as a data set (casml.datasets.load reads it; complete "
        "approximations only): .npz or .csv by the suffix, a LeRobot dataset folder "
        "(lerobot:<folder>) or a local Minari dataset (minari:<dataset_id>)",
    )
    sample.add_argument(
        "--format",
        choices=("npz", "csv", "lerobot", "minari"),
        help="the format of --out, if its suffix or prefix does not say it: lerobot (SAMPLES "
        "is a folder) or minari (SAMPLES is a dataset id)",
    )
    sample.add_argument(
        "--fps",
        type=float,
        metavar="HZ",
        help="frames per second of a LeRobot dataset (default: 1 / the model's step seconds)",
    )
    sample.add_argument(
        "--minari-root",
        metavar="DIR",
        help="folder of local Minari datasets to write a minari: dataset into (default: "
        "MINARI_DATASETS_PATH, else ~/.minari/datasets)",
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
