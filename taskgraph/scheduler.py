"""The scheduling core every executor drives: the graph reduced to a :class:`Plan`, one
step's :class:`StepState`, and the decisions taken on it.

The threaded, serial and replay executors differ in how time passes and how a task runs
(threads and OpenCL events, one thread, a simulated clock); what they choose is decided
here, once: :meth:`StepState.next_control` (what the control thread does next) and
:meth:`StepState.next_worker` (what an idle worker takes). The lanes, the
:class:`~taskgraph.observer.RunInfo` every executor starts with, the graph's description
and the idle time of a worker between its tasks are written here too.

Scheduling policy
-----------------
:class:`StepState` is plain data:

``pending``
    per task, how many of its dependencies are not yet released;
``ready_gpu``, ``ready_cpu``
    heaps of ``(urgency, -priority, order, name)`` for tasks whose dependencies are
    released;
``inflight``
    GPU tasks enqueued on the in-order device queue whose events were not yet waited on,
    oldest first, as ``(name, events, needed)``; ``needed`` is true when a CPU task
    depends on it, so that its completion must be observed on the host;
``done``
    how many tasks of the step have completed (each counted once: a GPU task may be
    completed by its event's completion callback and again by the control thread's wait
    on it, and the second is skipped);
``released_by``
    per task, the task whose completion (or enqueue) made it ready: what a thread that
    idled before running it was waiting for.

A dependency from a GPU task to a GPU task is released as soon as the first is enqueued
(the in-order queue runs them in order); every other dependency is released when its task
completes. The control thread enqueues every ready GPU task first (synchronisation tasks
before the others), waits on the device only when a CPU task needs a GPU result (or the
step has nothing else left), and sleeps otherwise; with ``wait_first``, it waits on an
in-flight task a CPU task needs before dispatching further GPU work. CPU workers take the
ready CPU task of highest priority: the longest remaining path to the end of the step,
using the previous step's measured durations once there are some (``Task.cost_hint``
before). Steps are separated by a barrier.
"""

from __future__ import annotations

import heapq
from collections import deque
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import networkx as nx

from .errors import GraphError
from .graph import TaskGraph
from .memory import DataStore
from .observer import RunInfo
from .task import Affinity

GPU_LANE_NAME = "gpu-control"
QUEUE_LANE_NAME = "opencl-queue"
SERIAL_LANE_NAME = "serial"


class ControlChoice(NamedTuple):
    """What the control thread does next (:meth:`StepState.next_control`).

    ``action`` is ``"dispatch"`` (enqueue ``task``), ``"await"`` (block on the events of
    ``taken``, the in-flight ``(name, events)`` pairs taken, oldest first, then complete
    them all; ``task`` is the last, whose events cover the others since the queue is in
    order) or ``"done"`` (the step is complete). ``cause`` is what a control thread that
    idled before this choice was waiting for: the task that released ``task``, or for a
    wait ``task`` itself.
    """

    action: str
    task: str = ""
    taken: tuple[tuple[str, Any], ...] = ()
    cause: str = ""


DISPATCH, AWAIT, DONE = "dispatch", "await", "done"
STEP_DONE = ControlChoice(DONE)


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
        graph.check_placed()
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
        #: GPU task -> whether a CPU task depends on it (its completion must be seen on
        #: the host).
        self.feeds_host = {
            n: any(self.affinity[s] is Affinity.CPU for s in self.on_complete[n])
            for n in self.gpu_tasks
        }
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
    """The scheduler's state for one step (see the module docstring for each field) and
    the decisions taken on it.

    ``wait_first``: when a CPU task needs an in-flight GPU task, the control thread waits
    on it before dispatching the ready GPU tasks (default: dispatch first, wait after).
    """

    def __init__(
        self, plan: Plan, step: int, priority: Mapping[str, float], wait_first: bool = False
    ):
        self.plan = plan
        self.step = step
        self.priority = priority
        self.wait_first = wait_first
        self.completed_tasks: set[str] = set()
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
        needed = self.plan.feeds_host[name]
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
        """A task finished; returns how many CPU tasks became ready (0, and nothing
        changes, when it was already completed this step)."""
        if name in self.completed_tasks:
            return 0
        self.completed_tasks.add(name)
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
        # Nothing on the host needs it, but nothing else is left in the step either. (A
        # task completed early by its callback is a needed one, so it is not counted twice
        # here: needed_inflight is then non-zero.)
        return self.done + len(self.inflight) == len(self.plan.names)

    # -- the decisions every executor takes --------------------------------------------
    def control_ready(self) -> bool:
        """Whether :meth:`next_control` has a choice now (else the control thread sleeps
        until a worker's completion changes that)."""
        return bool(self.ready_gpu) or self.must_wait() or self.finished

    def next_control(self) -> ControlChoice | None:
        """What the control thread does next: dispatch the ready GPU task of highest
        urgency and priority; else wait on the in-flight tasks up to the oldest one a
        CPU task needs (all of them when the step has nothing else left); else
        :data:`STEP_DONE` once every task completed; None when it has nothing to do
        until a CPU task completes. With ``wait_first``, the wait on a task a CPU task
        needs comes before the dispatches."""
        if self.wait_first and self.needed_inflight:
            taken = tuple(self.pop_inflight())
            return ControlChoice(AWAIT, taken[-1][0], taken, taken[-1][0])
        if self.ready_gpu:
            name = self.pop_gpu()
            return ControlChoice(DISPATCH, name, (), self.released_by.get(name, ""))
        if self.must_wait():
            taken = tuple(self.pop_inflight())
            return ControlChoice(AWAIT, taken[-1][0], taken, taken[-1][0])
        if self.finished:
            return STEP_DONE
        return None

    def next_worker(self) -> str | None:
        """The CPU task an idle worker takes: the ready one of highest priority (None when
        none is ready)."""
        return self.pop_cpu() if self.ready_cpu else None


@dataclass(frozen=True)
class Lanes:
    """An executor's lanes: names by index (what spans name by their ``lane``) and each
    one's role (``control``, ``worker``, ``serial`` or ``queue``). The device queue's
    lane is the last."""

    names: tuple[str, ...]
    roles: tuple[str, ...]

    @classmethod
    def threaded(cls, cpu_workers: int) -> Lanes:
        """The control thread, ``cpu_workers`` workers and the device queue."""
        workers = tuple(f"cpu-worker-{i}" for i in range(cpu_workers))
        roles = ("control", *["worker"] * cpu_workers, "queue")
        return cls((GPU_LANE_NAME, *workers, QUEUE_LANE_NAME), roles)

    @classmethod
    def serial(cls) -> Lanes:
        """One thread and the device queue."""
        return cls((SERIAL_LANE_NAME, QUEUE_LANE_NAME), ("serial", "queue"))

    @property
    def queue(self) -> int:
        return len(self.names) - 1

    @property
    def cpu_workers(self) -> int:
        return sum(r == "worker" for r in self.roles)


def describe_graph(graph: TaskGraph, data: DataStore | None = None) -> dict[str, Any]:
    """The graph as plain data for a timeline's metadata: each task's affinity, reads,
    writes and explicit predecessors in the order added, the handles swapped after each
    step, and each handle's size (``[nbytes, rows]``; empty without ``data``), so that a
    recorded run can be replayed under another memory mode or machine
    (``taskgraph.replay``)."""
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
        "handles": {}
        if data is None
        else {name: [int(a.nbytes), int(a.shape[0]) if a.ndim else 1] for name, a in data.items()},
    }


def run_info(
    executor: str,
    plan: Plan,
    lanes: Lanes,
    meta: Mapping[str, Any] | None,
    described: dict[str, Any],
    defaults: Mapping[str, Any] | None = None,
    **facts: Any,
) -> RunInfo:
    """What every executor tells ``Observer.on_run_start``: the caller's ``meta``, the
    scheduling graph (tasks and edges, so reports can find critical paths), the lanes'
    roles, the worker count, the graph's description (``meta["graph"]`` when the caller
    gave one), the executor's ``defaults`` for keys the caller did not give (``memory``
    is ``host`` unless either names it) and its own ``facts``, which replace the
    caller's keys of the same name."""
    info = dict(meta or {})
    for key, value in (defaults or {}).items():
        info.setdefault(key, value)
    info["tasks"] = {n: plan.affinity[n].value for n in plan.names}
    info["edges"] = [[u, v] for u, v in plan.dag.edges()]
    info["lane_roles"] = dict(zip(lanes.names, lanes.roles, strict=True))
    info["cpu_workers"] = lanes.cpu_workers
    info.setdefault("graph", described)
    info.setdefault("memory", "host")
    info.update(facts)
    return RunInfo(plan.graph.name, lanes.names, executor, info)


def idle_spans(
    bounds: Mapping[int, tuple[Any, Any]],
    last_step: int | None,
    last_end: Any,
    next_step: int | None,
) -> Iterator[tuple[int, Any, Any, str]]:
    """A worker's idle time as ``(step, start, end, cause)``: from its last task's end
    ``last_end`` in ``last_step`` to that step's end (cause ``step end``), then every whole
    step in ``bounds`` (step -> ``(start, end)``, in the executor's time unit) it had no
    task in, up to ``next_step`` (None: the run's end; cause ``no task``)."""
    if last_step is not None and last_step in bounds:
        end = bounds[last_step][1]
        if end > last_end:
            yield last_step, last_end, end, "step end"
    for step in sorted(bounds):
        if last_step is not None and step <= last_step:
            continue
        if next_step is not None and step >= next_step:
            continue
        start, end = bounds[step]
        yield step, start, end, "no task"


def check_run_args(steps: Any, stop: Any) -> None:
    """Refuse a ``steps`` that is not a non-negative int and a ``stop`` that is not an
    event, naming the value."""
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise GraphError(f"steps must be a non-negative integer, got {steps!r}")
    if stop is not None and not callable(getattr(stop, "is_set", None)):
        raise GraphError(f"stop must be a threading.Event or None, got {stop!r}")
