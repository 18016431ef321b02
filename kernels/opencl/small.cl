/* Small-disc kernels: collision through the uniform grid and integration
 * (needs common.cl). Scalars typed REAL must be passed in the REAL type. */

/* force[i] = sum of pair forces on small disc i from every other small disc in
 * the 3 x 3 cells around it (clamped to the grid), summed row by row in cell
 * order, members in sorted_idx order: bit for bit repeatable.
 * nearest[i] = distance to the closest of those discs (3 radii when none is
 * nearer): the guard reads the deepest overlap from it at no extra pass.
 * pos, vel, force: (n) REAL2; nearest: (n) REAL; radius (length); k
 * (force/length); c_ss normal damping for the small-small reduced mass
 * (force/speed); k_t viscous shear (force/speed), used only when built
 * WITH_SHEAR. */
__kernel void collide_small(__global const REAL2 *pos, __global const REAL2 *vel, const int n,
                            __global const int *cell_start, __global const int *sorted_idx,
                            const REAL inv_cell, const int grid_w, const int grid_h,
                            const REAL radius, const REAL k, const REAL c_ss, const REAL k_t,
                            __global REAL2 *force, __global REAL *nearest)
{
    const int i = get_global_id(0);
    if (i >= n)
        return;
    const REAL2 x_i = pos[i];
    const REAL2 v_i = vel[i];
    const int cx = cell_coordinate(x_i.x, inv_cell, grid_w);
    const int cy = cell_coordinate(x_i.y, inv_cell, grid_h);
    const int cx_lo = max(cx - 1, 0);
    const int cx_hi = min(cx + 1, grid_w - 1);
    const REAL contact_distance = radius + radius;
    REAL2 f = (REAL2)((REAL)0, (REAL)0);
    REAL nearest2 = (REAL)9 * radius * radius;
    for (int y = max(cy - 1, 0); y <= min(cy + 1, grid_h - 1); ++y) {
        const int row = y * grid_w;
        /* Cells cx_lo..cx_hi of one row are contiguous in sorted_idx. */
        const int end = cell_start[row + cx_hi + 1];
        for (int p = cell_start[row + cx_lo]; p < end; ++p) {
            const int j = sorted_idx[p];
            if (j == i)
                continue;
            const REAL2 x_j = pos[j];
            const REAL2 r = x_j - x_i;
            const REAL d2 = dot(r, r);
            if (d2 < nearest2)  /* not fmin(): PoCL's is a library call */
                nearest2 = d2;
            f += pair_force(x_i, v_i, x_j, vel[j], contact_distance, k, c_ss, k_t);
        }
    }
    force[i] = f;
    nearest[i] = sqrt(nearest2);
}

/* Symplectic Euler with the Z-order reordering fused in: output slot q takes
 * disc i = perm[q]; F = force_ss[i] + force_ls[i] + walls(pos[i], vel[i]);
 * v = vel[i] + dt (F / mass + g); x = pos[i] + dt v. pos_out, vel_out, ids_out
 * must not alias the inputs. With perm = identity it is plain integration.
 * mass (mass), dt (time), gx, gy (length/time^2), box_w, box_h, radius
 * (length), k (force/length), c_wall = 2 zeta sqrt(k mass) (force/speed). */
__kernel void integrate_small(__global const REAL2 *pos, __global const REAL2 *vel,
                              __global const REAL2 *force_ss, __global const REAL2 *force_ls,
                              __global const int *perm, const int n, const REAL mass,
                              const REAL dt, const REAL gx, const REAL gy, const REAL box_w,
                              const REAL box_h, const REAL radius, const REAL k,
                              const REAL c_wall, __global REAL2 *pos_out,
                              __global REAL2 *vel_out, __global const int *ids,
                              __global int *ids_out)
{
    const int q = get_global_id(0);
    if (q >= n)
        return;
    const int i = perm[q];
    const REAL2 x = pos[i];
    const REAL2 v = vel[i];
    const REAL2 f = force_ss[i] + force_ls[i]
                    + wall_force(x, v, radius, box_w, box_h, k, c_wall);
    const REAL2 v_new = v + dt * (f / mass + (REAL2)(gx, gy));
    vel_out[q] = v_new;
    pos_out[q] = x + dt * v_new;
    ids_out[q] = ids[i];
}
