"""Numba kernels for the large discs (CPU side of the heterogeneous scheme).

Array conventions: positions/velocities/forces (n, 2) contiguous float32 or
float64, positions relative to the box origin (length), velocities
(length/time), forces (force); radii and masses (n,) (length, mass). Arithmetic
is float64 whatever the storage type. All kernels are single-threaded and
release the GIL, so a caller may run disjoint ranges on several threads.

A position is the pair ``pos + pos_lo`` (both (n, 2), same dtype): with float32
storage ``pos_lo`` holds the rounding error of ``pos`` (``|pos_lo| <= ulp(pos) / 2``),
so slow motion far from the box corner is not lost; with float64 storage it is
zero. Kernels read ``float64(pos) + float64(pos_lo)``; ``integrate_large`` writes
both when asked to compensate. numba's ``fastmath`` stays off: the split relies on
IEEE rounding. Conversions are ``np.float64(...)``: numba types ``float()`` of a
float32 as float32, which would do the arithmetic in float32.
"""

import numba
import numpy as np

from kernels.contact import damping_coefficient, pair_force, reduced_mass, wall_force
from kernels.grid_cpu import cell_coordinate

# Extra reach, in cells, when mapping a bounding box to cells: the small discs'
# cells may have been computed in float32 on the device, whose rounding could
# put a touching disc just across a cell border from the float64 estimate.
_CELL_MARGIN = 1e-3


@numba.njit(nogil=True, cache=True)
def collide_large_small(
    lo,
    hi,
    pos_L,
    pos_L_lo,
    vel_L,
    rad_L,
    mass_L,
    pos_s,
    pos_s_lo,
    vel_s,
    radius_s,
    mass_s,
    cell_start,
    sorted_idx,
    inv_cell,
    grid_w,
    grid_h,
    k,
    zeta,
    k_t,
    force_s_local,
    force_L,
):
    """Contact forces between large discs lo..hi-1 and all small discs.

    Reuses the small discs' uniform grid (cell_start int32 (n_cells+1,),
    sorted_idx int32 (n_small,), inv_cell 1/length, grid_w x grid_h cells): for
    each large disc it scans the cells under its bounding box grown by the
    small radius (clamped to the grid), row by row, members in cell order.

    pos_L, pos_L_lo, vel_L (n_large, 2); rad_L, mass_L (n_large,); pos_s, pos_s_lo,
    vel_s (n_small, 2); radius_s, mass_s scalars; k (force/length), zeta damping ratio
    (c = 2 zeta sqrt(k m*) per pair), k_t viscous shear (force/speed, 0 = off).

    Output: force_s_local (n_small, 2) is zeroed entirely, then receives +F on
    each small disc; force_L[lo:hi] (n_large, 2) is overwritten with the sum of
    the exactly opposite -F. Rows of force_L outside lo..hi are untouched.
    Returns the deepest overlap (length) of these contacts, 0.0 when none.
    """
    force_s_local[:, :] = 0.0
    deepest = 0.0
    for b in range(lo, hi):
        x_L = np.float64(pos_L[b, 0]) + np.float64(pos_L_lo[b, 0])
        y_L = np.float64(pos_L[b, 1]) + np.float64(pos_L_lo[b, 1])
        vx_L = np.float64(vel_L[b, 0])
        vy_L = np.float64(vel_L[b, 1])
        contact_distance = rad_L[b] + radius_s
        c = damping_coefficient(k, zeta, reduced_mass(mass_L[b], mass_s))
        cx_lo = cell_coordinate((x_L - contact_distance) * inv_cell - _CELL_MARGIN, 1.0, grid_w)
        cx_hi = cell_coordinate((x_L + contact_distance) * inv_cell + _CELL_MARGIN, 1.0, grid_w)
        cy_lo = cell_coordinate((y_L - contact_distance) * inv_cell - _CELL_MARGIN, 1.0, grid_h)
        cy_hi = cell_coordinate((y_L + contact_distance) * inv_cell + _CELL_MARGIN, 1.0, grid_h)
        fx_L = 0.0
        fy_L = 0.0
        for cy in range(cy_lo, cy_hi + 1):
            row = cy * grid_w
            # Cells cx_lo..cx_hi of one row are contiguous in sorted_idx.
            for p in range(cell_start[row + cx_lo], cell_start[row + cx_hi + 1]):
                j = sorted_idx[p]
                x_s = np.float64(pos_s[j, 0]) + np.float64(pos_s_lo[j, 0])
                y_s = np.float64(pos_s[j, 1]) + np.float64(pos_s_lo[j, 1])
                dx = x_s - x_L
                dy = y_s - y_L
                d2 = dx * dx + dy * dy
                if d2 < contact_distance * contact_distance:
                    deepest = max(deepest, contact_distance - np.sqrt(d2))
                fx, fy = pair_force(
                    x_s,
                    y_s,
                    x_L,
                    y_L,
                    np.float64(vel_s[j, 0]),
                    np.float64(vel_s[j, 1]),
                    vx_L,
                    vy_L,
                    contact_distance,
                    k,
                    c,
                    k_t,
                )
                force_s_local[j, 0] += fx
                force_s_local[j, 1] += fy
                fx_L -= fx
                fy_L -= fy
        force_L[b, 0] = fx_L
        force_L[b, 1] = fy_L
    return deepest


@numba.njit(nogil=True, cache=True)
def merge_local_forces(local, lo, hi, out):
    """out[lo:hi] = local[0, lo:hi] + local[1, lo:hi] + ... in that order.

    local (G, n, 2) per-thread force buffers, out (n, 2) (force). Summing in a
    fixed order keeps the result bit for bit repeatable; disjoint lo..hi ranges
    may be merged on different threads.
    """
    n_local = local.shape[0]
    for i in range(lo, hi):
        fx = 0.0
        fy = 0.0
        for g in range(n_local):
            fx += local[g, i, 0]
            fy += local[g, i, 1]
        out[i, 0] = fx
        out[i, 1] = fy


@numba.njit(nogil=True, cache=True)
def collide_large_large(pos_L, pos_L_lo, vel_L, rad_L, mass_L, k, zeta, k_t, force_L):
    """Contact forces among the large discs by sort and sweep on x.

    pos_L, pos_L_lo, vel_L (n, 2) (length, length/time), rad_L, mass_L (n,) (length,
    mass); k (force/length), zeta damping ratio, k_t viscous shear (force/speed,
    0 = off). force_L (n, 2) is overwritten. Discs are swept in stable order of
    their left edge x - r, so the summation order (and result) is fixed; every
    pair force is applied equal and opposite. Returns the deepest overlap
    (length), 0.0 when no large discs touch.
    """
    n = pos_L.shape[0]
    force_L[:, :] = 0.0
    deepest = 0.0
    x = np.empty(n, np.float64)
    y = np.empty(n, np.float64)
    left = np.empty(n, np.float64)
    for i in range(n):
        x[i] = np.float64(pos_L[i, 0]) + np.float64(pos_L_lo[i, 0])
        y[i] = np.float64(pos_L[i, 1]) + np.float64(pos_L_lo[i, 1])
        left[i] = x[i] - rad_L[i]
    order = np.argsort(left, kind="mergesort")
    for a in range(n):
        i = order[a]
        x_i = x[i]
        y_i = y[i]
        right_i = x_i + rad_L[i]
        for b in range(a + 1, n):
            j = order[b]
            # Later discs start further right: none of them can reach i.
            if left[j] >= right_i:
                break
            contact_distance = rad_L[i] + rad_L[j]
            if abs(y[j] - y_i) >= contact_distance:
                continue
            dx = x[j] - x_i
            dy = y[j] - y_i
            d2 = dx * dx + dy * dy
            if d2 < contact_distance * contact_distance:
                deepest = max(deepest, contact_distance - np.sqrt(d2))
            c = damping_coefficient(k, zeta, reduced_mass(mass_L[i], mass_L[j]))
            fx, fy = pair_force(
                x_i,
                y_i,
                x[j],
                y[j],
                np.float64(vel_L[i, 0]),
                np.float64(vel_L[i, 1]),
                np.float64(vel_L[j, 0]),
                np.float64(vel_L[j, 1]),
                contact_distance,
                k,
                c,
                k_t,
            )
            force_L[i, 0] += fx
            force_L[i, 1] += fy
            force_L[j, 0] -= fx
            force_L[j, 1] -= fy
    return deepest


@numba.njit(nogil=True, cache=True)
def integrate_large(
    pos_L,
    pos_L_lo,
    vel_L,
    force_a,
    force_b,
    mass_L,
    rad_L,
    dt,
    gx,
    gy,
    box_w,
    box_h,
    k,
    zeta,
    compensate,
):
    """Symplectic Euler step of the large discs, in place.

    F = force_a + force_b + wall force (force_a: large-large, force_b: the
    large part of large-small; (n, 2), force). Walls damp with
    c_wall = 2 zeta sqrt(k m). Then v += dt (F / m + g), x += dt v (new v), all in
    float64 from x = pos_L + pos_L_lo. pos_L, pos_L_lo, vel_L (n, 2) updated;
    mass_L, rad_L (n,); dt (time); gx, gy (length/time^2); box_w, box_h (length);
    k (force/length). compensate (bool): store the new x as pos_L = x rounded to
    pos_L's dtype and pos_L_lo = the rest (so the pair keeps about 48 bits in
    float32); else pos_L = x and pos_L_lo is left as it is (zero, by the caller).
    """
    for i in range(pos_L.shape[0]):
        x = np.float64(pos_L[i, 0]) + np.float64(pos_L_lo[i, 0])
        y = np.float64(pos_L[i, 1]) + np.float64(pos_L_lo[i, 1])
        vx = np.float64(vel_L[i, 0])
        vy = np.float64(vel_L[i, 1])
        mass = mass_L[i]
        c_wall = damping_coefficient(k, zeta, mass)
        wx, wy = wall_force(x, y, vx, vy, rad_L[i], box_w, box_h, k, c_wall)
        fx = force_a[i, 0] + force_b[i, 0] + wx
        fy = force_a[i, 1] + force_b[i, 1] + wy
        vx += dt * (fx / mass + gx)
        vy += dt * (fy / mass + gy)
        vel_L[i, 0] = vx
        vel_L[i, 1] = vy
        x += dt * vx
        y += dt * vy
        pos_L[i, 0] = x
        pos_L[i, 1] = y
        if compensate:
            # x - (x rounded) is exact in float64; only its own float32 rounding is lost.
            pos_L_lo[i, 0] = x - np.float64(pos_L[i, 0])
            pos_L_lo[i, 1] = y - np.float64(pos_L[i, 1])
