"""Data handles and the memory policies that place them.

A :class:`DataStore` maps handle names to host numpy arrays. A memory policy decides what
the OpenCL device sees for each handle, and which synchronisation tasks the graph needs
(``taskgraph.transfers``). The memory modes (:data:`MODES`, :func:`policy_for`):

* ``shared``, zero-copy memory (the seed's APU mode), only on a device that works on host
  memory in place (``CL_DEVICE_HOST_UNIFIED_MEMORY``: PoCL's CPU device, an APU):
  :class:`SVMPolicy` where the device has fine-grained buffer SVM (host and device use
  one allocation, coherent at every event, nothing mapped or copied), else
  :class:`SharedPolicy` (``USE_HOST_PTR`` buffers mapped for CPU use). Asked for on a
  device without unified memory (a discrete GPU) it is refused: there every map would
  copy the whole handle over the bus.
* ``mapped``, :class:`SharedPolicy` whatever the device: zero-copy where the memory is
  unified, a copy of the whole handle per map and unmap where it is not
  (``policy.zero_copy`` says which).
* ``copy``, :class:`CopyPolicy` (the seed's discrete-GPU mode): a device buffer beside
  each host array, which is pinned host memory (``ALLOC_HOST_PTR``, mapped once), and
  copies wherever the data flow crosses from one side to the other.

When no mode is given the default is ``shared`` where the device has zero-copy memory
and ``copy`` where it does not (:func:`resolve_mode` says why). Handles that only GPU
tasks use (``transfers.gpu_only_handles``) can be placed on the device alone under every
policy (``DataStore.attach(..., device_only=...)``): a plain device buffer, never mapped,
never pinned. The kernels and the tasks are the same under every policy; only the
buffers and the inserted tasks differ.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from typing import Any, cast

import numpy as np

from .errors import GraphError
from .transfers import MAPPED_WRITE, UNMAPPED, MemoryPlan, plan_copies, plan_maps, row_range

#: Alignment of host arrays; page alignment lets every OpenCL runtime use them in place.
HOST_ALIGNMENT = 4096

#: The memory modes a user chooses from (module docstring).
MODES = ("shared", "mapped", "copy")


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
    steps, for the graph's swaps (:meth:`swap`). Outside a run, read a handle through
    :meth:`read` (never the bare array, which may be stale on a discrete device) and write
    it through :meth:`write`.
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

    def attach(self, policy: MemoryPolicy, device_only: Iterable[str] = ()) -> None:
        """Give every handle, present and future, a device buffer under ``policy``.

        ``device_only`` names handles that only GPU tasks use (see
        ``transfers.gpu_only_handles``): they get a plain device buffer under every
        policy, and a plan in which a CPU task uses one is refused. A policy may move a
        handle's host array (SVM and pinned memory are allocated by the device): look
        arrays up after attaching, not before.
        """
        device_only = set(device_only)
        unknown = sorted(device_only - set(self._host))
        if unknown:
            raise GraphError(f"device_only names handles not in the data store: {unknown}")
        self.policy = policy
        policy.device_only = device_only
        self._buffers = {}
        for name, array in list(self._host.items()):
            self._host[name], self._buffers[name] = policy.adopt(array, name in device_only)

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
        """Raise :class:`GraphError` unless ``a`` and ``b`` are handles of one shape,
        dtype and placement."""
        for name in (a, b):
            if name not in self._host:
                raise GraphError(f"swapped handle {name!r} is not in the data store")
        x, y = self._host[a], self._host[b]
        if x.shape != y.shape or x.dtype != y.dtype:
            raise GraphError(
                f"handles {a!r} {x.shape} {x.dtype} and {b!r} {y.shape} {y.dtype} cannot "
                "swap: they differ in shape or dtype"
            )
        if self.policy is not None:
            only = self.policy.device_only
            if (a in only) != (b in only):
                inside = a if a in only else b
                raise GraphError(
                    f"handles {a!r} and {b!r} cannot swap: only {inside!r} is placed on "
                    "the device alone"
                )

    def read(self, name: str) -> np.ndarray:
        """The host array of ``name``, made current first (a copy from the device, or a
        map, which stays until the next run or write needs it undone, so the array stays
        valid to read). Call between runs or from a step hook: on the thread that owns
        the device queue."""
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


class SharedPolicy(MemoryPolicy):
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


def shared_refusal(device: Any) -> str:
    """Why ``shared`` cannot run on ``device`` (one line, naming it and the way out)."""
    return (
        f"memory mode 'shared' needs zero-copy memory, but device {device.name!r} has no "
        "host-unified memory (a discrete GPU: its buffers live in device memory, so every "
        "map would copy the whole handle); use mode 'copy', or 'mapped' (maps that copy "
        "on this device)"
    )


def shared_policy(device: Any) -> MemoryPolicy:
    """The zero-copy policy for ``device``: :class:`SVMPolicy` where it offers
    fine-grained buffer SVM, else :class:`SharedPolicy` (mapped host buffers).

    Raises:
        GraphError: the device has no host-unified memory (:func:`shared_refusal`).
    """
    if not device.zero_copy:
        raise GraphError(shared_refusal(device))
    return SVMPolicy(device) if device.fine_grain_svm else SharedPolicy(device)


def resolve_mode(mode: str | None, device: Any) -> tuple[str, str]:
    """The memory mode to run on ``device`` and why, as ``(mode, reason)``.

    ``mode`` None chooses: ``shared`` where the device has zero-copy memory, ``copy``
    where it has not. ``mapped`` on a device without zero-copy memory is allowed, and
    the reason says that its maps copy.

    Raises:
        GraphError: an unknown mode, or ``shared`` on a device without zero-copy memory.
    """
    if mode is not None and mode not in MODES:
        raise GraphError(f"memory mode must be one of {', '.join(MODES)}, got {mode!r}")
    if device is None:
        return mode or "shared", "no OpenCL device: every handle stays in host memory"
    unified = bool(device.zero_copy)
    if mode is None:
        if unified:
            how = "fine-grained SVM" if device.fine_grain_svm else "mapped buffers"
            return "shared", f"default: {device.name} has host-unified memory ({how})"
        return "copy", (
            f"default: {device.name} has no host-unified memory (a discrete GPU), so "
            "shared memory would copy every map"
        )
    if mode == "shared":
        if not unified:
            raise GraphError(shared_refusal(device))
        how = "fine-grained SVM" if device.fine_grain_svm else "mapped buffers"
        return mode, f"asked for; zero-copy through {how}"
    if mode == "mapped":
        if unified:
            return mode, "asked for; zero-copy maps (host-unified memory)"
        return mode, (
            f"asked for; {device.name} has no host-unified memory, so every map and "
            "unmap copies the whole handle"
        )
    return mode, "asked for; device buffers and explicit copies"


def policy_for(mode: str, device: Any) -> MemoryPolicy:
    """The policy of memory mode ``mode`` (:data:`MODES`) on ``device``."""
    resolve_mode(mode, device)  # refuses what cannot run
    if mode == "shared":
        return shared_policy(device)
    if mode == "mapped":
        return SharedPolicy(device)
    return CopyPolicy(device)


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
