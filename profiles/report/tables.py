"""The tables of one timeline in a report: step times, tasks, lanes, idle time by cause
(the largest few per lane, then the rest as one row), and the complete critical path of
the step shown with how often each task was on the path. Numbers are rounded to three
significant digits; a predicted timeline's headers say "predicted"."""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from typing import Any

from ..aggregate import RunAggregates
from ..critical_path import PATH_CAUSES, complete_critical_path, path_frequency
from ..stats import (
    default_skip_steps,
    idle_by_cause,
    measured_steps,
    overlap_fraction,
    percentiles,
    task_stats,
    unrecorded_ms,
    utilisation,
    whole_run,
)
from ..timeline import Timeline
from .panels import is_predicted
from .steps import step_window, typical_distance
from .styles import fmt, fmt_pct

#: Idle causes listed per lane before the rest are summed into "other".
TOP_CAUSES = 5


def table(header: Sequence[str], rows: Sequence[Sequence[Any]], css: str = "") -> str:
    """An HTML table; floats rounded by :func:`~profiles.report.styles.fmt`."""

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"<td class='num'>{fmt(v)}</td>"
        if isinstance(v, int):
            return f"<td class='num'>{v}</td>"
        return f"<td>{html.escape(str(v))}</td>"

    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(cell(v) for v in r) + "</tr>" for r in rows)
    return f"<table class='{css}'><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def step_times(tl: Timeline) -> tuple[dict[str, float], int, int]:
    """Percentiles (ms) of the kept measured steps, their count and the skip used."""
    skip = default_skip_steps(tl)
    ms = [(end - start) * 1e-6 for _, start, end in measured_steps(tl, skip)]
    return percentiles(ms), len(ms), skip


def run_stats(tl: Timeline) -> tuple[RunAggregates | None, str]:
    """The whole run's statistics of a trimmed timeline, warm-up left out when its steps
    are kept (else with it, said in the note), or ``(None, "")`` for a timeline that
    holds every step of its run."""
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


def grouped_causes(causes: Mapping[str, float], top: int = TOP_CAUSES) -> list[tuple[str, float]]:
    """The ``top`` largest ``(cause, ms)``, then the rest summed as ``other (n causes)``."""
    ranked = sorted(causes.items(), key=lambda kv: -kv[1])
    out = ranked[:top]
    rest = ranked[top:]
    if rest:
        out.append((f"other ({len(rest)} causes)", sum(ms for _, ms in rest)))
    return out


def timeline_tables(label: str, timeline: Timeline, step: int, source: str | None = None) -> str:
    """HTML of one timeline's tables (statistics over the measured steps, warm-up left
    out, of the whole run for a trimmed timeline; the complete critical path of
    ``step`` and each task's share of the kept steps' paths)."""
    tl = timeline
    predicted = is_predicted(tl)
    word = "predicted" if predicted else "measured"
    p, count, skip = step_times(tl)
    skipped = len(tl.steps) - count
    agg, note = run_stats(tl)
    parts = [f"<section class='{'predicted' if predicted else 'measured'}'>"]
    parts.append(f"<h2>{html.escape(label)}{' (predicted)' if predicted else ''}</h2>")
    if predicted:
        origin = f", replayed from {source}" if source else ""
        recorded = tl.run.extra.get("recorded_device")
        on = f" recorded on {recorded}" if recorded else ""
        parts.append(
            f"<p class='predicted'>Predicted timeline (a replay{html.escape(origin)}"
            f"{html.escape(on)}), not a measurement.</p>"
        )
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
    start, end = step_window(tl, step)
    parts.append(f"<h3>Step time ({word}, ms)</h3>")
    header = ["steps", f"steps {word}", "warm-up left out", "median", "p10", "p90"]
    rows: list[list[Any]] = [["kept", count, skipped, p["median"], p["p10"], p["p90"]]]
    if agg is not None:
        assert tl.aggregates is not None  # agg comes from them
        whole = agg.step_ms()
        left = tl.aggregates["steps"] - agg.steps
        rows.insert(0, ["whole run", agg.steps, left, whole["median"], whole["p10"], whole["p90"]])
    parts.append(table(header, rows))
    distance = typical_distance(tl).get(step)
    how_typical = (
        f" (distance from the task medians {fmt(distance)})" if distance is not None else ""
    )
    parts.append(f"<p>Shown: step {step}, {fmt((end - start) * 1e-6)} ms{how_typical}.</p>")
    overlap = agg.overlap_fraction() if agg is not None else overlap_fraction(tl, skip)
    parts.append(
        f"<p>CPU/GPU overlap: <b>{fmt_pct(overlap)}</b> of the step (median over steps) has "
        "a CPU task and the device (kernel or copy) busy at once.</p>"
    )
    parts.append(f"<h3>Tasks ({word} work time per step, ms)</h3>")
    stats = agg.task_stats() if agg is not None else task_stats(tl, skip)
    parts.append(
        table(
            ["task", "lanes", "median", "p90", f"steps {word}"],
            [
                [t, ", ".join(s["lanes"]), s["median_ms"], s["p90_ms"], s["steps"]]
                for t, s in stats.items()
            ],
        )
    )
    parts.append(f"<h3>Lanes ({word})</h3>")
    if agg is not None:
        util, idle, gaps = agg.utilisation(), agg.idle_by_cause(), agg.unrecorded_ms()
    else:
        util, idle, gaps = utilisation(tl, skip), idle_by_cause(tl, skip), unrecorded_ms(tl, skip)
    parts.append(
        table(
            ["lane", "busy", "idle + wait (ms/step)", "no span (ms/step)"],
            [
                [lane, fmt_pct(util[lane]), sum(idle[lane].values(), 0.0), gaps[lane]]
                for lane in tl.lanes
            ],
        )
    )
    parts.append(f"<h3>Idle and wait by cause ({word}, ms per step, mean)</h3>")
    idle_rows = [[lane, c, ms] for lane, causes in idle.items() for c, ms in grouped_causes(causes)]
    parts.append(
        table(["lane", "waiting for", "ms/step"], idle_rows, "causes")
        if idle_rows
        else "<p>No idle or wait spans.</p>"
    )
    parts.append(path_tables(tl, step, skip))
    parts.append("</section>")
    return "".join(parts)


def path_tables(tl: Timeline, step: int, skip: int) -> str:
    """The critical path of ``step`` (spans and waits, ms from its start), its time by
    cause, and each task's share of the kept measured steps' paths."""
    head = f"<h3>Critical path of step {step} (ms from its start)</h3>"
    if tl.run.edges is None:
        return head + "<p>Not available: the timeline has no dependency edges.</p>"
    path = complete_critical_path(tl, step)
    items: list[tuple[float, list[Any]]] = []
    for s in path["spans"]:
        row = [s["task"], s["kind"], s["lane"], s["start_ms"], s["end_ms"]]
        items.append((s["start_ms"], [*row, s["end_ms"] - s["start_ms"]]))
    for link in path["links"]:
        lanes = " → ".join(x for x in (link["from_lane"], link["to_lane"]) if x)
        row = [f"(wait: {link['cause']})", "", lanes, link["start_ms"], link["end_ms"]]
        items.append((link["start_ms"] - 1e-9, [*row, link["end_ms"] - link["start_ms"]]))
    items.sort(key=lambda kv: kv[0])
    out = [head, table(["task", "kind", "lane", "start", "end", "ms"], [r for _, r in items])]
    causes = [
        [c, path["ms_by_cause"][c], PATH_CAUSES.get(c, "the spans' own time")]
        for c in ("work", *PATH_CAUSES)
        if c in path["ms_by_cause"]
    ]
    out.append(table(["on the path", "ms", "what"], causes, "path-causes"))
    share = path_frequency(tl, skip)
    if share:
        out.append("<h3>How often each task is on the critical path (kept measured steps)</h3>")
        out.append(table(["task", "share of steps"], [[t, fmt_pct(f)] for t, f in share.items()]))
    return "".join(out)
