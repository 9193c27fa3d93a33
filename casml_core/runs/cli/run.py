"""``casml run``, ``validate``, ``examples``, ``schema`` and ``plot``: a run config's commands."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, TextIO

from casml.runs.cli.common import EXIT_FAILED, EXIT_OK, InputError, _manager


def _config_file(args: argparse.Namespace) -> str | Path:
    """CONFIG or the shipped example ``--example NAME``: exactly one of them."""
    if (args.config is None) == (args.example is None):
        raise InputError(
            "give a CONFIG file or --example NAME, one of them (casml examples lists the examples)"
        )
    if args.config is not None:
        return str(args.config)
    from casml.runs.examples import example_config

    try:
        return example_config(args.example)
    except ValueError as exc:
        raise InputError(f"--example: {exc}") from None


def _cmd_run(args: argparse.Namespace) -> int:
    from casml.errors import ConfigError, ConfigIssue
    from casml.schemas.loading import load_config
    from casml.schemas.run import output_problem

    manager = _manager(args)
    config = load_config(_config_file(args), args.overrides, plugin_manager=manager)
    output_dir = None
    if args.out is not None:
        output_dir = Path(args.out)
        problem = output_problem(output_dir)
        if problem is not None:
            raise ConfigError(
                [ConfigIssue("output", f"--out {args.out}: {problem[1]}")],
                source="the command line",
            )
    from casml.runs.runner import run

    result = run(
        config,
        output_dir=output_dir,
        quiet=args.quiet,
        plugin_manager=manager,
        overwrite=args.overwrite,
    )
    if not args.no_summary:
        _print_result(result, sys.stdout)
    reason = _nothing_complete(result)
    if reason is not None:
        print(f"casml run: {reason}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _nothing_complete(result: Any) -> str | None:
    """Why a run measured nothing (no unit completed), or None when one did."""
    if not result.n_units or result.n_incomplete < result.n_units:
        return None
    return (
        f"no unit completed, so there are no metrics: each of the {result.n_units} "
        f"units used up its attempts ({result.failures} failed attempts in all), each one "
        "stopped by casml.NoPrediction, a state the model found no case near (the steps "
        f"are the units' failure_steps in {result.output_dir / 'units'}). Widen the "
        "retrieval (a larger model.retrieval.radius, or knn retrieval), train on more "
        "data, or raise experiment.max_attempts."
    )


def _print_result(result: Any, out: TextIO) -> None:
    print(f"results in {result.output_dir}", file=out)
    units = set((result.space or {}).get("state_units") or ())
    if units == {"m"}:  # the Nao arm: millimetres read best
        scale, unit = 1000.0, " mm"
    else:  # mixed or unknown units: the state's own, named where they agree
        scale, unit = 1.0, (f" {units.pop()}" if len(units) == 1 else "")
    groups = result.groups or {}
    if len(groups) > 1:  # a sweep or a comparison: one summary per radius or model
        for label, group in groups.items():
            print(f"  {label}  ({_counts(group)})", file=out)
            _print_metrics(group.get("metrics") or {}, scale, unit, "    ", out)
        print(f"  all groups  ({_counts(_run_counts(result))})", file=out)
    else:
        _print_metrics(result.metrics or {}, scale, unit, "  ", out)
        print(f"  units  {_counts(_run_counts(result))}", file=out)


def _run_counts(result: Any) -> dict[str, int]:
    return {
        "n_units": result.n_units,
        "n_incomplete": result.n_incomplete,
        "failures": result.failures,
    }


def _counts(group: dict[str, Any]) -> str:
    """``n = 50 units, 50 complete; 77 failed attempts, retried`` for a summary."""
    n = int(group.get("n_units", 0))
    complete = n - int(group.get("n_incomplete", 0))
    failures = int(group.get("failures", 0))
    retried = f"; {failures} failed attempt{'s' * (failures != 1)}, retried" if failures else ""
    return f"n = {n} unit{'s' * (n != 1)}, {complete} complete{retried}"


def _print_metrics(
    metrics: dict[str, dict[str, float | None]], scale: float, unit: str, indent: str, out: TextIO
) -> None:
    # fractions (coverage, the share of held-out transitions predicted) have no unit
    from casml.metrics.scores import FRACTION_METRICS as fractions

    width = max((len(name) for name in metrics), default=9)
    for name, summary in metrics.items():
        mean, std = summary.get("mean"), summary.get("std")
        if mean is None or std is None:
            print(f"{indent}{name:<{width}} no complete approximation", file=out)
        elif name in fractions:
            print(f"{indent}{name:<{width}} {mean:9.3f}  (std {std:.3f})", file=out)
        else:
            print(
                f"{indent}{name:<{width}} {mean * scale:9.3f}{unit}  (std {std * scale:.3f}{unit})",
                file=out,
            )


def _cmd_validate(args: argparse.Namespace) -> int:
    from casml.schemas.loading import load_config

    source = _config_file(args)
    config = load_config(source, args.overrides, plugin_manager=_manager(args))
    if args.show:
        import yaml

        print(yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False), end="")
    elif not args.quiet:
        model = config.model
        # the strategies of a model (sections with a name); a model's scalars are not named
        values = [getattr(model, k) for k in type(model).model_fields if k != "name"]
        parts = [v.name for v in values if isinstance(getattr(v, "name", None), str)]
        described = model.name + (f" ({', '.join(parts)})" if parts else "")
        where = f" on {config.backend.name}" if config.backend is not None else ""
        print(
            f"{args.config or args.example}: valid ({config.experiment.kind} experiment{where}; "
            f"model {described}; output {config.output})"
        )
    return EXIT_OK


def _cmd_examples(args: argparse.Namespace) -> int:
    from casml.runs.examples import example_description, examples

    found = examples()
    width = max(map(len, found), default=0)
    for name, path in found.items():
        about = example_description(path, width=max(40, 100 - width))
        line = f"{name:<{width}}  {about}".rstrip()
        print(f"{line}\n{'':<{width}}  {path}" if args.paths else line)
    return EXIT_OK


def _cmd_schema(args: argparse.Namespace) -> int:
    from casml.schemas.export import json_schema

    print(json.dumps(json_schema(_manager(args)), indent=args.indent))
    return EXIT_OK


def _cmd_plot(args: argparse.Namespace) -> int:
    from casml.runs.runner import NotARunFolder, replot

    try:
        paths = replot(args.run_dir, formats=args.formats, plugin_manager=_manager(args))
    except NotARunFolder as exc:
        raise InputError(str(exc)) from None
    if not args.quiet:
        for path in paths:
            print(path)
    return EXIT_OK
