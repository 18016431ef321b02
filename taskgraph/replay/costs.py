"""What the replay executor asks of a cost model: the scheduling overheads, the
:class:`CostModel` protocol and :class:`FixedCosts`, a cost table."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Protocol, cast, runtime_checkable

from .machine import Link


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


#: The wake-ups :class:`KernelWaits` knows, each a latency field of :class:`Overheads`
#: (``worker_wake`` covers a worker released by a task, a dispatch or a wait).
WAKE_KINDS = ("worker_start", "worker_wake", "control_wake", "wait_blocked")


@dataclass(frozen=True)
class KernelWaits:
    """How often a woken thread waits for the device's running kernel to end.

    Where the device is the host's own cores (PoCL's CPU device), a thread that becomes
    ready to run (its wake-up latency passed) while a kernel holds the cores is either
    run at once, sharing the cores, or not run until that kernel ends. Each figure is the
    fraction (0 to 1) of such wake-ups, by kind (:data:`WAKE_KINDS`), that wait for the
    kernel's end; the replay realises it deterministically (a running sum: with 0.5, every
    second such wake-up waits). All zero: a woken thread always shares the cores.
    """

    worker_start: float = 0.0
    worker_wake: float = 0.0
    control_wake: float = 0.0
    wait_blocked: float = 0.0

    def of(self, kind: str) -> float:
        """The fraction for wake-up ``kind`` (one of :data:`WAKE_KINDS`)."""
        return float(getattr(self, kind))


#: A device command: ``(label, kind, seconds)`` with kind ``gpu_kernel``, ``copy`` or ``map``.
Command = tuple[str, str, float]


@runtime_checkable
class CostModel(Protocol):
    """What :class:`ReplayExecutor` asks about each task; seconds at the recorded speed.

    ``kind`` is one of :data:`TASK_KINDS`; ``step`` lets a model vary costs from step to
    step. A method returns None when the model has no figure for the task; the executor
    then falls back (``Task.cost_hint`` for work, the link for copies) and lists the task
    in ``run.replay["unmodelled"]``.
    """

    overheads: Overheads
    link: Link | None

    # Optional (read with ``getattr``; absent: :class:`KernelWaits` all zero, no curve):
    # ``kernel_waits: KernelWaits``; ``cpu_slowdown: Mapping[str, float]`` (a CPU task's
    # slowdown by what runs beside it, ``clock.slowdown_key`` -> s; see ``SimClock``);
    # ``slowdown_fitted_on: tuple[int | None, int] | None`` (the host cores and device
    # host threads of the machine the curve was measured on; see :func:`slowdown_for`).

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


def slowdown_for(costs: Any, machine: Any) -> dict[str, float]:
    """The CPU tasks' slowdown curve to replay ``costs`` with on ``machine`` (a
    :class:`~taskgraph.replay.Machine`): the model's ``cpu_slowdown``, unless the model
    says it was measured on other cores (``slowdown_fitted_on``, host cores and device
    host threads, differs from the machine's): a curve measured on two cores shared with
    the OpenCL device says nothing of eight cores beside a GPU, so there the cores are
    shared by the rule (``SimClock``). Empty: no curve."""
    curve = getattr(costs, "cpu_slowdown", None) or {}
    fitted_on = getattr(costs, "slowdown_fitted_on", None)
    if curve and fitted_on is not None:
        if tuple(fitted_on) != (machine.host_cores, machine.device_host_threads):
            return {}
    return dict(curve)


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
        kernel_waits: how often a woken thread waits for a running kernel's end
            (:class:`KernelWaits`; default never).
        cpu_slowdown: a CPU task's slowdown by what runs beside it (``SimClock``;
            default none: processor sharing).
        slowdown_fitted_on: the host cores and device host threads the curve describes
            (:func:`slowdown_for`; default None: any machine).
    """

    cpu: Mapping[str, float] = field(default_factory=dict)
    dispatch: Mapping[str, float] = field(default_factory=dict)
    device: Mapping[str, float | list[Command]] = field(default_factory=dict)
    launch: Mapping[str, float] = field(default_factory=dict)
    overheads: Overheads = field(default_factory=Overheads)
    link: Link | None = None
    default_dispatch_s: float = 0.0
    kernel_waits: KernelWaits = field(default_factory=KernelWaits)
    cpu_slowdown: Mapping[str, float] = field(default_factory=dict)
    slowdown_fitted_on: tuple[int | None, int] | None = None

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
