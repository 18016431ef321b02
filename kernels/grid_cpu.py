"""Uniform grid on the CPU (counting sort by cell), identical to the OpenCL build.

Grid over the box [0, box_w] x [0, box_h]: cell side `cell` (>= small disc
diameter), inv_cell = 1 / cell, grid_w = ceil(box_w / cell),
grid_h = ceil(box_h / cell). A disc at (x, y) lies in cell cy * grid_w + cx with
cx = clamp(floor(x * inv_cell), 0, grid_w - 1) (same for y; NaN maps to 0).

Result: cell_start int32 (n_cells + 1,), the exclusive prefix sum of the cell
counts, and sorted_idx int32 (n,); cell c holds
sorted_idx[cell_start[c]:cell_start[c + 1]] in ascending disc index.
"""

import math

import numba
import numpy as np

#: Cell side over the small disc diameter: a hair over one, so that two touching discs
#: on a cell border stay neighbours despite rounding of the cell coordinate.
CELL_OVER_DIAMETER = 1.0 + 1e-3


def cell_side(radius):
    """The grid's cell side (length) for small discs of ``radius``: the diameter times
    :data:`CELL_OVER_DIAMETER`."""
    return 2.0 * radius * CELL_OVER_DIAMETER


def grid_dims(box_w, box_h, cell):
    """Grid size (grid_w, grid_h) = (ceil(box_w / cell), ceil(box_h / cell)), ints."""
    return max(1, math.ceil(box_w / cell)), max(1, math.ceil(box_h / cell))


def grid_for(box_w, box_h, radius):
    """``(inv_cell, grid_w, grid_h)`` of the grid over a ``box_w`` x ``box_h`` box for
    small discs of ``radius`` (1/length, ints)."""
    cell = cell_side(radius)
    return (1.0 / cell, *grid_dims(box_w, box_h, cell))


def host_grid(pos, radius, box_w, box_h):
    """The simulation's grid of positions ``pos`` (n, 2) relative to the box origin
    (length), built on the CPU: ``(cell_start, sorted_idx, inv_cell, grid_w, grid_h)``
    (see :func:`build_grid_cpu`)."""
    inv_cell, grid_w, grid_h = grid_for(box_w, box_h, radius)
    cell_start, sorted_idx = build_grid_cpu(pos, inv_cell, grid_w, grid_h)
    return cell_start, sorted_idx, inv_cell, grid_w, grid_h


@numba.njit(nogil=True, cache=True)
def cell_coordinate(coord, inv_cell, cells_on_axis):
    """Clamped cell coordinate int of one position component (length * 1/length).

    The product is taken in the common type of coord and inv_cell: pass both as
    float32 to reproduce the float32 OpenCL grid bit for bit. Clamping happens
    before the int conversion so huge or NaN inputs cannot overflow.
    """
    scaled = np.floor(coord * inv_cell)
    if not scaled >= 0.0:  # also catches NaN
        return 0
    if scaled > cells_on_axis - 1:
        return cells_on_axis - 1
    return int(scaled)


@numba.njit(nogil=True, cache=True)
def build_grid_typed(pos, inv_cell, grid_w, grid_h):
    """Counting sort of discs into grid cells; numba core of build_grid_cpu.

    pos: (n, 2) float32/float64 positions relative to the box origin (length).
    inv_cell: 1 / cell (1/length), same dtype as pos for a bit-exact match with
    the OpenCL grid. Returns (cell_start int32 (grid_w*grid_h + 1,),
    sorted_idx int32 (n,)), members of each cell in ascending index.
    """
    n = pos.shape[0]
    n_cells = grid_w * grid_h
    cell_of = np.empty(n, np.int32)
    cell_start = np.zeros(n_cells + 1, np.int32)
    for i in range(n):
        cx = cell_coordinate(pos[i, 0], inv_cell, grid_w)
        cy = cell_coordinate(pos[i, 1], inv_cell, grid_h)
        cell = cy * grid_w + cx
        cell_of[i] = cell
        cell_start[cell + 1] += 1
    for c in range(n_cells):
        cell_start[c + 1] += cell_start[c]
    # Filling in index order keeps each cell's members ascending (stable sort).
    fill = cell_start[:n_cells].copy()
    sorted_idx = np.empty(n, np.int32)
    for i in range(n):
        cell = cell_of[i]
        sorted_idx[fill[cell]] = i
        fill[cell] += 1
    return cell_start, sorted_idx


def build_grid_cpu(pos, inv_cell, grid_w, grid_h):
    """Uniform grid of positions pos (n, 2) float32/float64 (length).

    inv_cell (1/length) is rounded to pos's dtype first, as the OpenCL kernel
    receives it, so the cells agree bit for bit. Returns
    (cell_start int32 (grid_w*grid_h + 1,), sorted_idx int32 (n,)).
    """
    pos = np.ascontiguousarray(pos)
    return build_grid_typed(pos, pos.dtype.type(inv_cell), int(grid_w), int(grid_h))
