"""Action files, scripted motions and smooth random policies."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import casml
from casml.policies.files import load_actions, save_actions
from casml.policies.nao import (
    NAO_ACTION_NAMES,
    SCRIPTED_POLICIES,
    scripted,
    smooth_random,
    sticks_to_actions,
)


@pytest.mark.parametrize("suffix", [".csv", ".npy"])
def test_round_trip_is_bit_exact(tmp_path: Path, suffix: str) -> None:
    actions = smooth_random(50, np.random.default_rng(0))
    path = save_actions(tmp_path / f"policy{suffix}", actions)
    loaded = load_actions(path)
    assert loaded.shape == (50, 3)
    assert np.array_equal(loaded, actions)
    assert not list(tmp_path.glob(".*.tmp"))  # the temporary file was replaced


def test_csv_without_header_loads(tmp_path: Path) -> None:
    path = tmp_path / "plain.csv"
    path.write_text("0.001,0,0\n0,0.002,-0.001\n", encoding="utf-8")
    np.testing.assert_array_equal(load_actions(path), [[0.001, 0, 0], [0, 0.002, -0.001]])


@pytest.mark.parametrize(
    "header",
    ["dx,dy,dz", "DX,DY,DZ", " dx , Dy ,dZ ", '"dx","dy","dz"', "\ufeffdx,dy,dz"],
)
def test_csv_header_is_the_documented_one_in_any_case(tmp_path: Path, header: str) -> None:
    path = tmp_path / "policy.csv"
    path.write_text(f"{header}\n0.001,0,0\n\n0.002,0,0\n", encoding="utf-8")
    for names in (None, NAO_ACTION_NAMES):
        np.testing.assert_array_equal(load_actions(path, names), [[0.001, 0, 0], [0.002, 0, 0]])


def test_nao_files_keep_their_header(tmp_path: Path) -> None:
    path = save_actions(tmp_path / "nao.csv", np.full((2, 3), 0.001), NAO_ACTION_NAMES)
    assert path.read_text(encoding="utf-8").splitlines()[0] == "dx,dy,dz"
    assert load_actions(path, ("DX", "dy", "dz")).shape == (2, 3)


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        # a bad first row is data, not a header to drop
        ("0.001,0.002,oops\n0.002,0,0\n0.003,0,0\n", r"data row 1 is not numeric: .*oops"),
        ("x,y,z\n0.001,0,0\n", r"header \(line 1\) names the columns x,y,z; expected dx,dy,dz"),
        ("0.001,0,0\nx,y,z\n", r"data row 2 is not numeric: .*\(line 2\)"),
        ("dx,dy,dz\n0.001,abc,0\n", r"data row 1 is not numeric.*\(line 2\)"),
        ("dx,dy,dz\n0.001,0,0\n\n0.001,abc,0\n", r"data row 2 is not numeric.*\(line 4\)"),
        ("dx,dy,dz\n", "at least one row; the file has only the header"),
        ("", "at least one row; the file has none"),
        ("dx,dy,dz\n0.001,0.0\n", r"data row 1 \(line 2\) has 2 column\(s\).*3 columns"),
        ("dx,dy,dz\n0.001,0,0\n0.001,0\n", r"data row 2 \(line 3\) has 2 column"),
        ("dx,dy,dz\n0.001,0,0,\n", "has 4 column"),
        ("dx,dy,dz\n0.001,nan,0\n", "finite"),
        ("dx,dy,dz\n1e400,0,0\n", "finite"),
    ],
)
def test_bad_csv_names_file_and_problem(tmp_path: Path, content: str, problem: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(ValueError, match=problem) as info:
        load_actions(path, NAO_ACTION_NAMES)
    assert str(info.value).startswith(f"{path}: ")


@pytest.mark.parametrize(
    ("content", "separator"),
    [
        ("0.001;0;0\n0.002;0;0\n", "semicolons"),
        ("dx;dy;dz\n0.001;0;0\n", "semicolons"),
        ("0,001;0;0\n", "semicolons"),  # decimal commas
        ("0.001\t0\t0\n", "tabs"),
        ("0.001 0 0\n", "spaces"),
    ],
)
def test_csv_with_another_delimiter_says_the_expected_form(
    tmp_path: Path, content: str, separator: str
) -> None:
    path = tmp_path / "other.csv"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(ValueError, match=f"separated by {separator}") as info:
        load_actions(path, NAO_ACTION_NAMES)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "the file has none" not in message
    assert "expected comma-separated values with 3 columns" in message


@pytest.mark.parametrize(
    "payload",
    [b"\xff\xfe0\x00.\x001\x00", "dx,dy,dz\n0.001,0,0\n".encode("utf-16"), b"0.001,0,\xe9\n"],
)
def test_csv_that_is_not_utf8_names_file(tmp_path: Path, payload: bytes) -> None:
    path = tmp_path / "binary.csv"
    path.write_bytes(payload)
    with pytest.raises(ValueError, match=r"not UTF-8 text.*comma-separated") as info:
        load_actions(path)
    assert str(info.value).startswith(f"{path}: ")


def test_unreadable_paths_name_file(tmp_path: Path) -> None:
    for name in ("folder.csv", "folder.npy"):
        (tmp_path / name).mkdir()
        with pytest.raises(ValueError, match=r"not (a )?readable") as info:
            load_actions(tmp_path / name)
        assert str(info.value).startswith(f"{tmp_path / name}: ")
    with pytest.raises(FileNotFoundError):
        load_actions(tmp_path / "missing.csv")
    with pytest.raises(FileNotFoundError):
        load_actions(tmp_path / "missing.npy")


@pytest.mark.parametrize(
    ("array", "problem"),
    [
        (np.zeros((4, 2)), "last dimension 3"),
        (np.zeros(3), "2-D"),
        (np.array([[0.0, np.inf, 0.0]]), "finite"),
        (np.zeros((0, 3)), "at least one row"),
    ],
)
def test_bad_npy_names_file_and_problem(tmp_path: Path, array: np.ndarray, problem: str) -> None:
    path = tmp_path / "bad.npy"
    np.save(path, array)
    with pytest.raises(ValueError, match=problem) as info:
        load_actions(path, NAO_ACTION_NAMES)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("array", "kind"),
    [
        (np.ones((2, 3), dtype=complex), "complex numbers"),
        (np.zeros((2, 3), dtype=complex), "complex numbers"),  # real-valued, still refused
        (np.ones((2, 3), dtype=bool), "booleans"),
        (np.array([["a", "b", "c"]]), "text"),
        (np.array([[b"a", b"b", b"c"]]), "bytes"),
        (np.zeros(2, dtype=[("dx", "f8"), ("dy", "f8"), ("dz", "f8")]), "structured records"),
        (np.array([[0.0, 1.0, 2.0]], dtype=object), "Python objects"),
    ],
)
def test_npy_of_other_than_real_numbers_is_refused(
    tmp_path: Path, array: np.ndarray, kind: str
) -> None:
    path = tmp_path / "odd.npy"
    np.save(path, array, allow_pickle=array.dtype.kind == "O")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: nothing is cast
        with pytest.raises(ValueError, match=rf"holds {kind} .*expected a \.npy array") as info:
            load_actions(path)
    assert str(info.value).startswith(f"{path}: ")


@pytest.mark.parametrize(
    "payload",
    [b"", b"not numpy", b"PK\x03\x04 an npz", b"\x93NUMPY"],
    ids=["empty", "garbage", "npz", "magic-only"],
)
def test_npy_that_is_not_an_array_names_file(tmp_path: Path, payload: bytes) -> None:
    path = tmp_path / "bad.npy"
    path.write_bytes(payload)
    with pytest.raises(ValueError, match=r"not a readable \.npy file.*expected") as info:
        load_actions(path)
    assert str(info.value).startswith(f"{path}: ")


def test_truncated_npy_names_file(tmp_path: Path) -> None:
    path = tmp_path / "cut.npy"
    np.save(path, np.zeros((4, 3)))
    path.write_bytes(path.read_bytes()[:-8])
    with pytest.raises(ValueError, match=r"not a readable \.npy file") as info:
        load_actions(path)
    assert str(info.value).startswith(f"{path}: ")


@pytest.mark.parametrize("dtype", ["<f4", ">f8", "<f2", "<i8", "<u2"])
def test_npy_of_floats_or_integers_loads_as_float64(tmp_path: Path, dtype: str) -> None:
    path = tmp_path / "ok.npy"
    values = np.asfortranarray(np.arange(6).reshape(2, 3).astype(dtype))
    np.save(path, values)
    loaded = load_actions(path)
    assert loaded.dtype == np.float64
    np.testing.assert_array_equal(loaded, np.arange(6.0).reshape(2, 3))


def test_save_refuses_bad_actions_and_keeps_old_file(tmp_path: Path) -> None:
    path = save_actions(tmp_path / "keep.npy", np.zeros((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        save_actions(path, np.full((2, 3), np.nan))
    np.testing.assert_array_equal(load_actions(path), np.zeros((2, 3)))


def test_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"\.txt"):
        save_actions(tmp_path / "a.txt", np.zeros((1, 3)))
    (tmp_path / "a.txt").write_text("0,0,0", encoding="utf-8")
    with pytest.raises(ValueError, match=r"use \.csv or \.npy"):
        load_actions(tmp_path / "a.txt")


@pytest.mark.parametrize("name", SCRIPTED_POLICIES)
def test_scripted_lengths_and_cap(name: str) -> None:
    actions = scripted(name)
    assert 60 <= actions.shape[0] <= 150
    assert actions.shape[1] == 3
    assert np.linalg.norm(actions, axis=1).max() <= 0.004 + 1e-15
    half = scripted(name, max_step=0.002)
    np.testing.assert_allclose(half, actions / 2)


def test_lift_has_the_papers_length_and_speed() -> None:
    actions = scripted("lift")
    assert actions.shape == (74, 3)
    assert np.linalg.norm(actions, axis=1).mean() == pytest.approx(0.0033, abs=1e-4)


def test_unknown_scripted_lists_names() -> None:
    with pytest.raises(ValueError, match="reach_forward"):
        scripted("moonwalk")


def test_sticks_cap_is_on_the_norm() -> None:
    actions = sticks_to_actions([[1.0, 1.0, 1.0], [0.5, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    np.testing.assert_allclose(np.linalg.norm(actions, axis=1), [0.004, 0.002, 0.004])
    np.testing.assert_allclose(actions[0], 0.004 / np.sqrt(3))  # direction kept
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        sticks_to_actions([[1.5, 0.0, 0.0]])


def test_smooth_random_is_seeded_capped_and_smooth() -> None:
    a = smooth_random(200, np.random.default_rng(7))
    b = smooth_random(200, np.random.default_rng(7))
    c = smooth_random(200, np.random.default_rng(8))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert a.shape == (200, 3)
    assert np.linalg.norm(a, axis=1).max() <= 0.004 + 1e-15
    # smooth: consecutive actions are strongly correlated, unlike white noise
    lag1 = np.corrcoef(a[:-1, 0], a[1:, 0])[0, 1]
    assert lag1 > 0.8
    assert np.linalg.norm(a, axis=1).mean() > 0.0015  # the sticks are pushed, not idle


def test_smooth_random_stays_near_its_start_unless_told_not_to() -> None:
    """The operator's pull bounds the commanded excursion; without it the drift wanders."""

    def excursion(workspace):
        return [
            np.abs(
                np.cumsum(smooth_random(200, np.random.default_rng(i), workspace=workspace), 0)
            ).max()
            for i in range(30)
        ]

    pulled, free = excursion(0.04), excursion(None)
    assert max(pulled) < 0.12  # 3 x workspace: the pull wins once |p| / workspace > |m + x| + 1
    assert np.median(free) > 2 * max(pulled)
    # the free form is the intention-plus-drift signal alone, mapped stick by stick
    rng = np.random.default_rng(3)
    mean = 0.3 * rng.standard_normal(3)
    shocks = 0.7 * np.sqrt(1 - 0.92**2) * rng.standard_normal((50, 3))
    x = [0.7 * rng.standard_normal(3)]
    for t in range(1, 50):
        x.append(0.92 * x[-1] + shocks[t])
    expected = sticks_to_actions(np.clip(mean + np.array(x), -1, 1))
    free = smooth_random(50, np.random.default_rng(3), workspace=None)
    np.testing.assert_allclose(free, expected)


def test_smooth_random_policies_rarely_meet_the_arms_limits() -> None:
    """On the real MuJoCo arm: few steps are blocked by a joint limit or the arm's reach."""
    with casml.make_backend("mujoco") as arm:
        blocked = []
        for seed in range(6):
            actions = smooth_random(100, np.random.default_rng(seed))
            states = casml.rollout(arm, actions, seed).states
            moved = np.linalg.norm(np.diff(states, axis=0), axis=1)
            blocked.append(np.mean(moved < 0.5 * np.linalg.norm(actions, axis=1)))
    assert np.mean(blocked) < 0.05


def test_smooth_random_validates() -> None:
    with pytest.raises(ValueError, match="n_steps"):
        smooth_random(0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="Generator"):
        smooth_random(10, 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="smoothness"):
        smooth_random(10, np.random.default_rng(0), smoothness=1.0)
    for workspace in (0.0, -0.1, float("inf"), "4 cm", True):
        with pytest.raises(ValueError, match="workspace must be a positive number of metres"):
            smooth_random(10, np.random.default_rng(0), workspace=workspace)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- policy objects


def test_action_sequence_is_a_policy() -> None:
    actions = smooth_random(5, np.random.default_rng(1))
    policy = casml.policies.ActionSequence(actions)
    assert isinstance(policy, casml.Policy)
    assert (policy.action_dim, policy.n_steps, len(policy)) == (3, 5, 5)
    state = np.random.default_rng(2).random(7)  # any state: open loop
    rng = np.random.default_rng(0)
    assert np.array_equal(policy.act(state, 4, rng), actions[4])
    assert rng.random() == np.random.default_rng(0).random()  # no draw from rng
    with pytest.raises(IndexError, match="step 5 is outside the 5-step"):
        policy.act(state, 5, rng)
    with pytest.raises(ValueError, match="read-only"):
        policy.actions[0, 0] = 1.0
    actions[0, 0] = 1.0  # a copy was taken
    assert policy.actions[0, 0] != 1.0
    with pytest.raises(ValueError, match="at least one step"):
        casml.policies.ActionSequence(np.zeros((0, 2)))


def test_function_policy_checks_its_actions() -> None:
    calls = []
    policy = casml.policies.FunctionPolicy(
        lambda s, t, rng: -s[:2] + rng.normal(size=2), 2, n_steps=4, reset=lambda: calls.append(1)
    )
    assert isinstance(policy, casml.Policy)
    policy.reset()
    assert calls == [1]
    a = policy.act(np.ones(5), 0, np.random.default_rng(0))
    np.testing.assert_allclose(a, -1 + np.random.default_rng(0).normal(size=2))
    bad = casml.policies.FunctionPolicy(lambda s, t, rng: np.zeros(3), 2)
    assert bad.n_steps is None
    with pytest.raises(ValueError, match=r"at step 7: action must have last dimension 2"):
        bad.act(np.zeros(2), 7, np.random.default_rng(0))
    with pytest.raises(ValueError, match="action_dim must be an int >= 1"):
        casml.policies.FunctionPolicy(lambda s, t, rng: s, 0)


def test_as_policy() -> None:
    policy = casml.policies.ActionSequence(np.zeros((2, 1)))
    assert casml.policies.as_policy(policy) is policy
    wrapped = casml.policies.as_policy([[0.0, 1.0]])
    assert isinstance(wrapped, casml.policies.ActionSequence) and wrapped.action_dim == 2
    with pytest.raises(ValueError, match="wrap it, FunctionPolicy"):
        casml.policies.as_policy(lambda s, t, rng: s)


# --------------------------------------------------------------------------- random_policy


def test_random_policy_stays_in_bounds_uniform_and_seeded() -> None:
    info = casml.SpaceInfo(state_dim=7, action_dim=2, action_low=(-2.0, 0.0), action_high=(2, 1))
    actions = casml.policies.random_policy(info, 4000, np.random.default_rng(0))
    assert actions.shape == (4000, 2)
    assert (actions >= [-2, 0]).all() and (actions <= [2, 1]).all()
    # uniform marginals: the deciles of a uniform on [low, high]
    for axis, (lo, hi) in enumerate(((-2, 2), (0, 1))):
        deciles = np.quantile(actions[:, axis], np.linspace(0.1, 0.9, 9))
        expected = lo + (hi - lo) * np.linspace(0.1, 0.9, 9)
        np.testing.assert_allclose(deciles, expected, atol=0.04 * (hi - lo))  # ~5 sigma
    again = casml.policies.random_policy(info, 4000, np.random.default_rng(0))
    assert np.array_equal(actions, again)
    # independent steps at smoothness 0; strongly correlated at 0.95
    corr0 = np.corrcoef(actions[:-1, 0], actions[1:, 0])[0, 1]
    smooth = casml.policies.random_policy(
        ([-1.0], [1.0]), 4000, np.random.default_rng(0), smoothness=0.95
    )
    corr = np.corrcoef(smooth[:-1, 0], smooth[1:, 0])[0, 1]
    assert abs(corr0) < 0.05 and corr > 0.9
    assert np.abs(smooth).max() <= 1.0


def test_random_policy_refuses_unbounded_and_bad_arguments() -> None:
    info = casml.SpaceInfo(state_dim=1, action_dim=2, action_names=("u", "v"), action_high=(1, 1))
    as_lists = casml.policies.random_policy([[0.0], [1.0]], 3, np.random.default_rng(0))
    assert as_lists.shape == (3, 1) and ((as_lists >= 0) & (as_lists <= 1)).all()
    with pytest.raises(ValueError, match=r"finite action bounds; unbounded: u \[-inf, 1.0\]"):
        casml.policies.random_policy(info, 3, np.random.default_rng(0))
    rng = np.random.default_rng(0)
    for kwargs, match in (
        ({"space": ([1.0], [0.0])}, "low must be <= high"),
        ({"space": ([0.0], [1.0]), "smoothness": 1.0}, "smoothness"),
        ({"space": ([0.0], [1.0, 2.0])}, "last dimension 1"),
        ({"space": ([0.0], [1.0]), "n_steps": 0}, "n_steps"),
    ):
        args = {"n_steps": 3, "rng": rng, **kwargs}
        with pytest.raises(ValueError, match=match):
            casml.policies.random_policy(**args)


# --------------------------------------------------------------------------- any dimension


@pytest.mark.parametrize("dim", [1, 2, 7])
@pytest.mark.parametrize("suffix", [".csv", ".npy"])
def test_files_of_any_number_of_columns_round_trip(tmp_path: Path, dim: int, suffix: str) -> None:
    actions = np.random.default_rng(dim).normal(size=(6, dim))
    names = tuple(f"u{i}" for i in range(dim))
    path = save_actions(tmp_path / f"p{suffix}", actions, names)
    for expect in (None, names, [n.upper() for n in names]):
        assert np.array_equal(load_actions(path, expect), actions)
    if suffix == ".csv":
        assert path.read_text(encoding="utf-8").splitlines()[0] == ",".join(names)
        default = save_actions(tmp_path / "default.csv", actions)
        assert default.read_text(encoding="utf-8").splitlines()[0] == ",".join(
            f"a{i}" for i in range(dim)
        )
    other = ("dx", "dy", "dz") if dim != 3 else ("a", "b")
    with pytest.raises(ValueError, match=str(path)):
        load_actions(path, other)


def test_header_is_checked_against_the_action_names(tmp_path: Path) -> None:
    path = tmp_path / "torque.csv"
    path.write_text("\n\ntorque\n0.5\n-1.5\n", encoding="utf-8")
    np.testing.assert_array_equal(load_actions(path), [[0.5], [-1.5]])
    np.testing.assert_array_equal(load_actions(path, ["Torque"]), [[0.5], [-1.5]])
    with pytest.raises(ValueError) as info:
        load_actions(path, ["force"])
    assert str(info.value) == (
        f"{path}: the header (line 3) names the columns torque; expected force "
        "(the action names asked for, in order)"
    )
    swapped = tmp_path / "swapped.csv"
    swapped.write_text("dy,dx,dz\n0,0,0\n", encoding="utf-8")
    with pytest.raises(ValueError, match="names the columns dy,dx,dz; expected dx,dy,dz"):
        load_actions(swapped, NAO_ACTION_NAMES)
    repeated = tmp_path / "repeated.csv"
    repeated.write_text("u,U\n0,0\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"header \(line 1\) repeats a column name: u,U"):
        load_actions(repeated)


def test_rows_must_all_have_the_first_rows_width(tmp_path: Path) -> None:
    path = tmp_path / "ragged.csv"
    path.write_text("1,2\n3,4\n5\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"data row 3 \(line 3\) has 1 column.*2 columns"):
        load_actions(path)
    headed = tmp_path / "headed.csv"
    headed.write_text("a,b,c\n1,2\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"3 columns \(as the header names\)"):
        load_actions(headed)


def test_save_refuses_names_that_do_not_fit(tmp_path: Path) -> None:
    for names, match in (
        (("a", "b"), "last dimension 2"),
        (("a", "a", "b"), "distinct"),
        (("a", "1.5", "b"), "not a number"),
        (("a", "b,c", "d"), "commas"),
        ("abc", "sequence of str"),
    ):
        with pytest.raises(ValueError, match=match):
            save_actions(tmp_path / "x.csv", np.zeros((2, 3)), names)
    assert not (tmp_path / "x.csv").exists()
