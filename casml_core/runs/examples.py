"""The example configs shipped inside the package: ``casml examples``, ``casml run --example``.

The repository's ``configs/`` folder is installed as the data package
``casml.configs`` (the YAML configs with the policies' CSV files and the
example data set they name), so an installed casml, a wheel without a
checkout, can list and run them.  An example is named by its path inside
that folder without the suffix: ``smoke``, ``paper/fig4``,
``dataset/example``.  Its relative paths are read from its own folder, as
for any config file; its results go to ``results/<stem>`` of the current
directory (or ``--out``), never into the installed package.
"""

from __future__ import annotations

import difflib
import importlib
from pathlib import Path

__all__ = ["EXAMPLES_PACKAGE", "example_config", "example_description", "examples"]

EXAMPLES_PACKAGE = "casml.configs"
"""The data package holding the example configs (the repository's ``configs/``)."""


def _folder() -> Path:
    """The installed ``casml.configs`` folder (a data package without ``__init__``)."""
    package = importlib.import_module(EXAMPLES_PACKAGE)
    for entry in package.__path__:
        if Path(entry).is_dir():
            return Path(entry)
    raise FileNotFoundError(f"{EXAMPLES_PACKAGE}: the example configs are not installed")


def examples() -> dict[str, Path]:
    """Every shipped example config by name, sorted.

    Returns
    -------
    dict of str to pathlib.Path
        ``{"paper/fig4": .../casml/configs/paper/fig4.yaml, ...}``.
    """
    folder = _folder()
    found = {p.relative_to(folder).with_suffix("").as_posix(): p for p in folder.rglob("*.yaml")}
    return dict(sorted(found.items()))


def example_config(name: str) -> Path:
    """The file of the example config ``name``.

    Parameters
    ----------
    name : str
        Its name as :func:`examples` gives it (``smoke``, ``paper/fig4``); a
        ``.yaml`` suffix is accepted.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ValueError
        For a name no example has; the message suggests the closest names
        and says how to list them.
    """
    known = examples()
    key = name.removesuffix(".yaml").strip("/")
    if key in known:
        return known[key]
    close = difflib.get_close_matches(key, known, n=3)
    hint = f" (did you mean {', '.join(close)}?)" if close else ""
    raise ValueError(
        f"no example config {name!r}{hint}; `casml examples` lists the {len(known)} there are"
    )


def example_description(path: Path, width: int = 100) -> str:
    """The first sentence of a config's leading comment block, at most ``width`` characters.

    Parameters
    ----------
    path : pathlib.Path
        A YAML config.
    width : int, default=100
        The longest description returned; a longer one is cut at a word and
        ends with ``...``.

    Returns
    -------
    str
        Empty when the file starts with no comment.
    """
    words: list[str] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.startswith("#"):
            break
        words += line.lstrip("#").split()
    text = " ".join(words)
    end = text.find(". ")
    sentence = text[: end + 1] if end >= 0 else text
    if len(sentence) <= width:
        return sentence
    return sentence[: sentence.rfind(" ", 0, width - 3)] + "..."
