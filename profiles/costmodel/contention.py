"""What ran beside each recorded CPU task, and the slowdown curve fitted from it: a CPU
task's duration over its alone work by whether a kernel taking host cores ran beside it
and how many other CPU tasks did (the replay's ``taskgraph.replay.SimClock``
``cpu_slowdown``)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping

from taskgraph import QUEUE_LANE_NAME
from taskgraph.replay import SLOWDOWN_OTHERS, slowdown_key
from taskgraph.task import task_family

from ..stats import default_skip_steps, measured_steps
from ..timeline import Event, Timeline
from .costs import _median

#: A CPU span overlapped by kernels for less than this fraction of it ran beside none;
#: for more than ``1 - KERNEL_FREE_FRACTION``, beside kernels throughout.
KERNEL_FREE_FRACTION = 0.05

#: A bin of :func:`cpu_slowdown` needs this many spans (fewer: extrapolated or left out),
#: and a task this many alone to be counted.
MIN_SPANS = 3


def _overlap(a: int, b: int, spans: Iterable[tuple[int, int]]) -> int:
    return sum(max(0, min(b, e) - max(a, s)) for s, e in spans)


def cpu_bins(
    timeline: Timeline,
    skip_steps: int | None = None,
    busy_kinds: tuple[str, ...] = ("cpu", "dispatch"),
    host_kernels: bool = True,
) -> list[tuple[str, str, int]]:
    """``(task, "<kernel>/<others>", duration ns)`` per CPU span of the measured steps
    (``skip_steps``: default ``profiles.default_skip_steps``). ``kernel`` is ``none``
    (device kernels overlapped less than :data:`KERNEL_FREE_FRACTION` of it),
    ``throughout`` (all but that fraction) or ``partly``; ``others`` is the time the other
    lanes' spans of ``busy_kinds`` were busy during it over its length, rounded and capped
    at ``taskgraph.replay.SLOWDOWN_OTHERS``. ``host_kernels`` False: no kernel counts
    (a device taking no host core)."""
    if skip_steps is None:
        skip_steps = default_skip_steps(timeline)
    numbers = {s for s, _, _ in measured_steps(timeline, skip_steps)}
    queue = timeline.lanes.index(QUEUE_LANE_NAME) if QUEUE_LANE_NAME in timeline.lanes else -1
    by_step: dict[int, list[Event]] = defaultdict(list)
    for e in timeline.events:
        if e.step in numbers:
            by_step[e.step].append(e)
    out = []
    for evs in by_step.values():
        kernels = [
            (e.start_ns, e.end_ns)
            for e in evs
            if host_kernels and e.lane == queue and e.kind == "gpu_kernel"
        ]
        for e in evs:
            length = e.end_ns - e.start_ns
            if e.kind != "cpu" or length <= 0:
                continue
            covered = _overlap(e.start_ns, e.end_ns, kernels) / length
            kernel = (
                "none"
                if covered < KERNEL_FREE_FRACTION
                else "throughout"
                if covered > 1 - KERNEL_FREE_FRACTION
                else "partly"
            )
            busy = [
                (x.start_ns, x.end_ns) for x in evs if x.kind in busy_kinds and x.lane != e.lane
            ]
            share = _overlap(e.start_ns, e.end_ns, busy) / length
            others = min(SLOWDOWN_OTHERS, round(share))
            out.append((e.task, f"{kernel}/{others}", length))
    return out


def cpu_contention(
    timeline: Timeline, skip_steps: int | None = None
) -> dict[str, dict[str, dict[str, float]]]:
    """The recorded durations of each CPU task family, by what ran beside each span
    (:func:`cpu_bins`, the other lanes' CPU tasks and dispatches counted busy): the data
    against which to judge the fit's rules. Returns ``{family: {"<kernel>/<others>":
    {"n": spans, "median_us": median duration (µs)}}}``, families and keys sorted."""
    durations: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for task, key, ns in cpu_bins(timeline, skip_steps):
        durations[task_family(task)][key].append(ns * 1e-3)
    return {
        family: {key: {"n": len(v), "median_us": _median(v)} for key, v in sorted(by_key.items())}
        for family, by_key in sorted(durations.items())
    }


def cpu_slowdown(
    timeline: Timeline, skip_steps: int | None = None, host_kernels: bool = True
) -> dict[str, float]:
    """A CPU task's slowdown by what ran beside it, fitted from the recording's own spans:
    ``{taskgraph.replay.slowdown_key(kernel, others): s}``, ``others`` the other busy CPU
    tasks (0 to ``SLOWDOWN_OTHERS``; dispatches left out), ``kernel`` whether a kernel
    taking host cores ran throughout (:func:`cpu_bins`; spans a kernel started or ended
    inside are not used).

    Alone (no other CPU task, a kernel or not) is s = 1: each span's duration is divided
    by its task's median alone (tasks with fewer than :data:`MIN_SPANS` alone spans are
    left out), and a bin's s is the median of these ratios over all tasks' spans. A
    level with fewer than :data:`MIN_SPANS` spans is extrapolated linearly from the two
    below it (never below the one below); with fewer than two below it is left out,
    and the replay shares the cores there.
    """
    spans = cpu_bins(timeline, skip_steps, busy_kinds=("cpu",), host_kernels=host_kernels)
    by_task: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for task, key, ns in spans:
        by_task[task][key].append(float(ns))
    alone_keys = (slowdown_key(True, 0), slowdown_key(False, 0))
    ratios: dict[str, list[float]] = defaultdict(list)
    for bins in by_task.values():
        alone = [d for k in alone_keys for d in bins.get(k, [])]
        if len(alone) < MIN_SPANS or _median(alone) <= 0:
            continue
        base = _median(alone)
        for key, values in bins.items():
            ratios[key].extend(v / base for v in values)
    curve: dict[str, float] = {}
    for kernel in (True, False):
        if not any(ratios.get(slowdown_key(kernel, o)) for o in range(SLOWDOWN_OTHERS + 1)):
            continue
        curve[slowdown_key(kernel, 0)] = 1.0
        for others in range(1, SLOWDOWN_OTHERS + 1):
            key = slowdown_key(kernel, others)
            if len(ratios.get(key, ())) >= MIN_SPANS:
                curve[key] = max(1.0, _median(ratios[key]))
                continue
            below = [curve.get(slowdown_key(kernel, o)) for o in (others - 2, others - 1)]
            if others < 2 or below[0] is None or below[1] is None:
                break
            curve[key] = max(below[1], 2 * below[1] - below[0])
    return curve


def curve_work(
    span: Event,
    kernels: list[tuple[int, int]],
    busy: list[tuple[int, int, int]],
    curve: Mapping[str, float],
    shared: Callable[[int, int], float],
    end_ns: int | None = None,
) -> float:
    """A CPU span's alone work (s) under the slowdown ``curve``: each piece of
    ``[span.start_ns, end_ns or span.end_ns)`` (ns) between the starts and ends of
    ``kernels`` (``(start, end)`` ns) and of the other lanes' ``busy`` CPU spans
    (``(start, end, lane)``) counts its length over its ``s``; a piece the curve has no
    key for counts ``shared(start, end)`` (the fit's processor-sharing work)."""
    a, b = span.start_ns, span.end_ns if end_ns is None else end_ns
    near_k = [(s, t) for s, t in kernels if t > a and s < b]
    near_b = [(s, t) for s, t, lane in busy if lane != span.lane and t > a and s < b]
    cuts = {a, b}
    for s, t in near_k + near_b:
        cuts.update(x for x in (s, t) if a < x < b)
    times = sorted(cuts)
    total = 0.0
    for t0, t1 in zip(times, times[1:], strict=False):
        mid = (t0 + t1) / 2
        kernel = any(s <= mid < t for s, t in near_k)
        others = sum(s <= mid < t for s, t in near_b)
        slow = curve.get(slowdown_key(kernel, others))
        total += shared(t0, t1) if slow is None else (t1 - t0) * 1e-9 / slow
    return total
