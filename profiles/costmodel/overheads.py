"""Scheduling overheads read from one recorded step: wake-up latencies, the control
loop, the wait's return, command gaps, and the interpreter lock's hand-overs."""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import fields
from typing import Any

from taskgraph.replay import Overheads

from ..timeline import Event
from .costs import _median


class _OverheadSamples:
    """Samples (s) of the scheduling overheads of one step, or of several."""

    def __init__(self) -> None:
        self.values: dict[str, list[float]] = defaultdict(list)
        self.post_wait: list[tuple[float, int]] = []  # (work after a wait, commands read)
        self.wake_after_wait: list[tuple[float, int]] = []  # (from a wait's end, commands)

    def add(self, key: str, work_s: float, count: int, length_ns: int) -> None:
        if key == "post_wait":
            self.post_wait.append((work_s, count))
        elif key == "worker_wake_after_wait":
            self.wake_after_wait.append((work_s, count))
        elif key == "launch_after_dispatch":
            self.values["launch"].append(length_ns * 1e-9)  # may be negative
        else:
            self.values[key].append(work_s)

    @classmethod
    def merged(cls, parts: list[_OverheadSamples]) -> _OverheadSamples:
        out = cls()
        for p in parts:
            for k, v in p.values.items():
                out.values[k].extend(v)
            out.post_wait.extend(p.post_wait)
            out.wake_after_wait.extend(p.wake_after_wait)
        return out

    def fields(self, fallback: Overheads) -> dict[str, float]:
        """``Overheads`` fields (s): the median of each one's samples, not below 0 (the
        launch offset excepted); a field with no sample takes ``fallback``'s value when
        another field depends on it, and is left out otherwise."""
        out: dict[str, float] = {}
        for f in fields(Overheads):
            key = f.name[:-2]
            if key in ("record_per_command", "worker_wake") or not self.values.get(key):
                continue
            m = _median(self.values[key])
            out[f.name] = m if key == "launch" else max(0.0, m)
        gap = out.get("control_gap_s", fallback.control_gap_s)
        per_command = [(w - gap) / n for w, n in self.post_wait if n > 0]
        if per_command:
            out["record_per_command_s"] = max(0.0, _median(per_command))
        per_command_s = out.get("record_per_command_s", fallback.record_per_command_s)
        # A worker released by a wait starts after the waited tasks' times were read.
        wake = list(self.values.get("worker_wake", []))
        wake += [w - per_command_s * n for w, n in self.wake_after_wait]
        if wake:
            out["worker_wake_s"] = max(0.0, _median(wake))
        return out


#: A CPU task that ended at most this long (ns) after another thread let go of the
#: interpreter lock is taken to have waited for it (the hand-over wakes a thread).
GIL_HANDOFF_NS = 15_000


def _gil_holds(
    evs: list[Event], start: int, end: int, control: int, workers: list[int]
) -> dict[int, list[tuple[int, int]]]:
    """Per thread lane, the intervals of ``[start, end)`` during which it held the
    interpreter lock: the control thread but while idle or waiting, a worker but while
    idle or in a task (its kernels are nogil)."""
    out = {}
    for lane in (control, *workers):
        free = sorted(
            (e.start_ns, e.end_ns)
            for e in evs
            if e.lane == lane
            and (e.kind in ("idle", "wait") or (lane != control and e.kind == "cpu"))
        )
        holds, t = [], start
        for s, e in free:
            if s > t:
                holds.append((t, s))
            t = max(t, e)
        if end > t:
            holds.append((t, end))
        out[lane] = holds
    return out


def _gil_delayed_from(span: Event, held: dict[int, list[tuple[int, int]]]) -> int | None:
    """When another thread held the lock until shortly before ``span`` (a CPU task)
    ended, the earliest time its kernel can have ended: the start of that hold (or the
    span's start); None when nothing suggests it waited."""
    end, lower = span.end_ns, None
    for lane, holds in held.items():
        if lane == span.lane:
            continue
        for a, b in holds:
            if a < end - 1_000 and b > end - GIL_HANDOFF_NS:
                candidate = max(span.start_ns, a)
                lower = candidate if lower is None else min(lower, candidate)
    return lower


#: Overhead samples that are device time, not a host thread's work.
_DEVICE_OVERHEADS = ("command_gap", "launch_after_dispatch")
#: Overhead samples that are a blocked thread's wake-up latency (the time until the OS
#: runs it again), not host work: they are fitted as elapsed time, take no host core in
#: the fit's sharing, and the replay passes them as delays
#: (``taskgraph.replay.LATENCY_OVERHEADS``).
_LATENCY_OVERHEADS = (
    "worker_start",
    "worker_wake",
    "worker_wake_after_wait",
    "control_wake",
    "wait_blocked",
)
#: The :data:`taskgraph.replay.WAKE_KINDS` fraction each latency sample counts toward.
WAKE_KIND_OF = {
    "worker_start": "worker_start",
    "worker_wake": "worker_wake",
    "worker_wake_after_wait": "worker_wake",
    "control_wake": "control_wake",
    "wait_blocked": "wait_blocked",
}
#: ns: kernels less than this apart are one run of kernels (queued back to back: a woken
#: thread that waits for the device's cores waits for the whole run).
KERNEL_RUN_GAP_NS = 50_000
#: ns: a run of kernels must have held the cores at least this long during a latency for
#: the thread to have waited for it.
KERNEL_HOLD_NS = 60_000


def kernel_runs(kernels: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Kernel spans ``(start_ns, end_ns)`` merged into runs: a kernel that starts less than
    :data:`KERNEL_RUN_GAP_NS` after the previous one's end continues its run."""
    runs: list[list[int]] = []
    for ks, ke in sorted(kernels):
        if runs and ks - runs[-1][1] < KERNEL_RUN_GAP_NS:
            runs[-1][1] = max(runs[-1][1], ke)
        else:
            runs.append([ks, ke])
    return [(s, e) for s, e in runs]


def kernel_verdict(
    start: int, end: int, kernels: list[tuple[int, int]], runs: list[tuple[int, int]]
) -> tuple[str, int] | None:
    """What a wake-up latency ``[start, end)`` (ns) did about the host-occupying kernels
    (``kernels``, their :func:`kernel_runs` ``runs``): ``("shared", 0)`` when the thread
    started while a kernel ran (it was run beside it); ``("waited", t)`` when it started
    after the end ``t`` of a run that held the cores at least :data:`KERNEL_HOLD_NS` of
    the latency (it was not run until the run ended); None when no kernel bears on it."""
    for ks, ke in kernels:
        if ks < end < ke:
            return "shared", 0
    waited = [re for rs, re in runs if start < re <= end and re - max(start, rs) >= KERNEL_HOLD_NS]
    return ("waited", max(waited)) if waited else None


#: Overhead samples that take no host core.
_NO_HOST_OVERHEADS = _DEVICE_OVERHEADS + _LATENCY_OVERHEADS


def _step_overheads(
    evs: list[Event], start: int, end: int, control: int, queue: int, workers: list[int]
) -> list[tuple[str, int, int, int]]:
    """One step's scheduling overheads as ``(key, start_ns, end_ns, commands)``: the
    intervals a thread spent between its recorded spans running the scheduler (waking
    up, completing tasks, reading profiling times), and the device's gaps between
    commands. ``key`` names the :class:`~taskgraph.replay.Overheads` field it samples
    (``post_wait``: after a wait, with the number of commands it read)."""
    out: list[tuple[str, int, int, int]] = []
    cpu_end: dict[str, int] = {}
    dispatch_span: dict[str, tuple[int, int]] = {}
    device: dict[str, list[Event]] = defaultdict(list)
    for e in evs:
        if e.kind == "cpu":
            cpu_end[e.task] = max(cpu_end.get(e.task, 0), e.end_ns)
        elif e.kind == "dispatch" and e.lane == control:
            dispatch_span[e.task] = (e.start_ns, e.end_ns)
        elif e.lane == queue and e.kind in ("gpu_kernel", "copy", "map"):
            device[e.task].append(e)
    device_end = {t: max(e.end_ns for e in spans) for t, spans in device.items()}
    n_commands = {t: len(spans) for t, spans in device.items()}
    # the device queue: gaps between commands that were waiting in the queue
    previous: Event | None = None
    seen: set[str] = set()
    for e in sorted((e for s in device.values() for e in s), key=lambda e: e.start_ns):
        d = dispatch_span.get(e.task)
        if previous is not None:
            queued = e.task == previous.task or (d is not None and d[1] <= previous.end_ns)
            if queued and e.start_ns >= previous.end_ns:
                out.append(("command_gap", previous.end_ns, e.start_ns, 0))
        if e.task not in seen and d is not None:
            seen.add(e.task)
            if previous is None or previous.end_ns <= d[0]:
                out.append(("launch_after_dispatch", d[1], e.start_ns, 0))
        previous = e
    # the control thread
    lane = [e for e in evs if e.lane == control]
    wait_end: dict[str, int] = {}
    wait_commands: dict[str, int] = {}
    if lane and lane[0].kind == "dispatch":
        out.append(("control_start", start, lane[0].start_ns, 0))
    for i, e in enumerate(lane):
        nxt = lane[i + 1] if i + 1 < len(lane) else None
        if e.kind == "wait":
            covered = [t for t in e.detail.split(",") if t]
            count = sum(n_commands.get(t, 0) for t in covered)
            for t in covered:
                wait_end[t] = e.end_ns
                wait_commands[t] = count
            last = device_end.get(e.task)
            if last is not None and last > e.start_ns:
                out.append(("wait_blocked", last, e.end_ns, 0))
            else:
                out.append(("wait_done", e.start_ns, e.end_ns, 0))
            out.append(("post_wait", e.end_ns, nxt.start_ns if nxt is not None else end, count))
        elif e.kind == "dispatch" and nxt is not None:
            out.append(("control_gap", e.end_ns, nxt.start_ns, 0))
        elif e.kind == "idle" and nxt is not None and e.detail in cpu_end:
            out.append(("control_wake", cpu_end[e.detail], nxt.start_ns, 0))
    # the workers
    for w in workers:
        spans = [e for e in evs if e.lane == w]
        for e, nxt in zip(spans, spans[1:], strict=False):
            if e.kind == "cpu" and nxt.kind == "cpu":
                out.append(("worker_gap", e.end_ns, nxt.start_ns, 0))
            elif e.kind == "idle" and nxt.kind == "cpu":
                cause = e.detail
                if not cause:
                    if e.start_ns == start:
                        out.append(("worker_start", start, nxt.start_ns, 0))
                elif cause in cpu_end:
                    out.append(("worker_wake", cpu_end[cause], nxt.start_ns, 0))
                elif cause in wait_end:
                    out.append(
                        (
                            "worker_wake_after_wait",
                            wait_end[cause],
                            nxt.start_ns,
                            wait_commands[cause],
                        )
                    )
                elif cause in dispatch_span:
                    out.append(("worker_wake", dispatch_span[cause][1], nxt.start_ns, 0))
    return [(k, s, e, n) for k, s, e, n in out if e >= s or k == "launch_after_dispatch"]


def _median_commands(per_step: list[list[tuple[str, str, float]]]) -> list[list[Any]]:
    """Median device time (µs) of each command position, over the steps that had the
    most common number of commands."""
    if not per_step:
        return []
    count = Counter(len(c) for c in per_step).most_common(1)[0][0]
    same = [c for c in per_step if len(c) == count]
    out = []
    for i in range(count):
        label, kind, _ = same[0][i]
        out.append([label, kind, _median([c[i][2] for c in same]) * 1e6])
    return out
