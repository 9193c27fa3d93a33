"""``casml sample``: roll a saved model out under an action sequence, N times."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from casml.runs.cli.common import EXIT_OK, InputError, _log, _manager


def _read_model(path: str, manager: Any) -> tuple[Any, dict]:
    from casml.errors import ModelFileError
    from casml.learner.model_file import load_model, read_header

    try:
        header = read_header(path)
        return load_model(path, registry=manager.registry), header
    except (ModelFileError, FileNotFoundError) as exc:
        raise InputError(str(exc)) from None


def _space_of_header(header: Mapping[str, Any]) -> Any:
    from casml.learner.protocols import SpaceInfo

    data = header.get("metadata")
    if not isinstance(data, dict):
        return SpaceInfo(header["state_dim"], header["action_dim"])
    return SpaceInfo.from_dict(data)


def _target(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    """``--out`` as :func:`casml.datasets.save` names it, and the writer's options."""
    out, fmt = str(args.out), args.format
    prefix = out.partition(":")[0] if out.startswith(("lerobot:", "minari:")) else None
    if fmt in ("lerobot", "minari") and prefix is None:
        out, prefix = f"{fmt}:{out}", fmt
    elif fmt is not None and fmt != (prefix or out.rpartition(".")[2].lower()):
        raise InputError(f"--out {args.out} is not a {fmt} target (--format {fmt})")
    options: dict[str, Any] = {}
    if args.fps is not None:
        if prefix != "lerobot":
            raise InputError("--fps is for a LeRobot dataset (--out lerobot:<folder>)")
        options["fps"] = args.fps
    if args.minari_root is not None:
        if prefix != "minari":
            raise InputError("--minari-root is for a Minari dataset (--out minari:<id>)")
        options["minari_root"] = args.minari_root
    return out, options


def _cmd_sample(args: argparse.Namespace) -> int:
    import numpy as np

    from casml.learner.approximate import approximate_many
    from casml.policies.files import load_actions

    if args.n < 1:
        raise InputError(f"-n must be >= 1, got {args.n}")
    manager = _manager(args)
    model, header = _read_model(args.model, manager)
    space = _space_of_header(header)
    names = space.action_names if isinstance(header.get("metadata"), dict) else None
    try:
        actions = load_actions(args.actions, action_names=names)
    except (ValueError, FileNotFoundError) as exc:
        raise InputError(f"--actions: {exc}") from None
    if actions.shape[1] != model.action_dim_:
        raise InputError(
            f"--actions: {args.actions} holds {actions.shape[1]}-D actions; the model's are "
            f"{model.action_dim_}-D"
        )
    batch = approximate_many(model, actions, args.n, np.random.default_rng(args.seed))
    complete = batch.trajectories(actions)
    failed = batch.failed_at[batch.failed_at >= 0]
    if not complete:
        from casml.errors import NoPrediction

        steps = ", ".join(str(int(s)) for s in np.unique(failed)[:10])
        raise NoPrediction(
            f"none of the {args.n} approximations of {args.actions} completed: each met a state "
            f"and action with no similar case (at steps {steps}); nothing written"
        )
    from casml import datasets

    states = np.concatenate([t.states for t in complete])
    low, high = space.state_bounds
    if ((states < low) | (states > high)).any():
        _log.warning(
            "the samples leave the model's declared state bounds; %s is written without them",
            args.out,
        )
        space = type(space)(**{**space.to_dict(), "state_low": (), "state_high": ()})
    target, options = _target(args)
    try:
        out = datasets.save(
            target,
            complete,
            space,
            groups=np.zeros(len(complete), dtype=np.int64),
            step_seconds=header.get("step_seconds"),
            **options,
        )
    except (ValueError, ImportError) as exc:
        raise InputError(f"--out: {exc}") from None
    if not args.quiet:
        print(
            f"{out}: {len(complete)} of {args.n} approximations of {len(actions)} steps "
            f"complete ({len(failed)} failed: no similar case)"
        )
    return EXIT_OK
