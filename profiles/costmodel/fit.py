"""Fitting a :class:`~profiles.costmodel.FittedCosts` from a recorded timeline: each task's
work under processor sharing, the overheads, and the link from the copies."""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import defaultdict
from collections.abc import Iterable, Mapping

import numpy as np

from taskgraph import GPU_LANE_NAME, QUEUE_LANE_NAME
from taskgraph.replay import WAKE_KINDS, KernelWaits, Link, Overheads, label_bytes, sharing_rate

from ..stats import default_skip_steps, measured_steps
from ..timeline import Event, Timeline
from .contention import cpu_slowdown, curve_work
from .costs import (
    _MEDIAN,
    QUANTILES,
    SYNC_PREFIXES,
    FittedCosts,
    TaskCost,
    _median,
    _sync_group,
    quantiles_of,
)
from .overheads import (
    _LATENCY_OVERHEADS,
    _NO_HOST_OVERHEADS,
    WAKE_KIND_OF,
    _gil_delayed_from,
    _gil_holds,
    _median_commands,
    _OverheadSamples,
    _step_overheads,
    kernel_runs,
    kernel_verdict,
)


class _Sharing:
    """The processor-sharing rate of one step's recorded spans, integrated: ``work(s, e)``
    is the work (s) a span ``[s, e)`` (ns) did at the recorded sharing
    (``taskgraph.replay.sharing_rate``)."""

    def __init__(self, demands: list[tuple[int, int, int]], host_cores: int | None):
        self.host_cores = host_cores
        if host_cores is None:
            return
        delta: dict[int, int] = defaultdict(int)
        for s, e, d in demands:
            if e > s and d > 0:
                delta[s] += d
                delta[e] -= d
        self.times = sorted(delta)
        self.cumulative = [0.0]
        level = 0
        for i, t in enumerate(self.times[:-1]):
            level += delta[t]
            rate = sharing_rate(level, host_cores)
            self.cumulative.append(self.cumulative[-1] + rate * (self.times[i + 1] - t))

    def _at(self, t: int) -> float:
        times = self.times
        if not times or t <= times[0]:
            return float(t - (times[0] if times else 0))
        i = bisect_left(times, t)
        if i < len(times) and times[i] == t:
            return self.cumulative[i]
        if i >= len(times):
            return self.cumulative[-1] + (t - times[-1])
        # inside piece i-1: interpolate
        t0, t1 = times[i - 1], times[i]
        c0, c1 = self.cumulative[i - 1], self.cumulative[i]
        return c0 + (c1 - c0) * (t - t0) / (t1 - t0)

    def work(self, start: int, end: int, demand: int) -> float:
        if self.host_cores is None or demand <= 0:
            return (end - start) * 1e-9
        return max(0.0, self._at(end) - self._at(start)) * 1e-9


def task_kinds(timeline: Timeline) -> dict[str, str]:
    """Each task of the graph that ran (``Timeline.run.tasks``) with its replay kind:
    ``cpu``, ``kernel``, or the inserted task's kind (``Timeline.run.inserted``)."""
    inserted = timeline.run.inserted_kinds
    out = {}
    for name, affinity in timeline.run.tasks.items():
        if affinity == "cpu":
            out[name] = "cpu"
        elif name in inserted:
            out[name] = inserted[name]
        else:
            prefix = name.split(":", 1)[0]
            out[name] = prefix if ":" in name and prefix in SYNC_PREFIXES else "kernel"
    return out


def fit_costs(
    timeline: Timeline,
    skip_steps: int | None = None,
    host_cores: int | None = None,
    device_host_threads: int = 0,
    python_gil: bool = False,
    slowdown: bool = True,
) -> FittedCosts:
    """Fit a :class:`FittedCosts` to a threaded-executor timeline.

    Args:
        timeline: a recording whose run description has its ``tasks`` (and the graph's
            ``structure`` with handle sizes, for the link).
        skip_steps: steps numbered below it are left out (default:
            ``profiles.default_skip_steps``, the first step as warm-up).
        host_cores: cores the recorded threads shared (None: they did not share).
        device_host_threads: host threads a device command occupied while it ran (PoCL's
            CPU device: its thread cap; 0 for a GPU).
        python_gil: the recorded threads shared one interpreter lock (hetsim's executors
            on CPython): a CPU task whose end came just after another thread let go of
            the lock probably waited for it, so its compute time is taken as the median
            of its other steps' (within what the timeline allows: no shorter than the
            time to the start of that thread's hold, no longer than the span); see
            :data:`GIL_HANDOFF_NS`.
        slowdown: with ``host_cores``, fit a CPU task's slowdown by what ran beside it
            (:func:`~profiles.costmodel.cpu_slowdown`) and take each CPU span's work as
            its duration under that curve (:func:`~profiles.costmodel.curve_work`);
            False: under processor sharing, as every other span.

    Raises:
        ValueError: for a timeline the fit cannot use (no task metadata, a serial
            executor's recording, no measured step).
    """
    run = timeline.run
    if not run.tasks:
        raise ValueError("the timeline's run description has no tasks: its graph was not recorded")
    if GPU_LANE_NAME not in timeline.lanes:
        raise ValueError(
            f"timeline lanes {timeline.lanes} have no {GPU_LANE_NAME!r} lane: only threaded "
            "executor recordings can be fitted (a serial recording's dispatch spans include "
            "the device time)"
        )
    if skip_steps is None:
        skip_steps = default_skip_steps(timeline)
    steps = measured_steps(timeline, skip_steps)
    if not steps:
        raise ValueError(f"timeline has no completed step numbered {skip_steps} or more")
    kinds = task_kinds(timeline)
    control = timeline.lanes.index(GPU_LANE_NAME)
    queue = timeline.lanes.index(QUEUE_LANE_NAME) if QUEUE_LANE_NAME in timeline.lanes else -1
    roles = run.lane_roles
    workers = [
        i
        for i, name in enumerate(timeline.lanes)
        if roles.get(name) == "worker" or (not roles and name.startswith("cpu-worker-"))
    ]
    by_step: dict[int, list[Event]] = defaultdict(list)
    numbers = {s for s, _, _ in steps}
    for e in timeline.events:
        if e.step in numbers:
            by_step[e.step].append(e)

    def demand(e: Event) -> int:
        if e.kind in ("cpu", "dispatch"):
            return 1
        if e.lane == queue and e.kind == "gpu_kernel":
            return device_host_threads
        if e.lane == queue and e.kind in ("copy", "map"):
            return min(1, device_host_threads)
        return 0

    work: dict[str, list[float]] = defaultdict(list)
    dispatch: dict[str, list[float]] = defaultdict(list)
    cpu_spans: dict[str, list[tuple[int, float, float, bool]]] = defaultdict(list)
    work_by_step: dict[str, dict[int, float]] = defaultdict(dict)
    dispatch_by_step: dict[str, dict[int, float]] = defaultdict(dict)
    commands: dict[str, list[list[tuple[str, str, float]]]] = defaultdict(list)
    launch: dict[str, list[float]] = defaultdict(list)
    per_step: list[_OverheadSamples] = []
    curve = (
        cpu_slowdown(timeline, skip_steps, host_kernels=device_host_threads > 0)
        if slowdown and host_cores is not None
        else {}
    )
    # wake-ups that landed in a host-occupying kernel, by wake kind: waited for its end
    verdicts: dict[str, dict[str, int]] = {k: {"waited": 0, "shared": 0} for k in WAKE_KINDS}
    for index, (step, start, end) in enumerate(steps):
        evs = sorted(by_step.get(step, []), key=lambda e: (e.start_ns, e.end_ns))
        # Overheads are intervals of a thread running the scheduler's own code: found
        # first, they count as host demand (1) beside the spans, then are deflated.
        found = _step_overheads(evs, start, end, control, queue, workers)
        demands = [(e.start_ns, e.end_ns, demand(e)) for e in evs]
        demands += [(s, e, 1) for key, s, e, _ in found if key not in _NO_HOST_OVERHEADS]
        sharing = _Sharing(demands, host_cores)
        own = _OverheadSamples()
        kernels = (
            [(e.start_ns, e.end_ns) for e in evs if e.lane == queue and e.kind == "gpu_kernel"]
            if device_host_threads > 0
            else []
        )
        runs = kernel_runs(kernels)
        for key, a, b, count in found:
            if key in _LATENCY_OVERHEADS and kernels:
                verdict = kernel_verdict(a, b, kernels, runs)
                if verdict is not None:
                    verdicts[WAKE_KIND_OF[key]][verdict[0]] += 1
                    if verdict[0] == "waited":
                        # the replay waits for the run's end, then the latency again:
                        # the sample is the latency after the run
                        a = verdict[1]
            own.add(key, sharing.work(a, b, 0 if key in _NO_HOST_OVERHEADS else 1), count, b - a)
        per_step.append(own)
        per_work: dict[str, float] = defaultdict(float)
        per_dispatch: dict[str, float] = defaultdict(float)
        device: dict[str, list[Event]] = defaultdict(list)
        dispatch_span: dict[str, tuple[int, int]] = {}
        held = _gil_holds(evs, start, end, control, workers) if python_gil else {}
        cpu_busy = [(e.start_ns, e.end_ns, e.lane) for e in evs if e.kind == "cpu"]

        def shared(a: int, b: int, sharing: _Sharing = sharing) -> float:
            return sharing.work(a, b, 1)

        for e in evs:
            if e.kind == "cpu":
                lower = _gil_delayed_from(e, held) if python_gil else None
                if curve:
                    whole = curve_work(e, kernels, cpu_busy, curve, shared)
                    least = (
                        whole
                        if lower is None
                        else curve_work(e, kernels, cpu_busy, curve, shared, end_ns=lower)
                    )
                else:
                    whole = sharing.work(e.start_ns, e.end_ns, 1)
                    least = whole if lower is None else sharing.work(e.start_ns, lower, 1)
                cpu_spans[e.task].append((index, least, whole, lower is not None))
            elif e.kind == "dispatch" and e.lane == control:
                per_dispatch[e.task] += sharing.work(e.start_ns, e.end_ns, 1)
                dispatch_span[e.task] = (e.start_ns, e.end_ns)
            elif e.lane == queue and e.kind in ("gpu_kernel", "copy", "map"):
                device[e.task].append(e)
        for task, spans in device.items():
            cmds = [
                (e.detail, e.kind, sharing.work(e.start_ns, e.end_ns, demand(e))) for e in spans
            ]
            commands[task].append(cmds)
            per_work[task] += sum(c[2] for c in cmds)
        for task, w in per_work.items():
            work_by_step[task][index] = w
        for task, w in per_dispatch.items():
            dispatch[task].append(w)
            dispatch_by_step[task][index] = w
        # launch: from a task's dispatch start to its first command, on an idle queue
        previous_end = None
        seen: set[str] = set()
        for e in sorted((e for s in device.values() for e in s), key=lambda e: e.start_ns):
            d = dispatch_span.get(e.task)
            if e.task not in seen and d is not None:
                seen.add(e.task)
                if previous_end is None or previous_end <= d[0]:
                    launch[e.task].append((e.start_ns - d[0]) * 1e-9)
            previous_end = e.end_ns
    for task, instances in cpu_spans.items():
        clean = [whole for _, _, whole, delayed in instances if not delayed]
        if clean:
            typical = _median(clean)
        else:  # every end waited for the lock: somewhere between the bounds
            typical = _median([(least + whole) / 2 for _, least, whole, _ in instances])
        for index, least, whole, delayed in instances:
            value = min(whole, max(least, typical)) if delayed else whole
            work_by_step[task][index] = work_by_step[task].get(index, 0.0) + value
    for task, values in work_by_step.items():
        work[task] = list(values.values())
    everything = _OverheadSamples.merged(per_step)
    ordered = sorted(timeline.steps)
    for (_, _, prev_end), (s, next_start, _) in zip(ordered, ordered[1:], strict=False):
        if s in numbers:
            everything.values["step_gap"].append((next_start - prev_end) * 1e-9)
    overheads = Overheads(**everything.fields(Overheads()))
    kernel_waits = KernelWaits(
        **{
            kind: v["waited"] / (v["waited"] + v["shared"]) if v["waited"] + v["shared"] else 0.0
            for kind, v in verdicts.items()
        }
    )
    overheads_by_step = [own.fields(overheads) for own in per_step]
    for fields_of_step in overheads_by_step:
        fields_of_step.pop("step_gap_s", None)

    def by_step_us(values: dict[int, float]) -> list[float | None]:
        return [None if i not in values else values[i] * 1e6 for i in range(len(steps))]

    tasks: dict[str, TaskCost] = {}
    for name, kind in kinds.items():
        if name not in work and name not in dispatch:
            continue
        tasks[name] = TaskCost(
            kind=kind,
            work_us=quantiles_of([v * 1e6 for v in work[name]])
            if work.get(name)
            else [0.0] * len(QUANTILES),
            dispatch_us=quantiles_of([v * 1e6 for v in dispatch[name]])
            if dispatch.get(name)
            else None,
            commands=_median_commands(commands.get(name, [])),
            launch_us=_median(launch[name]) * 1e6 if launch.get(name) else None,
            steps=max(len(work.get(name, [])), len(dispatch.get(name, []))),
            work_by_step_us=by_step_us(work_by_step.get(name, {})),
            dispatch_by_step_us=by_step_us(dispatch_by_step.get(name, {}))
            if dispatch.get(name)
            else [],
        )
    map_times = [
        c[2] for n, tc in tasks.items() if tc.kind in ("map", "unmap") for c in tc.commands
    ]
    sync_dispatch: dict[str, list[float]] = defaultdict(list)
    for tc in tasks.values():
        group = _sync_group(tc.kind)
        if group and tc.dispatch_us:
            sync_dispatch[group].append(tc.dispatch_us[_MEDIAN])
    link, note = fit_link([timeline], tasks=tasks)
    step_ms = [(e - s) * 1e-6 for _, s, e in steps]
    recorded = {
        "memory": run.memory,
        "cpu_workers": run.cpu_workers,
        "device": run.device,
        "scene": run.scene,
        "graph": timeline.graph,
        "steps_measured": len(steps),
        "skip_steps": skip_steps,
        "step_ms_median": float(np.median(step_ms)),
        "host_cores": host_cores,
        "device_host_threads": device_host_threads,
    }
    return FittedCosts(
        tasks=tasks,
        overheads=overheads,
        kernel_waits=kernel_waits,
        kernel_wake_ups=verdicts,
        link=link,
        link_note=note,
        map_us=_median(map_times) if map_times else None,
        sync_dispatch_us={k: _median(v) for k, v in sync_dispatch.items()},
        recorded=recorded,
        step_numbers=[n for n, _, _ in steps],
        overheads_by_step=overheads_by_step,
        cpu_slowdown=curve,
    )


def fit_link(
    timelines: Iterable[Timeline],
    tasks: Mapping[str, TaskCost] | None = None,
    host_cores: int | None = None,
    device_host_threads: int = 0,
) -> tuple[Link | None, str]:
    """Bandwidth and latency of the copies in ``timelines``: least squares of each copy
    task's median device time against its bytes (one point per copy task and timeline).

    ``tasks`` gives the costs already fitted for a single timeline (otherwise each
    timeline is fitted with ``host_cores`` and ``device_host_threads``). Returns the link
    (None when there are no copies) and a note saying how it was fitted or why not.
    """
    points: list[tuple[int, float]] = []
    for tl in timelines:
        handles = tl.run.handles
        labels = {t.name: t.handle for t in tl.run.inserted if t.kind in ("h2d", "d2h")}
        if not labels:
            continue
        costs = (
            tasks
            if tasks is not None
            else fit_costs(tl, host_cores=host_cores, device_host_threads=device_host_threads).tasks
        )
        for name, label in labels.items():
            tc = costs.get(name)
            if tc is None or not tc.commands:
                continue
            try:
                nbytes = label_bytes(label, handles)
            except Exception:  # no recorded size: the point cannot be used
                continue
            if nbytes > 0:
                points.append((nbytes, tc.median_us * 1e-6))
    if not points:
        return None, (
            "the timeline has no copies (a shared-mode or host run): no link was fitted; "
            "take it from a machine description"
        )
    x = np.array([p[0] for p in points], dtype=float)
    y = np.array([p[1] for p in points], dtype=float)
    how = f"least squares over {len(points)} copies of {int(x.min())}-{int(x.max())} bytes"
    if len(set(x.tolist())) >= 2:
        slope, intercept = np.polyfit(x, y, 1)
        if slope > 0 and intercept >= 0:
            residual = float(np.sqrt(np.mean((y - (slope * x + intercept)) ** 2)))
            link = Link(float(1.0 / slope / 1e9), float(intercept * 1e6))
            return link, f"{how}; rms residual {residual * 1e6:.1f} us"
    # one size only, or a negative latency: no latency, bandwidth through the origin
    slope = float(np.sum(x * y) / np.sum(x * x))
    if not math.isfinite(slope) or slope <= 0:
        return None, f"{how}: no positive bandwidth fits; take it from a machine description"
    return Link(float(1.0 / slope / 1e9), 0.0), f"{how}; latency not separable, set to 0"
