"""Timelines as Chrome Trace Event Format JSON, for Perfetto (ui.perfetto.dev) and
chrome://tracing.

The file is ``{"traceEvents": [...], "displayTimeUnit": "ms"}`` with one process and one
thread (track) per lane, plus a ``steps`` track with one span per step. Every span is a
complete event (``"ph": "X"``) with ``ts`` and ``dur`` in microseconds (floats) from the
first step's start, ``cat`` its kind and ``args`` its step and detail. Idle and wait spans
are included (``cat`` "idle" / "wait").

Spans on one track must nest, so the queue lane's device spans are split by kind: kernels
stay on the queue's track, copies go to an ``opencl-copies`` track and maps to an
``opencl-maps`` track. Should spans of one track still overlap without nesting (a
predicted timeline, say), the later ones go to an overflow track named ``<lane> #2`` (and
so on), as Perfetto would otherwise do silently. :func:`check_nesting` checks a trace.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

from taskgraph import GPU_LANE_NAME

from .kinds import WAKE_UP_CAUSE, WORK_KINDS, wake_up_ns
from .stats import queue_lane
from .timeline import Event, Timeline

PID = 1
#: The process of the device's tracks (the OpenCL queue's kernels, copies and maps).
DEVICE_PID = 2
#: Process ids a run takes in a merged trace (:func:`merged_chrome_trace`).
PIDS_PER_RUN = 2
STEPS_TRACK = "steps"
COPIES_TRACK = "opencl-copies"
MAPS_TRACK = "opencl-maps"

#: Device spans of the queue lane that leave the queue's own track, and where they go.
QUEUE_SPLIT = {"copy": COPIES_TRACK, "map": MAPS_TRACK}

#: Two times closer than this (us) are equal when checking nesting: ns integers become
#: float microseconds, and ``ts + dur`` may round past the next span's ``ts``.
TOLERANCE_US = 1e-3


def process_name(timeline: Timeline) -> str:
    """``"scene / mode"`` from the run's description where present, else the graph's name (then the
    executor's, then "hetsim"); ``" (predicted)"`` appended for a predicted timeline."""
    parts = [str(v) for v in (timeline.run.scene, timeline.run.mode) if v]
    name = " / ".join(parts) or timeline.graph or timeline.executor or "hetsim"
    if timeline.run.predicted:
        name += " (predicted)"
    return name


def track_of(timeline: Timeline, event: Event) -> str:
    """The name of the track an event is drawn on: its lane's name, except for copies and
    maps on the queue lane (:data:`QUEUE_SPLIT`)."""
    if event.lane == queue_lane(timeline) and event.kind in QUEUE_SPLIT:
        return QUEUE_SPLIT[event.kind]
    return timeline.lanes[event.lane]


def _ordered_tracks(timeline: Timeline, used: set[str]) -> list[str]:
    """Track names in display order: each lane, and the queue's split tracks after it."""
    queue = queue_lane(timeline)
    order = []
    for i, name in enumerate(timeline.lanes):
        order.append(name)
        if i == queue:
            order += [t for t in QUEUE_SPLIT.values() if t in used]
    return order


def _nest_into_subtracks(spans: list[tuple[int, int, Any]]) -> list[list[Any]]:
    """Split ``(start, end, item)`` spans into as few lists as greedily possible in which
    every two spans are disjoint or nested; the first list gets most spans."""
    subtracks: list[tuple[list[int], list[Any]]] = []  # (stack of open ends, items)
    for start, end, item in sorted(spans, key=lambda s: (s[0], -s[1])):
        for stack, items in subtracks:
            while stack and stack[-1] <= start:
                stack.pop()
            if not stack or end <= stack[-1]:
                stack.append(end)
                items.append(item)
                break
        else:
            subtracks.append(([end], [item]))
    return [items for _, items in subtracks]


def _span_name(timeline: Timeline, e: Event) -> str:
    """A device command by its kernel's label (a GPU task's commands differ by it), an
    idle or wait span by its kind and task, anything else by its task."""
    if e.lane == queue_lane(timeline) and e.detail:
        return e.detail
    return f"{e.kind}: {e.task}" if e.kind in ("idle", "wait") else e.task


def _wake_up_spans(timeline: Timeline) -> list[tuple[Event, int]]:
    """``(span, ns)`` of each idle or wait span with wake-up latency at its end."""
    rows = [
        (e.step, e.lane, e.task, e.kind, e.start_ns, e.end_ns, e.detail) for e in timeline.events
    ]
    waiting = [i for i, e in enumerate(timeline.events) if e.kind in ("idle", "wait")]
    return [
        (timeline.events[i], late)
        for i, late in zip(waiting, wake_up_ns(rows, waiting), strict=True)
        if late > 0
    ]


def _flows(timeline: Timeline) -> list[tuple[Event, Event]]:
    """``(from, to)`` spans of each dependency ``u -> v`` of ``run.edges`` in each
    step whose tasks ran on different threads: from ``u``'s last work span (its last
    device command for a GPU task) to ``v``'s first span that is not idle (its dispatch
    for a GPU task). Dependencies between two GPU tasks are left out: the in-order
    queue, not a thread, enables the second. Empty without ``run.edges``."""
    edges = timeline.run.edges or ()
    tasks = timeline.run.tasks
    work: dict[tuple[int, str], Event] = {}
    dispatch: dict[tuple[int, str], Event] = {}
    first: dict[tuple[int, str], Event] = {}
    for e in timeline.events:
        key = (e.step, e.task)
        if e.kind in WORK_KINDS and (key not in work or e.end_ns >= work[key].end_ns):
            work[key] = e
        elif e.kind == "dispatch":
            dispatch.setdefault(key, e)
        if e.kind not in ("idle", "wait") and (
            key not in first or e.start_ns < first[key].start_ns
        ):
            first[key] = e
    last = {**dispatch, **work}
    out = []
    steps = sorted({s for s, _, _ in timeline.steps} | {e.step for e in timeline.events})
    for step in steps:
        for u, v in edges:
            if tasks.get(u) == "gpu" and tasks.get(v) == "gpu":
                continue
            a, b = last.get((step, u)), first.get((step, v))
            if a is not None and b is not None and a.lane != b.lane:
                out.append((a, b))
    return out


def _counters(timeline: Timeline, us) -> list[dict[str, Any]]:
    """Counter events: ``busy workers`` (CPU worker lanes in a ``cpu`` span) and ``queue
    depth`` (device commands enqueued and not finished: each counts from the end of its
    task's dispatch, the latest it can have been enqueued, or its own start if earlier,
    to its end)."""
    queue = queue_lane(timeline)
    busy: list[tuple[int, int]] = []
    depth: list[tuple[int, int]] = []
    dispatched: dict[tuple[int, str], int] = {}
    for e in timeline.events:
        if e.kind == "dispatch":
            dispatched[(e.step, e.task)] = e.end_ns
        elif e.kind == "cpu" and e.lane != queue and timeline.lanes[e.lane] != GPU_LANE_NAME:
            busy += [(e.start_ns, 1), (e.end_ns, -1)]
    for e in timeline.events:
        if e.lane == queue and e.kind in ("gpu_kernel", "copy", "map"):
            enqueued = min(dispatched.get((e.step, e.task), e.start_ns), e.start_ns)
            depth += [(enqueued, 1), (e.end_ns, -1)]
    out = []
    for name, changes, pid in (("busy workers", busy, PID), ("queue depth", depth, DEVICE_PID)):
        level = 0
        for t, delta in sorted(changes):  # at one instant, ends (-1) before starts
            level += delta
            out.append({"ph": "C", "name": name, "pid": pid, "ts": us(t), "args": {name: level}})
    return out


def chrome_trace(
    timeline: Timeline, idle: bool = False, origin_ns: int | None = None
) -> dict[str, Any]:
    """The timeline as a Chrome Trace Event Format dict (see the module docstring).

    Times are microseconds from ``origin_ns``, by default the first step's start (the
    first event's when no step completed). ``idle``: also draw idle spans as slices
    (else idle time is the gap between slices). ``otherData`` keeps the graph, executor,
    ``run``, ``clock`` and ``error``, and for a trimmed timeline (a window of a long run)
    ``steps_kept`` and ``run_steps``.
    """
    if origin_ns is not None:
        origin = origin_ns
    elif timeline.steps:
        origin = min(start for _, start, _ in timeline.steps)
    elif timeline.events:
        origin = min(e.start_ns for e in timeline.events)
    else:
        origin = 0

    def us(ns: int) -> float:
        return (ns - origin) / 1000.0

    by_track: dict[str, list[tuple[int, int, Event]]] = defaultdict(list)
    for e in timeline.events:
        if e.kind != "idle" or idle:
            by_track[track_of(timeline, e)].append((e.start_ns, e.end_ns, e))
    wake_ups = _wake_up_spans(timeline)
    late_by_span = {id(e): late for e, late in wake_ups}

    names: list[str] = [STEPS_TRACK]
    spans: list[tuple[str, dict[str, Any]]] = []
    for step, start, end in timeline.steps:
        spans.append(
            (
                STEPS_TRACK,
                {
                    "name": f"step {step}",
                    "cat": "step",
                    "ts": us(start),
                    "dur": (end - start) / 1000.0,
                    "args": {"step": step},
                },
            )
        )
    track_ids: dict[int, str] = {}  # id(event) -> its (sub)track
    for e, late in wake_ups:
        if e.kind == "idle" and not idle:  # the latency alone, on the idle thread's track
            by_track[track_of(timeline, e)].append((e.end_ns - late, e.end_ns, e))
    for track in _ordered_tracks(timeline, set(by_track)):
        parts = _nest_into_subtracks(by_track.get(track, []))
        for k, items in enumerate(parts or [[]]):
            name = track if k == 0 else f"{track} #{k + 1}"
            names.append(name)
            for e in items:
                whole = e.kind != "idle" or idle
                if whole and id(e) not in track_ids:
                    track_ids[id(e)] = name
                    spans.append(
                        (
                            name,
                            {
                                "name": _span_name(timeline, e),
                                "cat": e.kind,
                                "ts": us(e.start_ns),
                                "dur": e.duration_ns / 1000.0,
                                "args": {"step": e.step, "task": e.task, "detail": e.detail},
                            },
                        )
                    )
                late = late_by_span.get(id(e), 0)
                if late and (not whole or e.kind == "wait" or idle):
                    late_by_span.pop(id(e))
                    track_ids.setdefault(id(e), name)
                    spans.append(
                        (
                            name,
                            {
                                "name": WAKE_UP_CAUSE,
                                "cat": WAKE_UP_CAUSE,
                                "ts": us(e.end_ns - late),
                                "dur": late / 1000.0,
                                "args": {"step": e.step, "task": e.task, "after": e.detail},
                            },
                        )
                    )

    device = [n for n in names if _is_device_track(timeline, n)]
    host = [n for n in names if n not in device]
    tids = {name: i for i, name in enumerate(host)}
    tids.update({name: len(host) + i for i, name in enumerate(device)})
    pid_of = {name: (DEVICE_PID if name in device else PID) for name in names}
    events: list[dict[str, Any]] = [
        {"ph": "M", "name": "process_name", "pid": PID, "args": {"name": process_name(timeline)}},
        {"ph": "M", "name": "process_sort_index", "pid": PID, "args": {"sort_index": 0}},
    ]
    if device:
        label = str(timeline.run.device or "OpenCL device")
        events += [
            {"ph": "M", "name": "process_name", "pid": DEVICE_PID, "args": {"name": label}},
            {"ph": "M", "name": "process_sort_index", "pid": DEVICE_PID, "args": {"sort_index": 1}},
        ]
    for name, tid in tids.items():
        pid = pid_of[name]
        events.append(
            {"ph": "M", "name": "thread_name", "pid": pid, "tid": tid, "args": {"name": name}}
        )
        events.append(
            {
                "ph": "M",
                "name": "thread_sort_index",
                "pid": pid,
                "tid": tid,
                "args": {"sort_index": tid},
            }
        )
    for track, span in spans:
        events.append({"ph": "X", "pid": pid_of[track], "tid": tids[track], **span})
    for n, (a, b) in enumerate(_flows(timeline)):
        flow = {"cat": "dependency", "name": f"{a.task} -> {b.task}", "id": n + 1}
        if id(a) not in track_ids or id(b) not in track_ids:
            continue  # not drawn (an idle span without idle slices)
        for e, ph in ((a, "s"), (b, "f")):
            track = track_ids[id(e)]
            mid = us(e.start_ns) + e.duration_ns / 2000.0  # inside the slice it binds to
            event = {"ph": ph, **flow, "pid": pid_of[track], "tid": tids[track], "ts": mid}
            if ph == "f":
                event["bp"] = "e"
            events.append(event)
    events += _counters(timeline, us)
    return {
        "traceEvents": events,
        "displayTimeUnit": "ms",
        "otherData": {
            "graph": timeline.graph,
            "executor": timeline.executor,
            "run": timeline.run.to_dict(),
            "clock": timeline.clock,
            "error": timeline.error,
            **(
                {
                    "steps_kept": timeline.kept_steps_text(),
                    "run_steps": timeline.aggregates["steps"],
                }
                if timeline.trimmed and timeline.aggregates is not None  # trimmed implies it
                else {}
            ),
        },
    }


def _is_device_track(timeline: Timeline, track: str) -> bool:
    """Whether ``track`` (or an overflow ``<track> #k``) shows the OpenCL queue's spans."""
    queue = queue_lane(timeline)
    if queue is None:
        return False
    base = track.split(" #")[0]
    return base == timeline.lanes[queue] or base in QUEUE_SPLIT.values()


def merged_chrome_trace(timelines: dict[str, Timeline], idle: bool = False) -> dict[str, Any]:
    """One trace of several runs (``{label: timeline}``, a comparison's), each run's
    processes named ``"<label>: ..."`` and numbered apart, every run's time zero its own
    first step's start so that their steps line up from 0 us. ``otherData`` has each
    run's under its label."""
    events: list[dict[str, Any]] = []
    other: dict[str, Any] = {}
    for k, (label, tl) in enumerate(timelines.items()):
        trace = chrome_trace(tl, idle=idle)
        offset = k * PIDS_PER_RUN
        for e in trace["traceEvents"]:
            e = {**e, "pid": e["pid"] + offset}
            if e["ph"] == "M" and e["name"] == "process_name":
                e["args"] = {"name": f"{label}: {e['args']['name']}"}
            elif e["ph"] == "M" and e["name"] == "process_sort_index":
                e["args"] = {"sort_index": e["args"]["sort_index"] + offset}
            elif e["ph"] in ("s", "f"):
                e["id"] = e["id"] + offset * 10**7  # flow ids are global to the trace
            events.append(e)
        other[label] = trace["otherData"]
    return {"traceEvents": events, "displayTimeUnit": "ms", "otherData": {"runs": other}}


def save_merged_chrome_trace(timelines: dict[str, Timeline], path: str | Path) -> Path:
    """Write :func:`merged_chrome_trace` of ``timelines`` as JSON to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(merged_chrome_trace(timelines), separators=(",", ":")))
    return path


def save_chrome_trace(timeline: Timeline, path: str | Path, idle: bool = False) -> Path:
    """Write :func:`chrome_trace` of ``timeline`` as JSON to ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(chrome_trace(timeline, idle=idle), separators=(",", ":")))
    return path


def check_nesting(trace: dict[str, Any] | list[dict[str, Any]]) -> list[str]:
    """Problems that would make a viewer misdraw ``trace`` (a trace dict or its list of
    events); empty when there are none. Checks that every complete (``X``) event has a
    numeric ``ts`` and a non-negative ``dur``, that every two X events of one (pid, tid)
    are disjoint or nested (within :data:`TOLERANCE_US`), and that every (pid, tid) with
    X events has a ``thread_name``."""
    events = trace.get("traceEvents", []) if isinstance(trace, dict) else trace
    problems: list[str] = []
    named = {
        (e.get("pid"), e.get("tid"))
        for e in events
        if e.get("ph") == "M" and e.get("name") == "thread_name"
    }
    tracks: dict[tuple[Any, Any], list[tuple[float, float, str]]] = defaultdict(list)
    for i, e in enumerate(events):
        if e.get("ph") != "X":
            continue
        ts, dur = e.get("ts"), e.get("dur")
        if not isinstance(ts, (int, float)) or not isinstance(dur, (int, float)) or dur < 0:
            problems.append(f"event {i} ({e.get('name')!r}) has ts={ts!r}, dur={dur!r}")
            continue
        tracks[(e.get("pid"), e.get("tid"))].append((ts, ts + dur, str(e.get("name"))))
    for key in sorted(tracks, key=str):
        pid, tid = key
        if key not in named:
            problems.append(f"pid {pid} tid {tid} has spans but no thread_name")
        open_spans: list[tuple[float, str]] = []  # (end, name) of enclosing spans
        for start, end, name in sorted(tracks[key], key=lambda s: (s[0], -s[1])):
            while open_spans and open_spans[-1][0] <= start + TOLERANCE_US:
                open_spans.pop()
            if open_spans and end > open_spans[-1][0] + TOLERANCE_US:
                outer_end, outer = open_spans[-1]
                problems.append(
                    f"pid {pid} tid {tid}: {name!r} [{start:.3f}, {end:.3f}] us overlaps "
                    f"{outer!r} (ending {outer_end:.3f} us) without nesting"
                )
                continue
            open_spans.append((end, name))
    return problems
