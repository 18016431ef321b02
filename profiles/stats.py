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


class PathSpan(TypedDict):
    """One span on :func:`complete_critical_path` (times in ms from the step's start)."""

    task: str
    lane: str
    kind: str
    start_ms: float
    end_ms: float


class PathLink(TypedDict):
    """A wait between two spans of :func:`complete_critical_path` (or before the first,
    after the last): its :data:`PATH_CAUSES` cause, its lanes and times (ms)."""

    cause: str
    from_lane: str
    to_lane: str
    start_ms: float
    end_ms: float


class CompletePath(TypedDict):
    """What :func:`complete_critical_path` returns."""

    step: int
    step_ms: float
    spans: list[PathSpan]
    links: list[PathLink]
    ms_by_cause: dict[str, float]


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


class PathEntry(TypedDict):
    """One task on :func:`critical_path` (times in ms from the step's start)."""

    task: str
    lane: str
    start_ms: float
    end_ms: float
    gap_ms: float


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


def graph_edges(timeline: Timeline) -> list[tuple[str, str]]:
    """The graph's scheduling dependencies ``(before, after)`` (``Timeline.run.edges``).

    Raises:
        ValueError: the graph's edges were not recorded (timelines recorded before the
            executors stored the graph).
    """
    if timeline.run.edges is None:
        raise ValueError("the timeline's run description has no edges: not recorded")
    return list(timeline.run.edges)


def critical_path(timeline: Timeline, step: int) -> list[PathEntry]:
    """The chain of tasks that ended ``step``, first task first.

    Starts from the task whose work ends last in the step and repeatedly steps back to
    the predecessor (per ``meta["edges"]``) whose work ended latest. A task's work is
    the union of its cpu, gpu_kernel, copy and map spans in the step (its dispatch
    span for a GPU task with no device spans). Each entry is ``{"task", "lane",
    "start_ms", "end_ms", "gap_ms"}``: times in ms from the step's start (first work
    start, last work end), ``lane`` the name(s) of the lanes the work ran on joined by
    "+", and ``gap_ms`` this task's start minus its predecessor's end (scheduling
    latency and synchronisation cost; for the first task, its start after the step's).

    Raises:
        ValueError: when ``meta`` has no ``"edges"`` or the step did not complete.
    """
    edges = graph_edges(timeline)
    starts = {s: start for s, start, _ in timeline.steps}
    if step not in starts:
        raise ValueError(
            f"step {step} is not a completed step of this timeline "
            f"(steps {timeline.kept_steps_text()})"
        )
    t0 = starts[step]
    spans = _task_spans(timeline.of_step(step))
    if not spans:
        return []
    interval = {
        t: (min(e.start_ns for e in evs), max(e.end_ns for e in evs)) for t, evs in spans.items()
    }
    lanes = {
        t: "+".join(timeline.lanes[i] for i in sorted({e.lane for e in evs}))
        for t, evs in spans.items()
    }
    preds: dict[str, list[str]] = defaultdict(list)
    for u, v in edges:
        preds[v].append(u)
    task = max(interval, key=lambda t: (interval[t][1], interval[t][0]))
    chain = [task]
    while True:
        candidates = [u for u in preds.get(task, ()) if u in interval and u not in chain]
        if not candidates:
            break
        task = max(candidates, key=lambda t: (interval[t][1], interval[t][0]))
        chain.append(task)
    chain.reverse()
    path: list[PathEntry] = []
    previous_end = t0
    for t in chain:
        start, end = interval[t]
        path.append(
            {
                "task": t,
                "lane": lanes[t],
                "start_ms": (start - t0) * 1e-6,
                "end_ms": (end - t0) * 1e-6,
                "gap_ms": (start - previous_end) * 1e-6,
            }
        )
        previous_end = end
    return path


# -- the complete critical path --------------------------------------------------------

#: Causes of the waits on :func:`complete_critical_path`, in the order tables list them.
PATH_CAUSES = {
    "step start": "from the step's start to the first span",
    "worker wake-up": "a CPU worker started its task after the task it needed ended",
    "control-thread wake-up": "the control thread went on after the work it waited for ended",
    "launch": "a command started on the device after its dispatch ended",
    "queue": "a command waited behind an earlier command on the in-order queue",
    "same thread": "a thread went on after its own previous span",
    "data": "a span started after a predecessor's span on another lane ended",
    "tail": "from the last span's end to the step's end",
}

#: Slack (ns) when asking whether a span ended before another started: device times
#: sit on the host clock within the clock fit's residual (a few µs).
PATH_TOLERANCE_NS = 5_000

#: Kinds of span a path may pass through (idle spans are what it explains).
_PATH_KINDS = (*BUSY_KINDS, "wait")


def complete_critical_path(timeline: Timeline, step: int) -> CompletePath:
    """The chain of spans and waits that set ``step``'s duration, walked back from its end.

    From the span that ends last (a control thread's wait first on a tie) the walk
    steps back, at each span, to what it waited for: the latest-ending of its lane's
    previous span (an earlier command on the in-order queue, or the thread's own
    previous span), for a device command its task's dispatch, and the spans of its
    task's predecessors in ``meta["edges"]``. A control thread's ``wait`` span instead
    steps back to its task's last device span (the time between that span's end and the
    wait's return is the control thread's wake-up). Spans count as ended before another
    starts within :data:`PATH_TOLERANCE_NS`. Each wait between two spans on the path is
    a :class:`PathLink` of a cause in :data:`PATH_CAUSES`; the first link runs from the
    step's start, the last to its end, so spans plus links cover the step (ms).

    Returns ``{"step", "step_ms", "spans", "links", "ms_by_cause"}``, spans and links
    first first; ``ms_by_cause`` sums the links' ms by cause (``"work"``: the spans).

    Raises:
        ValueError: when ``meta`` has no ``"edges"`` or the step did not complete.
    """
    edges = graph_edges(timeline)
    bounds = {s: (start, end) for s, start, end in timeline.steps}
    if step not in bounds:
        raise ValueError(
            f"step {step} is not a completed step of this timeline "
            f"(steps {timeline.kept_steps_text()})"
        )
    t0, t_end = bounds[step]
    events = [e for e in timeline.of_step(step) if e.kind in _PATH_KINDS]
    preds: dict[str, set[str]] = defaultdict(set)
    for u, v in edges:
        preds[v].add(u)
    queue = queue_lane(timeline)
    control = {i for i, n in enumerate(timeline.lanes) if n in ("gpu-control", "serial")}
    by_lane: dict[int, list[Event]] = defaultdict(list)
    by_task: dict[str, list[Event]] = defaultdict(list)
    for e in events:
        by_lane[e.lane].append(e)
        by_task[e.task].append(e)

    def ms(ns: int) -> float:
        return (ns - t0) * 1e-6

    def latest(candidates, before_ns: int) -> Event | None:
        fit = [c for c in candidates if c.end_ns <= before_ns + PATH_TOLERANCE_NS]
        return max(fit, key=lambda c: (c.end_ns, c.start_ns), default=None)

    spans: list[PathSpan] = []
    links: list[PathLink] = []

    def link(cause: str, before: Event | None, after: Event | None, a: int, b: int) -> None:
        if b - a >= 1:  # a wait of no time is no wait
            links.append(
                {
                    "cause": cause,
                    "from_lane": timeline.lanes[before.lane] if before else "",
                    "to_lane": timeline.lanes[after.lane] if after else "",
                    "start_ms": ms(a),
                    "end_ms": ms(b),
                }
            )

    if events:
        current = max(events, key=lambda e: (e.end_ns, e.kind == "wait", e.start_ns))
        link("tail", current, None, current.end_ns, t_end)
        seen: set[Event] = set()
        while current not in seen:
            seen.add(current)
            if current.kind == "wait":
                device = latest(
                    [e for e in by_task[current.task] if e.lane == queue], current.end_ns
                )
                if device is not None:
                    link("control-thread wake-up", device, current, device.end_ns, current.end_ns)
                    current = device
                    continue
            spans.append(
                {
                    "task": current.task,
                    "lane": timeline.lanes[current.lane],
                    "kind": current.kind,
                    "start_ms": ms(current.start_ns),
                    "end_ms": ms(current.end_ns),
                }
            )
            start = current.start_ns
            lane_prev = latest([e for e in by_lane[current.lane] if e is not current], start)
            options: list[tuple[Event, str]] = []
            if lane_prev is not None:
                options.append((lane_prev, "queue" if current.lane == queue else "same thread"))
            if current.lane == queue:
                dispatch = latest([e for e in by_task[current.task] if e.kind == "dispatch"], start)
                if dispatch is not None:
                    options.append((dispatch, "launch"))
            if current.lane in control:
                hand_over = "control-thread wake-up"
            elif current.lane == queue:
                hand_over = "data"
            else:
                hand_over = "worker wake-up"
            for p in preds.get(current.task, ()):
                done = latest([e for e in by_task[p] if e.kind != "wait"], start)
                if done is not None:
                    options.append((done, hand_over))
            if not options:
                break
            before, cause = max(options, key=lambda o: (o[0].end_ns, o[0].start_ns))
            link(cause, before, current, before.end_ns, start)
            current = before
        link("step start", None, current, t0, current.start_ns)
    else:
        link("step start", None, None, t0, t_end)
    spans.reverse()
    links.reverse()
    by_cause: dict[str, float] = {"work": sum(s["end_ms"] - s["start_ms"] for s in spans)}
    for entry in links:
        by_cause[entry["cause"]] = (
            by_cause.get(entry["cause"], 0.0) + entry["end_ms"] - entry["start_ms"]
        )
    return {
        "step": step,
        "step_ms": (t_end - t0) * 1e-6,
        "spans": spans,
        "links": links,
        "ms_by_cause": by_cause,
    }


def path_frequency(timeline: Timeline, skip_steps: int = 0) -> dict[str, float]:
    """Per task, the fraction (0..1) of the kept measured steps whose
    :func:`complete_critical_path` passes through one of its spans; most often first."""
    steps = [s for s, _, _ in measured_steps(timeline, skip_steps)]
    counts: dict[str, int] = defaultdict(int)
    for s in steps:
        for task in {span["task"] for span in complete_critical_path(timeline, s)["spans"]}:
            counts[task] += 1
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    return {task: n / len(steps) for task, n in ranked}
