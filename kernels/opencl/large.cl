/* Large-disc kernels on the OpenCL device (needs common.cl): the second implementation
 * of two phases that kernels/large.py runs on CPU workers. One work item per large disc.
 *
 * Buffers: pos, pos_lo, vel, force* (n) REAL2; rad, rad_lo, mass (n) REAL. Under
 * COMPENSATED a position is the pair pos + pos_lo and a radius the pair rad + rad_lo
 * (rad_lo what the float radius misses of the float64 one); without it pos_lo and rad_lo
 * are ignored (pass any buffers of the right size). Scalars typed REAL must be passed in
 * the REAL type. Units as in common.cl (SI in the simulation). */

/* Scalar TwoSum: returns fl(a + b) and sets *err to its exact rounding error. */
inline REAL two_sum_scalar(const REAL a, const REAL b, REAL *err)
{
    const REAL s = a + b;
    const REAL b_virtual = s - a;
    *err = (a - (s - b_virtual)) + (b - b_virtual);
    return s;
}

/* force[i] = sum over every other large disc j, in index order, of the pair force on i
 * from j (pair_force / pair_force_compensated, contact distance rad[i] + rad[j], damping
 * c = 2 zeta sqrt(k m*) for the pair's reduced mass m*); the sum is O(n^2), a few
 * hundred discs. The force on j from i is the exact negation of the one on i from j, so
 * the total momentum is kept bit for bit. deepest[i] = the deepest overlap (length) of
 * disc i's contacts, 0 when none: the guard's value is their maximum. k (force/length),
 * zeta damping ratio, k_t viscous shear (force/speed, used WITH_SHEAR). */
__kernel void collide_large_large(__global const REAL2 *pos, __global const REAL2 *pos_lo,
                                  __global const REAL2 *vel, __global const REAL *rad,
                                  __global const REAL *rad_lo, __global const REAL *mass,
                                  const int n, const REAL k, const REAL zeta, const REAL k_t,
                                  __global REAL2 *force, __global REAL *deepest)
{
    const int i = get_global_id(0);
    if (i >= n)
        return;
    const REAL2 x_i = pos[i];
    const REAL2 v_i = vel[i];
    const REAL r_i = rad[i];
    const REAL m_i = mass[i];
#ifdef COMPENSATED
    const REAL2 lo_i = pos_lo[i];
    const REAL r_lo_i = rad_lo[i];
#endif
    REAL2 f = (REAL2)((REAL)0, (REAL)0);
    REAL deep = (REAL)0;
    for (int j = 0; j < n; ++j) {
        if (j == i)
            continue;
        const REAL2 x_j = pos[j];
        const REAL contact_distance = r_i + rad[j];
#ifdef COMPENSATED
        const REAL2 lo_j = pos_lo[j];
        const REAL2 r = (x_j - x_i) + (lo_j - lo_i);
        /* pair_force_compensated's own first test, on one axis: most pairs stop here. */
        const REAL reach = contact_distance * (REAL)1.000001;
#else
        const REAL2 r = x_j - x_i;
        const REAL reach = contact_distance;
#endif
        if (fabs(r.x) >= reach || fabs(r.y) >= reach)
            continue;
        const REAL d2 = dot(r, r);
        if (d2 < contact_distance * contact_distance) {
            const REAL overlap = contact_distance - sqrt(d2);
            if (overlap > deep)
                deep = overlap;
        }
        const REAL m_j = mass[j];
        const REAL c = (REAL)2 * zeta * sqrt(k * (m_i * m_j / (m_i + m_j)));
#ifdef COMPENSATED
        REAL contact_err;
        two_sum_scalar(r_i, rad[j], &contact_err);
        const REAL contact_lo = contact_err + (r_lo_i + rad_lo[j]);
        /* exact_diff false: x_j - x_i always gets its TwoSum error (discs anywhere). */
        f += pair_force_compensated(x_i, lo_i, x_j, lo_j, r, false, v_i, vel[j],
                                    contact_distance, contact_lo, k, c, k_t);
#else
        f += pair_force(r, v_i, vel[j], contact_distance, k, c, k_t);
#endif
    }
    force[i] = f;
    deepest[i] = deep;
}

/* Symplectic Euler of the large discs, in place: F = force_a[i] + force_b[i] + walls
 * (c_wall = 2 zeta sqrt(k m)); v += dt (F / m + g); x += dt v (the new v). force_a the
 * large-large, force_b the large part of the large-small force. dt (time), gx, gy
 * (length/time^2), box_w, box_h (length), k (force/length), zeta damping ratio.
 * Under COMPENSATED the new position is split by TwoSum into pos (the rounded sum) and
 * pos_lo (its rounding error), and the walls see the position pair, the radius pair and
 * the box as box_w + box_w_lo, box_h + box_h_lo (what the float box misses); the walls'
 * right and top limits are formed as pairs from those. Without it box_*_lo are ignored. */
__kernel void integrate_large(__global REAL2 *pos, __global REAL2 *pos_lo, __global REAL2 *vel,
                              __global const REAL2 *force_a, __global const REAL2 *force_b,
                              __global const REAL *mass, __global const REAL *rad,
                              __global const REAL *rad_lo, const int n, const REAL dt,
                              const REAL gx, const REAL gy, const REAL box_w, const REAL box_h,
                              const REAL box_w_lo, const REAL box_h_lo, const REAL k,
                              const REAL zeta)
{
    const int i = get_global_id(0);
    if (i >= n)
        return;
    const REAL2 x = pos[i];
    const REAL2 v = vel[i];
    const REAL m = mass[i];
    const REAL radius = rad[i];
    const REAL c_wall = (REAL)2 * zeta * sqrt(k * m);
#ifdef COMPENSATED
    const REAL2 x_lo = pos_lo[i];
    const REAL radius_lo = rad_lo[i];
    /* (box_w + box_w_lo) - (radius + radius_lo) = fl(box_w - radius) + right_lo. */
    REAL right_err, top_err;
    two_sum_scalar(box_w, -radius, &right_err);
    two_sum_scalar(box_h, -radius, &top_err);
    const REAL right_lo = right_err + (box_w_lo - radius_lo);
    const REAL top_lo = top_err + (box_h_lo - radius_lo);
    const REAL2 f = force_a[i] + force_b[i]
                    + wall_force_compensated(x, x_lo, v, radius, radius_lo, box_w, box_h,
                                             right_lo, top_lo, k, c_wall);
    const REAL2 v_new = v + dt * (f / m + (REAL2)(gx, gy));
    vel[i] = v_new;
    REAL2 err;
    pos[i] = two_sum(x, dt * v_new + x_lo, &err);
    pos_lo[i] = err;
#else
    const REAL2 f = force_a[i] + force_b[i] + wall_force(x, v, radius, box_w, box_h, k, c_wall);
    const REAL2 v_new = v + dt * (f / m + (REAL2)(gx, gy));
    vel[i] = v_new;
    pos[i] = x + dt * v_new;
#endif
}
