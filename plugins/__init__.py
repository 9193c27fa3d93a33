"""casml's built-in plugins: learner strategies, transition models and observers.

* :mod:`casml.plugins.strategies`: retrieval, reuse, retention, revision and
  scoring strategies of the CASML learner;
* :mod:`casml.plugins.models`: the baseline transition models
  (``knn_gaussian``, ``gp``, ``mlp_ensemble``);
* :mod:`casml.plugins.sinks`: observers of a run (the Rerun recording);
* :mod:`casml.plugins.table`: the one table that registers the built-ins,
  as lazy ``"module:Class"`` strings (no pluggy, no simulator imported).

The plugin manager and the hook specifications are the core's plugin
machinery, in :mod:`casml.hooks`.
"""
