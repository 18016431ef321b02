"""Where the measured steps of a recorded run went (:func:`analyse_timeline`): device
commands, enqueue cost, the scheduler's exposed share, the time when nothing computes;
the paper section summarises it over steps (:func:`summarise_analysis`)."""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

from profiles.intervals import clip, complement, intersection, length, union
from profiles.stats import percentiles

DEVICE_KINDS = ("gpu_kernel", "copy", "map")


def analyse_timeline(timeline, skip_steps: int) -> dict[str, Any]:
    """Where the measured steps of a recorded run went, per step (lists, one per step).

    Keys (times in ms, fractions of the step):

    - ``step_ms``: the step's wall time; ``period_ms``: end of the previous step to the end
      of this one (the step plus the scheduler's work between steps);
      ``interstep_gap_ms``: end of the previous step to the start of this one;
    - ``kernels``, ``maps``, ``copies``: device commands of each kind in the step;
    - ``enqueue_kernels_ms``: the control thread's dispatch spans of the tasks that launch
      kernels (the Python task function and its ``enqueue_nd_range_kernel`` calls);
      ``enqueue_sync_ms``: dispatch spans of the memory policy's map, unmap and copy tasks;
    - ``launch_gap_ms``: device idle time between consecutive commands of one task (they
      were enqueued together, so this is the device's per-launch latency);
    - ``device_busy_fraction``: the queue lane's busy time over the step;
    - ``sched_fraction``: the control thread's dispatch spans and unrecorded time
      (scheduling, hand-offs, the recorder's own calls) outside every device span, over
      the step: the scheduler's and recording's exposed share;
    - ``nonwork_fraction``: the part of the step when neither the device nor any CPU task
      computes; ``nonwork_<what>_ms``: that time by what the control thread did then
      (``dispatch_kernels``, ``dispatch_sync``, ``wait``, ``idle``, ``bookkeeping``);
    - ``device_idle_<what>_ms``: the device's idle time by what the control thread did
      then (``idle``: it had nothing to enqueue, the device waited on CPU tasks; ``wait``:
      blocked on events the device had finished, a wake-up latency; the others: launching);
    - ``spans``: recorded spans in the step.
    """
    from profiles.stats import queue_lane

    control = 0
    queue = queue_lane(timeline)
    sync_tasks = {t.name for t in timeline.run.inserted}
    by_step: dict[int, list] = defaultdict(list)
    for e in timeline.events:
        by_step[e.step].append(e)
    steps = sorted(s for s in timeline.steps if s[0] >= skip_steps)
    ends = {s: end for s, _, end in timeline.steps}
    out: dict[str, list] = defaultdict(list)
    for step, start, end in steps:
        step_ns = end - start
        if step_ns <= 0:
            continue
        events = by_step.get(step, [])
        device, cpu, ctrl_all = [], [], []
        ctrl_kind: dict[str, list[tuple[int, int]]] = defaultdict(list)
        counts = {"gpu_kernel": 0, "map": 0, "copy": 0}
        per_task_device: dict[str, list[tuple[int, int]]] = defaultdict(list)
        for e in events:
            iv = (e.start_ns, e.end_ns)
            if e.lane == queue and e.kind in DEVICE_KINDS:
                device.append(iv)
                counts[e.kind] += 1
                per_task_device[e.task].append(iv)
            elif e.kind == "cpu":
                cpu.append(iv)
            if e.lane == control:
                ctrl_all.append(iv)
                kind = e.kind
                if kind == "dispatch":
                    kind = "dispatch_sync" if e.task in sync_tasks else "dispatch_kernels"
                ctrl_kind[kind].append(iv)
        device_u = union(clip(device, start, end))
        work_u = union(clip(device + cpu, start, end))
        ctrl_covered = union(clip(ctrl_all, start, end))
        bookkeeping = complement(ctrl_covered, start, end)
        ctrl_kind["bookkeeping"] = bookkeeping
        overhead = union(
            clip(ctrl_kind["dispatch_kernels"] + ctrl_kind["dispatch_sync"], start, end)
            + bookkeeping
        )
        exposed = length(overhead) - length(intersection(overhead, device_u))
        nonwork = complement(work_u, start, end)
        gaps = 0
        for ivs in per_task_device.values():
            ivs.sort()
            for (_, prev_end), (nxt_start, _) in zip(ivs, ivs[1:], strict=False):
                gaps += max(0, nxt_start - prev_end)
        ms = 1e-6
        out["step_ms"].append(step_ns * ms)
        if step - 1 in ends:
            out["period_ms"].append((end - ends[step - 1]) * ms)
            out["interstep_gap_ms"].append((start - ends[step - 1]) * ms)
        out["kernels"].append(counts["gpu_kernel"])
        out["maps"].append(counts["map"])
        out["copies"].append(counts["copy"])
        out["enqueue_kernels_ms"].append(
            length(union(clip(ctrl_kind["dispatch_kernels"], start, end))) * ms
        )
        out["enqueue_sync_ms"].append(
            length(union(clip(ctrl_kind["dispatch_sync"], start, end))) * ms
        )
        out["launch_gap_ms"].append(gaps * ms)
        out["device_busy_fraction"].append(length(device_u) / step_ns)
        out["sched_fraction"].append(exposed / step_ns)
        out["nonwork_fraction"].append(length(nonwork) / step_ns)
        device_idle = complement(device_u, start, end)
        for kind in ("dispatch_kernels", "dispatch_sync", "wait", "idle", "bookkeeping"):
            spans = union(clip(ctrl_kind[kind], start, end))
            out[f"nonwork_{kind}_ms"].append(length(intersection(nonwork, spans)) * ms)
            out[f"device_idle_{kind}_ms"].append(length(intersection(device_idle, spans)) * ms)
        out["spans"].append(len(events))
    return dict(out)


def summarise_analysis(per_step: dict[str, list]) -> dict[str, Any]:
    """Median (and p10, p90) over steps of each list of :func:`analyse_timeline`."""
    out: dict[str, Any] = {}
    for key, values in per_step.items():
        out[key] = percentiles(values)
    k = out.get("kernels", {}).get("median", math.nan)
    enq = out.get("enqueue_kernels_ms", {}).get("median", math.nan)
    out["enqueue_us_per_kernel"] = enq * 1e3 / k if k else math.nan
    return out


def fold_block(
    timeline: Any,
    skip: int,
    durations: dict[str, list[float]],
    per_step: dict[str, list],
) -> tuple[dict[str, float], list[float]]:
    """Fold one recorded block into a section's running totals: each task's work times
    (ms, the first ``skip`` steps left out) onto ``durations`` and the block's
    :func:`analyse_timeline` onto ``per_step``. Returns the block's lowest per-task time
    (``figures.low``, for in-run ratios) and its step times in ms."""
    from profiles.stats import task_durations_ms

    from .figures import low

    phase_ms = task_durations_ms(timeline, skip)
    for task, values in phase_ms.items():
        durations[task] += values
    steps_ms: list[float] = []
    for key, values in analyse_timeline(timeline, skip).items():
        per_step[key] += values
        if key == "step_ms":
            steps_ms = values
    return {task: low(v) for task, v in phase_ms.items()}, steps_ms
