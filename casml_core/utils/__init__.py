"""Helpers every layer uses, importing nothing of casml but :mod:`casml.errors`.

Array and scalar checks (:mod:`~casml.utils.validation`), atomic file writes
(:mod:`~casml.utils.files`) and content hashes (:mod:`~casml.utils.hashing`).
"""
