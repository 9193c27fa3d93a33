"""Named CASML settings: ``default`` (any robot, no tuning) and ``paper`` (Figure 4).

A preset gives every strategy section of a model; what a model or a config
gives itself takes precedence, section by section (:func:`apply_preset`):

- a section with a ``name`` (or a strategy name, or a strategy object)
  replaces the preset's section;
- a mapping without ``name`` changes the preset's section's parameters
  (``retrieval: {k: 20}`` under ``default`` is the 20 nearest, standardised).

``default`` holds no number in the robot's units: the 12 nearest cases in
standardised states, each adapted to the query by a local regression and
widened into a Gaussian kernel by the case base's leave-one-out residuals,
every experience kept, equal weights (``casml_plus`` in docs/comparison.md).
``paper`` is the paper's Figure-4 model, in metres for the Nao arm: radius
1 mm, cosine rho 0.97, tau 5 mm, sigma 1 mm, a 2-state HMM scorer.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from casml.errors import ConfigError, ConfigIssue

__all__ = ["DEFAULT_PRESET", "PRESETS", "apply_preset", "preset_sections"]

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "default": {
        "retrieval": {"name": "knn", "k": 12, "state_scale": "standardize"},
        "reuse": {"name": "local_regression"},
        "retention": {"name": "all"},
        "scoring": {"name": "uniform"},
    },
    "paper": {
        "retrieval": {"name": "radius", "radius": 0.001},
        "reuse": {"name": "cosine", "rho": 0.97},
        "retention": {"name": "casml", "tau": 0.005, "sigma": 0.001},
        "scoring": {"name": "hmm", "n_states": 2},
    },
}
"""Every preset's strategy sections, by preset name."""

DEFAULT_PRESET = "default"
"""The preset of ``casml.CASML()`` and of a ``model`` section without ``preset``."""


def preset_sections(preset: object, path: str = "preset") -> dict[str, dict[str, Any]]:
    """A copy of one preset's sections.

    Parameters
    ----------
    preset : str
        A key of :data:`PRESETS`.
    path : str, default="preset"
        The parameter's path, for the error.

    Returns
    -------
    dict of str to dict
        ``{kind: section}`` for retrieval, reuse, retention and scoring.

    Raises
    ------
    casml.ConfigError
        Naming ``path`` and the presets, for an unknown one.
    """
    if not isinstance(preset, str) or preset not in PRESETS:
        known = ", ".join(repr(p) for p in PRESETS)
        raise ConfigError([ConfigIssue(path, f"unknown preset {preset!r}; presets: {known}")])
    return copy.deepcopy(PRESETS[preset])


def apply_preset(kind: str, given: Any, sections: Mapping[str, Mapping[str, Any]]) -> Any:
    """The spec of one strategy kind under a preset.

    Parameters
    ----------
    kind : str
        A strategy kind of the preset.
    given : None, str, mapping or Strategy
        What the model or config gives for ``kind``.
    sections : mapping
        The preset's sections (:func:`preset_sections`).

    Returns
    -------
    str, mapping or Strategy
        The preset's section for None; the preset's section updated by a
        mapping without ``name``; ``given`` otherwise.
    """
    if given is None:
        return dict(sections[kind])
    if isinstance(given, Mapping) and "name" not in given:
        return {**sections[kind], **given}
    return given
