"""pydantic validation errors of a run config as :class:`casml.errors.ConfigIssue` lists.

Each issue names the dotted config path (``model.retrieval.radius``, without
pydantic's union tags), the expected form (the field's description), the
value received and, when the config came from YAML, the line.
"""

from __future__ import annotations

import difflib
import typing
from collections.abc import Callable, Mapping
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from casml.errors import ConfigIssue
from casml.schemas.sections import FIELD_ERROR, SCALAR_ERRORS
from casml.schemas.unions import UNKNOWN_CHOICE, UnionInfo, is_tag, union_info
from casml.utils.validation import dotted_path, error_message

__all__ = ["issues_from_error", "line_for"]

Loc = tuple[str | int, ...]

SELF_DESCRIBING = frozenset(
    {
        "output_is_file",
        "output_under_file",
        "file_not_found",
        "policy_file_invalid",
        "unknown_policy",
    }
)
"""Error types of casml's own validators, whose messages already name the value."""


def line_for(lines: Mapping[Loc, int], loc: Loc) -> int | None:
    """The YAML line of ``loc`` or, failing that, of its nearest enclosing key.

    pydantic reports some errors below any key the file has (a missing field,
    an item of a list written inline), so the line of the nearest enclosing
    key is the best place to point at.

    Parameters
    ----------
    lines : mapping of tuple to int
        The 1-based line of each key path, as :func:`casml.schemas.loading.read_yaml`
        returns it, e.g. ``{("model", "retrieval", "radius"): 12}``.
    loc : tuple of str and int
        The path of the value in error, keys and list indices, without
        pydantic's union tags.

    Returns
    -------
    int or None
        The 1-based line, or None when no prefix of ``loc`` (not even its
        first key) is in ``lines``.
    """
    for end in range(len(loc), 0, -1):
        line = lines.get(loc[:end])
        if line is not None:
            return line
    return None


def _model_of(annotation: Any, tag: object = None) -> type[BaseModel] | None:
    """The pydantic model class an annotation stands for (the union member of ``tag``)."""
    stack = [annotation]
    while stack:
        item = stack.pop()
        if isinstance(item, type) and issubclass(item, BaseModel):
            if tag is None or _tag_of(item) == tag:
                return item
            continue
        metadata = getattr(item, "__metadata__", ())
        if tag is not None and any(getattr(m, "tag", None) == tag for m in metadata):
            return _model_of(typing.get_args(item)[0])
        stack.extend(reversed(typing.get_args(item)))
    return None


def _tag_of(model: type[BaseModel]) -> str | None:
    for field in ("name", "kind"):
        info = model.model_fields.get(field)
        if info is not None:
            args = typing.get_args(info.annotation)
            if len(args) == 1:
                return f"{field}={args[0]}"
    return None


def _resolve(root: type[BaseModel], loc: Loc) -> tuple[type[BaseModel] | None, FieldInfo | None]:
    """The model holding the last field of ``loc`` (a pydantic loc, tags included) and its info."""
    model: type[BaseModel] | None = root
    annotation: Any = None
    last = len(loc) - 1
    for i, part in enumerate(loc):
        if is_tag(part):
            model = _model_of(annotation, part)
        elif isinstance(part, str):
            if model is None:
                return None, None
            info = model.model_fields.get(part)
            if i == last or info is None:
                return model, info
            annotation = info.annotation
            model = _model_of(annotation)
    return model, None


def _union_for(root: type[BaseModel], loc: Loc) -> UnionInfo | None:
    """The tagged union that validates the value at pydantic ``loc`` (tags included)."""
    model: type[BaseModel] | None = root
    annotation: Any = None
    metadata: Any = ()
    for part in loc:
        if is_tag(part):
            model = _model_of(annotation, part)
            annotation, metadata = None, ()
        elif isinstance(part, int):
            args = typing.get_args(annotation)
            annotation, metadata = (args[0] if args else None), ()
        else:
            if model is None:
                return None
            info = model.model_fields.get(part)
            if info is None:
                return None
            annotation, metadata = info.annotation, info.metadata
            model = _model_of(annotation)
    return union_info(annotation, metadata)


def closest(name: object, names: list[str]) -> str | None:
    """The name of ``names`` closest to ``name``, ignoring case (as the registry's), or None."""
    if not isinstance(name, str):
        return None
    lowered = {n.lower(): n for n in names}
    close = difflib.get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.6)
    return lowered[close[0]] if close else None


def _members_hint(union: UnionInfo, tag: object, key: str) -> str:
    """Which other members of ``union`` have ``key``, and how to select one.

    ``: 'radii' belongs to the experiment kind 'radius_sweep' (select it with
    kind: radius_sweep), not to 'approximation'``; empty when none has it.
    """
    current = str(tag).partition("=")[2]
    others = [m for m in union.members_with(key) if m != current]
    if not others:
        return ""
    what, field = union.what, union.field
    if len(others) == 1:
        owner = f"the {what} {others[0]!r} (select it with {field}: {others[0]})"
    else:
        owner = f"the {what}s " + ", ".join(f"{o!r}" for o in others) + f" (select one by {field})"
    return f": {key!r} belongs to {owner}, not to {current!r}"


_LENGTH_WORDS = {"List": "a list", "Tuple": "a list", "Set": "a list", "Dictionary": "a mapping"}


def _length_message(kind: str, ctx: Mapping[str, Any], value: Any) -> str:
    """pydantic's ``too_short``/``too_long`` reworded: ``expected at least 1 item, got none``."""
    what = _LENGTH_WORDS.get(str(ctx.get("field_type")), "a value")
    if kind == "too_short":
        bound, limit = "at least", ctx.get("min_length")
    else:
        bound, limit = "at most", ctx.get("max_length")
    actual = ctx.get("actual_length")
    if actual is None and hasattr(value, "__len__"):
        actual = len(value)
    got = "none" if actual == 0 else f"{actual:,}" if isinstance(actual, int) else "more"
    items = "item" if limit == 1 else "items"
    return f"expected {what} of {bound} {limit:,} {items}, got {got}"


def _a(noun: str) -> str:
    """``noun`` with its indefinite article: ``an experiment kind``, ``a backend``."""
    return ("an " if noun[:1].lower() in "aeiou" else "a ") + noun


def _got(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _describe(error: Mapping[str, Any], root: type[BaseModel], loc: Loc) -> tuple[str, str]:
    """(path suffix, message) for one pydantic error."""
    kind, ctx, value = error["type"], error.get("ctx") or {}, error.get("input")
    if kind == UNKNOWN_CHOICE:
        field, what, choices = ctx["field"], ctx["what"], ctx["choices"]
        if not isinstance(value, Mapping):
            names = str(ctx.get("names", "")).split("\n")
            hint = f"; write {{{field}: {value}, ...}}" if value in names else ""
            return "", (
                f"expected a mapping {{{field}: ..., ...}} selecting {_a(what)} "
                f"(one of {choices}), got {_got(value)}{hint}"
            )
        if field not in value:
            return f".{field}", f"required: the {what}, one of {choices}"
        close = closest(value[field], str(ctx.get("names", "")).split("\n"))
        hint = f" (did you mean {close!r}?)" if close is not None else ""
        return f".{field}", f"unknown {what} {_got(value[field])}{hint}; expected one of {choices}"
    if kind == FIELD_ERROR:
        return f".{ctx['field']}", ctx["message"]
    if kind in SELF_DESCRIBING:
        return "", error["msg"]
    if kind == "missing":
        _, info = _resolve(root, loc)
        hint = f" ({info.description})" if info is not None and info.description else ""
        return "", f"required, but missing{hint}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        _, info = _resolve(root, loc)
        hint = f"; expected: {info.description}" if info is not None and info.description else ""
        return "", f"expected a mapping of keys (a section), got {_got(value)}{hint}"
    if kind == "extra_forbidden":
        holder, _ = _resolve(root, (*loc[:-1], "__none__"))
        if holder is None:
            return "", "unknown key"
        known = list(holder.model_fields)
        union = _union_for(root, loc[:-2]) if len(loc) >= 2 and is_tag(loc[-2]) else None
        hint = _members_hint(union, loc[-2], str(loc[-1])) if union is not None else ""
        if not hint:
            similar = difflib.get_close_matches(str(loc[-1]), known, n=1)
            hint = f" (did you mean {similar[0]!r}?)" if similar else ""
        return "", f"unknown key{hint}; the keys here are: {', '.join(known)}"
    if kind in ("too_short", "too_long"):
        _, info = _resolve(root, loc)
        described = info is not None and info.description
        expected = f"; expected: {info.description}" if info is not None and described else ""
        return "", _length_message(kind, ctx, value) + expected
    _, info = _resolve(root, loc)
    expected = f"; expected: {info.description}" if info is not None and info.description else ""
    named = isinstance(value, Mapping | list) or kind in SCALAR_ERRORS  # these name the value
    got = "" if named else f" (got {_got(value)})"
    return "", f"{error_message(error)}{got}{expected}"


def issues_from_error(
    exc: ValidationError,
    root: type[BaseModel],
    *,
    lines: Mapping[Loc, int] | None = None,
    note: Callable[[Loc], str] | None = None,
) -> list[ConfigIssue]:
    """One issue per error of ``exc``, raised by validating ``root``.

    Parameters
    ----------
    exc : pydantic.ValidationError
        The error.
    root : type of pydantic.BaseModel
        The model that was validated (to look fields up).
    lines : mapping of loc tuple to int, optional
        YAML line of each key path.
    note : callable, optional
        Extra text for an issue at a data path (e.g. " (set by an override)"); an
        issue with a note gets no line.

    Returns
    -------
    list of ConfigIssue
        Sorted by line, then path.
    """
    issues = []
    for error in exc.errors():
        loc = tuple(error["loc"])
        suffix, message = _describe(error, root, loc)
        data_loc = tuple(part for part in loc if not is_tag(part))
        path = (dotted_path(data_loc) + suffix).lstrip(".")
        full_loc = data_loc + tuple(p for p in suffix.split(".") if p)
        extra = note(full_loc) if note is not None else ""
        # a value set by an override has no line in the file
        line = line_for(lines, full_loc) if lines and not extra else None
        message += extra
        issues.append(ConfigIssue(path, message, line))
    return sorted(issues, key=lambda i: (i.line or 0, i.path))
