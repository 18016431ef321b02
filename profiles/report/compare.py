"""Comparing two timelines: per-step samples, the noise rule, and the comparison table.

The noise rule: a ratio ``b / a`` of two runs' medians is *within noise* when the 95 %
bootstrap interval of the ratio of medians contains 1 (each run's per-step values
resampled with replacement, :data:`BOOTSTRAP_RESAMPLES` times, from a fixed seed). A
difference is within noise when the ratio is. Per-step values come from the kept,
measured steps (warm-up left out).
"""

from __future__ import annotations

import html
from collections import defaultdict
from collections.abc import Sequence
from typing import TypedDict

import numpy as np

from ..kinds import BUSY_KINDS
from ..stats import default_skip_steps, measured_steps
from ..timeline import Timeline
from .steps import work_by_step
from .styles import fmt

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
#: The interval's coverage (two-sided).
INTERVAL = 0.95


class Ratio(TypedDict):
    """A ratio of medians with its bootstrap interval and the noise verdict."""

    ratio: float
    low: float
    high: float
    within_noise: bool


def ratio_of_medians(a: Sequence[float], b: Sequence[float]) -> Ratio:
    """``median(b) / median(a)`` with its :data:`INTERVAL` bootstrap interval over the
    samples (resampling ``a`` and ``b`` independently) and whether it is within noise
    (the interval contains 1). NaN for an empty side or a zero median of ``a``."""
    xa, xb = np.asarray(a, float), np.asarray(b, float)
    nan: Ratio = {
        "ratio": float("nan"),
        "low": float("nan"),
        "high": float("nan"),
        "within_noise": True,
    }
    if not xa.size or not xb.size or np.median(xa) == 0:
        return nan
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    ma = np.median(rng.choice(xa, (BOOTSTRAP_RESAMPLES, xa.size)), axis=1)
    mb = np.median(rng.choice(xb, (BOOTSTRAP_RESAMPLES, xb.size)), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = mb / ma
    ratios = ratios[np.isfinite(ratios)]
    tail = 100 * (1 - INTERVAL) / 2
    low, high = (float(np.percentile(ratios, q)) for q in (tail, 100 - tail))
    return {
        "ratio": float(np.median(xb) / np.median(xa)),
        "low": low,
        "high": high,
        "within_noise": bool(low <= 1 <= high),
    }


def ratio_text(r: Ratio) -> str:
    """``1.32 [1.05, 1.61]`` and, when it is, ``within noise``."""
    text = f"{fmt(r['ratio'])} [{fmt(r['low'])}, {fmt(r['high'])}]"
    return text + " · within noise" if r["within_noise"] else text


def step_ms(timeline: Timeline) -> list[float]:
    """The duration (ms) of each measured kept step."""
    skip = default_skip_steps(timeline)
    return [(end - start) * 1e-6 for _, start, end in measured_steps(timeline, skip)]


def samples(timeline: Timeline) -> dict[tuple[str, str], list[float]]:
    """Per ``(part, name)``, its value in each measured kept step (ms): ``("step",
    "step time")``, ``("task", task)`` work time (0 in a step it did not run),
    ``("lane", lane)`` busy time, ``("cause", cause)`` idle and wait time summed over
    lanes (0 when absent)."""
    from ..stats import idle_cause

    skip = default_skip_steps(timeline)
    numbers = [s for s, _, _ in measured_steps(timeline, skip)]
    index = {s: i for i, s in enumerate(numbers)}
    out: dict[tuple[str, str], list[float]] = defaultdict(lambda: [0.0] * len(numbers))
    out[("step", "step time")] = step_ms(timeline)
    for s, per in work_by_step(timeline, numbers).items():
        for task, ms in per.items():
            out[("task", task)][index[s]] = ms
    for e in timeline.events:
        i = index.get(e.step)
        if i is None:
            continue
        ms = e.duration_ns * 1e-6
        if e.kind in BUSY_KINDS:
            out[("lane", timeline.lanes[e.lane])][i] += ms
        cause = idle_cause(e)
        if cause is not None:
            out[("cause", cause)][i] += ms
    return dict(out)


class Difference(TypedDict):
    part: str
    name: str
    a_ms: float
    b_ms: float
    difference_ms: float
    ratio: Ratio


def differences(a: Timeline, b: Timeline) -> list[Difference]:
    """Per step time, task, lane and idle cause of either timeline, the medians over
    steps in ``a`` and ``b``, their difference (b - a, ms) and :func:`ratio_of_medians`;
    the step time first, the rest sorted by absolute difference, largest first."""
    sa, sb = samples(a), samples(b)
    zeros_a, zeros_b = [0.0] * len(step_ms(a)), [0.0] * len(step_ms(b))
    rows: list[Difference] = []
    for key in dict.fromkeys([*sa, *sb]):
        va, vb = sa.get(key, zeros_a), sb.get(key, zeros_b)
        ma, mb = float(np.median(va)), float(np.median(vb))
        rows.append(
            {
                "part": key[0],
                "name": key[1],
                "a_ms": ma,
                "b_ms": mb,
                "difference_ms": mb - ma,
                "ratio": ratio_of_medians(va, vb),
            }
        )
    rows.sort(key=lambda r: (r["part"] != "step", -abs(r["difference_ms"])))
    return rows


NOISE_RULE = (
    "Ratios are of medians over the kept measured steps, with the 95 % bootstrap interval "
    f"({BOOTSTRAP_RESAMPLES} resamples of each run's steps); a ratio whose interval "
    "contains 1 is within noise."
)


def comparison_table(label_a: str, a: Timeline, label_b: str, b: Timeline, top: int = 25) -> str:
    """HTML: the table of :func:`differences` of ``b`` against ``a`` (the step time and
    the ``top`` largest others), with the noise rule."""
    rows = differences(a, b)
    shown = rows[: top + 1]
    body = []
    for r in shown:
        cls = "noise" if r["ratio"]["within_noise"] else "effect"
        if r["a_ms"] == 0 or r["b_ms"] == 0:
            only = label_b if r["a_ms"] == 0 else label_a
            ratio = f"only in {only}" if r["a_ms"] or r["b_ms"] else "–"
        else:
            ratio = ratio_text(r["ratio"])
        body.append(
            f"<tr class='{cls}'><td>{html.escape(r['part'])}</td><td>{html.escape(r['name'])}</td>"
            f"<td class='num'>{fmt(r['a_ms'])}</td><td class='num'>{fmt(r['b_ms'])}</td>"
            f"<td class='num'>{fmt(r['difference_ms'])}</td>"
            f"<td class='num'>{html.escape(ratio)}</td></tr>"
        )
    head = (
        "<tr><th>part</th><th>name</th>"
        f"<th>{html.escape(label_a)} (ms/step)</th><th>{html.escape(label_b)} (ms/step)</th>"
        "<th>difference (ms)</th><th>ratio [95 % interval]</th></tr>"
    )
    left = len(rows) - len(shown)
    more = f"<p>{left} smaller differences not shown.</p>" if left > 0 else ""
    return (
        f"<h3>{html.escape(label_b)} against {html.escape(label_a)}</h3>"
        f"<table class='comparison'><thead>{head}</thead><tbody>{''.join(body)}</tbody></table>"
        f"{more}<p class='rule'>{html.escape(NOISE_RULE)}</p>"
    )


def distribution_figure(timelines: Sequence[tuple[str, Timeline]]) -> dict:
    """A plotly figure (plain dict) of every timeline's measured kept step times on one
    axis: a box with every step's point."""
    data = [
        {
            "type": "box",
            "orientation": "h",
            "name": label,
            "x": [round(v, 4) for v in step_ms(tl)],
            "boxpoints": "all",
            "jitter": 0.4,
            "pointpos": 0,
            "hovertemplate": "%{x:.3f} ms<extra>%{fullData.name}</extra>",
        }
        for label, tl in timelines
    ]
    layout = {
        "height": 120 + 60 * len(timelines),
        "margin": {"l": 220, "r": 20, "t": 40, "b": 50},
        "title": {"text": "Step time of every kept measured step"},
        "xaxis": {"title": {"text": "step time (ms)"}, "rangemode": "tozero"},
        "showlegend": False,
        "plot_bgcolor": "white",
    }
    return {"data": data, "layout": layout}
