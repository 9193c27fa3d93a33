"""``casml plugins``: every registered plugin with its contributions and their parameters."""

from __future__ import annotations

import argparse
import json
import types
import typing
from typing import Any, Literal

from casml.runs.cli.common import EXIT_OK, _manager


def _cmd_plugins(args: argparse.Namespace) -> int:
    manager = _manager(args)
    listing = [_plugin_entry(info) for info in manager.list_plugins()]
    if args.json:
        print(json.dumps(listing, indent=2, default=repr))
        return EXIT_OK
    for entry in listing:
        origin = entry["origin"] + (f", {entry['distribution']}" if entry["distribution"] else "")
        print(f"{entry['name']}  ({origin}; {entry['module']})")
        if entry["hooks"]:
            print(f"  hooks: {', '.join(entry['hooks'])}")
        for item in entry["contributions"]:
            print(f"  {item['what']} {item['name']!r}  ({item['target']})")
            if item.get("unavailable"):
                print(f"    parameters unavailable: {item['unavailable']}")
            else:
                _print_params(item["params"])
    return EXIT_OK


def _print_params(params: list[dict[str, Any]]) -> None:
    if not params:
        print("    (no parameters)")
    for param in params:
        default = "required" if param["required"] else f"default {param['default']!r}"
        description = f"  {param['description']}" if param["description"] else ""
        print(f"    {param['name']}: {param['type']} = {default}{description}")


def _type_name(annotation: Any) -> str:
    """A parameter's type as a reader writes it: ``tuple[float, float]``, ``int | None``.

    Constraints (``Annotated[float, Ge(0)]``) are left to the description,
    which states them in words and units.
    """
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin is Literal:
        return "{" + ", ".join(repr(a) for a in args) + "}"
    if annotation is type(None) or annotation is None:
        return "None"
    if origin is typing.Union or origin is types.UnionType:  # None last, as one writes it
        ordered = sorted(args, key=lambda a: a is type(None))
        return " | ".join(_type_name(a) for a in ordered)
    if origin is not None and args:
        name = getattr(origin, "__name__", None) or str(origin).replace("typing.", "")
        inner = ", ".join("..." if a is Ellipsis else _type_name(a) for a in args)
        return f"{name}[{inner}]"
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def _params_of(model: Any) -> list[dict[str, Any]]:
    params = []
    for name, info in model.model_fields.items():
        default = None if info.is_required() else info.get_default(call_default_factory=True)
        params.append(
            {
                "name": name,
                "type": _type_name(info.annotation),
                "required": info.is_required(),
                "default": default,
                "description": info.description or "",
            }
        )
    return params


def _target_name(entry: Any) -> str:
    if isinstance(entry.target, str):
        return entry.target
    return f"{entry.target.__module__}.{entry.target.__qualname__}"


def _plugin_entry(info: Any) -> dict[str, Any]:
    from casml.registry import KINDS

    contributions = []
    for entry in info.entries:
        item: dict[str, Any] = {
            "kind": entry.kind,
            "what": KINDS[entry.kind].what if entry.kind in KINDS else entry.kind,
            "name": entry.name,
            "target": _target_name(entry),
        }
        try:
            params = entry.params_model()
            item["params"] = _params_of(params) if params is not None else []
        except Exception as exc:  # a missing simulator is worth reporting, not failing on
            item["unavailable"] = f"{type(exc).__name__}: {exc}"
        contributions.append(item)
    return {
        "name": info.name,
        "origin": info.origin,
        "module": info.module,
        "distribution": info.distribution,
        "hooks": list(info.hooks),
        "contributions": contributions,
    }
