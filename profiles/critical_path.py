"""The critical path of a recorded step: the data-edge path (:func:`critical_path`) and
the complete one (:func:`complete_critical_path`: data edges, waits behind earlier
commands on the in-order queue, wake-up latency, the tail to the step's end), and how
often each task is on it over a run (:func:`path_frequency`). Times in ms from the
step's start unless a name says ns."""

from __future__ import annotations

from collections import defaultdict
from typing import TypedDict

from .kinds import BUSY_KINDS
from .stats import _task_spans, measured_steps, queue_lane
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


class PathEntry(TypedDict):
    """One task on :func:`critical_path` (times in ms from the step's start)."""

    task: str
    lane: str
    start_ms: float
    end_ms: float
    gap_ms: float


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
    the predecessor (per ``run.edges``) whose work ended latest. A task's work is
    the union of its cpu, gpu_kernel, copy and map spans in the step (its dispatch
    span for a GPU task with no device spans). Each entry is ``{"task", "lane",
    "start_ms", "end_ms", "gap_ms"}``: times in ms from the step's start (first work
    start, last work end), ``lane`` the name(s) of the lanes the work ran on joined by
    "+", and ``gap_ms`` this task's start minus its predecessor's end (scheduling
    latency and synchronisation cost; for the first task, its start after the step's).

    Raises:
        ValueError: when the run description has no ``edges`` or the step did not complete.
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
    task's predecessors in ``run.edges``. A control thread's ``wait`` span instead
    steps back to its task's last device span (the time between that span's end and the
    wait's return is the control thread's wake-up). Spans count as ended before another
    starts within :data:`PATH_TOLERANCE_NS`. Each wait between two spans on the path is
    a :class:`PathLink` of a cause in :data:`PATH_CAUSES`; the first link runs from the
    step's start, the last to its end, so spans plus links cover the step (ms).

    Returns ``{"step", "step_ms", "spans", "links", "ms_by_cause"}``, spans and links
    first first; ``ms_by_cause`` sums the links' ms by cause (``"work"``: the spans).

    Raises:
        ValueError: when the run description has no ``edges`` or the step did not complete.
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
