"""Trajectory sources: a simulator backend driven by a policy.

Recorded episodes are the other source (:mod:`casml.datasets.source`).
"""
