"""How a report draws and prints: span classes and their colours (CPU work coloured by
task family, :func:`taskgraph.task.task_family`), and numbers rounded to what they can
tell."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from taskgraph.task import task_family

from ..timeline import Event


@dataclass(frozen=True)
class BarStyle:
    """How one class of spans is drawn: its legend name, colour and bar thickness (in
    rows)."""

    legend: str
    colour: str
    width: float = 0.8


#: Span classes other than CPU work, in legend order (CPU work: :func:`family_style`).
STYLES: dict[str, BarStyle] = {
    "gpu_kernel": BarStyle("GPU kernel", "#1f5fbf"),
    "dispatch": BarStyle("GPU dispatch", "#8db9ea"),
    "copy": BarStyle("copy", "#7a7a7a"),
    "map": BarStyle("map/unmap", "#4d4d4d"),
    "wait": BarStyle("wait on GPU", "#a8a8a8", 0.5),
    "idle": BarStyle("idle", "#d9d9d9", 0.5),
    "other": BarStyle("other", "#bdbdbd"),
}

#: Colours of CPU task families, in the order families first start in a step: no blue
#: (the GPU's) and no gray (waiting).
FAMILY_COLOURS = (
    "#2ca02c",
    "#d62728",
    "#ff7f0e",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
    "#637939",
    "#ad494a",
    "#8c6d31",
    "#7b4173",
)

CPU_PREFIX = "cpu:"


def family_style(family: str, index: int) -> BarStyle:
    """The style of CPU work of task family ``family``, the ``index``-th to start."""
    return BarStyle(f"CPU: {family}", FAMILY_COLOURS[index % len(FAMILY_COLOURS)])


def span_classes(events: Sequence[Event]) -> list[str]:
    """The class of each event: ``"cpu:" + family`` for CPU work, else a key of
    :data:`STYLES` (its kind, or ``"other"``)."""
    out = []
    for e in events:
        if e.kind == "cpu":
            out.append(CPU_PREFIX + task_family(e.task))
        else:
            out.append(e.kind if e.kind in STYLES else "other")
    return out


def class_styles(timeline_events: Sequence[Sequence[Event]]) -> dict[str, BarStyle]:
    """Every class of the given steps' events with its style, in legend order: GPU
    kernels and dispatch, CPU families in the order they first start (over the steps in
    the order given), then copies, maps, waits, idle, other. One family keeps one
    colour in every panel."""
    families: dict[str, int] = {}
    for events in timeline_events:
        for e in sorted(events, key=lambda e: (e.start_ns, e.lane)):
            if e.kind == "cpu":
                families.setdefault(task_family(e.task), len(families))
    out = {k: STYLES[k] for k in ("gpu_kernel", "dispatch")}
    for family, i in families.items():
        out[CPU_PREFIX + family] = family_style(family, i)
    out.update({k: v for k, v in STYLES.items() if k not in out})
    return out


def round_sig(value: float, digits: int = 3) -> float:
    """``value`` rounded to ``digits`` significant digits (NaN and 0 unchanged)."""
    if not math.isfinite(value) or value == 0:
        return value
    return round(value, digits - 1 - math.floor(math.log10(abs(value))))


def fmt(value: float | None, digits: int = 3) -> str:
    """A number to ``digits`` significant digits, without an exponent for the values a
    report shows (``0.0263``, ``44.8``, ``1230``); ``–`` for None or NaN."""
    if value is None or not math.isfinite(value):
        return "–"
    r = round_sig(float(value), digits)
    if r == 0:
        return "0"
    decimals = max(digits - 1 - math.floor(math.log10(abs(r))), 0)
    return f"{r:.{decimals}f}"


def fmt_pct(fraction: float) -> str:
    """A fraction (0..1) as a percentage: whole percent from 10 %, one decimal below."""
    if not math.isfinite(fraction):
        return "–"
    pct = 100 * fraction
    return f"{pct:.0f} %" if abs(pct) >= 10 else f"{pct:.1f} %"
