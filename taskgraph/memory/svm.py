"""The SVM policy: handles in fine-grained buffer SVM, zero-copy with no maps (what mode
``shared`` gives where the device has it)."""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from ..errors import GraphError
from ..transfers import MemoryPlan
from .host import DataStore
from .policy import MemoryPolicy


class SVMPolicy(MemoryPolicy):
    """Coherent zero-copy placement: each handle lives in fine-grained buffer SVM.

    Host and device address the same bytes, and the memory is coherent at every
    synchronisation point, so CPU tasks use a handle without a map as soon as the events
    of the kernels that wrote it have completed, which the scheduler waits on anyway.
    No task is inserted. The host arrays are allocated by the device
    (:meth:`DataStore.attach` copies each handle in); kernels get ``pyopencl.SVM``
    arguments where the other policies give buffers (device-only handles: buffers).

    Raises:
        GraphError: the device has no fine-grained buffer SVM (see
            :attr:`taskgraph.Device.fine_grain_svm`; ``policy_for("shared", ...)`` gives
            ``MappedPolicy`` there).
    """

    name = "svm"

    def __init__(self, device: Any):
        if not device.fine_grain_svm:
            raise GraphError(
                f"device {device.name!r} has no fine-grained buffer SVM; "
                "use MappedPolicy (mapped zero-copy buffers) or CopyPolicy"
            )
        super().__init__(device)

    @property
    def zero_copy(self) -> bool:
        return bool(self.device.zero_copy)

    def adopt(self, array: np.ndarray, device_only: bool = False) -> tuple[np.ndarray, Any]:
        import pyopencl as cl

        if device_only:
            return array, self.device_buffer(array)
        # pyopencl types the flags as an IntEnum; their union is a plain int.
        flags = cast(
            "cl.svm_mem_flags", cl.svm_mem_flags.READ_WRITE | cl.svm_mem_flags.SVM_FINE_GRAIN_BUFFER
        )
        # A zero-sized allocation is not allowed; empty handles get one spare byte.
        raw = cl.svm_empty(
            self.device.context,
            flags,
            (max(array.nbytes, 1),),
            np.dtype(np.uint8),
            alignment=self.device.svm_alignment,
        )
        host = raw[: array.nbytes].view(array.dtype).reshape(array.shape)
        host[...] = array
        return host, cl.SVM(raw)

    def make_buffer(self, array: np.ndarray) -> Any:
        raise GraphError("SVMPolicy allocates its memory: use adopt()")

    def _make_plan(self, graph: Any, store: DataStore) -> MemoryPlan:
        return MemoryPlan(graph, [], set(store.keys()))

    def _to_host(self, store: DataStore, name: str) -> None:
        # Coherent once the queue has drained (a run ends with it drained).
        self.device.queue.finish()

    def _before_host_write(self, store: DataStore, name: str) -> None:
        self.device.queue.finish()
