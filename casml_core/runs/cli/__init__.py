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

from casml.runs.cli.app import main
from casml.runs.cli.parser import build_parser

__all__ = ["build_parser", "main"]
