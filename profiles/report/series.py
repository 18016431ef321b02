"""The whole run at a glance: every kept measured step's time stacked by what its lanes
did (:func:`~profiles.report.steps.step_breakdown`), and for a trimmed timeline the
recorder's downsampled series of every step (mean per block as a line, min-max band).
Clicking a bar redraws the timelines at that step (the page's script)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from typing import Any

from ..aggregate import StepSeries
from ..stats import default_skip_steps, measured_steps
from ..timeline import Timeline
from .steps import BREAKDOWN_PARTS, NO_SPAN, step_breakdown

#: Idle causes drawn apart in the series (the largest over the timeline's steps); the
#: others are summed as "idle: other".
SERIES_CAUSES = 4

PART_COLOURS = {
    "CPU work": "#2ca02c",
    "device work": "#1f5fbf",
    "GPU dispatch": "#8db9ea",
    "wait on GPU": "#a8a8a8",
    NO_SPAN: "#f0f0f0",
    "idle: other": "#c7c7c7",
}
IDLE_COLOURS = ("#fdae6b", "#fd8d3c", "#e6550d", "#a63603")


def breakdown_rows(tl: Timeline) -> tuple[list[int], dict[str, list[float]]]:
    """The kept measured steps and, per part, its ms in each (idle causes beyond the
    :data:`SERIES_CAUSES` largest summed as ``idle: other``)."""
    steps = [s for s, _, _ in measured_steps(tl, default_skip_steps(tl))]
    per_step = [step_breakdown(tl, s) for s in steps]
    idle_total: dict[str, float] = defaultdict(float)
    for parts in per_step:
        for k, v in parts.items():
            if k.startswith("idle: "):
                idle_total[k] += v
    kept = [k for k, _ in sorted(idle_total.items(), key=lambda kv: -kv[1])[:SERIES_CAUSES]]
    names = [*BREAKDOWN_PARTS, *kept, "idle: other", "other", NO_SPAN]
    out: dict[str, list[float]] = {n: [] for n in names}
    for parts in per_step:
        row: dict[str, float] = defaultdict(float)
        for k, v in parts.items():
            row["idle: other" if k.startswith("idle: ") and k not in kept else k] += v
        for n in names:
            out[n].append(round(row.get(n, 0.0), 5))
    return steps, {n: v for n, v in out.items() if any(v)}


def series_figure(label: str, tl: Timeline, div_id: str) -> dict[str, Any]:
    """A plotly figure (plain dict) of ``tl``'s step series: stacked bars of the kept
    measured steps (:func:`breakdown_rows`) and, for a trimmed timeline, the whole run's
    block means and min-max band."""
    steps, parts = breakdown_rows(tl)
    data: list[dict[str, Any]] = []
    idle_i = 0
    for name, values in parts.items():
        colour = PART_COLOURS.get(name)
        if colour is None:
            colour = IDLE_COLOURS[idle_i % len(IDLE_COLOURS)] if name.startswith("idle") else "#bbb"
            idle_i += name.startswith("idle")
        data.append(
            {
                "type": "bar",
                "name": name,
                "x": steps,
                "y": values,
                "marker": {"color": colour},
                "hovertemplate": "step %{x}: %{y:.3f} ms<extra>%{fullData.name}</extra>",
            }
        )
    if tl.aggregates is not None and tl.trimmed:
        rows = StepSeries.from_dict(tl.aggregates["series"]).all_rows()
        first = [r[0] for r in rows]
        data.append(
            {
                "type": "scatter",
                "x": first + first[::-1],
                "y": [round(r[4] * 1e-6, 5) for r in rows]
                + [round(r[2] * 1e-6, 5) for r in rows][::-1],
                "fill": "toself",
                "line": {"width": 0},
                "opacity": 0.25,
                "name": "whole run: min-max per block",
                "hoverinfo": "skip",
            }
        )
        data.append(
            {
                "type": "scatter",
                "x": first,
                "y": [round(r[3] / r[1] * 1e-6, 5) for r in rows],
                "mode": "lines",
                "name": "whole run: mean per block",
            }
        )
    layout = {
        "barmode": "stack",
        "bargap": 0.05,
        "height": 300,
        "margin": {"l": 60, "r": 20, "t": 40, "b": 50},
        "title": {"text": f"Step time over the run by cause: {label} (click a step to draw it)"},
        "xaxis": {"title": {"text": "step"}},
        "yaxis": {"title": {"text": "ms (mean over lanes)"}},
        "plot_bgcolor": "white",
        "legend": {"font": {"size": 10}},
        "meta": div_id,
    }
    return {"data": data, "layout": layout}


def series_figures(timelines: Sequence[tuple[str, Timeline]]) -> list[tuple[str, dict]]:
    """``(div id, figure)`` of each timeline's :func:`series_figure`."""
    return [
        (f"series-{i}", series_figure(label, tl, f"series-{i}"))
        for i, (label, tl) in enumerate(timelines)
    ]
