"""The built-in Rerun sink: a run as a ``.rrd`` recording (no viewer needed).

The runner registers a :class:`RerunSink` on the plugin manager only when
``logging.rerun.enabled`` is true (pytest's ``StepwisePlugin`` pattern), and
removes it at the end of the run.  Its hooks write, with the Rerun SDK
(imported lazily, when the run starts):

===========================================  ==========================================
entity path                                  content
===========================================  ==========================================
``config``                                   the resolved run config (YAML), static
``units/<unit>/sampled``                     the simulator's trajectories, 3-D line strips
``units/<unit>/reference``                   simulator samples of an unseen policy
``units/<unit>/approximated``                the model's trajectory, one line strip
``units/<unit>/approximated/state``          its state at each step (timeline ``step``)
``units/<unit>/candidates``                  the candidate successors at each step,
                                             points whose radius grows with probability
``units/<unit>/failures``                    states where an attempt found no candidate
``units/<unit>/record``                      the unit's record (JSON)
``stats/n_cases``, ``stats/failures``        per-unit time series (timeline ``unit``)
``metrics/<metric>``                         per-unit metric time series, metres
``summary``                                  the run's metrics table (markdown)
===========================================  ==========================================

Timeline ``unit`` is the unit's index in the run's plan (not the order units
happen to finish in), so one seed gives one recording whatever the executor.
Positions are metres in the Nao's torso frame.

Replay with ``rerun recording.rrd``; stream to a running viewer instead by
setting ``logging.rerun.connect`` (e.g. ``rerun+http://127.0.0.1:9876/proxy``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casml.plugins.hookspecs import hookimpl

__all__ = ["RerunSink"]

_COLORS = {
    "sampled": (31, 119, 180, 110),
    "reference": (148, 103, 189, 110),
    "approximated": (214, 39, 40, 255),
    "candidates": (255, 127, 14, 200),
    "failures": (0, 0, 0, 255),
}
_MIN_RADIUS = 0.0002  # m, a candidate of probability 0
_RADIUS_PER_PROB = 0.0018  # m added per unit of probability


class RerunSink:
    """Observer plugin writing the run to a Rerun recording.

    Parameters
    ----------
    path : pathlib.Path
        The ``.rrd`` file to write.
    connect : str, optional
        gRPC URL of a running viewer to stream to as well.
    application_id : str, default="casml"
        The Rerun application id, which groups recordings in the viewer.

    Attributes
    ----------
    recording : rerun.RecordingStream or None
        The open stream, between run start and run end.
    """

    def __init__(
        self, path: Path, *, connect: str | None = None, application_id: str = "casml"
    ) -> None:
        self.path = Path(path)
        self.connect = connect
        self.application_id = application_id
        self.recording: Any = None
        self._index: dict[str, int] = {}
        self._pending: dict[str, dict[str, list]] = {}

    # ------------------------------------------------------------------ helpers
    def _rr(self) -> Any:
        import rerun as rr

        return rr

    def _entity(self, unit: str, *parts: str) -> str:
        return "/".join(["units", unit, *parts])

    def _at_unit(self, unit: str) -> None:
        self.recording.set_time("unit", sequence=self._index.get(unit, 0))

    def close(self) -> None:
        """Flush and close the recording; idempotent."""
        if self.recording is not None:
            self.recording.flush()
            self.recording.disconnect()
            self.recording = None

    # ------------------------------------------------------------------ hooks
    @hookimpl
    def casml_run_start(self, config: Any, output_dir: Path, units: list[str]) -> None:
        """Open the recording and log the config.

        Any recording still open is closed first, so a sink reused for a
        second run starts a fresh stream.  See
        :func:`casml.plugins.hookspecs.casml_run_start`.

        Parameters
        ----------
        config : casml.schemas.RunConfig or dict
            The validated run configuration, logged as YAML under ``config``
            (a pydantic model is dumped in JSON mode first).
        output_dir : pathlib.Path
            The run's output folder (the recording's path is fixed at
            construction, so it is not used here).
        units : list of str
            The run's work units in plan order; a unit's position is its time
            on the ``unit`` timeline.
        """
        import yaml

        rr = self._rr()
        self.close()
        self._index = {u: i for i, u in enumerate(units)}
        self._pending = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream(self.application_id)
        rec.set_log_time_enabled(False)
        sinks: list[Any] = [rr.FileSink(str(self.path))]
        if self.connect:
            sinks.append(rr.GrpcSink(self.connect))
        rec.set_sinks(*sinks)
        self.recording = rec
        dumped = config.model_dump(mode="json") if hasattr(config, "model_dump") else config
        text = yaml.safe_dump(dumped, sort_keys=False)
        rec.log("config", rr.TextDocument(text, media_type="text/plain"), static=True)
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    @hookimpl
    def casml_trajectory(
        self,
        unit: str,
        role: str,
        index: int,
        states: NDArray,
        actions: NDArray,
        candidates: Any,
    ) -> None:
        """Buffer a sampled/reference trajectory; log an approximated one with its candidates.

        Sampled and reference trajectories are logged together when their
        unit finishes (one line-strip batch per role); an approximated one is
        logged at once, with its state at each step on the ``step`` timeline.
        Does nothing outside a run.  See
        :func:`casml.plugins.hookspecs.casml_trajectory`.

        Parameters
        ----------
        unit : str
            The work unit, the entity path ``units/<unit>/...``.
        role : {"sampled", "approximated", "reference"}
            Which kind of trajectory it is.
        index : int
            Its index among its unit's trajectories of that role (unused:
            the order of the calls keeps them apart).
        states : ndarray of shape (n_steps + 1, state_dim)
            The positions, metres in the Nao's torso frame.
        actions : ndarray of shape (n_steps, action_dim)
            The actions (not logged).
        candidates : casml.SuccessorsBatch or None
            For an approximated trajectory, the candidate successors at each
            step, logged as points whose radius grows with their probability
            (0.2 mm at probability 0, 2 mm at 1).
        """
        if self.recording is None:
            return
        if role != "approximated":
            self._pending.setdefault(unit, {}).setdefault(role, []).append(np.asarray(states))
            return
        rr = self._rr()
        self._at_unit(unit)
        states = np.asarray(states)
        base = self._entity(unit, "approximated")
        self.recording.log(base, rr.LineStrips3D([states], colors=[_COLORS["approximated"]]))
        seq = self._index.get(unit, 0)
        steps = np.arange(len(states))
        self.recording.send_columns(
            f"{base}/state",
            indexes=[
                rr.TimeColumn("unit", sequence=np.full(len(steps), seq)),
                rr.TimeColumn("step", sequence=steps),
            ],
            columns=rr.Points3D.columns(positions=states, radii=np.full(len(states), 0.001)),
        )
        if candidates is not None and len(candidates):
            counts = np.asarray(candidates.counts)
            t = np.arange(len(counts))
            radii = _MIN_RADIUS + _RADIUS_PER_PROB * np.asarray(candidates.probs, dtype=float)
            columns = rr.Points3D.columns(
                positions=np.asarray(candidates.states), radii=radii.astype(np.float32)
            ).partition(counts)
            self.recording.send_columns(
                self._entity(unit, "candidates"),
                indexes=[
                    rr.TimeColumn("unit", sequence=np.full(len(t), seq)),
                    rr.TimeColumn("step", sequence=t),
                ],
                columns=columns,
            )

    @hookimpl
    def casml_prediction_failure(self, unit: str, attempt: int, step: int, state: NDArray) -> None:
        """Buffer a failure; logged with the unit.

        The failures of a unit are logged as labelled points under
        ``units/<unit>/failures`` when it finishes.  Does nothing outside a
        run.  See :func:`casml.plugins.hookspecs.casml_prediction_failure`.

        Parameters
        ----------
        unit : str
            The work unit whose model failed.
        attempt : int
            The 0-based attempt, shown in the point's label.
        step : int
            The 0-based index of the action without a prediction, shown in the label.
        state : ndarray of shape (state_dim,)
            Where the prediction failed, metres; the point's position.
        """
        if self.recording is None:
            return
        pending = self._pending.setdefault(unit, {}).setdefault("failures", [])
        pending.append((int(attempt), int(step), np.asarray(state)))

    @hookimpl
    def casml_unit_finished(self, unit: str, record: dict[str, Any]) -> None:
        """Log the unit's buffered trajectories, its counts, metrics and record.

        Does nothing outside a run.  See
        :func:`casml.plugins.hookspecs.casml_unit_finished`.

        Parameters
        ----------
        unit : str
            The finished work unit; its buffered trajectories and failures
            are logged and dropped.
        record : dict
            The unit's JSON-able results: ``n_cases`` and ``failures`` become
            ``stats/*`` scalars, each non-None entry of ``metrics`` (metres) a
            ``metrics/<name>`` scalar, and the whole record a JSON text
            document.
        """
        if self.recording is None:
            return
        rr = self._rr()
        rec = self.recording
        self._at_unit(unit)
        pending = self._pending.pop(unit, {})
        for role in ("sampled", "reference"):
            strips = pending.get(role)
            if strips:
                rec.log(self._entity(unit, role), rr.LineStrips3D(strips, colors=[_COLORS[role]]))
        failures = pending.get("failures")
        if failures:
            rec.log(
                self._entity(unit, "failures"),
                rr.Points3D(
                    np.stack([f[2] for f in failures]),
                    radii=0.0015,
                    colors=[_COLORS["failures"]],
                    labels=[f"attempt {a}: no candidate at step {s}" for a, s, _ in failures],
                ),
            )
        rec.log("stats/n_cases", rr.Scalars(float(record.get("n_cases", 0))))
        rec.log("stats/failures", rr.Scalars(float(record.get("failures", 0))))
        for name, value in (record.get("metrics") or {}).items():
            if value is not None:
                rec.log(f"metrics/{name}", rr.Scalars(float(value)))
        text = json.dumps(record, indent=2)
        rec.log(self._entity(unit, "record"), rr.TextDocument(text, media_type="text/plain"))

    @hookimpl
    def casml_run_end(self, result: Any) -> None:
        """Log the run's summary table and close the recording.

        Does nothing outside a run.  See
        :func:`casml.plugins.hookspecs.casml_run_end`.

        Parameters
        ----------
        result : casml.RunResult
            The finished run: each group's metric means and standard
            deviations (metres, shown in millimetres) make a markdown table
            under ``summary``, followed by the failure and incomplete-unit counts.
        """
        if self.recording is None:
            return
        rr = self._rr()
        lines = ["| group | metric | mean (mm) | std (mm) |", "|---|---|---|---|"]
        for label, group in result.groups.items():
            for name, stats in group["metrics"].items():
                mean, std = stats["mean"], stats["std"]
                cell = "—" if mean is None else f"{mean * 1e3:.4f}"
                cell_std = "—" if std is None else f"{std * 1e3:.4f}"
                lines.append(f"| {label} | {name} | {cell} | {cell_std} |")
        lines.append("")
        lines.append(f"failures: {result.failures}; incomplete units: {result.n_incomplete}")
        self.recording.log(
            "summary",
            rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
            static=True,
        )
        self.close()
