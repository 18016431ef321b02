"""What-if replay: run a task graph in simulated time on a described machine.

A recorded run says how long every task took on the machine it ran on. The replay
executor schedules a graph again with exactly the threaded executor's policy (the same
:class:`~taskgraph.scheduler.Plan` and :class:`~taskgraph.scheduler.StepState`), but
instead of running the tasks it advances a simulated clock by what a cost model says
each costs on a :class:`Machine`: a number of CPU workers, speed factors per device or
per task, host cores shared between the threads (and the device, where the device is
the host's own cores), and a link for copies or zero-copy memory. It reports every span
through the :class:`~taskgraph.observer.Observer` hooks on the threaded executor's lanes
(``gpu-control``, ``cpu-worker-<i>``, ``opencl-queue``), so its output is an ordinary
timeline, marked ``meta["predicted"] = True``.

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

*Overheads* (:class:`Overheads`): the threads' wake-up latencies, the control thread's
loop, the wait's return, the gaps between device commands and between steps, fitted from
a recording (``profiles.costmodel``) or zero for an ideal machine. They are the
scheduler's own Python code, so they are host work like a task's (a thread busy waking
up shares the cores too), except the device's gaps between commands.

*The interpreter lock* (``Machine.python_gil``, off by default): when on, the control
thread holds one lock but while it blocks and a worker but while it blocks or runs its
(nogil) kernel, so a worker whose kernel ends while the control thread dispatches waits
for it.

Sizes of copies come from placeholder task functions (:class:`Placeholder`): a graph
rebuilt from a timeline's ``meta["graph"]`` by :func:`plan_replay` carries, for every
inserted copy, the bytes it moves.

A cost model may vary costs from step to step (``step`` in :class:`CostModel`'s calls,
:meth:`CostModel.overheads_for`); priorities follow the previous replayed step.

Units: seconds in the API (``*_s``), µs in machine files (``latency_us``, ``map_us``),
GB/s (10^9 bytes per second) for bandwidths; timelines are in integer ns from the run's
start.
"""

from __future__ import annotations

import heapq
import json
import math
import re
import sys
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields
from fractions import Fraction
from pathlib import Path
from typing import Any, Protocol, TypeGuard, cast, runtime_checkable

from .errors import GraphError, MachineError
from .graph import TaskGraph
from .observer import Observer, RunInfo, SpanKind
from .scheduler import GPU_LANE_NAME, QUEUE_LANE_NAME, Plan, StepState
from .task import Affinity, HandleRef
from .transfers import MemoryPlan, SyncTask, plan_copies, plan_maps, row_range

#: Task kinds the replay distinguishes: CPU work, a kernel launch, and the memory plan's
#: synchronisation tasks.
TASK_KINDS = ("cpu", "kernel", "map", "unmap", "h2d", "d2h")
SYNC_KINDS = ("map", "unmap", "h2d", "d2h")
#: ``svm`` is zero-copy memory without maps (``SVMPolicy``); ``shared`` maps it, and so
#: does ``mapped`` (``SharedPolicy``'s name since issue 14; older timelines say shared).
MEMORY_MODES = ("shared", "mapped", "svm", "copy", "host")
ZERO_COPY_MODES = ("shared", "mapped", "svm")


# -- the machine ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Link:
    """A host/device link: a copy of ``n`` bytes lasts ``latency_us * 1e-6 + n /
    (bandwidth_gb_s * 1e9)`` seconds."""

    bandwidth_gb_s: float  #: GB/s (10^9 bytes per second)
    latency_us: float = 0.0  #: µs per copy command

    def transfer_s(self, nbytes: int) -> float:
        """Seconds to move ``nbytes`` bytes."""
        return self.latency_us * 1e-6 + nbytes / (self.bandwidth_gb_s * 1e9)


@dataclass(frozen=True)
class Machine:
    """The machine a graph is replayed on.

    Speed factors are relative to the machine the costs were recorded on: 2.0 runs twice
    as fast, 0.5 takes twice as long.

    Attributes:
        name: a short name (shown in reports).
        cpu_workers: CPU worker threads; None: as many as the recording had.
        host_cores: host cores that the workers, the control thread and (when
            ``device_host_threads`` > 0) the device share; None: every thread has a core.
        device_host_threads: host cores a device command occupies while it runs (PoCL's
            CPU device: its thread cap); 0 for a device with its own processors.
        cpu_speed: speed of host work: CPU tasks, dispatches, scheduling overheads.
        gpu_speed: speed of the device's kernels.
        task_speed: per task name or family (the name without ``[i]``), a speed factor
            that replaces ``cpu_speed`` (CPU tasks) or ``gpu_speed`` (GPU kernels).
        zero_copy: the device works on host memory in place, so shared mode is possible
            (an APU, or PoCL's CPU device); False for a discrete GPU.
        link: the copy link (copy mode); None: as fitted from the recording.
        map_us: device time of one map or unmap command in µs; None: as recorded.
        python_gil: model the interpreter lock the threads share (hetsim on CPython)
            explicitly: the control thread holds it except while it blocks, a worker
            except while it blocks or runs a nogil kernel, so a worker whose kernel ends
            while the control thread dispatches waits for it. Off by default: fitted
            overheads already contain the lock's typical waits, and on the 2-core
            development machine turning it on predicted small scenes 10-25% slow.
        description: what the machine is, in words.
        source: where the figures come from.
    """

    name: str = "custom"
    cpu_workers: int | None = None
    host_cores: int | None = None
    device_host_threads: int = 0
    cpu_speed: float = 1.0
    gpu_speed: float = 1.0
    task_speed: Mapping[str, float] = field(default_factory=dict)
    zero_copy: bool = True
    link: Link | None = None
    map_us: float | None = None
    python_gil: bool = False
    description: str = ""
    source: str = ""

    def speed(self, task: str, affinity: str) -> float:
        """The speed factor of ``task``'s work (``affinity`` "cpu" or "gpu")."""
        for key in (task, task_family(task)):
            if key in self.task_speed:
                return float(self.task_speed[key])
        return self.cpu_speed if affinity == "cpu" else self.gpu_speed

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON-serialisable) that :meth:`from_dict` reads back."""
        out = asdict(self)
        out["task_speed"] = dict(self.task_speed)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "machine") -> Machine:
        """A machine from plain data (a parsed JSON or TOML file); unknown fields and bad
        values raise :class:`MachineError` naming the field and the value."""
        if not isinstance(data, Mapping):
            raise MachineError(f"{where}: expected a table of fields, got {data!r}")
        known = [f.name for f in fields(cls)]
        for key in data:
            if key not in known:
                raise MachineError(
                    f"{where}: unknown field {key!r} (fields are {', '.join(known)})"
                )
        values: dict[str, Any] = {}
        for key, value in data.items():
            values[key] = _check_field(where, key, value)
        return cls(**values)

    @classmethod
    def load(cls, path: str | Path) -> Machine:
        """A machine from a ``.json`` or ``.toml`` file."""
        path = Path(path)
        if not path.exists():
            raise MachineError(f"machine file {str(path)!r} does not exist")
        text = path.read_text()
        if path.suffix == ".json":
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                raise MachineError(f"{path}: not valid JSON ({exc})") from None
        elif path.suffix == ".toml":
            if sys.version_info >= (3, 11):
                import tomllib
            else:  # Python 3.10
                import tomli as tomllib
            try:
                data = tomllib.loads(text)
            except tomllib.TOMLDecodeError as exc:
                raise MachineError(f"{path}: not valid TOML ({exc})") from None
        else:
            raise MachineError(f"machine file {str(path)!r}: expected a .json or .toml file")
        return cls.from_dict(data, where=str(path))


def _check_field(where: str, key: str, value: Any) -> Any:
    def fail(expected: str) -> MachineError:
        return MachineError(f"{where}: field {key!r} must be {expected}, got {value!r}")

    def number(v: Any, minimum: float, strict: bool) -> TypeGuard[float]:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return False
        return v > minimum if strict else v >= minimum

    if key in ("name", "description", "source"):
        if not isinstance(value, str):
            raise fail("a string")
        return value
    if key in ("cpu_workers", "host_cores"):
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise fail("a positive integer (or absent)")
        return value
    if key == "device_host_threads":
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise fail("a non-negative integer")
        return value
    if key in ("cpu_speed", "gpu_speed"):
        if not number(value, 0.0, strict=True):
            raise fail("a positive number")
        return float(value)
    if key == "task_speed":
        if not isinstance(value, Mapping):
            raise fail("a table of task name -> positive number")
        for task, v in value.items():
            if not number(v, 0.0, strict=True):
                raise MachineError(
                    f"{where}: field 'task_speed' entry {task!r} must be a positive number, "
                    f"got {v!r}"
                )
        return {str(k): float(v) for k, v in value.items()}
    if key in ("zero_copy", "python_gil"):
        if not isinstance(value, bool):
            raise fail("true or false")
        return value
    if key == "link":
        if value is None:
            return None
        if not isinstance(value, Mapping):
            raise fail("a table with bandwidth_gb_s and latency_us")
        for k in value:
            if k not in ("bandwidth_gb_s", "latency_us"):
                raise MachineError(
                    f"{where}: field 'link' has unknown entry {k!r} "
                    "(entries are bandwidth_gb_s, latency_us)"
                )
        bw = value.get("bandwidth_gb_s")
        if not number(bw, 0.0, strict=True):
            raise MachineError(
                f"{where}: field 'link.bandwidth_gb_s' must be a positive number (GB/s), got {bw!r}"
            )
        lat = value.get("latency_us", 0.0)
        if not number(lat, 0.0, strict=False):
            raise MachineError(
                f"{where}: field 'link.latency_us' must be a non-negative number (µs), got {lat!r}"
            )
        return Link(float(bw), float(lat))
    if key == "map_us":
        if value is None:
            return None
        if not number(value, 0.0, strict=False):
            raise fail("a non-negative number (µs) or absent")
        return float(value)
    raise MachineError(f"{where}: unknown field {key!r}")  # pragma: no cover


# -- what the executor asks of a cost model ------------------------------------------------
@dataclass(frozen=True)
class Overheads:
    """Scheduling costs of the threads and the queue, in seconds at the recorded speed
    (they scale with ``Machine.cpu_speed``). All but ``command_gap_s`` and ``launch_s``
    are host work on their thread. All zero: an ideal machine.

    Attributes:
        control_start_s: a step's start to the control thread's first action.
        control_gap_s: between two consecutive actions of the control thread.
        control_wake_s: a worker's completion to the idle control thread's next action.
        worker_start_s: a step's start to a worker's first task (ready at the start).
        worker_gap_s: a task's end to the same worker's next task, when one is ready.
        worker_wake_s: a task's release to an idle worker's start of it.
        wait_blocked_s: the device finishing what the control thread waits on, to the
            wait's return.
        wait_done_s: a wait on commands that were complete already.
        record_per_command_s: control-thread work per device command after a wait
            (reading its profiling times), before the waited tasks complete.
        command_gap_s: between two consecutive commands on the device queue.
        launch_s: a GPU task's dispatch end to its first command's earliest start, for
            tasks without a figure of their own (:meth:`CostModel.launch_s`).
        step_gap_s: a step's end to the next step's start.
    """

    control_start_s: float = 0.0
    control_gap_s: float = 0.0
    control_wake_s: float = 0.0
    worker_start_s: float = 0.0
    worker_gap_s: float = 0.0
    worker_wake_s: float = 0.0
    wait_blocked_s: float = 0.0
    wait_done_s: float = 0.0
    record_per_command_s: float = 0.0
    command_gap_s: float = 0.0
    launch_s: float = 0.0
    step_gap_s: float = 0.0

    def scaled(self, speed: float) -> Overheads:
        """Every figure divided by ``speed``."""
        return Overheads(**{f.name: getattr(self, f.name) / speed for f in fields(self)})


#: A device command: ``(label, kind, seconds)`` with kind ``gpu_kernel``, ``copy`` or ``map``.
Command = tuple[str, str, float]


@runtime_checkable
class CostModel(Protocol):
    """What :class:`ReplayExecutor` asks about each task; seconds at the recorded speed.

    ``kind`` is one of :data:`TASK_KINDS`; ``step`` lets a model vary costs from step to
    step. A method returns None when the model has no figure for the task; the executor
    then falls back (``Task.cost_hint`` for work, the link for copies) and lists the task
    in ``meta["replay"]["unmodelled"]``.
    """

    overheads: Overheads
    link: Link | None

    def work_s(self, task: str, kind: str, step: int) -> float | None:
        """A CPU task's compute time."""

    def dispatch_s(self, task: str, kind: str, step: int) -> float | None:
        """A GPU task's enqueue time on the control thread."""

    def commands(self, task: str, kind: str, step: int) -> list[Command] | None:
        """A GPU task's device commands, in queue order."""

    def launch_s(self, task: str) -> float | None:
        """Its dispatch start to its first command's earliest start on the device."""

    def overheads_for(self, step: int) -> Overheads:
        """The overheads of ``step`` (a model may vary them by step; else
        :attr:`overheads`)."""


@dataclass
class FixedCosts:
    """A cost model from plain tables, in seconds: for graphs built by hand and tests.

    Attributes:
        cpu: CPU task -> compute time.
        dispatch: GPU task -> dispatch time (default ``default_dispatch_s``).
        device: GPU task -> device time (one ``gpu_kernel`` command, or a map command for
            map/unmap tasks), or its commands as ``(label, kind, seconds)``.
        launch: GPU task -> dispatch start to first command start (default: none).
        overheads, link: as :class:`CostModel`.
    """

    cpu: Mapping[str, float] = field(default_factory=dict)
    dispatch: Mapping[str, float] = field(default_factory=dict)
    device: Mapping[str, float | list[Command]] = field(default_factory=dict)
    launch: Mapping[str, float] = field(default_factory=dict)
    overheads: Overheads = field(default_factory=Overheads)
    link: Link | None = None
    default_dispatch_s: float = 0.0

    def work_s(self, task: str, kind: str, step: int) -> float | None:
        return self.cpu.get(task)

    def dispatch_s(self, task: str, kind: str, step: int) -> float | None:
        return self.dispatch.get(task, self.default_dispatch_s)

    def commands(self, task: str, kind: str, step: int) -> list[Command] | None:
        d = self.device.get(task)
        if d is None:
            return None
        if isinstance(d, (int, float)):
            return [("", "map" if kind in ("map", "unmap") else "gpu_kernel", float(d))]
        return [cast(Command, tuple(c)) for c in d]  # JSON gives lists

    def launch_s(self, task: str) -> float | None:
        return self.launch.get(task)

    def overheads_for(self, step: int) -> Overheads:
        return self.overheads


# -- graphs rebuilt from a timeline ----------------------------------------------------------
_FAMILY = re.compile(r"^(?P<base>.*?)(\[[^\[\]]*\])?(#\d+)?$")


def task_family(name: str) -> str:
    """A task's family: its name without a part suffix ``[i]`` or a ``#n`` uniquifier
    (``collide_ls[2]`` -> ``collide_ls``, ``d2h:force[0/2]`` -> ``d2h:force``)."""
    m = _FAMILY.match(name)
    return m["base"] if m and m["base"] else name


@dataclass(frozen=True)
class Placeholder:
    """Stands in for a task's function in a replayed graph; calling it raises.

    ``kind`` is ``task`` for an original task, or the memory plan's ``h2d``, ``d2h``,
    ``map``, ``unmap``; ``handle`` the handle (or part label) it moves or maps and
    ``nbytes`` how many bytes (-1: unknown).
    """

    kind: str = "task"
    handle: str = ""
    nbytes: int = -1

    def __call__(self, ctx: Any) -> Any:
        raise GraphError("a replayed graph's tasks are placeholders; they cannot run")


def handle_bytes(handles: Mapping[str, Any], base: str, lo: Fraction, hi: Fraction) -> int:
    """Bytes of rows ``[lo, hi)`` (fractions of the first axis) of handle ``base``, where
    ``handles[base]`` is ``[nbytes, rows]`` (``meta["graph"]["handles"]``): the split
    the copy policy uses (``transfers.row_range``)."""
    if base not in handles:
        raise GraphError(f"handle {base!r} has no recorded size (meta['graph']['handles'])")
    nbytes, rows = (int(v) for v in handles[base])
    a, b = row_range(rows, lo, hi)
    return (b - a) * (nbytes // max(rows, 1))


_RANGE = re.compile(r"^(?P<base>[^\[\]]+)\[(?P<a>\d+):(?P<b>\d+)/(?P<n>\d+)\]$")


def label_bytes(label: str, handles: Mapping[str, Any]) -> int:
    """Bytes of a transfer's handle label: ``x``, a part ``x[i/n]`` or a range of parts
    ``x[a:b/n]`` (``transfers.interval_label``)."""
    m = _RANGE.match(label)
    if m:
        n = int(m["n"])
        return handle_bytes(handles, m["base"], Fraction(int(m["a"]), n), Fraction(int(m["b"]), n))
    ref = HandleRef.parse(label)
    return handle_bytes(handles, ref.base, ref.lo, ref.hi)


def graph_from_description(
    description: Mapping[str, Any], hints: Mapping[str, float] | None = None
) -> TaskGraph:
    """The original graph of a timeline's ``meta["graph"]`` (tasks in add order, their
    affinity, reads, writes and explicit predecessors), with :class:`Placeholder`
    functions; ``hints`` gives cost hints in seconds (default 1e-4 each)."""
    try:
        tasks = description["tasks"]
    except (KeyError, TypeError):
        raise GraphError("graph description has no 'tasks' list (meta['graph'])") from None
    graph = TaskGraph(str(description.get("name", "graph")))
    for a, b in description.get("swaps", ()):
        graph.swap_after_step(a, b)
    hints = hints or {}
    for t in tasks:
        graph.add_task(
            t["name"],
            Placeholder(),
            t["affinity"],
            reads=t.get("reads", ()),
            writes=t.get("writes", ()),
            after=t.get("after", ()),
            cost_hint=float(hints.get(t["name"], 1e-4)),
        )
    return graph


def plan_replay(
    description: Mapping[str, Any], memory: str, hints: Mapping[str, float] | None = None
) -> MemoryPlan:
    """The graph of ``description`` (a timeline's ``meta["graph"]``) as it runs under
    ``memory`` (``shared``, ``svm``, ``copy`` or ``host``): planned by ``transfers.plan_maps``
    or ``plan_copies`` exactly as the memory policies plan it (``svm`` and ``host`` insert
    nothing), each inserted task's
    :class:`Placeholder` carrying the bytes it maps or moves."""
    if memory not in MEMORY_MODES:
        raise GraphError(f"memory mode must be one of {', '.join(MEMORY_MODES)}, got {memory!r}")
    graph = graph_from_description(description, hints)
    handles = description.get("handles") or {}
    initial = set(handles) if handles else graph.handles()
    if memory == "copy":

        def make_copy(kind: str, base: str, lo: Fraction, hi: Fraction) -> Placeholder:
            return Placeholder(kind, base, handle_bytes(handles, base, lo, hi) if handles else -1)

        plan = plan_copies(graph, initial, make_copy)
    elif memory in ("shared", "mapped"):

        def size(base: str) -> int:
            return int(handles[base][0]) if base in handles else -1

        plan = plan_maps(
            graph,
            initial,
            lambda base, writable: Placeholder("map", base, size(base)),
            lambda base: Placeholder("unmap", base, size(base)),
        )
    else:
        plan = MemoryPlan(graph, [], initial)
    plan.graph.validate(initial=plan.initial)
    return plan


def task_kind(graph: TaskGraph, name: str) -> str:
    """The kind (:data:`TASK_KINDS`) of task ``name``: ``cpu`` for a CPU task; for a GPU
    task its placeholder's or its name's sync kind (``map:x`` -> ``map``), else
    ``kernel``."""
    task = graph[name]
    if task.affinity is Affinity.CPU:
        return "cpu"
    fn = task.fn
    if isinstance(fn, Placeholder) and fn.kind in SYNC_KINDS:
        return fn.kind
    if task.meta.get("sync"):
        prefix = name.split(":", 1)[0]
        if prefix in SYNC_KINDS:
            return prefix
    return "kernel"


# -- the simulated clock ----------------------------------------------------------------------
_BLOCK = ("block",)
_GIL = ("gil",)


def _delay(seconds: float) -> tuple:
    return ("delay", max(0.0, seconds), 0)


def _work(seconds: float, demand: int) -> tuple:
    return ("work", max(0.0, seconds), demand)


class _Clock:
    """A discrete-event clock with processor sharing.

    Processes are generators that yield ``_delay(s)`` (pass time), ``_work(s, demand)``
    (``s`` seconds of work at full speed on ``demand`` host threads), ``_BLOCK`` (wait
    until some process calls :meth:`wake`) or ``_GIL`` (take the interpreter lock,
    waiting in line while another process holds it; :meth:`release_gil` gives it to the
    longest waiter). While ``D`` host threads of work are active, each progresses at
    ``min(1, host_cores / D)``; work with demand 0 at full speed. With ``gil`` False the
    lock is always free.
    """

    EPS = 1e-13  # s: work left below this is done

    def __init__(self, host_cores: int | None, gil: bool = False):
        self.now = 0.0
        self.host_cores = host_cores
        self.gil = gil
        self.gil_holder: Any = None
        self._gil_waiters: deque[Any] = deque()
        self._timers: list[tuple[float, int, Any]] = []
        self._jobs: list[list[Any]] = []  # [remaining s, demand, process, seq]
        self._seq = 0

    def release_gil(self, proc: Any) -> None:
        """``proc`` lets go of the interpreter lock (a blocking call, a nogil kernel)."""
        if not self.gil or self.gil_holder is not proc:
            return
        self.gil_holder = None
        if self._gil_waiters:
            self.gil_holder = self._gil_waiters.popleft()
            self._push(self.now, self.gil_holder)

    def _push(self, t: float, proc: Any) -> None:
        self._seq += 1
        heapq.heappush(self._timers, (t, self._seq, proc))

    def start(self, proc: Any) -> None:
        self._push(self.now, proc)

    def wake(self, proc: Any, delay: float = 0.0) -> None:
        self._push(self.now + max(0.0, delay), proc)

    def _resume(self, proc: Any) -> None:
        try:
            request = next(proc)
        except StopIteration:
            return
        if request is _BLOCK:
            return
        if request is _GIL:
            if not self.gil or self.gil_holder is None or self.gil_holder is proc:
                self.gil_holder = proc if self.gil else None
                self._push(self.now, proc)
            else:
                self._gil_waiters.append(proc)
            return
        what, seconds, demand = request
        if what == "work" and demand > 0 and self.host_cores is not None and seconds > 0:
            self._seq += 1
            self._jobs.append([seconds, demand, proc, self._seq])
        else:
            self._push(self.now + seconds, proc)

    def _rate(self) -> float:
        demand = sum(j[1] for j in self._jobs)
        return min(1.0, self.host_cores / demand) if demand else 1.0

    def run(self) -> None:
        while self._timers or self._jobs:
            rate = self._rate() if self._jobs else 1.0
            t_job = min((j[0] / rate for j in self._jobs), default=math.inf) + self.now
            t_timer = self._timers[0][0] if self._timers else math.inf
            t_next = min(t_job, t_timer)
            if self._jobs:
                dt = t_next - self.now
                for j in self._jobs:
                    j[0] -= dt * rate
                done = [j for j in self._jobs if j[0] <= self.EPS]
                if done:
                    self._jobs = [j for j in self._jobs if j[0] > self.EPS]
                    for j in sorted(done, key=lambda j: j[3]):
                        self._push(t_next, j[2])
            self.now = t_next
            while self._timers and self._timers[0][0] <= self.now:
                _, _, proc = heapq.heappop(self._timers)
                self._resume(proc)


# -- the executor ---------------------------------------------------------------------------
class ReplayExecutor:
    """Runs a graph in simulated time on ``machine`` with ``costs``; reports to
    ``observer`` as the threaded executor would, on its lanes.

    Args:
        machine: the :class:`Machine`.
        costs: a :class:`CostModel` (``profiles.costmodel.fit_costs`` fits one from a
            timeline; :class:`FixedCosts` takes plain tables).
        observer: receives every span, with times in ns from the run's start.
        cpu_workers: the worker count when ``machine.cpu_workers`` is None.

    Attributes after :meth:`run`: ``step_times_s`` (each step's duration in s),
    ``durations`` (the last step's measured durations, as the threaded executor keeps
    them), ``unmodelled`` (tasks the cost model had no figure for), ``steps_done``.
    """

    name = "replay"

    def __init__(
        self,
        machine: Machine,
        costs: CostModel,
        observer: Observer | None = None,
        cpu_workers: int | None = None,
    ):
        workers = machine.cpu_workers if machine.cpu_workers is not None else cpu_workers
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise MachineError(
                f"machine {machine.name!r}: cpu_workers must be a positive integer, got {workers!r}"
            )
        self.machine = machine
        self.costs = costs
        self.observer = observer
        self.cpu_workers = workers
        self.durations: dict[str, float] = {}
        self.step_times_s: list[float] = []
        self.unmodelled: dict[str, str] = {}
        self.steps_done = 0

    def lanes(self) -> tuple[str, ...]:
        workers = tuple(f"cpu-worker-{i}" for i in range(self.cpu_workers))
        return (GPU_LANE_NAME, *workers, QUEUE_LANE_NAME)

    def _lane_roles(self) -> tuple[str, ...]:
        return ("control", *["worker"] * self.cpu_workers, "queue")

    # -- set-up ------------------------------------------------------------------------
    def run(
        self,
        graph: TaskGraph,
        steps: int = 1,
        meta: Mapping[str, Any] | None = None,
        first_step: int = 0,
    ) -> None:
        """Replay ``steps`` steps of ``graph`` (the graph that runs: a memory plan's
        graph, e.g. from :func:`plan_replay`). ``meta`` goes into the timeline's metadata
        (``graph``, ``inserted``, ``memory`` and the like, as the caller knows them)."""
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise GraphError(f"steps must be a non-negative integer, got {steps!r}")
        graph.validate_structure()
        plan = Plan(graph)
        self._plan = plan
        self._graph = graph
        self._kinds = {n: task_kind(graph, n) for n in plan.names}
        maps = [n for n, k in self._kinds.items() if k in ("map", "unmap")]
        if maps and not self.machine.zero_copy:
            raise MachineError(
                f"machine {self.machine.name!r} has no zero-copy memory (zero_copy = false), "
                f"but the graph maps shared buffers ({', '.join(maps[:3])}, ...): "
                "replay it in copy mode"
            )
        self._ov = self.costs.overheads.scaled(self.machine.cpu_speed)
        self._link = self.machine.link or self.costs.link
        lanes = self.lanes()
        self._queue_lane = len(lanes) - 1
        if self.observer is not None:
            info = dict(meta or {})
            info["tasks"] = {n: plan.affinity[n].value for n in plan.names}
            info["edges"] = [[u, v] for u, v in plan.dag.edges()]
            info["lane_roles"] = dict(zip(lanes, self._lane_roles(), strict=True))
            info["cpu_workers"] = self.cpu_workers
            info.setdefault("memory", "host")
            info.setdefault("graph", _describe_planned(graph))
            info["predicted"] = True
            info["machine"] = self.machine.to_dict()
            self.observer.on_run_start(RunInfo(graph.name, lanes, self.name, info))
        self._simulate(steps, first_step)
        if self.observer is not None:
            self.observer.on_run_end(None)

    def _simulate(self, steps: int, first_step: int) -> None:
        self._clock = clock = _Clock(self.machine.host_cores, gil=self.machine.python_gil)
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
        self._control_proc = self._control(steps, first_step)
        self._worker_procs = [self._worker(i) for i in range(self.cpu_workers)]
        self._device_proc = self._device()
        for p in self._worker_procs:  # the workers wait for the first step, as threads do
            clock.start(p)
        clock.start(self._device_proc)
        clock.start(self._control_proc)
        clock.run()
        if self.observer is not None:
            for i in range(self.cpu_workers):
                last_step, last_end = self._worker_last[i]
                self._idle_until(i + 1, last_step, last_end, None)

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
        if self.observer is not None:
            self.observer.on_span(
                lane, step, task, kind, _ns(start), max(_ns(end), _ns(start)), detail
            )

    def _notify_workers(self, count: int, wake_s: float) -> None:
        """Wake up to ``count`` idle workers, longest idle first; each spends ``wake_s`` of
        host work waking up before it looks for a task."""
        for _ in range(min(count, len(self._idle_workers))):
            i = self._idle_workers.popleft()
            self._wake_s[i] = wake_s
            self._clock.wake(self._worker_procs[i])

    def _notify_control(self) -> None:
        if self._control_blocked:
            self._control_blocked = False
            self._clock.wake(self._control_proc)

    def _step_overheads(self, step: int) -> Overheads:
        getter = getattr(self.costs, "overheads_for", None)
        own = getter(step) if getter is not None else self.costs.overheads
        return own.scaled(self.machine.cpu_speed)

    def _control(self, steps: int, first_step: int):
        plan, clock = self._plan, self._clock
        yield _GIL  # the calling thread runs Python: it holds the lock but to block
        for step in range(first_step, first_step + steps):
            priority = plan.priorities(self.durations)
            if step > first_step:
                yield _work(self._ov.step_gap_s, 1)
            self._ov = ov = self._step_overheads(step)
            step_start = clock.now
            self._state = state = StepState(plan, step, priority)
            self._step_start = step_start
            self._notify_workers(len(self._idle_workers), ov.worker_start_s)
            measured: dict[str, float] = {}
            yield _work(ov.control_start_s, 1)
            idle_from = None
            while True:
                taken = None
                if state.ready_gpu:
                    name = state.pop_gpu()
                elif state.must_wait():
                    taken = state.pop_inflight()
                    name = taken[-1][0]
                elif state.finished:
                    break
                else:
                    if idle_from is None:
                        idle_from = clock.now
                    self._control_blocked = True
                    clock.release_gil(self._control_proc)
                    yield _BLOCK
                    yield _GIL
                    yield _work(ov.control_wake_s, 1)
                    continue
                if idle_from is not None:
                    cause = state.released_by.get(name, "") if taken is None else name
                    self._emit(0, step, name, SpanKind.IDLE, idle_from, clock.now, cause)
                    idle_from = None
                if taken is None:
                    yield from self._dispatch(state, name, measured)
                else:
                    yield from self._await(state, taken, measured)
                yield _work(ov.control_gap_s, 1)
            step_end = clock.now
            self._step_bounds[step] = (step_start, step_end)
            self.step_times_s.append(step_end - step_start)
            self.durations.update(measured)
            if self.observer is not None:
                self.observer.on_step_end(step, _ns(step_start), _ns(step_end))
            self.steps_done += 1
        self._state = None
        clock.release_gil(self._control_proc)

    def _dispatch(self, state: StepState, name: str, measured: dict[str, float]):
        clock, step = self._clock, state.step
        t0 = clock.now
        yield _work(self._dispatch_seconds(name, step), 1)
        t1 = clock.now
        self._emit(0, step, name, SpanKind.DISPATCH, t0, t1)
        measured[name] = t1 - t0
        commands = self._commands(name, step)
        if commands:
            launch = self.costs.launch_s(name)
            if launch is not None:
                ready = t0 + max(0.0, launch / self.machine.cpu_speed)
            else:
                ready = max(t0, t1 + self._ov.launch_s)
            self._device_done.pop(name, None)
            self._device_spans[name] = []
            last = len(commands) - 1
            for i, (label, kind, seconds, demand) in enumerate(commands):
                self._fifo.append((name, label, kind, seconds, demand, ready, i == last))
            if self._device_blocked:
                self._device_blocked = False
                clock.wake(self._device_proc)
        woken = state.enqueued(name, commands)
        if woken:
            self._notify_workers(woken, self._ov.worker_wake_s)

    def _await(self, state: StepState, taken, measured: dict[str, float]):
        clock, step = self._clock, state.step
        last = taken[-1][0]
        t0 = clock.now
        clock.release_gil(self._control_proc)  # a blocking call lets the lock go
        if last in self._device_done:
            yield _GIL
            yield _work(self._ov.wait_done_s, 1)
        else:
            self._awaiting = last
            yield _BLOCK  # until the device finishes `last`
            yield _GIL
            yield _work(self._ov.wait_blocked_s, 1)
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
            yield _work(self._ov.record_per_command_s * count, 1)
        woken = sum(state.completed(task) for task, _ in taken)
        if woken:
            self._notify_workers(woken, self._ov.worker_wake_s)

    def _device(self):
        clock = self._clock
        while True:
            if not self._fifo:
                self._device_blocked = True
                yield _BLOCK
                continue
            task, label, kind, seconds, demand, ready, last = self._fifo.popleft()
            start = max(clock.now, ready)
            if self._device_free is not None:
                start = max(start, self._device_free + self._ov.command_gap_s)
            if start > clock.now:
                yield _delay(start - clock.now)
            t0 = clock.now
            yield _work(seconds, demand)
            t1 = clock.now
            self._device_spans.setdefault(task, []).append((label, kind, t0, t1))
            self._device_free = t1
            if last:
                self._device_done[task] = t1
                if self._awaiting == task:
                    self._awaiting = None
                    clock.wake(self._control_proc)

    def _worker(self, index: int):
        clock = self._clock
        lane = index + 1
        last_step: int | None = None
        last_end = 0.0
        idle_from = None
        while True:
            state = self._state
            if state is None or not state.ready_cpu:
                if idle_from is None:
                    idle_from = clock.now
                self._idle_workers.append(index)
                clock.release_gil(self._worker_procs[index])
                yield _BLOCK
                yield _GIL
                yield _work(self._wake_s[index], 1)
                continue
            name = state.pop_cpu()
            t0 = clock.now
            step_start = self._step_start
            if state.step != last_step:
                if self.observer is not None:
                    self._idle_until(lane, last_step, last_end, state.step)
                idle_from, last_end = step_start, step_start
            if idle_from is not None:
                cause = state.released_by.get(name, "")
                self._emit(
                    lane, state.step, name, SpanKind.IDLE, max(last_end, step_start), t0, cause
                )
            last_step = state.step
            clock.release_gil(self._worker_procs[index])  # the kernel is nogil
            yield _work(self._cpu_seconds(name, state.step), 1)
            yield _GIL  # back in Python to return from the kernel
            t1 = last_end = clock.now
            self._worker_last[index] = (last_step, last_end)
            self._emit(lane, state.step, name, SpanKind.CPU, t0, t1)
            self.durations[name] = t1 - t0
            woken = state.completed(name)
            if woken:
                self._notify_workers(woken, self._ov.worker_wake_s)
            if state.ready_gpu or state.finished or state.must_wait():
                self._notify_control()
            idle_from = None
            yield _work(self._ov.worker_gap_s, 1)

    def _idle_until(self, lane: int, last_step, last_end: float, next_step) -> None:
        """A worker's idle time to its last step's end and over every whole step it had
        no task in, as ``ThreadedExecutor`` records it."""
        bounds = self._step_bounds
        if last_step is not None and last_step in bounds:
            end = bounds[last_step][1]
            if end > last_end:
                self._emit(lane, last_step, "", SpanKind.IDLE, last_end, end, "step end")
        first = min(bounds, default=0)  # the loop below runs only when bounds has steps
        for step in sorted(bounds):
            done = last_step is not None and step <= last_step
            if done or (next_step is not None and step >= next_step) or step < first:
                continue
            start, end = bounds[step]
            self._emit(lane, step, "", SpanKind.IDLE, start, end, "no task")


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


def _describe_planned(graph: TaskGraph) -> dict[str, Any]:
    return {
        "name": graph.name,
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
        "handles": {},
    }


def inserted_rows(inserted: Iterable[SyncTask]) -> list[list[str]]:
    """A memory plan's inserted tasks as ``meta["inserted"]`` rows ``[name, kind, handle,
    before]``."""
    return [[s.name, s.kind, s.handle, s.before] for s in inserted]
