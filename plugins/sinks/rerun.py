"""The built-in Rerun sink: a run as a ``.rrd`` recording (no viewer needed).

The runner registers a :class:`RerunSink` on the plugin manager only when
``logging.rerun.enabled`` is true (pytest's ``StepwisePlugin`` pattern), and
removes it at the end of the run.  Its hooks write, with the Rerun SDK
(imported lazily, when the run starts), every dimension of the state, named
by the run's ``metadata`` (default ``x0`` .. ``x{d-1}``, actions ``a0`` ..):

================================================  ========================================
entity path                                       content
================================================  ========================================
``config``                                        the resolved run config (YAML), static
``plan``                                          unit index -> unit name (markdown), static
``units/<unit>/<role>/series/<dim>``              one time series per state dimension
                                                  (timeline ``step``); ``<role>`` is
                                                  ``sampled``, ``reference`` or
                                                  ``approximated``.  Sampled and reference
                                                  rollouts (``rollouts="band"``, the
                                                  default): their mean, with the 5–95 %
                                                  band under ``.../<dim>/band``; with
                                                  ``rollouts="lines"`` and for the
                                                  approximation, one line per trajectory
``units/<unit>/<role>/actions/<dim>``             one time series per action dimension
                                                  (the same way)
``units/<unit>/<role>``                           3-D line strips of the position dims: the
                                                  mean path, or one per trajectory (3-D)
``units/<unit>/approximated/state``               the model's state at each step (3-D)
``units/<unit>/<role>/arm``                       the arm's links at each step along the
                                                  strips, with ``arm_links`` (3-D line
                                                  strips)
``units/<unit>/candidates``                       the candidate successors at each step,
                                                  points whose radius grows with
                                                  probability (3-D)
``units/<unit>/candidates/series/<dim>``          the candidates, per dimension (points; a
                                                  step with fewer repeats its last one)
``units/<unit>/plans/3d/e<k>/candidates``         planning: at each control step of a kept
                                                  episode ``k``, the planner's candidate
                                                  rollouts (3-D line strips; the best one
                                                  green and wider)
``units/<unit>/plans/3d/e<k>/executed``           the executed states up to that step (3-D)
``units/<unit>/plans/series/<dim>/e<k>/...``      the same per dimension, 2-D line strips
                                                  of (control step, value): ``candidates``
                                                  start at the step they were planned at
``units/<unit>/failures``                         states where an attempt found no
                                                  candidate, markers (3-D)
``units/<unit>/failures/series/<dim>``            the same states, per dimension (points)
``units/<unit>/failures/log``                     one text log entry per failure
``units/<unit>/record``                           the unit's record (JSON)
``stats/n_cases``, ``stats/failures``             per-unit bar charts (x: the unit's index
                                                  in the plan), static, at the run's end
``metrics/<metric>``                              per-unit metric bar charts, state units
``summary``                                       the run's metrics table (markdown)
================================================  ========================================

(3-D): only where three state dimensions are positions: dimensions named ``x``,
``y`` and ``z`` in metres, or the metadata's ``position_dims``
(:func:`casml.utils.spaces.spatial_dims`); a state without them is recorded as
time series only.  ``<dim>`` is the dimension's name, escaped for an entity
path.

Timelines: Rerun 0.41 has sequence, duration and timestamp timelines only, so
a unit is named by its entity path (``units/<unit>``) and timeline ``unit``
is its index in the run's plan (not the order units happen to finish in), so
one seed gives one recording whatever the executor; ``plan`` maps one to the
other.  Timeline ``step`` is the step within a trajectory; a unit's whole
trajectories are logged at step 0, so they show on both timelines.

No time series row is short or NaN-padded: Rerun's time series take their
number of series from an entity's first row and draw the missing values of a
shorter row at 0 (a row of points on the axis, and a warning on the view, in
the 0.41 viewer).  So a point series' rows (candidates, failures) all have
the width of its longest, a shorter one repeating its step's last point; and
the lines of trajectories of different lengths are ordered longest first, a
row ending with the trajectories that have ended (a line's last series may
end, a point series' first row must be the widest).

A blueprint (:mod:`casml.plugins.sinks.rerun_blueprint`) goes with the
recording, sent once the first unit is logged: a tab per role, the plans,
the actions and the run; the time panel opens on ``step``, paused.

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

import errno
import json
import os
import shutil
import socket
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.hooks.specs import hookimpl
from casml.utils.files import TMP_MARKER
from casml.utils.spaces import spatial_dims

from .rerun_blueprint import ROLES, Layout, blueprint

__all__ = ["BAND", "ROLES", "ROLLOUT_VIEWS", "RerunSink", "RerunStreamWarning"]


_COLORS = {
    "sampled": (31, 119, 180, 110),
    "reference": (148, 103, 189, 110),
    "approximated": (214, 39, 40, 255),
    "candidates": (255, 127, 14, 200),
    "failures": (0, 0, 0, 255),
    "plan": (255, 127, 14, 90),
    "best": (44, 160, 44, 255),
    "executed": (31, 119, 180, 255),
}
_ARM_COLORS = {
    "sampled": (31, 119, 180, 60),
    "reference": (148, 103, 189, 60),
    "approximated": (214, 39, 40, 255),
}
_PLAN_RADII = {"plan": -0.75, "best": -2.5, "executed": -2.0}  # UI points (rr.Radius.ui_points)
_MIN_RADIUS = 0.0002  # m, a candidate of probability 0
_RADIUS_PER_PROB = 0.0018  # m added per unit of probability
_DEFAULT_GRPC_PORT = 9876  # what rerun uses for a rerun+http:// URL without a port
_METADATA_FIELDS = (
    "state_names",
    "state_units",
    "action_names",
    "action_units",
    "action_is_displacement",
    "position_dims",
)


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


@dataclass(frozen=True)
class _Spaces:
    """The run's metadata as the sink uses it: every field optional."""

    state_names: tuple[str, ...] | None = None
    state_units: tuple[str | None, ...] | None = None
    action_names: tuple[str, ...] | None = None
    action_units: tuple[str | None, ...] | None = None
    action_is_displacement: bool | None = None
    position_dims: tuple[int, ...] | None = None


def _spaces(metadata: Any) -> _Spaces:
    """Read ``metadata`` (a mapping, or any object with the fields as attributes)."""
    if metadata is None:
        return _Spaces()
    values: dict[str, Any] = {}
    for name in _METADATA_FIELDS:
        if isinstance(metadata, Mapping):
            value = metadata.get(name)
        else:
            value = getattr(metadata, name, None)
        if isinstance(value, str):
            raise ValueError(f"metadata.{name} must be a sequence, one entry per dimension")
        if value is None or (name != "action_is_displacement" and len(value) == 0):
            continue  # absent or empty: the default
        if name == "action_is_displacement":
            values[name] = bool(value)
        elif name == "position_dims":
            values[name] = tuple(int(k) for k in value)
        elif name.endswith("_units"):
            values[name] = tuple(str(u) or None for u in value)
        else:
            values[name] = tuple(str(n) for n in value)
    return _Spaces(**values)


def _resolved(
    names: tuple[str, ...] | None, units: tuple[str | None, ...] | None, d: int, what: str
) -> tuple[tuple[str, ...], tuple[str | None, ...]]:
    """Names and units of ``d`` dimensions: the metadata's, or ``x0``/``a0``.. and none."""
    prefix = "x" if what == "state" else "a"
    names = names if names is not None else tuple(f"{prefix}{k}" for k in range(d))
    units = units if units is not None else (None,) * d
    for field, values in ((f"{what}_names", names), (f"{what}_units", units)):
        if len(values) != d:
            raise ValueError(
                f"RerunSink metadata.{field} has {len(values)} entries, the run's "
                f"{what}s have {d} dimensions"
            )
    return names, units


BAND = (5.0, 95.0)
"""The percentiles that bound the rollouts' band (``rollouts="band"``), per step and dimension."""

ROLLOUT_VIEWS = ("band", "lines")
"""How sampled and reference rollouts are drawn: their mean and band, or one line each."""


def _stacked(arrays: Sequence[NDArray]) -> tuple[NDArray, NDArray]:
    """Arrays of shape (n_i, d), longest first, as (max n_i, len(arrays), d) and a mask.

    The mask (same leading shape) marks the entries that exist; in each row
    they are a prefix (the arrays are sorted by length, longest first), which
    is what Rerun's time series need: a row with fewer scalars ends the last
    series, whereas a NaN or a padding value would be drawn.
    """
    longest = max(len(a) for a in arrays)
    out = np.zeros((longest, len(arrays), arrays[0].shape[1]))
    mask = np.zeros((longest, len(arrays)), dtype=bool)
    for i, a in enumerate(arrays):
        out[: len(a), i] = a
        mask[: len(a), i] = True
    return out, mask


def _band(arrays: Sequence[NDArray]) -> tuple[NDArray, NDArray, NDArray]:
    """The mean and the :data:`BAND` percentiles, per step, of the arrays that reach it.

    Parameters
    ----------
    arrays : sequence of ndarray of shape (n_steps_i + 1, d)
        Trajectories (or action sequences), possibly of different lengths.

    Returns
    -------
    mean, low, high : ndarray of shape (max n_steps_i + 1, d)
        At each step, over the arrays at least that long (the longest one
        always is): the mean, the 5th and the 95th percentile (linear
        interpolation between order statistics, numpy's default).
    """
    arrays = sorted(arrays, key=len, reverse=True)  # those at step t: a prefix
    data, mask = _stacked(arrays)  # (longest, n_arrays, d)
    present = mask.sum(axis=1)
    mean = np.empty((len(data), data.shape[2]))
    low, high = np.empty_like(mean), np.empty_like(mean)
    for n in np.unique(present):  # np.nanpercentile is ~100x slower than this
        steps = present == n
        values = data[steps, :n]
        mean[steps] = values.mean(axis=1)
        low[steps], high[steps] = np.percentile(values, BAND, axis=1)
    return mean, low, high


def _plot_scales(states: NDArray, candidates: NDArray, width: int) -> NDArray:
    """The y scale of each dimension's 2-D plan plot: values upwards, a quarter as tall as wide.

    Rerun's 2-D views draw y downwards (their view coordinates are ignored,
    rerun-io/rerun#1387) at one scale for both axes, so a dimension spanning
    0.01 over 200 steps would be a flat line.  The plot's entity gets a
    transform that scales y by ``-width / (4 * span)``: the logged strips keep
    the true values.

    Parameters
    ----------
    states : ndarray of shape (n_steps + 1, state_dim)
        The executed states.
    candidates : ndarray of shape (n_shown_total, horizon + 1, state_dim)
        Every shown candidate (no padding).
    width : int
        The plot's width, control steps.

    Returns
    -------
    ndarray of shape (state_dim,)
        Negative scales (a constant dimension gets -1).
    """
    values = np.concatenate([states, candidates.reshape(-1, states.shape[1])])
    span = np.nanmax(values, axis=0) - np.nanmin(values, axis=0)
    good = np.isfinite(span) & (span > 0)
    return np.where(good, -width / (4.0 * np.where(good, span, 1.0)), -1.0)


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
    metadata : object or mapping, optional
        The run's spaces: ``state_names``, ``state_units``, ``action_names``,
        ``action_units``, ``action_is_displacement`` and optionally
        ``position_dims`` (three state indices), as attributes (e.g. a
        ``casml.learner.protocols.SpaceInfo``) or keys; a missing or empty field
        takes its default (names ``x0``.. and ``a0``.., no units, no
        position dimensions).  Names head the time series' entity paths;
        3-D entities are logged only for three position dimensions.
    arm_links : callable, optional
        ``arm_links(states)`` with ``states`` of shape ``(n_steps + 1,
        state_dim)`` returns the robot's link endpoints, an array of shape
        ``(n_steps + 1, n_points, 3)`` (metres, the 3-D view's frame), or
        None when that trajectory does not fix them; each trajectory's arm is
        then logged as a line strip per step under ``units/<unit>/<role>/arm``.
        :func:`nao_arm_links` is the Nao arm's, for states that hold its
        joint angles.
    max_trajectories : int, optional
        The most sampled (and reference) trajectories logged per unit, the
        first ones of its batch; the others are left out of the recording
        (its size grows with them: fig5's 450 units of 50 rollouts made
        125 MB).  None: all.  The run takes it from
        ``logging.rerun.max_trajectories``.  Only with ``rollouts="lines"``.
    rollouts : {"band", "lines"}, default="band"
        How a unit's sampled (and reference) rollouts are drawn: ``"band"``,
        their mean and, per dimension, the band from the 5th to the 95th
        percentile over all of them (the mean path in 3-D, the arm along
        it); ``"lines"``, one line (3-D strip, arm) per rollout, up to
        ``max_trajectories``.  The run takes it from ``logging.rerun.rollouts``.

    Attributes
    ----------
    recording : rerun.RecordingStream or None
        The open stream, between run start and run end.
    streaming : bool
        Whether the open stream also goes to the viewer of ``connect``.

    Raises
    ------
    ValueError
        If a ``metadata`` field is a string rather than one entry per
        dimension, ``position_dims`` is not three distinct indices,
        ``max_trajectories`` is below 1 or ``rollouts`` is neither value.

    Warns
    -----
    RerunStreamWarning
        When the viewer cannot be reached or does not take the data; the
        run and its ``.rrd`` file go on regardless.

    Notes
    -----
    The runner takes ``arm_links`` from the backend class's
    ``link_points_for(space)``: for the Nao arm under joint control the
    states' joint angles, under Cartesian control the pose the backend's own
    IK commands along the hand's path
    (:meth:`casml.backends.nao_arm.NaoArmBackend.link_points_for`).
    """

    def __init__(
        self,
        path: Path,
        *,
        connect: str | None = None,
        application_id: str = "casml",
        connect_timeout: float = 2.0,
        flush_timeout: float = 10.0,
        metadata: Any = None,
        arm_links: Callable[[NDArray], ArrayLike | None] | None = None,
        max_trajectories: int | None = None,
        rollouts: str = "band",
    ) -> None:
        if max_trajectories is not None and max_trajectories < 1:
            raise ValueError(f"max_trajectories must be at least 1 or None, got {max_trajectories}")
        if rollouts not in ROLLOUT_VIEWS:
            raise ValueError(f"rollouts must be one of {ROLLOUT_VIEWS}, got {rollouts!r}")
        self.max_trajectories = max_trajectories
        self.rollouts = rollouts
        self.path = Path(path)
        self.connect = connect
        self.application_id = application_id
        self.connect_timeout = connect_timeout
        self.flush_timeout = flush_timeout
        self.metadata = metadata
        self.arm_links = arm_links
        self.recording: Any = None
        self.streaming = False
        self._spaces = _spaces(metadata)
        dims = self._spaces.position_dims
        if dims is not None and (len(dims) != 3 or len(set(dims)) != 3 or min(dims) < 0):
            # their range is checked against the state, once its dimension is known
            raise ValueError(f"metadata.position_dims must be three distinct indices, got {dims}")
        self._index: dict[str, int] = {}
        self._pending: dict[str, dict[str, list]] = {}
        self._state: tuple[tuple[str, ...], tuple[str | None, ...]] | None = None
        self._action: tuple[tuple[str, ...], tuple[str | None, ...]] | None = None
        self._position: tuple[int, int, int] | None = None
        self._roles: set[str] = set()
        self._plans = False
        self._blueprint_sent = False
        self._per_unit: dict[str, dict[str, dict[int, float]]] = {}

    # ------------------------------------------------------------------ helpers
    def _rr(self) -> Any:
        import rerun as rr

        return rr

    def _entity(self, unit: str, *parts: str) -> str:
        return "/".join(["units", unit, *parts])

    def _at_unit(self, unit: str) -> None:
        """Log at the unit's index, and at step 0 (so it shows on both timelines)."""
        self.recording.set_time("unit", sequence=self._index.get(unit, 0))
        self.recording.set_time("step", sequence=0)

    def _times(self, unit: str, steps: ArrayLike) -> list[Any]:
        rr = self._rr()
        steps = np.asarray(steps, dtype=np.int64)
        seq = self._index.get(unit, 0)
        return [
            rr.TimeColumn("unit", sequence=np.full(len(steps), seq)),
            rr.TimeColumn("step", sequence=steps),
        ]

    def _warn_stream(self, message: str) -> None:
        warnings.warn(f"logging.rerun.connect: {message}", RerunStreamWarning, stacklevel=2)

    def _dims(self, state_dim: int | None = None, action_dim: int | None = None) -> None:
        """Fix the state's (and the action's) names, units and position dims on first sight."""
        sp = self._spaces
        if self._state is None and (state_dim is not None or sp.state_names is not None):
            d = state_dim if state_dim is not None else len(sp.state_names or ())
            self._state = _resolved(sp.state_names, sp.state_units, d, "state")
            self._position = spatial_dims(*self._state, sp.position_dims)
        if self._state is not None and state_dim is not None and len(self._state[0]) != state_dim:
            raise ValueError(
                f"RerunSink: a trajectory has {state_dim} state dimensions, "
                f"the run's metadata or first trajectory {len(self._state[0])}"
            )
        if self._action is None and (action_dim is not None or sp.action_names is not None):
            d = action_dim if action_dim is not None else len(sp.action_names or ())
            self._action = _resolved(sp.action_names, sp.action_units, d, "action")
        if self._action is not None and action_dim not in (None, len(self._action[0])):
            raise ValueError(
                f"RerunSink: a trajectory has {action_dim} action dimensions, "
                f"the run's metadata or first trajectory {len(self._action[0])}"
            )

    def _parts(self, names: Sequence[str]) -> list[str]:
        rr = self._rr()
        return [rr.escape_entity_path_part(n) for n in names]

    def _log_series(
        self,
        unit: str,
        base: str,
        arrays: Sequence[NDArray],
        names: Sequence[str],
        color: tuple[int, ...],
        label: str,
    ) -> None:
        """One time series entity per dimension under ``base``, one line per array.

        Row ``t`` holds the values of the arrays longer than ``t``, longest
        first, so a shorter array's line ends where it does (no padding).
        """
        rr = self._rr()
        order = sorted(range(len(arrays)), key=lambda i: -len(arrays[i]))  # stable
        data, mask = _stacked([arrays[i] for i in order])
        counts = mask.sum(axis=1)
        values = data[mask]  # (sum counts, d), step-major, longest array first
        times = self._times(unit, np.arange(len(data)))
        series = [f"{label} {i}" for i in order] if len(arrays) > 1 else [label]
        style = rr.SeriesLines(colors=[color] * len(arrays), names=series)
        for k, part in enumerate(self._parts(names)):
            path = f"{base}/{part}"
            columns = rr.Scalars.columns(scalars=values[:, k]).partition(counts)
            self.recording.send_columns(path, indexes=times, columns=columns)
            self.recording.log(path, style, static=True)

    def _log_band(
        self,
        unit: str,
        base: str,
        arrays: Sequence[NDArray],
        names: Sequence[str],
        color: tuple[int, ...],
        label: str,
    ) -> NDArray:
        """Per dimension under ``base``: the arrays' mean line and their 5–95 % band.

        The mean is ``<base>/<dim>`` (a line); the band is
        ``<base>/<dim>/band``, a Rerun ``Measurements`` series whose value is
        the band's midpoint and whose standard deviation is its half-width, so
        the translucent region Rerun draws around it (one standard deviation
        each way) spans the 5th to the 95th percentile exactly; its own line
        has width 0.

        Returns
        -------
        ndarray of shape (max n_steps_i + 1, d)
            The mean, per step.
        """
        rr = self._rr()
        mean, low, high = _band(arrays)
        times = self._times(unit, np.arange(len(mean)))
        opaque = (*color[:3], 255)
        line = rr.SeriesLines(colors=[opaque], names=[f"{label} mean"], widths=[2.0])
        band = rr.Measurements.from_fields(
            colors=[opaque], names=[f"{label} {BAND[0]:g}–{BAND[1]:g} %"], widths=[0.0]
        )
        half = (high - low) / 2.0
        for k, part in enumerate(self._parts(names)):
            path = f"{base}/{part}"
            self.recording.send_columns(
                path, indexes=times, columns=rr.Scalars.columns(scalars=mean[:, k])
            )
            self.recording.log(path, line, static=True)
            columns = rr.Measurements.columns(
                values=(low[:, k] + high[:, k]) / 2.0, variances=half[:, k] ** 2
            )
            self.recording.send_columns(f"{path}/band", indexes=times, columns=columns)
            self.recording.log(f"{path}/band", band, static=True)
        return mean

    def _log_points_series(
        self,
        unit: str,
        base: str,
        steps: NDArray,
        counts: NDArray,
        states: NDArray,
        color: tuple[int, ...],
        label: str,
    ) -> None:
        """Per-dimension scatter series: ``counts[i]`` states at ``steps[i]``, rows of one width.

        Rerun's point series takes its number of series from an entity's
        first row and draws the missing values of a shorter row at 0 (a row
        of points on the axis, and a warning on the view), so every row has
        the width of the longest: a shorter one repeats its step's last
        state, a point drawn on itself.  (A row per state would do too, at
        2.5 times the size: fig5's candidates took 50 MB so, against 20 MB.)
        """
        rr = self._rr()
        counts = np.asarray(counts, dtype=np.int64)
        keep = counts > 0
        width = int(counts.max()) if keep.any() else 0
        if not width:
            return
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])[keep]
        slots = first[:, None] + np.minimum(np.arange(width)[None, :], counts[keep, None] - 1)
        padded = states[slots]  # (n_rows, width, state_dim)
        times = self._times(unit, np.asarray(steps)[keep])
        style = rr.SeriesPoints(
            colors=[color] * width, names=[label] * width, marker_sizes=[2.0] * width
        )
        for k, part in enumerate(self._parts(self._state_names())):
            path = f"{base}/{part}"
            columns = rr.Scalars.columns(scalars=padded[:, :, k])
            self.recording.send_columns(path, indexes=times, columns=columns)
            self.recording.log(path, style, static=True)

    def _state_names(self) -> tuple[str, ...]:
        assert self._state is not None  # set by _dims before any state is logged
        return self._state[0]

    def _log_role(
        self, unit: str, role: str, states: Sequence[NDArray], actions: Sequence[NDArray]
    ) -> None:
        """Every dimension of a role's trajectories: time series, 3-D strips, the arm.

        Sampled and reference rollouts with ``rollouts="band"``: their mean
        and 5–95 % band per dimension, the mean path in 3-D and the arm along
        it; otherwise (and for an approximated trajectory) every trajectory.
        """
        rr = self._rr()
        base = self._entity(unit, role)
        color = _COLORS[role]
        band = role != "approximated" and self.rollouts == "band"
        names = self._state_names()
        if band:
            paths = [self._log_band(unit, f"{base}/series", states, names, color, role)]
        else:
            self._log_series(unit, f"{base}/series", states, names, color, role)
            paths = list(states)
        actions = [a for a in actions if a.ndim == 2 and len(a) and a.shape[1]]
        if len(actions) > 1 and all(np.array_equal(a, actions[0]) for a in actions[1:]):
            actions = actions[:1]  # one open-loop policy (the paper's): its actions once
        if actions:
            self._dims(action_dim=actions[0].shape[1])
            assert self._action is not None
            log = self._log_band if band and len(actions) > 1 else self._log_series
            log(unit, f"{base}/actions", actions, self._action[0], color, role)
        if self._position is not None:
            strips = [p[:, list(self._position)] for p in paths]
            self._at_unit(unit)
            if band:  # the mean path: opaque and wider than a rollout's strip
                style = rr.LineStrips3D(strips, colors=[(*color[:3], 255)], radii=[-2.0])
            else:
                style = rr.LineStrips3D(strips, colors=[color])
            self.recording.log(base, style)
        self._log_arm(unit, role, paths)

    def _log_arm(self, unit: str, role: str, states: Sequence[NDArray]) -> None:
        """The arm of each trajectory at each step, if ``arm_links`` gives it."""
        if self.arm_links is None:
            return
        rr = self._rr()
        links = []
        for s in states:
            value = self.arm_links(s)
            if value is None:
                continue
            points = np.asarray(value, dtype=float)
            if points.ndim != 3 or points.shape[0] != len(s) or points.shape[2] != 3:
                raise ValueError(
                    "arm_links must return an array of shape (n_steps + 1, n_points, 3) "
                    f"for states of shape {s.shape}, got {points.shape}"
                )
            links.append(points)
        if not links:
            return
        longest = max(len(p) for p in links)
        strips: Any = [p[t] for t in range(longest) for p in links if t < len(p)]
        if len({len(p) for p in strips}) == 1:
            strips = np.stack(strips)  # rerun converts an array 100x faster than a list
        counts = [sum(t < len(p) for p in links) for t in range(longest)]
        path = self._entity(unit, role, "arm")
        columns = rr.LineStrips3D.columns(strips=strips).partition(counts)
        self.recording.send_columns(
            path, indexes=self._times(unit, range(longest)), columns=columns
        )
        self.recording.log(
            path, rr.LineStrips3D.from_fields(colors=[_ARM_COLORS[role]]), static=True
        )

    def _send_blueprint(self) -> None:
        """The viewer's layout, for the units of the plan and the dimensions seen."""
        if self._blueprint_sent or self.recording is None:
            return
        self._blueprint_sent = True
        self.recording.send_blueprint(self._blueprint(), make_active=True, make_default=True)

    def _blueprint(self) -> Any:
        state = self._state or ((), ())
        action = self._action
        return blueprint(
            Layout(
                units=[f"/units/{u}" for u in self._index],
                roles=sorted(self._roles),
                state=(*state, self._parts(state[0])),
                action=None if action is None else (*action, self._parts(action[0])),
                spatial=self._position is not None,
                arm=self.arm_links is not None,
                plans=self._plans,
                metrics=list(self._per_unit.get("metrics", {})),
            )
        )

    def _log_per_unit(self) -> None:
        """The units' counts and metrics as static bar charts, x = the unit's index in the plan."""
        rr = self._rr()
        for group, values in self._per_unit.items():
            for name, by_index in values.items():
                if not by_index:
                    continue
                index = np.array(sorted(by_index), dtype=float)
                chart = rr.BarChart(
                    np.array([by_index[int(i)] for i in index]),
                    abscissa=index,
                    color=_COLORS["failures" if name == "failures" else "executed"],
                )
                self.recording.log(f"{group}/{name}", chart, static=True)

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
            try:
                rec.flush()
                rec.disconnect()
            except RuntimeError as exc:  # the file writer died: a full disk, a vanished folder
                self._publish(False)
                if publish:
                    raise self._write_error(exc) from None
                return  # a run that failed already: its own error is the one to report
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

    def _write_error(self, exc: Exception) -> OSError:
        """Rerun's "File-writer thread shut down prematurely", said as the OSError it hides.

        Rerun writes the file in a thread of its own and reports the write
        error (``No space left on device``) only in its log; the free space
        of the folder tells a full disk (``errno.ENOSPC``, under 1 MiB free)
        from other causes (``errno.EIO``).
        """
        folder = self.path.parent
        try:
            free: int | None = shutil.disk_usage(folder).free
        except OSError:
            free = None
        full = free is not None and free < 2**20
        cause = "no space left on device" if full else f"Rerun's file writer stopped ({exc})"
        space = "free space unknown" if free is None else f"{free:,} bytes free"
        return OSError(
            errno.ENOSPC if full else errno.EIO,
            f"the Rerun recording {self.path} could not be written: {cause} ({folder}: "
            f"{space}); the results and the finished units are saved, the recording is not",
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
        :func:`casml.hooks.specs.casml_run_start`.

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
            on the ``unit`` timeline, and ``plan`` lists them.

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
        self._state = self._action = self._position = None
        self._roles = set()
        self._blueprint_sent = False
        self._per_unit = {}
        dumped = config.model_dump(mode="json") if hasattr(config, "model_dump") else config
        experiment = (dumped or {}).get("experiment") or {}
        self._plans = int(experiment.get("record_plans") or 0) > 0  # a planning run keeps plans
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
        self._dims()  # from the metadata, if it names the dimensions
        text = yaml.safe_dump(dumped, sort_keys=False)
        rec.log("config", rr.TextDocument(text, media_type="text/plain"), static=True)
        plan = [
            "| unit index | unit |",
            "|---|---|",
            *(f"| {i} | {u} |" for i, u in enumerate(units)),
        ]
        rec.log(
            "plan", rr.TextDocument("\n".join(plan), media_type=rr.MediaType.MARKDOWN), static=True
        )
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
        unit finishes (one batch per role); an approximated one is logged at
        once.  Every state dimension becomes a time series on the ``step``
        timeline, every action dimension too; with three position
        dimensions the trajectory is also a 3-D line strip, and an
        approximated one a point per step.  Does nothing outside a run.  See
        :func:`casml.hooks.specs.casml_trajectory`.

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
            The states, in the metadata's units.
        actions : ndarray of shape (n_steps, action_dim)
            The actions, logged as time series.
        candidates : casml.SuccessorsBatch or None
            For an approximated trajectory, the candidate successors at each
            step: time series points per dimension and, in 3-D, points whose
            radius grows with their probability (0.2 mm at probability 0, 2 mm
            at 1).

        Raises
        ------
        ValueError
            If the metadata names a different number of dimensions than the
            trajectory has, or ``arm_links`` returns a wrong shape.
        """
        if self.recording is None:
            return
        rr = self._rr()
        states = np.asarray(states, dtype=float)
        actions = np.asarray(actions, dtype=float)
        self._dims(state_dim=states.shape[1])
        self._roles.add(role)
        if role != "approximated":
            pending = self._pending.setdefault(unit, {}).setdefault(role, [])
            pending.append((states, actions))
            return
        self._at_unit(unit)
        self._log_role(unit, "approximated", [states], [actions])
        base = self._entity(unit, "approximated")
        steps = np.arange(len(states))
        if self._position is not None:
            self.recording.send_columns(
                f"{base}/state",
                indexes=self._times(unit, steps),
                columns=rr.Points3D.columns(
                    positions=states[:, list(self._position)], radii=np.full(len(states), 0.001)
                ),
            )
        if candidates is not None and len(candidates):
            counts = np.asarray(candidates.counts)
            t = np.arange(len(counts))
            cand = np.asarray(candidates.states, dtype=float)
            self._log_points_series(
                unit,
                self._entity(unit, "candidates", "series"),
                t,
                counts,
                cand,
                _COLORS["candidates"],
                "candidate",
            )
            if self._position is not None:
                radii = _MIN_RADIUS + _RADIUS_PER_PROB * np.asarray(candidates.probs, dtype=float)
                columns = rr.Points3D.columns(
                    positions=cand[:, list(self._position)], radii=radii.astype(np.float32)
                ).partition(counts)
                self.recording.send_columns(
                    self._entity(unit, "candidates"),
                    indexes=self._times(unit, t),
                    columns=columns,
                )

    @hookimpl
    def casml_plans(
        self,
        unit: str,
        episode: int,
        states: NDArray,
        candidates: NDArray,
        returns: NDArray,
        best: NDArray,
    ) -> None:
        """Log a planned episode's candidate rollouts and executed path, per control step.

        On the ``step`` timeline, at control step ``t``: the candidate
        rollouts planned from ``states[t]`` (one line strip each, orange; the
        best one, ``best[t]``, green and wider) and the executed path
        ``states[: t + 1]`` (blue), under ``units/<unit>/plans/3d/e<episode>``
        with three position dimensions, and for every state dimension under
        ``units/<unit>/plans/series/<dim>/e<episode>`` as 2-D strips of
        (control step, value), a candidate's ``h``-th state at ``t + h``; that
        entity's static ``Transform3D`` scales y to draw values upwards and
        the plot four times as wide as tall (the strips keep the values).
        At step ``n_steps`` the whole executed path is logged (no candidates).
        NaN-padded candidates are left out.  Does nothing outside a run.  See
        :func:`casml.hooks.specs.casml_plans`.

        Parameters
        ----------
        unit : str
            The work unit.
        episode : int
            The episode's index in its unit: the entity part ``e<episode>``.
        states : ndarray of shape (n_steps + 1, state_dim)
            The executed states.
        candidates : ndarray of shape (n_steps, n_shown, horizon + 1, state_dim)
            The candidate rollouts of each control step.
        returns : ndarray of shape (n_steps, n_shown)
            Their predicted returns: each strip's label.
        best : ndarray of int, shape (n_steps,)
            The highlighted candidate of each step.

        Raises
        ------
        ValueError
            If the shapes do not agree with each other or with the state's dimension.
        """
        if self.recording is None:
            return
        rr = self._rr()
        states = np.asarray(states, dtype=float)
        cand = np.asarray(candidates, dtype=float)
        returns = np.asarray(returns, dtype=float)
        best = np.asarray(best, dtype=np.int64)
        n_steps = len(states) - 1
        if (
            cand.ndim != 4
            or cand.shape[0] != n_steps
            or cand.shape[3] != states.shape[1]
            or returns.shape != cand.shape[:2]
            or best.shape != (n_steps,)
        ):
            raise ValueError(
                f"RerunSink.casml_plans: states {states.shape}, candidates {cand.shape}, "
                f"returns {returns.shape} and best {best.shape} do not match (expected "
                "(n_steps + 1, d), (n_steps, n_shown, horizon + 1, d), (n_steps, n_shown), "
                "(n_steps,))"
            )
        self._dims(state_dim=states.shape[1])
        self._plans = True
        valid = ~np.isnan(cand).any(axis=(2, 3))  # (n_steps, n_shown)
        highlighted = np.zeros_like(valid)
        highlighted[np.arange(n_steps), best] = True
        counts = valid.sum(axis=1)
        kinds = np.where(highlighted, "best", "plan")[valid]  # step-major, like the strips
        colors = [_COLORS[k] for k in kinds]
        radii = np.array([_PLAN_RADII[k] for k in kinds], dtype=np.float32)
        labels = [f"return {r:.4g}" for r in returns[valid]]
        shown = cand[valid]  # (sum counts, horizon + 1, d)
        times = self._times(unit, np.arange(n_steps))
        path_times = self._times(unit, np.arange(n_steps + 1))
        executed_style = {"colors": _COLORS["executed"], "radii": _PLAN_RADII["executed"]}
        rec = self.recording
        if self._position is not None:
            base = self._entity(unit, "plans", "3d", f"e{episode}")
            pos = list(self._position)
            rec.send_columns(
                f"{base}/candidates",
                indexes=times,
                columns=rr.LineStrips3D.columns(
                    strips=list(shown[:, :, pos]), colors=colors, radii=radii, labels=labels
                ).partition(counts),
            )
            rec.send_columns(
                f"{base}/executed",
                indexes=path_times,
                columns=rr.LineStrips3D.columns(
                    strips=[states[: t + 1, pos] for t in range(n_steps + 1)]
                ),
            )
            rec.log(f"{base}/executed", rr.LineStrips3D.from_fields(**executed_style), static=True)
        horizon = cand.shape[2]
        starts = np.repeat(np.arange(n_steps), counts)  # the step each shown candidate began at
        x = (starts[:, None] + np.arange(horizon)[None, :]).astype(float)
        scales = _plot_scales(states, shown, n_steps + horizon)
        for k, part in enumerate(self._parts(self._state_names())):
            base = self._entity(unit, "plans", "series", part, f"e{episode}")
            # the strips hold the true values; the transform only draws them y-up, 4:1
            rec.log(base, rr.Transform3D(scale=[1.0, scales[k], 1.0]), static=True)
            strips = list(np.stack([x, shown[:, :, k]], axis=-1))
            rec.send_columns(
                f"{base}/candidates",
                indexes=times,
                columns=rr.LineStrips2D.columns(
                    strips=strips, colors=colors, radii=radii, labels=labels
                ).partition(counts),
            )
            path = [
                np.stack([np.arange(t + 1.0), states[: t + 1, k]], axis=1)
                for t in range(n_steps + 1)
            ]
            rec.send_columns(
                f"{base}/executed",
                indexes=path_times,
                columns=rr.LineStrips2D.columns(strips=path),
            )
            rec.log(f"{base}/executed", rr.LineStrips2D.from_fields(**executed_style), static=True)

    @hookimpl
    def casml_prediction_failure(self, unit: str, attempt: int, step: int, state: NDArray) -> None:
        """Buffer a failure; logged with the unit.

        The failures of a unit are logged when it finishes: a text log entry
        each under ``units/<unit>/failures/log`` (timeline ``step``: the step
        that failed), the state per dimension under
        ``units/<unit>/failures/series/<dim>``, and, in 3-D, markers
        under ``units/<unit>/failures``.  Does nothing outside a run.  See
        :func:`casml.hooks.specs.casml_prediction_failure`.

        Parameters
        ----------
        unit : str
            The work unit whose model failed.
        attempt : int
            The 0-based attempt, shown in the label.
        step : int
            The 0-based index of the action without a prediction, shown in the label.
        state : ndarray of shape (state_dim,)
            Where the prediction failed.
        """
        if self.recording is None:
            return
        state = np.asarray(state, dtype=float)
        self._dims(state_dim=len(state))
        pending = self._pending.setdefault(unit, {}).setdefault("failures", [])
        pending.append((int(attempt), int(step), state))

    def _log_failures(self, unit: str, failures: list[tuple[int, int, NDArray]]) -> None:
        rr = self._rr()
        labels = [f"attempt {a}: no candidate at step {s}" for a, s, _ in failures]
        states = np.stack([f[2] for f in failures])
        steps = np.array([s for _, s, _ in failures])
        log = rr.TextLog.columns(text=labels, level=["WARN"] * len(labels))
        self.recording.send_columns(
            self._entity(unit, "failures", "log"), indexes=self._times(unit, steps), columns=log
        )
        order = np.argsort(steps, kind="stable")
        at, counts = np.unique(steps[order], return_counts=True)
        self._log_points_series(
            unit,
            self._entity(unit, "failures", "series"),
            at,
            counts,
            states[order],
            _COLORS["failures"],
            "failure",
        )
        if self._position is not None:
            self._at_unit(unit)
            self.recording.log(
                self._entity(unit, "failures"),
                rr.Points3D(  # markers: the text log says which attempt and step
                    states[:, list(self._position)],
                    radii=0.0015,
                    colors=[_COLORS["failures"]],
                ),
            )

    @hookimpl
    def casml_unit_finished(self, unit: str, record: dict[str, Any]) -> None:
        """Log the unit's buffered trajectories and failures and its record; keep its results.

        After the first unit, the blueprint is sent (it needs the
        dimensions, the roles and the metrics the run has).  Does nothing outside a run.
        See :func:`casml.hooks.specs.casml_unit_finished`.

        Parameters
        ----------
        unit : str
            The finished work unit; its buffered trajectories and failures
            are logged and dropped.
        record : dict
            The unit's JSON-able results: ``n_cases``, ``failures`` and each
            non-None entry of ``metrics`` (state units) are kept for the bar
            charts ``stats/*`` and ``metrics/<name>`` that the run's end logs;
            the whole record is a JSON text document.
        """
        if self.recording is None:
            return
        rr = self._rr()
        rec = self.recording
        pending = self._pending.pop(unit, {})
        for role in ("sampled", "reference"):
            batch = pending.get(role)
            if batch:
                if self.rollouts == "lines":
                    batch = batch[: self.max_trajectories]  # None: all; a band takes all
                self._log_role(unit, role, [s for s, _ in batch], [a for _, a in batch])
        failures = pending.get("failures")
        if failures:
            self._log_failures(unit, failures)
        self._at_unit(unit)
        text = json.dumps(record, indent=2)
        rec.log(self._entity(unit, "record"), rr.TextDocument(text, media_type="text/plain"))
        index = self._index.get(unit, 0)
        stats = self._per_unit.setdefault("stats", {})
        for name in ("n_cases", "failures"):
            stats.setdefault(name, {})[index] = float(record.get(name, 0))
        metrics = self._per_unit.setdefault("metrics", {})
        for name, value in (record.get("metrics") or {}).items():
            metrics.setdefault(name, {})  # a unit without the value still names the metric
            if value is not None:
                metrics[name][index] = float(value)
        self._send_blueprint()

    @hookimpl
    def casml_run_end(self, result: Any) -> None:
        """Log the per-unit bar charts and the summary table, and close the recording.

        The bar charts ``stats/n_cases``, ``stats/failures`` and
        ``metrics/<name>`` (x: the units' indices in the plan) are static, so
        the run tab shows them on any timeline.  Sends the blueprint if no
        unit did.  Closing never fails because of
        the viewer: see :meth:`close`.  Does nothing outside a run.  See
        :func:`casml.hooks.specs.casml_run_end`.

        Parameters
        ----------
        result : casml.RunResult
            The finished run: each group's metric means and standard
            deviations make a markdown table under ``summary`` (metres shown
            in millimetres when the state is in metres), followed by the
            failure and incomplete-unit counts.
        """
        if self.recording is None:
            return
        rr = self._rr()
        units = set(self._state[1]) if self._state is not None else {None}
        mm = units == {"m"}
        scale, shown = (1e3, "mm") if mm else (1.0, next(iter(units)) or "state units")
        if len(units) > 1:
            shown = "state units"
        lines = [f"| group | metric | mean ({shown}) | std ({shown}) |", "|---|---|---|---|"]
        for label, group in result.groups.items():
            for name, stats in group["metrics"].items():
                mean, std = stats["mean"], stats["std"]
                cell = "—" if mean is None else f"{mean * scale:.4f}"
                cell_std = "—" if std is None else f"{std * scale:.4f}"
                lines.append(f"| {label} | {name} | {cell} | {cell_std} |")
        lines.append("")
        lines.append(f"failures: {result.failures}; incomplete units: {result.n_incomplete}")
        self.recording.log(
            "summary",
            rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
            static=True,
        )
        self._log_per_unit()
        self._send_blueprint()
        self.close()
