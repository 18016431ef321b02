"""Host arrays and the store that names them: :class:`DataStore` maps handle names to
page-aligned numpy arrays and, once a memory policy is attached, to the device buffers the
policy gives them."""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import GraphError

if TYPE_CHECKING:
    from .policy import MemoryPolicy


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
