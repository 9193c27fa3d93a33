"""Saved models: ``model.save`` / ``casml.load_model`` (issue 9, part 3).

A loaded model answers every query bit for bit as the saved one and learns on
alike; every damaged or foreign file is refused naming the file and the
field; a strategy whose state cannot be saved is refused by name.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from pydantic import Field

import casml
from casml import datasets
from casml.errors import ModelFileError, NotFittedError
from casml.learner.model_file import (
    FORMAT_VERSION,
    UNIT_PREFIX,
    model_arrays,
    read_header,
    save_model,
)
from casml.learner.strategies import Params, Strategy
from casml.plugins.table import register_builtins
from casml.registry import BUILTIN_PLUGIN, Registration, Registry

SEED = int(os.environ.get("CASML_TEST_SEED", "0"))  # the suite's seed (conftest prints it)
REPO = Path(__file__).resolve().parents[1]
NAO_DATA = REPO / "configs" / "dataset" / "nao_arm.npz"


# --------------------------------------------------------------------------- helpers
def synthetic() -> list[casml.Trajectory]:
    episodes, _ = datasets.synthetic_benchmark(n_train=8, n_states=80, seed=SEED)
    return episodes


def nao() -> list[casml.Trajectory]:
    return datasets.load(NAO_DATA).episodes[:16]


DATA = {"synthetic": synthetic, "nao": nao}


def queries(episodes: list[casml.Trajectory]) -> tuple[np.ndarray, np.ndarray]:
    """Every observed (state, action) and moved copies (some without a prediction)."""
    S = np.concatenate([e.states[:-1] for e in episodes])
    A = np.concatenate([e.actions for e in episodes])
    rng = np.random.default_rng(SEED)
    moved = S + rng.normal(scale=S.std(axis=0) * 0.05, size=S.shape)
    return np.concatenate([S, moved]), np.concatenate([A, A[::-1]])


def assert_same_answers(a: Any, b: Any, episodes: list[casml.Trajectory]) -> None:
    """successors, successors_batch, approximate and approximate_many: bit for bit."""
    S, A = queries(episodes)
    one, two = a.successors_batch(S, A), b.successors_batch(S, A)
    for name in ("states", "probs", "log_likelihoods", "cases", "offsets"):
        assert np.array_equal(getattr(one, name), getattr(two, name)), name
    for q in range(0, len(S), 7):
        x, y = a.successors(S[q], A[q]), b.successors(S[q], A[q])
        for name in ("states", "probs", "log_likelihoods", "cases"):
            assert np.array_equal(getattr(x, name), getattr(y, name)), (q, name)
    actions = episodes[0].actions
    x = casml.approximate_many(a, actions, 6, np.random.default_rng(SEED))
    y = casml.approximate_many(b, actions, 6, np.random.default_rng(SEED))
    assert np.array_equal(x.states, y.states, equal_nan=True)
    assert np.array_equal(x.failed_at, y.failed_at)
    for seed in range(3):
        try:
            t = casml.approximate(a, actions, np.random.default_rng(seed))
        except casml.NoPrediction as exc:
            with pytest.raises(casml.NoPrediction) as other:
                casml.approximate(b, actions, np.random.default_rng(seed))
            assert other.value.step == exc.step
        else:
            u = casml.approximate(b, actions, np.random.default_rng(seed))
            assert np.array_equal(t.states, u.states)
    assert np.array_equal(a.initial_states, b.initial_states)
    assert a.n_observations_ == b.n_observations_ and len(a.case_base) == len(b.case_base)


def learn_more(model: Any, episodes: list[casml.Trajectory]) -> None:
    """Go on learning: a new episode by observe, then one that continues it."""
    e = episodes[-1]
    rng = np.random.default_rng(SEED + 1)
    shift = rng.normal(scale=e.states.std(axis=0) * 0.1)
    for t in range(len(e.actions)):
        model.observe(e.states[t] + shift, e.actions[t], e.states[t + 1] + shift)


def registry_with(*strategies: type, models: tuple[tuple[str, Any], ...] = ()) -> Registry:
    """The built-in contributions plus some of a test plugin."""
    registry = Registry()
    registration = Registration(BUILTIN_PLUGIN, registry)
    register_builtins(registration)
    registration.commit()
    registration = Registration("test-plugin", registry)
    for cls in strategies:
        registration.add_strategy(cls)
    for name, cls in models:
        registration.add("model", cls, name)
    registration.commit()
    return registry


CONFIGS = {
    "radius": {"name": "radius", "radius": 0.5, "state_scale": "standardize"},
    "knn": {"name": "knn", "k": 6, "state_scale": "standardize"},
}


# --------------------------------------------------------------------------- bit for bit
@pytest.mark.parametrize("data", sorted(DATA))
@pytest.mark.parametrize("retrieval", sorted(CONFIGS))
@pytest.mark.parametrize("n_states", [2, pytest.param(10, marks=pytest.mark.slow)])
def test_a_loaded_model_answers_bit_for_bit(tmp_path, data, retrieval, n_states):
    episodes = DATA[data]()
    retention = {"name": "casml", "tau": 0.0, "sigma": 0.0}
    if data == "nao":  # millimetre steps in metres
        retention = {"name": "casml", "tau": 0.002, "sigma": 0.0005}
    model = casml.CASML.paper(
        retrieval=CONFIGS[retrieval],
        retention=retention,
        scoring={"name": "hmm", "n_states": n_states},
        random_state=SEED,
    ).fit(episodes)
    path = model.save(tmp_path / "model.npz")
    loaded = casml.load_model(path)
    assert loaded.get_config() == model.get_config()
    assert np.array_equal(loaded.case_base.state_scale, model.case_base.state_scale)
    assert_same_answers(model, loaded, episodes)
    # and both go on learning alike (a new episode, the scorer refitted on both)
    learn_more(model, episodes)
    learn_more(loaded, episodes)
    assert_same_answers(model, loaded, episodes)
    for name in ("startprob_", "transmat_", "means_", "covars_"):
        assert np.array_equal(getattr(model.hmm, name), getattr(loaded.hmm, name))


def test_saving_before_the_first_query_keeps_the_provisional_scale(tmp_path):
    """A standardized scale still pending: both models fix it alike, learning or querying."""
    episodes = synthetic()
    model = casml.CASML.paper(retrieval=CONFIGS["radius"], random_state=SEED)
    for e in episodes[:3]:  # an observe stream: the scale stays provisional until a query
        for t in range(len(e.actions)):
            model.observe(e.states[t], e.actions[t], e.states[t + 1], new_episode=t == 0)
    assert model.case_base.state_scale_pending
    loaded = casml.load_model(model.save(tmp_path / "m.npz"))
    assert loaded.case_base.state_scale_pending
    for m in (model, loaded):  # learning before any query re-estimates the provisional scale
        for e in episodes[3:]:
            for t in range(len(e.actions)):
                m.observe(e.states[t], e.actions[t], e.states[t + 1])
    assert_same_answers(model, loaded, episodes)


@pytest.mark.parametrize("retrieval", sorted(CONFIGS))
def test_a_case_base_behind_a_kd_tree(tmp_path, retrieval):
    episodes = synthetic()
    model = casml.CASML.paper(
        retrieval=CONFIGS[retrieval],
        retention={"name": "casml", "tau": 0.0, "sigma": 0.0},
        brute_force_threshold=64,
        random_state=SEED,
    ).fit(episodes)
    model.successors(episodes[0].states[0], episodes[0].actions[0])  # fixes the scale
    loaded = casml.load_model(model.save(tmp_path / "m.npz"))
    assert loaded.case_base.index.uses_tree
    assert_same_answers(model, loaded, episodes)
    learn_more(model, episodes)
    learn_more(loaded, episodes)
    assert_same_answers(model, loaded, episodes)


@pytest.mark.parametrize(
    "scoring",
    [
        {"name": "hmm", "n_states": 3, "covariance_type": "diag", "n_iter": 3},
        {"name": "hmm", "n_states": 2, "covariance_type": "spherical", "n_iter": 2},
        {"name": "hmm", "n_states": 2, "covariance_type": "tied"},
    ],
    ids=["diag", "spherical", "tied"],
)
def test_every_covariance_type(tmp_path, scoring):
    episodes = synthetic()
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.05}, scoring=scoring).fit(
        episodes
    )
    loaded = casml.load_model(model.save(tmp_path / "m.npz"))
    assert_same_answers(model, loaded, episodes)


def test_a_fixed_scale_and_no_scale(tmp_path):
    episodes = synthetic()
    for retrieval in (
        {"name": "radius", "radius": 2.0, "state_scale": [0.01, 0.02, 0.03]},
        {"name": "radius", "radius": 0.02},
    ):
        model = casml.CASML.paper(retrieval=retrieval).fit(episodes)
        loaded = casml.load_model(model.save(tmp_path / "m.npz"))
        assert_same_answers(model, loaded, episodes)


def test_a_saved_file_is_deterministic_and_resaved_unchanged(tmp_path):
    episodes = synthetic()
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 4}).fit(episodes)
    first = model.save(tmp_path / "a.npz").read_bytes()
    assert model.save(tmp_path / "b.npz").read_bytes() == first
    loaded = casml.load_model(tmp_path / "a.npz")
    assert loaded.save(tmp_path / "c.npz").read_bytes() == first


def test_the_header(tmp_path):
    episodes = synthetic()
    space = casml.SpaceInfo(3, 3, state_names=("x", "y", "z"), state_units=("m",) * 3)
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.05}, random_state=7)
    model.fit(episodes).save(tmp_path / "m.npz", metadata=space, info={"data": "bench"})
    header = read_header(tmp_path / "m.npz")
    assert header["format"] == "casml.model" and header["format_version"] == FORMAT_VERSION
    assert header["casml_version"] == casml.__version__ and header["model"] == "casml"
    assert (header["state_dim"], header["action_dim"]) == (3, 3)
    assert header["info"] == {"data": "bench"}
    assert header["metadata"]["state_names"] == ["x", "y", "z"]
    assert header["metadata"]["state_low"] == [None] * 3  # infinite bounds as null
    assert casml.SpaceInfo.from_dict(header["metadata"]) == space
    state = header["state"]
    assert state["params"]["retrieval"] == {"name": "radius", "radius": 0.05}
    assert state["params"]["random_state"] == 7
    assert state["params"]["scoring"]["n_states"] == 2
    assert state["n_cases"] == len(model.case_base)
    assert state["n_observations"] == model.n_observations_
    assert state["strategies"]["retrieval"] is None  # nothing but its parameters
    assert state["strategies"]["scoring"]["n_components"] == 2
    observed = np.concatenate([e.states for e in episodes])
    assert state["data_bounds"]["state_low"] == observed.min(axis=0).tolist()
    assert sorted(header["arrays"]) == sorted(
        [
            "case_states",
            "case_actions",
            "case_deltas",
            "case_action_norms",
            "observed_states",
            "episode_lengths",
            "scoring.startprob",
            "scoring.transmat",
            "scoring.means",
            "scoring.covars",
        ]
    )
    with np.load(tmp_path / "m.npz", allow_pickle=False) as npz:
        assert npz["header"].dtype == np.uint8
        assert json.loads(npz["header"].tobytes()) == header


def test_metadata_of_other_dimensions_is_refused(tmp_path):
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.05}).fit(synthetic())
    with pytest.raises(ValueError, match="dimensions"):
        model.save(tmp_path / "m.npz", metadata=casml.SpaceInfo(2, 3))
    assert not (tmp_path / "m.npz").exists()


def test_an_unfitted_model_is_not_saved(tmp_path):
    with pytest.raises(NotFittedError):
        casml.CASML.paper().save(tmp_path / "m.npz")


def test_the_model_inside_a_run_unit_file(tmp_path):
    episodes = synthetic()
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.05}).fit(episodes)
    arrays = {"approximated": np.zeros((3, 3)), **model_arrays(model, prefix=UNIT_PREFIX)}
    np.savez_compressed(tmp_path / "i00.npz", **arrays)
    loaded = casml.load_model(tmp_path / "i00.npz")
    assert_same_answers(model, loaded, episodes)
    assert read_header(tmp_path / "i00.npz")["model"] == "casml"


def test_save_is_atomic(tmp_path):
    """A refused save leaves an existing file as it was, and no temporary file behind."""
    path = tmp_path / "m.npz"
    casml.CASML.paper(retrieval={"name": "radius", "radius": 0.05}).fit(synthetic()).save(path)
    before = path.read_bytes()
    model = casml.CASML.paper(retrieval=CachingRetrieval()).fit(synthetic())
    with pytest.raises(ModelFileError):
        model.save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz"]


# --------------------------------------------------------------------------- bad files
@pytest.fixture
def saved(tmp_path) -> Path:
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.05}).fit(synthetic())
    return model.save(tmp_path / "model.npz")


def rewrite(path: Path, change: Any) -> Path:
    """Rewrite a saved model with ``change(header, arrays)`` applied."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(arrays["header"].tobytes())
    change(header, arrays)
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    out = path.with_name("edited.npz")
    np.savez(out, **arrays)
    return out


def refused(path: Path, field: str, match: str, **kwargs: Any) -> ModelFileError:
    with pytest.raises(ModelFileError, match=match) as info:
        casml.load_model(path, **kwargs)
    assert info.value.path == str(path) and info.value.field == field
    assert str(info.value).startswith(f"{path}: {field}: ")
    assert isinstance(info.value, casml.CasmlError) and isinstance(info.value, ValueError)
    return info.value


@pytest.mark.parametrize("keep", [0.1, 0.5, 0.9, 0.999])
def test_a_truncated_file(saved, keep):
    data = saved.read_bytes()
    cut = saved.with_name("cut.npz")
    cut.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(ModelFileError, match="truncated") as info:
        casml.load_model(cut)
    assert str(info.value).startswith(f"{cut}: ")


def test_not_an_archive(tmp_path):
    path = tmp_path / "model.npz"
    path.write_text("episode,step\n")
    refused(path, "file", "not a .npz archive")


def test_a_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such model file"):
        casml.load_model(tmp_path / "none.npz")


def test_a_data_set_is_not_a_model(tmp_path):
    path = datasets.save(tmp_path / "runs.npz", synthetic())
    refused(path, "header", r"not a saved casml model \(a data set\?")


def test_another_format_version(saved):
    path = rewrite(saved, lambda h, a: h.update(format_version=2))
    refused(path, "format_version", "unknown format version 2; this casml reads version 1")
    path = rewrite(saved, lambda h, a: h.update(format_version="1"))
    refused(path, "format_version", "unknown format version '1'")


def test_another_format(saved):
    refused(rewrite(saved, lambda h, a: h.update(format="other")), "format", "not a casml model")


def test_a_header_that_is_not_json(saved):
    with np.load(saved, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["header"] = np.frombuffer(b"{not json", dtype=np.uint8)
    path = saved.with_name("garbled.npz")
    np.savez(path, **arrays)
    refused(path, "header", "not UTF-8 JSON")


def test_an_unknown_model_name(saved):
    path = rewrite(saved, lambda h, a: h.update(model="casmll"))
    refused(path, "model", r"unknown transition model 'casmll'.*did you mean 'casml'")


def test_a_file_relabelled_as_another_model(saved):
    path = rewrite(saved, lambda h, a: h.update(model="knn_gaussian"))
    refused(path, "state.entropy", "missing from the saved model.s state")


def test_arrays_that_disagree_with_the_header(saved):
    def wider(header: dict, arrays: dict) -> None:
        arrays["case_states"] = np.zeros((arrays["case_states"].shape[0], 4))

    refused(rewrite(saved, wider), "case_states", r"shape \(\d+, 4\), but the header says <f8")

    def narrower_state(header: dict, arrays: dict) -> None:  # consistent listing, wrong dims
        header["state_dim"] = 2

    refused(rewrite(saved, narrower_state), "case_states", "disagrees with the header's state")

    def fewer_cases(header: dict, arrays: dict) -> None:
        header["state"]["n_cases"] -= 1

    refused(rewrite(saved, fewer_cases), "case_states", "disagrees with the header's state")

    def dropped(header: dict, arrays: dict) -> None:
        del arrays["case_deltas"]

    refused(rewrite(saved, dropped), "case_deltas", "listed in the header but missing")

    def added(header: dict, arrays: dict) -> None:
        arrays["extra"] = np.zeros(3)

    refused(rewrite(saved, added), "extra", "an array the header does not list")

    def counts(header: dict, arrays: dict) -> None:
        header["state"]["n_observations"] += 1

    refused(rewrite(saved, counts), "state.n_observations", "experiences")

    def nan(header: dict, arrays: dict) -> None:
        arrays["case_deltas"] = arrays["case_deltas"].copy()
        arrays["case_deltas"][2, 1] = np.nan

    refused(rewrite(saved, nan), "case_deltas", "row 2: not finite")

    def norms(header: dict, arrays: dict) -> None:
        arrays["case_action_norms"] = arrays["case_action_norms"] * 1.001

    refused(rewrite(saved, norms), "case_action_norms", r"row 0: .* is not the norm")

    def hmm(header: dict, arrays: dict) -> None:
        means = arrays["scoring.means"]
        arrays["scoring.means"] = np.zeros((means.shape[0] + 1, means.shape[1]))
        header["arrays"]["scoring.means"]["shape"][0] += 1

    refused(rewrite(saved, hmm), "state.strategies.scoring", "array 'means'")

    def covariance(header: dict, arrays: dict) -> None:
        arrays["scoring.covars"] = -arrays["scoring.covars"]

    refused(rewrite(saved, covariance), "state.strategies.scoring", "'hmm'")


def test_unknown_strategy_parameters(saved):
    def radius(header: dict, arrays: dict) -> None:
        header["state"]["params"]["retrieval"]["radius"] = -1

    refused(rewrite(saved, radius), "state.params.retrieval.radius", "expected a number > 0")

    def unknown(header: dict, arrays: dict) -> None:
        header["state"]["params"]["retrieval"] = {"name": "box", "half_width": 0.1}

    refused(rewrite(saved, unknown), "state.params.retrieval.name", "needs its registry")


def test_an_object_array_is_never_unpickled(saved):
    with np.load(saved, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["case_states"] = np.array([{"evil": 1}] * 3, dtype=object)
    path = saved.with_name("pickled.npz")
    np.savez(path, **arrays)
    refused(path, "case_states", "unpickle")


def test_a_compressed_copy_reads_the_same(saved):
    with np.load(saved, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    path = saved.with_name("small.npz")
    np.savez_compressed(path, **arrays)
    episodes = synthetic()
    assert_same_answers(casml.load_model(saved), casml.load_model(path), episodes)


# --------------------------------------------------------------------------- strategies
class BoxRetrieval(Strategy):
    """A plugin's retrieval with nothing but its parameters."""

    kind = "retrieval"
    name = "box"

    class Params(Params):
        half_width: float = Field(0.05, gt=0, description="Half-width of the box (> 0).")

    params: Params

    def retrieve_mask(self, case_base: Any, states: np.ndarray) -> np.ndarray:
        gaps = np.abs(case_base.states[None, :, :] - states[:, None, :])
        return (gaps <= self.params.half_width).all(axis=2)

    def retrieve(self, case_base: Any, state: np.ndarray) -> np.ndarray:
        return np.flatnonzero(self.retrieve_mask(case_base, state[None])[0])

    def retrieve_batch(self, case_base: Any, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        query_index, case_index = np.nonzero(self.retrieve_mask(case_base, states))
        return query_index, case_index


class CachingRetrieval(BoxRetrieval):
    """A retrieval that keeps something besides its parameters, and cannot save it."""

    name = "caching_box"

    def retrieve(self, case_base: Any, state: np.ndarray) -> np.ndarray:
        self.calls_ = getattr(self, "calls_", 0) + 1
        return super().retrieve(case_base, state)


class DeclaredStateless(CachingRetrieval):
    """The same, declaring that what it keeps is rebuilt on demand."""

    name = "declared_box"
    stateless: ClassVar[bool] = True


class CentredScorer(Strategy):
    """A plugin's scorer with fitted state and the two state methods."""

    kind = "scoring"
    name = "centred"

    class Params(Params):
        width: float = Field(1.0, gt=0, description="Kernel width (> 0).")

    params: Params

    def fit(self, states: np.ndarray, lengths: np.ndarray, rng: np.random.Generator) -> Any:
        self.centre_ = states.mean(axis=0)
        self.count_ = len(states)
        return self

    def log_likelihood(
        self, states: np.ndarray, candidates: np.ndarray, query_index: Any = None
    ) -> np.ndarray:
        gap = candidates - self.centre_
        return -np.einsum("ij,ij->i", gap, gap) / self.params.width

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"count": self.count_}, {"centre": self.centre_}

    def set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.centre_ = arrays["centre"].copy()
        self.count_ = meta["count"]


class ForgetfulScorer(CentredScorer):
    """A scorer with fitted state and no way to save it."""

    name = "forgetful"
    get_state = None  # type: ignore[assignment]
    set_state = None  # type: ignore[assignment]


def test_a_plugin_strategy_with_state_but_no_get_state_is_refused_by_name(tmp_path):
    model = casml.CASML.paper(retrieval=CachingRetrieval()).fit(synthetic())
    model.successors(model.case_base.states[0], model.case_base.actions[0])
    path = tmp_path / "m.npz"
    with pytest.raises(ModelFileError) as info:
        model.save(path)
    message = str(info.value)
    assert info.value.field == "retrieval" and str(path) in message
    assert "'caching_box'" in message and "CachingRetrieval" in message and "calls_" in message
    assert "get_state" in message and "stateless = True" in message
    for scorer in (ForgetfulScorer(),):
        model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.05}, scoring=scorer)
        with pytest.raises(ModelFileError, match=r"scoring strategy 'forgetful'.*centre_"):
            model.fit(synthetic()).save(path)
    assert not path.exists()


def test_plugin_strategies_without_state_or_with_the_methods(tmp_path):
    registry = registry_with(BoxRetrieval, DeclaredStateless, CentredScorer)
    episodes = synthetic()
    for retrieval in ("box", "declared_box"):
        model = casml.CASML.paper(retrieval=retrieval, scoring="centred", registry=registry)
        model.fit(episodes)
        model.successors(episodes[0].states[0], episodes[0].actions[0])
        path = model.save(tmp_path / f"{retrieval}.npz")
        header = read_header(path)
        assert header["state"]["strategies"]["retrieval"] is None
        assert header["state"]["strategies"]["scoring"] == {"count": len(model.episodes_)}
        assert "scoring.centre" in header["arrays"]
        loaded = casml.load_model(path, registry=registry)
        assert loaded.registry is registry
        assert_same_answers(model, loaded, episodes)
        # the built-in registry does not know the plugin's strategies: said, with the way out
        with pytest.raises(ModelFileError, match="unknown retrieval strategy") as info:
            casml.load_model(path)
        assert info.value.field == "state.params.retrieval.name"
        assert "registry=" in str(info.value)


class ConstantModel:
    """A toy third-party model that saves and loads itself through the hooks."""

    name = "constant"

    def __init__(self, *, step: float = 1.0, random_state: int = 0) -> None:
        self.step = step
        self.random_state = random_state

    def fit(self, trajectories: Any) -> ConstantModel:
        episodes = list(trajectories)
        self.state_dim_, self.action_dim_ = episodes[0].state_dim, episodes[0].action_dim
        self.starts_ = np.stack([e.states[0] for e in episodes])
        return self

    def successors(self, state: Any, action: Any) -> Any:
        s = np.asarray(state, dtype=float)
        return casml.Successors((s + self.step)[None], np.ones(1), np.zeros(1), np.zeros(1, int))

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"step": self.step, "dims": [self.state_dim_, self.action_dim_]}, {
            "starts": self.starts_
        }

    @classmethod
    def from_state(cls, state: Any) -> ConstantModel:
        model = cls(step=state.value("step", float))
        model.state_dim_, model.action_dim_ = state.meta["dims"]
        model.starts_ = state.array("starts", (None, model.state_dim_))
        return model


def test_another_registered_model_saves_and_loads_through_the_registry(tmp_path):
    registry = registry_with(models=(("constant", ConstantModel),))
    model = ConstantModel(step=0.25).fit(synthetic())
    path = save_model(model, tmp_path / "c.npz", name="constant")
    loaded = casml.load_model(path, registry=registry)
    assert isinstance(loaded, ConstantModel) and loaded.step == 0.25
    assert np.array_equal(loaded.starts_, model.starts_)
    with pytest.raises(ModelFileError, match=r"unknown transition model 'constant'.*registry="):
        casml.load_model(path)
    # and its from_state's own checks name the file and the field
    bad = rewrite(path, lambda h, a: h["state"].update(step="x"))
    refused(bad, "state.step", "expected float", registry=registry)


class WriteOnlyModel(ConstantModel):
    """A plugin's model that saves itself but cannot be loaded: no from_state."""

    from_state = None  # type: ignore[assignment]


def test_a_model_class_without_from_state(tmp_path):
    registry = registry_with(models=(("write_only", WriteOnlyModel),))
    path = save_model(WriteOnlyModel().fit(synthetic()), tmp_path / "w.npz", name="write_only")
    refused(path, "model", "no from_state classmethod", registry=registry)


def test_a_model_without_the_hooks_is_not_saved(tmp_path):
    from casml.plugins.models.knn_gaussian import KNNGaussian

    class Unsaveable(KNNGaussian):
        get_state = None  # type: ignore[assignment]

    model = Unsaveable().fit(synthetic())
    with pytest.raises(ModelFileError, match=r"Unsaveable cannot be saved.*get_state"):
        save_model(model, tmp_path / "k.npz")


def test_loading_runs_no_code_from_the_file(saved):
    """The archive is opened with allow_pickle=False and holds plain arrays only."""
    with zipfile.ZipFile(saved) as archive:
        names = archive.namelist()
        for name in names:
            with archive.open(name) as member:
                version = np.lib.format.read_magic(member)
                read = (
                    np.lib.format.read_array_header_1_0
                    if version == (1, 0)
                    else np.lib.format.read_array_header_2_0
                )
                _, _, dtype = read(member)
                assert not dtype.hasobject, name
    assert all(n.endswith(".npy") for n in names)


# --------------------------------------------------------------------------- runs
def test_a_run_keeps_each_units_model(tmp_path):
    """save_models: true puts every unit's fitted model in its .npz; it loads and answers alike."""
    config = {
        "experiment": {"kind": "approximation", "n_instances": 2, "n_train": 5, "max_attempts": 5},
        "backend": {"name": "mujoco"},
        "policies": {"policy": {"kind": "scripted", "name": "reach_forward"}},
        "model": {"retrieval": {"name": "knn", "k": 5}},
        "logging": {"progress": False, "rerun": {"enabled": False}},
        "executor": {"backend": "sequential", "n_jobs": 1},
        "save_models": True,
        "seed": SEED,
    }
    pytest.importorskip("mujoco")
    result = casml.run(config, output_dir=tmp_path / "run", quiet=True)
    from casml.experiments.paper import load_unit_arrays

    compared = 0
    for unit in ("i00", "i01"):
        path = result.output_dir / "units" / f"{unit}.npz"
        model = casml.load_model(path)
        header = read_header(path)
        assert header["metadata"]["state_names"] == ["x", "y", "z"]
        assert header["step_seconds"] == pytest.approx(0.02)
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        data = load_unit_arrays(arrays)
        record = json.loads((result.output_dir / "units" / f"{unit}.json").read_text())
        assert len(model.case_base) == record["n_cases"]
        assert model.n_observations_ == record["n_observations"]
        # the unit's candidates along its approximation, again from the loaded model
        approx = arrays["approximated"]
        if len(approx):
            batch = model.successors_batch(approx[:-1], data["actions"])
            assert np.array_equal(batch.states, arrays["cand_states"])
            assert np.array_equal(batch.probs, arrays["cand_probs"])
            compared += 1
    assert (
        compared
    )  # the flag is not part of the results: the same run without it resumes these units
    again = casml.run({**config, "save_models": False}, output_dir=tmp_path / "run", quiet=True)
    assert again.n_computed == 0
