"""Shared fixtures: seeds that an environment variable can override and the run prints."""

from __future__ import annotations

import os

import numpy as np
import pytest

SEED = int(os.environ.get("CASML_TEST_SEED", "0"))


def pytest_report_header(config: pytest.Config) -> str:
    return f"casml test seed: {SEED} (set CASML_TEST_SEED to change)"


@pytest.fixture
def seed() -> int:
    """The test seed."""
    return SEED


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh generator from the test seed."""
    return np.random.default_rng(SEED)
