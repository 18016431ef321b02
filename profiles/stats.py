"""Statistics over timelines: step times, per-task durations, lane utilisation, idle
time by cause, CPU/GPU overlap and the critical path of a step.

Every ``skip_steps`` is a step number: steps numbered below it (warm-up) are left out.
Durations are in ms unless a name says otherwise.

These functions read a timeline's events, so on a trimmed timeline (a long run whose
recorder kept a window of its steps, ``Timeline.trimmed``) they describe the kept steps.
:func:`whole_run` gives the statistics of every step of the run from the timeline's
aggregates (:mod:`profiles.aggregate`), and :func:`step_summary` uses them whenever the
timeline is trimmed.
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from typing import TypedDict

import numpy as np

from taskgraph import QUEUE_LANE_NAME

from .aggregate import RunAggregates
from .intervals import clip, intersection_length, length, union
from .kinds import BUSY_KINDS, DEVICE_KINDS, WAKE_UP_CAUSE, WORK_KINDS, span_idle_cause, wake_up_ns
from .timeline import Event, Timeline


class StepSummary(TypedDict):
    """What :func:`step_summary` returns (times in ms)."""

    step_ms: dict[str, float]
    phases_ms: dict[str, float]
    steps_measured: int


class TaskStats(TypedDict):
    """One task's entry in :func:`task_stats` (times in ms)."""

    median_ms: float
    p90_ms: float
    steps: int
    lanes: list[str]


def percentiles(values, qs=(10, 50, 90)) -> dict[str, float]:
    """``{"p10": ..., "median": ..., "p90": ...}`` of ``values`` (NaN when empty): one
    key per quantile in ``qs`` (percent), ``median`` for 50, ``p<q>`` for the others."""
    arr = np.asarray(list(values), dtype=float)
    out = {}
    for q in qs:
        key = "median" if q == 50 else f"p{q}"
        out[key] = float(np.percentile(arr, q)) if arr.size else float("nan")
    return out


def percentile(values, q: float) -> float:
    """The ``q`` th percentile (0..100, linear interpolation) of ``values``; NaN when
    empty."""
    arr = np.asarray(list(values), dtype=float)
    return float(np.percentile(arr, q)) if arr.size else float("nan")


def median(values) -> float:
    """The median of ``values`` (the mean of the middle two for an even count); NaN when
    empty."""
    values = list(values)
    return float(statistics.median(values)) if values else float("nan")


def task_durations_ms(timeline: Timeline, skip_steps: int = 0) -> dict[str, list[float]]:
    """Per task, its work time in each step in ms: CPU compute, or the device time of its
    kernels and copies (a GPU task's dispatch is not its work). Steps before
    ``skip_steps`` (warm-up) are left out."""
    per: dict[tuple[str, int], int] = defaultdict(int)
    for e in timeline.events:
        if e.step >= skip_steps and e.kind in WORK_KINDS:
            per[(e.task, e.step)] += e.end_ns - e.start_ns
    out: dict[str, list[float]] = defaultdict(list)
    for (task, _), ns in sorted(per.items(), key=lambda kv: kv[0][1]):
        out[task].append(ns * 1e-6)
    return dict(out)


def whole_run(timeline: Timeline, skip_steps: int = 0) -> RunAggregates:
    """The statistics of every completed step of the run numbered ``skip_steps`` or more,
    kept or not, from ``timeline.aggregates``.

    The aggregates hold every step from the recording's first; the steps below
    ``skip_steps`` are taken back out using their events, so they must be kept (a
    recorder keeps its first ``keep_first`` steps, warm-up included).

    Raises:
        ValueError: the timeline has no aggregates (recorded before version 2, or built
            by hand), or a step to leave out is not kept (naming the kept steps).
    """
    if timeline.aggregates is None:
        raise ValueError("timeline has no aggregates: only its events can be summarised")
    agg = RunAggregates.from_dict(timeline.aggregates)
    if agg.first_step is None or skip_steps <= agg.first_step:
        return agg
    assert agg.last_step is not None  # set with first_step
    leave_out = range(agg.first_step, min(skip_steps, agg.last_step + 1))
    bounds = {s: (start, end) for s, start, end in timeline.steps}
    missing = [s for s in leave_out if s not in bounds]
    if missing:
        raise ValueError(
            f"skip_steps={skip_steps} leaves out steps {leave_out.start}-{leave_out.stop - 1} "
            f"of the aggregates, but step {missing[0]} is not kept (kept steps: "
            f"{timeline.kept_steps_text()})"
        )
    rows = [
        (e.step, e.lane, e.task, e.kind, e.start_ns, e.end_ns, e.detail)
        for e in timeline.events
        if e.step in leave_out
    ]
    agg.fold([(s, *bounds[s]) for s in leave_out], rows, sign=-1)
    agg.first_step = skip_steps
    return agg


def step_summary(timeline: Timeline, skip_steps: int = 0) -> StepSummary:
    """``step_ms`` percentiles, ``phases_ms`` (median per task) and ``steps_measured``
    (how many completed steps numbered ``skip_steps`` or more the run had).

    From the events when the timeline holds every step of its run, else from its
    aggregates (:func:`whole_run`; quantiles within 0.5 %, :mod:`profiles.aggregate`),
    so that a long run's summary covers all of its steps, not only the kept ones."""
    if timeline.trimmed:
        agg = whole_run(timeline, skip_steps)
        return {"step_ms": agg.step_ms(), "phases_ms": agg.phases_ms(), "steps_measured": agg.steps}
    steps = [(end - start) * 1e-6 for s, start, end in timeline.steps if s >= skip_steps]
    phases = {
        task: float(np.median(v)) for task, v in task_durations_ms(timeline, skip_steps).items()
    }
    return {"step_ms": percentiles(steps), "phases_ms": phases, "steps_measured": len(steps)}


# -- lanes, steps and intervals ----------------------------------------------------------


def queue_lane(timeline: Timeline) -> int | None:
    """Index of the OpenCL queue's lane (``taskgraph.QUEUE_LANE_NAME``), or None."""
    return timeline.lanes.index(QUEUE_LANE_NAME) if QUEUE_LANE_NAME in timeline.lanes else None


def warmup_steps(steps: int) -> int:
    """How many of a run's ``steps`` completed steps are warm-up, left out of its timings:
    the first (it pays for first-time kernel set-up) when there are more than 2, else
    none. The one rule of the run summary, the report, the cost model and the replay."""
    return 1 if steps > 2 else 0


def default_skip_steps(timeline: Timeline) -> int:
    """The ``skip_steps`` that leaves out the :func:`warmup_steps` of the timeline's
    steps (counted in its aggregates when it is trimmed) after its first. A step number,
    like every ``skip_steps``."""
    if not timeline.steps:
        return 0
    first = min(s for s, _, _ in timeline.steps)
    aggregates = timeline.aggregates
    count = (
        aggregates["steps"] if aggregates is not None and timeline.trimmed else len(timeline.steps)
    )
    return first + warmup_steps(count)


def measured_steps(timeline: Timeline, skip_steps: int = 0) -> list[tuple[int, int, int]]:
    """``(step, start_ns, end_ns)`` of the completed steps numbered ``skip_steps`` or more."""
    return [s for s in timeline.steps if s[0] >= skip_steps]


def median_step(timeline: Timeline, skip_steps: int | None = None) -> int:
    """Number of the step whose duration is the median of the measured steps (the lower
    middle one for an even count). ``skip_steps`` defaults to :func:`default_skip_steps`."""
    if skip_steps is None:
        skip_steps = default_skip_steps(timeline)
    steps = measured_steps(timeline, skip_steps)
    if not steps:
        raise ValueError(f"timeline has no completed step numbered {skip_steps} or more")
    by_duration = sorted(steps, key=lambda s: (s[2] - s[1], s[0]))
    return by_duration[(len(by_duration) - 1) // 2][0]


def _events_by_step(timeline: Timeline) -> dict[int, list[Event]]:
    out: dict[int, list[Event]] = defaultdict(list)
    for e in timeline.events:
        out[e.step].append(e)
    return out


# -- lane statistics -------------------------------------------------------------------
def utilisation(timeline: Timeline, skip_steps: int = 0) -> dict[str, float]:
    """Per lane name, the fraction (0..1) of the summed duration of the measured steps
    during which the lane did work (:data:`BUSY_KINDS`: cpu, dispatch, gpu_kernel, copy,
    map). Overlapping spans of one lane count once; spans are clipped to their step.
    NaN for every lane when no step is measured."""
    steps = measured_steps(timeline, skip_steps)
    total_ns = sum(end - start for _, start, end in steps)
    by_step = _events_by_step(timeline)
    busy_ns = [0] * len(timeline.lanes)
    for step, start, end in steps:
        per_lane: dict[int, list[tuple[int, int]]] = defaultdict(list)
        for e in by_step.get(step, ()):
            if e.kind in BUSY_KINDS:
                per_lane[e.lane].append((e.start_ns, e.end_ns))
        for lane, spans in per_lane.items():
            busy_ns[lane] += length(union(clip(spans, start, end)))
    return {
        name: (busy_ns[i] / total_ns if total_ns else float("nan"))
        for i, name in enumerate(timeline.lanes)
    }


def idle_cause(event: Event) -> str | None:
    """What an ``idle`` or ``wait`` span was waiting for: an idle span's ``detail`` (the
    task whose completion released what the thread ran next), :data:`STEP_START_CAUSE`
    when that is empty; ``"wait:" + task`` for a wait span (the control thread blocked on
    that GPU task's OpenCL events). None for other kinds."""
    return span_idle_cause(event.kind, event.task, event.detail)


def idle_by_cause(timeline: Timeline, skip_steps: int = 0) -> dict[str, dict[str, float]]:
    """Per lane name, ``{cause: ms per step}``: the time the lane spent in idle and wait
    spans, by :func:`idle_cause`, summed over the measured steps and divided by their
    number (the mean per step, in ms). Every lane is a key; causes are sorted by time,
    largest first. Time covered by no span at all is not here (see
    :func:`unrecorded_ms`).

    The part of a span after what it waited for was done is :data:`~profiles.kinds.
    WAKE_UP_CAUSE` ("wake-up"), not its cause (:func:`~profiles.kinds.wake_up_ns`)."""
    steps = measured_steps(timeline, skip_steps)
    numbers = {s for s, _, _ in steps}
    sums: list[dict[str, int]] = [defaultdict(int) for _ in timeline.lanes]
    rows = [
        (e.step, e.lane, e.task, e.kind, e.start_ns, e.end_ns, e.detail)
        for e in timeline.events
        if e.step in numbers
    ]
    waiting = [i for i, row in enumerate(rows) if row[3] in ("idle", "wait")]
    for i, late in zip(waiting, wake_up_ns(rows, waiting), strict=True):
        step, lane, task, kind, start, end, detail = rows[i]
        cause = span_idle_cause(kind, task, detail)
        assert cause is not None  # an idle or wait span
        if end - start > late:
            sums[lane][cause] += end - start - late
        if late:
            sums[lane][WAKE_UP_CAUSE] += late
    out = {}
    for i, name in enumerate(timeline.lanes):
        ranked = sorted(sums[i].items(), key=lambda kv: (-kv[1], kv[0]))
        out[name] = {cause: ns * 1e-6 / len(steps) for cause, ns in ranked}
    return out


def unrecorded_ms(timeline: Timeline, skip_steps: int = 0) -> dict[str, float]:
    """Per lane name, the mean time per measured step (ms) covered by none of the lane's
    spans, of any kind. A worker's time after its last task of a step, until the step
    ends, is such a gap: its idle span is only recorded once it has a task to run."""
    steps = measured_steps(timeline, skip_steps)
    by_step = _events_by_step(timeline)
    gap_ns = [0] * len(timeline.lanes)
    for step, start, end in steps:
        per_lane: dict[int, list[tuple[int, int]]] = defaultdict(list)
        for e in by_step.get(step, ()):
            per_lane[e.lane].append((e.start_ns, e.end_ns))
        for lane in range(len(timeline.lanes)):
            covered = length(union(clip(per_lane.get(lane, ()), start, end)))
            gap_ns[lane] += (end - start) - covered
    return {
        name: (gap_ns[i] * 1e-6 / len(steps) if steps else float("nan"))
        for i, name in enumerate(timeline.lanes)
    }


def overlap_fraction(timeline: Timeline, skip_steps: int = 0) -> float:
    """Median over the measured steps of the fraction (0..1) of the step during which at
    least one CPU task (a ``cpu`` span on any lane) and the device (a ``gpu_kernel`` or
    ``copy`` span on the queue lane) were busy at once. NaN when no step is measured."""
    steps = measured_steps(timeline, skip_steps)
    if not steps:
        return float("nan")
    queue = queue_lane(timeline)
    by_step = _events_by_step(timeline)
    fractions = []
    for step, start, end in steps:
        cpu, device = [], []
        for e in by_step.get(step, ()):
            if e.kind == "cpu":
                cpu.append((e.start_ns, e.end_ns))
            elif e.lane == queue and e.kind in DEVICE_KINDS:
                device.append((e.start_ns, e.end_ns))
        both = intersection_length(union(clip(cpu, start, end)), union(clip(device, start, end)))
        fractions.append(both / (end - start) if end > start else 0.0)
    return float(np.median(fractions))


# -- task statistics -------------------------------------------------------------------
def _task_spans(events, kinds=WORK_KINDS) -> dict[str, list[Event]]:
    """Per task, its work spans among ``events``; a task with none (a GPU task recorded
    without device times) gets its dispatch spans."""
    work: dict[str, list[Event]] = defaultdict(list)
    dispatch: dict[str, list[Event]] = defaultdict(list)
    for e in events:
        if e.kind in kinds:
            work[e.task].append(e)
        elif e.kind == "dispatch":
            dispatch[e.task].append(e)
    for task, spans in dispatch.items():
        if task not in work:
            work[task] = spans
    return dict(work)


def task_stats(timeline: Timeline, skip_steps: int = 0) -> dict[str, TaskStats]:
    """Per task, over the measured steps: ``median_ms`` and ``p90_ms`` of its work time per
    step (ms; CPU compute or its kernels', copies' and maps' device time, overlapping
    spans counted once; a GPU task with no device spans is timed by its dispatch),
    ``steps`` (how many steps it ran in) and ``lanes`` (names of the lanes its work ran
    on, in lane order). Tasks in order of first appearance."""
    numbers = {s for s, _, _ in measured_steps(timeline, skip_steps)}
    events = [e for e in timeline.events if e.step in numbers]
    spans = _task_spans(events)
    out: dict[str, TaskStats] = {}
    for task, evs in spans.items():
        per_step: dict[int, list[tuple[int, int]]] = defaultdict(list)
        for e in evs:
            per_step[e.step].append((e.start_ns, e.end_ns))
        ms = [length(union(iv)) * 1e-6 for _, iv in sorted(per_step.items())]
        p = percentiles(ms, qs=(50, 90))
        out[task] = {
            "median_ms": p["median"],
            "p90_ms": p["p90"],
            "steps": len(ms),
            "lanes": [timeline.lanes[i] for i in sorted({e.lane for e in evs})],
        }
    return out
