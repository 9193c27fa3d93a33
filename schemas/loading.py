"""Reading a run config from YAML, with ``a.b=value`` overrides and line-numbered errors.

Everything that can be wrong with a config file — it cannot be read, it is
not YAML, an override is malformed, a value is invalid — is reported as one
:class:`casml.ConfigError` that lists every problem with its dotted path and,
where known, its line.

An override sets one value, or replaces a whole section with a YAML mapping
(``model.retrieval={name: knn, k: 5}``: nothing of the old section is
kept).  An override of a section's ``name`` or ``kind`` that switches it to
another strategy, backend, experiment kind or policy kind
(``model.retrieval.name=knn``) keeps the keys the new one has too and drops
those only the old one has (the ``radius`` of ``radius`` retrieval), saying
so on the ``casml`` logger at level INFO; keys neither has are still errors.
"""

from __future__ import annotations

import copy
import logging
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from pydantic import BaseModel, ValidationError

from casml.errors import ConfigError, ConfigIssue
from casml.schemas.issues import Loc, issues_from_error
from casml.schemas.run import RunConfigBase, build_run_config
from casml.schemas.unions import union_at
from casml.utils.validation import dotted_path

if TYPE_CHECKING:
    from casml.hooks.manager import PluginManager
    from casml.registry import Registry

__all__ = [
    "MAX_YAML_DEPTH",
    "MAX_YAML_VALUES",
    "ConfigLoader",
    "Overrides",
    "apply_overrides",
    "load_config",
    "load_yaml_value",
    "parse_overrides",
    "read_yaml",
    "validate_config",
]

Overrides = Sequence[str] | Mapping[str, Any] | None
"""``["a.b=value", ...]`` (values parsed as YAML) or ``{"a.b": value, ...}``."""

_log = logging.getLogger(__name__)

_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_-]*)((?:\[\d+\])*)")
_INDEX = re.compile(r"\[(\d+)\]")


# -- YAML with line numbers ----------------------------------------------------------------------


class ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader, reading ``1e-3`` and ``2E5`` as floats (YAML 1.2) as well.

    PyYAML follows YAML 1.1, whose floats need a dot and a signed exponent
    (``1.0e-3``), so ``radius: 1e-3`` was the string ``'1e-3'``; with config
    numbers strict, that would be an error, and editors (YAML 1.2) see a number.
    """


ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)

_KEY_TAGS = {
    "tag:yaml.org,2002:int": "an integer",
    "tag:yaml.org,2002:float": "a number",
    "tag:yaml.org,2002:bool": "a boolean",
    "tag:yaml.org,2002:null": "null",
    "tag:yaml.org,2002:timestamp": "a date",
}
"""Tags of the YAML scalars that are no names: such a mapping key is not a config key."""

_MERGE_TAG = "tag:yaml.org,2002:merge"


def load_yaml_value(text: str) -> Any:
    """One YAML value, as a ``--set`` override or a config file has it (see :class:`ConfigLoader`).

    The value is read as a config file is (:func:`read_yaml`), with the same
    limits: at most :data:`MAX_YAML_DEPTH` levels of nesting and
    :data:`MAX_YAML_VALUES` values, no recursive alias, no duplicate key.

    Parameters
    ----------
    text : str
        The YAML text, e.g. ``"0.002"``, ``"1e-3"``, ``"[1, 2]"`` or ``"{name: knn}"``.

    Returns
    -------
    object
        The value; None for blank text.

    Raises
    ------
    casml.ConfigError
        If the text is not YAML, or is beyond those limits.
    """
    # a SafeLoader subclass: no Python tags
    return read_yaml(text)[0] if text.strip() else None


MAX_YAML_VALUES = 100_000
"""Most values (mapping keys and list items, aliases expanded) a config document may hold.

A run config has a few hundred; the cap stops a "billion laughs" document,
whose nested aliases expand exponentially, before it is built.
"""

MAX_YAML_DEPTH = 100
"""Deepest nesting of sections and lists a config document may have."""


class _TooBig(Exception):
    """Raised inside :func:`_mark_lines` to stop the walk at the first hard limit."""

    def __init__(self, issue: ConfigIssue) -> None:
        super().__init__(issue.message)
        self.issue = issue


def _mark_lines(
    node: yaml.Node,
    loc: Loc,
    lines: dict[Loc, int],
    issues: list[ConfigIssue],
    ancestors: tuple[yaml.Node, ...] = (),
    count: list[int] | None = None,
    bad_keys: list[tuple[Loc, yaml.Node]] | None = None,
) -> None:
    """Record the 1-based line of every key path under ``node``; flag duplicate keys.

    Aliases are followed (an alias is the anchored node itself), so a node
    among its own ancestors is a recursive alias, reported as an issue, and
    ``count`` (values visited so far) stops a document that expands past
    :data:`MAX_YAML_VALUES`; both raise :class:`_TooBig`.  A key that YAML
    reads as no string (``1:``, ``~:``, ``true:``) is an issue, and
    ``(parent path, key node)`` goes to ``bad_keys`` so that the caller can
    drop it from the data.
    """
    count = [0] if count is None else count
    bad_keys = [] if bad_keys is None else bad_keys
    if not isinstance(node, yaml.MappingNode | yaml.SequenceNode):
        return
    here = lines.get(loc, node.start_mark.line + 1)
    if any(node is a for a in ancestors):
        anchor = node.start_mark.line + 1
        raise _TooBig(
            ConfigIssue(
                dotted_path(loc),
                f"recursive YAML alias: this value contains itself (the anchor is on line "
                f"{anchor}); a config cannot be infinite",
                here,
            )
        )
    if len(ancestors) >= MAX_YAML_DEPTH:
        raise _TooBig(
            ConfigIssue(
                dotted_path(loc),
                f"nested more than {MAX_YAML_DEPTH} levels deep; a run config has a few levels",
                here,
            )
        )
    inner = (*ancestors, node)
    if isinstance(node, yaml.MappingNode):
        children: list[tuple[Loc, int, yaml.Node]] = []
        seen: set[Any] = set()
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
            if key is None:
                continue
            if key_node.tag in _KEY_TAGS:
                text = key if key else "an empty key"
                issues.append(
                    ConfigIssue(
                        dotted_path((*loc, key)),
                        f"not a key name: YAML reads {text} as {_KEY_TAGS[key_node.tag]}, and "
                        "config keys are names (the value is ignored)",
                        key_node.start_mark.line + 1,
                    )
                )
                bad_keys.append((loc, key_node))
                continue
            if key_node.tag == _MERGE_TAG:
                key = "<<"
            child = (*loc, key)
            children.append((child, key_node.start_mark.line + 1, value_node))
            if key in seen:
                issues.append(
                    ConfigIssue(
                        ".".join(map(str, child)),
                        "duplicate key (the last one would win)",
                        key_node.start_mark.line + 1,
                    )
                )
            seen.add(key)
    else:
        children = [
            ((*loc, i), item.start_mark.line + 1, item) for i, item in enumerate(node.value)
        ]
    for child, line, value in children:
        count[0] += 1
        if count[0] > MAX_YAML_VALUES:
            top = loc[:1]  # deep inside the expansion the path and line say little
            raise _TooBig(
                ConfigIssue(
                    dotted_path(top),
                    f"the document holds more than {MAX_YAML_VALUES:,} values once its YAML "
                    "aliases are expanded (aliases of aliases repeat exponentially); a run "
                    "config needs a few hundred",
                    lines.get(top, here) if top else here,
                )
            )
        lines.setdefault(child, line)
        _mark_lines(value, child, lines, issues, inner, count, bad_keys)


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
    data, lines, issues = _read_yaml(text, source)
    if issues:
        raise ConfigError(issues, source=source)
    return data, lines


def _read_yaml(text: str, source: str | None) -> tuple[Any, dict[Loc, int], list[ConfigIssue]]:
    """:func:`read_yaml`, returning the duplicate keys as issues beside the data.

    A document that cannot be parsed or built (invalid YAML, a recursive
    alias, too deep or too big) still raises ``ConfigError``: there is no data
    to validate.
    """
    loader = ConfigLoader(text)
    try:
        node = loader.get_single_node()
        lines: dict[Loc, int] = {}
        issues: list[ConfigIssue] = []
        if node is None:
            return None, lines, issues
        bad_keys: list[tuple[Loc, yaml.Node]] = []
        try:
            _mark_lines(node, (), lines, issues, bad_keys=bad_keys)
        except _TooBig as exc:
            raise ConfigError([exc.issue], source=source) from None
        data = loader.construct_document(node)
        for parent, key_node in bad_keys:  # reported; validating them would repeat it worse
            section = _at(data, parent)
            if isinstance(section, dict):
                section.pop(loader.construct_object(key_node), None)
        return data, lines, issues
    except RecursionError:
        # PyYAML composes and constructs recursively: thousands of nested brackets
        message = f"invalid YAML: nested too deeply (more than {MAX_YAML_DEPTH} levels)"
        raise ConfigError([ConfigIssue("", message, None)], source=source) from None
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


def _at(data: Any, loc: Loc) -> Any:
    """The value at ``loc`` in ``data`` (None if the path does not lead anywhere)."""
    for part in loc:
        if isinstance(data, dict):
            data = data.get(part)
        elif isinstance(data, list) and isinstance(part, int) and part < len(data):
            data = data[part]
        else:
            return None
    return data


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
        Listing every malformed override; also when ``overrides`` is neither
        a sequence of strings nor a mapping.
    """
    parsed, issues = _parse_overrides(overrides)
    if issues:
        raise ConfigError(issues, source="overrides")
    return parsed


_OVERRIDES_FORM = (
    "a sequence of 'KEY=VALUE' strings (e.g. ['model.retrieval.radius=0.002']) or a mapping "
    "of dotted keys to values (e.g. {'model.retrieval.radius': 0.002})"
)


def _parse_overrides(overrides: Any) -> tuple[list[tuple[Loc, Any, str]], list[ConfigIssue]]:
    """:func:`parse_overrides`, returning the well-formed overrides and the issues of the rest."""
    if overrides is None:
        return [], []
    items: list[tuple[str, Any, bool | None]] = []
    issues: list[ConfigIssue] = []
    if isinstance(overrides, Mapping):
        items = [(str(k), v, False) for k, v in overrides.items()]
    elif isinstance(overrides, str | bytes) or not isinstance(overrides, Iterable):
        got = (
            f"the string {overrides!r}"
            if isinstance(overrides, str | bytes)
            else (f"{type(overrides).__name__} {overrides!r}")
        )
        return [], [ConfigIssue("overrides", f"expected {_OVERRIDES_FORM}, got {got}")]
    else:
        for item in overrides:
            if not isinstance(item, str):
                issues.append(
                    ConfigIssue(
                        "overrides",
                        f"override {item!r} ({type(item).__name__}) is not a 'KEY=VALUE' "
                        "string; overrides are " + _OVERRIDES_FORM,
                    )
                )
                continue
            key, sep, raw = item.partition("=")
            items.append((key.strip(), raw, True) if sep else (key.strip(), None, None))
    parsed: list[tuple[Loc, Any, str]] = []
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
        if len(loc) > MAX_YAML_DEPTH:
            issues.append(
                ConfigIssue(
                    label[:60] + "...",
                    f"override key of {len(loc)} parts: a config is nested at most "
                    f"{MAX_YAML_DEPTH} levels deep",
                )
            )
            continue
        if from_text:
            text = str(value)
            try:
                value = load_yaml_value(text)
            except ConfigError as exc:
                problem = exc.errors[0].message.removeprefix("invalid YAML: ")
                shown = text if len(text) <= 60 else f"{text[:40]}... ({len(text)} characters)"
                issues.append(
                    ConfigIssue(label, f"override value {shown!r} is not valid YAML: {problem}")
                )
                continue
        parsed.append((loc, value, key))
    return parsed, issues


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
    parsed, issues = _parse_overrides(overrides)
    result, touched, more = _apply_overrides(data, parsed)
    if issues or more:
        raise ConfigError([*issues, *more], source="overrides")
    return result, touched


def _apply_overrides(
    data: Mapping[str, Any],
    parsed: Sequence[tuple[Loc, Any, str]],
    root: type[BaseModel] | None = None,
) -> tuple[dict[str, Any], set[Loc], list[ConfigIssue]]:
    """:func:`apply_overrides` of parsed overrides; also the issues of those that do not fit.

    With ``root`` (the ``RunConfig`` class), an override that switches a
    tagged section to another member drops the keys of the old one
    (:func:`_switch_member`).
    """
    result: dict[str, Any] = copy.deepcopy(dict(data))
    touched: set[Loc] = set()
    issues: list[ConfigIssue] = []
    for loc, value, key in parsed:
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
            if root is not None and last in ("name", "kind") and isinstance(node, dict):
                _switch_member(root, result, loc, node, value, key, touched)
            node[last] = value
            touched.add(loc)
    return result, touched, issues


def _switch_member(
    root: type[BaseModel],
    data: dict[str, Any],
    loc: Loc,
    section: dict[str, Any],
    value: Any,
    key: str,
    touched: set[Loc],
) -> None:
    """Before ``section[loc[-1]] = value``: drop the keys only the old member has.

    When ``section`` (at ``loc[:-1]``) is a tagged union whose key is
    ``loc[-1]`` and the override selects another known member, every key of
    ``section`` that the old member has and the new one does not is removed,
    unless an earlier override set it (then it is the user's and an error).
    """
    union = union_at(root, data, loc[:-1])
    if union is None or union.field != loc[-1]:
        return
    old = union.member_of(section)
    if old is None or not isinstance(value, str) or value not in union.members or value == old:
        return
    keeps = union.members[value].model_fields
    for name in [k for k in section if k in union.members[old].model_fields]:
        if name == union.field or name in keeps or (*loc[:-1], name) in touched:
            continue
        dropped = section.pop(name)
        _log.info(
            "override %s=%s: dropped %s (%s), a parameter of the %s %r that %r does not take",
            key,
            value,
            _dotted((*loc[:-1], name)),
            _short(dropped),
            union.what,
            old,
            value,
        )


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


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
    plugin_manager: PluginManager | Registry | None = None,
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
    plugin_manager : PluginManager or casml.registry.Registry, optional
        Whose contributions (experiment kinds, models, strategies, backends)
        are valid; default: the built-ins only (no plugin is loaded).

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
            if any(loc[: len(t)] == t or t[: len(loc)] == loc for t in touched):
                return " (set by an override)"
            # an override of a section's kind or name changes which keys it has and needs
            for t in sorted(touched):
                if t[-1] in ("kind", "name") and loc[: len(t) - 1] == t[:-1]:
                    return f" (after the override of {_dotted(t)})"
            return ""

        issues = issues_from_error(exc, run_config, lines=lines, note=note)
        raise ConfigError(issues, source=source) from None


def load_config(
    path: str | os.PathLike[str],
    overrides: Overrides = None,
    *,
    plugin_manager: PluginManager | Registry | None = None,
) -> RunConfigBase:
    """Read a YAML run config, apply overrides and validate it.

    Parameters
    ----------
    path : path-like
        The YAML file.  Relative policy files in it are read from its folder;
        without an ``output`` key the results go to ``results/<file stem>``.
    overrides : list of str or mapping, optional
        ``["model.retrieval.radius=0.002", ...]`` or
        ``{"model.retrieval.radius": 0.002}``, applied after reading; see
        :func:`parse_overrides`.
    plugin_manager : PluginManager or casml.registry.Registry, optional
        Whose contributions (experiment kinds, models, strategies, backends)
        are valid; default: the built-ins only (no plugin is loaded).

    Returns
    -------
    casml.schemas.RunConfig

    Raises
    ------
    casml.ConfigError
        Listing every problem with its dotted path and YAML line: an
        unreadable file or invalid YAML (alone: nothing else can be checked),
        or, all at once, duplicate keys, malformed overrides (or ``overrides``
        of another type) and invalid values.

    Examples
    --------
    >>> import casml
    >>> config = casml.load_config("configs/paper/fig4.yaml",
    ...                            ["model.scoring.n_states=5"])  # doctest: +SKIP
    """
    if not isinstance(path, str | os.PathLike):
        raise ConfigError(
            [ConfigIssue("path", f"expected the path of a YAML file, got {type(path).__name__}")]
        )
    file = Path(path)
    source = str(file)
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ConfigError(
            [ConfigIssue("", f"cannot read the config file {source}: {reason}")], source=source
        ) from None
    # every problem at once: duplicate keys, malformed overrides and invalid values
    data, lines, issues = _read_yaml(text, source)
    parsed, override_issues = _parse_overrides(overrides)
    issues = [*issues, *override_issues]
    if data is None and parsed:
        data = {}  # an empty file completed by overrides
    if isinstance(data, Mapping) and "output" not in data:
        data = {**data, "output": str(Path("results") / file.stem)}
    overridden: set[Loc] = set()
    if parsed and isinstance(data, Mapping):  # else: validation says it must be a mapping
        root = build_run_config(plugin_manager)
        data, overridden, misfits = _apply_overrides(data, parsed, root)
        issues.extend(misfits)
    try:
        config = validate_config(
            data,
            base_dir=file.parent,
            source=source,
            lines=lines,
            overridden=overridden,
            plugin_manager=plugin_manager,
        )
    except ConfigError as exc:
        issues.extend(exc.errors)
    else:
        if not issues:
            return config
    raise ConfigError(sorted(issues, key=lambda i: (i.line or 0, i.path)), source=source)
