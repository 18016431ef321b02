"""The memory-policy protocol: :class:`MemoryPolicy` places a store's handles for the
device and plans the synchronisation tasks a graph needs under that placement
(``taskgraph.transfers``). The policies: ``svm``, ``mapped`` and ``copy`` beside it."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import GraphError
from ..transfers import MemoryPlan

if TYPE_CHECKING:
    from .host import DataStore


class MemoryPolicy:
    """Where handles live, and the synchronisation a graph needs under that placement.

    Attributes:
        device: the ``taskgraph.Device``.
        device_only: handles placed on the device alone (set by ``DataStore.attach``).
        zero_copy: whether host and device share every handle's bytes (no handle is ever
            copied whole); a property of the policy on its device.
    """

    name = "none"

    def __init__(self, device: Any):
        self.device = device
        self.device_only: set[str] = set()
        self._plans: dict[int, tuple[TaskGraphKey, MemoryPlan]] = {}

    @property
    def zero_copy(self) -> bool:
        return False

    def make_buffer(self, array: np.ndarray) -> Any:
        raise NotImplementedError

    def adopt(self, array: np.ndarray, device_only: bool = False) -> tuple[np.ndarray, Any]:
        """The host array a handle keeps under this policy (``array`` itself, unless the
        policy must allocate the memory) and what kernels are given for it. A
        ``device_only`` handle gets a device buffer of its own, filled from ``array``,
        which stays as the staging area of ``DataStore.read`` and ``write``."""
        if device_only:
            return array, self.device_buffer(array)
        return array, self.make_buffer(array)

    def device_buffer(self, array: np.ndarray) -> Any:
        """A buffer in the device's own memory, filled from ``array``."""
        import pyopencl as cl

        flags = cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR
        return cl.Buffer(self.device.context, flags, hostbuf=self._host_for_device(array))

    def plan(self, graph: Any, store: DataStore) -> MemoryPlan:
        """The graph that runs under this policy, with its inserted tasks (cached).

        Raises:
            GraphError: a CPU task uses a handle placed on the device alone.
        """
        key = (tuple(graph.names), tuple(graph.swaps), frozenset(store.keys()))
        cached = self._plans.get(id(graph))
        if cached is not None and cached[0] == key:
            return cached[1]
        self._check_device_only(graph)
        plan = self._make_plan(graph, store)
        self._plans[id(graph)] = (key, plan)
        return plan

    def _check_device_only(self, graph: Any) -> None:
        if not self.device_only:
            return
        for task in graph:
            if task.affinity.value != "cpu":
                continue
            for ref in (*task.read_refs, *task.write_refs):
                if ref.base in self.device_only:
                    raise GraphError(
                        f"CPU task {task.name!r} uses handle {ref.base!r}, which is placed "
                        "on the device alone (DataStore.attach(device_only=...))"
                    )

    def _make_plan(self, graph: Any, store: DataStore) -> MemoryPlan:
        raise NotImplementedError

    def enter(self, plan: MemoryPlan, store: DataStore) -> None:
        """Bring the buffers to the state the plan expects at a step's start."""

    def to_host(self, store: DataStore, name: str) -> None:
        """Make the host array of ``name`` current (and keep it so until the next run
        or host write)."""
        if name in self.device_only:
            self._download(store, name)
        else:
            self._to_host(store, name)

    def before_host_write(self, store: DataStore, name: str) -> None:
        """Prepare a write of ``name``'s host array outside any task."""
        if name not in self.device_only:
            self._before_host_write(store, name)

    def after_host_write(self, store: DataStore, name: str) -> None:
        """Make a host write of ``name`` visible to the device."""
        if name in self.device_only:
            self._upload(store, name)
        else:
            self._after_host_write(store, name)

    def _to_host(self, store: DataStore, name: str) -> None:
        pass

    def _before_host_write(self, store: DataStore, name: str) -> None:
        pass

    def _after_host_write(self, store: DataStore, name: str) -> None:
        pass

    def _download(self, store: DataStore, name: str) -> None:
        import pyopencl as cl

        host = store[name]
        if host.nbytes:
            cl.enqueue_copy(self.device.queue, host, store.buffer(name), is_blocking=True)

    def _upload(self, store: DataStore, name: str) -> None:
        import pyopencl as cl

        host = store[name]
        if host.nbytes:
            cl.enqueue_copy(self.device.queue, store.buffer(name), host, is_blocking=True)

    def swapped(self, a: str, b: str) -> None:
        """The store exchanged ``a`` and ``b``: exchange any per-handle state to match.
        (A plan's ``end_state`` already counts the swaps.)"""

    @staticmethod
    def _host_for_device(array: np.ndarray) -> np.ndarray:
        # A zero-sized buffer is not allowed in OpenCL; empty handles get one spare byte.
        return array if array.nbytes else np.zeros(1, dtype=np.uint8)


TaskGraphKey = tuple
