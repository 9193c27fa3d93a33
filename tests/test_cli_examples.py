"""``casml examples`` and ``--example``: the configs shipped inside the package."""

from __future__ import annotations

from pathlib import Path

import pytest

from casml.runs.cli import main
from casml.runs.examples import example_config, example_description, examples

ROOT = Path(__file__).resolve().parents[1]


def cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_every_config_of_the_repository_is_an_example() -> None:
    shipped = examples()
    in_repo = {
        p.relative_to(ROOT / "configs").with_suffix("").as_posix()
        for p in (ROOT / "configs").rglob("*.yaml")
    }
    assert set(shipped) == in_repo and "smoke" in shipped and "paper/fig4" in shipped
    for name, path in shipped.items():
        assert path.read_bytes() == (ROOT / "configs" / f"{name}.yaml").read_bytes()
        assert example_description(path), f"{name}: no leading comment to describe it"


def test_casml_examples_lists_them(capsys) -> None:
    code, out, _ = cli(capsys, "examples")
    lines = out.splitlines()
    assert code == 0 and len(lines) == len(examples())
    smoke = next(line for line in lines if line.startswith("smoke "))
    assert "A tiny run for tests" in smoke
    code, out, _ = cli(capsys, "examples", "--paths")
    assert str(example_config("smoke")) in out


def test_an_example_is_validated_and_found_by_name(capsys) -> None:
    code, out, _ = cli(capsys, "validate", "--example", "paper/fig6_7")
    assert code == 0 and out.startswith("paper/fig6_7: valid (generalization experiment")
    assert example_config("smoke.yaml") == example_config("smoke")
    code, _, err = cli(capsys, "run", "--example", "paper/fig44")
    assert code == 2 and "no example config 'paper/fig44' (did you mean paper/fig4" in err
    code, _, err = cli(capsys, "run")
    assert code == 2 and "one of the arguments CONFIG --example is required" in err
    code, _, err = cli(capsys, "validate", str(ROOT / "configs/smoke.yaml"), "--example", "smoke")
    assert code == 2 and "argument --example: not allowed with argument CONFIG" in err


def test_a_long_description_is_cut_at_a_word(tmp_path: Path) -> None:
    config = tmp_path / "c.yaml"
    config.write_text("# One two three four five six seven\n# eight. Second sentence.\nseed: 0\n")
    assert example_description(config) == "One two three four five six seven eight."
    assert example_description(config, width=20) == "One two three..."
    config.write_text("seed: 0\n")
    assert example_description(config) == ""
