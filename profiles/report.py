"""HTML reports: timelines of one step in the style of Figure 4 of the seed paper, with
tables of step times, task times, utilisation, idle time, overlap and critical path.

:func:`write_report` writes one self-contained HTML file (plotly.js inlined, so it opens
offline). It stacks one panel per timeline on one time axis, in ms from the start of the
step shown, with the same extent for every panel. A panel has one row per lane: the GPU
control thread (or the serial executor's thread), each CPU worker, the OpenCL queue
(kernels), and rows for the queue's copies and maps where the timeline has some. GPU work
is blue (kernels dark, dispatch light), CPU work green and red, alternating between
consecutive task families (the name before any ``[``) so that neighbouring phases stand
apart, and idle, wait, copy and map spans are grays. :func:`report_figure` returns the
plotly figure alone.

A trimmed timeline (a long run of which the recorder kept a window of steps) is drawn
from its kept steps: the step shown is one of them (the median of the kept steps by
default), and asking for another is an error that names the kept steps. Its tables
come from the aggregates of every step of the run (``profiles.stats.whole_run``),
labelled so, and a chart shows the step time over the whole run (min, mean and max per
block of steps).

plotly is imported when a figure is made, so ``import profiles`` stays light.
"""

from __future__ import annotations

import html
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from taskgraph import GPU_LANE_NAME
from taskgraph.task import task_family

from .aggregate import RunAggregates, StepSeries
from .stats import (
    critical_path,
    default_skip_steps,
    idle_by_cause,
    measured_steps,
    median_step,
    overlap_fraction,
    percentiles,
    queue_lane,
    task_stats,
    unrecorded_ms,
    utilisation,
    whole_run,
)
from .timeline import Event, Timeline
from .trace import QUEUE_SPLIT, track_of

if TYPE_CHECKING:
    import plotly.graph_objects as go

#: Names of lanes drawn first in a panel: threads that dispatch GPU work.
CONTROL_LANES = (GPU_LANE_NAME, "serial")


@dataclass(frozen=True)
class BarStyle:
    """How one class of spans is drawn: its legend name, colour and bar thickness (in
    rows)."""

    legend: str
    colour: str
    width: float = 0.8


#: Span classes in legend order. ``cpu_even``/``cpu_odd``: CPU work of the 1st, 3rd, ...
#: and the 2nd, 4th, ... task family to appear in the step.
STYLES: dict[str, BarStyle] = {
    "gpu_kernel": BarStyle("GPU kernel", "#1f5fbf"),
    "dispatch": BarStyle("GPU dispatch", "#8db9ea"),
    "cpu_even": BarStyle("CPU work, phase 1, 3, ...", "#2ca02c"),
    "cpu_odd": BarStyle("CPU work, phase 2, 4, ...", "#d62728"),
    "copy": BarStyle("copy", "#7a7a7a"),
    "map": BarStyle("map/unmap", "#4d4d4d"),
    "wait": BarStyle("wait on GPU", "#a8a8a8", 0.5),
    "idle": BarStyle("idle", "#d9d9d9", 0.5),
    "other": BarStyle("other", "#bdbdbd"),
}

ROW_HEIGHT_PX = 28
PANEL_GAP_PX = 70
MARGIN_PX = 150

HOVER = (
    "<b>%{customdata[0]}</b> (%{customdata[2]})<br>"
    "step %{customdata[1]}, %{customdata[6]}<br>"
    "start %{customdata[3]:.3f} ms, duration %{customdata[4]:.3f} ms"
    "<br>%{customdata[5]}<extra>%{fullData.name}</extra>"
)


# -- what is drawn -----------------------------------------------------------------------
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


def span_classes(events: Sequence[Event]) -> list[str]:
    """The :data:`STYLES` key of each event. CPU spans alternate between ``cpu_even`` and
    ``cpu_odd`` by task family, families numbered in the order they first start."""
    families: dict[str, int] = {}
    for e in sorted(events, key=lambda e: (e.start_ns, e.lane)):
        if e.kind == "cpu":
            families.setdefault(task_family(e.task), len(families))
    out = []
    for e in events:
        if e.kind == "cpu":
            out.append("cpu_odd" if families[task_family(e.task)] % 2 else "cpu_even")
        else:
            out.append(e.kind if e.kind in STYLES else "other")
    return out


def _describe(e: Event) -> str:
    if e.kind == "idle":
        if e.detail:
            return f"waiting for {html.escape(e.detail)} (then ran {html.escape(e.task)})"
        return f"ready from the step's start (then ran {html.escape(e.task)})"
    if e.kind == "wait":
        return f"blocked on the OpenCL events of {html.escape(e.task)}"
    return html.escape(e.detail) if e.detail else ""


def shown_step(timeline: Timeline, step: str | int = "median") -> int:
    """The step a report shows: ``"median"`` is :func:`~profiles.stats.median_step` (first
    step skipped as warm-up when there are more than 3), an int is that step number.

    Raises:
        ValueError: for an unknown step or a timeline with no completed step.
    """
    if step == "median":
        return median_step(timeline)
    try:
        if isinstance(step, (bool, str)):
            raise TypeError
        step = operator.index(step)  # an int, numpy's included
    except TypeError:
        raise ValueError(f"step must be 'median' or a step number, got {step!r}") from None
    if step not in {s for s, _, _ in timeline.steps}:
        if timeline.trimmed:
            assert timeline.aggregates is not None  # trimmed implies it
            raise ValueError(
                f"step {step} is not kept in this timeline: of the run's "
                f"{timeline.aggregates['steps']} steps the recorder kept the events of steps "
                f"{timeline.kept_steps_text()} (Recorder keep_first / keep_last)"
            )
        raise ValueError(
            f"step {step} is not a completed step of this timeline "
            f"(steps {timeline.kept_steps_text()})"
        )
    return step


def _step_window(timeline: Timeline, step: int) -> tuple[int, int]:
    for s, start, end in timeline.steps:
        if s == step:
            return start, end
    raise ValueError(f"no step {step}")


def panel_title(label: str, timeline: Timeline, step: int) -> str:
    start, end = _step_window(timeline, step)
    facts = [str(v) for v in (timeline.run.mode, timeline.run.device) if v]
    text = f"<b>{html.escape(label)}</b>: step {step}, {(end - start) * 1e-6:.2f} ms"
    if facts:
        text += " · " + html.escape(", ".join(facts))
    if timeline.run.predicted:
        text += " · <i>PREDICTED (replay, not measured)</i>"
    return text


@dataclass(frozen=True)
class Panel:
    """One timeline of a report: its label, the step shown, its rows and the step's
    start (ns) and duration (ms)."""

    label: str
    timeline: Timeline
    step: int
    rows: list[str]
    start_ns: int
    duration_ms: float

    @classmethod
    def of(cls, label: str, timeline: Timeline, step: str | int) -> Panel:
        shown = shown_step(timeline, step)
        start, end = _step_window(timeline, shown)
        return cls(label, timeline, shown, panel_rows(timeline), start, (end - start) * 1e-6)


def report_figure(
    timelines: Sequence[tuple[str, Timeline]],
    step: str | int = "median",
    extent_ms: float | None = None,
    title: str | None = None,
) -> go.Figure:
    """The report's plotly figure: one panel per ``(label, timeline)``, top to bottom,
    on one shared x axis in ms from the shown step's start, fixed to ``[0, extent_ms]``
    (default: the longest shown step) in every panel. One ``go.Bar`` trace per panel and
    span class (:data:`STYLES`), each class in the legend once. Rows are numbered from
    0 at the top; the y axes' tick texts name them (:func:`panel_rows`)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    if not timelines:
        raise ValueError("a report needs at least one (label, timeline)")
    panels = [Panel.of(label, tl, step) for label, tl in timelines]
    extent = float(extent_ms) if extent_ms is not None else max(p.duration_ms for p in panels)
    if not extent > 0:
        raise ValueError(f"extent_ms must be positive, got {extent}")
    n = len(panels)
    rows_px = sum(max(len(p.rows), 1) for p in panels) * ROW_HEIGHT_PX
    height = rows_px + (n - 1) * PANEL_GAP_PX + MARGIN_PX
    fig = make_subplots(
        rows=n,
        cols=1,
        shared_xaxes=True,
        vertical_spacing=PANEL_GAP_PX / (rows_px + (n - 1) * PANEL_GAP_PX) if n > 1 else 0,
        row_heights=[max(len(p.rows), 1) for p in panels],
        subplot_titles=[panel_title(p.label, p.timeline, p.step) for p in panels],
    )
    in_legend: set[str] = set()
    for panel, p in enumerate(panels, start=1):
        tl, names, t0 = p.timeline, p.rows, p.start_ns
        events = tl.of_step(p.step)
        row_of = {name: i for i, name in enumerate(names)}
        by_class: dict[str, list[Event]] = {}
        for e, cls in zip(events, span_classes(events), strict=True):
            by_class.setdefault(cls, []).append(e)
        for cls, style in STYLES.items():
            evs = by_class.get(cls)
            if not evs:
                continue
            tracks = [track_of(tl, e) for e in evs]
            fig.add_trace(
                go.Bar(
                    orientation="h",
                    name=style.legend,
                    legendgroup=cls,
                    showlegend=cls not in in_legend,
                    marker={"color": style.colour, "line": {"width": 0}},
                    width=style.width,
                    base=[(e.start_ns - t0) * 1e-6 for e in evs],
                    x=[e.duration_ns * 1e-6 for e in evs],
                    y=[row_of.get(t, len(names)) for t in tracks],
                    customdata=[
                        [
                            e.task,
                            e.step,
                            e.kind,
                            (e.start_ns - t0) * 1e-6,
                            e.duration_ns * 1e-6,
                            _describe(e),
                            track,
                        ]
                        for e, track in zip(evs, tracks, strict=True)
                    ],
                    hovertemplate=HOVER,
                ),
                row=panel,
                col=1,
            )
            in_legend.add(cls)
        fig.update_yaxes(
            tickmode="array",
            tickvals=list(range(len(names))),
            ticktext=[_row_label(tl, name) for name in names],
            range=[len(names) - 0.5, -0.5],
            fixedrange=True,
            showgrid=False,
            zeroline=False,
            row=panel,
            col=1,
        )
        if p.duration_ms < extent:
            fig.add_vline(
                x=p.duration_ms,
                line={"dash": "dot", "width": 1, "color": "#555"},
                row=panel,
                col=1,
            )
    fig.update_xaxes(range=[0, extent], showticklabels=True, zeroline=False)
    fig.update_xaxes(title_text="time in step (ms)", row=n, col=1)
    fig.update_layout(
        barmode="overlay",
        height=height,
        title={"text": html.escape(title) if title else None},
        legend={"orientation": "h", "yanchor": "bottom", "y": 1.0 + 40 / height, "x": 0},
        margin={"l": 110, "r": 20, "t": 110 if title else 80, "b": 50},
        plot_bgcolor="white",
        hoverlabel={"align": "left"},
    )
    return fig


# -- tables ------------------------------------------------------------------------------
def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], css: str = "") -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"<td class='num'>{v:.3f}</td>"
        if isinstance(v, int):
            return f"<td class='num'>{v}</td>"
        return f"<td>{html.escape(str(v))}</td>"

    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(cell(v) for v in r) + "</tr>" for r in rows)
    return f"<table class='{css}'><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _step_times(tl: Timeline) -> tuple[dict[str, float], int, int]:
    skip = default_skip_steps(tl)
    ms = [(end - start) * 1e-6 for _, start, end in measured_steps(tl, skip)]
    return percentiles(ms), len(ms), skip


def run_stats(tl: Timeline) -> tuple[RunAggregates | None, str]:
    """The whole run's statistics of a trimmed timeline, warm-up left out as in
    :func:`shown_step` when its steps are kept (else with it, said in the note), or
    ``(None, "")`` for a timeline that holds every step of its run."""
    if not tl.trimmed:
        return None, ""
    skip = default_skip_steps(tl)
    try:
        agg = whole_run(tl, skip)
        left_out = f"steps before {skip} left out as warm-up"
    except ValueError:
        agg = whole_run(tl, 0)
        left_out = "warm-up included: its steps were not kept"
    note = (
        f"Statistics of all {agg.steps} measured steps of the run ({left_out}), from the "
        "recorder's aggregates (quantiles within 0.5 %); the figure and the critical path "
        f"come from the steps whose events were kept: {tl.kept_steps_text()}."
    )
    return agg, note


def _task_rows(stats: Mapping[str, Mapping[str, Any]]) -> list[list[Any]]:
    return [
        [t, ", ".join(s["lanes"]), s["median_ms"], s["p90_ms"], s["steps"]]
        for t, s in stats.items()
    ]


def timeline_tables(label: str, timeline: Timeline, step: int) -> str:
    """HTML of one timeline's tables (statistics over the measured steps, warm-up left
    out as in :func:`shown_step`, of the whole run for a trimmed timeline; critical path
    of ``step``)."""
    tl = timeline
    p, count, skip = _step_times(tl)
    skipped = len(tl.steps) - count
    agg, note = run_stats(tl)
    parts = [f"<h2>{html.escape(label)}</h2>"]
    if tl.run.predicted:
        parts.append("<p class='predicted'>Predicted timeline (a replay), not a measurement.</p>")
    run = tl.run
    facts: dict[str, Any] = {"graph": tl.graph, "executor": tl.executor}
    facts.update({"scene": run.scene, "mode": run.mode})
    facts.update({"device": run.device, "cpu_workers": run.cpu_workers})
    parts.append(
        "<p class='facts'>"
        + " · ".join(f"{html.escape(k)}: {html.escape(str(v))}" for k, v in facts.items() if v)
        + "</p>"
    )
    if agg is not None:
        parts.append(f"<p class='window'>{html.escape(note)}</p>")
    start, end = _step_window(tl, step)
    parts.append("<h3>Step time (ms)</h3>")
    header = ["steps", "steps measured", "warm-up left out", "median", "p10", "p90"]
    rows = [["kept", count, skipped, p["median"], p["p10"], p["p90"]]]
    if agg is not None:
        assert tl.aggregates is not None  # agg comes from them
        whole = agg.step_ms()
        left = tl.aggregates["steps"] - agg.steps
        rows.insert(0, ["whole run", agg.steps, left, whole["median"], whole["p10"], whole["p90"]])
    parts.append(_table(header, rows))
    parts.append(f"<p>Shown: step {step}, {(end - start) * 1e-6:.3f} ms.</p>")
    overlap = agg.overlap_fraction() if agg is not None else overlap_fraction(tl, skip)
    parts.append(
        f"<p>CPU/GPU overlap: <b>{overlap:.1%}</b> of the step (median over steps) has a "
        "CPU task and the device (kernel or copy) busy at once.</p>"
    )
    parts.append("<h3>Tasks (work time per step, ms)</h3>")
    stats = agg.task_stats() if agg is not None else task_stats(tl, skip)
    parts.append(_table(["task", "lanes", "median", "p90", "steps"], _task_rows(stats)))
    parts.append("<h3>Lanes</h3>")
    if agg is not None:
        util, idle, gaps = agg.utilisation(), agg.idle_by_cause(), agg.unrecorded_ms()
    else:
        util, idle, gaps = utilisation(tl, skip), idle_by_cause(tl, skip), unrecorded_ms(tl, skip)
    parts.append(
        _table(
            ["lane", "busy (%)", "idle + wait (ms/step)", "no span (ms/step)"],
            [
                [lane, 100 * util[lane], sum(idle[lane].values(), 0.0), gaps[lane]]
                for lane in tl.lanes
            ],
        )
    )
    parts.append("<h3>Idle and wait by cause (ms per step, mean)</h3>")
    idle_rows = [[lane, c, ms] for lane, causes in idle.items() for c, ms in causes.items()]
    parts.append(
        _table(["lane", "waiting for", "ms/step"], idle_rows)
        if idle_rows
        else "<p>No idle or wait spans.</p>"
    )
    parts.append(f"<h3>Critical path of step {step} (ms from its start)</h3>")
    if tl.run.edges is not None:
        path = critical_path(tl, step)
        parts.append(
            _table(
                ["#", "task", "lane", "start", "end", "work span", "gap before"],
                [
                    [
                        i,
                        c["task"],
                        c["lane"],
                        c["start_ms"],
                        c["end_ms"],
                        c["end_ms"] - c["start_ms"],
                        c["gap_ms"],
                    ]
                    for i, c in enumerate(path, start=1)
                ],
            )
        )
        gaps_total = sum(c["gap_ms"] for c in path)
        parts.append(
            f"<p>Gaps on the path (scheduling latency and synchronisation): "
            f"<b>{gaps_total:.3f} ms</b>.</p>"
        )
    else:
        parts.append("<p>Not available: the timeline has no dependency edges.</p>")
    return "<section>" + "".join(parts) + "</section>"


def series_figure(timelines: Sequence[tuple[str, Timeline]]) -> go.Figure | None:
    """Step time over the whole run, from each timeline's aggregates: the mean of each
    block of steps as a line, min and max as a band (ms against the block's first step);
    None when no timeline has aggregates."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for label, tl in timelines:
        if tl.aggregates is None:
            continue
        rows = StepSeries.from_dict(tl.aggregates["series"]).all_rows()
        first = [r[0] for r in rows]
        fig.add_trace(
            go.Scatter(
                x=first + first[::-1],
                y=[r[4] * 1e-6 for r in rows] + [r[2] * 1e-6 for r in rows][::-1],
                fill="toself",
                line={"width": 0},
                opacity=0.25,
                name=f"{label}: min-max",
                hoverinfo="skip",
            )
        )
        fig.add_trace(
            go.Scatter(
                x=first,
                y=[r[3] / r[1] * 1e-6 for r in rows],
                mode="lines",
                name=f"{label}: mean",
            )
        )
    if not fig.data:
        return None
    fig.update_layout(
        height=320,
        margin={"l": 60, "r": 20, "t": 40, "b": 50},
        title={"text": "Step time over the run (per block of steps)"},
        xaxis_title="step",
        yaxis_title="ms",
        plot_bgcolor="white",
    )
    return fig


CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; margin: 0.3em 0 1em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 2px 8px; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f2f2f2; }
section { border-top: 2px solid #ddd; margin-top: 1.5em; }
.predicted { color: #b00; font-weight: bold; }
.facts { color: #555; }
.window { color: #335; background: #eef2fa; padding: 4px 8px; }
"""


def write_report(
    timelines: Sequence[tuple[str, Timeline]],
    path: str | Path,
    step: str | int = "median",
    extent_ms: float | None = None,
    title: str | None = None,
) -> Path:
    """Write the HTML report of ``(label, timeline)`` pairs to ``path``; returns the path.

    Args:
        timelines: one panel per pair, in this order, top to bottom.
        path: the HTML file to write (folders are created).
        step: ``"median"`` (each timeline's median step, warm-up left out) or the step
            number to show of every timeline.
        extent_ms: the time axis' extent in ms (default: the longest shown step).
        title: the report's title (default: "hetsim timelines").
    """
    title = title or "hetsim timelines"
    fig = report_figure(timelines, step=step, extent_ms=extent_ms)  # the page has the title
    panels = [Panel.of(label, tl, step) for label, tl in timelines]
    figure_html = fig.to_html(
        full_html=False,
        include_plotlyjs=True,
        config={"displaylogo": False, "responsive": True},
        default_height=f"{fig.layout.height}px",
    )
    summary_rows = []
    for p in panels:
        agg, _ = run_stats(p.timeline)
        if agg is not None:
            times, overlap, steps = agg.step_ms(), agg.overlap_fraction(), agg.steps
        else:
            times, steps, skip = _step_times(p.timeline)
            overlap = overlap_fraction(p.timeline, skip)
        summary_rows.append(
            [p.label, p.step, steps, times["median"], times["p10"], times["p90"], 100 * overlap]
        )
    summary = _table(
        [
            "timeline",
            "shown step",
            "steps measured",
            "median step (ms)",
            "p10",
            "p90",
            "CPU/GPU overlap (%)",
        ],
        summary_rows,
    )
    series = series_figure(timelines)
    if series is not None:
        figure_html += series.to_html(
            full_html=False, include_plotlyjs=False, config={"displaylogo": False}
        )
    tables = "".join(timeline_tables(p.label, p.timeline, p.step) for p in panels)
    page = (
        "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>"
        f"<h1>{html.escape(title)}</h1>"
        "<p>One step per timeline, in ms from the step's start, on one time axis. "
        "Hover over a span for its task, kind, times and what it waited for.</p>"
        f"{figure_html}{summary}{tables}</body></html>\n"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page, encoding="utf-8")
    return path
