"""The ``casml`` command: parse, dispatch to a subcommand, turn errors into exit codes.

Every subcommand reports through the standard :mod:`logging` module, logger
``"casml"``; the command gives it a handler on standard error.  An expected
error (a bad config, a missing file) is one line naming what to fix and exit
code 2 or 1; an unexpected one says to re-run with ``--traceback``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import traceback
import warnings
from collections.abc import Iterator, Sequence
from typing import Any, TextIO

from casml.runs.cli.common import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_STDOUT_CLOSED,
    EXIT_USAGE,
    InputError,
    _log,
)
from casml.runs.cli.fit import _cmd_fit
from casml.runs.cli.inspect import _cmd_inspect
from casml.runs.cli.parser import _UsageError, build_parser
from casml.runs.cli.plugins import _cmd_plugins
from casml.runs.cli.run import _cmd_examples, _cmd_plot, _cmd_run, _cmd_schema, _cmd_validate
from casml.runs.cli.sample import _cmd_sample

__all__ = ["main"]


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
        "examples": _cmd_examples,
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
    except (ConfigError, InputError) as exc:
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
