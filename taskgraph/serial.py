"""The serial executor: the scheduling core (:mod:`taskgraph.scheduler`) driven on the
calling thread, one task at a time."""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any

from .errors import TaskFailed
from .events import completion_events, plain_events
from .executor import DeviceExecutor, TaskContext
from .graph import TaskGraph
from .memory import DataStore
from .observer import SpanKind, now_ns
from .scheduler import DONE, SERIAL_LANE_NAME, Lanes, StepState, check_run_args


class SerialExecutor(DeviceExecutor):
    """Runs the graph on the calling thread, one task at a time, in a valid order.

    Args:
        device: a :class:`~taskgraph.device.Device`; needed when the graph has GPU tasks.
        observer: an observer, or a sequence of them (see :mod:`taskgraph.observer`).

    The thread takes the control thread's choice while there is one and a worker's
    otherwise; a GPU task is enqueued and waited on at once, so nothing is ever in flight.
    The choices are the scheduling core's (priorities included), so results equal the
    threaded executor's whenever each task's result depends only on its inputs.
    """

    name = "serial"

    def _lanes(self) -> Lanes:
        return Lanes.serial()

    def run(
        self,
        graph: TaskGraph,
        data: DataStore,
        steps: int = 1,
        *,
        meta: Mapping[str, Any] | None = None,
        first_step: int = 0,
        stop: threading.Event | None = None,
    ) -> int:
        """Same contract as :meth:`ThreadedExecutor.run
        <taskgraph.threaded.ThreadedExecutor.run>` (``stop`` and the observers' step ends
        included); returns how many steps ran."""
        check_run_args(steps, stop)
        plan, lanes = self._prepare(graph, data, meta)
        obs, spans = self.observer, self.spans
        ctx = TaskContext(SERIAL_LANE_NAME, data, self.device)
        error: BaseException | None = None
        completed = 0
        try:
            for step in range(first_step, first_step + steps):
                if stop is not None and stop.is_set():
                    break
                state = StepState(plan, step, plan.priorities(self.durations))
                ctx.step = step
                step_start = now_ns()
                while True:
                    choice = state.next_control()
                    if choice is not None and choice.action is DONE:
                        break
                    # Nothing is in flight here, so a choice is always a dispatch.
                    gpu = choice is not None
                    name = choice.task if choice is not None else state.next_worker()
                    assert name is not None  # a valid graph always has a task ready
                    ctx.task = name
                    t0 = now_ns()
                    events = None
                    try:
                        result = plan.fn[name](ctx)
                        if gpu:
                            import pyopencl as cl

                            events = completion_events(result, name, ctx.queue)
                            cl.wait_for_events(plain_events(events))
                    except Exception as exc:
                        raise TaskFailed(name, step, SERIAL_LANE_NAME, exc) from exc
                    t1 = now_ns()
                    if spans is not None:
                        kind = SpanKind.DISPATCH if gpu else SpanKind.CPU
                        spans.on_span(0, step, name, kind, t0, t1)
                    self.durations[name] = (t1 - t0) * 1e-9
                    if events:
                        self._record_device(step, name, events, lanes.queue)
                    if gpu:
                        state.enqueued(name, [])
                    else:
                        state.completed(name)
                plan.end_step(data)
                self.steps_done += 1
                completed += 1
                if obs is not None:
                    obs.on_step_end(step, step_start, now_ns())
        except BaseException as exc:
            error = exc
            if plan.gpu_tasks:
                # A failed task may have enqueued work that would write the store after
                # the caller dropped it.
                try:
                    self.device.queue.finish()
                except Exception:  # the failure itself is what the caller hears of
                    pass
            raise
        finally:
            self._finish(error)
        return completed
