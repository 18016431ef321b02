"""The copy policy (memory mode ``copy``): a device buffer beside each host array, and
explicit copies where the data flow crosses sides."""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from ..transfers import MemoryPlan, plan_copies, row_range
from .host import DataStore
from .policy import MemoryPolicy


class CopyPolicy(MemoryPolicy):
    """Explicit copies: a device buffer beside each host array (a discrete GPU).

    The plan tracks which side of each part of a handle is valid and inserts ``h2d`` and
    ``d2h`` copies where the data flow crosses sides; both sides start equal (the buffers
    are created from the host arrays). With ``pinned`` (the default) each host array is
    pinned host memory (an ``ALLOC_HOST_PTR`` buffer mapped once, for the policy's
    lifetime): the copies can then be DMA transfers that do not block the control thread,
    where pageable memory needs a staging copy on a discrete GPU.
    """

    name = "copy"

    def __init__(self, device: Any, pinned: bool = True):
        super().__init__(device)
        self.pinned = pinned
        self._host_stale: set[str] = set()
        self._pinned: list[Any] = []  # the pinned buffers, kept alive with their maps

    def adopt(self, array: np.ndarray, device_only: bool = False) -> tuple[np.ndarray, Any]:
        if device_only or not self.pinned or array.nbytes == 0:
            return super().adopt(array, device_only)
        import pyopencl as cl

        staging = cl.Buffer(
            self.device.context,
            cl.mem_flags.READ_WRITE | cl.mem_flags.ALLOC_HOST_PTR,
            array.nbytes,
        )
        host, _ = cl.enqueue_map_buffer(
            self.device.queue,
            staging,
            cast(
                "cl.map_flags", cl.map_flags.READ | cl.map_flags.WRITE
            ),  # IntEnum | IntEnum: an int
            0,
            array.shape,
            array.dtype,
            is_blocking=True,
        )
        host[...] = array
        self._pinned.append(staging)
        return host, self.device_buffer(host)

    def make_buffer(self, array: np.ndarray) -> Any:
        return self.device_buffer(array)

    def _make_plan(self, graph: Any, store: DataStore) -> MemoryPlan:
        return plan_copies(graph, set(store.keys()), self._copy_task(store))

    def _copy_task(self, store: DataStore):
        def factory(kind: str, name: str, lo, hi):
            def copy(ctx):
                import pyopencl as cl

                host = store[name]
                a, b = row_range(len(host), lo, hi)
                if a == b:
                    return None
                offset = a * (host.nbytes // max(len(host), 1))
                view, buf = host[a:b], store.buffer(name)
                if kind == "h2d":
                    return cl.enqueue_copy(
                        ctx.queue, buf, view, dst_offset=offset, is_blocking=False
                    )
                return cl.enqueue_copy(ctx.queue, view, buf, src_offset=offset, is_blocking=False)

            return copy

        return factory

    def enter(self, plan: MemoryPlan, store: DataStore) -> None:
        # Host sides that are stale after every step: what `to_host` must fetch.
        self._host_stale = {
            name
            for name, seg in plan.end_state.items()
            if name in store and any(not valid[0] for valid in seg.values)
        }

    def _after_host_write(self, store: DataStore, name: str) -> None:
        self._upload(store, name)

    def _to_host(self, store: DataStore, name: str) -> None:
        if name in self._host_stale:
            self._download(store, name)
            self._host_stale.discard(name)
