"""The threaded executor: one GPU control thread (the calling thread) and K CPU worker
threads drive the scheduling core (:mod:`taskgraph.scheduler`) with real tasks.

The control thread enqueues GPU work and blocks on OpenCL events only when
:meth:`~taskgraph.scheduler.StepState.next_control` says so; idle workers take what
:meth:`~taskgraph.scheduler.StepState.next_worker` gives them. Threads sleep on two
conditions of one lock (the control thread's and the workers').

How a GPU task's completion reaches the CPU tasks waiting for it is the executor's
``release``:

``"callback"``
    an OpenCL completion callback on the task's last event (the queue is in order)
    completes the task as soon as the device is done and wakes an idle worker, even
    while the control thread is still dispatching; the control thread's later wait on
    the task returns at once, records its device spans and completes nothing twice.
    pyopencl runs the callback on a thread of its own that takes the GIL (not on the
    driver's thread), so it may take the executor's lock; it calls no OpenCL function.
``"waiter"``
    the same, from a helper thread of the run's own (``gpu-waiter``) that blocks on the
    task's events while the control thread goes on dispatching (no thread is started
    per event, as pyopencl's ``set_callback`` does);
``"wait"`` (the default)
    only the control thread's wait on the task's events completes it.

On the 2-core development machine the early releases cut the workers' wake-up latency
by a third to a half but not the paper scene's step, which they made 2-4 % slower: the
threads they wake compete with PoCL's for the two cores (``docs/timelines.md``).

``run(..., stop=event)`` reads the event once per step, before starting one: once set,
no further step starts and ``run`` returns the number of steps completed.

If a task raises, on either side, or a completion callback does, the run stops: the
failure is recorded once, every thread is woken, the device queue is drained, the
workers are joined within ``join_timeout`` seconds, and :class:`TaskFailed` names the
task and the step with the original exception chained; the run ends only after every
completion callback it set has run. An exception from an observer's ``on_step_end``
stops the run the same way, at that step boundary, and propagates as it is.
"""

from __future__ import annotations

import functools
import os
import queue
import threading
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

from .errors import ExecutorError, GraphError, OversubscriptionWarning, ShutdownTimeout, TaskFailed
from .events import completion_events, plain_events
from .executor import DeviceExecutor, TaskContext
from .graph import TaskGraph
from .memory import DataStore
from .observer import Observer, SpanKind, now_ns
from .scheduler import (
    DISPATCH,
    DONE,
    GPU_LANE_NAME,
    Lanes,
    Plan,
    StepState,
    check_run_args,
    idle_spans,
)


def default_cpu_workers() -> int:
    """One worker per core beyond the one the GPU control thread and the device share,
    and at least one."""
    return max(1, (os.cpu_count() or 2) - 1)


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it, else
    ``os.cpu_count()``)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


#: The ways a GPU task's completion may release its CPU successors (module docstring).
RELEASES = ("callback", "waiter", "wait")
DEFAULT_RELEASE = "wait"


class ThreadedExecutor(DeviceExecutor):
    """One GPU control thread (the calling thread) and ``cpu_workers`` worker threads.

    Args:
        cpu_workers: number of CPU worker threads (default: :func:`default_cpu_workers`).
        device: a :class:`~taskgraph.device.Device`; needed when the graph has GPU tasks.
        observer: an observer, or a sequence of them, that receives every span and step
            end (see :mod:`taskgraph.observer`).
        join_timeout: seconds to wait for each worker (and for the completion callbacks
            still due) at the run's end.
        release: how a GPU task's completion releases its CPU successors:
            ``"callback"``, ``"waiter"`` or ``"wait"`` (module docstring).
        wait_first: the control thread waits on a GPU task a CPU task needs before it
            dispatches further GPU work (:class:`~taskgraph.scheduler.StepState`).

    More workers than :func:`available_cores` is allowed, with an
    :class:`~taskgraph.errors.OversubscriptionWarning`.
    """

    name = "threaded"

    def __init__(
        self,
        cpu_workers: int | None = None,
        device: Any = None,
        observer: Observer | Sequence[Observer] | None = None,
        join_timeout: float = 10.0,
        release: str = DEFAULT_RELEASE,
        wait_first: bool = False,
    ):
        super().__init__(device, observer)
        if release not in RELEASES:
            raise GraphError(f"release must be one of {', '.join(RELEASES)}, got {release!r}")
        if not isinstance(wait_first, bool):
            raise GraphError(f"wait_first must be True or False, got {wait_first!r}")
        workers = default_cpu_workers() if cpu_workers is None else cpu_workers
        if not isinstance(workers, int) or workers < 1:
            raise GraphError(f"cpu_workers must be a positive integer, got {cpu_workers!r}")
        cores = available_cores()
        if workers > cores:
            warnings.warn(
                f"{workers} CPU workers on {cores} cores: they will share cores",
                OversubscriptionWarning,
                stacklevel=2,
            )
        self.cpu_workers = workers
        self.join_timeout = join_timeout
        self.release = release
        self.wait_first = wait_first

    def run_facts(self) -> dict[str, Any]:
        """How GPU results reach CPU tasks (``release``, ``wait_first``), for the record."""
        return {"release": self.release, "wait_first": self.wait_first}

    def _lanes(self) -> Lanes:
        return Lanes.threaded(self.cpu_workers)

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
        """Run ``graph`` on ``data`` for ``steps`` steps; return how many steps ran.

        The observers' ``on_step_end`` runs on the calling thread between steps; an
        exception from it stops the run at that step boundary (the step counts as done)
        and propagates. ``stop`` ends the run early and cleanly: once it is set (from any
        thread, or a signal handler: ``Event.set`` is safe there), the step in flight
        finishes, ``on_step_end`` runs for it as usual, no further step starts, the
        workers are joined and the call returns the number of steps completed (fewer
        than ``steps``). It is read once per step.

        Raises :class:`TaskFailed` when a task fails, :class:`ExecutorError` when the
        system refuses to start the worker threads (none is left running).
        """
        check_run_args(steps, stop)
        plan, lanes = self._prepare(graph, data, meta)
        lock = threading.Lock()
        self._cond = threading.Condition(lock)  # the control thread waits on this one
        self._work = threading.Condition(lock)  # CPU workers wait on this one
        self._state: StepState | None = None
        self._step_start = 0
        self._failure: tuple[str, int, str, BaseException] | None = None
        self._closing = False
        self._callbacks_due = 0  # completion callbacks set and not yet run
        self._step_bounds: dict[int, tuple[int, int]] = {}
        # Per lane, the last step a worker has reported all its idle time for: bounds of
        # steps every worker has reported are dropped, so the dict stays a few steps long.
        self._accounted = [first_step - 1] * len(lanes.names)
        self._pruned = first_step
        workers = [
            threading.Thread(
                target=self._worker,
                args=(i + 1, lanes.names[i + 1], data),
                name=lanes.names[i + 1],
                daemon=True,
            )
            for i in range(self.cpu_workers)
        ]
        error: BaseException | None = None
        started = 0
        try:
            for w in workers:
                w.start()
                started += 1
        except RuntimeError as exc:  # "can't start new thread": a thread or memory limit
            error = ExecutorError(
                f"started {started} of {self.cpu_workers} CPU worker threads, then the "
                f"system refused another ({exc}); the started ones were stopped. Ask for "
                "fewer CPU workers or raise the limits on threads and memory (ulimit -u, ulimit -v)"
            )
            error.__cause__ = exc
        except BaseException as exc:  # KeyboardInterrupt while starting
            error = exc
        waiter = None
        self._waits: queue.SimpleQueue | None = None
        if error is None and self.release == "waiter" and plan.gpu_tasks:
            self._waits = queue.SimpleQueue()
            waiter = threading.Thread(
                target=self._waiter, args=(self._waits,), name="gpu-waiter", daemon=True
            )
            try:
                waiter.start()
            except RuntimeError as exc:  # as for the workers above
                waiter = None
                error = ExecutorError(f"the system refused the gpu-waiter thread ({exc})")
                error.__cause__ = exc
            except BaseException as exc:
                waiter, error = None, exc
        completed = 0
        if error is None:
            try:
                completed = self._control(plan, data, steps, first_step, lanes.queue, stop)
            except BaseException as exc:  # KeyboardInterrupt included: stop the workers first
                error = exc
        with self._cond:
            self._closing = True
            self._work.notify_all()
        self._drain_queue()
        stuck, late = [], ""
        with self._cond:
            # A callback still due may yet record a failure, and must not outlive the run.
            if not self._cond.wait_for(lambda: self._callbacks_due == 0, self.join_timeout):
                late = f"{self._callbacks_due} completion callback(s)"
        threads = workers[:started]
        if waiter is not None:
            assert self._waits is not None  # made with the waiter
            self._waits.put(None)
            threads.append(waiter)
        for w in threads:
            w.join(self.join_timeout)
            if w.is_alive():
                stuck.append(w.name)
        if self._failure is not None and error is None:
            task, step, lane, cause = self._failure
            error = TaskFailed(task, step, lane, cause)
            error.__cause__ = cause
        self._finish(error)
        if stuck or late:
            what = [f"workers {', '.join(stuck)}"] if stuck else []
            raise ShutdownTimeout(
                f"{' and '.join([*what, late] if late else what)} did not stop within "
                f"{self.join_timeout} s"
            ) from error
        if error is not None:
            if isinstance(error, (TaskFailed, ExecutorError)):
                raise error from error.__cause__
            raise error
        return completed

    def _drain_queue(self) -> None:
        if self.device is not None and self._plan.gpu_tasks:
            try:
                self.device.queue.finish()
            except Exception:  # the failure itself is already recorded
                pass

    def _fail(self, task: str, lane: str, exc: BaseException, step: int | None = None) -> None:
        with self._cond:
            if self._failure is None:
                if step is None:
                    step = self._state.step if self._state is not None else -1
                self._failure = (task, step, lane, exc)
            self._cond.notify_all()
            self._work.notify_all()

    # -- the GPU control thread -------------------------------------------------------
    def _control(
        self,
        plan: Plan,
        data: DataStore,
        steps: int,
        first_step: int,
        queue_lane: int,
        stop: threading.Event | None,
    ) -> int:
        """Run the steps on the calling thread; return how many completed (a failure
        returns early, recorded in ``self._failure``)."""
        obs, spans = self.observer, self.spans
        ctx = TaskContext(GPU_LANE_NAME, data, self.device)
        cond = self._cond
        completed = 0
        for step in range(first_step, first_step + steps):
            if stop is not None and stop.is_set():
                break
            priority = plan.priorities(self.durations)
            step_start = now_ns()
            with cond:
                self._state = state = StepState(plan, step, priority, self.wait_first)
                self._step_start = step_start
                self._work.notify_all()
            ctx.step = step
            measured: dict[str, float] = {}
            while True:
                with cond:
                    idle_from = None
                    while True:
                        if self._failure is not None:
                            return completed
                        choice = state.next_control()
                        if choice is not None:
                            break
                        if idle_from is None:
                            idle_from = now_ns()
                        cond.wait()
                if choice.action is DONE:
                    break
                if idle_from is not None and spans is not None:
                    spans.on_span(
                        0, step, choice.task, SpanKind.IDLE, idle_from, now_ns(), choice.cause
                    )
                if choice.action is DISPATCH:
                    self._dispatch(state, ctx, choice.task, measured)
                else:
                    self._await(state, step, choice.taken, measured, queue_lane)
            plan.end_step(data)
            step_end = now_ns()
            with cond:
                self._step_bounds[step] = (step_start, step_end)
                low = min(self._accounted[1:queue_lane], default=step) if spans else step
                for old in range(self._pruned, low + 1):
                    self._step_bounds.pop(old, None)
                self._pruned = max(self._pruned, low + 1)
            self.durations.update(measured)
            self.steps_done += 1
            completed += 1
            if obs is not None:
                obs.on_step_end(step, step_start, step_end)
        return completed

    def _dispatch(
        self, state: StepState, ctx: TaskContext, name: str, measured: dict[str, float]
    ) -> None:
        ctx.task = name
        assert ctx.queue is not None  # GPU tasks run only with a device (see _prepare)
        t0 = now_ns()
        try:
            events = completion_events(self._plan.fn[name](ctx), name, ctx.queue)
            # Submit now: a driver that batches commands may otherwise hold them until
            # the control thread's next wait.
            ctx.queue.flush()
        except BaseException as exc:
            self._fail(name, GPU_LANE_NAME, exc)
            return
        t1 = now_ns()
        if self.spans is not None:
            self.spans.on_span(0, state.step, name, SpanKind.DISPATCH, t0, t1)
        measured[name] = (t1 - t0) * 1e-9
        with self._cond:
            woken = state.enqueued(name, events)
            if woken:
                self._work.notify(woken)
            if not events and state.finished:
                self._cond.notify_all()
        if events and self._plan.feeds_host[name]:
            if self.release == "callback":
                self._release_on_completion(state, name, events)
            elif self._waits is not None:  # release == "waiter"
                with self._cond:
                    self._callbacks_due += 1
                self._waits.put((state, name, events))

    def _waiter(self, waits: queue.SimpleQueue) -> None:
        """The ``gpu-waiter`` thread: block on each queued task's events, then complete it
        as a completion callback would; None ends it."""
        import pyopencl as cl

        while (item := waits.get()) is not None:
            state, name, events = item
            try:
                cl.wait_for_events(plain_events(events))
            except Exception:  # a failed command: the control thread's wait raises it
                self._callback_ran()
                continue
            self._completion_callback(state, name, 0)

    def _release_on_completion(self, state: StepState, name: str, events: list[Any]) -> None:
        """Set a completion callback on the last of ``events`` (the queue is in order)
        that completes ``name`` in ``state`` (:meth:`_completion_callback`)."""
        import pyopencl as cl

        with self._cond:
            self._callbacks_due += 1
        try:
            plain_events(events)[-1].set_callback(
                cl.command_execution_status.COMPLETE,
                functools.partial(self._completion_callback, state, name),
            )
        except BaseException:  # no callback: the control thread's wait releases the task
            self._callback_ran()

    def _completion_callback(self, state: StepState, name: str, status: int) -> None:
        """On pyopencl's callback thread (or the waiter), once the device is done with
        ``name`` (``status`` is CL_COMPLETE, 0) or the command failed (negative: the
        control thread's wait raises the failure): complete the task and wake the threads
        it makes ready. An exception here fails the run."""
        try:
            if status >= 0:
                with self._cond:
                    woken = state.completed(name)
                    if woken:
                        self._work.notify(woken)
                    if state.control_ready():
                        self._cond.notify()
        except BaseException as exc:  # pyopencl would print and drop it
            self._fail(name, GPU_LANE_NAME, exc, state.step)
        finally:
            self._callback_ran()

    def _callback_ran(self) -> None:
        with self._cond:
            self._callbacks_due -= 1
            if self._callbacks_due == 0:
                self._cond.notify_all()

    def _await(
        self,
        state: StepState,
        step: int,
        taken: tuple[tuple[str, Any], ...],
        measured: dict[str, float],
        queue_lane: int,
    ) -> None:
        """Block on the events of ``taken`` (oldest first), then complete them all."""
        import pyopencl as cl

        name = taken[-1][0]
        t0 = now_ns()
        try:
            cl.wait_for_events([ev for _, events in taken for ev in plain_events(events)])
        except BaseException as exc:
            self._fail(name, GPU_LANE_NAME, exc)
            return
        t1 = now_ns()
        if self.spans is not None:
            covered = ",".join(task for task, _ in taken)
            self.spans.on_span(0, step, name, SpanKind.WAIT, t0, t1, covered)
        for task, events in taken:
            device_s = self._record_device(step, task, events, queue_lane)
            if device_s:
                measured[task] = device_s
        with self._cond:
            woken = sum(state.completed(task) for task, _ in taken)
            if woken:
                self._work.notify(woken)

    # -- CPU workers -----------------------------------------------------------------
    def _idle_until(self, lane: int, last_step: int | None, last_end: int, next_step) -> None:
        """Record a worker's idle time (:func:`~taskgraph.scheduler.idle_spans`). Step
        bounds are written by the control thread before the next step starts."""
        assert self.spans is not None  # called only when recording
        with self._cond:
            bounds = dict(self._step_bounds)
        for step, start, end, cause in idle_spans(bounds, last_step, last_end, next_step):
            self.spans.on_span(lane, step, "", SpanKind.IDLE, start, end, cause)

    def _worker(self, lane: int, lane_name: str, data: DataStore) -> None:
        spans = self.spans
        ctx = TaskContext(lane_name, data, None)
        cond = self._cond
        last_end = now_ns()
        last_step = None
        while True:
            closing = False
            caught_up = None
            name = None
            with cond:
                idle_from = None
                while True:
                    if self._closing or self._failure is not None:
                        closing = True
                        break
                    state = self._state
                    if state is not None:
                        name = state.next_worker()
                        if name is not None:
                            step_start = self._step_start
                            break
                        if spans is not None:
                            done = state.step - 1  # the last completed step
                            reported = last_step if last_step is not None else self._accounted[lane]
                            if done > reported:
                                caught_up = (done, self._step_bounds[done][1])
                                break
                    if idle_from is None:
                        idle_from = now_ns()
                    self._work.wait()
            if closing:
                if spans is not None and self._failure is None:
                    self._idle_until(lane, last_step, last_end, None)
                return
            if caught_up is not None:
                # A whole step passed without a task here: report its idle time now, so
                # that the control thread can forget its bounds.
                self._idle_until(lane, last_step, last_end, caught_up[0] + 1)
                last_step, last_end = caught_up
                self._accounted[lane] = last_step
                continue
            assert state is not None and name is not None  # a task was taken (see above)
            t0 = now_ns()
            if spans is not None:
                if state.step != last_step:
                    self._idle_until(lane, last_step, last_end, state.step)
                    self._accounted[lane] = state.step - 1
                    idle_from, last_end = step_start, step_start
                if idle_from is not None:
                    cause = state.released_by.get(name, "")
                    spans.on_span(
                        lane,
                        state.step,
                        name,
                        SpanKind.IDLE,
                        max(last_end, step_start),
                        t0,
                        cause,
                    )
            last_step = state.step
            ctx.step, ctx.task = state.step, name
            try:
                self._plan.fn[name](ctx)
            except BaseException as exc:
                self._fail(name, lane_name, exc)
                return
            last_end = t1 = now_ns()
            if spans is not None:
                spans.on_span(lane, state.step, name, SpanKind.CPU, t0, t1)
            # A dict store is atomic under the GIL; the control thread reads between steps.
            self.durations[name] = (t1 - t0) * 1e-9
            with cond:
                woken = state.completed(name)
                if woken:
                    self._work.notify(woken)
                if state.control_ready():
                    cond.notify()
