"""Checks of arguments, and pydantic validation errors turned into casml's dotted-path issues."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError, ValidationInfo
from pydantic_core import ErrorDetails, PydanticCustomError

from casml.errors import ConfigIssue

__all__ = [
    "SCALAR_ERRORS",
    "check_generator",
    "dotted_path",
    "error_message",
    "issues_from_validation_error",
    "numbers_only",
    "reject_non_number",
]

SCALAR_ERRORS = frozenset({"int_not_bool", "int_not_str", "float_not_bool", "float_not_str"})
"""Error types of a boolean or string where a number belongs; their messages name the value."""

_YAML_BOOLEANS = "YAML reads true/false, yes/no and on/off as booleans"


def check_generator(rng: object, name: str = "rng") -> np.random.Generator:
    """Return ``rng`` if it is a :class:`numpy.random.Generator`, else raise.

    Every random draw in casml comes from a generator passed down explicitly,
    so that one seed reproduces a run; a seed or ``None`` in its place is a
    mistake to report, not to paper over with a fresh, unseeded generator.

    Parameters
    ----------
    rng : object
        The argument to check.
    name : str, default="rng"
        The argument's name, for the message.

    Returns
    -------
    numpy.random.Generator
        ``rng`` itself.

    Raises
    ------
    ValueError
        Naming ``name`` when ``rng`` is not a Generator.
    """
    if not isinstance(rng, np.random.Generator):
        seedlike = rng is None or isinstance(rng, int)
        hint = " (use numpy.random.default_rng(seed))" if seedlike else ""
        raise ValueError(f"{name} must be a numpy.random.Generator{hint}, got {rng!r}")
    return rng


def dotted_path(loc: tuple[Any, ...], prefix: str = "") -> str:
    """Join a pydantic ``loc`` into ``a.b[0].c``, after ``prefix``.

    Parameters
    ----------
    loc : tuple of str or int
        A pydantic error location: field names and list indices.
    prefix : str, default=""
        The path of the validated section within the whole config, e.g.
        ``"model.retrieval"``, so that a message names the full key.

    Returns
    -------
    str
        The dotted path, e.g. ``"model.retrieval.radius"`` or ``"policies.train[2].name"``.
    """
    path = prefix
    for part in loc:
        if isinstance(part, int):
            path += f"[{part}]"
        else:
            path = f"{path}.{part}" if path else str(part)
    return path


def error_message(error: Mapping[str, Any]) -> str:
    """The text of one pydantic error, without pydantic's ``"Value error, "`` prefix.

    A validator's own ``ValueError`` already says what is wrong and what is
    expected; pydantic prepends the exception's class to it.  Every place
    that reports a pydantic error (strategy parameters, backend parameters,
    config files) words it through this function.

    Parameters
    ----------
    error : pydantic_core.ErrorDetails or mapping
        One entry of :meth:`pydantic.ValidationError.errors`.

    Returns
    -------
    str
        The message, e.g. ``"Input should be greater than 0"``.
    """
    message = error["msg"]
    if error["type"] == "value_error":
        message = message.removeprefix("Value error, ")
    return message


def _describe(error: ErrorDetails) -> str:
    message = error_message(error)
    if error["type"] == "extra_forbidden":
        return "unknown key (not a parameter here)"
    if error["type"] == "missing":
        return "required, but missing"
    value = error.get("input")
    if isinstance(value, dict | list) or value is None or error["type"] in SCALAR_ERRORS:
        return message
    return f"{message} (got {value!r})"


def issues_from_validation_error(exc: ValidationError, prefix: str = "") -> list[ConfigIssue]:
    """One :class:`casml.errors.ConfigIssue` per error in ``exc``, paths under ``prefix``.

    Parameters
    ----------
    exc : pydantic.ValidationError
        The error of validating one section of a config.
    prefix : str, default=""
        The section's dotted path, prepended to every issue's path.

    Returns
    -------
    list of casml.errors.ConfigIssue
        In pydantic's order, with messages worded for config authors
        (e.g. "unknown key" rather than pydantic's ``extra_forbidden``).
    """
    return [ConfigIssue(dotted_path(tuple(e["loc"]), prefix), _describe(e)) for e in exc.errors()]


def reject_non_number(value: Any, what: str, kind: str) -> None:
    """Raise a pydantic error for a boolean or a string where a number belongs.

    pydantic's lax mode reads ``True`` as 1 and ``"0.5"`` as 0.5; a config
    or a strategy parameter must not (``radius: true`` is not one metre).
    Config sections and strategy parameters share this check, so both say
    the same thing.

    Parameters
    ----------
    value : object
        The raw input.
    what : str
        The expected form, e.g. ``"an integer"``.
    kind : {"int", "float"}
        Prefix of the error type (``int_not_bool``, ``float_not_str``, ...).

    Raises
    ------
    pydantic_core.PydanticCustomError
        For a boolean (numpy's too) or a string.
    """
    if isinstance(value, bool | np.bool_):
        raise PydanticCustomError(
            f"{kind}_not_bool",
            "expected {what}, got {value} (a boolean: {hint})",
            {"what": what, "value": repr(value), "hint": _YAML_BOOLEANS},
        )
    if isinstance(value, str | bytes):
        text = repr(value)
        text = text if len(text) <= 60 else text[:57] + "..."
        try:
            float(value)
            hint = ": write the number without quotes"
        except ValueError:
            hint = ""
        raise PydanticCustomError(
            f"{kind}_not_str",
            "expected {what}, got {value} (a string{hint})",
            {"what": what, "value": text, "hint": hint},
        )


def numbers_only(cls: type[BaseModel], value: Any, info: ValidationInfo) -> Any:
    """A ``mode="before"`` field validator: ``int``/``float`` fields take numbers only.

    Shared by the strategies' and the backends' parameter models
    (``field_validator("*", mode="before")(numbers_only)``), so that
    ``radius=True`` or ``settle_cycles="3"`` is an error naming the field in
    both, with the message of :func:`reject_non_number`.

    ``cls``, the model being validated, comes first, as in a classmethod.

    Parameters
    ----------
    value : object
        The raw input of one field.
    info : pydantic.ValidationInfo
        Which field it is.

    Returns
    -------
    object
        ``value``, unchanged, for pydantic's own validation to follow.
    """
    field = cls.model_fields.get(info.field_name or "")
    if field is not None and field.annotation in (int, float):
        kind = "int" if field.annotation is int else "float"
        reject_non_number(value, "an integer" if kind == "int" else "a number", kind)
    return value
