"""``casml inspect``: describe a saved model or a data set, as text or JSON."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from casml.runs.cli.common import EXIT_OK, InputError
from casml.runs.cli.fit import _is_model_file
from casml.runs.cli.sample import _space_of_header


def _bounds_lines(names: Sequence[str], units: Sequence[str], low: Any, high: Any) -> list[str]:
    width = max(len(n) for n in names)
    lines = []
    for name, unit, lo, hi in zip(names, units, low, high, strict=True):
        unit = f" {unit}" if unit else ""
        lines.append(f"    {name:<{width}}  {lo:.6g} .. {hi:.6g}{unit}")
    return lines


def _describe_model(path: str, header: dict[str, Any]) -> dict[str, Any]:
    """What ``casml inspect`` reports of a saved model, as JSON-able data."""
    from casml.utils.npz import NpzReader

    space = _space_of_header(header)
    state = header.get("state") or {}
    report: dict[str, Any] = {
        "file": path,
        "kind": "model",
        "model": header["model"],
        "format_version": header["format_version"],
        "casml_version": header.get("casml_version"),
        "state_dim": header["state_dim"],
        "action_dim": header["action_dim"],
        "metadata": header.get("metadata"),
        "step_seconds": header.get("step_seconds"),
        "info": header.get("info") or {},
    }
    if header["model"] != "casml":
        report["state"] = state
        return report
    params = state.get("params", {})
    scoring = (state.get("strategies") or {}).get("scoring") or {}
    scale: Any = None
    if "state_scale" in header["arrays"]:
        prefix = "model." if not _npz_has(path, "header") else ""
        with NpzReader(path) as npz:
            scale = npz.read(prefix + "state_scale", shape=(header["state_dim"],)).tolist()
    report.update(
        {
            "n_cases": state.get("n_cases"),
            "n_observations": state.get("n_observations"),
            "n_episodes": state.get("n_episodes"),
            "strategies": {
                k: params.get(k)
                for k in ("retrieval", "reuse", "retention", "scoring", "revision")
                if k != "revision" or k in params  # a model without revision: no key
            },
            "random_state": params.get("random_state"),
            "brute_force_threshold": params.get("brute_force_threshold"),
            "hmm_states": scoring.get("n_components"),
            "state_scale": scale,
            "state_scale_pending": state.get("state_scale_pending"),
            "data_bounds": state.get("data_bounds"),
            "names": {
                "state": list(space.state_names),
                "state_units": list(space.state_units),
                "action": list(space.action_names),
                "action_units": list(space.action_units),
            },
        }
    )
    return report


def _npz_has(path: str, name: str) -> bool:
    import zipfile

    with zipfile.ZipFile(path) as archive:
        return f"{name}.npy" in archive.namelist()


def _print_model(report: dict[str, Any], out: TextIO) -> None:
    def dims(what: str, names: Sequence[str], units: Sequence[str]) -> str:
        parts = [f"{n} [{u}]" if u else n for n, u in zip(names, units, strict=True)]
        return f"  {what:<8} {len(names)}-D: {', '.join(parts)}"

    print(
        f"{report['file']}: {report['model']} model (format {report['format_version']}, "
        f"written by casml {report['casml_version']})",
        file=out,
    )
    meta = report.get("metadata") or {}
    if "names" in report:
        names = report["names"]
        print(dims("states", names["state"], names["state_units"]), file=out)
        displacement = " (displacements)" if meta.get("action_is_displacement") else ""
        print(dims("actions", names["action"], names["action_units"]) + displacement, file=out)
    else:
        print(f"  states   {report['state_dim']}-D\n  actions  {report['action_dim']}-D", file=out)
    if report.get("step_seconds"):
        print(f"  step     {report['step_seconds']:g} s", file=out)
    if report["model"] != "casml":
        print(f"  state    {json.dumps(report['state'])[:200]}", file=out)
        return
    n_cases, n_obs = report["n_cases"], report["n_observations"]
    share = f" ({n_cases / n_obs:.1%})" if n_obs else ""
    print(
        f"  cases    {n_cases:,} of {n_obs:,} experiences{share}, "
        f"{report['n_episodes']:,} episodes (their first states: the initial states)",
        file=out,
    )
    for kind, config in report["strategies"].items():
        config = dict(config or {})
        name = config.pop("name", "?")
        params = ", ".join(f"{k}={v!r}" for k, v in config.items())
        extra = (
            f"; {report['hmm_states']} HMM states fitted"
            if kind == "scoring" and report["hmm_states"]
            else ""
        )
        print(f"  {kind:<10} {name} ({params}){extra}", file=out)
    print(f"  random_state {report['random_state']}", file=out)
    if report["state_scale"] is not None:
        status = "provisional until the first query" if report["state_scale_pending"] else "fixed"
        values = ", ".join(f"{v:.6g}" for v in report["state_scale"])
        print(f"  state scale  {values} ({status})", file=out)
    bounds = report.get("data_bounds") or {}
    names = report["names"]
    if bounds.get("state_low") is not None:
        print("  data bounds (observed states)", file=out)
        for line in _bounds_lines(
            names["state"], names["state_units"], bounds["state_low"], bounds["state_high"]
        ):
            print(line, file=out)
    if bounds.get("action_low") is not None:
        print("  data bounds (case actions)", file=out)
        for line in _bounds_lines(
            names["action"], names["action_units"], bounds["action_low"], bounds["action_high"]
        ):
            print(line, file=out)
    info = report.get("info") or {}
    if info.get("data"):
        print(f"  learned from {info.get('source', 'data')} {info['data']}", file=out)


def _describe_dataset(path: str, data: Any) -> dict[str, Any]:
    import numpy as np

    meta = data.metadata
    states = np.concatenate([e.states for e in data.episodes])
    actions = np.concatenate([e.actions for e in data.episodes])
    lengths = data.lengths
    return {
        "file": path,
        "kind": "dataset",
        "n_episodes": len(data),
        "n_steps": int(lengths.sum()),
        "episode_lengths": {
            "min": int(lengths.min()),
            "mean": float(lengths.mean()),
            "max": int(lengths.max()),
        },
        "n_action_sequences": None if data.groups is None else len(set(data.groups.tolist())),
        "state_dim": meta.state_dim,
        "action_dim": meta.action_dim,
        "metadata": {
            k: [None if isinstance(x, float) and not np.isfinite(x) else x for x in v]
            if isinstance(v, list)
            else v
            for k, v in meta.to_dict().items()
        },
        "step_seconds": data.step_seconds,
        "data_bounds": {
            "state_low": states.min(axis=0).tolist(),
            "state_high": states.max(axis=0).tolist(),
            "action_low": actions.min(axis=0).tolist(),
            "action_high": actions.max(axis=0).tolist(),
        },
    }


def _print_dataset(report: dict[str, Any], out: TextIO) -> None:
    meta, lengths = report["metadata"], report["episode_lengths"]
    sequences = report["n_action_sequences"]
    spread = (
        f"{lengths['min']}"
        if lengths["min"] == lengths["max"]
        else f"{lengths['min']} to {lengths['max']}"
    )
    grouped = ""
    if sequences is not None:
        grouped = f"; {sequences} action sequence{'' if sequences == 1 else 's'}"
    print(
        f"{report['file']}: data set of {report['n_episodes']:,} episodes, "
        f"{report['n_steps']:,} steps (episodes of {spread} steps{grouped})",
        file=out,
    )
    for what, key in (("states", "state"), ("actions", "action")):
        names, units = meta[f"{key}_names"], meta[f"{key}_units"]
        parts = [f"{n} [{u}]" if u else n for n, u in zip(names, units, strict=True)]
        extra = " (displacements)" if key == "action" and meta["action_is_displacement"] else ""
        print(f"  {what:<8} {len(names)}-D: {', '.join(parts)}{extra}", file=out)
    if report.get("step_seconds"):
        print(f"  step     {report['step_seconds']:g} s", file=out)
    bounds = report["data_bounds"]
    for key in ("state", "action"):
        print(f"  data bounds ({key}s)", file=out)
        for line in _bounds_lines(
            meta[f"{key}_names"],
            meta[f"{key}_units"],
            bounds[f"{key}_low"],
            bounds[f"{key}_high"],
        ):
            print(line, file=out)


def _cmd_inspect(args: argparse.Namespace) -> int:
    from casml.errors import ModelFileError
    from casml.learner.model_file import read_header

    path = Path(args.file)
    if _is_model_file(path):
        try:
            header = read_header(path)
        except ModelFileError as exc:
            raise InputError(str(exc)) from None
        report = _describe_model(str(path), header)
        printer = _print_model
        if header.get("model") == "casml":
            from casml.learner.model_file import load_model
            from casml.runs.cli.fit import warn_self_prediction

            warn_self_prediction(load_model(path), str(path))
    else:
        from casml import datasets

        try:
            data = datasets.load(path)
        except (datasets.DatasetError, FileNotFoundError) as exc:
            if path.suffix.lower() == ".npz" and path.is_file():
                raise InputError(f"{exc} (nor is it a saved model: no 'header' array)") from None
            raise InputError(str(exc)) from None
        report = _describe_dataset(str(path), data)
        printer = _print_dataset
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        printer(report, sys.stdout)
    return EXIT_OK
