"""Errors raised by taskgraph: each names what is wrong and where."""

from __future__ import annotations


class GraphError(ValueError):
    """A task graph that cannot run: a cycle, a missing input, a bad task."""


class DeviceError(RuntimeError):
    """No usable OpenCL platform or device, or a device that cannot be found by name."""


class TaskFailed(RuntimeError):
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


class ShutdownTimeout(RuntimeError):
    """A worker thread did not stop within the bounded join time after a failure."""


class ExecutorError(GraphError):
    """An executor could not set itself up to run a graph: for example the system refused
    to start the worker threads it asked for. Nothing is left running when it is raised."""


class OversubscriptionWarning(UserWarning):
    """More CPU workers than cores: the workers will share cores and run slower each.

    A ``UserWarning`` (shown by default), not a ``ResourceWarning`` (hidden by default)."""
