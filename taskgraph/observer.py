"""The observer interface through which executors report what each thread did.

Executors call these hooks on the thread that does the work, never from a scheduler
thread on its behalf, so start times are true start times. ``profiles.Recorder`` is the
standard observer; an executor with no observer records nothing.

Observers are the one channel of per-step hooks: an executor takes one observer or a
sequence of them (fanned out by :class:`Observers`, in order), and :class:`AfterStep`
makes one of a plain ``fn(step)``. An exception raised by ``on_step_end`` stops the run
at that step boundary: the step counts as done, no further step starts, the workers are
joined and ``run`` raises it (after ``on_run_end`` has seen it).
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

#: The one clock of every span: CLOCK_MONOTONIC in ns on Linux.
now_ns = time.perf_counter_ns


class SpanKind(str, enum.Enum):
    """What a lane was doing during a span."""

    GPU_KERNEL = "gpu_kernel"  #: device execution of a kernel (on the queue's lane)
    DISPATCH = "dispatch"  #: the control thread enqueueing a GPU task's work
    CPU = "cpu"  #: a CPU task computing on a worker
    COPY = "copy"  #: a host/device transfer
    MAP = "map"  #: mapping or unmapping a shared buffer
    WAIT = "wait"  #: the control thread blocked on OpenCL events
    IDLE = "idle"  #: a thread with nothing ready to run


@dataclass(frozen=True)
class RunInfo:
    """Static facts about a run, given to ``Observer.on_run_start``.

    Attributes:
        graph: the graph's name.
        lanes: lane names by index; spans name their lane by this index.
        executor: the executor's name (``threaded``, ``serial``, ...).
        meta: anything else worth keeping with a timeline (device name, mode, ...).
    """

    graph: str
    lanes: tuple[str, ...]
    executor: str
    meta: dict[str, Any] = field(default_factory=dict)


class Observer:
    """Base class of execution observers; every hook is optional.

    ``on_span`` is called by the thread that owns ``lane`` (the control thread also owns
    the device queue's lane), so an observer may keep one buffer per lane without a lock.
    """

    #: Whether the executor should read OpenCL profiling times for GPU tasks.
    wants_device_times: bool = True
    #: Whether the executor should report spans (``on_span``) and account idle time; an
    #: observer of step ends only sets it False, and the executor skips that work.
    wants_spans: bool = True

    def on_run_start(self, run: RunInfo) -> None:
        """Called once on the calling thread before any task runs."""

    def on_span(
        self,
        lane: int,
        step: int,
        task: str,
        kind: SpanKind,
        start_ns: int,
        end_ns: int,
        detail: str = "",
    ) -> None:
        """A lane spent ``[start_ns, end_ns)`` on ``task`` doing ``kind`` during ``step``.

        ``detail`` is the kernel's label for device spans, and for ``idle`` spans the task
        the thread was waiting for (the one whose completion released ``task``, the task
        the thread ran next; empty when it was ready at the step's start).
        """

    def on_step_end(self, step: int, start_ns: int, end_ns: int) -> None:
        """Called on the control thread once every task of ``step`` has completed."""

    def on_clock(self, calibration: dict[str, Any]) -> None:
        """Called on the control thread when a run with GPU tasks ends, before
        ``on_run_end``, with the device clock calibrated again
        (``taskgraph.ClockCalibration.as_dict()``); the calibration at the run's start
        is ``RunInfo.meta["clock"]``. Between the two the offset may have drifted: an
        observer that keeps device spans can correct them."""

    def on_run_end(self, error: BaseException | None) -> None:
        """Called once when the run ends, with the failure if it failed."""


class AfterStep(Observer):
    """An observer that calls ``fn(step)`` on the control thread after every step (after
    the observers given before it); an exception from ``fn`` stops the run there."""

    wants_device_times = False
    wants_spans = False

    def __init__(self, fn: Callable[[int], Any]):
        if not callable(fn):
            raise TypeError(f"AfterStep needs a callable, got {fn!r}")
        self.fn = fn

    def on_step_end(self, step: int, start_ns: int, end_ns: int) -> None:
        self.fn(step)


class Observers(Observer):
    """Several observers as one: every hook goes to each member in the order given.

    An exception from a member's ``on_run_start`` or ``on_step_end`` propagates at once
    (the later members do not see that call), as it would from a single observer;
    ``on_run_end`` reaches every member, then the first exception it raised propagates.
    """

    def __init__(self, *members: Observer):
        for m in members:
            if not isinstance(m, Observer):
                raise TypeError(f"Observers takes Observer instances, got {m!r}")
        self.members = members
        self.wants_device_times = any(m.wants_device_times for m in members)
        self.wants_spans = any(m.wants_spans for m in members)
        spans = [m for m in members if m.wants_spans]
        if len(spans) == 1:
            # The hot path: one recording member gets its spans with no loop between.
            self.on_span = spans[0].on_span  # type: ignore[method-assign]
        self._spans = spans

    def on_run_start(self, run: RunInfo) -> None:
        for m in self.members:
            m.on_run_start(run)

    def on_span(
        self,
        lane: int,
        step: int,
        task: str,
        kind: SpanKind,
        start_ns: int,
        end_ns: int,
        detail: str = "",
    ) -> None:
        for m in self._spans:
            m.on_span(lane, step, task, kind, start_ns, end_ns, detail)

    def on_step_end(self, step: int, start_ns: int, end_ns: int) -> None:
        for m in self.members:
            m.on_step_end(step, start_ns, end_ns)

    def on_clock(self, calibration: dict[str, Any]) -> None:
        for m in self.members:
            m.on_clock(calibration)

    def on_run_end(self, error: BaseException | None) -> None:
        first: BaseException | None = None
        for m in self.members:
            try:
                m.on_run_end(error)
            except BaseException as exc:  # every member hears of the end first
                first = first if first is not None else exc
        if first is not None:
            raise first


def as_observer(observer: Observer | Sequence[Observer] | None) -> Observer | None:
    """One observer for an executor: None, an observer, or a sequence of them (fanned out
    in order by :class:`Observers`; None for an empty one)."""
    if observer is None or isinstance(observer, Observer):
        return observer
    if isinstance(observer, (str, bytes)) or not isinstance(observer, Sequence):
        raise TypeError(
            f"observer must be an Observer, a sequence of them or None, got {observer!r}"
        )
    members = tuple(observer)
    if not members:
        return None
    if len(members) == 1:
        return as_observer(members[0])
    return Observers(*members)
