"""What every ``casml`` subcommand shares: exit codes, log levels, the logger.

Also the run's plugin manager and :class:`InputError`.  Standard library
only, so ``casml --help`` stays quick.
"""

from __future__ import annotations

import argparse
import logging
from typing import Any

__all__ = [
    "EXIT_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_STDOUT_CLOSED",
    "EXIT_USAGE",
    "LOG_LEVELS",
    "InputError",
]

EXIT_OK = 0


EXIT_FAILED = 1


EXIT_USAGE = 2


EXIT_INTERRUPTED = 130


EXIT_STDOUT_CLOSED = 141
"""128 + SIGPIPE: the reader of standard output went away (``casml schema | head``)."""


LOG_LEVELS = ("debug", "info", "warning", "error")


_log = logging.getLogger("casml")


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


class InputError(Exception):
    """A file named on the command line cannot be read (exit code 2, like a bad config)."""
