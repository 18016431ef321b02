"""What-if replay: run a task graph in simulated time on a described machine.

A recorded run says how long every task took on the machine it ran on. The replay
executor schedules a graph again with exactly the threaded executor's policy (the same
:class:`~taskgraph.scheduler.Plan`, :class:`~taskgraph.scheduler.StepState` and its
decisions, ``next_control`` and ``next_worker``), but instead of running the tasks it
advances a simulated clock by what a cost model says each costs on a :class:`Machine`:
a number of CPU workers, speed factors per device or per task, host cores shared between
the threads (and the device, where the device is the host's own cores), and a link for
copies or zero-copy memory. It reports every span through the
:class:`~taskgraph.observer.Observer` hooks on the threaded executor's lanes
(``gpu-control``, ``cpu-worker-<i>``, ``opencl-queue``), so its output is an ordinary
timeline, marked predicted (``run.predicted`` true once loaded).

The model of one step
---------------------
*Control thread.* It enqueues every ready GPU task (synchronisation tasks first), each
costing its dispatch time on the control thread, and blocks on the device only when a
CPU task needs a GPU result (or nothing else is left). A GPU task's commands may start
on the device ``launch`` seconds after its dispatch starts; a GPU-to-GPU dependency is
released at enqueue (the queue is in order), every other at completion.

*Device.* One in-order queue: commands run one after another, ``command_gap`` apart.
Kernels last their recorded device time divided by ``gpu_speed``; copies ``bytes /
bandwidth + latency`` of the machine's link; maps and unmaps their recorded (or the
machine's) time.

*Workers.* A worker takes the ready CPU task with the longest remaining path to the
step's end (durations of the previous step, ``Task.cost_hint`` before); it runs for the
task's work divided by ``cpu_speed``.

*Host cores.* When ``Machine.host_cores`` is set, the busy threads share them
(processor sharing): with ``D`` host threads busy (a worker's task and a dispatch count
one each, a device command ``device_host_threads``), everything busy progresses at
``min(1, host_cores / D)`` of its speed. This is what PoCL's CPU device does to the
workers on a small machine; a GPU (``device_host_threads = 0``) takes no host core.
A cost model with a ``cpu_slowdown`` curve (``profiles.costmodel.cpu_slowdown``) slows a
CPU task instead by what runs beside it: a kernel taking host cores or not, 0, 1 or 2
other busy CPU tasks (``SimClock``); what the curve lacks falls back to sharing. The curve
describes the cores it was measured on: a model that says where (``slowdown_fitted_on``:
host cores and device host threads) uses it only on a machine with the same two, and
shares the cores by the rule elsewhere (:func:`slowdown_for`).

*Overheads* (:class:`Overheads`): the threads' wake-up latencies, the control thread's
loop, the wait's return, the gaps between device commands and between steps, fitted from
a recording (``profiles.costmodel``) or zero for an ideal machine. They are the
scheduler's own Python code, so they are host work like a task's (a thread busy waking
up shares the cores too), except the device's gaps between commands.

*Waiting for the kernel* (:class:`KernelWaits`): where a device command takes host cores
(``device_host_threads`` > 0), a thread whose wake-up latency has passed while a kernel
runs either shares the cores at once or, for the cost model's fraction of such wake-ups,
is not run until the device's run of kernels ends (the commands queued back to back; the
OS gives the device's threads the cores first), and then after its wake-up latency again.

*The interpreter lock* (``Machine.python_gil``, off by default): when on, the control
thread holds one lock but while it blocks and a worker but while it blocks or runs its
(nogil) kernel, so a worker whose kernel ends while the control thread dispatches waits
for it.

Sizes of copies come from placeholder task functions (:class:`Placeholder`): a graph
rebuilt from a timeline's ``run.structure`` by :func:`plan_replay` carries, for every
inserted copy, the bytes it moves.

A cost model may vary costs from step to step (``step`` in :class:`CostModel`'s calls,
:meth:`CostModel.overheads_for`); priorities follow the previous replayed step.

Units: seconds in the API (``*_s``), µs in machine files (``latency_us``, ``map_us``),
GB/s (10^9 bytes per second) for bandwidths; timelines are in integer ns from the run's
start.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

from ..errors import GraphError, MachineError
from ..graph import TaskGraph
from ..memory import DataStore
from ..observer import Observer, SpanKind, as_observer
from ..scheduler import (
    DISPATCH,
    DONE,
    Lanes,
    Plan,
    StepState,
    check_run_args,
    describe_graph,
    idle_spans,
    run_info,
)
from .clock import BLOCK, GIL, SimClock, delay, work
from .costs import WAKE_KINDS, CostModel, KernelWaits, Overheads, slowdown_for
from .machine import Machine
from .rebuild import Placeholder, task_kind


class ReplayExecutor:
    """Runs a graph in simulated time on ``machine`` with ``costs``; reports to
    ``observer`` as the threaded executor would, on its lanes.

    Args:
        machine: the :class:`Machine`.
        costs: a :class:`CostModel` (``profiles.costmodel.fit_costs`` fits one from a
            timeline; :class:`FixedCosts` takes plain tables).
        observer: an observer, or a sequence of them, that receives every span, with
            times in ns from the run's start.
        cpu_workers: the worker count when ``machine.cpu_workers`` is None.

    Attributes after :meth:`run`: ``step_times_s`` (each step's duration in s),
    ``durations`` (the last step's measured durations, as the threaded executor keeps
    them), ``unmodelled`` (tasks the cost model had no figure for), ``steps_done``,
    ``cpu_slowdown`` (the curve the CPU tasks ran under; empty: sharing).
    """

    name = "replay"

    def __init__(
        self,
        machine: Machine,
        costs: CostModel,
        observer: Observer | Sequence[Observer] | None = None,
        cpu_workers: int | None = None,
    ):
        workers = machine.cpu_workers if machine.cpu_workers is not None else cpu_workers
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise MachineError(
                f"machine {machine.name!r}: cpu_workers must be a positive integer, got {workers!r}"
            )
        self.machine = machine
        self.costs = costs
        self.observer = as_observer(observer)
        self.spans = self.observer if self.observer and self.observer.wants_spans else None
        self.cpu_workers = workers
        self.durations: dict[str, float] = {}
        self.step_times_s: list[float] = []
        self.unmodelled: dict[str, str] = {}
        self.steps_done = 0
        self.cpu_slowdown: dict[str, float] = {}

    def lanes(self) -> tuple[str, ...]:
        """The threaded executor's lane names for this worker count."""
        return Lanes.threaded(self.cpu_workers).names

    # -- set-up ------------------------------------------------------------------------
    def run(
        self,
        graph: TaskGraph,
        data: DataStore | None = None,
        steps: int = 1,
        *,
        meta: Mapping[str, Any] | None = None,
        first_step: int = 0,
        stop: threading.Event | None = None,
    ) -> int:
        """Replay ``steps`` steps of ``graph`` (the graph that runs: a memory plan's
        graph, e.g. from :func:`plan_replay`); return how many steps ran.

        ``data`` is read only for its handles' sizes in the graph's description (no task
        runs). ``meta`` goes into the timeline's metadata (``graph``, ``inserted``,
        ``memory`` and the like, as the caller knows them). ``stop`` is read before each
        step, as the threaded executor does; an exception from an observer's
        ``on_step_end`` ends the replay at that step and propagates."""
        check_run_args(steps, stop)
        if data is not None and not isinstance(data, DataStore):
            raise GraphError(
                f"data must be a DataStore or None, got {type(data).__name__} {data!r} "
                "(steps comes after it: pass steps=...)"
            )
        graph.validate_structure()
        plan = Plan(graph)
        self._plan = plan
        self._graph = graph
        self._kinds = {n: task_kind(graph, n) for n in plan.names}
        maps = [n for n, k in self._kinds.items() if k in ("map", "unmap")]
        if maps and not self.machine.zero_copy:
            raise MachineError(
                f"machine {self.machine.name!r} has no zero-copy memory (zero_copy = false), "
                f"but the graph maps buffers ({', '.join(maps[:3])}, ...): "
                "replay it in copy mode"
            )
        self._ov = self.costs.overheads.scaled(self.machine.cpu_speed)
        waits = getattr(self.costs, "kernel_waits", None)
        self._kernel_waits = waits if isinstance(waits, KernelWaits) else KernelWaits()
        self._link = self.machine.link or self.costs.link
        lanes = Lanes.threaded(self.cpu_workers)
        self._queue_lane = lanes.queue
        if self.observer is not None:
            info = run_info(
                self.name,
                plan,
                lanes,
                meta,
                describe_graph(graph, data),
                predicted=True,
                machine=self.machine.to_dict(),
            )
            self.observer.on_run_start(info)
        try:
            completed = self._simulate(steps, first_step, stop)
        except BaseException as exc:
            if self.observer is not None:
                try:
                    self.observer.on_run_end(exc)
                except Exception:  # an observer must not hide the run's own outcome
                    pass
            raise
        if self.observer is not None:
            self.observer.on_run_end(None)
        return completed

    def _simulate(self, steps: int, first_step: int, stop: threading.Event | None) -> int:
        self.cpu_slowdown = curve = slowdown_for(self.costs, self.machine)
        self._clock = clock = SimClock(
            self.machine.host_cores, gil=self.machine.python_gil, cpu_slowdown=curve
        )
        self._state: StepState | None = None
        self._step_start = 0.0
        self._step_bounds: dict[int, tuple[float, float]] = {}
        self._idle_workers: deque[int] = deque()
        self._control_blocked = False
        self._fifo: deque[tuple] = deque()
        self._device_blocked = False
        self._device_free: float | None = None
        self._device_done: dict[str, float] = {}
        self._device_spans: dict[str, list[tuple[str, str, float, float]]] = {}
        self._awaiting: str | None = None
        self._worker_last: list[tuple[int | None, float]] = [(None, 0.0)] * self.cpu_workers
        self._wake_s = [0.0] * self.cpu_workers
        self._wake_kind = ["worker_start"] * self.cpu_workers
        self._kernel_running = False  # a command taking host cores runs on the device
        self._kernel_waiters: list[Any] = []
        # running sums realising KernelWaits' fractions (0.5: rounded, not floored)
        self._wait_sum = dict.fromkeys(WAKE_KINDS, 0.5)
        self._completed = 0
        self._control_proc = self._control(steps, first_step, stop)
        self._worker_procs = [self._worker(i) for i in range(self.cpu_workers)]
        self._device_proc = self._device()
        for p in self._worker_procs:  # the workers wait for the first step, as threads do
            clock.start(p)
        clock.start(self._device_proc)
        clock.start(self._control_proc)
        clock.run()
        if self.spans is not None:
            for i in range(self.cpu_workers):
                last_step, last_end = self._worker_last[i]
                self._idle_until(i + 1, last_step, last_end, None)
        return self._completed

    # -- costs -------------------------------------------------------------------------
    def _note(self, task: str, why: str) -> None:
        self.unmodelled.setdefault(task, why)

    def _cpu_seconds(self, name: str, step: int) -> float:
        work = self.costs.work_s(name, "cpu", step)
        if work is None:
            work = self._graph[name].cost_hint
            self._note(name, "no recorded compute time: its cost hint")
        return work / self.machine.speed(name, "cpu")

    def _dispatch_seconds(self, name: str, step: int) -> float:
        s = self.costs.dispatch_s(name, self._kinds[name], step)
        if s is None:
            self._note(name, "no recorded dispatch time: 0")
            s = 0.0
        return s / self.machine.cpu_speed

    def _commands(self, name: str, step: int) -> list[tuple[str, str, float, int]]:
        """The task's device commands as ``(label, span kind, seconds, host demand)``."""
        kind = self._kinds[name]
        m = self.machine
        host = m.device_host_threads
        fn = self._graph[name].fn
        nbytes = fn.nbytes if isinstance(fn, Placeholder) else -1
        if kind in ("h2d", "d2h"):
            if nbytes == 0:
                return []
            if nbytes > 0:
                if self._link is None:
                    raise MachineError(
                        f"task {name!r} copies {nbytes} bytes but machine {m.name!r} has no "
                        "link and the cost model fitted none: give the machine a link"
                    )
                return [("", "copy", self._link.transfer_s(nbytes), min(host, 1))]
            recorded = self.costs.commands(name, kind, step)
            if recorded is None:
                raise GraphError(f"copy task {name!r}: no size and no recorded device time")
            return [(lab, k, s, min(host, 1)) for lab, k, s in recorded]
        if kind in ("map", "unmap"):
            if nbytes == 0:
                return []
            if m.map_us is not None:
                return [("", "map", m.map_us * 1e-6, min(host, 1))]
            recorded = self.costs.commands(name, kind, step)
            if recorded is None:
                self._note(name, "no recorded map time: 0")
                recorded = [("", "map", 0.0)]
            return [(lab, k, s, min(host, 1)) for lab, k, s in recorded]
        recorded = self.costs.commands(name, kind, step)
        if recorded is None:
            self._note(name, "no recorded device time: its cost hint")
            recorded = [("", "gpu_kernel", self._graph[name].cost_hint)]
        speed = m.speed(name, "gpu")
        out = []
        for lab, k, s in recorded:
            if k == "gpu_kernel":
                out.append((lab, k, s / speed, host))
            else:
                out.append((lab, k, s, min(host, 1)))
        return out

    # -- lanes ---------------------------------------------------------------------------
    def _emit(self, lane, step, task, kind, start, end, detail="") -> None:
        if self.spans is not None:
            self.spans.on_span(
                lane, step, task, kind, _ns(start), max(_ns(end), _ns(start)), detail
            )

    def _notify_workers(self, count: int, wake_s: float, kind: str = "worker_wake") -> None:
        """Wake up to ``count`` idle workers, longest idle first; each is ready to run
        ``wake_s`` later (a wake-up of ``kind``, :data:`WAKE_KINDS`), then looks for a
        task."""
        for _ in range(min(count, len(self._idle_workers))):
            i = self._idle_workers.popleft()
            self._wake_s[i] = wake_s
            self._wake_kind[i] = kind
            self._clock.wake(self._worker_procs[i])

    def _kernel_wait(self, kind: str, proc: Any, latency_s: float):
        """A thread ready to run after a wake-up of ``kind``: while a kernel holds host
        cores, the cost model's fraction of such wake-ups (:class:`KernelWaits`, realised
        by a running sum) wait until the device's run of kernels ends, then ``latency_s``
        more (the wake-up latency again)."""
        if not self._kernel_running:
            return
        fraction = self._kernel_waits.of(kind)
        if fraction <= 0.0:
            return
        self._wait_sum[kind] += fraction
        if self._wait_sum[kind] < 1.0:
            return
        self._wait_sum[kind] -= 1.0
        self._kernel_waiters.append(proc)
        yield BLOCK
        yield delay(latency_s)

    def _notify_control(self) -> None:
        if self._control_blocked:
            self._control_blocked = False
            self._clock.wake(self._control_proc)

    def _step_overheads(self, step: int) -> Overheads:
        return self.costs.overheads_for(step).scaled(self.machine.cpu_speed)

    def _control(self, steps: int, first_step: int, stop: threading.Event | None):
        plan, clock = self._plan, self._clock
        yield GIL  # the calling thread runs Python: it holds the lock but to block
        for step in range(first_step, first_step + steps):
            if stop is not None and stop.is_set():
                break
            priority = plan.priorities(self.durations)
            if step > first_step:
                yield work(self._ov.step_gap_s, 1)
            self._ov = ov = self._step_overheads(step)
            step_start = clock.now
            self._state = state = StepState(plan, step, priority)
            self._step_start = step_start
            self._notify_workers(len(self._idle_workers), ov.worker_start_s, "worker_start")
            measured: dict[str, float] = {}
            yield work(ov.control_start_s, 1)
            idle_from = None
            while True:
                choice = state.next_control()
                if choice is None:
                    if idle_from is None:
                        idle_from = clock.now
                    self._control_blocked = True
                    clock.release_gil(self._control_proc)
                    yield BLOCK
                    yield delay(ov.control_wake_s)
                    yield from self._kernel_wait(
                        "control_wake", self._control_proc, ov.control_wake_s
                    )
                    yield GIL
                    continue
                if choice.action is DONE:
                    break
                if idle_from is not None:
                    self._emit(
                        0, step, choice.task, SpanKind.IDLE, idle_from, clock.now, choice.cause
                    )
                    idle_from = None
                if choice.action is DISPATCH:
                    yield from self._dispatch(state, choice.task, measured)
                else:
                    yield from self._await(state, choice.taken, measured)
                yield work(ov.control_gap_s, 1)
            step_end = clock.now
            self._step_bounds[step] = (step_start, step_end)
            self.step_times_s.append(step_end - step_start)
            self.durations.update(measured)
            self.steps_done += 1
            self._completed += 1
            if self.observer is not None:
                self.observer.on_step_end(step, _ns(step_start), _ns(step_end))
        self._state = None
        clock.release_gil(self._control_proc)

    def _dispatch(self, state: StepState, name: str, measured: dict[str, float]):
        clock, step = self._clock, state.step
        t0 = clock.now
        commands = self._commands(name, step)
        launch = self.costs.launch_s(name) if commands else None
        if launch is not None:
            # the enqueue call submits the commands before it returns: with a figure of
            # its own the device may start them while the dispatch is still running
            self._queue_commands(name, commands, t0 + max(0.0, launch / self.machine.cpu_speed))
        yield work(self._dispatch_seconds(name, step), 1)
        t1 = clock.now
        self._emit(0, step, name, SpanKind.DISPATCH, t0, t1)
        measured[name] = t1 - t0
        if commands and launch is None:
            self._queue_commands(name, commands, max(t0, t1 + self._ov.launch_s))
        woken = state.enqueued(name, commands)
        if woken:
            self._notify_workers(woken, self._ov.worker_wake_s)

    def _queue_commands(self, name: str, commands: list, ready: float) -> None:
        """Put ``name``'s commands on the device's queue, none to start before ``ready``."""
        self._device_done.pop(name, None)
        self._device_spans[name] = []
        last = len(commands) - 1
        for i, (label, kind, seconds, demand) in enumerate(commands):
            self._fifo.append((name, label, kind, seconds, demand, ready, i == last))
        if self._device_blocked:
            self._device_blocked = False
            self._clock.wake(self._device_proc)

    def _await(self, state: StepState, taken, measured: dict[str, float]):
        clock, step = self._clock, state.step
        last = taken[-1][0]
        t0 = clock.now
        clock.release_gil(self._control_proc)  # a blocking call lets the lock go
        if last in self._device_done:
            yield GIL
            yield work(self._ov.wait_done_s, 1)
        else:
            self._awaiting = last
            yield BLOCK  # until the device finishes `last`
            yield delay(self._ov.wait_blocked_s)
            yield from self._kernel_wait(
                "wait_blocked", self._control_proc, self._ov.wait_blocked_s
            )
            yield GIL
        t1 = clock.now
        covered = ",".join(task for task, _ in taken)
        self._emit(0, step, last, SpanKind.WAIT, t0, t1, covered)
        count = 0
        for task, _ in taken:
            spans = self._device_spans.pop(task, [])
            for label, kind, start, end in spans:
                self._emit(self._queue_lane, step, task, SpanKind(kind), start, end, label)
            device_s = sum(end - start for _, _, start, end in spans)
            if device_s:
                measured[task] = device_s
            count += len(spans)
        if count and self._ov.record_per_command_s:
            yield work(self._ov.record_per_command_s * count, 1)
        woken = sum(state.completed(task) for task, _ in taken)
        if woken:
            self._notify_workers(woken, self._ov.worker_wake_s)

    def _device(self):
        clock = self._clock
        while True:
            if not self._fifo:
                self._device_blocked = True
                yield BLOCK
                continue
            task, label, kind, seconds, demand, ready, last = self._fifo.popleft()
            start = max(clock.now, ready)
            if self._device_free is not None:
                start = max(start, self._device_free + self._ov.command_gap_s)
            if start > clock.now:
                yield delay(start - clock.now)
            t0 = clock.now
            holds_cores = kind == "gpu_kernel" and demand > 0
            self._kernel_running = holds_cores
            yield work(seconds, demand, "kernel" if holds_cores else "")
            self._kernel_running = False
            if holds_cores and self._kernel_waiters and not self._kernel_follows(t0):
                for proc in self._kernel_waiters:  # the run of kernels ends: the cores free
                    clock.wake(proc)
                self._kernel_waiters.clear()
            t1 = clock.now
            self._device_spans.setdefault(task, []).append((label, kind, t0, t1))
            self._device_free = t1
            if last:
                self._device_done[task] = t1
                if self._awaiting == task:
                    self._awaiting = None
                    clock.wake(self._control_proc)

    def _kernel_follows(self, now: float) -> bool:
        """Whether the next queued command is a kernel taking host cores that starts at
        once (the run of kernels goes on)."""
        if not self._fifo:
            return False
        _, _, kind, _, demand, ready, _ = self._fifo[0]
        return kind == "gpu_kernel" and demand > 0 and ready <= self._clock.now

    def _worker(self, index: int):
        clock = self._clock
        lane = index + 1
        last_step: int | None = None
        last_end = 0.0
        idle_from = None
        while True:
            state = self._state
            name = state.next_worker() if state is not None else None
            if name is None:
                if idle_from is None:
                    idle_from = clock.now
                self._idle_workers.append(index)
                clock.release_gil(self._worker_procs[index])
                yield BLOCK
                yield delay(self._wake_s[index])
                yield from self._kernel_wait(
                    self._wake_kind[index], self._worker_procs[index], self._wake_s[index]
                )
                yield GIL
                continue
            assert state is not None  # a task was taken
            t0 = clock.now
            step_start = self._step_start
            if state.step != last_step:
                if self.spans is not None:
                    self._idle_until(lane, last_step, last_end, state.step)
                idle_from, last_end = step_start, step_start
            if idle_from is not None:
                cause = state.released_by.get(name, "")
                self._emit(
                    lane, state.step, name, SpanKind.IDLE, max(last_end, step_start), t0, cause
                )
            last_step = state.step
            clock.release_gil(self._worker_procs[index])  # the kernel is nogil
            yield work(self._cpu_seconds(name, state.step), 1, "cpu")
            yield GIL  # back in Python to return from the kernel
            t1 = last_end = clock.now
            self._worker_last[index] = (last_step, last_end)
            self._emit(lane, state.step, name, SpanKind.CPU, t0, t1)
            self.durations[name] = t1 - t0
            woken = state.completed(name)
            if woken:
                self._notify_workers(woken, self._ov.worker_wake_s)
            if state.control_ready():
                self._notify_control()
            idle_from = None
            yield work(self._ov.worker_gap_s, 1)

    def _idle_until(self, lane: int, last_step, last_end: float, next_step) -> None:
        """A worker's idle time (:func:`~taskgraph.scheduler.idle_spans`), as
        ``ThreadedExecutor`` records it."""
        for step, start, end, cause in idle_spans(
            self._step_bounds, last_step, last_end, next_step
        ):
            self._emit(lane, step, "", SpanKind.IDLE, start, end, cause)


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))
