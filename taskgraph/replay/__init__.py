"""What-if replay: run a task graph in simulated time on a described machine.

One module a concept:

* :mod:`~taskgraph.replay.machine`: the :class:`Machine` (workers, speeds, host cores,
  link) and its file reader;
* :mod:`~taskgraph.replay.costs`: what the executor asks of a cost model
  (:class:`Overheads`, :class:`KernelWaits`, :class:`CostModel`, :class:`FixedCosts`);
* :mod:`~taskgraph.replay.rebuild`: graphs rebuilt from a timeline and planned for
  another memory mode (:func:`plan_replay`);
* :mod:`~taskgraph.replay.clock`: the simulated clock with processor sharing and a CPU
  task's slowdown curve;
* :mod:`~taskgraph.replay.executor`: :class:`ReplayExecutor` and the model of one step.
"""

from ..errors import MachineError
from ..transfers import inserted_rows
from .clock import SLOWDOWN_OTHERS, SimClock, sharing_rate, slowdown_key
from .costs import WAKE_KINDS, CostModel, FixedCosts, KernelWaits, Overheads, slowdown_for
from .executor import ReplayExecutor
from .machine import (
    MEMORY_MODES,
    OLD_MEMORY_NAMES,
    SYNC_KINDS,
    TASK_KINDS,
    ZERO_COPY_MODES,
    Link,
    Machine,
    recorded_memory,
    replay_memory,
)
from .rebuild import (
    Placeholder,
    graph_from_description,
    handle_bytes,
    label_bytes,
    plan_replay,
    task_kind,
)

__all__ = [
    "MEMORY_MODES",
    "OLD_MEMORY_NAMES",
    "SLOWDOWN_OTHERS",
    "SYNC_KINDS",
    "TASK_KINDS",
    "WAKE_KINDS",
    "ZERO_COPY_MODES",
    "CostModel",
    "FixedCosts",
    "KernelWaits",
    "Link",
    "Machine",
    "MachineError",
    "Overheads",
    "Placeholder",
    "ReplayExecutor",
    "SimClock",
    "graph_from_description",
    "handle_bytes",
    "inserted_rows",
    "label_bytes",
    "plan_replay",
    "recorded_memory",
    "replay_memory",
    "sharing_rate",
    "slowdown_for",
    "slowdown_key",
    "task_kind",
]
