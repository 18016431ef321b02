"""The :class:`Executor` protocol every executor meets, :class:`TaskContext` (what a task
function sees), and the set-up, device spans and ending that the executors running real
tasks (:class:`~taskgraph.threaded.ThreadedExecutor`,
:class:`~taskgraph.serial.SerialExecutor`) share.

Every executor is built with its resources (workers, device or machine) and one observer
or a sequence of them (:func:`~taskgraph.observer.as_observer`), and runs with one
signature: ``run(graph, data, steps=1, *, meta=None, first_step=0, stop=None)``, which
returns how many steps completed.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

from .errors import GraphError
from .events import profile_times, span_kind
from .graph import TaskGraph
from .memory import DataStore
from .observer import Observer, as_observer
from .scheduler import Lanes, Plan, describe_graph, run_info
from .transfers import inserted_rows


@runtime_checkable
class Executor(Protocol):
    """What the threaded, serial and replay executors share.

    Attributes:
        name: the executor's name in timelines (``threaded``, ``serial``, ``replay``).
        observer: what the run reports to (None: nothing is recorded).
        durations: task -> its last measured duration in s (the next step's priorities).
        steps_done: steps completed over every run of this executor.
    """

    name: str
    observer: Observer | None
    durations: dict[str, float]
    steps_done: int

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
        """Run ``steps`` steps numbered from ``first_step``; return how many completed.

        ``meta`` goes into the timeline's metadata. ``stop`` is read once per step,
        before starting one: once set, no further step starts. Every observer's
        ``on_step_end`` runs on the calling thread after each step; an exception from
        it stops the run at that step boundary and propagates."""
        ...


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


class DeviceExecutor:
    """Set-up, device spans and ending for the executors that run real tasks on an
    optional OpenCL device.

    After construction ``observer`` is the one observer (a sequence given is fanned out)
    and ``spans`` the same observer when it wants spans, else None.
    """

    name = "executor"

    def __init__(self, device: Any = None, observer: Observer | Sequence[Observer] | None = None):
        self.device = device
        self.observer = observer
        self.durations: dict[str, float] = {}
        self.steps_done = 0

    @property
    def observer(self) -> Observer | None:
        """The one observer runs report to (None: nothing is recorded)."""
        return self._observer

    @observer.setter
    def observer(self, observer: Observer | Sequence[Observer] | None) -> None:
        self._observer = as_observer(observer)
        wants = self._observer is not None and self._observer.wants_spans
        self.spans = self._observer if wants else None

    def _lanes(self) -> Lanes:
        raise NotImplementedError

    def run_facts(self) -> dict[str, Any]:
        """The executor's own settings a run record keeps (none by default)."""
        return {}

    def _prepare(
        self, graph: TaskGraph, data: DataStore, meta: Mapping[str, Any] | None
    ) -> tuple[Plan, Lanes]:
        """Validate the graph on ``data``, plan its memory, tell the observer the run
        starts and enter the memory plan; return the scheduling plan and the lanes."""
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
            defaults: dict[str, Any] = {}
            if self.device is not None:
                defaults["device"] = self.device.name
            defaults["memory"] = policy.name if policy is not None else "host"
            if policy is not None:
                defaults["zero_copy"] = policy.zero_copy
            if self.device is not None and hasattr(self.device, "facts"):
                defaults["device_memory"] = self.device.facts()
            # The graph as given (before the memory plan), whatever the caller's meta says.
            facts: dict[str, Any] = {"graph": described, **self.run_facts()}
            if self.device is not None and plan.gpu_tasks and self.observer.wants_device_times:
                # Calibrated again at the run's end (on_clock) to correct the drift.
                facts["clock"] = self.device.calibrate_clock().as_dict()
            if memory_plan is not None:
                facts["inserted"] = inserted_rows(memory_plan.inserted)
            info = run_info(self.name, plan, lanes, meta, described, defaults, **facts)
            self.observer.on_run_start(info)
        self.durations = {}
        if memory_plan is not None:
            assert policy is not None  # a memory plan comes only from a policy
            policy.enter(memory_plan, data)
        return plan, lanes

    def _record_device(self, step: int, name: str, events: list[Any], lane: int) -> float:
        """Record each command's device span; return the device time of the task in s."""
        total = 0
        to_host = self.device.to_host_ns
        observer = self.spans if self.spans is not None and self.spans.wants_device_times else None
        for item in events:
            label, ev = item if isinstance(item, tuple) else ("", item)
            try:
                start, end = profile_times(ev)
            except Exception:  # a user event without profiling information
                continue
            total += end - start
            if observer is not None:
                kind = span_kind(ev)
                if kind is not None:  # a marker does no work of its own: no span
                    observer.on_span(lane, step, name, kind, to_host(start), to_host(end), label)
        return total * 1e-9

    def _finish(self, error: BaseException | None) -> None:
        obs = self.observer
        if obs is None:
            return
        if obs.wants_device_times and self.device is not None and self._plan.gpu_tasks:
            try:
                obs.on_clock(self.device.calibrate_clock().as_dict())
            except Exception:  # a failed device: the run's own outcome is what matters
                pass
        try:
            obs.on_run_end(error)
        except Exception:  # an observer must not hide the run's own outcome
            pass
