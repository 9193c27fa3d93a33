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

The file is written to a hidden temporary name and moved into place when
the run ends (:meth:`RerunSink.close`), so it is always a whole recording.

Replay with ``rerun recording.rrd``.  Setting ``logging.rerun.connect``
(e.g. ``rerun+http://127.0.0.1:9876/proxy``) also streams the run to a
running viewer; the ``.rrd`` file is written all the same.  A missing or
failing viewer never fails a run: one that cannot be reached when the run
starts (a TCP connection is tried first, ``connect_timeout`` seconds) is
skipped, and one whose final flush fails or exceeds ``flush_timeout`` seconds
is given up; both emit a :class:`RerunStreamWarning` naming
``logging.rerun.connect`` and the address, and the results and the file
stand.  Only a URL that is not a Rerun gRPC URL is an error, raised at run
start.
"""

from __future__ import annotations

import json
import os
import socket
import warnings
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
from numpy.typing import NDArray

from casml.plugins.hookspecs import hookimpl
from casml.storage import TMP_MARKER

__all__ = ["RerunSink", "RerunStreamWarning"]

_COLORS = {
    "sampled": (31, 119, 180, 110),
    "reference": (148, 103, 189, 110),
    "approximated": (214, 39, 40, 255),
    "candidates": (255, 127, 14, 200),
    "failures": (0, 0, 0, 255),
}
_MIN_RADIUS = 0.0002  # m, a candidate of probability 0
_RADIUS_PER_PROB = 0.0018  # m added per unit of probability
_DEFAULT_GRPC_PORT = 9876  # what rerun uses for a rerun+http:// URL without a port


class RerunStreamWarning(UserWarning):
    """Streaming to the viewer of ``logging.rerun.connect`` failed; the ``.rrd`` file is whole."""


def _unreachable(url: str, timeout: float) -> str | None:
    """Why a TCP connection to the viewer of ``url`` failed, or None if it succeeded.

    Rerun's gRPC client retries an absent viewer for seconds at every flush
    and on shutdown; one plain connection attempt tells much sooner.  A URL
    whose port cannot be known is not probed (None).
    """
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        return None
    if port is None and parts.scheme == "rerun+http":
        port = _DEFAULT_GRPC_PORT
    if parts.hostname is None or port is None:
        return None
    try:
        with socket.create_connection((parts.hostname, port), timeout=timeout):
            return None
    except OSError as exc:
        return f"cannot connect to {parts.hostname}:{port} ({str(exc) or type(exc).__name__})"


class RerunSink:
    """Observer plugin writing the run to a Rerun recording.

    Parameters
    ----------
    path : pathlib.Path
        The ``.rrd`` file to write.
    connect : str, optional
        gRPC URL of a running viewer to stream to as well as to ``path``.
    application_id : str, default="casml"
        The Rerun application id, which groups recordings in the viewer.
    connect_timeout : float, default=2.0
        Seconds to wait, when the run starts, for a TCP connection to the
        viewer; without one the run is recorded to the file only.
    flush_timeout : float, default=10.0
        Seconds to wait, when the run ends, for the viewer to take the
        streamed data.

    Attributes
    ----------
    recording : rerun.RecordingStream or None
        The open stream, between run start and run end.
    streaming : bool
        Whether the open stream also goes to the viewer of ``connect``.

    Warns
    -----
    RerunStreamWarning
        When the viewer cannot be reached or does not take the data; the
        run and its ``.rrd`` file go on regardless.
    """

    def __init__(
        self,
        path: Path,
        *,
        connect: str | None = None,
        application_id: str = "casml",
        connect_timeout: float = 2.0,
        flush_timeout: float = 10.0,
    ) -> None:
        self.path = Path(path)
        self.connect = connect
        self.application_id = application_id
        self.connect_timeout = connect_timeout
        self.flush_timeout = flush_timeout
        self.recording: Any = None
        self.streaming = False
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

    def _warn_stream(self, message: str) -> None:
        warnings.warn(f"logging.rerun.connect: {message}", RerunStreamWarning, stacklevel=2)

    def close(self, *, publish: bool = True) -> None:
        """Flush and close the recording, then move the file into place; idempotent.

        ``publish=False`` (a run that did not end) discards the temporary
        file instead, leaving any earlier recording at ``path`` as it was.

        While streaming, the flush waits at most ``flush_timeout`` seconds
        for the viewer, and a viewer that fails is reported with a
        :class:`RerunStreamWarning`, not an exception: the file gets all the
        data either way (closing the stream flushes it).

        Parameters
        ----------
        publish : bool, default=True
            Move the recording to ``path`` (a finished run), or discard it
            (a run that failed or was interrupted).
        """
        rec, streaming = self.recording, self.streaming
        self.recording, self.streaming = None, False
        if rec is None:
            return
        if not streaming:
            rec.flush()
            rec.disconnect()
            self._publish(publish)
            return
        problems = []
        for step in (lambda: rec.flush(timeout_sec=self.flush_timeout), rec.disconnect):
            try:
                step()
            except Exception as exc:  # rerun raises RuntimeError; any is the viewer's fault
                problems.append(str(exc) or type(exc).__name__)
        self._publish(publish)
        if problems:
            self._warn_stream(
                f"streaming to the Rerun viewer at {self.connect} failed "
                f"({'; '.join(problems)}); the recording {self.path} is complete and "
                "the run's results are unaffected"
            )

    def _partial_path(self) -> Path:
        """Where the recording is written until it is complete (a hidden temporary file)."""
        return self.path.with_name(f".{self.path.name}{TMP_MARKER}{os.getpid()}")

    def _publish(self, keep: bool) -> None:
        """Move the closed recording into place (or discard it), so ``path`` is always whole.

        A run killed before this leaves the previous recording (if any) and a
        temporary file that the next run in the folder removes; resuming
        replays every finished unit, so its recording is whole again.
        """
        partial = self._partial_path()
        if not keep:
            partial.unlink(missing_ok=True)
        elif partial.exists():
            os.replace(partial, self.path)

    # ------------------------------------------------------------------ hooks
    @hookimpl
    def casml_run_start(self, config: Any, output_dir: Path, units: list[str]) -> None:
        """Open the recording (the file, and the viewer of ``connect``) and log the config.

        Any recording still open (of a run that never ended) is closed and
        discarded first, so a sink reused for a second run starts a fresh
        stream.  A viewer that does not accept a
        TCP connection within ``connect_timeout`` seconds is skipped with a
        :class:`RerunStreamWarning`; the file is written regardless.  See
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

        Raises
        ------
        ValueError
            If ``connect`` is not a Rerun gRPC URL (``rerun+http://host:port/proxy``),
            before any work is done.
        """
        import yaml

        rr = self._rr()
        self.close(publish=False)  # a run that never ended must not become the recording
        self._index = {u: i for i, u in enumerate(units)}
        self._pending = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for stale in self.path.parent.glob(f".{self.path.name}{TMP_MARKER}*"):
            stale.unlink(missing_ok=True)  # left by a killed run
        rec = rr.RecordingStream(self.application_id)
        rec.set_log_time_enabled(False)
        sinks: list[Any] = [rr.FileSink(str(self._partial_path()))]
        if self.connect:
            try:
                grpc = rr.GrpcSink(self.connect)
            except (RuntimeError, ValueError) as exc:
                raise ValueError(f"logging.rerun.connect: {exc}") from None
            problem = _unreachable(self.connect, self.connect_timeout)
            if problem is None:
                sinks.append(grpc)
            else:
                self._warn_stream(
                    f"no Rerun viewer at {self.connect} ({problem}); "
                    f"the run is recorded to {self.path} only, its results are unaffected"
                )
        rec.set_sinks(*sinks)
        self.recording = rec
        self.streaming = len(sinks) > 1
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

        Closing never fails because of the viewer: see :meth:`close`.  Does
        nothing outside a run.  See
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
