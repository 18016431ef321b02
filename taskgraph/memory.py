"""Data handles and the memory policies that place them.

A :class:`DataStore` maps handle names to host numpy arrays. A memory policy decides what
the OpenCL device sees for each handle, and which synchronisation tasks the graph needs
(``taskgraph.transfers``):

* :class:`SVMPolicy` is the seed's APU mode on a device with fine-grained buffer SVM
  (OpenCL 2.0; PoCL's CPU device, AMD APUs): one allocation that host and device both use
  in place, coherent at every event, so nothing is copied or mapped and the graph runs
  as written.
* :class:`SharedPolicy` is the same mode through OpenCL 1.2's zero-copy buffers: one host
  allocation that the device uses in place (``USE_HOST_PTR``); CPU tasks touch it between
  a map and an unmap, so kernels and CPU tasks share the bytes and nothing is copied, but
  every map and unmap is a command on the queue.
* :class:`CopyPolicy` is the seed's discrete-GPU mode: a device buffer beside each host
  array, and copies wherever the data flow crosses from one side to the other.

:func:`shared_policy` picks the first where the device offers it, else the second. The
kernels and the tasks are the same under every policy; only the buffers and the inserted
tasks differ.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, cast

import numpy as np

from .errors import GraphError
from .transfers import MAPPED_WRITE, UNMAPPED, MemoryPlan, plan_copies, plan_maps, row_range

#: Alignment of host arrays; page alignment lets every OpenCL runtime use them in place.
HOST_ALIGNMENT = 4096


def aligned_empty(shape: tuple[int, ...] | int, dtype: Any) -> np.ndarray:
    """An uninitialised C-contiguous array whose data starts on a page boundary."""
    dtype = np.dtype(dtype)
    count = int(np.prod(shape))
    raw = np.empty(count * dtype.itemsize + HOST_ALIGNMENT, dtype=np.uint8)
    offset = (-raw.ctypes.data) % HOST_ALIGNMENT
    return raw[offset : offset + count * dtype.itemsize].view(dtype).reshape(shape)


def aligned_copy(array: np.ndarray) -> np.ndarray:
    """A page-aligned C-contiguous copy of ``array``."""
    array = np.asarray(array)
    out = aligned_empty(array.shape, array.dtype)
    out[...] = array
    return out


class DataStore(Mapping[str, np.ndarray]):
    """Named host arrays, and the device buffers that a memory policy gives them.

    Tasks write arrays in place; while a graph runs, the store rebinds names only between
    steps, for the graph's swaps (:meth:`swap`).
    """

    def __init__(self, arrays: Mapping[str, np.ndarray] | None = None):
        self._host: dict[str, np.ndarray] = {}
        self._buffers: dict[str, Any] = {}
        self.policy: MemoryPolicy | None = None
        for name, array in (arrays or {}).items():
            self.add(name, array)

    def add(self, name: str, array: np.ndarray) -> np.ndarray:
        """Store a page-aligned copy of ``array`` under ``name`` and return the copy."""
        if not isinstance(name, str) or not name or "[" in name:
            raise GraphError(f"handle name must be a plain non-empty string, got {name!r}")
        if name in self._host:
            raise GraphError(f"handle {name!r} is already in the data store")
        array = np.asarray(array)
        if array.dtype == object:
            raise GraphError(f"handle {name!r}: object arrays cannot be shared with a device")
        self._host[name] = aligned_copy(array)
        if self.policy is not None:
            self._host[name], self._buffers[name] = self.policy.adopt(self._host[name])
        return self._host[name]

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self._host[name]
        except KeyError:
            raise KeyError(f"no handle {name!r} in the data store") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._host)

    def __len__(self) -> int:
        return len(self._host)

    def attach(self, policy: MemoryPolicy) -> None:
        """Give every handle, present and future, a device buffer under ``policy``.

        A policy may move a handle's host array (SVM memory is allocated by the device):
        look arrays up after attaching, not before.
        """
        self.policy = policy
        self._buffers = {}
        for name, array in list(self._host.items()):
            self._host[name], self._buffers[name] = policy.adopt(array)

    def buffer(self, name: str) -> Any:
        """The OpenCL buffer of handle ``name`` (needs an attached policy)."""
        if self.policy is None:
            raise GraphError(
                f"handle {name!r} has no device buffer: attach a memory policy to the store"
            )
        try:
            return self._buffers[name]
        except KeyError:
            raise KeyError(f"no handle {name!r} in the data store") from None

    def swap(self, a: str, b: str) -> None:
        """Exchange the storage of handles ``a`` and ``b`` (host arrays, device buffers
        and the policy's state for them): the double buffering of
        ``TaskGraph.swap_after_step``. The executor calls it between steps."""
        self.check_swappable(a, b)
        host = self._host
        host[a], host[b] = host[b], host[a]
        if self.policy is not None:
            buffers = self._buffers
            buffers[a], buffers[b] = buffers[b], buffers[a]
            self.policy.swapped(a, b)

    def check_swappable(self, a: str, b: str) -> None:
        """Raise :class:`GraphError` unless ``a`` and ``b`` are handles of one shape and
        dtype."""
        for name in (a, b):
            if name not in self._host:
                raise GraphError(f"swapped handle {name!r} is not in the data store")
        x, y = self._host[a], self._host[b]
        if x.shape != y.shape or x.dtype != y.dtype:
            raise GraphError(
                f"handles {a!r} {x.shape} {x.dtype} and {b!r} {y.shape} {y.dtype} cannot "
                "swap: they differ in shape or dtype"
            )

    def read(self, name: str) -> np.ndarray:
        """The host array of ``name``, made current first (a copy from the device, or a
        map, as the policy needs). Call between runs or from a step hook: on the thread
        that owns the device queue."""
        if self.policy is not None:
            self.policy.to_host(self, name)
        return self[name]

    def write(self, name: str, values: Any) -> None:
        """Overwrite the host array of ``name`` with ``values`` and make the device see
        them (a copy up, or a map around the write). Same threading rule as ``read``."""
        target = self[name]
        if self.policy is not None:
            self.policy.before_host_write(self, name)
        target[...] = values
        if self.policy is not None:
            self.policy.after_host_write(self, name)

    def snapshot(self) -> dict[str, np.ndarray]:
        """Current copies of every host array, for checkpoints and comparisons."""
        return {name: self.read(name).copy() for name in self._host}


class MemoryPolicy:
    """Where handles live, and the synchronisation a graph needs under that placement."""

    name = "none"

    def __init__(self, device: Any):
        self.device = device
        self._plans: dict[int, tuple[TaskGraphKey, MemoryPlan]] = {}

    def make_buffer(self, array: np.ndarray) -> Any:
        raise NotImplementedError

    def adopt(self, array: np.ndarray) -> tuple[np.ndarray, Any]:
        """The host array a handle keeps under this policy (``array`` itself, unless the
        policy must allocate the memory) and what kernels are given for it."""
        return array, self.make_buffer(array)

    def plan(self, graph: Any, store: DataStore) -> MemoryPlan:
        """The graph that runs under this policy, with its inserted tasks (cached)."""
        key = (tuple(graph.names), tuple(graph.swaps), frozenset(store.keys()))
        cached = self._plans.get(id(graph))
        if cached is not None and cached[0] == key:
            return cached[1]
        plan = self._make_plan(graph, store)
        self._plans[id(graph)] = (key, plan)
        return plan

    def _make_plan(self, graph: Any, store: DataStore) -> MemoryPlan:
        raise NotImplementedError

    def enter(self, plan: MemoryPlan, store: DataStore) -> None:
        """Bring the buffers to the state the plan expects at a step's start."""

    def to_host(self, store: DataStore, name: str) -> None:
        """Make the host array of ``name`` current."""

    def before_host_write(self, store: DataStore, name: str) -> None:
        """Prepare a write of ``name``'s host array outside any task."""

    def after_host_write(self, store: DataStore, name: str) -> None:
        """Make a host write of ``name`` visible to the device."""

    def swapped(self, a: str, b: str) -> None:
        """The store exchanged ``a`` and ``b``: exchange any per-handle state to match.
        (A plan's ``end_state`` already counts the swaps.)"""

    @staticmethod
    def _host_for_device(array: np.ndarray) -> np.ndarray:
        # A zero-sized buffer is not allowed in OpenCL; empty handles get one spare byte.
        return array if array.nbytes else np.zeros(1, dtype=np.uint8)


TaskGraphKey = tuple


class SharedPolicy(MemoryPolicy):
    """Zero-copy placement: each device buffer wraps the host array (``USE_HOST_PTR``).

    CPU tasks touch a handle only while it is mapped; the plan maps it before the first
    CPU task that needs it and unmaps it before a GPU task that may not run on a mapped
    buffer (one that writes it, or any task after the host wrote it). On an APU or PoCL's
    CPU device mapping returns the very same memory, so nothing is copied.
    """

    name = "shared"

    def __init__(self, device: Any):
        super().__init__(device)
        self._maps: dict[str, tuple[Any, bool]] = {}  # handle -> (mapped array, writable)
        self._restore: dict[str, Any] = {}  # map state to restore after a host write

    def make_buffer(self, array: np.ndarray) -> Any:
        import pyopencl as cl

        flags = cl.mem_flags.READ_WRITE | cl.mem_flags.USE_HOST_PTR
        return cl.Buffer(self.device.context, flags, hostbuf=self._host_for_device(array))

    def _make_plan(self, graph: Any, store: DataStore) -> MemoryPlan:
        return plan_maps(graph, set(store.keys()), self._map_task(store), self._unmap_task())

    def _map(self, queue: Any, store: DataStore, name: str, writable: bool, blocking: bool):
        import pyopencl as cl

        array = store[name]
        if array.nbytes == 0:
            return None
        # pyopencl types the flags as an IntEnum; their union is a plain int.
        flags = cast("cl.map_flags", cl.map_flags.READ | (cl.map_flags.WRITE if writable else 0))
        mapped, event = cl.enqueue_map_buffer(
            queue, store.buffer(name), flags, 0, array.shape, array.dtype, is_blocking=blocking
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

    def _unmap(self, queue: Any, name: str):
        held = self._maps.pop(name, None)
        return None if held is None else held[0].base.release(queue)

    def _map_task(self, store: DataStore):
        def factory(name: str, writable: bool):
            return lambda ctx: self._map(ctx.queue, store, name, writable, blocking=False)

        return factory

    def _unmap_task(self):
        return lambda name: lambda ctx: self._unmap(ctx.queue, name)

    def enter(self, plan: MemoryPlan, store: DataStore) -> None:
        queue = self.device.queue
        for name, want in plan.end_state.items():
            if name not in store:
                continue
            held = self._maps.get(name)
            if want == UNMAPPED and held is not None:
                self._unmap(queue, name)
            elif want != UNMAPPED and (held is None or (want == MAPPED_WRITE and not held[1])):
                if held is not None:
                    self._unmap(queue, name)
                self._map(queue, store, name, want == MAPPED_WRITE, blocking=True)
        queue.finish()

    def to_host(self, store: DataStore, name: str) -> None:
        if name in self._maps:
            return
        self._map(self.device.queue, store, name, False, blocking=True)
        self._unmap(self.device.queue, name)
        self.device.queue.finish()

    def before_host_write(self, store: DataStore, name: str) -> None:
        held = self._maps.get(name)
        if held is not None and held[1]:  # already mapped for writing
            self._restore[name] = "keep"
            return
        self._restore[name] = held  # unmapped (None), or mapped for reading
        if held is not None:
            self._unmap(self.device.queue, name)
        self._map(self.device.queue, store, name, True, blocking=True)

    def after_host_write(self, store: DataStore, name: str) -> None:
        previous = self._restore.pop(name)
        if previous == "keep":
            return
        self._unmap(self.device.queue, name)
        if previous is not None:
            self._map(self.device.queue, store, name, previous[1], blocking=True)
        self.device.queue.finish()


class SVMPolicy(MemoryPolicy):
    """Coherent zero-copy placement: each handle lives in fine-grained buffer SVM.

    Host and device address the same bytes, and the memory is coherent at every
    synchronisation point, so CPU tasks use a handle without a map as soon as the events
    of the kernels that wrote it have completed, which the scheduler waits on anyway.
    No task is inserted. The host arrays are allocated by the device
    (:meth:`DataStore.attach` copies each handle in); kernels get ``pyopencl.SVM``
    arguments where the other policies give buffers.

    Raises:
        GraphError: the device has no fine-grained buffer SVM (see
            :attr:`taskgraph.Device.fine_grain_svm`; :func:`shared_policy` falls back).
    """

    name = "svm"

    def __init__(self, device: Any):
        if not device.fine_grain_svm:
            raise GraphError(
                f"device {device.name!r} has no fine-grained buffer SVM; "
                "use SharedPolicy (mapped zero-copy buffers) or CopyPolicy"
            )
        super().__init__(device)

    def adopt(self, array: np.ndarray) -> tuple[np.ndarray, Any]:
        import pyopencl as cl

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

    def to_host(self, store: DataStore, name: str) -> None:
        # Coherent once the queue has drained (a run ends with it drained).
        self.device.queue.finish()

    def before_host_write(self, store: DataStore, name: str) -> None:
        self.device.queue.finish()


def shared_policy(device: Any) -> MemoryPolicy:
    """The zero-copy policy for ``device``: :class:`SVMPolicy` where it offers
    fine-grained buffer SVM, else :class:`SharedPolicy` (mapped host buffers)."""
    return SVMPolicy(device) if device.fine_grain_svm else SharedPolicy(device)


class CopyPolicy(MemoryPolicy):
    """Explicit copies: a device buffer beside each host array (a discrete GPU).

    The plan tracks which side of each part of a handle is valid and inserts ``h2d`` and
    ``d2h`` copies where the data flow crosses sides; both sides start equal (the buffers
    are created from the host arrays).
    """

    name = "copy"

    def __init__(self, device: Any):
        super().__init__(device)
        self._host_stale: set[str] = set()

    def make_buffer(self, array: np.ndarray) -> Any:
        import pyopencl as cl

        flags = cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR
        return cl.Buffer(self.device.context, flags, hostbuf=self._host_for_device(array))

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

    def after_host_write(self, store: DataStore, name: str) -> None:
        import pyopencl as cl

        host = store[name]
        if host.nbytes:
            cl.enqueue_copy(self.device.queue, store.buffer(name), host, is_blocking=True)

    def to_host(self, store: DataStore, name: str) -> None:
        if name not in self._host_stale:
            return
        import pyopencl as cl

        host = store[name]
        if host.nbytes:
            cl.enqueue_copy(self.device.queue, host, store.buffer(name), is_blocking=True)
