"""The mapped policy (memory mode ``mapped``): buffers that wrap the host arrays, mapped
for CPU use."""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from ..errors import GraphError
from ..transfers import MAPPED_WRITE, UNMAPPED, MemoryPlan, plan_maps
from .host import DataStore
from .policy import MemoryPolicy


class MappedPolicy(MemoryPolicy):
    """Mapped placement: each device buffer wraps the host array (``USE_HOST_PTR``).

    CPU tasks touch a handle only while it is mapped; the plan maps it before the first
    CPU task that needs it and unmaps it before a GPU task that may not run on a mapped
    buffer (one that writes it, or any task after the host wrote it). Every map must
    return the store's own array (checked: a driver that maps elsewhere would leave CPU
    tasks reading stale memory).

    On a device with host-unified memory (an APU, PoCL's CPU device) the map returns the
    very memory the kernels use, so nothing is copied (:attr:`zero_copy`). On a discrete
    GPU the buffer lives in device memory and each map and unmap copies the whole handle.
    On the :meth:`Device.as_discrete` double the buffers are separate device memory and
    a map is an explicit copy down (an unmap after a write, a copy up), so a host read
    outside a map sees stale bytes there, as it would on a GPU.
    """

    name = "mapped"

    def __init__(self, device: Any):
        super().__init__(device)
        # handle -> (mapped array or None for the double, writable)
        self._maps: dict[str, tuple[Any, bool]] = {}
        self._restore: dict[str, Any] = {}  # map state to restore after a host write

    @property
    def zero_copy(self) -> bool:
        return bool(self.device.zero_copy)

    @property
    def _copies(self) -> bool:
        return bool(getattr(self.device, "emulate_discrete", False))

    def make_buffer(self, array: np.ndarray) -> Any:
        import pyopencl as cl

        if self._copies:
            return self.device_buffer(array)
        flags = cl.mem_flags.READ_WRITE | cl.mem_flags.USE_HOST_PTR
        return cl.Buffer(self.device.context, flags, hostbuf=self._host_for_device(array))

    def _make_plan(self, graph: Any, store: DataStore) -> MemoryPlan:
        return plan_maps(graph, set(store.keys()), self._map_task(store), self._unmap_task(store))

    def _map(self, queue: Any, store: DataStore, name: str, writable: bool, blocking: bool):
        import pyopencl as cl

        array = store[name]
        if array.nbytes == 0:
            return None
        if self._copies:  # the double: a map is a copy of the whole handle down
            event = cl.enqueue_copy(queue, array, store.buffer(name), is_blocking=blocking)
            self._maps[name] = (None, writable)
            return event
        # pyopencl types the flags as an IntEnum; their union is a plain int.
        flags = cast("cl.map_flags", cl.map_flags.READ | (cl.map_flags.WRITE if writable else 0))
        mapped, event = cl.enqueue_map_buffer(
            queue, store.buffer(name), flags, 0, array.shape, array.dtype, is_blocking=blocking
        )
        if mapped.ctypes.data != array.ctypes.data:
            mapped.base.release(queue)
            queue.finish()
            raise GraphError(
                f"mapping handle {name!r} on {self.device.name!r} returned memory other than "
                "its host array: this driver does not map USE_HOST_PTR buffers in place; "
                "use mode 'copy'"
            )
        self._maps[name] = (mapped, writable)
        return event

    def swapped(self, a: str, b: str) -> None:
        # A map belongs to a buffer, and the buffers changed names.
        held_a, held_b = self._maps.pop(a, None), self._maps.pop(b, None)
        if held_a is not None:
            self._maps[b] = held_a
        if held_b is not None:
            self._maps[a] = held_b

    def _unmap(self, queue: Any, store: DataStore, name: str):
        import pyopencl as cl

        held = self._maps.pop(name, None)
        if held is None:
            return None
        mapped, writable = held
        if mapped is not None:
            return mapped.base.release(queue)
        if writable:  # the double: what the host wrote goes up
            return cl.enqueue_copy(queue, store.buffer(name), store[name], is_blocking=False)
        return None

    def _map_task(self, store: DataStore):
        def factory(name: str, writable: bool):
            return lambda ctx: self._map(ctx.queue, store, name, writable, blocking=False)

        return factory

    def _unmap_task(self, store: DataStore):
        return lambda name: lambda ctx: self._unmap(ctx.queue, store, name)

    def enter(self, plan: MemoryPlan, store: DataStore) -> None:
        queue = self.device.queue
        for name, want in plan.end_state.items():
            if name not in store or name in self.device_only:
                continue
            held = self._maps.get(name)
            if want == UNMAPPED and held is not None:
                self._unmap(queue, store, name)
            elif want != UNMAPPED and (held is None or (want == MAPPED_WRITE and not held[1])):
                if held is not None:
                    self._unmap(queue, store, name)
                self._map(queue, store, name, want == MAPPED_WRITE, blocking=True)
        queue.finish()

    def _to_host(self, store: DataStore, name: str) -> None:
        # The array is read while mapped: the map stays until a run or a write undoes it.
        if name in self._maps:
            return
        self._map(self.device.queue, store, name, False, blocking=True)

    def _before_host_write(self, store: DataStore, name: str) -> None:
        held = self._maps.get(name)
        if held is not None and held[1]:  # already mapped for writing
            self._restore[name] = "keep"
            return
        self._restore[name] = held  # unmapped (None), or mapped for reading
        if held is not None:
            self._unmap(self.device.queue, store, name)
        self._map(self.device.queue, store, name, True, blocking=True)

    def _after_host_write(self, store: DataStore, name: str) -> None:
        previous = self._restore.pop(name)
        if previous == "keep":
            return
        self._unmap(self.device.queue, store, name)
        if previous is not None:
            self._map(self.device.queue, store, name, previous[1], blocking=True)
        self.device.queue.finish()
