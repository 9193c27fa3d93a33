"""The registry of named strategies that plugins contribute to.

Plugins receive a :class:`StrategyRegistry` and call its ``add_*`` methods;
a name registered twice fails at once, naming both plugins.  The learner
turns a config section ``{name: ..., **params}`` into a strategy with
:meth:`StrategyRegistry.create`, validated by the owning class's ``Params``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel

from casml.errors import ConfigError, ConfigIssue
from casml.strategies import STRATEGY_KINDS, Strategy

__all__ = ["StrategyRegistry"]


class StrategyRegistry:
    """Named strategy classes by kind (retrieval, reuse, retention, scoring)."""

    def __init__(self) -> None:
        self._classes: dict[str, dict[str, type[Strategy]]] = {k: {} for k in STRATEGY_KINDS}
        self._owners: dict[tuple[str, str], str] = {}

    # -- registration ----------------------------------------------------------
    def add(self, cls: type[Strategy], *, plugin: str = "casml") -> None:
        """Register ``cls`` under ``cls.kind`` and ``cls.name``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class, with ``kind``, ``name`` and a pydantic ``Params`` model.
        plugin : str, default="casml"
            The contributing plugin's name, kept so that a clash names both plugins.

        Raises
        ------
        ValueError
            If the kind is unknown, the class lacks a name or a ``Params``
            model, or the name is taken (naming the plugin that has it).
        """
        kind, name = getattr(cls, "kind", ""), getattr(cls, "name", "")
        if kind not in self._classes:
            raise ValueError(
                f"strategy {cls.__qualname__} from plugin {plugin!r} has kind {kind!r}; "
                f"expected one of {', '.join(STRATEGY_KINDS)}"
            )
        if not name:
            raise ValueError(f"strategy {cls.__qualname__} from plugin {plugin!r} has no name")
        params = getattr(cls, "Params", None)
        if not (isinstance(params, type) and issubclass(params, BaseModel)):
            raise ValueError(
                f"strategy {cls.__qualname__} from plugin {plugin!r} needs a pydantic Params model"
            )
        if name in self._classes[kind]:
            owner = self._owners[(kind, name)]
            raise ValueError(
                f"{kind} strategy {name!r} from plugin {plugin!r} is already registered "
                f"by plugin {owner!r}"
            )
        self._classes[kind][name] = cls
        self._owners[(kind, name)] = plugin

    def add_retrieval(self, cls: type[Strategy], *, plugin: str = "casml") -> None:
        """Register a retrieval strategy class, checking that its ``kind`` is ``"retrieval"``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class, with ``kind = "retrieval"``.
        plugin : str, default="casml"
            The contributing plugin's name.

        Raises
        ------
        ValueError
            If ``cls.kind`` is another kind, or as :meth:`add`.
        """
        self._add_kind("retrieval", cls, plugin)

    def add_reuse(self, cls: type[Strategy], *, plugin: str = "casml") -> None:
        """Register a reuse strategy class, checking that its ``kind`` is ``"reuse"``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class, with ``kind = "reuse"``.
        plugin : str, default="casml"
            The contributing plugin's name.

        Raises
        ------
        ValueError
            If ``cls.kind`` is another kind, or as :meth:`add`.
        """
        self._add_kind("reuse", cls, plugin)

    def add_retention(self, cls: type[Strategy], *, plugin: str = "casml") -> None:
        """Register a retention strategy class, checking that its ``kind`` is ``"retention"``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class, with ``kind = "retention"``.
        plugin : str, default="casml"
            The contributing plugin's name.

        Raises
        ------
        ValueError
            If ``cls.kind`` is another kind, or as :meth:`add`.
        """
        self._add_kind("retention", cls, plugin)

    def add_scoring(self, cls: type[Strategy], *, plugin: str = "casml") -> None:
        """Register a scoring strategy class, checking that its ``kind`` is ``"scoring"``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class, with ``kind = "scoring"``.
        plugin : str, default="casml"
            The contributing plugin's name.

        Raises
        ------
        ValueError
            If ``cls.kind`` is another kind, or as :meth:`add`.
        """
        self._add_kind("scoring", cls, plugin)

    def _add_kind(self, kind: str, cls: type[Strategy], plugin: str) -> None:
        if getattr(cls, "kind", None) != kind:
            raise ValueError(
                f"{cls.__qualname__} from plugin {plugin!r} has kind "
                f"{getattr(cls, 'kind', None)!r}, not {kind!r}"
            )
        self.add(cls, plugin=plugin)

    # -- lookup -----------------------------------------------------------------
    def names(self, kind: str) -> list[str]:
        """Registered names of one kind, sorted.

        Parameters
        ----------
        kind : {"retrieval", "reuse", "retention", "scoring"}
            The strategy kind.

        Returns
        -------
        list of str
            The names a config may use for that kind.
        """
        return sorted(self._classes[kind])

    def owner(self, kind: str, name: str) -> str:
        """The plugin that registered ``name``.

        Parameters
        ----------
        kind : {"retrieval", "reuse", "retention", "scoring"}
            The strategy kind.
        name : str
            A registered name of that kind.

        Returns
        -------
        str
            The plugin's name (``"casml"`` for the built-ins).

        Raises
        ------
        KeyError
            If ``name`` is not registered.
        """
        return self._owners[(kind, name)]

    def get(self, kind: str, name: str, path: str | None = None) -> type[Strategy]:
        """The class registered as ``name``.

        Parameters
        ----------
        kind : {"retrieval", "reuse", "retention", "scoring"}
            The strategy kind.
        name : str
            The name a config gives.
        path : str, optional
            The config section's dotted path for the error message (default: ``kind``).

        Returns
        -------
        type of casml.strategies.Strategy
            The registered class.

        Raises
        ------
        casml.ConfigError
            At ``<path>.name`` if the name is unknown, listing the names that exist.
        """
        try:
            return self._classes[kind][name]
        except KeyError:
            known = ", ".join(repr(n) for n in self.names(kind)) or "none"
            raise ConfigError(
                [
                    ConfigIssue(
                        f"{path or kind}.name",
                        f"unknown {kind} strategy {name!r}; registered: {known}",
                    )
                ]
            ) from None

    def create(self, kind: str, spec: Any, path: str | None = None) -> Strategy:
        """Build a strategy from a spec: an instance, a name, or a ``{name, **params}`` mapping.

        A fresh instance is returned even for an instance spec, so fitting
        it never mutates the caller's object.

        Parameters
        ----------
        kind : {"retrieval", "reuse", "retention", "scoring"}
            The strategy kind.
        spec : str, mapping, pydantic.BaseModel or casml.strategies.Strategy
            A name (default parameters), a ``{"name": ..., **params}`` mapping
            or model (a config section), or a strategy of this kind.
        path : str, optional
            The spec's dotted path in the config, for error messages.

        Returns
        -------
        casml.strategies.Strategy
            A new strategy with validated parameters.

        Raises
        ------
        casml.ConfigError
            Unknown name, missing ``name``, or invalid parameters, each with its
            dotted path under ``path`` (default: ``kind``).
        """
        path = path or kind
        if isinstance(spec, Strategy):
            if spec.kind != kind:
                raise ConfigError(
                    [ConfigIssue(path, f"expected a {kind} strategy, got {spec.kind} {spec!r}")]
                )
            return type(spec)(spec.params)
        if isinstance(spec, str):
            spec = {"name": spec}
        elif isinstance(spec, BaseModel):
            spec = spec.model_dump()
        if not isinstance(spec, Mapping):
            raise ConfigError(
                [
                    ConfigIssue(
                        path,
                        f"expected a strategy name, a {{name: ..., ...}} mapping or a "
                        f"{kind} strategy object, got {type(spec).__name__}",
                    )
                ]
            )
        values = dict(spec)
        name = values.pop("name", None)
        if not isinstance(name, str):
            raise ConfigError([ConfigIssue(f"{path}.name", "required: the strategy's name")])
        cls = self.get(kind, name, path)
        try:
            return cls(**values)
        except ConfigError as exc:
            raise ConfigError(
                [ConfigIssue(path + issue.path[len(kind) :], issue.message) for issue in exc.errors]
            ) from None
