"""The timeline panels: one step of each timeline in the style of Figure 4 of the seed
paper, on one time axis, as a plotly figure.

A panel has one row per lane: the GPU control thread (or the serial executor's thread),
each CPU worker, the OpenCL queue (kernels), and rows for the queue's copies and maps
where the timeline has some. GPU work is blue (kernels dark, dispatch light), CPU work
has one colour per task family (named in the legend), idle, wait, copy and map spans are
grays. Bars show their task's name where it fits. A bar of a task whose work in the step
is longer than its p90 over the measured steps has an orange outline; the step's
:func:`~profiles.critical_path.complete_critical_path` is drawn over the bars (its spans
outlined in black, its waits as dashed lines). A predicted panel (a replay) is tinted and
its bars hatched.

The figure is built as plain data (:func:`figure_dict`), so that a page can hold one
for every kept step; :func:`report_figure` wraps it in a ``plotly.graph_objects.Figure``.
"""

from __future__ import annotations

import html
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from taskgraph import GPU_LANE_NAME

from ..critical_path import complete_critical_path
from ..stats import default_skip_steps, queue_lane, task_stats
from ..timeline import Event, Timeline
from ..trace import QUEUE_SPLIT, track_of
from .steps import shown_step, step_window
from .styles import BarStyle, class_styles, fmt, span_classes

if TYPE_CHECKING:
    import plotly.graph_objects as go

#: Names of lanes drawn first in a panel: threads that dispatch GPU work.
CONTROL_LANES = (GPU_LANE_NAME, "serial")

ROW_HEIGHT_PX = 28
PANEL_GAP_PX = 70
MARGIN_PX = 150
#: Outline of a bar longer than its task's p90, and of the critical path's spans.
SLOW_COLOUR = "#ff7f0e"
PATH_COLOUR = "#000000"
PREDICTED_TINT = "rgba(255, 196, 0, 0.10)"

HOVER = (
    "<b>%{customdata[0]}</b> (%{customdata[2]})<br>"
    "step %{customdata[1]}, %{customdata[6]}<br>"
    "start %{customdata[3]:.3f} ms, duration %{customdata[4]:.3f} ms"
    "<br>%{customdata[5]}<extra>%{fullData.name}</extra>"
)


def panel_rows(timeline: Timeline) -> list[str]:
    """Row names of a timeline's panel, top to bottom: control lanes, the other (CPU)
    lanes in lane order, the queue lane, then the queue's copy and map tracks when the
    timeline has device copies or maps."""
    queue = queue_lane(timeline)
    control = [n for n in timeline.lanes if n in CONTROL_LANES]
    others = [n for i, n in enumerate(timeline.lanes) if n not in CONTROL_LANES and i != queue]
    rows = control + others
    if queue is not None:
        rows.append(timeline.lanes[queue])
        kinds = {e.kind for e in timeline.events if e.lane == queue}
        rows += [track for kind, track in QUEUE_SPLIT.items() if kind in kinds]
    return rows


def _row_label(timeline: Timeline, row: str) -> str:
    """A row's tick text: the queue lane also shows how well its spans sit on the host
    clock (``Timeline.clock["residual_ns"]``, recorded by ``Recorder``)."""
    clock = timeline.clock or {}
    queue = queue_lane(timeline)
    if queue is not None and row == timeline.lanes[queue] and "residual_ns" in clock:
        us = clock["residual_ns"] / 1e3
        return f"{row}<br>clock ±{us:.1f} µs" if us < 10 else f"{row}<br>clock ±{us:.0f} µs"
    return row


def describe(e: Event) -> str:
    """A span's hover line: what an idle span waited for, what a wait blocked on."""
    if e.kind == "idle":
        if not e.task:
            return "idle until the step's end (no task left for this thread)"
        if e.detail:
            return f"waiting for {html.escape(e.detail)} (then ran {html.escape(e.task)})"
        return f"ready from the step's start (then ran {html.escape(e.task)})"
    if e.kind == "wait":
        return f"blocked on the OpenCL events of {html.escape(e.task)}"
    return html.escape(e.detail) if e.detail else ""


def is_predicted(timeline: Timeline) -> bool:
    return bool(timeline.run.predicted)


def panel_title(label: str, timeline: Timeline, step: int, source: str | None = None) -> str:
    """A panel's title: label, step and its duration, mode and device; a predicted one
    says so and names the recording it comes from."""
    start, end = step_window(timeline, step)
    facts = [str(v) for v in (timeline.run.mode, timeline.run.device) if v]
    text = f"<b>{html.escape(label)}</b>: step {step}, {(end - start) * 1e-6:.2f} ms"
    if facts:
        text += " · " + html.escape(", ".join(facts))
    if is_predicted(timeline):
        origin = f" from {html.escape(source)}" if source else ""
        text += f" · <i>PREDICTED (replay{origin}), not measured</i>"
    return text


@dataclass(frozen=True)
class Panel:
    """One timeline of a report: its label, the step shown, its rows, the step's start
    (ns) and duration (ms), and for a predicted timeline the label of the recording it
    was replayed from (drawn at that recording's step)."""

    label: str
    timeline: Timeline
    step: int
    rows: list[str]
    start_ns: int
    duration_ms: float
    source: str | None = None

    @classmethod
    def of(
        cls, label: str, timeline: Timeline, step: str | int, source: str | None = None
    ) -> Panel:
        shown = shown_step(timeline, step)
        start, end = step_window(timeline, shown)
        return cls(
            label, timeline, shown, panel_rows(timeline), start, (end - start) * 1e-6, source
        )

    def at(self, step: str | int) -> Panel:
        """This panel at another step (same rows: they are the timeline's)."""
        shown = shown_step(self.timeline, step)
        start, end = step_window(self.timeline, shown)
        return replace(self, step=shown, start_ns=start, duration_ms=(end - start) * 1e-6)


def make_panels(
    timelines: Sequence[tuple[str, Timeline]],
    step: str | int = "median",
    follows: Mapping[str, str] | None = None,
) -> list[Panel]:
    """A :class:`Panel` per ``(label, timeline)`` at ``step``; a label in ``follows``
    (a predicted panel's label -> its recording's label) is drawn at the step its
    recording's panel shows, when it has that step."""
    if not timelines:
        raise ValueError("a report needs at least one (label, timeline)")
    follows = dict(follows or {})
    panels: dict[str, Panel] = {}
    out = []
    for label, tl in timelines:
        source = follows.get(label)
        chosen: str | int = step
        if source in panels and panels[source].step in {s for s, _, _ in tl.steps}:
            chosen = panels[source].step
        panel = Panel.of(label, tl, chosen, source)
        panels[label] = panel
        out.append(panel)
    return out


def p90_by_task(timeline: Timeline) -> dict[str, float]:
    """Per task, the p90 (ms) of its work time per step: over the whole run from the
    aggregates of a trimmed timeline, else over its measured steps."""
    if timeline.trimmed:
        from ..stats import whole_run

        try:
            agg = whole_run(timeline, default_skip_steps(timeline))
        except ValueError:
            agg = whole_run(timeline, 0)
        return {t: s["p90_ms"] for t, s in agg.task_stats().items()}
    return {t: s["p90_ms"] for t, s in task_stats(timeline, default_skip_steps(timeline)).items()}


def _work_in_step(events: Sequence[Event]) -> dict[str, float]:
    from ..kinds import WORK_KINDS

    out: dict[str, float] = defaultdict(float)
    for e in events:
        if e.kind in WORK_KINDS:
            out[e.task] += e.duration_ns * 1e-6
    return out


def _r(x: float) -> float:
    return round(x, 5)


def _panel_traces(
    p: Panel, index: int, styles: Mapping[str, BarStyle], in_legend: set[str], p90: dict
) -> list[dict[str, Any]]:
    tl, names, t0 = p.timeline, p.rows, p.start_ns
    axis = "" if index == 1 else str(index)
    events = tl.of_step(p.step)
    row_of = {name: i for i, name in enumerate(names)}
    work = _work_in_step(events)
    slow = {t for t, ms in work.items() if t in p90 and ms > p90[t] * 1.0001}
    predicted = is_predicted(tl)
    by_class: dict[str, list[Event]] = defaultdict(list)
    for e, cls in zip(events, span_classes(events), strict=True):
        by_class[cls].append(e)
    traces = []
    for cls, style in styles.items():
        evs = by_class.get(cls)
        if not evs:
            continue
        tracks = [track_of(tl, e) for e in evs]
        flagged = [e.task in slow and e.kind not in ("idle", "wait") for e in evs]
        marker: dict[str, Any] = {
            "color": style.colour,
            "line": {
                "width": [2 if f else 0 for f in flagged],
                "color": [SLOW_COLOUR if f else style.colour for f in flagged],
            },
        }
        if predicted:
            marker["pattern"] = {"shape": "/", "fgcolor": "white", "fgopacity": 0.6}
        texted = cls not in ("idle", "wait", "other")
        traces.append(
            {
                "type": "bar",
                "orientation": "h",
                "name": style.legend,
                "legendgroup": cls,
                "showlegend": cls not in in_legend,
                "marker": marker,
                "width": style.width,
                "base": [_r((e.start_ns - t0) * 1e-6) for e in evs],
                "x": [_r(e.duration_ns * 1e-6) for e in evs],
                "y": [row_of.get(t, len(names)) for t in tracks],
                "text": [e.task if texted else "" for e in evs],
                "textposition": "inside",
                "insidetextanchor": "middle",
                "textfont": {"size": 10},
                "customdata": [
                    [
                        e.task or "(no task)",
                        e.step,
                        e.kind,
                        _r((e.start_ns - t0) * 1e-6),
                        _r(e.duration_ns * 1e-6),
                        describe(e)
                        + (f"<br><b>longer than its p90</b> ({fmt(p90[e.task])} ms)" if f else ""),
                        track,
                    ]
                    for e, track, f in zip(evs, tracks, flagged, strict=True)
                ],
                "hovertemplate": HOVER,
                "xaxis": f"x{axis}",
                "yaxis": f"y{axis}",
            }
        )
        in_legend.add(cls)
    if tl.run.edges is not None:
        traces += _path_traces(p, axis, row_of, in_legend)
    return traces


def _path_row(tl: Timeline, lane: str, kind: str, row_of: Mapping[str, int]) -> int:
    queue = queue_lane(tl)
    if queue is not None and lane == tl.lanes[queue] and kind in QUEUE_SPLIT:
        return row_of.get(QUEUE_SPLIT[kind], row_of.get(lane, 0))
    return row_of.get(lane, 0)


def _path_traces(p: Panel, axis: str, row_of: Mapping[str, int], in_legend: set[str]) -> list:
    path = complete_critical_path(p.timeline, p.step)
    spans = path["spans"]
    if not spans:
        return []
    rows = [_path_row(p.timeline, s["lane"], s["kind"], row_of) for s in spans]
    out: list[dict[str, Any]] = [
        {
            "type": "bar",
            "orientation": "h",
            "name": "critical path",
            "legendgroup": "critical path",
            "showlegend": "critical path" not in in_legend,
            "marker": {"color": "rgba(0,0,0,0)", "line": {"width": 2.5, "color": PATH_COLOUR}},
            "width": 0.95,
            "base": [_r(s["start_ms"]) for s in spans],
            "x": [_r(s["end_ms"] - s["start_ms"]) for s in spans],
            "y": rows,
            "hovertemplate": "on the critical path: %{customdata}<extra></extra>",
            "customdata": [f"{s['task']} ({s['kind']})" for s in spans],
            "xaxis": f"x{axis}",
            "yaxis": f"y{axis}",
            "meta": "critical-path",
        }
    ]
    xs: list[float | None] = []
    ys: list[float | None] = []
    texts: list[str | None] = []
    lane_row = {s["lane"]: r for s, r in zip(spans, rows, strict=True)}
    for link in path["links"]:
        y0 = lane_row.get(link["from_lane"], lane_row.get(link["to_lane"], 0))
        y1 = lane_row.get(link["to_lane"], y0)
        label = f"{link['cause']}: {fmt(link['end_ms'] - link['start_ms'])} ms"
        xs += [_r(link["start_ms"]), _r(link["end_ms"]), None]
        ys += [y0, y1, None]
        texts += [label, label, None]
    if xs:
        out.append(
            {
                "type": "scatter",
                "mode": "lines+markers",
                "name": "critical path: waits",
                "legendgroup": "critical path",
                "showlegend": "critical path: waits" not in in_legend,
                "line": {"color": PATH_COLOUR, "width": 2, "dash": "dot"},
                "marker": {"size": 5, "color": PATH_COLOUR},
                "x": xs,
                "y": ys,
                "text": texts,
                "hovertemplate": "%{text}<extra>critical path</extra>",
                "xaxis": f"x{axis}",
                "yaxis": f"y{axis}",
                "meta": "critical-path-waits",
            }
        )
    in_legend.update({"critical path", "critical path: waits"})
    return out


def figure_dict(
    panels: Sequence[Panel],
    extent_ms: float | None = None,
    p90s: Sequence[dict[str, float]] | None = None,
) -> dict[str, Any]:
    """The report's timelines figure as plotly data: ``{"data": [...], "layout": {...}}``
    with one panel per :class:`Panel`, top to bottom, on one shared x axis in ms from
    the shown step's start, fixed to ``[0, extent_ms]`` (default: the longest shown
    step) in every panel. Rows are numbered from 0 at the top; the y axes' tick texts
    name them. ``p90s``: each panel's :func:`p90_by_task`, when the caller has them
    (a page draws every kept step of the same timelines)."""
    extent = float(extent_ms) if extent_ms is not None else max(p.duration_ms for p in panels)
    if not extent > 0:
        raise ValueError(f"extent_ms must be positive, got {extent}")
    n = len(panels)
    heights = [max(len(p.rows), 1) * ROW_HEIGHT_PX for p in panels]
    plot_px = sum(heights) + (n - 1) * PANEL_GAP_PX
    height = plot_px + MARGIN_PX
    styles = class_styles([p.timeline.of_step(p.step) for p in panels])
    data: list[dict[str, Any]] = []
    in_legend: set[str] = set()
    layout: dict[str, Any] = {
        "barmode": "overlay",
        "height": height,
        "legend": {"orientation": "h", "yanchor": "bottom", "y": 1.0 + 40 / height, "x": 0},
        "margin": {"l": 110, "r": 20, "t": 80, "b": 50},
        "plot_bgcolor": "white",
        "hoverlabel": {"align": "left"},
        "uniformtext": {"minsize": 8, "mode": "hide"},
        "annotations": [],
        "shapes": [],
    }
    top = plot_px
    for i, p in enumerate(panels, start=1):
        axis = "" if i == 1 else str(i)
        low = top - heights[i - 1]
        domain = [low / plot_px, top / plot_px]
        top = low - PANEL_GAP_PX
        p90 = p90s[i - 1] if p90s is not None else p90_by_task(p.timeline)
        data += _panel_traces(p, i, styles, in_legend, p90)
        names = p.rows
        layout[f"yaxis{axis}"] = {
            "domain": domain,
            "anchor": f"x{axis}",
            "tickmode": "array",
            "tickvals": list(range(len(names))),
            "ticktext": [_row_label(p.timeline, name) for name in names],
            "range": [len(names) - 0.5, -0.5],
            "fixedrange": True,
            "showgrid": False,
            "zeroline": False,
        }
        layout[f"xaxis{axis}"] = {
            "anchor": f"y{axis}",
            "range": [0, extent],
            "showticklabels": True,
            "zeroline": False,
            **({"matches": "x"} if i > 1 else {}),
            **({"title": {"text": "time in step (ms)"}} if i == n else {}),
        }
        layout["annotations"].append(
            {
                "text": panel_title(p.label, p.timeline, p.step, p.source),
                "xref": "paper",
                "yref": "paper",
                "x": 0.5,
                "y": domain[1],
                "xanchor": "center",
                "yanchor": "bottom",
                "showarrow": False,
                "font": {"size": 14},
            }
        )
        if is_predicted(p.timeline):
            layout["shapes"].append(
                {
                    "type": "rect",
                    "xref": "paper",
                    "yref": "paper",
                    "x0": 0,
                    "x1": 1,
                    "y0": domain[0],
                    "y1": domain[1],
                    "fillcolor": PREDICTED_TINT,
                    "line": {"width": 1, "color": "#d4a000", "dash": "dash"},
                    "layer": "below",
                    "name": "predicted",
                }
            )
        if p.duration_ms < extent:
            layout["shapes"].append(
                {
                    "type": "line",
                    "xref": f"x{axis}",
                    "yref": f"y{axis} domain",
                    "x0": p.duration_ms,
                    "x1": p.duration_ms,
                    "y0": 0,
                    "y1": 1,
                    "line": {"dash": "dot", "width": 1, "color": "#555"},
                }
            )
    data.append(
        {
            "type": "scatter",
            "mode": "markers",
            "name": "longer than its task's p90",
            "x": [None],
            "y": [None],
            "marker": {
                "symbol": "square-open",
                "size": 12,
                "color": SLOW_COLOUR,
                "line": {"width": 2},
            },
            "hoverinfo": "skip",
        }
    )
    return {"data": data, "layout": layout}


def report_figure(
    timelines: Sequence[tuple[str, Timeline]],
    step: str | int = "median",
    extent_ms: float | None = None,
    title: str | None = None,
    follows: Mapping[str, str] | None = None,
) -> go.Figure:
    """:func:`figure_dict` of :func:`make_panels` as a ``plotly.graph_objects.Figure``."""
    import plotly.graph_objects as go

    fig = figure_dict(make_panels(timelines, step, follows), extent_ms)
    if title:
        fig["layout"]["title"] = {"text": html.escape(title)}
        fig["layout"]["margin"]["t"] = 110
    return go.Figure(fig)
