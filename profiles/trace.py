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

from .stats import queue_lane
from .timeline import Event, Timeline

PID = 1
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


def chrome_trace(timeline: Timeline) -> dict[str, Any]:
    """The timeline as a Chrome Trace Event Format dict (see the module docstring).

    Times are microseconds from the first step's start (from the first event's when no
    step completed). ``otherData`` keeps the graph, executor and ``meta``, and for a
    trimmed timeline (a window of a long run) ``steps_kept`` and ``run_steps``.
    """
    if timeline.steps:
        origin = min(start for _, start, _ in timeline.steps)
    elif timeline.events:
        origin = min(e.start_ns for e in timeline.events)
    else:
        origin = 0

    def us(ns: int) -> float:
        return (ns - origin) / 1000.0

    by_track: dict[str, list[tuple[int, int, Event]]] = defaultdict(list)
    for e in timeline.events:
        by_track[track_of(timeline, e)].append((e.start_ns, e.end_ns, e))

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
    for track in _ordered_tracks(timeline, set(by_track)):
        parts = _nest_into_subtracks(by_track.get(track, []))
        for k, items in enumerate(parts or [[]]):
            name = track if k == 0 else f"{track} #{k + 1}"
            names.append(name)
            for e in items:
                label = f"{e.kind}: {e.task}" if e.kind in ("idle", "wait") else e.task
                spans.append(
                    (
                        name,
                        {
                            "name": label,
                            "cat": e.kind,
                            "ts": us(e.start_ns),
                            "dur": e.duration_ns / 1000.0,
                            "args": {"step": e.step, "task": e.task, "detail": e.detail},
                        },
                    )
                )

    tids = {name: i for i, name in enumerate(names)}
    events: list[dict[str, Any]] = [
        {"ph": "M", "name": "process_name", "pid": PID, "args": {"name": process_name(timeline)}}
    ]
    for name, tid in tids.items():
        events.append(
            {"ph": "M", "name": "thread_name", "pid": PID, "tid": tid, "args": {"name": name}}
        )
        events.append(
            {
                "ph": "M",
                "name": "thread_sort_index",
                "pid": PID,
                "tid": tid,
                "args": {"sort_index": tid},
            }
        )
    for track, span in spans:
        events.append({"ph": "X", "pid": PID, "tid": tids[track], **span})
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


def save_chrome_trace(timeline: Timeline, path: str | Path) -> Path:
    """Write :func:`chrome_trace` of ``timeline`` as JSON to ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(chrome_trace(timeline), separators=(",", ":")))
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
