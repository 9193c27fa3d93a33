"""``casml fit``: learn a model from a data set, a Minari dataset or a run config, and save it."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from casml.runs.cli.common import EXIT_OK, InputError, _log, _manager

_RUN_CONFIG_SUFFIXES = (".yaml", ".yml")


def _is_model_file(path: Path) -> bool:
    """Whether ``path`` is a ``.npz`` holding a saved model (a ``header`` array)."""
    if path.suffix.lower() != ".npz" or not path.is_file():
        return False
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
    except (zipfile.BadZipFile, OSError):
        return False
    return bool({"header.npy", "model.header.npy"} & names)


def _model_section_file(path: str, overrides: Sequence[str], manager: Any) -> tuple[dict, Any]:
    """The validated ``model`` section (a dict) and ``seed`` of a MODEL.yaml file.

    A run config serves too: its other sections are ignored.
    """
    from pydantic import ValidationError, create_model

    from casml.errors import ConfigError, ConfigIssue
    from casml.schemas.issues import issues_from_error
    from casml.schemas.loading import apply_overrides, read_yaml
    from casml.schemas.run import build_run_config
    from casml.schemas.sections import Section

    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ConfigError([ConfigIssue("", f"cannot read {path}: {reason}")], source=path) from None
    data, lines = read_yaml(text, path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            [ConfigIssue("", f"expected a mapping with a 'model' section, got {data!r}", 1)],
            source=path,
        )
    if overrides:
        data, _ = apply_overrides(data, list(overrides))
    run_config = build_run_config(manager)
    ignored = sorted(k for k in data if k in run_config.model_fields and k not in ("model", "seed"))
    if ignored:
        _log.info(
            "%s: casml fit reads its model and seed only (ignored: %s)", path, ", ".join(ignored)
        )
    data = {k: v for k, v in data.items() if k not in ignored}
    fields = run_config.model_fields
    model_field: Any = (fields["model"].annotation, fields["model"])
    root = create_model("ModelFile", __base__=Section, model=model_field, seed=(int | None, None))
    try:
        validated = root.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(issues_from_error(exc, root, lines=lines), source=path) from None
    return validated.model.model_dump(), validated.seed  # type: ignore[attr-defined]


def _fit_run_config(
    args: argparse.Namespace, manager: Any
) -> tuple[list[Any], dict[str, Any], tuple[dict[str, Any], int], dict[str, Any]]:
    """Sample a run config's training data as its first unit does; its model section and seed."""
    from casml.errors import ConfigError, ConfigIssue
    from casml.experiments.base import backend_from_section
    from casml.experiments.paper import space_of
    from casml.schemas.loading import load_config

    overrides = [] if args.config is not None else args.overrides
    config = load_config(args.data, overrides, plugin_manager=manager)
    resolved = config.model_dump(mode="json")
    registry = manager.registry
    kind_name = resolved["experiment"]["kind"]
    kind = registry.load("experiment", kind_name, "experiment.kind")()
    samples = callable(getattr(kind, "sample", None)) and callable(
        getattr(kind, "model_seeds", None)
    )
    if not samples or "backend" not in kind.sections:
        raise ConfigError(
            [
                ConfigIssue(
                    "experiment.kind",
                    f"casml fit learns from a run config whose experiment samples a backend "
                    f"(approximation, radius_sweep, generalization); {kind_name!r} does not"
                    + (
                        f": give its data set instead (casml fit {resolved['experiment']['data']}"
                        f" --config {args.data})"
                        if kind_name == "dataset"
                        else ""
                    ),
                )
            ],
            source=args.data,
        )
    unit = kind.plan(resolved, registry)[0]
    _log.info("sampling the training data of unit %s of %s", unit.id, args.data)
    from threadpoolctl import threadpool_limits

    backend = backend_from_section(unit.sections["backend"], registry)
    try:
        space = space_of(backend)
        with threadpool_limits(limits=1):
            _, sampled, _, _ = kind.sample(unit, backend)
    finally:
        backend.close()
    random_state, _ = kind.model_seeds(unit)
    info = {
        "source": "run config",
        "data": str(args.data),
        "experiment": kind_name,
        "unit": unit.id,
        "backend": unit.sections["backend"],
        "n_episodes": len(sampled),
    }
    return sampled, space, (unit.sections["model"], random_state), info


def warn_self_prediction(model: Any, label: str) -> None:
    """Warn on stderr when a CASML model predicts under 90 % of its own cases.

    Parameters
    ----------
    model : casml.TransitionModel
        A fitted model (other models than CASML are left alone).
    label : str
        The file the message names.
    """
    from casml.learner.diagnostics import SELF_PREDICTION_WARN, advice, self_prediction

    if not hasattr(model, "retrieval_"):
        return
    fraction = self_prediction(model)
    if fraction is not None and fraction < SELF_PREDICTION_WARN:
        print(
            f"warning: {label}: the model predicts only {fraction:.1%} of its own cases "
            f"(each left out; below {SELF_PREDICTION_WARN:.0%}), so most queries will fail: "
            f"{advice(model)}",
            file=sys.stderr,
        )


def _cmd_fit(args: argparse.Namespace) -> int:
    import time

    from casml.errors import ConfigError, ConfigIssue

    manager = _manager(args)
    registry = manager.registry
    t0 = time.perf_counter()
    is_run_config = Path(args.data).suffix.lower() in _RUN_CONFIG_SUFFIXES
    episodes: list[Any]
    space: dict[str, Any]
    if is_run_config:
        episodes, space, (section, random_state), info = _fit_run_config(args, manager)
    else:
        from casml import datasets

        try:
            data = datasets.load(args.data, minari_root=args.minari_root)
        except (datasets.DatasetError, FileNotFoundError) as exc:
            raise InputError(str(exc)) from None
        episodes = list(data.episodes)
        space = {**data.metadata.to_dict(), "step_seconds": data.step_seconds}
        section, random_state = {"name": "casml"}, 0
        info = {
            "source": "data set",
            "data": str(args.data),
            "digest": data.digest(),
            "n_episodes": len(episodes),
        }
    if args.config is not None:
        section, seed = _model_section_file(args.config, args.overrides, manager)
        if seed is not None:
            random_state = seed
    elif args.overrides and not is_run_config:
        raise ConfigError(
            [ConfigIssue("--set", "needs --config MODEL.yaml (the file it overrides)")],
            source="the command line",
        )
    if args.seed is not None:
        random_state = args.seed
    from casml.experiments.base import build_model
    from casml.learner.model_file import save_model

    name = section.get("name", "casml")
    model = build_model(section, registry, random_state=int(random_state))
    if not callable(getattr(model, "get_state", None)):
        raise ConfigError(
            [
                ConfigIssue(
                    "model.name",
                    f"the model {name!r} cannot be saved to a file (its class "
                    f"{type(model).__name__} has no get_state); casml fit needs one that can",
                )
            ],
            source=args.config or args.data,
        )
    if is_run_config:  # as the unit learns: one BLAS thread, so the bits are the unit's
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            model.fit(episodes)
    else:
        model.fit(episodes)
    learned = time.perf_counter() - t0
    warn_self_prediction(model, str(args.out))
    # no timing in the file: the same data and config write the same bytes
    info = {**info, "model": section, "random_state": int(random_state)}
    out = save_model(model, args.out, name=name, metadata=space, info=info)
    if not args.quiet:
        n_cases = len(model.case_base_) if hasattr(model, "case_base_") else None
        learned_from = (
            f"{int(model.n_observations_):,} experiences in "
            if hasattr(model, "n_observations_")
            else ""
        )
        cases = f"{n_cases:,} cases from " if n_cases is not None else ""
        print(
            f"{out}: {cases}{learned_from}{len(episodes):,} episodes "
            f"({model.state_dim_}-D states, {model.action_dim_}-D actions), learned in "
            f"{learned:.1f} s"
        )
    return EXIT_OK
