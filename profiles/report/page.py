"""The report page: one self-contained HTML file (plotly.js inlined, so it opens
offline) with the timelines of one step per timeline, each timeline's step series (click
a step to redraw the timelines at it: every kept step's figure is in the page), the
comparison of every timeline with the first (or a predicted one with its recording),
both runs' step times on one axis, and each timeline's tables."""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

from ..timeline import Timeline
from .compare import comparison_table, distribution_figure
from .panels import Panel, figure_dict, is_predicted, make_panels, p90_by_task
from .series import series_figures
from .steps import indexed
from .styles import fmt, fmt_pct
from .tables import step_times, table, timeline_tables

CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; margin: 0.3em 0 1em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 2px 8px; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f2f2f2; }
section { border-top: 2px solid #ddd; margin-top: 1.5em; }
section.predicted { background: repeating-linear-gradient(45deg, #fffaf0, #fffaf0 10px,
  #fff3d6 10px, #fff3d6 20px); padding: 0 0.8em; }
section.predicted th { background: #fde9b5; }
.predicted { color: #8a5a00; font-weight: bold; }
tr.noise td { color: #777; }
tr.effect td { font-weight: 600; }
.facts { color: #555; }
.window { color: #335; background: #eef2fa; padding: 4px 8px; }
.rule { color: #555; font-size: 0.85em; }
"""

SCRIPT = """
(function () {
  const steps = JSON.parse(document.getElementById('step-figures').textContent);
  const config = {displaylogo: false, responsive: true};
  const shown = document.getElementById('shown-step');
  function draw(step) {
    const fig = steps[String(step)];
    if (!fig) { shown.textContent = 'step ' + step + ' was not kept'; return; }
    Plotly.react('timelines', fig.data, fig.layout, config);
    shown.textContent = 'drawn: step ' + step;
  }
  document.querySelectorAll('.series').forEach(function (div) {
    div.on('plotly_click', function (ev) {
      if (ev.points.length) draw(ev.points[0].x);
    });
  });
  window.hetsimDrawStep = draw;
})();
"""


def _plot_div(div_id: str, fig: dict, css: str = "") -> str:
    body = json.dumps(fig, separators=(",", ":")).replace("</", "<\\/")
    return (
        f"<div id='{div_id}' class='{css}'></div><script>Plotly.newPlot('{div_id}', "
        f"...(function (f) {{ return [f.data, f.layout]; }})({body}), "
        "{displaylogo: false, responsive: true});</script>"
    )


def _step_figures(
    timelines: Sequence[tuple[str, Timeline]],
    panels: Sequence[Panel],
    extent_ms: float | None,
    p90s: Sequence[dict[str, float]] | None = None,
) -> dict[str, dict]:
    """Per kept step number of any timeline, the timelines figure with every timeline
    at that step (its own shown step where it did not keep it). ``p90s``: each panel's
    :func:`~profiles.report.panels.p90_by_task`, when the caller has them."""
    numbers = sorted({s for _, tl in timelines for s, _, _ in tl.steps})
    kept = [{s for s, _, _ in p.timeline.steps} for p in panels]
    if p90s is None:
        p90s = [p90_by_task(p.timeline) for p in panels]  # once per timeline, not per step
    out = {}
    for n in numbers:
        chosen = [p.at(n) if n in k else p for p, k in zip(panels, kept, strict=True)]
        out[str(n)] = figure_dict(chosen, extent_ms, p90s)
    return out


def write_report(
    timelines: Sequence[tuple[str, Timeline]],
    path: str | Path,
    step: str | int = "median",
    extent_ms: float | None = None,
    title: str | None = None,
    follows: Mapping[str, str] | None = None,
    sections: Sequence[str] = (),
) -> Path:
    """Write the HTML report of ``(label, timeline)`` pairs to ``path``; returns the path.

    Args:
        timelines: one panel per pair, in this order, top to bottom.
        path: the HTML file to write (folders are created).
        step: ``median``, ``typical``, ``p90``, ``max`` (each timeline's, warm-up left
            out, :func:`~profiles.report.steps.shown_step`) or the step number to show of
            every timeline.
        extent_ms: the time axis' extent in ms (default: the longest shown step).
        title: the report's title (default: the labels joined by " vs ").
        follows: predicted panel label -> label of the recording it was replayed from:
            drawn at that recording's step, compared with it, named in its title.
        sections: extra HTML put after the comparison (e.g. a repeat table).
    """
    follows = dict(follows or {})
    # every kept step is drawn, so each timeline's events are grouped by step once
    timelines = [(label, indexed(tl)) for label, tl in timelines]
    labels = [label for label, _ in timelines]
    title = title or (
        " vs ".join(labels)
        if len(labels) > 1
        else f"hetsim timeline: {labels[0]}"
        if labels
        else "hetsim timelines"
    )
    panels = make_panels(timelines, step, follows)
    p90s = [p90_by_task(p.timeline) for p in panels]  # once per timeline, not per figure
    figure = figure_dict(panels, extent_ms, p90s)
    step_figs = _step_figures(timelines, panels, extent_ms, p90s)
    summary_rows = []
    for p in panels:
        times, steps, _ = step_times(p.timeline)
        summary_rows.append(
            [
                p.label + (" (predicted)" if is_predicted(p.timeline) else ""),
                p.step,
                steps,
                times["median"],
                times["p10"],
                times["p90"],
            ]
        )
    summary = table(
        ["timeline", "shown step", "steps kept", "median step (ms)", "p10", "p90"],
        summary_rows,
    )
    comparisons = []
    by_label = dict(timelines)
    measured = [(lb, tl) for lb, tl in timelines if not is_predicted(tl)]
    for lb, tl in measured[1:]:
        comparisons.append(comparison_table(measured[0][0], measured[0][1], lb, tl))
    for lb, tl in timelines:
        source = follows.get(lb)
        if is_predicted(tl) and source in by_label:
            comparisons.append(
                comparison_table(f"{source} (measured)", by_label[source], f"{lb} (predicted)", tl)
            )
    parts = [
        "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title><style>{CSS}</style>",
        f"<script>{_plotly_js()}</script></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        "<p>One step per timeline, in ms from the step's start, on one time axis. Hover "
        "over a span for its task, kind, times and what it waited for. Black outlines and "
        "dotted lines: the step's critical path; orange outlines: a task's work longer "
        "than its p90. Click a step in a series below to draw it. "
        "<span id='shown-step'></span></p>",
        _plot_div("timelines", figure),
        summary,
    ]
    for div_id, fig in series_figures(timelines):
        parts.append(_plot_div(div_id, fig, "series"))
    if comparisons:
        parts.append("<section><h2>Comparison</h2>" + "".join(comparisons) + "</section>")
    if len(timelines) > 1:
        parts.append(_plot_div("distributions", distribution_figure(timelines)))
    parts += list(sections)
    parts += [timeline_tables(p.label, p.timeline, p.step, p.source) for p in panels]
    body = json.dumps(step_figs, separators=(",", ":")).replace("</", "<\\/")
    parts.append(f"<script type='application/json' id='step-figures'>{body}</script>")
    parts.append(f"<script>{SCRIPT}</script></body></html>\n")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(parts), encoding="utf-8")
    return path


def _plotly_js() -> str:
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()


__all__ = ["write_report", "fmt", "fmt_pct"]
