"""Executors: run a :class:`TaskGraph` for N steps on one GPU control thread and K CPU
workers (:class:`ThreadedExecutor`), or on one thread (:class:`SerialExecutor`).

Scheduling policy
-----------------
Both executors drive the same core, :class:`StepState`, which is plain data:

``pending``
    per task, how many of its dependencies are not yet released;
``ready_gpu``, ``ready_cpu``
    heaps of ``(-priority, order, name)`` for tasks whose dependencies are released;
``inflight``
    GPU tasks enqueued on the in-order device queue whose events were not yet waited on,
    oldest first, as ``(name, events, needed)``; ``needed`` is true when a CPU task
    depends on it, so that its completion must be observed on the host;
``done``
    how many tasks of the step have completed;
``released_by``
    per task, the task whose completion (or enqueue) made it ready: what a thread that
    idled before running it was waiting for.

A dependency from a GPU task to a GPU task is released as soon as the first is enqueued
(the in-order queue runs them in order); every other dependency is released when its task
completes. The control thread enqueues every ready GPU task first, waits on OpenCL events
only when a CPU task needs a GPU result (or the step has nothing else left), and sleeps
otherwise. CPU workers take the ready CPU task of highest priority: the longest remaining
path to the end of the step, using the previous step's measured durations once there are
some (``Task.cost_hint`` before). Steps are separated by a barrier.

A GPU task returns the events that complete it (an event, a list of events or of
``(label, event)`` pairs, or None). When it returns none, a marker enqueued after it
stands for its completion, so the in-order queue tells when everything it enqueued is
done; any other return value fails the task with a ``TypeError`` naming what it got.

``run(..., stop=event)`` reads the event once per step, before starting one: once set,
no further step starts and ``run`` returns the number of steps completed.

If a task raises, on either side, the run stops: the failure is recorded once, every
thread is woken, the device queue is drained, the workers are joined within
``join_timeout`` seconds, and :class:`TaskFailed` names the task and the step with the
original exception chained.
"""

from __future__ import annotations

import heapq
import os
import reprlib
import threading
import warnings
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import networkx as nx

from .errors import (
    ExecutorError,
    GraphError,
    OversubscriptionWarning,
    ShutdownTimeout,
    TaskFailed,
)
from .graph import TaskGraph
from .memory import DataStore
from .observer import Observer, RunInfo, SpanKind, now_ns
from .task import Affinity

GPU_LANE_NAME = "gpu-control"
QUEUE_LANE_NAME = "opencl-queue"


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


class TaskContext:
    """What a task function sees: the step, its lane, the data and the device queue.

    ``ctx["name"]`` is the host array of a handle; ``ctx.buffer("name")`` its device
    buffer; ``ctx.queue`` the in-order OpenCL queue (GPU tasks only).
    """

    __slots__ = ("step", "lane", "task", "data", "device", "queue")

    def __init__(self, lane: str, data: DataStore, device: Any):
        self.lane = lane
        self.data = data
        self.device = device
        self.queue = device.queue if device is not None else None
        self.step = -1
        self.task = ""

    def __getitem__(self, name: str) -> Any:
        return self.data[name]

    def buffer(self, name: str) -> Any:
        return self.data.buffer(name)


class Plan:
    """The graph reduced to what the scheduler needs, computed once per run.

    Attributes:
        names: task names in the order they were added.
        affinity: task name -> Affinity.
        fn: task name -> callable.
        indegree: task name -> number of scheduling predecessors.
        on_enqueue: GPU task -> GPU successors, released when it is enqueued.
        on_complete: task -> successors released when it completes.
        order: task name -> position in ``names`` (the heaps' tie-break).
        swaps: handle pairs exchanged after every step (``TaskGraph.swap_after_step``).
    """

    def __init__(self, graph: TaskGraph):
        dag = graph.scheduling_dag()
        self.graph = graph
        self.names = graph.names
        self.order = {n: i for i, n in enumerate(self.names)}
        self.affinity = {t.name: t.affinity for t in graph}
        self.fn = {t.name: t.fn for t in graph}
        self.indegree = {n: dag.in_degree(n) for n in self.names}
        self.on_enqueue: dict[str, list[str]] = {n: [] for n in self.names}
        self.on_complete: dict[str, list[str]] = {n: [] for n in self.names}
        for u, v in dag.edges():
            both_gpu = self.affinity[u] is Affinity.GPU and self.affinity[v] is Affinity.GPU
            (self.on_enqueue if both_gpu else self.on_complete)[u].append(v)
        for lst in (*self.on_enqueue.values(), *self.on_complete.values()):
            lst.sort(key=self.order.__getitem__)
        self.gpu_tasks = [n for n in self.names if self.affinity[n] is Affinity.GPU]
        # Synchronisation tasks (maps, copies) go first among ready GPU tasks: they are
        # cheap to enqueue and the CPU side waits for them.
        self.urgency = {t.name: 0 if t.meta.get("sync") else 1 for t in graph}
        self.dag = dag
        self.reverse_topological = list(reversed(list(nx.topological_sort(dag))))
        self.hints = {t.name: t.cost_hint for t in graph}
        # What priorities() walks every step, as plain tuples: networkx's views cost
        # about 20 us a step on an 11-task graph.
        self._levels = [
            (name, tuple(dag.successors(name)), self.hints[name])
            for name in self.reverse_topological
        ]
        self.swaps = list(graph.swaps)

    def end_step(self, data: DataStore) -> None:
        """Between steps: exchange the swapped handles' storage."""
        for a, b in self.swaps:
            data.swap(a, b)

    def priorities(self, durations: Mapping[str, float]) -> dict[str, float]:
        """Longest remaining path to the step's end per task (see ``TaskGraph.priorities``;
        the same numbers as ``graph.bottom_levels`` over the scheduling DAG)."""
        rank: dict[str, float] = {}
        for name, successors, hint in self._levels:
            longest = 0.0
            for s in successors:
                if rank[s] > longest:
                    longest = rank[s]
            rank[name] = durations.get(name, hint) + longest
        return rank


class StepState:
    """The scheduler's state for one step (see the module docstring for each field)."""

    def __init__(self, plan: Plan, step: int, priority: Mapping[str, float]):
        self.plan = plan
        self.step = step
        self.priority = priority
        self.pending = dict(plan.indegree)
        self.ready_gpu: list[tuple[int, float, int, str]] = []
        self.ready_cpu: list[tuple[int, float, int, str]] = []
        self.inflight: deque[tuple[str, Any, bool]] = deque()
        self.needed_inflight = 0
        self.done = 0
        self.released_by: dict[str, str] = {}
        for name, count in self.pending.items():
            if count == 0:
                self._push(name)

    def _push(self, name: str) -> None:
        heap = self.ready_gpu if self.plan.affinity[name] is Affinity.GPU else self.ready_cpu
        key = (self.plan.urgency[name], -self.priority[name], self.plan.order[name], name)
        heapq.heappush(heap, key)

    def _release(self, by: str, names: Iterable[str]) -> int:
        """Count down each successor of ``by``; return how many CPU tasks became ready."""
        cpu_ready = 0
        for s in names:
            self.pending[s] -= 1
            if self.pending[s] == 0:
                self.released_by[s] = by
                self._push(s)
                cpu_ready += self.plan.affinity[s] is Affinity.CPU
        return cpu_ready

    def pop_gpu(self) -> str:
        return heapq.heappop(self.ready_gpu)[-1]

    def pop_cpu(self) -> str:
        return heapq.heappop(self.ready_cpu)[-1]

    def enqueued(self, name: str, events: Any) -> int:
        """A GPU task's work is on the queue; returns how many CPU tasks became ready."""
        self._release(name, self.plan.on_enqueue[name])
        if not events:
            return self.completed(name)
        needed = any(self.plan.affinity[s] is Affinity.CPU for s in self.plan.on_complete[name])
        self.inflight.append((name, events, needed))
        self.needed_inflight += needed
        return 0

    def pop_inflight(self) -> list[tuple[str, Any]]:
        """Take the in-flight tasks up to the oldest one a CPU task needs (all of them when
        none is needed): waiting on the last one's events covers the earlier ones, since
        the queue is in order."""
        taken = []
        while self.inflight:
            name, events, needed = self.inflight.popleft()
            taken.append((name, events))
            if needed:
                self.needed_inflight -= 1
                break
        return taken

    def completed(self, name: str) -> int:
        """A task finished; returns how many CPU tasks became ready."""
        self.done += 1
        return self._release(name, self.plan.on_complete[name])

    @property
    def finished(self) -> bool:
        return self.done == len(self.plan.names)

    def must_wait(self) -> bool:
        """Whether the control thread should now block on the oldest in-flight GPU task."""
        if not self.inflight:
            return False
        if self.needed_inflight:
            return True
        # Nothing on the host needs it, but nothing else is left in the step either.
        return self.done + len(self.inflight) == len(self.plan.names)


_EVENT_TYPE: list[type] = []
_RESULT_CONTRACT = "an OpenCL event, a list of events or of (label, event) pairs, or None"
_short_repr = reprlib.Repr()
_short_repr.maxstring = _short_repr.maxother = 60


def _event_type() -> type:
    if not _EVENT_TYPE:
        import pyopencl as cl

        _EVENT_TYPE.append(cl.Event)
    return _EVENT_TYPE[0]


def _is_pair(item: Any, event: type) -> bool:
    return (
        isinstance(item, tuple)
        and len(item) == 2
        and isinstance(item[0], str)
        and (item[1] is None or isinstance(item[1], event))
    )


def _as_events(result: Any, task: str) -> list[Any]:
    """A GPU task's result as a list of events or ``(label, event)`` pairs.

    ``None``, and ``None`` items (or pairs with no event) for commands that enqueued
    nothing, are dropped. Anything else raises ``TypeError`` naming the task and what it
    returned, so that the failure reads as the task's own, not as an OpenCL cast error
    at the next wait.
    """
    if result is None:
        return []
    event = _event_type()
    if isinstance(result, event):
        return [result]
    if _is_pair(result, event):
        return [] if result[1] is None else [result]
    if isinstance(result, (list, tuple)):
        events = []
        for i, item in enumerate(result):
            if item is None or (_is_pair(item, event) and item[1] is None):
                continue
            if not (isinstance(item, event) or _is_pair(item, event)):
                raise TypeError(
                    f"GPU task {task!r} returned a {type(result).__name__} whose item {i} is "
                    f"{type(item).__name__} {_short_repr.repr(item)}; expected {_RESULT_CONTRACT}"
                )
            events.append(item)
        return events
    raise TypeError(
        f"GPU task {task!r} returned {type(result).__name__} {_short_repr.repr(result)}; "
        f"expected {_RESULT_CONTRACT}"
    )


def _completion_events(result: Any, task: str, queue: Any) -> list[Any]:
    """What tells the host that GPU task ``task`` is complete: its events, or a marker
    enqueued after it when it returned none. The queue is in order, so the marker
    completes once everything the task enqueued has, whether the task enqueued nothing
    or forgot to return its events."""
    events = _as_events(result, task)
    if events:
        return events
    import pyopencl as cl

    return [cl.enqueue_marker(queue)]


def _plain(events: list[Any]) -> list[Any]:
    return [e[1] if isinstance(e, tuple) else e for e in events]


_KIND_BY_COMMAND: dict[int, SpanKind | None] = {}


def _span_kind(event: Any) -> SpanKind | None:
    """The span kind of an OpenCL command: kernel, copy or map; None for a marker or
    barrier, which does no work of its own."""
    if not _KIND_BY_COMMAND:
        import pyopencl as cl

        ct = cl.command_type
        for name in ("NDRANGE_KERNEL", "TASK", "NATIVE_KERNEL"):
            if hasattr(ct, name):
                _KIND_BY_COMMAND[getattr(ct, name)] = SpanKind.GPU_KERNEL
        for name in ("MAP_BUFFER", "MAP_IMAGE", "UNMAP_MEM_OBJECT"):
            if hasattr(ct, name):
                _KIND_BY_COMMAND[getattr(ct, name)] = SpanKind.MAP
        for name in ("MARKER", "BARRIER"):
            if hasattr(ct, name):
                _KIND_BY_COMMAND[getattr(ct, name)] = None
    return _KIND_BY_COMMAND.get(event.command_type, SpanKind.COPY)


def describe_graph(graph: TaskGraph, data: DataStore) -> dict[str, Any]:
    """The graph as plain data for a timeline's metadata: each task's affinity, reads,
    writes and explicit predecessors in the order added, the handles swapped after each
    step, and each handle's size (``[nbytes, rows]``), so that a recorded run can be
    replayed under another memory mode or machine (``taskgraph.replay``)."""
    return {
        "name": graph.name,
        "swaps": [list(pair) for pair in graph.swaps],
        "tasks": [
            {
                "name": t.name,
                "affinity": t.affinity.value,
                "reads": list(t.reads),
                "writes": list(t.writes),
                "after": list(t.after),
            }
            for t in graph
        ],
        "handles": {
            name: [int(a.nbytes), int(a.shape[0]) if a.ndim else 1] for name, a in data.items()
        },
    }


def _check_run_args(steps: Any, stop: Any) -> None:
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise GraphError(f"steps must be a non-negative integer, got {steps!r}")
    if stop is not None and not callable(getattr(stop, "is_set", None)):
        raise GraphError(f"stop must be a threading.Event or None, got {stop!r}")


class _Executor:
    """What the threaded and serial executors share: setup, durations, device spans."""

    name = "executor"

    def __init__(self, device: Any = None, observer: Observer | None = None):
        self.device = device
        self.observer = observer
        self.durations: dict[str, float] = {}
        self.steps_done = 0

    def _lanes(self) -> tuple[str, ...]:
        raise NotImplementedError

    def _lane_roles(self) -> tuple[str, ...]:
        raise NotImplementedError

    def _prepare(self, graph: TaskGraph, data: DataStore, meta: Mapping[str, Any] | None):
        graph.validate(initial=data.keys(), held=data.keys())
        described = describe_graph(graph, data)
        policy = data.policy
        memory_plan = None
        if policy is not None:
            memory_plan = policy.plan(graph, data)
            memory_plan.graph.validate(initial=memory_plan.initial)
            graph = memory_plan.graph
        plan = Plan(graph)
        self._plan = plan
        for a, b in plan.swaps:
            data.check_swappable(a, b)
        if plan.gpu_tasks and self.device is None:
            raise GraphError(
                f"graph {graph.name!r} has GPU tasks ({', '.join(plan.gpu_tasks)}) "
                "but the executor was given no OpenCL device"
            )
        lanes = self._lanes()
        if self.observer is not None:
            info = dict(meta or {})
            if self.device is not None:
                info.setdefault("device", self.device.name)
            # The graph travels with the timeline so reports can find critical paths.
            info["tasks"] = {n: plan.affinity[n].value for n in plan.names}
            info["edges"] = [[u, v] for u, v in plan.dag.edges()]
            info["lane_roles"] = dict(zip(lanes, self._lane_roles(), strict=True))
            info["cpu_workers"] = sum(r == "worker" for r in self._lane_roles())
            info["graph"] = described
            info.setdefault("memory", policy.name if policy is not None else "host")
            if policy is not None:
                info.setdefault("zero_copy", policy.zero_copy)
            if self.device is not None and hasattr(self.device, "facts"):
                info.setdefault("device_memory", self.device.facts())
            if self.device is not None and plan.gpu_tasks:
                # Calibrated again at the run's end (on_clock) to correct the drift.
                info["clock"] = self.device.calibrate_clock().as_dict()
            if memory_plan is not None:
                info["inserted"] = [
                    [s.name, s.kind, s.handle, s.before] for s in memory_plan.inserted
                ]
            self.observer.on_run_start(RunInfo(graph.name, lanes, self.name, info))
        self.durations = {}
        if memory_plan is not None:
            assert policy is not None  # a memory plan comes only from a policy
            policy.enter(memory_plan, data)
        return plan, lanes

    def _record_device(self, step: int, name: str, events: list[Any], lane: int) -> float:
        """Record each command's device span; return the device time of the task in s."""
        total = 0
        to_host = self.device.to_host_ns
        observe = self.observer is not None and self.observer.wants_device_times
        for item in events:
            label, ev = item if isinstance(item, tuple) else ("", item)
            try:
                start, end = ev.profile.start, ev.profile.end
            except Exception:  # a user event without profiling information
                continue
            total += end - start
            if observe:
                kind = _span_kind(ev)
                if kind is not None:  # a marker does no work of its own: no span
                    assert self.observer is not None  # observe implies an observer
                    self.observer.on_span(
                        lane, step, name, kind, to_host(start), to_host(end), label
                    )
        return total * 1e-9

    def _finish(self, error: BaseException | None) -> None:
        if self.observer is not None and self.device is not None and self._plan.gpu_tasks:
            try:
                self.observer.on_clock(self.device.calibrate_clock().as_dict())
            except Exception:  # a failed device: the run's own outcome is what matters
                pass
        if self.observer is not None:
            try:
                self.observer.on_run_end(error)
            except Exception:  # an observer must not hide the run's own outcome
                pass


class ThreadedExecutor(_Executor):
    """One GPU control thread (the calling thread) and ``cpu_workers`` worker threads.

    Args:
        cpu_workers: number of CPU worker threads (default: :func:`default_cpu_workers`).
        device: a :class:`~taskgraph.device.Device`; needed when the graph has GPU tasks.
        observer: receives every span (see :mod:`taskgraph.observer`).
        join_timeout: seconds to wait for each worker after a failure.

    More workers than :func:`available_cores` is allowed, with an
    :class:`~taskgraph.errors.OversubscriptionWarning`.
    """

    name = "threaded"

    def __init__(
        self,
        cpu_workers: int | None = None,
        device: Any = None,
        observer: Observer | None = None,
        join_timeout: float = 10.0,
    ):
        super().__init__(device, observer)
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

    def _lanes(self) -> tuple[str, ...]:
        workers = tuple(f"cpu-worker-{i}" for i in range(self.cpu_workers))
        return (GPU_LANE_NAME, *workers, QUEUE_LANE_NAME)

    def _lane_roles(self) -> tuple[str, ...]:
        return ("control", *["worker"] * self.cpu_workers, "queue")

    def run(
        self,
        graph: TaskGraph,
        data: DataStore,
        steps: int = 1,
        on_step_end: Callable[[int], None] | None = None,
        meta: Mapping[str, Any] | None = None,
        first_step: int = 0,
        stop: threading.Event | None = None,
    ) -> int:
        """Run ``graph`` on ``data`` for ``steps`` steps; return how many steps ran.

        ``on_step_end(step)`` runs on the calling thread between steps; an exception from
        it stops the run like a failing task. ``stop`` ends the run early and cleanly:
        once it is set (from any thread, or a signal handler: ``Event.set`` is safe
        there), the step in flight finishes, ``on_step_end`` runs for it as usual, no
        further step starts, the workers are joined and the call returns the number of
        steps completed (fewer than ``steps``). It is read once per step.

        Raises :class:`TaskFailed` when a task fails, :class:`ExecutorError` when the
        system refuses to start the worker threads (none is left running).
        """
        _check_run_args(steps, stop)
        plan, lanes = self._prepare(graph, data, meta)
        self._plan = plan
        lock = threading.Lock()
        self._cond = threading.Condition(lock)  # the control thread waits on this one
        self._work = threading.Condition(lock)  # CPU workers wait on this one
        self._state: StepState | None = None
        self._step_start = 0
        self._failure: tuple[str, int, str, BaseException] | None = None
        self._closing = False
        self._step_bounds: dict[int, tuple[int, int]] = {}
        # Per lane, the last step a worker has reported all its idle time for: bounds of
        # steps every worker has reported are dropped, so the dict stays a few steps long.
        self._accounted = [first_step - 1] * len(lanes)
        self._pruned = first_step
        workers = [
            threading.Thread(
                target=self._worker,
                args=(i + 1, lanes[i + 1], data),
                name=lanes[i + 1],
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
        completed = 0
        if error is None:
            try:
                completed = self._control(
                    plan, data, steps, first_step, on_step_end, len(lanes) - 1, stop
                )
            except BaseException as exc:  # KeyboardInterrupt included: stop the workers first
                error = exc
        with self._cond:
            self._closing = True
            self._work.notify_all()
        self._drain_queue()
        stuck = []
        for w in workers[:started]:
            w.join(self.join_timeout)
            if w.is_alive():
                stuck.append(w.name)
        if self._failure is not None and error is None:
            task, step, lane, cause = self._failure
            error = TaskFailed(task, step, lane, cause)
            error.__cause__ = cause
        self._finish(error)
        if stuck:
            raise ShutdownTimeout(
                f"workers {', '.join(stuck)} did not stop within {self.join_timeout} s"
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

    def _fail(self, task: str, lane: str, exc: BaseException) -> None:
        with self._cond:
            if self._failure is None:
                step = self._state.step if self._state is not None else -1
                self._failure = (task, step, lane, exc)
            self._cond.notify_all()
            self._work.notify_all()

    # -- the GPU control thread -------------------------------------------------------
    def _control(self, plan, data, steps, first_step, on_step_end, queue_lane, stop) -> int:
        """Run the steps on the calling thread; return how many completed (a failure
        returns early, recorded in ``self._failure``)."""
        obs = self.observer
        ctx = TaskContext(GPU_LANE_NAME, data, self.device)
        cond = self._cond
        completed = 0
        for step in range(first_step, first_step + steps):
            if stop is not None and stop.is_set():
                break
            priority = plan.priorities(self.durations)
            step_start = now_ns()
            with cond:
                self._state = state = StepState(plan, step, priority)
                self._step_start = step_start
                self._work.notify_all()
            ctx.step = step
            measured: dict[str, float] = {}
            while True:
                with cond:
                    idle_from = None
                    while not (
                        state.ready_gpu
                        or state.must_wait()
                        or state.finished
                        or self._failure is not None
                    ):
                        if idle_from is None:
                            idle_from = now_ns()
                        cond.wait()
                    if self._failure is not None:
                        return completed
                    if state.ready_gpu:
                        name, taken = state.pop_gpu(), None
                    elif state.inflight:
                        taken = state.pop_inflight()
                        name = taken[-1][0]
                    else:
                        break  # finished
                if idle_from is not None and obs is not None:
                    cause = state.released_by.get(name, "") if taken is None else name
                    obs.on_span(0, step, name, SpanKind.IDLE, idle_from, now_ns(), cause)
                if taken is None:
                    self._dispatch(state, ctx, name, measured)
                else:
                    self._await(state, step, taken, measured, queue_lane)
            plan.end_step(data)
            step_end = now_ns()
            with cond:
                self._step_bounds[step] = (step_start, step_end)
                low = min(self._accounted[1:queue_lane], default=step) if obs else step
                for old in range(self._pruned, low + 1):
                    self._step_bounds.pop(old, None)
                self._pruned = max(self._pruned, low + 1)
            self.durations.update(measured)
            if obs is not None:
                obs.on_step_end(step, step_start, step_end)
            self.steps_done += 1
            completed += 1
            if on_step_end is not None:
                on_step_end(step)
        return completed

    def _dispatch(self, state: StepState, ctx: TaskContext, name: str, measured) -> None:
        ctx.task = name
        assert ctx.queue is not None  # GPU tasks run only with a device (see _prepare)
        t0 = now_ns()
        try:
            events = _completion_events(self._plan.fn[name](ctx), name, ctx.queue)
            # Submit now: a driver that batches commands may otherwise hold them until
            # the control thread's next wait.
            ctx.queue.flush()
        except BaseException as exc:
            self._fail(name, GPU_LANE_NAME, exc)
            return
        t1 = now_ns()
        if self.observer is not None:
            self.observer.on_span(0, state.step, name, SpanKind.DISPATCH, t0, t1)
        measured[name] = (t1 - t0) * 1e-9
        with self._cond:
            woken = state.enqueued(name, events)
            if woken:
                self._work.notify(woken)
            if not events and state.finished:
                self._cond.notify_all()

    def _await(self, state, step, taken, measured, queue_lane) -> None:
        """Block on the events of ``taken`` (oldest first), then complete them all."""
        import pyopencl as cl

        name = taken[-1][0]
        t0 = now_ns()
        try:
            cl.wait_for_events([ev for _, events in taken for ev in _plain(events)])
        except BaseException as exc:
            self._fail(name, GPU_LANE_NAME, exc)
            return
        t1 = now_ns()
        if self.observer is not None:
            covered = ",".join(task for task, _ in taken)
            self.observer.on_span(0, step, name, SpanKind.WAIT, t0, t1, covered)
        for task, events in taken:
            device_s = self._record_device(step, task, events, queue_lane)
            if device_s:
                measured[task] = device_s
        with self._cond:
            woken = sum(state.completed(task) for task, _ in taken)
            if woken:
                self._work.notify(woken)

    # -- CPU workers -----------------------------------------------------------------
    def _idle_until(self, lane: int, last_step, last_end: int, next_step) -> None:
        """Record a worker's idle time from its last task of ``last_step`` to that step's
        end, and every whole step it had no task in, up to ``next_step`` (None: the run's
        end). Step bounds are written by the control thread before the next step starts."""
        assert self.observer is not None  # called only when recording
        with self._cond:
            bounds = dict(self._step_bounds)
        if last_step is not None and last_step in bounds:
            end = bounds[last_step][1]
            if end > last_end:
                self.observer.on_span(lane, last_step, "", SpanKind.IDLE, last_end, end, "step end")
        first = min(bounds, default=0)  # the loop below runs only when bounds has steps
        for step in sorted(bounds):
            done = last_step is not None and step <= last_step
            if done or (next_step is not None and step >= next_step) or step < first:
                continue
            start, end = bounds[step]
            self.observer.on_span(lane, step, "", SpanKind.IDLE, start, end, "no task")

    def _worker(self, lane: int, lane_name: str, data: DataStore) -> None:
        obs = self.observer
        ctx = TaskContext(lane_name, data, None)
        cond = self._cond
        last_end = now_ns()
        last_step = None
        while True:
            closing = False
            caught_up = None
            with cond:
                idle_from = None
                while True:
                    if self._closing or self._failure is not None:
                        closing = True
                        break
                    state = self._state
                    if state is not None and state.ready_cpu:
                        break
                    if obs is not None and state is not None:
                        done = state.step - 1  # the last completed step
                        reported = last_step if last_step is not None else self._accounted[lane]
                        if done > reported:
                            caught_up = (done, self._step_bounds[done][1])
                            break
                    if idle_from is None:
                        idle_from = now_ns()
                    self._work.wait()
                if not closing and caught_up is None:
                    assert state is not None  # the wait ended on a ready task
                    name = state.pop_cpu()
                    step_start = self._step_start
            if closing:
                if obs is not None and self._failure is None:
                    self._idle_until(lane, last_step, last_end, None)
                return
            if caught_up is not None:
                # A whole step passed without a task here: report its idle time now, so
                # that the control thread can forget its bounds.
                self._idle_until(lane, last_step, last_end, caught_up[0] + 1)
                last_step, last_end = caught_up
                self._accounted[lane] = last_step
                continue
            assert state is not None  # neither closing nor catching up (see above)
            t0 = now_ns()
            if obs is not None:
                if state.step != last_step:
                    self._idle_until(lane, last_step, last_end, state.step)
                    self._accounted[lane] = state.step - 1
                    idle_from, last_end = step_start, step_start
                if idle_from is not None:
                    cause = state.released_by.get(name, "")
                    obs.on_span(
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
            if obs is not None:
                obs.on_span(lane, state.step, name, SpanKind.CPU, t0, t1)
            # A dict store is atomic under the GIL; the control thread reads between steps.
            self.durations[name] = (t1 - t0) * 1e-9
            with cond:
                woken = state.completed(name)
                if woken:
                    self._work.notify(woken)
                if state.ready_gpu or state.finished or state.must_wait():
                    cond.notify()


class SerialExecutor(_Executor):
    """Runs the graph on the calling thread, one task at a time, in a valid order.

    GPU tasks are enqueued and waited on at once. The order is the same scheduling core's
    (priorities included), so results equal the threaded executor's whenever each task's
    result depends only on its inputs.
    """

    name = "serial"

    def _lanes(self) -> tuple[str, ...]:
        return ("serial", QUEUE_LANE_NAME)

    def _lane_roles(self) -> tuple[str, ...]:
        return ("serial", "queue")

    def run(
        self,
        graph: TaskGraph,
        data: DataStore,
        steps: int = 1,
        on_step_end: Callable[[int], None] | None = None,
        meta: Mapping[str, Any] | None = None,
        first_step: int = 0,
        stop: threading.Event | None = None,
    ) -> int:
        """Same contract as :meth:`ThreadedExecutor.run` (``stop`` included); returns
        how many steps ran."""
        _check_run_args(steps, stop)
        plan, _ = self._prepare(graph, data, meta)
        obs = self.observer
        ctx = TaskContext("serial", data, self.device)
        error: BaseException | None = None
        completed = 0
        try:
            for step in range(first_step, first_step + steps):
                if stop is not None and stop.is_set():
                    break
                state = StepState(plan, step, plan.priorities(self.durations))
                ctx.step = step
                step_start = now_ns()
                while not state.finished:
                    gpu = bool(state.ready_gpu)
                    name = state.pop_gpu() if gpu else state.pop_cpu()
                    ctx.task = name
                    t0 = now_ns()
                    events = None
                    try:
                        result = plan.fn[name](ctx)
                        if gpu:
                            import pyopencl as cl

                            events = _completion_events(result, name, ctx.queue)
                            cl.wait_for_events(_plain(events))
                    except Exception as exc:
                        raise TaskFailed(name, step, "serial", exc) from exc
                    t1 = now_ns()
                    kind = SpanKind.DISPATCH if gpu else SpanKind.CPU
                    if obs is not None:
                        obs.on_span(0, step, name, kind, t0, t1)
                    self.durations[name] = (t1 - t0) * 1e-9
                    if events:
                        self._record_device(step, name, events, 1)
                    if gpu:
                        state.enqueued(name, [])
                    else:
                        state.completed(name)
                plan.end_step(data)
                if obs is not None:
                    obs.on_step_end(step, step_start, now_ns())
                self.steps_done += 1
                completed += 1
                if on_step_end is not None:
                    on_step_end(step)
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
