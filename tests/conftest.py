"""Shared fixtures: seeds that an environment variable can override and the run prints.

The suite runs with ``CASML_DISABLE_PLUGINS=1``, so a third-party plugin
installed in the environment (a broken one above all) cannot change what the
tests see.  The tests about entry points delete the variable with
``monkeypatch.delenv`` and install their own distributions on ``sys.path``;
the entry points installed before the session stay hidden from them.

The native thread pools (OpenBLAS, OpenMP) run one thread per test process,
as the experiment kinds run their units (``threadpool_limits(1)``): the
suite's arrays are small, and ``make test-fast`` already runs one pytest
worker per core, where two BLAS threads per worker only spin against each
other (a 3 x 3 triangular solve then takes milliseconds).  A value set in the
environment before the session is kept.
"""

from __future__ import annotations

import gc
import os

for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")  # before numpy loads its BLAS; subprocesses inherit

from collections.abc import Callable  # noqa: E402
from importlib import metadata  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

SEED = int(os.environ.get("CASML_TEST_SEED", "0"))

# One suite, one set of examples: hypothesis derives them from each test's name
# instead of drawing new ones per run, so CI is as deterministic as the code.
settings.register_profile("casml", derandomize=True, database=None)
settings.load_profile("casml")

DISABLE_ENV = "CASML_DISABLE_PLUGINS"
_saved: list[tuple[str | None, Any]] = []


def _entry_point_key(ep: metadata.EntryPoint) -> tuple[str, str, str]:
    dist = ep.dist
    where = str(dist.locate_file("")) if dist is not None else ""
    return (ep.name, ep.value, where)


class _WithoutInstalledPlugins:
    """``importlib.metadata`` as casml's plugin manager sees it during the tests.

    The ``casml`` entry points installed before the session started are left
    out, so that the tests which delete ``CASML_DISABLE_PLUGINS`` to load entry
    points see the distributions they put on ``sys.path`` themselves, not a
    broken plugin installed in the environment.
    """

    def __init__(self, hidden: set[tuple[str, str, str]]) -> None:
        self.hidden = hidden

    def entry_points(self, **params: Any) -> metadata.EntryPoints:
        found = metadata.entry_points(**params)
        if params.get("group") != "casml":
            return found
        return metadata.EntryPoints(ep for ep in found if _entry_point_key(ep) not in self.hidden)

    def __getattr__(self, name: str) -> Any:
        return getattr(metadata, name)


@pytest.hookimpl(trylast=True)  # after pytest-xdist's, which registers "dsession" (-n N)
def pytest_configure(config: pytest.Config) -> None:
    # before collection, so that nothing (a parametrize list, a module-level manager)
    # loads installed plugins; subprocesses and worker processes inherit the variable
    previous = os.environ.get(DISABLE_ENV)
    os.environ[DISABLE_ENV] = "1"
    if config.pluginmanager.hasplugin("dsession"):
        # pytest-xdist's controller: its workers collect and run the tests, each with its
        # own configure; importing casml here (over a second) would only delay them
        _saved.append((previous, None))
        return
    import casml.hooks.manager as manager_module

    installed = {_entry_point_key(ep) for ep in metadata.entry_points(group="casml")}
    _saved.append((previous, manager_module.metadata))
    manager_module.metadata = _WithoutInstalledPlugins(installed)  # type: ignore[assignment]


def pytest_collection_finish(session: pytest.Session) -> None:
    # the modules, test items and parametrize values collected live all session: moved out
    # of the collector's generations, they are no longer traversed by every collection
    # the tests trigger (some 1,900 in a few files); what the tests create is collected as
    # before
    gc.freeze()


def pytest_unconfigure(config: pytest.Config) -> None:
    if not _saved:
        return
    previous, original = _saved.pop()
    if original is not None:
        import casml.hooks.manager as manager_module

        manager_module.metadata = original
    if previous is None:
        os.environ.pop(DISABLE_ENV, None)
    else:
        os.environ[DISABLE_ENV] = previous


def pytest_report_header(config: pytest.Config) -> str:
    return f"casml test seed: {SEED} (set CASML_TEST_SEED to change)"


@pytest.fixture(scope="session")
def seed() -> int:
    """The test seed (session-scoped, so that module-scoped fixtures can use it)."""
    return SEED


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh generator from the test seed."""
    return np.random.default_rng(SEED)


def _record_random_minari(
    root: Path, env_id: str, dataset_id: str, n_episodes: int, max_episode_steps: int | None = None
) -> Any:
    """Record ``n_episodes`` uniform-random episodes of ``env_id`` with minari.DataCollector.

    Episode ``e`` resets with seed ``e`` and draws its actions from the action
    space seeded with ``e``; the dataset is written under ``root`` (nothing is
    downloaded) and returned.
    """
    minari = pytest.importorskip("minari")  # the optional extra casml[minari]
    gym = pytest.importorskip("gymnasium")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MINARI_DATASETS_PATH", str(root))
        env = minari.DataCollector(gym.make(env_id, max_episode_steps=max_episode_steps))
        for episode in range(n_episodes):
            env.reset(seed=episode)
            env.action_space.seed(episode)
            done = False
            while not done:
                _, _, terminated, truncated, _ = env.step(env.action_space.sample())
                done = terminated or truncated
        dataset = env.create_dataset(dataset_id, algorithm_name="random policy")
        env.close()
    return dataset


@pytest.fixture(scope="session")
def record_random_minari() -> Callable[..., Any]:
    """A recorder of small local random-policy Minari datasets (:func:`_record_random_minari`)."""
    return _record_random_minari
