"""The observer interface through which executors report what each thread did.

Executors call these hooks on the thread that does the work, never from a scheduler
thread on its behalf, so start times are true start times. ``profiles.Recorder`` is the
standard observer; an executor with no observer records nothing.
"""

from __future__ import annotations

import enum
import time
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
