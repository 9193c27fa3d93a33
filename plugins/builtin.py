"""The built-in plugin: casml's own strategies and the MuJoCo and PyBullet backends.

The plugin manager registers this module explicitly under the name
``"casml"`` (it is not an entry point), before any third-party plugin;
:func:`casml.registry.builtin_registry` calls the same hook directly, so
a model built without a manager sees exactly these contributions.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from casml.plugins.hookspecs import hookimpl

if TYPE_CHECKING:
    from casml.registry import Registration

__all__ = ["BUILTIN_MODELS", "casml_register"]

BUILTIN_MODELS = (
    ("casml", "casml.model:CASML"),
    ("knn_gaussian", "casml.plugins.knn_gaussian:KNNGaussian"),
    ("gp", "casml.plugins.gp:GaussianProcess"),
    ("mlp_ensemble", "casml.plugins.mlp_ensemble:MLPEnsemble"),
)
"""(name, ``"module:Class"``) of the built-in transition models."""


@hookimpl
def casml_register(registry: Registration) -> None:
    """Add the built-in strategies, backends, models and experiment kinds.

    Lazy ``"module:Class"`` strings stand for the backends and models, so
    neither simulator is imported until a backend is built.  See
    :func:`casml.plugins.hookspecs.casml_register`.

    Parameters
    ----------
    registry : casml.registry.Registration
        This plugin's (``"casml"``) way to contribute; each ``add`` checks
        the name at once.
    """
    from casml.backends.registry import BUILTIN_BACKENDS
    from casml.experiments import BUILTIN_EXPERIMENTS
    from casml.planning import BUILTIN_PLANNING
    from casml.plugins import BUILTIN_STRATEGIES
    from casml.plugins.revision import BUILTIN_REVISIONS

    for cls in (*BUILTIN_STRATEGIES, *BUILTIN_REVISIONS):
        registry.add_strategy(cls)
    for name, entry_point in BUILTIN_BACKENDS:
        registry.add_backend(name, entry_point)
    # any Gymnasium environment with Box spaces (the optional extra casml[gym])
    registry.add_backend("gymnasium", "casml.backends.gymnasium_env:GymnasiumBackend")
    for name, entry_point in BUILTIN_MODELS:
        registry.add("model", entry_point, name)
    for name, entry_point in BUILTIN_EXPERIMENTS:
        registry.add("experiment", entry_point, name)
    for kind, name, target in BUILTIN_PLANNING:  # planners and tasks
        registry.add(kind, target, name)
    # recorded episodes (.npz, CSV files, local Minari datasets) as a trajectory source
    registry.add("source", "casml.datasets.source:DatasetSource", "dataset")
