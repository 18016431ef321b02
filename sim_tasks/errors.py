"""The application's errors, beneath :class:`taskgraph.errors.HetsimError`.

One tree (``docs/architecture.md`` draws it)::

    HetsimError                      taskgraph.errors; the hetsim command exits 2 ...
    |-- GraphError                   a task graph that cannot run
    |   `-- ExecutorError            an executor that could not set itself up
    |-- DeviceError                  no usable device, or one lacking what the work needs
    |-- MachineError                 a replay machine preset, file or field
    |-- SceneError                   a scene (preset, TOML file or field) that cannot run
    |-- OptionError                  an option's value (command line, environment, keyword)
    |-- InputFileError               a timeline or sweep file that is not what it should be
    |-- CheckpointError              a checkpoint missing, damaged or of another run
    |-- OutputError                  an output path that cannot take the results
    `-- RunFailure                   ... and 1 for these: the work failed while it ran
        |-- TaskFailed               a task raised while the graph ran
        |-- ShutdownTimeout          a worker that did not stop after a failure
        |-- GuardError               a step that left the state unusable (sim_tasks.model.guard)
        `-- RunFailed                a run stopped by a failure, files kept (sim_tasks.app.runner)

Every message is one line naming the field, option, file or task and the value. Each
class keeps the builtin base it had before the tree (``ValueError`` for bad input,
``RuntimeError`` for a failure while running).
"""

from __future__ import annotations

# The taskgraph part of the tree, importable from here too (``X as X``: a re-export).
from taskgraph.errors import DeviceError as DeviceError
from taskgraph.errors import ExecutorError as ExecutorError
from taskgraph.errors import GraphError as GraphError
from taskgraph.errors import HetsimError as HetsimError
from taskgraph.errors import MachineError as MachineError
from taskgraph.errors import RunFailure as RunFailure
from taskgraph.errors import ShutdownTimeout as ShutdownTimeout
from taskgraph.errors import TaskFailed as TaskFailed

#: The classes this module defines (the API reference documents the others in
#: ``taskgraph.errors``).
__all__ = ["CheckpointError", "InputFileError", "OptionError", "OutputError", "SceneError"]


class SceneError(HetsimError, ValueError):
    """A scene that cannot be simulated; the message names the field and the value."""


class OptionError(HetsimError, ValueError):
    """An option's value that is not allowed: a command-line option (``--step``,
    ``--max-memory``), an environment variable (``HETSIM_MAX_MEMORY``) or the keyword
    argument that stands for it in the Python API; the message names it and the value."""


class InputFileError(HetsimError, ValueError):
    """A file read as input that is not what it should be: a timeline or a sweep that
    is missing, unreadable, of another kind or from another version of hetsim (a bench
    results file: ``BenchFileError``); the message names the file and what is wrong."""


class CheckpointError(HetsimError, ValueError):
    """A checkpoint that cannot be resumed from: missing, damaged, written for another
    configuration, or holding arrays this simulation cannot take; the message names the
    file and the differing field, array or value."""


class OutputError(HetsimError, ValueError):
    """An output path that cannot take a run's results; the message names it."""
