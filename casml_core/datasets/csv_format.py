"""The CSV layout of a data set: one row per state, metadata in ``#`` lines.

Optional ``# key: value`` lines, then a header ``episode,step,
[action_sequence_id,]state.<name> [unit],...,action.<name> [unit],...``
and one row per state; the last state of an episode has empty action
cells.  ``docs/datasets.md`` describes it exactly.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from casml.datasets.dataset import Dataset, DatasetError
from casml.datasets.fields import (
    BOUND_FIELDS,
    FORMAT_VERSION,
    check_bounds,
    space_info,
    unknown_field,
)
from casml.learner.trajectory import MAX_DIMENSION, MAX_MAGNITUDE, Trajectory

_CSV_KEYS = ("format_version", "action_is_displacement", "step_seconds", *BOUND_FIELDS)


_CSV_LAYOUT = (
    "expected a header episode,step[,action_sequence_id],state.<name> [unit],...,"
    "action.<name> [unit],... (docs/datasets.md)"
)


# --------------------------------------------------------------------------- CSV
def _header_cell(prefix: str, name: str, unit: str) -> str:
    if unit:
        return f"{prefix}.{name} [{unit}]"
    return f"{prefix}.{name} []" if name.endswith("]") else f"{prefix}.{name}"


def _number(value: float) -> str:
    return repr(float(value))


def csv_text(data: Dataset) -> str:
    meta = data.metadata
    for key in ("state_units", "action_units"):
        for unit in getattr(meta, key):
            if any(c in unit for c in "[]\n\r"):
                raise ValueError(
                    f"{key}: the unit {unit!r} holds '[', ']' or a line break, which a CSV "
                    "header cannot carry; save to .npz instead"
                )
    buffer = io.StringIO()
    buffer.write(f"# format_version: {FORMAT_VERSION}\n")
    buffer.write(f"# action_is_displacement: {str(meta.action_is_displacement).lower()}\n")
    if data.step_seconds is not None:
        buffer.write(f"# step_seconds: {_number(data.step_seconds)}\n")
    for key in BOUND_FIELDS:
        values = getattr(meta, key)
        if any(math.isfinite(v) for v in values):
            buffer.write(f"# {key}: {', '.join(_number(v) for v in values)}\n")
    writer = csv.writer(buffer, lineterminator="\n")
    header = ["episode", "step"] + (["action_sequence_id"] if data.groups is not None else [])
    header += [
        _header_cell("state", n, u) for n, u in zip(meta.state_names, meta.state_units, strict=True)
    ]
    header += [
        _header_cell("action", n, u)
        for n, u in zip(meta.action_names, meta.action_units, strict=True)
    ]
    writer.writerow(header)
    empty = [""] * meta.action_dim
    for k, episode in enumerate(data.episodes):
        lead = [str(k)]
        group = [] if data.groups is None else [str(int(data.groups[k]))]
        for t, state in enumerate(episode.states):
            actions = [_number(a) for a in episode.actions[t]] if t < episode.n_steps else empty
            writer.writerow([*lead, str(t), *group, *(_number(s) for s in state), *actions])
    return buffer.getvalue()


def _parse_column(cell: str) -> tuple[str, str, str] | None:
    """``(role, name, unit)`` of a ``state.<name> [unit]`` / ``action.<name> [unit]`` cell."""
    for role in ("state", "action"):
        if cell.startswith(f"{role}."):
            rest = cell[len(role) + 1 :]
            unit = ""
            if rest.endswith("]") and " [" in rest:
                cut = rest.rindex(" [")
                rest, unit = rest[:cut], rest[cut + 2 : -1]
            return role, rest, unit
    return None


def _csv_meta_line(path: Path, line: int, text: str, meta: dict[str, Any]) -> None:
    body = text.lstrip("#").strip()
    if not body:
        return
    key, sep, value = body.partition(":")
    key, value = key.strip(), value.strip()
    if not sep:
        raise DatasetError(
            path, "metadata", f"expected '# key: value' before the header, got {text!r}", line=line
        )
    if key not in _CSV_KEYS:
        raise unknown_field(path, "metadata", key, _CSV_KEYS, f"metadata key (line {line})")
    if key in meta:
        raise DatasetError(path, key, "given twice", line=line)
    if key == "format_version":
        if value != str(FORMAT_VERSION):
            raise DatasetError(
                path,
                key,
                f"unknown format version {value!r}; this casml reads version {FORMAT_VERSION} "
                "(a newer casml wrote the file?)",
                line=line,
            )
        meta[key] = FORMAT_VERSION
    elif key == "action_is_displacement":
        if value.lower() not in ("true", "false"):
            raise DatasetError(path, key, f"expected true or false, got {value!r}", line=line)
        meta[key] = value.lower() == "true"
    elif key == "step_seconds":
        try:
            seconds = float(value)
        except ValueError:
            raise DatasetError(path, key, f"{value!r} is not a number", line=line) from None
        if not math.isfinite(seconds) or seconds <= 0:
            raise DatasetError(path, key, f"must be finite and > 0, got {value!r}", line=line)
        meta[key] = seconds
    else:
        try:
            bounds = tuple(float(v) for v in value.split(","))
        except ValueError:
            raise DatasetError(
                path,
                key,
                f"expected comma-separated numbers (inf, -inf for none), got {value!r}",
                line=line,
            ) from None
        if any(math.isnan(b) for b in bounds):
            raise DatasetError(path, key, "holds NaN; use inf or -inf for no bound", line=line)
        meta[key] = (bounds, line)


def load_csv(path: Path) -> Dataset:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DatasetError(path, "file", f"not UTF-8 text ({exc})") from None
    lines = text.splitlines(keepends=True)
    meta: dict[str, Any] = {}
    first = 0
    while first < len(lines) and (lines[first].startswith("#") or not lines[first].strip()):
        if lines[first].startswith("#"):
            _csv_meta_line(path, first + 1, lines[first].rstrip("\r\n"), meta)
        first += 1
    if first == len(lines):
        raise DatasetError(path, "header", f"no header and no data; {_CSV_LAYOUT}")
    reader = csv.reader(io.StringIO("".join(lines[first:])))
    header_line = first + 1
    try:
        header = [cell.strip() for cell in next(reader)]
    except csv.Error as exc:
        raise DatasetError(path, "header", f"not CSV ({exc})", line=header_line) from None
    lead: dict[str, int] = {}
    columns: dict[str, list[tuple[int, str, str]]] = {"state": [], "action": []}
    for i, cell in enumerate(header):
        if cell in ("episode", "step", "action_sequence_id"):
            if cell in lead:
                raise DatasetError(path, "header", f"column {cell!r} given twice", line=header_line)
            lead[cell] = i
            continue
        parsed = _parse_column(cell)
        if parsed is None:
            raise DatasetError(
                path,
                "header",
                f"column {i + 1} {cell!r} is none of episode, step, action_sequence_id, "
                f"state.<name>, action.<name>; {_CSV_LAYOUT}",
                line=header_line,
            )
        role, name, unit = parsed
        columns[role].append((i, name, unit))
    for role in ("state", "action"):
        if len(columns[role]) > MAX_DIMENSION:
            raise DatasetError(
                path,
                "header",
                f"{len(columns[role]):,} {role} columns; casml takes at most {MAX_DIMENSION:,} "
                f"{role} dimensions",
                line=header_line,
            )
    for required in ("episode", "step"):
        if required not in lead:
            raise DatasetError(
                path, "header", f"no column {required!r}; {_CSV_LAYOUT}", line=header_line
            )
    for role in ("state", "action"):
        if not columns[role]:
            raise DatasetError(
                path, "header", f"no {role} column ({role}.<name>); {_CSV_LAYOUT}", line=header_line
            )
    state_cols = [c[0] for c in columns["state"]]
    action_cols = [c[0] for c in columns["action"]]
    ds, da = len(state_cols), len(action_cols)
    kwargs: dict[str, Any] = {
        "state_names": tuple(c[1] for c in columns["state"]),
        "state_units": tuple(c[2] for c in columns["state"]),
        "action_names": tuple(c[1] for c in columns["action"]),
        "action_units": tuple(c[2] for c in columns["action"]),
    }
    if "action_is_displacement" in meta:
        kwargs["action_is_displacement"] = meta["action_is_displacement"]
    for key, dim in zip(BOUND_FIELDS, (ds, ds, da, da), strict=True):
        if key in meta:
            bounds, line = meta[key]
            if len(bounds) != dim:
                raise DatasetError(path, key, f"{len(bounds)} numbers for {dim} columns", line=line)
            kwargs[key] = bounds
    metadata = space_info(path, ds, da, kwargs, header_line)
    names = {i: cell for i, cell in enumerate(header)}

    def number(cell: str, line: int, col: int, integer: bool = False) -> float:
        text = cell.strip()
        try:
            value = float(text)
        except ValueError:
            what = "an integer" if integer else "a number"
            raise DatasetError(path, names[col], f"{cell!r} is not {what}", line=line) from None
        if integer and (not math.isfinite(value) or value != int(value)):
            raise DatasetError(path, names[col], f"{cell!r} is not an integer", line=line)
        if not math.isfinite(value):
            raise DatasetError(path, names[col], f"{cell!r}: values must be finite", line=line)
        if abs(value) > MAX_MAGNITUDE:
            raise DatasetError(
                path,
                names[col],
                f"{cell!r}: casml takes magnitudes up to {MAX_MAGNITUDE:g} (squared distances "
                "would overflow); rescale the data",
                line=line,
            )
        return value

    episodes: list[Trajectory] = []
    groups: list[int] = []
    seen: set[int] = set()
    current: int | None = None
    rows: list[list[float]] = []
    acts: list[list[float]] = []
    start_line = 0
    ended = False  # the current episode's last row (no actions) was read
    group: int | None = None
    row_lines: list[int] = []

    def close(line: int) -> None:
        if not acts:
            raise DatasetError(
                path,
                "step",
                f"episode {current} has one state and no action; an episode needs at least "
                "one action",
                line=start_line,
            )
        if not ended:
            raise DatasetError(
                path,
                "action",
                f"the last row of episode {current} has actions; the last state of an episode "
                "has none (leave its action cells empty)",
                line=line,
            )
        states = np.array(rows, dtype=np.float64)
        check_bounds(path, states, np.array([0]), metadata, episode=current, lines=row_lines)
        episodes.append(Trajectory(states, np.array(acts, dtype=np.float64)))
        groups.append(group if group is not None else 0)

    last_line = header_line
    width = len(header)
    try:
        for cells in reader:
            line = header_line + reader.line_num - 1
            if not cells or all(not c.strip() for c in cells):
                continue
            if len(cells) != width:
                raise DatasetError(
                    path,
                    "row",
                    f"{len(cells)} cells, the header has {width} columns; {_CSV_LAYOUT}",
                    line=line,
                )
            episode = int(number(cells[lead["episode"]], line, lead["episode"], integer=True))
            step = int(number(cells[lead["step"]], line, lead["step"], integer=True))
            gid = None
            if "action_sequence_id" in lead:
                col = lead["action_sequence_id"]
                gid = int(number(cells[col], line, col, integer=True))
            if episode != current:
                if current is not None:
                    close(last_line)
                if episode in seen:
                    raise DatasetError(
                        path,
                        "episode",
                        f"episode {episode} appears again after episode {current}; the rows "
                        "of an episode must be consecutive",
                        line=line,
                    )
                seen.add(episode)
                current, rows, acts, row_lines, start_line = episode, [], [], [], line
                ended, group = False, gid
                if step != 0:
                    raise DatasetError(
                        path, "step", f"episode {episode} starts at step {step}, not 0", line=line
                    )
            else:
                if ended:
                    raise DatasetError(
                        path,
                        "action",
                        f"episode {episode} goes on after a row without actions (line "
                        f"{last_line}); only its last state has no action",
                        line=last_line,
                    )
                if step != len(rows):
                    raise DatasetError(
                        path,
                        "step",
                        f"step {step} follows step {len(rows) - 1} in episode {episode}; steps "
                        "count 0, 1, 2, ...",
                        line=line,
                    )
                if gid != group:
                    raise DatasetError(
                        path,
                        "action_sequence_id",
                        f"{gid} in episode {episode}, whose first row has {group}; one episode "
                        "follows one action sequence",
                        line=line,
                    )
            rows.append([number(cells[c], line, c) for c in state_cols])
            row_lines.append(line)
            blank = [not cells[c].strip() for c in action_cols]
            if all(blank):
                ended = True
            elif any(blank):
                col = action_cols[blank.index(True)]
                raise DatasetError(
                    path,
                    names[col],
                    "empty, while other action cells of the row are not; leave every action "
                    "cell empty on the last row of an episode only",
                    line=line,
                )
            else:
                acts.append([number(cells[c], line, c) for c in action_cols])
            last_line = line
    except csv.Error as exc:
        raise DatasetError(
            path, "row", f"not CSV ({exc})", line=header_line + reader.line_num - 1
        ) from None
    if current is None:
        raise DatasetError(path, "row", "no data row after the header", line=header_line)
    close(last_line)
    return Dataset(
        episodes,
        metadata,
        groups=groups if "action_sequence_id" in lead else None,
        step_seconds=meta.get("step_seconds"),
        name=str(path),
    )
