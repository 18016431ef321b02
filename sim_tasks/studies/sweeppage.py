"""The sweep's page (``speed_vs_error.html``): what each setting costs against each
error, and which setting to pick.

One panel per error metric (cost in s of run per simulated s on x, the error on y, both
log), every point labelled by its setting (time step as ``t_c/n``, precision, sort) and
given its cost spread as an error bar: p10 to p90 of the step time over the measured
steps, or the range over cost blocks where the sweep measured several
(``step_ms_blocks``). An error of exactly 0 cannot sit on a log axis: it is drawn as a
downward triangle on the panel's floor, its hover saying 0 (a panel whose errors are all
0 is linear). Above the panels a box names the setting to pick: the cheapest that meets
the scene's ``[accuracy]`` targets (:func:`~sim_tasks.studies.sweep.choose_setting`), or
without targets each metric's knee, the point of its Pareto front farthest (in log-log
distance) from the chord between the front's cheapest and most accurate ends. A table
of every setting follows, the pick highlighted.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

from ..app.outputs import atomic_write

#: The unit of each error metric, for its y axis title.
METRIC_UNITS = {
    "max_overlap": "overlap / small radius",
    "energy_drift": "|E/E0 - 1|",
    "restitution_error": "|e/e_analytic - 1|",
    "contact_time_error": "|t_c/t_c analytic - 1|",
    "resting_error": "|overlap/(m g/k) - 1|",
    "deviation": "small radii",
}
COLOURS = {"float32": "#1f77b4", "float64": "#d62728"}
COLUMNS = 3


def short_label(s: dict[str, Any]) -> str:
    """A setting in a few characters: ``"t_c/20 f32 sort"`` (``"nosort"`` when off)."""
    precision = "f32" if s["precision"] == "float32" else "f64"
    return f"t_c/{s['steps_per_contact']:g} {precision} {'sort' if s['sort'] else 'nosort'}"


def cost_s(s: dict[str, Any]) -> float:
    """A setting's cost in s of run per simulated s."""
    return s["ms_per_sim_s"] / 1000.0


def cost_range(s: dict[str, Any]) -> tuple[float, float]:
    """``(low, high)`` of a setting's cost (s per simulated s): the range over its cost
    blocks when the sweep kept them, else its step's p10 and p90 scaled like the median."""
    per_ms = cost_s(s) / s["step_ms"] if s["step_ms"] > 0 else 0.0
    blocks = s.get("step_ms_blocks")
    if blocks:
        return min(blocks) * per_ms, max(blocks) * per_ms
    return s.get("step_ms_p10", s["step_ms"]) * per_ms, s.get("step_ms_p90", s["step_ms"]) * per_ms


def knee(sweep: dict[str, Any], metric: str) -> dict[str, Any] | None:
    """The knee of ``metric``'s Pareto front (module docstring); its only point when it
    has one or two, None when it is empty or its errors are not all positive and finite."""
    front = [sweep["settings"][i] for i in sweep["pareto"].get(metric, [])]
    points = [(math.log10(cost_s(s)), s[metric]) for s in front if cost_s(s) > 0]
    if not points or any(not (math.isfinite(e) and e > 0) for _, e in points):
        return front[-1] if front else None
    if len(points) <= 2:
        return front[-1]
    xy = [(x, math.log10(e)) for x, e in points]
    (x0, y0), (x1, y1) = xy[0], xy[-1]
    norm = math.hypot(x1 - x0, y1 - y0) or 1.0
    distance = [abs((x1 - x0) * (y0 - y) - (x0 - x) * (y1 - y0)) / norm for x, y in xy]
    return front[max(range(len(front)), key=distance.__getitem__)]


def pick(sweep: dict[str, Any], targets: dict[str, float] | None) -> tuple[str, list[dict]]:
    """The box's HTML and the settings it names (for the table's highlight)."""
    from .sweep import choose_setting, label

    esc = html.escape
    if targets:
        try:
            chosen = choose_setting(sweep, targets)
        except Exception as exc:  # SceneError / InputFileError: said in the box
            return f"<b>No setting meets the scene's [accuracy] targets</b>: {esc(str(exc))}", []
        met = ", ".join(f"{m} {chosen[m]:.3g} &le; {v:g}" for m, v in targets.items())
        text = (
            f"<b>Pick {esc(label(chosen))}</b>: the cheapest measured setting that meets the "
            f"scene's [accuracy] targets ({met}), {chosen['step_ms']:.3g} ms a step, "
            f"{cost_s(chosen):.3g} s per simulated s."
        )
        return text, [chosen]
    rows, named = [], []
    for metric in sweep["pareto"]:
        k = knee(sweep, metric)
        if k is not None:
            rows.append(f"<li>{esc(metric)}: {esc(label(k))} ({k[metric]:.3g})</li>")
            named.append(k)
    text = (
        "<b>No [accuracy] targets in the scene</b>: the knee of each metric's front "
        "(past it, accuracy costs most), for a starting point:<ul>" + "".join(rows) + "</ul>"
    )
    return text, named


def _error_text(error: float) -> str:
    """An error for the table: "0" when exact, "unbounded" for a missed probe contact."""
    if error == 0:
        return "0"
    return "unbounded" if math.isinf(error) else f"{error:.3g}"


def settings_table(sweep: dict[str, Any], picked: list[dict]) -> str:
    """Every setting as an HTML table row, the picked ones in class ``picked``."""
    metrics = list(sweep["pareto"])
    head = ["time step", "precision", "sort", "mode", "workers", "ms/step (p10-p90)", "s per sim s"]
    out = ['<table id="settings"><thead><tr>']
    out += [f"<th>{html.escape(h)}</th>" for h in head + metrics]
    out.append("</tr></thead><tbody>")
    for s in sweep["settings"]:
        cls = ' class="picked"' if any(s is p for p in picked) else ""
        cells = [
            f"t_c/{s['steps_per_contact']:g}" + (f" ({s['dt_s']:.3g} s)" if "dt_s" in s else ""),
            s["precision"],
            "on" if s["sort"] else "off",
            s["mode"],
            str(s["cpu_workers"]),
            f"{s['step_ms']:.3g} ({s.get('step_ms_p10', math.nan):.3g}-"
            f"{s.get('step_ms_p90', math.nan):.3g})",
            f"{cost_s(s):.3g}",
            *[_error_text(s.get(m, math.nan)) for m in metrics],
        ]
        out.append(f"<tr{cls}>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def figure(sweep: dict[str, Any]):
    """The panels (a plotly figure; module docstring)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    from .sweep import label

    metrics = list(sweep["pareto"])
    rows = max(1, math.ceil(len(metrics) / COLUMNS))
    cols = min(COLUMNS, max(1, len(metrics)))
    fig = make_subplots(
        rows=rows,
        cols=cols,
        subplot_titles=metrics,
        horizontal_spacing=0.08,
        vertical_spacing=0.16,
    )
    settings = sweep["settings"]
    for i, metric in enumerate(metrics):
        row, col = i // cols + 1, i % cols + 1
        finite = [s[metric] for s in settings if math.isfinite(s[metric])]
        positive = [e for e in finite if e > 0]
        log_y = bool(positive)
        floor = min(positive) / 10 if positive else 0.0
        for precision, colour in COLOURS.items():
            pts = [s for s in settings if s["precision"] == precision]
            pts = [s for s in pts if math.isfinite(s[metric])]  # unbounded: in the table
            if not pts:
                continue
            lows, highs = zip(*(cost_range(s) for s in pts), strict=True)
            fig.add_trace(
                go.Scatter(
                    x=[cost_s(s) for s in pts],
                    y=[s[metric] if s[metric] > 0 or not log_y else floor for s in pts],
                    mode="markers+text",
                    text=[short_label(s) for s in pts],
                    textposition="top right",
                    textfont={"size": 9},
                    error_x={
                        "type": "data",
                        "symmetric": False,
                        "array": [h - cost_s(s) for s, h in zip(pts, highs, strict=True)],
                        "arrayminus": [cost_s(s) - lo for s, lo in zip(pts, lows, strict=True)],
                        "thickness": 1,
                        "width": 3,
                    },
                    marker={
                        "color": colour,
                        "size": 9,
                        "symbol": [
                            "triangle-down" if s[metric] == 0 and log_y else "circle" for s in pts
                        ],
                    },
                    name=precision,
                    legendgroup=precision,
                    showlegend=i == 0,
                    customdata=[
                        [label(s), "0 (exact)" if s[metric] == 0 else f"{s[metric]:.3g}"]
                        for s in pts
                    ],
                    hovertemplate="%{customdata[0]}<br>cost %{x:.3g} s per simulated s<br>"
                    + metric
                    + " %{customdata[1]}<extra></extra>",
                ),
                row=row,
                col=col,
            )
        front = [settings[k] for k in sweep["pareto"][metric]]
        front = [s for s in front if math.isfinite(s[metric])]
        fig.add_trace(
            go.Scatter(
                x=[cost_s(s) for s in front],
                y=[s[metric] if s[metric] > 0 or not log_y else floor for s in front],
                mode="lines",
                line={"color": "black", "dash": "dot"},
                name="Pareto front",
                legendgroup="front",
                showlegend=i == 0,
                hoverinfo="skip",
            ),
            row=row,
            col=col,
        )
        fig.update_xaxes(
            type="log",
            title_text="s of run per simulated s",
            exponentformat="power",
            row=row,
            col=col,
        )
        fig.update_yaxes(
            type="log" if log_y else "linear",
            title_text=METRIC_UNITS.get(metric, metric),
            exponentformat="power",
            rangemode="tozero" if not log_y else None,
            row=row,
            col=col,
        )
    fig.update_layout(
        title=f"Speed against error: {sweep['scene']}",
        height=420 * rows + 80,
        autosize=True,
        template="plotly_white",
        legend={"orientation": "h", "y": -0.08},
        margin={"l": 60, "r": 20, "t": 80, "b": 60},
    )
    return fig


STYLE = """
body { font-family: sans-serif; margin: 1em; }
#pick { border: 2px solid #2a7; background: #effaf3; padding: 0.6em 1em; margin: 0.5em 0; }
#settings { border-collapse: collapse; font-size: 12px; margin-top: 1em; }
#settings th, #settings td { border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
#settings tr.picked { background: #d8f3e2; font-weight: bold; }
"""


def write_sweep_page(
    sweep: dict[str, Any], path: str | Path, targets: dict[str, float] | None = None
) -> Path:
    """Write the page (module docstring) to ``path``; ``targets`` are the scene's
    ``[accuracy]`` targets (none: the box names each metric's knee). Returns the path."""
    box, picked = pick(sweep, targets)
    body = figure(sweep).to_html(
        include_plotlyjs=True, full_html=False, config={"responsive": True}
    )
    note = (
        "Error bars: the cost's spread (p10-p90 of the step over "
        f"{sweep.get('cost_steps', '?')} measured steps, or the range over cost blocks). "
        "&#9660; on a panel's floor: an error of exactly 0."
    )
    page = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>hetsim sweep: "
        f"{html.escape(str(sweep['scene']))}</title><style>{STYLE}</style></head><body>"
        f'<div id="pick">{box}</div>{body}<p>{note}</p>'
        f"{settings_table(sweep, picked)}</body></html>"
    )
    return atomic_write(path, lambda tmp: tmp.write_text(page))
