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
D)``), which the replay applies again under its own schedule. A CPU task's span is
converted instead by a slowdown curve fitted from the recording's own CPU spans
(:func:`cpu_slowdown`: by a kernel beside it or not and 0, 1 or 2 other busy CPU tasks),
which the replay applies to CPU tasks in place of sharing.

Times are seconds in the API, µs in the JSON (:meth:`FittedCosts.save`).
"""

from .contention import (
    KERNEL_FREE_FRACTION,
    MIN_SPANS,
    cpu_bins,
    cpu_contention,
    cpu_slowdown,
    curve_work,
)
from .costs import (
    FORMAT,
    QUANTILES,
    SYNC_PREFIXES,
    VARIABILITIES,
    VERSION,
    FittedCosts,
    TaskCost,
    quantiles_of,
)
from .fit import fit_costs, fit_link, task_kinds
from .overheads import GIL_HANDOFF_NS

__all__ = [
    "FORMAT",
    "GIL_HANDOFF_NS",
    "KERNEL_FREE_FRACTION",
    "MIN_SPANS",
    "QUANTILES",
    "SYNC_PREFIXES",
    "VARIABILITIES",
    "VERSION",
    "FittedCosts",
    "TaskCost",
    "cpu_bins",
    "cpu_contention",
    "cpu_slowdown",
    "curve_work",
    "fit_costs",
    "fit_link",
    "quantiles_of",
    "task_kinds",
]
