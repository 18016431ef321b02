"""Hand-written, single-purpose numba DEM step for N identical discs: the reference that
hetsim's small-disc step is measured against (``hetsim bench``).

It does what one step of hetsim's small-disc path does, in the plainest fast form a
numba programmer would write for this one scene type, with nothing general about it:

1. cell list by counting sort: each thread counts its contiguous chunk of discs into its
   own histogram over the cells, a two-level parallel exclusive scan
   over it gives every (cell, thread) its first slot, and each thread scatters its chunk,
   so the members of a cell come out in ascending index (as in ``kernels.grid_cpu``);
2. one fused pass per disc (``prange``): the linear spring-dashpot force of every other
   disc in the 3 x 3 block of cells (``kernels.contact.pair_force``: no clipping, viscous
   shear ``k_t``), the walls of the box ``[0, box_w] x [0, box_h]``
   (``kernels.contact.wall_force``), gravity, and symplectic Euler
   ``v' = v + dt (F / m + g)``, ``x' = x + dt v'``, written to separate output arrays.

Units as in ``kernels.contact`` (SI in the simulation: m, m/s, kg, N/m, N s/m, s).
Arithmetic is float64 whatever the storage dtype; ``fastmath`` is off, so the reference is
not faster for licence the production kernels do not take. ``prange`` runs on numba's
threads (all cores unless ``numba.set_num_threads`` says otherwise). The functions are
pure: arrays and numbers in, arrays filled or returned; no state between calls.
"""

import numba
import numpy as np

from kernels.contact import damping_coefficient, pair_force, wall_force
from kernels.grid_cpu import cell_coordinate, grid_for


@numba.njit(parallel=True, cache=True)
def build_cell_list(pos, inv_cell, grid_w, grid_h, cell_of, counts, cell_start, sorted_idx):
    """Counting sort of the discs into cells, in parallel over ``chunks`` chunks.

    pos (n, 2) positions relative to the box origin (length); inv_cell (1/length).
    Filled: cell_of (n,) int32, each disc's cell ``cy * grid_w + cx``; counts
    (chunks * n_cells,) int32 scratch, chunk t's histogram at ``t * n_cells + c`` (its
    length sets ``chunks``; each chunk writes only its own, so no cache line is shared);
    cell_start (n_cells + 1,) int32, the exclusive prefix sum of the cell counts;
    sorted_idx (n,) int32, cell c's members ``sorted_idx[cell_start[c]:cell_start[c + 1]]``
    in ascending index.

    Four parallel regions: (1) chunk t zeroes its histogram and counts discs
    ``[n t / chunks, n (t + 1) / chunks)``; (2) the totals of cell ranges
    ``[n_cells t / chunks, n_cells (t + 1) / chunks)``, whose prefix is taken serially;
    (3) each cell range scanned from its offset, turning the histograms into every
    (chunk, cell)'s first slot; (4) each chunk scatters its discs.
    """
    n = pos.shape[0]
    n_cells = grid_w * grid_h
    chunks = counts.shape[0] // n_cells
    range_total = np.zeros(chunks + 1, np.int64)
    for t in numba.prange(chunks):
        own = t * n_cells
        for c in range(n_cells):
            counts[own + c] = 0
        for i in range(n * t // chunks, n * (t + 1) // chunks):
            cx = cell_coordinate(pos[i, 0], inv_cell, grid_w)
            cy = cell_coordinate(pos[i, 1], inv_cell, grid_h)
            c = cy * grid_w + cx
            cell_of[i] = c
            counts[own + c] += 1
    for t in numba.prange(chunks):
        total = 0
        for u in range(chunks):
            for c in range(n_cells * t // chunks, n_cells * (t + 1) // chunks):
                total += counts[u * n_cells + c]
        range_total[t + 1] = total
    for t in range(chunks):
        range_total[t + 1] += range_total[t]
    for t in numba.prange(chunks):
        running = range_total[t]
        for c in range(n_cells * t // chunks, n_cells * (t + 1) // chunks):
            cell_start[c] = running
            for u in range(chunks):
                members = counts[u * n_cells + c]
                counts[u * n_cells + c] = running  # from here on: chunk u's next slot
                running += members
    cell_start[n_cells] = n
    for t in numba.prange(chunks):
        own = t * n_cells
        for i in range(n * t // chunks, n * (t + 1) // chunks):
            e = own + cell_of[i]
            sorted_idx[counts[e]] = i
            counts[e] += 1


@numba.njit(parallel=True, cache=True)
def collide_integrate(
    pos,
    vel,
    radius,
    mass,
    k,
    zeta,
    k_t,
    dt,
    gx,
    gy,
    box_w,
    box_h,
    inv_cell,
    grid_w,
    grid_h,
    cell_start,
    sorted_idx,
    pos_out,
    vel_out,
):
    """Forces at the old state and symplectic Euler, one disc per ``prange`` iteration.

    pos, vel (n, 2) in length and length/time, relative to the box origin; radius
    (length) and mass (mass) of every disc; k (force/length), zeta damping ratio
    (c = 2 zeta sqrt(k m / 2) between discs, 2 zeta sqrt(k m) at walls), k_t viscous
    shear (force/speed, 0 = off), dt (time), gx, gy (length/time^2), box size (length);
    the cell list from :func:`build_cell_list`. Fills pos_out, vel_out (n, 2), which
    must not alias pos, vel.
    """
    n = pos.shape[0]
    c_ss = damping_coefficient(k, zeta, 0.5 * mass)
    c_wall = damping_coefficient(k, zeta, mass)
    contact_distance = 2.0 * radius
    for i in numba.prange(n):
        x_i = np.float64(pos[i, 0])
        y_i = np.float64(pos[i, 1])
        vx_i = np.float64(vel[i, 0])
        vy_i = np.float64(vel[i, 1])
        cx = cell_coordinate(x_i, inv_cell, grid_w)
        cy = cell_coordinate(y_i, inv_cell, grid_h)
        cx_lo = max(cx - 1, 0)
        cx_hi = min(cx + 1, grid_w - 1)
        fx = 0.0
        fy = 0.0
        for row_y in range(max(cy - 1, 0), min(cy + 1, grid_h - 1) + 1):
            row = row_y * grid_w
            # Cells cx_lo..cx_hi of one row are contiguous in sorted_idx.
            for p in range(cell_start[row + cx_lo], cell_start[row + cx_hi + 1]):
                j = sorted_idx[p]
                if j == i:
                    continue
                pfx, pfy = pair_force(
                    x_i,
                    y_i,
                    np.float64(pos[j, 0]),
                    np.float64(pos[j, 1]),
                    vx_i,
                    vy_i,
                    np.float64(vel[j, 0]),
                    np.float64(vel[j, 1]),
                    contact_distance,
                    k,
                    c_ss,
                    k_t,
                )
                fx += pfx
                fy += pfy
        wx, wy = wall_force(x_i, y_i, vx_i, vy_i, radius, box_w, box_h, k, c_wall)
        vx = vx_i + dt * ((fx + wx) / mass + gx)
        vy = vy_i + dt * ((fy + wy) / mass + gy)
        vel_out[i, 0] = vx
        vel_out[i, 1] = vy
        pos_out[i, 0] = x_i + dt * vx
        pos_out[i, 1] = y_i + dt * vy


class NumbaDEM:
    """The reference step with its scratch arrays allocated once (as hetsim's buffers are).

    Args:
        pos, vel: (n, 2) initial positions (relative to the box origin, length) and
            velocities (length/time); copied, in their dtype (float32 or float64).
        radius, mass: of every disc (length, mass).
        stiffness, zeta, shear: k (force/length), damping ratio, k_t (force/speed).
        dt: time step (time); gravity: (gx, gy) (length/time^2); box: (box_w, box_h).
        chunks: chunks of the parallel counting sort (default: numba's thread count).

    ``step()`` advances one step; ``pos`` and ``vel`` are the current state.
    """

    def __init__(
        self,
        pos,
        vel,
        radius,
        mass,
        stiffness,
        zeta,
        shear,
        dt,
        gravity,
        box,
        chunks=None,
    ):
        self.pos = np.ascontiguousarray(pos).copy()
        self.vel = np.ascontiguousarray(vel, dtype=self.pos.dtype).copy()
        self.params = (
            float(radius),
            float(mass),
            float(stiffness),
            float(zeta),
            float(shear),
            float(dt),
            float(gravity[0]),
            float(gravity[1]),
            float(box[0]),
            float(box[1]),
        )
        self.inv_cell, self.grid_w, self.grid_h = grid_for(box[0], box[1], radius)
        n, n_cells = len(self.pos), self.grid_w * self.grid_h
        chunks = numba.get_num_threads() if chunks is None else int(chunks)
        self.cell_of = np.empty(n, np.int32)
        self.counts = np.empty(max(1, chunks) * n_cells, np.int32)
        self.cell_start = np.empty(n_cells + 1, np.int32)
        self.sorted_idx = np.empty(n, np.int32)
        self.pos_out = np.empty_like(self.pos)
        self.vel_out = np.empty_like(self.vel)

    def step(self):
        """Advance one step (cell list, then the fused force and integration pass)."""
        build_cell_list(
            self.pos,
            self.inv_cell,
            self.grid_w,
            self.grid_h,
            self.cell_of,
            self.counts,
            self.cell_start,
            self.sorted_idx,
        )
        collide_integrate(
            self.pos,
            self.vel,
            *self.params,
            self.inv_cell,
            self.grid_w,
            self.grid_h,
            self.cell_start,
            self.sorted_idx,
            self.pos_out,
            self.vel_out,
        )
        self.pos, self.pos_out = self.pos_out, self.pos
        self.vel, self.vel_out = self.vel_out, self.vel

    def run(self, steps):
        """Advance ``steps`` steps."""
        for _ in range(steps):
            self.step()


def dem_step(pos, vel, radius, mass, stiffness, zeta, shear, dt, gravity, box):
    """One reference step: new ``(pos, vel)`` arrays from ``pos``, ``vel`` (n, 2), which
    are left unchanged; arguments and units as for :class:`NumbaDEM`."""
    dem = NumbaDEM(pos, vel, radius, mass, stiffness, zeta, shear, dt, gravity, box)
    dem.step()
    return dem.pos, dem.vel
