"""Sphinx configuration of the casml documentation site (``make docs``).

The site is the Markdown guides of this folder (MyST), the API reference
generated from the docstrings (autodoc + autosummary, numpydoc style) and a
gallery of examples run at build time (sphinx-gallery).  It builds offline:
the intersphinx inventories of numpy, scikit-learn and Gymnasium are the
files in ``_intersphinx/`` (see ``_intersphinx/make_inventories.py``).
"""

from __future__ import annotations

import os
from pathlib import Path

import casml

HERE = Path(__file__).resolve().parent

project = "casml"
author = "the casml authors"
copyright = "the casml authors, BSD-3-Clause"
release = casml.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = [
    "_build",
    "_templates",
    "_intersphinx",
    "gallery",
    "auto_examples/*.ipynb",
    "figures/**/*.md",  # the runs' own tables, shown in benchmarks.md
]
templates_path = ["_templates"]

# --- the API reference
autosummary_generate = True
autodoc_default_options = {"members": True, "inherited-members": False, "show-inheritance": True}
autodoc_typehints = "none"  # numpydoc's Parameters say the types, with shapes and units
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
# Types in Parameters/Returns link to their pages (numpy's, scikit-learn's, Gymnasium's, ours).
numpydoc_xref_param_type = True
numpydoc_xref_aliases = {
    "ndarray": "numpy.ndarray",
    "array-like": ":term:`numpy:array_like`",
    "Generator": "numpy.random.Generator",
    "SeedSequence": "numpy.random.SeedSequence",
    "GaussianHMM": "hmmlearn.hmm.GaussianHMM",
    "GaussianMixture": "sklearn.mixture.GaussianMixture",
    "Box": "gymnasium.spaces.Box",
    "Env": "gymnasium.Env",
    "VectorEnv": "gymnasium.vector.VectorEnv",
    "Trajectory": "casml.Trajectory",
    "Successors": "casml.Successors",
    "SuccessorsBatch": "casml.SuccessorsBatch",
    "SpaceInfo": "casml.SpaceInfo",
    "CASML": "casml.CASML",
    "CaseBase": "casml.CaseBase",
    "Dataset": "casml.datasets.Dataset",
    "RunResult": "casml.RunResult",
    "TransitionModel": "casml.TransitionModel",
    "Policy": "casml.Policy",
    "TrajectorySource": "casml.TrajectorySource",
}
numpydoc_xref_ignore = {"of", "shape", "or", "optional", "default", "and", "the", "a", "an"}

# --- cross-links to numpy, scikit-learn, Gymnasium: committed inventories, no network
intersphinx_mapping = {
    "numpy": ("https://numpy.org/doc/stable/", str(HERE / "_intersphinx" / "numpy.inv")),
    "sklearn": ("https://scikit-learn.org/stable/", str(HERE / "_intersphinx" / "sklearn.inv")),
    "gymnasium": ("https://gymnasium.farama.org/", str(HERE / "_intersphinx" / "gymnasium.inv")),
    "python": ("https://docs.python.org/3/", str(HERE / "_intersphinx" / "python.inv")),
}
intersphinx_timeout = 1

# --- the Markdown guides
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]

# --- the gallery: docs/gallery/*.py, run at build time (CASML_DOCS_GALLERY=0 skips the runs)
sphinx_gallery_conf = {
    "examples_dirs": "gallery",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r".*\.py$",
    "plot_gallery": os.environ.get("CASML_DOCS_GALLERY", "1") != "0",
    "download_all_examples": False,
    "remove_config_comments": True,
    "reference_url": {"casml": None},
    "doc_module": ("casml",),
    "backreferences_dir": "api/generated/backreferences",
    "abort_on_example_error": True,
    "min_reported_time": 1,
}


# Objects with a page of their own (the classes and functions of ``import casml``).
_OWN_PAGE = {
    id(obj)
    for obj in (getattr(casml, name) for name in casml.__all__ if name != "__version__")
    if isinstance(obj, type) or callable(obj)
}


def _skip(app: object, what: str, name: str, obj: object, skip: bool, options: object) -> bool:
    """Leave out what a module page would document twice, and scikit-learn's request methods.

    A module page lists what its ``__all__`` holds, except objects documented
    on a page of their own (``casml.SpaceInfo`` for ``casml.protocols``) and
    objects of another project that it re-exports (``casml.errors.NotFittedError``
    is scikit-learn's, on the page ``casml.NotFittedError``).  Classes leave out
    scikit-learn's generated ``set_*_request`` methods (metadata routing).
    """
    if what == "module":
        foreign = not str(getattr(obj, "__module__", "casml")).startswith("casml")
        if foreign or id(obj) in _OWN_PAGE:
            return True
    return skip or (name.startswith("set_") and name.endswith("_request"))


def setup(app: object) -> None:
    """Connect :func:`_skip`."""
    app.connect("autodoc-skip-member", _skip)  # type: ignore[attr-defined]


html_theme = "pydata_sphinx_theme"
html_title = f"casml {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}
html_static_path: list[str] = []
