"""Reading a run config from YAML, with ``a.b=value`` overrides and line-numbered errors.

Everything that can be wrong with a config file — it cannot be read, it is
not YAML, an override is malformed, a value is invalid — is reported as one
:class:`casml.ConfigError` that lists every problem with its dotted path and,
where known, its line.
"""

from __future__ import annotations

import copy
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from pydantic import BaseModel, ValidationError

from casml.errors import ConfigError, ConfigIssue
from casml.schemas.issues import Loc, issues_from_error
from casml.schemas.run import RunConfigBase, build_run_config
from casml.validation import dotted_path

if TYPE_CHECKING:
    from casml.plugins.manager import PluginManager

__all__ = [
    "Overrides",
    "apply_overrides",
    "load_config",
    "parse_overrides",
    "read_yaml",
    "validate_config",
]

Overrides = Sequence[str] | Mapping[str, Any] | None
"""``["a.b=value", ...]`` (values parsed as YAML) or ``{"a.b": value, ...}``."""

_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_-]*)((?:\[\d+\])*)")
_INDEX = re.compile(r"\[(\d+)\]")


# -- YAML with line numbers ----------------------------------------------------------------------


def _mark_lines(
    node: yaml.Node, loc: Loc, lines: dict[Loc, int], issues: list[ConfigIssue]
) -> None:
    """Record the 1-based line of every key path under ``node``; flag duplicate keys."""
    if isinstance(node, yaml.MappingNode):
        seen: set[Any] = set()
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
            if key is None:
                continue
            child = (*loc, key)
            line = key_node.start_mark.line + 1
            if key in seen:
                issues.append(
                    ConfigIssue(
                        ".".join(map(str, child)), "duplicate key (the last one would win)", line
                    )
                )
            seen.add(key)
            lines[child] = line
            _mark_lines(value_node, child, lines, issues)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            child = (*loc, i)
            lines[child] = item.start_mark.line + 1
            _mark_lines(item, child, lines, issues)


def read_yaml(text: str, source: str | None = None) -> tuple[Any, dict[Loc, int]]:
    """Parse YAML text; return the data and the line of each key path.

    Parameters
    ----------
    text : str
        One YAML document (safe subset: no Python tags).
    source : str, optional
        Where the text came from, e.g. the file name, named in errors.

    Returns
    -------
    data : object
        The parsed document, usually a dict; None for an empty document.
    lines : dict of tuple to int
        The 1-based line of every mapping key and list item, by its path of
        keys and indices, e.g. ``{("model", "retrieval", "radius"): 12}``.

    Raises
    ------
    casml.ConfigError
        For invalid YAML (with the line and column of the problem) or duplicate keys.
    """
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        lines: dict[Loc, int] = {}
        issues: list[ConfigIssue] = []
        if node is None:
            return None, lines
        _mark_lines(node, (), lines, issues)
        if issues:
            raise ConfigError(issues, source=source)
        return loader.construct_document(node), lines
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        context = getattr(exc, "context", None)
        message = f"invalid YAML: {problem}" + (f" ({context})" if context else "")
        if mark is not None:
            message += f" at column {mark.column + 1}"
        line = mark.line + 1 if mark is not None else None
        raise ConfigError([ConfigIssue("", message, line)], source=source) from None
    finally:
        loader.dispose()


# -- overrides -----------------------------------------------------------------------------------


def _parse_key(key: str) -> Loc | None:
    loc: list[str | int] = []
    for depth, segment in enumerate(key.split(".")):
        if depth and segment.isdigit():
            loc.append(int(segment))
            continue
        match = _SEGMENT.fullmatch(segment)
        if match is None:
            return None
        loc.append(match.group(1))
        loc.extend(int(i) for i in _INDEX.findall(match.group(2)))
    return tuple(loc)


def parse_overrides(overrides: Overrides) -> list[tuple[Loc, Any, str]]:
    """Parse overrides into ``(loc, value, key)`` triples.

    Parameters
    ----------
    overrides : list of str, mapping or None
        ``"model.retrieval.radius=0.002"`` strings, whose values are parsed as
        YAML (``0.002`` a float, ``true`` a bool, ``[1, 2]`` a list,
        ``{name: knn, k: 3}`` a mapping), or a mapping of dotted keys to values.
        ``policies.train[0].name`` and ``policies.train.0.name`` address a list item.

    Raises
    ------
    casml.ConfigError
        Listing every malformed override.
    """
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        items: list[tuple[str, Any, bool | None]] = [
            (str(k), v, False) for k, v in overrides.items()
        ]
    elif isinstance(overrides, str):
        raise ConfigError(
            [ConfigIssue("", f"overrides must be a list of KEY=VALUE strings, got {overrides!r}")]
        )
    else:
        items = []
        for item in overrides:
            key, sep, raw = str(item).partition("=")
            items.append((key.strip(), raw, True) if sep else (key.strip(), None, None))
    parsed: list[tuple[Loc, Any, str]] = []
    issues: list[ConfigIssue] = []
    for key, value, from_text in items:
        label = key or "<override>"
        if from_text is None:
            issues.append(
                ConfigIssue(
                    label,
                    f"override {key!r} has no '='; expected KEY=VALUE, e.g. "
                    "model.retrieval.radius=0.002",
                )
            )
            continue
        loc = _parse_key(key)
        if loc is None:
            issues.append(
                ConfigIssue(
                    label,
                    f"override key {key!r} is not a dotted path of names, e.g. "
                    "model.scoring.n_states or policies.train[0].name",
                )
            )
            continue
        if from_text:
            text = str(value)
            try:
                value = yaml.safe_load(text) if text.strip() else None
            except yaml.YAMLError as exc:
                problem = getattr(exc, "problem", None) or str(exc)
                issues.append(
                    ConfigIssue(label, f"override value {value!r} is not valid YAML: {problem}")
                )
                continue
        parsed.append((loc, value, key))
    if issues:
        raise ConfigError(issues, source="overrides")
    return parsed


def apply_overrides(
    data: Mapping[str, Any], overrides: Overrides
) -> tuple[dict[str, Any], set[Loc]]:
    """A copy of ``data`` with the overrides set; also the set of overridden paths.

    Missing intermediate sections are created, so an override can add a key;
    whether the key exists is the schema's to say.

    Parameters
    ----------
    data : mapping
        The config as read from YAML; not modified (the result is a deep copy).
    overrides : list of str, mapping or None
        As :func:`parse_overrides` takes them: ``"KEY=VALUE"`` strings with
        YAML values, or a mapping of dotted keys to values.

    Returns
    -------
    data : dict
        The config with every override set, in the order given.
    touched : set of tuple
        The path (keys and list indices) of each value an override set, so
        that an error there can be reported as coming from the override.

    Raises
    ------
    casml.ConfigError
        For malformed overrides, or one that goes through a value that is not
        a section (``seed.x=1``) or past the end of a list.
    """
    result: dict[str, Any] = copy.deepcopy(dict(data))
    touched: set[Loc] = set()
    issues: list[ConfigIssue] = []
    for loc, value, key in parse_overrides(overrides):
        node: Any = result
        for depth, part in enumerate(loc[:-1]):
            here = _dotted(loc[: depth + 1])
            nxt = loc[depth + 1]
            if isinstance(part, int):
                if not isinstance(node, list) or part >= len(node):
                    size = len(node) if isinstance(node, list) else 0
                    issues.append(
                        ConfigIssue(here, f"override {key!r}: no item {part} (the list has {size})")
                    )
                    break
                child = node[part]
            else:
                child = node.get(part)
                if child is None:
                    child = node[part] = [] if isinstance(nxt, int) else {}
            if isinstance(nxt, int) and not isinstance(child, list):
                issues.append(ConfigIssue(here, f"override {key!r}: {here} is not a list"))
                break
            if isinstance(nxt, str) and not isinstance(child, dict):
                issues.append(
                    ConfigIssue(
                        here,
                        f"override {key!r}: {here} is a {type(child).__name__} "
                        f"({child!r}), not a section with keys",
                    )
                )
                break
            node = child
        else:
            last = loc[-1]
            if isinstance(last, int) and last >= len(node):
                issues.append(
                    ConfigIssue(
                        _dotted(loc), f"override {key!r}: no item {last} (the list has {len(node)})"
                    )
                )
                continue
            node[last] = value
            touched.add(loc)
    if issues:
        raise ConfigError(issues, source="overrides")
    return result, touched


def _dotted(loc: Loc) -> str:
    return dotted_path(loc)


# -- validation ----------------------------------------------------------------------------------


def validate_config(
    data: Any,
    *,
    base_dir: str | os.PathLike[str] | None = None,
    source: str | None = None,
    lines: Mapping[Loc, int] | None = None,
    overridden: set[Loc] | None = None,
    plugin_manager: PluginManager | None = None,
) -> RunConfigBase:
    """Validate a config mapping into a ``RunConfig``.

    Parameters
    ----------
    data : mapping
        The parsed config.
    base_dir : path-like, optional
        Folder that relative policy files are read from (default: the
        current directory).
    source : str, optional
        Where the config came from, named in the error.
    lines : mapping, optional
        YAML line of each key path, for the error.
    overridden : set of loc tuples, optional
        Paths set by overrides (the error says so).
    plugin_manager : PluginManager, optional
        Whose strategies and backends are valid (default: the process-wide one).

    Raises
    ------
    casml.ConfigError
        Listing every problem.
    """
    run_config = build_run_config(plugin_manager)
    if isinstance(data, BaseModel):
        data = data.model_dump()
    if not isinstance(data, Mapping):
        kind = "an empty document" if data is None else f"a {type(data).__name__}"
        raise ConfigError(
            [
                ConfigIssue(
                    "",
                    f"expected a mapping of sections ({', '.join(run_config.model_fields)}), "
                    f"got {kind}",
                    1 if lines is not None else None,
                )
            ],
            source=source,
        )
    context = {"base_dir": str(base_dir) if base_dir is not None else None}
    try:
        return run_config.model_validate(data, context=context)
    except ValidationError as exc:
        touched = overridden or set()

        def note(loc: Loc) -> str:
            hit = any(loc[: len(t)] == t or t[: len(loc)] == loc for t in touched)
            return " (set by an override)" if hit else ""

        issues = issues_from_error(exc, run_config, lines=lines, note=note)
        raise ConfigError(issues, source=source) from None


def load_config(
    path: str | os.PathLike[str],
    overrides: Overrides = None,
    *,
    plugin_manager: PluginManager | None = None,
) -> RunConfigBase:
    """Read a YAML run config, apply overrides and validate it.

    Parameters
    ----------
    path : path-like
        The YAML file.  Relative policy files in it are read from its folder;
        without an ``output`` key the results go to ``results/<file stem>``.
    overrides : list of str or mapping, optional
        ``["model.retrieval.radius=0.002", ...]``, applied after reading; see
        :func:`parse_overrides`.
    plugin_manager : PluginManager, optional
        Whose strategies and backends are valid (default: the process-wide one).

    Returns
    -------
    casml.schemas.RunConfig

    Raises
    ------
    casml.ConfigError
        Listing every problem with its dotted path and YAML line: an
        unreadable file, invalid YAML, a malformed override, an invalid value.

    Examples
    --------
    >>> import casml
    >>> config = casml.load_config("configs/paper/fig4.yaml",
    ...                            ["model.scoring.n_states=5"])  # doctest: +SKIP
    """
    file = Path(path)
    source = str(file)
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ConfigError(
            [ConfigIssue("", f"cannot read the config file {source}: {reason}")], source=source
        ) from None
    data, lines = read_yaml(text, source=source)
    if isinstance(data, Mapping) and "output" not in data:
        data = {**data, "output": str(Path("results") / file.stem)}
    overridden: set[Loc] = set()
    if overrides:
        if not isinstance(data, Mapping):
            data = {}
        try:
            data, overridden = apply_overrides(data, overrides)
        except ConfigError as exc:
            raise ConfigError(exc.errors, source=f"{source} overrides") from None
    return validate_config(
        data,
        base_dir=file.parent,
        source=source,
        lines=lines,
        overridden=overridden,
        plugin_manager=plugin_manager,
    )
