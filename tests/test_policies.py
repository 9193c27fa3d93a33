"""Action files, scripted motions and smooth random policies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from casml.policies import (
    SCRIPTED_POLICIES,
    load_actions,
    save_actions,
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
    ("content", "problem"),
    [
        ("dx,dy,dz\n", "at least one row"),
        ("dx,dy,dz\n0.001,0.0\n", "last dimension 3"),
        ("dx,dy,dz\n0.001,nan,0\n", "finite"),
        ("dx,dy,dz\n0.001,abc,0\n", "not numeric"),
        ("dx,dy,dz\n0.001,0,0\n0.001,0\n", "different numbers of columns"),
    ],
)
def test_bad_csv_names_file_and_problem(tmp_path: Path, content: str, problem: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(ValueError, match=problem) as info:
        load_actions(path)
    assert str(path) in str(info.value)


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
        load_actions(path)
    assert str(path) in str(info.value)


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


def test_smooth_random_validates() -> None:
    with pytest.raises(ValueError, match="n_steps"):
        smooth_random(0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="Generator"):
        smooth_random(10, 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="smoothness"):
        smooth_random(10, np.random.default_rng(0), smoothness=1.0)
