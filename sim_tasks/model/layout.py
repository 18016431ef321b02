"""What a device decides about the step graph, and the kernel launches declared for it.

:class:`DeviceLayout` is the step graph's one device fact: the shape of the grid build and
the guard's reduction (``kernels.opencl.shape_for``). :class:`KernelCall` declares one
kernel launch of a GPU task. :func:`grid_scratch` and :func:`grid_calls` are the grid
build of each shape (grid.cl): on a CPU device by chunks of discs, no atomics; on a GPU by
atomics and work-group scans.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from kernels import opencl as cl_kernels
from taskgraph import GraphError, In, InOut, Out


@dataclass(frozen=True)
class DeviceLayout:
    """How the grid build and the guard's reduction are shaped for a device
    (``kernels.opencl.shape_for``): ``chunks`` (serial loops over chunks, no atomics, a
    CPU device, one share per compute unit) or ``blocks`` (atomics and work-groups of
    ``group`` items in local memory, a GPU; any shape but ``chunks`` is taken as it).
    Without a device: chunks on one compute unit."""

    shape: str = "chunks"
    group: int = 1
    compute_units: int = 1

    def as_dict(self) -> dict[str, Any]:
        """What a run records of it (``profiles.RunDescription.grid_layout``)."""
        return {"shape": self.shape, "group": self.group, "compute_units": self.compute_units}

    @classmethod
    def recorded(
        cls, layout: Mapping[str, Any] | None, handles: Mapping[str, Sequence[int]]
    ) -> DeviceLayout:
        """The layout a recorded run's graph was built with: ``layout`` as
        :meth:`as_dict` wrote it; for a recording without one, read off its handles'
        ``[nbytes, rows]`` (``run.structure["handles"]``): ``chunk_count`` means chunks,
        a row per compute unit; anything else the atomic build (what every device ran
        before the chunked one). Raises ``GraphError`` naming a malformed entry."""
        if layout is not None:
            try:
                return cls(str(layout["shape"]), int(layout["group"]), int(layout["compute_units"]))
            except (KeyError, TypeError, ValueError):
                raise GraphError(
                    f"grid_layout: expected shape, group and compute_units, got {layout!r}"
                ) from None
        if "chunk_count" in handles and "cell_start" in handles:
            cells = max(1, int(handles["cell_start"][1]) - 1)
            return cls("chunks", 1, max(1, int(handles["chunk_count"][1]) // cells))
        return cls("blocks", cl_kernels.MAX_GROUP_SIZE, 1)

    @classmethod
    def of(cls, device: Any) -> DeviceLayout:
        """The layout of a ``taskgraph.Device`` (or of no device, for None)."""
        if device is None:
            return cls()
        cl_device = device.cl_device
        return cls(
            cl_kernels.shape_for(cl_device),
            cl_kernels.group_size([cl_device]),
            cl_device.max_compute_units,
        )


@dataclass(frozen=True)
class KernelCall:
    """One kernel launch of a GPU task: the kernel's name, its arguments in order
    (``taskgraph.In``/``Out``/``InOut``/``Unused`` for buffers, numpy scalars), and its
    size: ``items`` work items in groups of the kernel's preferred size (element-wise),
    ``groups`` work-groups of ``DeviceLayout.group`` items, or ``items`` items in groups
    of ``local`` (the chunked kernels), from the program ``program`` names."""

    kernel: str
    args: tuple[Any, ...]
    items: int = 0
    groups: int | None = None
    local: int | None = None
    #: which program holds the kernel: ``small`` (``kernels.opencl.build_program``) or
    #: ``large`` (``build_large_program``)
    program: str = "small"


def grid_scratch(
    layout: DeviceLayout, n: int, n_cells: int, rows: int
) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """The grid build's scratch handles for ``n`` discs in ``n_cells`` cells, by shape
    (grid.cl): ``rows`` histogram rows of the cells (ints) for "chunks"; for "blocks" the
    cell counts and each disc's rank in its cell and slot before the in-cell sort."""
    i32 = np.dtype(np.int32)
    if layout.shape == "chunks":
        return {"chunk_count": ((rows * n_cells,), i32)}
    return {
        "rank_in_cell": ((n,), i32),
        "cell_count": ((n_cells,), i32),
        "scattered_idx": ((n,), i32),
    }


def grid_calls(
    layout: DeviceLayout,
    n: int,
    inv_cell: Any,
    grid_w: int,
    grid_h: int,
    rows: int,
    parts: int,
    range_len: int,
) -> list[KernelCall]:
    """The grid build's kernel launches (grid.cl's sequences) for ``n`` discs in a
    ``grid_w`` x ``grid_h`` grid: ``inv_cell`` (1/length) in the run's real type; "chunks":
    ``rows`` chunks of discs and ``parts`` ranges of ``range_len`` cells; "blocks":
    ``parts`` scan blocks."""
    i32 = np.int32
    cells, w, h = i32(grid_w * grid_h), i32(grid_w), i32(grid_h)
    if layout.shape == "chunks":
        i_rows, i_len = i32(rows), i32(range_len)
        local = cl_kernels.chunk_local_size(parts, layout.compute_units)
        # One work item per chunk of discs: work-groups of one, so each chunk may go to a
        # compute unit of its own.
        counted = (In("pos_s"), i32(n), inv_cell, w, h, i_rows, Out("cell_of"))
        return [
            KernelCall("count_chunks", (*counted, Out("chunk_count")), rows, local=1),
            KernelCall("chunk_totals", (In("chunk_count"), cells, i_rows, i_len,
                       Out("scan_sum")), parts, local=local),
            KernelCall("chunk_scan", (InOut("chunk_count"), cells, i_rows, i_len,
                       In("scan_sum"), Out("cell_start")), parts, local=local),
            KernelCall("scatter_chunks", (In("cell_of"), i32(n), cells, i_rows,
                       InOut("chunk_count"), Out("sorted_idx")), rows, local=1),
        ]  # fmt: skip
    # cell_count is Out: counted up from zero, which it is at every step's start (it
    # starts so, and order_cells zeroes each count after the scan has read it;
    # Simulation.run zeroes it again after a failed run): no value enters the task.
    count = (In("pos_s"), i32(n), inv_cell, w, h, Out("cell_of"))
    scatter = (In("cell_of"), In("rank_in_cell"), In("cell_start"), i32(n))
    order = (In("cell_of"), In("cell_start"), In("scattered_idx"), i32(n))
    return [
        KernelCall("count_cells", (*count, Out("rank_in_cell"), Out("cell_count")), n),
        KernelCall("scan_blocks", (In("cell_count"), cells, Out("cell_start"),
                   Out("scan_sum")), groups=parts),
        KernelCall("add_block_offsets", (InOut("cell_start"), cells, In("scan_sum")),
                   groups=parts),
        KernelCall("scatter", (*scatter, Out("scattered_idx")), n),
        KernelCall("order_cells", (*order, Out("sorted_idx"), InOut("cell_count")), n),
    ]  # fmt: skip
