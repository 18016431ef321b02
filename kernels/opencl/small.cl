/* Small-disc kernels: collision through the uniform grid and integration
 * (needs common.cl). Scalars typed REAL must be passed in the REAL type. */

/* force[i] = sum of pair forces on small disc i from every other small disc in
 * the 3 x 3 cells around it (clamped to the grid), summed row by row in cell
 * order, members in sorted_idx order: bit for bit repeatable.
 * nearest[i] = distance to the closest of those discs (3 radii when none is
 * nearer): the guard reads the deepest overlap from it at no extra pass.
 * pos, pos_lo, vel, force: (n) REAL2; nearest: (n) REAL; radius (length); k
 * (force/length); c_ss normal damping for the small-small reduced mass
 * (force/speed); k_t viscous shear (force/speed), used only when built
 * WITH_SHEAR. Under COMPENSATED positions are pos + pos_lo: the relative position
 * (pos[j] - pos[i]) + (pos_lo[j] - pos_lo[i]) keeps the digits the distance from the
 * corner cost, and a contact's overlap is formed in float pairs
 * (pair_force_compensated) against the contact distance 2 (radius + radius_lo),
 * radius_lo what the float radius misses. */
__kernel void collide_small(__global const REAL2 *pos, __global const REAL2 *pos_lo,
                            __global const REAL2 *vel, const int n,
                            __global const int *cell_start, __global const int *sorted_idx,
                            const REAL inv_cell, const int grid_w, const int grid_h,
                            const REAL radius, const REAL radius_lo, const REAL k,
                            const REAL c_ss, const REAL k_t, __global REAL2 *force,
                            __global REAL *nearest)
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
#ifdef COMPENSATED
    const REAL2 lo_i = pos_lo[i];
    const REAL contact_lo = radius_lo + radius_lo;
    /* Two or more contact distances from the corner, a touching neighbour's coordinates
     * are within a factor 2 of this disc's: pos[j] - pos[i] is exact (Sterbenz). */
    const REAL far = (REAL)2 * contact_distance;
    const bool exact_diff = x_i.x >= far && x_i.y >= far;
#endif
    for (int y = max(cy - 1, 0); y <= min(cy + 1, grid_h - 1); ++y) {
        const int row = y * grid_w;
        /* Cells cx_lo..cx_hi of one row are contiguous in sorted_idx. */
        const int end = cell_start[row + cx_hi + 1];
        for (int p = cell_start[row + cx_lo]; p < end; ++p) {
            const int j = sorted_idx[p];
            if (j == i)
                continue;
#ifdef COMPENSATED
            /* Every candidate, not only those near contact: a branch on the distance
             * cost more than the load in dense packings (measured). */
            const REAL2 x_j = pos[j];
            const REAL2 lo_j = pos_lo[j];
            const REAL2 r = (x_j - x_i) + (lo_j - lo_i);
#else
            const REAL2 r = pos[j] - x_i;
#endif
            const REAL d2 = dot(r, r);
            if (d2 < nearest2)  /* not fmin(): PoCL's is a library call */
                nearest2 = d2;
#ifdef COMPENSATED
            f += pair_force_compensated(x_i, lo_i, x_j, lo_j, r, exact_diff, v_i, vel[j],
                                        contact_distance, contact_lo, k, c_ss, k_t);
#else
            f += pair_force(r, v_i, vel[j], contact_distance, k, c_ss, k_t);
#endif
        }
    }
    force[i] = f;
    nearest[i] = sqrt(nearest2);
}

/* Symplectic Euler with the Z-order reordering fused in: output slot q takes
 * disc i = perm[q]; F = force_ss[i] + force_ls[i] + walls(pos[i], vel[i]);
 * v = vel[i] + dt (F / mass + g); x = pos[i] + dt v. pos_out, pos_lo_out, vel_out,
 * ids_out must not alias the inputs. With perm = identity it is plain integration.
 * mass (mass), dt (time), gx, gy (length/time^2), box_w, box_h, radius
 * (length), k (force/length), c_wall = 2 zeta sqrt(k mass) (force/speed).
 * Under COMPENSATED the position is the pair pos + pos_lo: x + dt v is split by
 * TwoSum into pos_out (the rounded sum) and pos_lo_out (its exact rounding error),
 * and the walls see the pair and the radius as radius + radius_lo (right_lo, top_lo:
 * see wall_force_compensated). Without it, pos_lo, pos_lo_out and the *_lo scalars
 * are ignored. */
__kernel void integrate_small(__global const REAL2 *pos, __global const REAL2 *pos_lo,
                              __global const REAL2 *vel, __global const REAL2 *force_ss,
                              __global const REAL2 *force_ls, __global const int *perm,
                              const int n, const REAL mass, const REAL dt, const REAL gx,
                              const REAL gy, const REAL box_w, const REAL box_h,
                              const REAL radius, const REAL radius_lo, const REAL right_lo,
                              const REAL top_lo, const REAL k, const REAL c_wall,
                              __global REAL2 *pos_out, __global REAL2 *pos_lo_out,
                              __global REAL2 *vel_out, __global const int *ids,
                              __global int *ids_out)
{
    const int q = get_global_id(0);
    if (q >= n)
        return;
    const int i = perm[q];
    const REAL2 x = pos[i];
    const REAL2 v = vel[i];
#ifdef COMPENSATED
    const REAL2 x_lo = pos_lo[i];
    const REAL2 f = force_ss[i] + force_ls[i]
                    + wall_force_compensated(x, x_lo, v, radius, radius_lo, box_w, box_h,
                                             right_lo, top_lo, k, c_wall);
    const REAL2 v_new = v + dt * (f / mass + (REAL2)(gx, gy));
    vel_out[q] = v_new;
    /* The carried error joins this step's displacement before the hi part sees it. */
    REAL2 err;
    pos_out[q] = two_sum(x, dt * v_new + x_lo, &err);
    pos_lo_out[q] = err;
#else
    const REAL2 f = force_ss[i] + force_ls[i]
                    + wall_force(x, v, radius, box_w, box_h, k, c_wall);
    const REAL2 v_new = v + dt * (f / mass + (REAL2)(gx, gy));
    vel_out[q] = v_new;
    pos_out[q] = x + dt * v_new;
#endif
    ids_out[q] = ids[i];
}
