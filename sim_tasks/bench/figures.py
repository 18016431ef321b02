"""Figures, the numbers a comparison looks at: :func:`figure` builds one, its gate says
when a change is a regression (:func:`gate_verdict`), the in-run ratio rule
(:func:`low`, :func:`best_ratio`) and the performance targets (:func:`targets`).

A figure is ``{"value", "unit", "kind", "better", "gate"}`` (and an optional ``note``).
Timing figures are compared as ratios measured in the same run (``kind = "ratio"``) with
a factor, absolute times only with a wide factor and only on the same machine, accuracy
figures with tight absolute bounds, counts exactly. Time units: ms unless a name ends in
``_us``; fractions are of the step (0..1).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from profiles.stats import percentile

# -- gates: when a change is a regression ------------------------------------------------


#: In-run ratio of the step (or a phase) to the reference kernel: flagged beyond this factor.
RATIO_FACTOR = 1.35


#: The same for phases and per-task overheads, which are shorter and noisier.
PHASE_RATIO_FACTOR = 1.5


#: Scheduler overhead per task over the Python reference: thread hand-offs are OS wake-ups,
#: which vary with the machine's load more than computation does.
OVERHEAD_RATIO_FACTOR = 2.0


#: Absolute times drift with the machine's load: only a wide factor, same machine only.
TIME_FACTOR = 2.5


#: Phases shorter than this (ms) are reported but not gated: timer noise dominates them.
PHASE_FLOOR_MS = 0.1


#: Fractions of the step (scheduler share, time with nothing computing): absolute rise
#: allowed.
FRACTION_ABS = 0.05


#: The recording's measured share is a small difference of two noisy times (it moved
#: between -7 % and +9 % over quiet runs here): only a large rise is flagged. Its model
#: (spans x cost of one span) is steady and gated tighter.
RECORDING_ABS = 0.10


RECORDING_MODEL_ABS = 0.02


#: Scaling exponents: absolute rise allowed.
EXPONENT_ABS = 0.15


#: Restitution and contact-time errors (relative): rise of ``|error|`` allowed.
IMPACT_ABS = 1e-3


#: Energy drift of the elastic gas (relative): rise of ``|drift|`` allowed, per precision.
ENERGY_ABS = {"float32": 2e-4, "float64": 2e-5}


#: Replay predictions over measured runs (``better = "one"``: judged by max(r, 1/r)):
#: flagged when the error factor grows by more than this. Paired rounds moved the error
#: by up to about 10 % between quiet sets here (docs/replay.md).
REPLAY_FACTOR = 1.2


#: The replay's validation target: a prediction within this fraction of the measured
#: median step (reported beside the figures, not a gate).
REPLAY_TOLERANCE = 0.15

# -- performance targets (docs/benchmarks.md says where each comes from) -----------------
TARGET_STEP_MS = 4.0


TARGET_SCHED_FRACTION = 0.10


TARGET_SMALL_RATIO = 1.5


#: The paper scene's shared-mode step with the chosen placement over the numba step.
TARGET_PLACED_RATIO = 1.2


# -- the in-run ratio ------------------------------------------------------------------
#: An in-run ratio divides the best block of one side by the best block of the other, a
#: block's figure being the lower quartile of its per-step times. The machine's load comes
#: and goes: the best of several blocks, interleaved in time, is the one least disturbed,
#: and the lower quartile drops the steps preempted inside it. On a quiet machine this is
#: within a few percent of a ratio of medians (the medians are kept in the sections).
RATIO_QUANTILE = 25


def low(values: Iterable[float]) -> float:
    """The :data:`RATIO_QUANTILE` percentile of ``values`` (NaN when empty)."""
    return percentile(values, RATIO_QUANTILE)


def best_ratio(blocks: Iterable[float], reference_blocks: Iterable[float]) -> float:
    """min(blocks) / min(reference_blocks): the in-run ratio (NaN when either is empty)."""
    a = [x for x in blocks if x == x]
    b = [x for x in reference_blocks if x == x]
    return min(a) / min(b) if a and b and min(b) > 0 else math.nan


# -- figures and their gates ------------------------------------------------------------
def figure(
    value: float,
    unit: str,
    kind: str,
    better: str = "lower",
    factor: float | None = None,
    abs_tol: float | None = None,
    note: str = "",
) -> dict[str, Any]:
    """One comparable number.

    Args:
        value: the figure.
        unit: ``ms``, ``us``, ``ns``, ``1`` (a ratio or fraction), ``count``.
        kind: ``ratio`` (timing over a reference measured in the same run), ``time``
            (absolute; compared only on the same machine), ``fraction`` (of the step),
            ``count``, ``exponent``, ``accuracy``, or ``info`` (never gated).
        better: ``lower``, ``higher``, ``zero`` (closer to zero is better: signed errors)
            or ``one`` (closer to 1 is better: a prediction over a measurement, judged by
            its error factor max(r, 1/r)).
        factor: a regression needs the figure worse by more than this factor ...
        abs_tol: ... and (or only, without a factor) worse by more than this amount.
    """
    gate = None
    if kind != "info" and (factor is not None or abs_tol is not None):
        gate = {"factor": factor, "abs": abs_tol}
    out = {"value": plain(value), "unit": unit, "kind": kind, "better": better, "gate": gate}
    if note:
        out["note"] = note
    return out


def plain(value: Any) -> Any:
    """A JSON-friendly number: NaN and infinities become None."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def gate_verdict(old: dict[str, Any], new: dict[str, Any]) -> tuple[str, str]:
    """``(verdict, change)`` of one figure: verdict ``ok``, ``REGRESSED``, ``improved`` or
    ``info``; change the ratio (``x1.07``) or difference (``+0.0012``) of new to old.

    For a figure whose better direction is ``lower`` (``zero``: compare magnitudes;
    ``one``: compare error factors max(r, 1/r)), the
    worsening is ``new / old`` and ``new - old``. A gate with a factor and an absolute
    floor regresses only when both are exceeded; a gate with one of them, when it is.
    """
    a, b = old.get("value"), new.get("value")
    gate = new.get("gate")
    if a is None or b is None:
        return ("info" if gate is None else "ok"), "n/a"
    if new.get("better") == "zero":
        a, b = abs(a), abs(b)
    elif new.get("better") == "one" and a > 0 and b > 0:
        a, b = max(a, 1.0 / a), max(b, 1.0 / b)
    sign = -1.0 if new.get("better") == "higher" else 1.0
    worse_by = sign * (b - a)
    ratio = (b / a) if a else math.inf if b else 1.0
    worse_ratio = ratio if sign > 0 else (1.0 / ratio if ratio else math.inf)
    use_ratio = gate is not None and gate.get("factor") is not None
    change = f"x{ratio:.3g}" if (use_ratio or (gate is None and a)) else f"{b - a:+.3g}"
    if gate is None:
        return "info", change
    factor, abs_tol = gate.get("factor"), gate.get("abs")
    checks_worse, checks_better = [], []
    if factor is not None:
        checks_worse.append(worse_ratio > factor)
        checks_better.append(worse_ratio < 1.0 / factor)
    if abs_tol is not None:
        checks_worse.append(worse_by > abs_tol)
        checks_better.append(-worse_by > abs_tol)
    if all(checks_worse):
        return "REGRESSED", change
    if all(checks_better):
        return "improved", change
    return "ok", change


def limit_text(fig: dict[str, Any]) -> str:
    gate = fig.get("gate")
    if gate is None:
        return "-"
    parts = []
    if gate.get("factor") is not None:
        parts.append(f"x{gate['factor']:g}")
    if gate.get("abs") is not None:
        parts.append(f"+{gate['abs']:.3g}")
    return " & ".join(parts)


def targets(results: dict[str, Any]) -> list[dict[str, Any]]:
    """The performance targets of issue 6 against this run's figures (``met`` is None
    when the figure was not measured, or the target has no limit)."""
    figs = results.get("figures", {})

    def value(name: str) -> float | None:
        return figs.get(name, {}).get("value")

    sched = value("paper.shared.overhead.sched_fraction")
    rec = value("recording.fraction")
    rows = [
        ("median step, paper scene, shared memory", "paper.shared.step_ms", TARGET_STEP_MS, "ms"),
        (
            "scheduler + recording share of the step",
            "paper.shared.overhead.sched_fraction",
            TARGET_SCHED_FRACTION,
            "1",
        ),
        (
            "small-disc step / hand-written numba step",
            "scaling.small_step_per_reference",
            TARGET_SMALL_RATIO,
            "1",
        ),
        ("kernel launches per step", "paper.shared.launches.kernels_per_step", None, "count"),
    ]
    out = []
    for label, name, limit, unit in rows:
        v = value(name)
        met = None if v is None or limit is None else bool(v <= limit)
        out.append(
            {"target": label, "figure": name, "value": v, "limit": limit, "unit": unit, "met": met}
        )
    out[1]["recording_fraction"] = rec
    out[1]["scheduler_fraction"] = sched
    enq = value("paper.shared.launches.enqueue_kernels_ms")
    out[3]["enqueue_ms_per_step"] = enq
    out[3]["enqueue_us_per_kernel"] = value("paper.shared.launches.enqueue_us_per_kernel")
    placed = value("paper.shared.placed_step_per_reference")
    out.append(
        {
            "target": "paper scene, shared memory, chosen placement / hand-written numba step",
            "figure": "paper.shared.placed_step_per_reference",
            "value": placed,
            "limit": TARGET_PLACED_RATIO,
            "unit": "1",
            "met": None if placed is None else bool(placed <= TARGET_PLACED_RATIO),
        }
    )
    return out
