"""taskgraph: tasks with a device affinity in a dependency graph, and their executors.

Nothing here knows about particles. See ``docs/architecture.md``.
"""

from .device import (
    ClockCalibration,
    Device,
    confine_pocl,
    describe_devices,
    list_devices,
    open_device,
)
from .errors import (
    DeviceError,
    ExecutorError,
    GraphError,
    HetsimError,
    MachineError,
    OversubscriptionWarning,
    RunFailure,
    ShutdownTimeout,
    TaskFailed,
)
from .executor import Executor, TaskContext
from .graph import EXPLICIT, RAW, WAR, WAW, TaskGraph
from .memory import (
    CopyPolicy,
    DataStore,
    MappedPolicy,
    MemoryPolicy,
    SVMPolicy,
    aligned_copy,
    aligned_empty,
    policy_for,
    resolve_mode,
    shared_refusal,
    zero_copy_policy_name,
)
from .observer import AfterStep, Observer, Observers, RunInfo, SpanKind, now_ns
from .placement import Placement
from .replay import (
    CostModel,
    FixedCosts,
    KernelWaits,
    Link,
    Machine,
    Overheads,
    Placeholder,
    ReplayExecutor,
    plan_replay,
)
from .scheduler import GPU_LANE_NAME, QUEUE_LANE_NAME
from .serial import SerialExecutor
from .task import Affinity, In, InOut, Out, Task, Unused, kernel_access, part, part_range
from .threaded import ThreadedExecutor, available_cores, default_cpu_workers
from .transfers import MemoryPlan, SyncTask, gpu_only_handles

__all__ = [
    "AfterStep",
    "Affinity",
    "ClockCalibration",
    "CopyPolicy",
    "CostModel",
    "FixedCosts",
    "KernelWaits",
    "Link",
    "Machine",
    "MachineError",
    "Overheads",
    "Placeholder",
    "ReplayExecutor",
    "plan_replay",
    "MemoryPlan",
    "MemoryPolicy",
    "SyncTask",
    "DataStore",
    "Device",
    "DeviceError",
    "EXPLICIT",
    "Executor",
    "ExecutorError",
    "GPU_LANE_NAME",
    "GraphError",
    "HetsimError",
    "Observer",
    "Placement",
    "Observers",
    "OversubscriptionWarning",
    "QUEUE_LANE_NAME",
    "RAW",
    "RunInfo",
    "SerialExecutor",
    "MappedPolicy",
    "SVMPolicy",
    "RunFailure",
    "ShutdownTimeout",
    "SpanKind",
    "Task",
    "TaskContext",
    "TaskFailed",
    "TaskGraph",
    "ThreadedExecutor",
    "WAR",
    "WAW",
    "aligned_copy",
    "aligned_empty",
    "confine_pocl",
    "available_cores",
    "default_cpu_workers",
    "describe_devices",
    "gpu_only_handles",
    "list_devices",
    "now_ns",
    "open_device",
    "part",
    "part_range",
    "policy_for",
    "resolve_mode",
    "In",
    "InOut",
    "Out",
    "Unused",
    "kernel_access",
    "shared_refusal",
    "zero_copy_policy_name",
]
