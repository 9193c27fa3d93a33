"""The Rerun sink's viewer layout: which views a recording opens with.

:func:`blueprint` builds it from what the sink has seen (the plan's units, the
dimensions, the roles, whether there is a 3-D view, an arm and plans):

* a tab per role (``sampled``, ``reference`` when there is one,
  ``approximated``): a 3-D view where the state has three position
  dimensions, beside a time series view per state dimension;
* ``plans`` for a planning run, ``actions`` (a time series view per action
  dimension);
* ``run``: bar charts of the cases retained, the failures and each metric per
  unit (x = the unit's index in the plan), the failure log, the config, the
  summary and the plan.

Every time series view plots against the time panel's timeline, which the
blueprint sets to ``step`` and pauses: rerun 0.41's ``TimeSeriesView`` has no
timeline of its own (its ``time_ranges`` only bound the range shown on a
timeline, ``TimeAxis`` only links or locks the range), and one time panel
serves every tab.  So the per-unit results of the run tab are bar charts of
static data, which show whatever the timeline, instead of series on the
``unit`` timeline, which stayed empty until the user switched to it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["ROLES", "Layout", "blueprint"]

ROLES = ("sampled", "reference", "approximated")
"""The roles of a trajectory (:func:`casml.hooks.specs.casml_trajectory`), in tab order."""


@dataclass(frozen=True)
class Layout:
    """What the recording holds, as the blueprint needs it.

    Parameters
    ----------
    units : sequence of str
        The units' entity roots, ``/units/<unit>``, in plan order.
    roles : sequence of str
        The trajectory roles logged (``sampled``, ``reference``, ``approximated``).
    state : tuple of (names, units, entity parts)
        The state dimensions: names, units (None: none) and escaped entity path parts.
    action : tuple of (names, units, entity parts) or None
        The action dimensions, or None before any action was logged.
    spatial : bool
        Whether three state dimensions are positions (a 3-D view per role).
    arm : bool
        Whether the robot's links are logged (``units/<unit>/<role>/arm``).
    plans : bool
        Whether a planning run's candidate rollouts are logged.
    metrics : sequence of str
        The per-unit metrics (``metrics/<name>``), in record order.
    """

    units: Sequence[str]
    roles: Sequence[str]
    state: tuple[Sequence[str], Sequence[str | None], Sequence[str]]
    action: tuple[Sequence[str], Sequence[str | None], Sequence[str]] | None
    spatial: bool
    arm: bool
    plans: bool
    metrics: Sequence[str]


def _title(name: str, unit: str | None) -> str:
    return name if unit is None else f"{name} ({unit})"


def _role_tab(layout: Layout, role: str) -> Any:
    import rerun.blueprint as rrb

    legend = rrb.PlotLegend(visible=False)  # a line per trajectory: too many to list
    views: list[Any] = []
    spatial = []
    for u in layout.units:
        if layout.spatial:
            spatial.append(f"+ {u}/{role}")
            if role == "approximated":
                spatial += [f"+ {u}/approximated/state", f"+ {u}/candidates", f"+ {u}/failures"]
        if layout.arm:
            spatial.append(f"+ {u}/{role}/arm")
    if spatial:
        views.append(rrb.Spatial3DView(name=f"{role}: 3-D", contents=spatial))
    series = []
    for name, unit, part in zip(*layout.state, strict=True):
        contents = [f"+ {u}/{role}/series/{part}/**" for u in layout.units]
        if role == "approximated":
            contents += [f"+ {u}/candidates/series/{part}" for u in layout.units]
            contents += [f"+ {u}/failures/series/{part}" for u in layout.units]
        series.append(
            rrb.TimeSeriesView(
                name=f"{role}: {_title(name, unit)}", contents=contents, plot_legend=legend
            )
        )
    if series:  # stacked under each other while they fit, so each is wide
        stack = rrb.Vertical if len(series) <= 4 else rrb.Grid
        views.append(stack(*series, name=f"{role}: per dimension"))
    return rrb.Horizontal(*views, name=role) if views else None


def _plans_tab(layout: Layout) -> Any:
    """The planning tab: the candidates and the executed path, 3-D and per dimension."""
    import rerun.blueprint as rrb

    views: list[Any] = []
    if layout.spatial:
        contents = [f"+ {u}/plans/3d/**" for u in layout.units]
        views.append(rrb.Spatial3DView(name="plans: 3-D", contents=contents))
    series = []
    for name, unit, part in zip(*layout.state, strict=True):
        contents = [f"+ {u}/plans/series/{part}/**" for u in layout.units]
        series.append(rrb.Spatial2DView(name=f"plans: {_title(name, unit)}", contents=contents))
    if series:
        views.append(rrb.Grid(*series, name="plans: per dimension"))
    return rrb.Horizontal(*views, name="plans")


def blueprint(layout: Layout) -> Any:
    """The viewer's layout for a recording.

    Parameters
    ----------
    layout : Layout
        What the recording holds.

    Returns
    -------
    rerun.blueprint.Blueprint
        Tabs (the first one open), and the time panel on ``step``, paused.
    """
    import rerun.blueprint as rrb

    legend = rrb.PlotLegend(visible=False)
    roles = [r for r in ROLES if r in layout.roles or r != "reference"]
    tabs = [tab for tab in (_role_tab(layout, r) for r in roles) if tab is not None]
    if layout.plans:
        tabs.append(_plans_tab(layout))
    if layout.action is not None:
        actions = []
        for name, unit, part in zip(*layout.action, strict=True):
            contents = [f"+ {u}/{r}/actions/{part}/**" for u in layout.units for r in roles]
            actions.append(
                rrb.TimeSeriesView(
                    name=f"action {_title(name, unit)}", contents=contents, plot_legend=legend
                )
            )
        tabs.append(rrb.Grid(*actions, name="actions"))
    per_unit = [
        rrb.BarChartView(name="cases retained, per unit", contents="+ /stats/n_cases"),
        rrb.BarChartView(name="failures, per unit", contents="+ /stats/failures"),
        *(
            rrb.BarChartView(name=f"{m}, per unit", contents=f"+ /metrics/{m}")
            for m in layout.metrics
        ),
    ]
    run = rrb.Grid(
        *per_unit,
        rrb.TextLogView(name="failure log", contents=[f"+ {u}/failures/log" for u in layout.units]),
        rrb.TextDocumentView(name="config", contents="+ /config"),
        rrb.TextDocumentView(name="summary", contents="+ /summary"),
        rrb.TextDocumentView(name="plan", contents="+ /plan"),
        name="run",
    )
    return rrb.Blueprint(
        rrb.Tabs(*tabs, run, active_tab=0),
        rrb.TimePanel(timeline="step", play_state="paused"),
    )
