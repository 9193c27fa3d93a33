"""JSON Schema of the run config, for editors and for checking configs outside casml."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from casml.schemas.run import build_run_config

if TYPE_CHECKING:
    from casml.hooks.manager import PluginManager
    from casml.registry import Registry

__all__ = ["JSON_SCHEMA_DIALECT", "json_schema"]

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
"""The JSON Schema dialect of :func:`json_schema` (pydantic writes draft 2020-12)."""


def json_schema(plugin_manager: PluginManager | Registry | None = None) -> dict[str, Any]:
    """The JSON Schema of a run config, with every registered strategy and backend.

    Built after plugins load, so plugin strategies and their parameters are in
    it.  Point an editor's YAML language server at it (``casml schema >
    casml.schema.json``, then ``# yaml-language-server: $schema=casml.schema.json``
    at the top of a config) to complete and check configs.

    Parameters
    ----------
    plugin_manager : PluginManager or casml.registry.Registry, optional
        Whose contributions to include; default: the built-ins only.

    Returns
    -------
    dict
        The schema (draft 2020-12), JSON-serialisable.
    """
    schema = build_run_config(plugin_manager).model_json_schema(mode="validation")
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": "casml run config",
        **{k: v for k, v in schema.items() if k != "title"},
    }
