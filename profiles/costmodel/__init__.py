"""Cost models fitted from a recorded timeline, for ``taskgraph.replay``'s executor.

:func:`fit_costs` reads a threaded-executor timeline and returns a :class:`FittedCosts`
(it implements ``taskgraph.replay.CostModel``):

* per task, the quantiles of its work per step (a CPU task's compute time, a GPU task's
  device time: its kernels', copies' and maps' spans on the queue lane), of its dispatch
  time on the control thread (GPU tasks), the median device time of each of its commands,
  and how long after its dispatch started its first command started on an idle queue;
* the scheduling overheads (``taskgraph.replay.Overheads``): wake-up latencies of the
  threads, the control thread's loop, the wait's return, the gaps between device
  commands and between steps, each the median of what the timeline shows;
* the link: bandwidth and latency by least squares over the copies' bytes (from
  ``run.structure["handles"]``) against their median device times, one point per copy
  task; None when the timeline has no copies (``link_note`` says so, and a replay must
  take the link from a machine description).

Where threads shared the host's cores with each other and with the device (PoCL's CPU
device on a small machine), pass ``host_cores`` and ``device_host_threads``: every span's
duration is then converted to the work it would have taken alone, assuming processor
sharing (while ``D`` host threads were busy, each progressed at ``min(1, host_cores /
D)``), which the replay applies again under its own schedule.

Times are seconds in the API, µs in the JSON (:meth:`FittedCosts.save`).
"""

from .costs import FORMAT, QUANTILES, SYNC_PREFIXES, VARIABILITIES, VERSION, FittedCosts, TaskCost
from .fit import KERNEL_FREE_FRACTION, cpu_contention, fit_costs, fit_link, task_kinds
from .overheads import GIL_HANDOFF_NS

__all__ = [
    "FORMAT",
    "GIL_HANDOFF_NS",
    "KERNEL_FREE_FRACTION",
    "QUANTILES",
    "SYNC_PREFIXES",
    "VARIABILITIES",
    "VERSION",
    "FittedCosts",
    "TaskCost",
    "cpu_contention",
    "fit_costs",
    "fit_link",
    "task_kinds",
]
