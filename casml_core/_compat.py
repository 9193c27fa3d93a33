"""Old module paths of casml 0.1, kept importable for one release with a warning.

casml 0.2 put its modules into folders by layer (``docs/architecture.md``).
Code that imports an old path, ``from casml.model import CASML`` say, still
works: a meta-path finder maps the old dotted name onto the module that holds
it now and warns with a :class:`DeprecationWarning` naming the new path.  An
old module that was split in two maps onto a read-only view of both.  The
public names of ``import casml`` never moved.

``casml.approximate`` and ``casml.rollout`` are functions of the package,
and were also module names; those two module paths are gone (an alias would
rebind the package's function to a module): import
``casml.learner.approximate`` and ``casml.sources.simulation``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from collections.abc import Sequence
from typing import Any

__all__ = ["MOVED", "install_moved_modules"]

MOVED: dict[str, tuple[str, ...]] = {
    "casml.validation": ("casml.utils.validation",),
    "casml.trajectory": ("casml.learner.trajectory",),
    "casml.successors": ("casml.learner.successors",),
    "casml.case_base": ("casml.learner.case_base",),
    "casml.neighbors": ("casml.learner.neighbors",),
    "casml.hmm": ("casml.learner.hmm",),
    "casml.model": ("casml.learner.model",),
    "casml.strategies": ("casml.learner.strategies",),
    "casml.protocols": ("casml.learner.protocols",),
    "casml.persistence": (
        "casml.learner.model_file",
        "casml.learner.model_state",
        "casml.learner.strategy_state",
    ),
    "casml.plugins.hookspecs": ("casml.hooks.specs",),
    "casml.plugins.manager": ("casml.hooks.manager",),
    "casml.plugins.builtin": ("casml.plugins.table",),
    "casml.plugins.retrieval": ("casml.plugins.strategies.retrieval",),
    "casml.plugins.reuse": ("casml.plugins.strategies.reuse",),
    "casml.plugins.local_reuse": ("casml.plugins.strategies.local_reuse",),
    "casml.plugins.retention": ("casml.plugins.strategies.retention",),
    "casml.plugins.revision": ("casml.plugins.strategies.revision",),
    "casml.plugins.scoring": ("casml.plugins.strategies.hmm_scoring",),
    "casml.plugins.scorers": ("casml.plugins.strategies.scorers",),
    "casml.plugins.knn_gaussian": ("casml.plugins.models.knn_gaussian",),
    "casml.plugins.gp": ("casml.plugins.models.gp",),
    "casml.plugins.mlp_ensemble": ("casml.plugins.models.mlp_ensemble",),
    "casml.plugins.rerun_sink": ("casml.plugins.sinks.rerun",),
    "casml.runner": ("casml.runs.runner",),
    "casml.executor": ("casml.runs.executor",),
    "casml.storage": (
        "casml.runs.storage",
        "casml.utils.files",
        "casml.utils.hashing",
        "casml.runs.lock",
    ),
    "casml.reporting": ("casml.runs.reporting", "casml.reports.summaries"),
    "casml.figures": ("casml.reports.figures", "casml.utils.spaces"),
    "casml.cli": ("casml.runs.cli",),
    "casml.backends.registry": ("casml.backends.factory",),
    "casml.backends.checks": ("casml.testing.backends",),
    "casml.planning.checks": ("casml.testing.planning",),
    "casml.protocol_checks": (
        "casml.testing.models",
        "casml.testing.policies",
        "casml.testing.sources",
        "casml.testing.metadata",
        "casml.testing.data",
        "casml.testing.tags",
    ),
    "casml.datasets.files": (
        "casml.datasets.loading",
        "casml.datasets.dataset",
        "casml.datasets.fields",
        "casml.datasets.npz_format",
        "casml.datasets.csv_format",
    ),
}
"""Old dotted module name -> the module(s) that hold its names now."""


class _SplitModule(types.ModuleType):
    """An old module split in two: its names looked up in each new module in turn."""

    def __init__(self, name: str, targets: Sequence[types.ModuleType]) -> None:
        super().__init__(name, f"casml 0.1's {name}, now {', '.join(t.__name__ for t in targets)}")
        object.__setattr__(self, "_targets", tuple(targets))

    def __getattr__(self, attribute: str) -> Any:
        for target in object.__getattribute__(self, "_targets"):
            if hasattr(target, attribute):
                return getattr(target, attribute)
        raise AttributeError(f"module {self.__name__!r} has no attribute {attribute!r}")


class _MovedLoader(importlib.abc.Loader):
    def __init__(self, targets: tuple[str, ...]) -> None:
        self.targets = targets

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        warnings.warn(
            f"{spec.name} moved to {' and '.join(self.targets)} in casml 0.2; "
            "the old path will be removed in 0.3",
            DeprecationWarning,
            stacklevel=2,
        )
        modules = [importlib.import_module(target) for target in self.targets]
        return modules[0] if len(modules) == 1 else _SplitModule(spec.name, modules)

    def exec_module(self, module: types.ModuleType) -> None:
        """Nothing to run: the module already exists under its new name."""


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(
        self, fullname: str, path: Any = None, target: Any = None
    ) -> importlib.machinery.ModuleSpec | None:
        targets = MOVED.get(fullname)
        if targets is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _MovedLoader(targets))


def install_moved_modules() -> None:
    """Put the old-path finder on :data:`sys.meta_path` (once per process)."""
    if not any(isinstance(finder, _MovedFinder) for finder in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
