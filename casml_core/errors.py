"""The casml exception hierarchy.

Every error casml raises on purpose derives from :class:`CasmlError`.  Where a
builtin exception type fits, it is an extra base, so ``except ValueError``
keeps working for callers who do not know casml.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sklearn.exceptions import NotFittedError

__all__ = [
    "BackendUnavailable",
    "CasmlError",
    "ConfigError",
    "ConfigIssue",
    "ConvergenceWarning",
    "ModelFileError",
    "NoPrediction",
    "NotFittedError",
    "PluginLoadError",
    "RegistryConflict",
]


class CasmlError(Exception):
    """Base class of every error casml raises on purpose."""


@dataclass(frozen=True)
class ConfigIssue:
    """One problem in a configuration: where it is and what is wrong.

    Parameters
    ----------
    path : str
        Dotted path of the offending key, e.g. ``"model.retrieval.radius"``.
    message : str
        What was expected and what was received.
    line : int or None
        1-based line in the YAML file, where known.
    """

    path: str
    message: str
    line: int | None = None

    def __str__(self) -> str:
        where = self.path or "<root>"
        if self.line is not None:
            where = f"{where} (line {self.line})"
        return f"{where}: {self.message}"


class ConfigError(CasmlError, ValueError):
    """A configuration (file, dict or override) is invalid; lists every problem.

    Parameters
    ----------
    errors : sequence of ConfigIssue
        Every problem found, each with its dotted path.
    source : str or None
        The file or other origin of the configuration, named in the message.
    """

    def __init__(self, errors: Sequence[ConfigIssue], source: str | None = None) -> None:
        self.errors = tuple(errors)
        self.source = source
        head = "invalid configuration" + (f" in {source}" if source else "")
        body = "\n".join(f"  - {issue}" for issue in self.errors)
        count = f"{len(self.errors)} problem" + ("" if len(self.errors) == 1 else "s")
        super().__init__(f"{head} ({count}):\n{body}")


class NoPrediction(CasmlError):
    """The model has no candidate successor for a query (a prediction failure).

    Parameters
    ----------
    message : str
        What failed.
    step : int or None
        Index of the action (0-based) at which an approximated trajectory
        failed; None for a single query.
    partial : object or None
        The states approximated before the failure, an ndarray of shape
        ``(step + 1, state_dim)``, where known.
    """

    def __init__(self, message: str, step: int | None = None, partial: object = None) -> None:
        super().__init__(message)
        self.step = step
        self.partial = partial


class PluginLoadError(CasmlError, RuntimeError):
    """A plugin failed to import, to register, or raised inside a hook."""

    def __init__(self, plugin: str, message: str) -> None:
        super().__init__(f"plugin {plugin!r}: {message}")
        self.plugin = plugin


class RegistryConflict(CasmlError, ValueError):
    """A name is registered twice; the message names both plugins.

    Parameters
    ----------
    kind : str
        The kind of contribution (``"retrieval"``, ``"backend"``, ...).
    name : str
        The contested name.
    plugin : str
        The plugin that tried to register it.
    owner : str
        The plugin that has it.
    what : str, optional
        How messages call one contribution of the kind (``"retrieval
        strategy"``, :attr:`casml.registry.KindSpec.what`); default: ``kind``.
    """

    def __init__(
        self, kind: str, name: str, plugin: str, owner: str, what: str | None = None
    ) -> None:
        super().__init__(
            f"{what or kind} {name!r} from plugin {plugin!r} is already registered by plugin "
            f"{owner!r}"
        )
        self.kind, self.name, self.plugin, self.owner = kind, name, plugin, owner


class ModelFileError(CasmlError, ValueError):
    """A saved model that casml cannot write or read; the message names the file and the field.

    Parameters
    ----------
    path : str or path-like
        The model file (``.npz``).
    field : str
        What is at fault: ``file``, ``header``, ``format_version``, ``model``,
        an array (``case_states``), a header key (``state.params``) or a
        strategy kind (``retrieval``).
    message : str
        What is wrong, and what was expected.

    Attributes
    ----------
    path, field, message
        As given.
    """

    def __init__(self, path: object, field: str, message: str) -> None:
        self.path = str(path)
        self.field = field
        self.message = message
        super().__init__(f"{self.path}: {field}: {message}")


class BackendUnavailable(CasmlError, ImportError):
    """A backend's simulator is not installed; the message names the extra to install."""


class ConvergenceWarning(UserWarning):
    """A fit did not go as asked (degenerate covariance, fallback to a simpler model)."""
