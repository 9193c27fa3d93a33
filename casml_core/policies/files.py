"""Action sequences on disk: ``.npy`` and CSV files with one column per action
dimension, named after the backend's actions; read checked, written atomically.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.learner.trajectory import as_finite_array
from casml.utils.files import atomic_write_bytes

if TYPE_CHECKING:
    pass

__all__ = ["load_actions", "save_actions"]

_DTYPE_KINDS = {
    "b": "booleans",
    "c": "complex numbers",
    "O": "Python objects",
    "U": "text",
    "S": "bytes",
    "V": "structured records",
    "M": "dates",
    "m": "time spans",
}


def _names_or_none(action_names: Sequence[str] | None) -> tuple[str, ...] | None:
    if action_names is None:
        return None
    if isinstance(action_names, str) or not all(isinstance(n, str) for n in action_names):
        raise ValueError(f"action_names must be a sequence of str, got {action_names!r}")
    names = tuple(action_names)
    if not names:
        raise ValueError("action_names must hold at least one name")
    return names


def _npy_form(names: tuple[str, ...] | None) -> str:
    shape = f"(n, {len(names)})" if names else "(n, action_dim)"
    return f"a .npy array of shape {shape}, floats or integers (numpy.save)"


def _csv_form(width: int | None, names: tuple[str, ...] | None, why: str = "") -> str:
    if width is None:
        return (
            "comma-separated values, one action per row and the same number of columns in "
            "every row (a first row of column names optional)"
        )
    columns = f"{width} column{'s' if width != 1 else ''}{why}"
    header = ",".join(names) if names else "naming the columns"
    return f"comma-separated values with {columns}, one action per row, header {header} optional"


def _validate(actions: ArrayLike, where: str, names: tuple[str, ...] | None) -> NDArray:
    try:
        array = as_finite_array(actions, "actions", 2, None if names is None else len(names))
    except ValueError as exc:
        named = f" ({len(names)} action names: {', '.join(names)})" if names else ""
        raise ValueError(f"{where}: {exc}{named}") from None
    if array.shape[0] < 1:
        raise ValueError(f"{where}: actions must have at least one row, got shape {array.shape}")
    return array


def load_actions(
    path: str | os.PathLike[str], action_names: Sequence[str] | None = None
) -> NDArray:
    """Read an action sequence from a ``.csv`` or ``.npy`` file, any number of columns.

    A CSV file is UTF-8 text (a byte-order mark is allowed) of
    comma-separated values: one action per row, every row with the same
    number of numeric columns, and an optional first row naming the columns
    (``dx,dy,dz`` for the Nao arm), as :func:`save_actions` writes it.  A
    first row is a header when none of its cells is a number; any other
    first row is data and must be numeric.  Blank lines are skipped.  A
    ``.npy`` file holds a 2-D array of floats or integers; boolean, complex,
    text, object and structured arrays are refused rather than converted.

    With ``action_names`` (a backend's ``metadata.action_names``), the file
    must have one column per name, and a header must name them, in order
    (compared case-insensitively, spaces around names allowed) or be the
    generic ``a0,a1,...`` that :func:`save_actions` writes without names;
    without, any number of columns is read and any header accepted.

    Parameters
    ----------
    path : str or path-like
        The file.
    action_names : sequence of str or None, default=None
        The action dimensions expected, in order; None: take the file's.

    Returns
    -------
    ndarray of shape (n_steps, action_dim)
        The actions, float64, in the file's units (metres for the Nao arm).

    Raises
    ------
    ValueError
        Naming the file, the problem and the expected form: unknown suffix,
        content that is not UTF-8 text or not a ``.npy`` array (empty,
        truncated, pickled), another delimiter than commas, a header that
        does not name ``action_names`` (with its line and the expected
        names), a row with another number of columns (with its number and
        line), a non-numeric data row, a non-real dtype, not 2-D, no rows,
        NaN or inf.
    FileNotFoundError
        If the file does not exist.
    """
    names = _names_or_none(action_names)
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        data: ArrayLike = _read_npy(path, names)
    elif suffix == ".csv":
        data = _read_csv(path, names)
    else:
        raise ValueError(f"{path}: unknown action file type {suffix!r}; use .csv or .npy")
    return _validate(data, str(path), names)


def _read_npy(path: Path, names: tuple[str, ...] | None) -> NDArray:
    """Read a ``.npy`` file without pickles, refusing non-real dtypes by name."""
    fmt = np.lib.format
    try:
        with path.open("rb") as handle:
            version = fmt.read_magic(handle)
            if version in ((1, 0), (2, 0)):  # learn the dtype before reading the data
                read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
                dtype = read(handle)[2]
                handle.seek(0)
            if version not in ((1, 0), (2, 0)) or _is_real(dtype):
                array = fmt.read_array(handle, allow_pickle=False)
                dtype = array.dtype
    except FileNotFoundError:
        raise
    except (ValueError, OSError, EOFError) as exc:
        problem = f"not a readable .npy file ({exc})"
        raise ValueError(f"{path}: {problem}; expected {_npy_form(names)}") from None
    if not _is_real(dtype):
        what = _DTYPE_KINDS.get(dtype.kind, "no numbers")
        raise ValueError(
            f"{path}: the array holds {what} (dtype {dtype}); expected {_npy_form(names)}"
        )
    return array


def _is_real(dtype: np.dtype) -> bool:
    return dtype.kind in "fiu"


_SEPARATORS = {";": "semicolons", "\t": "tabs", "|": "'|'"}


def _is_name(cell: str) -> bool:
    """Whether a cell can be a column name: text, not a number, no other delimiter."""
    text = cell.strip()
    if not text or _is_number(text) or any(sep in text for sep in _SEPARATORS):
        return False
    words = text.split()
    return not (len(words) > 1 and all(_is_number(w) for w in words))


def _read_csv(path: Path, names: tuple[str, ...] | None) -> list[list[float]]:
    """Parse a CSV action file; every error names the file and the row."""
    rows: list[tuple[int, list[str]]] = []
    width = None if names is None else len(names)
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            for cells in reader:
                if any(cell.strip() for cell in cells):
                    rows.append((reader.line_num, cells))
    except FileNotFoundError:
        raise
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); expected "
            f"{_csv_form(width, names)}"
        ) from None
    except (csv.Error, OSError) as exc:
        raise ValueError(
            f"{path}: not readable as CSV ({exc}); expected {_csv_form(width, names)}"
        ) from None
    header = bool(rows) and all(_is_name(cell) for cell in rows[0][1])
    why = ""
    if header:
        line, cells = rows.pop(0)
        found = [cell.strip() for cell in cells]
        folded = [n.lower() for n in found]
        if len(set(folded)) != len(folded):
            raise ValueError(
                f"{path}: the header (line {line}) repeats a column name: {','.join(found)}"
            )
        # a0, a1, ... is what save_actions writes without names: it names nothing
        unnamed = folded == [f"a{i}" for i in range(len(folded))]
        if names is not None and not unnamed and folded != [n.lower() for n in names]:
            raise ValueError(
                f"{path}: the header (line {line}) names the columns {','.join(found)}; "
                f"expected {','.join(names)} (the action names asked for, in order)"
            )
        if width is None:
            width, why = len(found), " (as the header names)"
    if not rows:
        has = "only the header" if header else "none"
        raise ValueError(f"{path}: actions must have at least one row; the file has {has}")
    if width is None:
        width, why = len(rows[0][1]), " (as data row 1)"
    data = []
    for number, (line, cells) in enumerate(rows, start=1):
        hint = _separator_hint(cells)
        if len(cells) != width:
            raise ValueError(
                f"{path}: data row {number} (line {line}) has {len(cells)} column(s): {cells}"
                f"{hint}; expected {_csv_form(width, names, why)}"
            )
        try:
            data.append([float(cell) for cell in cells])
        except ValueError:
            raise ValueError(
                f"{path}: data row {number} is not numeric: {cells} (line {line}){hint}; "
                f"expected {_csv_form(width, names, why)}"
            ) from None
        if not all(map(math.isfinite, data[-1])):
            raise ValueError(
                f"{path}: data row {number} (line {line}) holds NaN or inf: {cells}; expected "
                "finite numbers"
            )
    return data


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _separator_hint(cells: list[str]) -> str:
    """Name the delimiter a row seems to use instead of commas, if any."""
    for sep, name in _SEPARATORS.items():
        if any(sep in cell for cell in cells):
            return f" (the file seems to be separated by {name}, not commas)"
    words = cells[0].split() if len(cells) == 1 else []
    if len(words) > 1 and all(_is_number(w) for w in words):
        return " (the file seems to be separated by spaces, not commas)"
    return ""


def save_actions(
    path: str | os.PathLike[str],
    actions: ArrayLike,
    action_names: Sequence[str] | None = None,
) -> Path:
    """Write an action sequence to a ``.csv`` or ``.npy`` file, atomically.

    The data goes to a temporary file in the same folder, which then replaces
    ``path`` (``os.replace``), so a reader never sees a half-written file.
    CSV files get a header row naming the columns and values with 17
    significant digits, so they load back bit for bit.

    Parameters
    ----------
    path : str or path-like
        Target file; its suffix picks the format.
    actions : array-like of shape (n_steps, action_dim)
        The actions (metres for the Nao arm).
    action_names : sequence of str or None, default=None
        The CSV header, one name per column (``NAO_ACTION_NAMES`` or a
        backend's ``metadata.action_names``, so that ``load_actions(path,
        action_names)`` accepts the file); None: ``a0, a1, ...``.  Checked
        against the number of columns for ``.npy`` files too (which store
        no names).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For an unknown suffix, invalid actions or names (naming the file).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".npy"):
        raise ValueError(f"{path}: unknown action file type {suffix!r}; use .csv or .npy")
    names = _names_or_none(action_names)
    array = _validate(actions, str(path), names)
    if names is None:
        names = tuple(f"a{i}" for i in range(array.shape[1]))
    bad = [n for n in names if not _is_name(n) or n != n.strip() or any(c in n for c in ',"\n\r')]
    if bad or len({n.lower() for n in names}) != len(names):
        raise ValueError(
            f"{path}: action names must be distinct text that is not a number, without "
            "commas, semicolons, tabs, '|', quotes, line breaks or surrounding spaces (a CSV "
            f"header reads them back); got {list(names)}"
        )
    if suffix == ".npy":
        buffer = io.BytesIO()
        np.save(buffer, array, allow_pickle=False)
        payload = buffer.getvalue()
    else:
        text = io.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(names)
        writer.writerows([[repr(float(v)) for v in row] for row in array])
        payload = text.getvalue().encode("utf-8")
    atomic_write_bytes(path, payload)
    return path
