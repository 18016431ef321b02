"""The small-disc phases on CPU threads: the OpenCL kernels of grid.cl and small.cl in numba.

A second implementation of three phases of the step, for a placer that may put them on
CPU workers instead of the OpenCL device:

- :func:`grid_cells` + :func:`grid_sort` (or :func:`build_grid`, both at once): the grid
  build of grid.cl (count_cells, scan, scatter, order_cells), giving the same
  ``cell_start`` and ``sorted_idx`` (each cell's members ascending) and leaving
  its scratch counts zero, as order_cells does;
- :func:`collide_small` over a ``[lo, hi)`` range of discs: ``collide_small`` of
  small.cl, same neighbour order (the 3 x 3 cells row by row, members in ``sorted_idx``
  order), same float operations in the same order;
- :func:`integrate_small` over a ``[lo, hi)`` range of output slots:
  ``integrate_small`` of small.cl (symplectic Euler, walls, the permutation fused in, the
  compensated position pair).

Arithmetic is in the storage type: float32 arrays and float32 scalars give float32
operations (pass every REAL scalar as ``numpy.float32``, as the OpenCL kernels take
them), float64 gives float64. Constants are float32 literals, exact in both types except
the two slack factors, which only the compensated (float32-only) path uses. ``fastmath``
stays off: the TwoSum splits need IEEE rounding without re-association.

Where the OpenCL source relies on a fused multiply-add (``#pragma OPENCL FP_CONTRACT ON``
in ``pair_force_compensated``: the exact rounding errors ``a * b - fl(a b)`` and
``s - dist^2``), the fused result is formed exactly in float64 (:func:`_fma32`): the
product of two float32 numbers is exact in float64 and so is its difference from a
nearby float32 value, so one rounding to float32 gives the fused value bit for bit.

``compensated`` (bool) selects the COMPENSATED arithmetic (float32 only); ``shear``
stands for WITH_SHEAR: the simulation compiles the shear term only where ``k_t > 0``,
and ``k_t != 0`` switches it on here. Every function releases the GIL (``nogil``):
workers may run disjoint ``[lo, hi)`` ranges of one phase at once. Units as in
kernels.contact (SI in the simulation).
"""

from typing import Any

import numba
import numpy as np
from numba.core import types
from numba.extending import intrinsic

from kernels.grid_cpu import cell_coordinate

_F32 = np.float32


# -- the grid -----------------------------------------------------------------------------
@numba.njit(nogil=True, cache=True)
def grid_cells(pos, lo, hi, inv_cell, grid_w, grid_h, cell_of):
    """cell_of[i] = cy * grid_w + cx of disc i for i in [lo, hi) (count_cells's cell).

    pos (n, 2) REAL (length, from the box origin); inv_cell (1/length) in pos's dtype (a
    float32 inv_cell for float32 positions gives the OpenCL cells bit for bit); cell_of
    (n,) int32. Disjoint ranges may run on several threads.
    """
    for i in range(lo, hi):
        cx = cell_coordinate(pos[i, 0], inv_cell, grid_w)
        cy = cell_coordinate(pos[i, 1], inv_cell, grid_h)
        cell_of[i] = cy * grid_w + cx


@numba.njit(nogil=True, cache=True)
def grid_sort(cell_of, cell_count, cell_start, sorted_idx):
    """Counting sort of discs by cell_of (n,) int32; serial, O(n + n_cells).

    cell_count (at least n_cells) int32 scratch: its first n_cells entries are zeroed on
    entry and left zero on exit (what the OpenCL "blocks" build expects of its cell
    counts; the "chunks" build's histogram rows may be passed too). Fills cell_start
    (n_cells + 1,) int32, the exclusive prefix sum of the counts with n last, and
    sorted_idx (n,) int32, cell c's members ``sorted_idx[cell_start[c]:cell_start[c + 1]]``
    in ascending index: the OpenCL grid's result.
    """
    n = cell_of.shape[0]
    n_cells = cell_start.shape[0] - 1
    for c in range(n_cells):
        cell_count[c] = 0
    for i in range(n):
        cell_count[cell_of[i]] += 1
    running = 0
    for c in range(n_cells):
        cell_start[c] = running
        running += cell_count[c]
        cell_count[c] = 0
    cell_start[n_cells] = running
    # Filling in index order keeps each cell's members ascending; cell_count serves as
    # each cell's fill level and is zeroed behind it.
    for i in range(n):
        c = cell_of[i]
        sorted_idx[cell_start[c] + cell_count[c]] = i
        cell_count[c] += 1
    for i in range(n):
        cell_count[cell_of[i]] = 0


@numba.njit(nogil=True, cache=True)
def build_grid(pos, inv_cell, grid_w, grid_h, cell_of, cell_count, cell_start, sorted_idx):
    """The whole grid build on one thread: :func:`grid_cells` over all discs, then
    :func:`grid_sort`. Arguments as there; outputs cell_of, cell_start, sorted_idx."""
    grid_cells(pos, 0, pos.shape[0], inv_cell, grid_w, grid_h, cell_of)
    grid_sort(cell_of, cell_count, cell_start, sorted_idx)


# -- float helpers (common.cl) ------------------------------------------------------------
def _fma_intrinsic(typingctx, a, b, c):
    """fma(a, b, c): a * b + c rounded once (LLVM's llvm.fma), what PoCL's compiler makes
    of ``a * b + c`` under FP_CONTRACT; b and c are converted to a's float type first, as
    OpenCL C converts a literal to REAL."""
    if not all(isinstance(t, types.Float) for t in (a, b, c)):
        return None

    def codegen(context, builder, signature, args):
        real = signature.return_type
        x, y, z = (
            context.cast(builder, v, t, real) for v, t in zip(args, signature.args, strict=True)
        )
        return builder.fma(x, y, z)

    return a(a, b, c), codegen


# Any: mypy reads the intrinsic's call as the typing function's (typingctx first).
_fma: Any = intrinsic(_fma_intrinsic)


@numba.njit(nogil=True, cache=True, inline="always")
def _dot(ax, ay, bx, by):
    """dot((ax, ay), (bx, by)) as PoCL's builtin forms it: ax * bx + ay * by, unfused."""
    return ax * bx + ay * by


@numba.njit(nogil=True, cache=True, inline="always")
def _two_sum(a, b):
    """Knuth's TwoSum: (s, err) with s = fl(a + b), s + err == a + b exactly."""
    s = a + b
    b_virtual = s - a
    return s, (a - (s - b_virtual)) + (b - b_virtual)


@numba.njit(nogil=True, cache=True, inline="always")
def _pair_force(rx, ry, vx_i, vy_i, vx_j, vy_j, contact_distance, k, c, k_t):
    """common.cl's pair_force in the arguments' type: force on i from j at r = x_j - x_i."""
    zero = contact_distance - contact_distance
    dist2 = _dot(rx, ry, rx, ry)
    if dist2 >= contact_distance * contact_distance or dist2 == zero:
        return zero, zero
    dist = np.sqrt(dist2)
    nx = rx / dist
    ny = ry / dist
    overlap = contact_distance - dist
    wx = vx_j - vx_i
    wy = vy_j - vy_i
    vn = _dot(wx, wy, nx, ny)
    normal = -_fma(k, overlap, -(c * vn))
    fx = normal * nx
    fy = normal * ny
    if k_t != zero:
        fx = _fma(k_t, _fma(-vn, nx, wx), fx)
        fy = _fma(k_t, _fma(-vn, ny, wy), fy)
    return fx, fy


@numba.njit(nogil=True, cache=True, inline="always")
def _pair_force_compensated(
    xi, yi, lxi, lyi, xj, yj, lxj, lyj, rx, ry, exact_diff,
    vx_i, vy_i, vx_j, vy_j, contact_distance, contact_lo, k, c, k_t,
):  # fmt: skip
    """common.cl's pair_force_compensated in float32 (see there for the method)."""
    zero = _F32(0.0)
    dist2 = _dot(rx, ry, rx, ry)
    reach = contact_distance * _F32(1.000001)
    if dist2 >= reach * reach or dist2 == zero:
        return zero, zero
    hx = xj - xi
    hy = yj - yi
    lox = lxj - lxi
    loy = lyj - lyi
    if not exact_diff:
        _, ex = _two_sum(xj, -xi)
        _, ey = _two_sum(yj, -yi)
        lox += ex
        loy += ey
    sqx = hx * hx
    sqy = hy * hy
    sq_err_x = _fma(hx, hx, -sqx)
    sq_err_y = _fma(hy, hy, -sqy)
    s = sqx + sqy
    s_err = (sqx - (s - (s - sqx))) + (sqy - (s - sqx))
    two = _F32(2.0)
    s_lo = ((s_err + sq_err_x) + sq_err_y) + _dot(two * hx + lox, two * hy + loy, lox, loy)
    dist = np.sqrt(s)
    inv = _F32(1.0) / dist
    dist_lo = (_fma(-dist, dist, s) + s_lo) * (_F32(0.5) * inv)
    overlap = ((contact_distance - dist) - dist_lo) + contact_lo
    if not overlap > zero:
        return zero, zero
    scale = inv * _fma(-dist_lo, inv, _F32(1.0))
    nx = rx * scale
    ny = ry * scale
    wx = vx_j - vx_i
    wy = vy_j - vy_i
    vn = _dot(wx, wy, nx, ny)
    normal = -_fma(k, overlap, -(c * vn))
    fx = normal * nx
    fy = normal * ny
    if k_t != zero:
        fx = _fma(k_t, _fma(-vn, nx, wx), fx)
        fy = _fma(k_t, _fma(-vn, ny, wy), fy)
    return fx, fy


# -- collision ----------------------------------------------------------------------------
@numba.njit(nogil=True, cache=True)
def collide_small(
    lo, hi, pos, pos_lo, vel, cell_start, sorted_idx, inv_cell, grid_w, grid_h,
    radius, radius_lo, k, c_ss, k_t, compensated, force, nearest,
):  # fmt: skip
    """small.cl's collide_small for discs i in [lo, hi).

    pos, pos_lo, vel (n, 2) REAL (length, length/time; pos_lo read only when
    compensated); the grid of :func:`build_grid` or the OpenCL build (cell_start
    (n_cells + 1,), sorted_idx (n,) int32) over grid_w x grid_h cells, inv_cell
    (1/length); REAL scalars radius, radius_lo (length), k (force/length), c_ss and k_t
    (force/speed). Writes force[i] (n, 2) REAL, the sum of the pair forces on i (force),
    and nearest[i] (n,) REAL, the distance to its closest neighbour in the 3 x 3 cells
    (3 radii when none is nearer). Rows outside [lo, hi) are untouched.
    """
    zero = radius - radius
    contact_distance = radius + radius
    contact_lo = radius_lo + radius_lo
    far = _F32(2.0) * contact_distance
    for i in range(lo, hi):
        xi = pos[i, 0]
        yi = pos[i, 1]
        vx_i = vel[i, 0]
        vy_i = vel[i, 1]
        cx = cell_coordinate(xi, inv_cell, grid_w)
        cy = cell_coordinate(yi, inv_cell, grid_h)
        cx_lo = max(cx - 1, 0)
        cx_hi = min(cx + 1, grid_w - 1)
        fx = zero
        fy = zero
        nearest2 = _F32(9.0) * radius * radius
        lxi = zero
        lyi = zero
        lxj = zero
        lyj = zero
        if compensated:
            lxi = pos_lo[i, 0]
            lyi = pos_lo[i, 1]
        exact_diff = xi >= far and yi >= far
        for y in range(max(cy - 1, 0), min(cy + 1, grid_h - 1) + 1):
            row = y * grid_w
            # Cells cx_lo..cx_hi of one row are contiguous in sorted_idx.
            for p in range(cell_start[row + cx_lo], cell_start[row + cx_hi + 1]):
                j = sorted_idx[p]
                if j == i:
                    continue
                xj = pos[j, 0]
                yj = pos[j, 1]
                if compensated:
                    lxj = pos_lo[j, 0]
                    lyj = pos_lo[j, 1]
                    rx = (xj - xi) + (lxj - lxi)
                    ry = (yj - yi) + (lyj - lyi)
                else:
                    rx = xj - xi
                    ry = yj - yi
                d2 = _dot(rx, ry, rx, ry)
                if d2 < nearest2:
                    nearest2 = d2
                if compensated:
                    pfx, pfy = _pair_force_compensated(
                        xi, yi, lxi, lyi, xj, yj, lxj, lyj, rx, ry, exact_diff,
                        vx_i, vy_i, vel[j, 0], vel[j, 1], contact_distance, contact_lo,
                        k, c_ss, k_t,
                    )  # fmt: skip
                else:
                    pfx, pfy = _pair_force(
                        rx, ry, vx_i, vy_i, vel[j, 0], vel[j, 1], contact_distance, k, c_ss, k_t
                    )
                fx += pfx
                fy += pfy
        force[i, 0] = fx
        force[i, 1] = fy
        nearest[i] = np.sqrt(nearest2)


# -- integration --------------------------------------------------------------------------
@numba.njit(nogil=True, cache=True, inline="always")
def _wall_force(x, y, vx, vy, radius, box_w, box_h, k, c_wall):
    """common.cl's wall_force in the arguments' type."""
    fx = radius - radius
    fy = fx
    if x < radius:
        fx += _fma(k, radius - x, -(c_wall * vx))
    if x > box_w - radius:
        fx -= _fma(k, x - (box_w - radius), c_wall * vx)
    if y < radius:
        fy += _fma(k, radius - y, -(c_wall * vy))
    if y > box_h - radius:
        fy -= _fma(k, y - (box_h - radius), c_wall * vy)
    return fx, fy


@numba.njit(nogil=True, cache=True, inline="always")
def _wall_force_compensated(
    x, y, lx, ly, vx, vy, radius, radius_lo, box_w, box_h, right_lo, top_lo, k, c_wall
):
    """common.cl's wall_force_compensated in float32 (see there)."""
    zero = _F32(0.0)
    slack = _F32(1e-6)
    near_low = radius * (_F32(1.0) + slack)
    right = box_w - radius
    top = box_h - radius
    fx = zero
    fy = zero
    if x < near_low:
        overlap = ((radius - x) + radius_lo) - lx
        if overlap > zero:
            fx += _fma(k, overlap, -(c_wall * vx))
    if x > right * (_F32(1.0) - slack):
        overlap = ((x - right) + lx) - right_lo
        if overlap > zero:
            fx -= _fma(k, overlap, c_wall * vx)
    if y < near_low:
        overlap = ((radius - y) + radius_lo) - ly
        if overlap > zero:
            fy += _fma(k, overlap, -(c_wall * vy))
    if y > top * (_F32(1.0) - slack):
        overlap = ((y - top) + ly) - top_lo
        if overlap > zero:
            fy -= _fma(k, overlap, c_wall * vy)
    return fx, fy


@numba.njit(nogil=True, cache=True)
def integrate_small(
    lo, hi, pos, pos_lo, vel, force_ss, force_ls, perm, mass, dt, gx, gy, box_w, box_h,
    radius, radius_lo, right_lo, top_lo, k, c_wall, compensated,
    pos_out, pos_lo_out, vel_out, ids, ids_out,
):  # fmt: skip
    """small.cl's integrate_small for output slots q in [lo, hi): slot q takes disc
    i = perm[q], F = force_ss[i] + force_ls[i] + walls, v' = v + dt (F / mass + g),
    x' = x + dt v' (under compensated the pair TwoSum(x, dt v' + x_lo)).

    pos, pos_lo, vel, force_ss, force_ls (n, 2) REAL; perm, ids (n,) int32; REAL scalars
    mass (mass), dt (time), gx, gy (length/time^2), box_w, box_h, radius and the low parts
    radius_lo, right_lo, top_lo (length: kernels.opencl.wall_lows), k (force/length),
    c_wall (force/speed). Writes pos_out, vel_out (n, 2), ids_out (n,) and, when
    compensated, pos_lo_out (n, 2); none may alias an input.
    """
    for q in range(lo, hi):
        i = perm[q]
        x = pos[i, 0]
        y = pos[i, 1]
        vx = vel[i, 0]
        vy = vel[i, 1]
        if compensated:
            lx = pos_lo[i, 0]
            ly = pos_lo[i, 1]
            wx, wy = _wall_force_compensated(
                x, y, lx, ly, vx, vy, radius, radius_lo, box_w, box_h, right_lo, top_lo,
                k, c_wall,
            )  # fmt: skip
        else:
            wx, wy = _wall_force(x, y, vx, vy, radius, box_w, box_h, k, c_wall)
        fx = force_ss[i, 0] + force_ls[i, 0] + wx
        fy = force_ss[i, 1] + force_ls[i, 1] + wy
        vx_new = _fma(dt, fx / mass + gx, vx)
        vy_new = _fma(dt, fy / mass + gy, vy)
        vel_out[q, 0] = vx_new
        vel_out[q, 1] = vy_new
        if compensated:
            # The carried error joins this step's displacement before the hi part sees it.
            pos_out[q, 0], pos_lo_out[q, 0] = _two_sum(x, _fma(dt, vx_new, lx))
            pos_out[q, 1], pos_lo_out[q, 1] = _two_sum(y, _fma(dt, vy_new, ly))
        else:
            pos_out[q, 0] = _fma(dt, vx_new, x)
            pos_out[q, 1] = _fma(dt, vy_new, y)
        ids_out[q] = ids[i]
