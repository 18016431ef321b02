"""Errors raised by hetsim: each names what is wrong and where.

:class:`HetsimError` is the base of every error hetsim raises on purpose; it lives here,
at the bottom of the import graph, because every package may import ``taskgraph``.
``sim_tasks.errors`` adds the application's errors (scene, option, input file,
checkpoint, output) beneath it; ``docs/architecture.md`` draws the whole tree. Each class
also keeps the builtin base it had (``ValueError`` for bad input, ``RuntimeError`` for a
failure while running), so ``except ValueError`` callers keep working.
"""

from __future__ import annotations


class HetsimError(Exception):
    """The base of every error hetsim raises on purpose: its message is one line that names
    the field, option, file or task and the value. The ``hetsim`` command prints it and
    exits 2 (bad input), or 1 for a :class:`RunFailure`."""


class RunFailure(HetsimError, RuntimeError):
    """The work failed while it ran (a task raised, a worker hung, the guard tripped), as
    opposed to input refused before it: the ``hetsim`` command exits 1 for these."""


class GraphError(HetsimError, ValueError):
    """A task graph that cannot run: a cycle, a missing input, a bad task."""


class DeviceError(HetsimError, RuntimeError):
    """No usable OpenCL platform or device, a device that cannot be found by name, or one
    that lacks what the work needs (fp64, zero-copy memory)."""


class MachineError(HetsimError, ValueError):
    """A replay machine (preset, ``.json``/``.toml`` file or :class:`~taskgraph.replay.Machine`)
    that cannot be used, or cannot replay the graph asked of it; the message names the
    machine, the field and the value."""


class TaskFailed(RunFailure):
    """A task raised while the graph ran.

    The original exception is chained as ``__cause__``; ``task`` and ``step`` say where.
    """

    def __init__(self, task: str, step: int, lane: str, cause: BaseException):
        self.task = task
        self.step = step
        self.lane = lane
        self.cause = cause
        super().__init__(task, step, lane, cause)

    def __str__(self) -> str:
        # Built when shown, so that a cause refined after the failure reads as refined.
        cause = self.cause
        return (
            f"task {self.task!r} failed at step {self.step} on {self.lane}: "
            f"{type(cause).__name__}: {cause}"
        )


class ShutdownTimeout(RunFailure):
    """A worker thread did not stop within the bounded join time after a failure."""


class ExecutorError(GraphError):
    """An executor could not set itself up to run a graph: for example the system refused
    to start the worker threads it asked for. Nothing is left running when it is raised."""


class OversubscriptionWarning(UserWarning):
    """More CPU workers than cores: the workers will share cores and run slower each.

    A ``UserWarning`` (shown by default), not a ``ResourceWarning`` (hidden by default)."""
