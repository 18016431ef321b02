"""Which step a report shows, and what every step was made of.

:func:`shown_step` resolves ``median``, ``typical``, ``p90``, ``max`` or a step number
against a timeline's kept, measured steps (warm-up left out as in
:func:`~profiles.stats.default_skip_steps`). :func:`step_breakdown` splits one step's
time by what its lanes did, the bars of the report's step series.
:class:`StepIndexed` is a timeline whose events are grouped by step once, so that the
report's per-step functions (run once per kept step) look a step's events up instead of
scanning the whole timeline each time.
"""

from __future__ import annotations

import math
import operator
from collections import defaultdict
from dataclasses import dataclass, field, fields

from ..intervals import clip, length, union
from ..kinds import WORK_KINDS, span_idle_cause
from ..stats import default_skip_steps, measured_steps, median, median_step, queue_lane
from ..timeline import Event, Timeline

#: The named choices of :func:`shown_step`.
STEP_CHOICES = ("median", "typical", "p90", "max")

#: Added to both sides of a work-time ratio in :func:`typical_step` (ms), so that a task
#: missing from a step counts as far off, not infinitely so.
TYPICAL_FLOOR_MS = 0.001


@dataclass
class StepIndexed(Timeline):
    """A :class:`~profiles.timeline.Timeline` whose :meth:`of_step` is a look-up in
    the events grouped by step when it is made (each step's events in timeline order, as
    :meth:`Timeline.of_step` returns them). For reading: events added or replaced after
    it is made are not in the index. :func:`indexed` makes one of a timeline."""

    _by_step: dict[int, list[Event]] = field(
        init=False, repr=False, compare=False, default_factory=dict
    )

    def __post_init__(self) -> None:
        by_step: dict[int, list[Event]] = defaultdict(list)
        for e in self.events:
            by_step[e.step].append(e)
        self._by_step = dict(by_step)

    def of_step(self, step: int) -> list[Event]:
        return list(self._by_step.get(step, ()))


def indexed(timeline: Timeline) -> StepIndexed:
    """``timeline`` as a :class:`StepIndexed` sharing its events and description (the
    timeline itself when it already is one)."""
    if isinstance(timeline, StepIndexed):
        return timeline
    return StepIndexed(**{f.name: getattr(timeline, f.name) for f in fields(Timeline)})


def _measured(timeline: Timeline) -> list[tuple[int, int, int]]:
    steps = measured_steps(timeline, default_skip_steps(timeline))
    if not steps:
        raise ValueError("timeline has no completed step to show")
    return steps


def work_by_step(timeline: Timeline, steps) -> dict[int, dict[str, float]]:
    """Per step number in ``steps``, per task, its work time (ms): the summed duration of
    its cpu, gpu_kernel, copy and map spans."""
    numbers = set(steps)
    out: dict[int, dict[str, float]] = {s: defaultdict(float) for s in numbers}
    for e in timeline.events:
        if e.step in numbers and e.kind in WORK_KINDS:
            out[e.step][e.task] += e.duration_ns * 1e-6
    return out


def typical_distance(timeline: Timeline) -> dict[int, float]:
    """Per measured kept step, its distance from every task's median: the root mean
    square, over the tasks, of ``ln((w + f) / (m + f))``, where ``w`` is the task's work
    time in the step, ``m`` its median over the measured kept steps and ``f`` is
    :data:`TYPICAL_FLOOR_MS`. A log ratio weighs every task the same, short or long; 0
    is a step where every task took its median."""
    numbers = [s for s, _, _ in _measured(timeline)]
    work = work_by_step(timeline, numbers)
    tasks = sorted({t for per in work.values() for t in per})
    if not tasks:
        return {s: 0.0 for s in numbers}
    medians = {t: median([work[s].get(t, 0.0) for s in numbers]) for t in tasks}
    out = {}
    for s in numbers:
        logs = [
            math.log((work[s].get(t, 0.0) + TYPICAL_FLOOR_MS) / (medians[t] + TYPICAL_FLOOR_MS))
            for t in tasks
        ]
        out[s] = math.sqrt(sum(x * x for x in logs) / len(logs))
    return out


def typical_step(timeline: Timeline) -> int:
    """The measured kept step of least :func:`typical_distance` (the lower number on a
    tie)."""
    distance = typical_distance(timeline)
    return min(distance, key=lambda s: (distance[s], s))


def _by_rank(timeline: Timeline, q: float) -> int:
    """The measured kept step at rank ``q`` (0..1) of the steps sorted by duration."""
    ordered = sorted(_measured(timeline), key=lambda s: (s[2] - s[1], s[0]))
    return ordered[round(q * (len(ordered) - 1))][0]


def shown_step(timeline: Timeline, step: str | int = "median") -> int:
    """The step a report shows: ``median`` (:func:`~profiles.stats.median_step`),
    ``typical`` (:func:`typical_step`), ``p90`` (the step at the 90th percentile of the
    measured kept steps' durations), ``max`` (the longest), or a kept step's number.

    Raises:
        ValueError: one line naming the step and the kept steps as ranges.
    """
    if step == "median":
        return median_step(timeline)
    if step == "typical":
        return typical_step(timeline)
    if step == "p90":
        return _by_rank(timeline, 0.9)
    if step == "max":
        return _by_rank(timeline, 1.0)
    try:
        if isinstance(step, (bool, str)):
            raise TypeError
        step = operator.index(step)  # an int, numpy's included
    except TypeError:
        raise ValueError(
            f"step must be one of {', '.join(STEP_CHOICES)} or a step number, got {step!r}"
        ) from None
    if step not in {s for s, _, _ in timeline.steps}:
        if timeline.trimmed:
            assert timeline.aggregates is not None  # trimmed implies it
            raise ValueError(
                f"step {step} is not kept in this timeline: of the run's "
                f"{timeline.aggregates['steps']} steps the recorder kept the events of steps "
                f"{timeline.kept_steps_text()} (Recorder keep_first / keep_last)"
            )
        raise ValueError(
            f"step {step} is not a completed step of this timeline "
            f"(steps {timeline.kept_steps_text()})"
        )
    return step


def step_window(timeline: Timeline, step: int) -> tuple[int, int]:
    """``(start_ns, end_ns)`` of a completed step."""
    for s, start, end in timeline.steps:
        if s == step:
            return start, end
    raise ValueError(f"step {step} is not a completed step (steps {timeline.kept_steps_text()})")


#: The parts :func:`step_breakdown` splits a step into, before the idle causes.
BREAKDOWN_PARTS = ("CPU work", "device work", "GPU dispatch", "wait on GPU")
NO_SPAN = "no span"


def step_breakdown(timeline: Timeline, step: int) -> dict[str, float]:
    """``step``'s duration split by what its lanes did, averaged over the lanes (ms; the
    parts sum to the step's duration): ``CPU work`` (cpu spans, and map or copy spans of
    a thread), ``device work`` (the queue lane's kernels, copies and maps), ``GPU
    dispatch``, ``wait on GPU``, ``idle: <cause>`` per cause (what the idle thread waited
    for, :func:`~profiles.stats.idle_cause`) and ``no span`` (covered by none)."""
    start, end = step_window(timeline, step)
    queue = queue_lane(timeline)
    lanes = len(timeline.lanes)
    parts: dict[str, float] = defaultdict(float)
    covered: dict[int, list[tuple[int, int]]] = defaultdict(list)
    for e in timeline.of_step(step):
        piece = length(clip([(e.start_ns, e.end_ns)], start, end)) * 1e-6 / lanes
        covered[e.lane].append((e.start_ns, e.end_ns))
        if e.kind in WORK_KINDS:
            parts["device work" if e.lane == queue else "CPU work"] += piece
        elif e.kind == "dispatch":
            parts["GPU dispatch"] += piece
        elif e.kind == "wait":
            parts["wait on GPU"] += piece
        else:
            cause = span_idle_cause(e.kind, e.task, e.detail)
            parts[f"idle: {cause}" if cause else "other"] += piece
    gaps = sum(
        (end - start) - length(union(clip(covered.get(i, []), start, end))) for i in range(lanes)
    )
    parts[NO_SPAN] += gaps * 1e-6 / lanes
    return dict(parts)
