"""The learner: CASML's case base, strategies' protocols, HMM, model and its file.

It imports only :mod:`casml.errors`, :mod:`casml.utils` and
:mod:`casml.registry`, never the plugin manager, pluggy, a backend or the
application (:mod:`casml.runs`).
"""
