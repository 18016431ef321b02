/* Shared definitions for the hetsim OpenCL kernels.
 *
 * REAL / REAL2 are float / float2 or double / double2 (set by build_program);
 * a REAL2 buffer has the memory layout of a contiguous (n, 2) numpy array.
 * Positions are relative to the box origin: the box is [0, box_w] x [0, box_h].
 *
 * Built with COMPENSATED (float only), a position is the pair pos + pos_lo: pos the
 * float32 value, pos_lo the rounding error it carries (|pos_lo| <= ulp(pos) / 2), so
 * steps far under an ulp of pos still add up. Cells come from pos alone; relative
 * positions, wall overlaps and the integration use both. Without it, pos_lo arguments
 * are ignored. The pair arithmetic needs IEEE rounding without re-association: never
 * build with -cl-fast-relaxed-math or -cl-unsafe-math-optimizations.
 */
#ifdef REAL_IS_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif

#ifndef REAL
#define REAL float
#define REAL2 float2
#endif

/* Clamped cell coordinate of one position component: clamp(floor(x * inv_cell),
 * 0, cells_on_axis - 1), NaN -> 0. Clamping before the int conversion keeps huge
 * inputs from overflowing. Same result as kernels.grid_cpu.cell_coordinate; the
 * truncating conversion is floor once negatives are out, and PoCL's floor() is a
 * library call that made it the largest cost of count_cells. */
inline int cell_coordinate(const REAL coord, const REAL inv_cell, const int cells_on_axis)
{
    const REAL scaled = coord * inv_cell;
    if (!(scaled >= (REAL)0))
        return 0;
    if (scaled >= (REAL)(cells_on_axis - 1))
        return cells_on_axis - 1;
    return (int)scaled;
}

/* Knuth's TwoSum: returns s = fl(a + b) and sets *err so that s + *err == a + b
 * exactly (round to nearest, no overflow; any magnitudes). */
inline REAL2 two_sum(const REAL2 a, const REAL2 b, REAL2 *err)
{
    const REAL2 s = a + b;
    const REAL2 b_virtual = s - a;
    *err = (a - (s - b_virtual)) + (b - b_virtual);
    return s;
}

/* Linear spring-dashpot force on disc i from disc j (zero when not touching):
 * F_i = -(k delta - c vn) n [+ k_t (v_ij - vn n) under WITH_SHEAR], with
 * r = r_ij = x_j - x_i (length), n = r_ij / |r_ij|, delta = contact_distance - |r_ij|,
 * v_ij = v_j - v_i, vn = v_ij . n. The normal part is not clipped at zero. */
inline REAL2 pair_force(const REAL2 r, const REAL2 v_i, const REAL2 v_j,
                        const REAL contact_distance, const REAL k, const REAL c, const REAL k_t)
{
    const REAL dist2 = dot(r, r);
    /* Coincident centres have no normal: no contact rather than NaN. */
    if (dist2 >= contact_distance * contact_distance || dist2 == (REAL)0)
        return (REAL2)((REAL)0, (REAL)0);
    const REAL dist = sqrt(dist2);
    const REAL2 nrm = r / dist;
    const REAL overlap = contact_distance - dist;
    const REAL2 w = v_j - v_i;
    const REAL vn = dot(w, nrm);
    REAL2 f = -(k * overlap - c * vn) * nrm;
#ifdef WITH_SHEAR
    f += k_t * (w - vn * nrm);
#endif
    return f;
}

#ifdef COMPENSATED
/* pair_force for discs at x_i + lo_i and x_j + lo_j (pairs of float) with the contact
 * distance contact_distance + contact_lo: they touch when that overlap is positive.
 * r = (x_j - x_i) + (lo_j - lo_i), rounded to float, serves the first test, the normal
 * and nothing finer. A float |r| near 2 mm is resolved to 2.3e-10 m only, which
 * quantises a resting overlap of a few nm and damps a pile's slow modes, so the overlap
 * is formed in float pairs: r_hi + r_lo = x_j - x_i + lo_j - lo_i with r_hi = x_j - x_i
 * rounded and its error by TwoSum (x_j - x_i is exact only when the two are within a
 * factor 2, not near the box corner); |r|^2 = |r_hi|^2 (its rounding error exact by a
 * fused multiply-add) + (2 r_hi + r_lo) . r_lo; its square root dist + dist_lo, dist_lo
 * from the residual s - dist^2 (fused too); overlap = ((contact_distance - dist) -
 * dist_lo) + contact_lo, the first difference exact near contact (Sterbenz).
 *
 * The exact products are written a * b - p and rely on the compiler fusing them
 * (FP_CONTRACT ON, the OpenCL default; PoCL fuses them into one instruction, while its
 * fma() builtin is a library call that slowed the kernel by 40% even with no contact).
 * A compiler that does not fuse gets 0 for those errors: overlaps then keep float
 * resolution, still independent of the box size
 * (tests/test_kernels_opencl.py::test_compensated_collide_small_resolves_nanometre_overlaps
 * tells). */
inline REAL2 pair_force_compensated(const REAL2 x_i, const REAL2 lo_i, const REAL2 x_j,
                                    const REAL2 lo_j, const REAL2 r, const bool exact_diff,
                                    const REAL2 v_i, const REAL2 v_j,
                                    const REAL contact_distance, const REAL contact_lo,
                                    const REAL k, const REAL c, const REAL k_t)
{
#pragma OPENCL FP_CONTRACT ON
    const REAL dist2 = dot(r, r);
    /* A first test on the rounded r with room for its rounding (1e-7 relative); the
     * overlap then decides. Coincident centres have no normal: no contact, not NaN. */
    const REAL reach = contact_distance * (REAL)1.000001;
    if (dist2 >= reach * reach || dist2 == (REAL)0)
        return (REAL2)((REAL)0, (REAL)0);
    const REAL2 r_hi = x_j - x_i;
    REAL2 r_lo = lo_j - lo_i;
    if (!exact_diff) {
        REAL2 r_err;
        two_sum(x_j, -x_i, &r_err);
        r_lo += r_err;
    }
    const REAL2 sq = r_hi * r_hi;
    const REAL2 sq_err = r_hi * r_hi - sq;
    const REAL s = sq.x + sq.y;
    const REAL s_err = (sq.x - (s - (s - sq.x))) + (sq.y - (s - sq.x));
    const REAL s_lo = ((s_err + sq_err.x) + sq_err.y) + dot((REAL)2 * r_hi + r_lo, r_lo);
    const REAL dist = sqrt(s);
    const REAL inv = (REAL)1 / dist;
    const REAL dist_lo = ((s - dist * dist) + s_lo) * ((REAL)0.5 * inv);
    const REAL overlap = ((contact_distance - dist) - dist_lo) + contact_lo;
    if (!(overlap > (REAL)0))
        return (REAL2)((REAL)0, (REAL)0);
    const REAL2 nrm = r * (inv * ((REAL)1 - dist_lo * inv));
    const REAL2 w = v_j - v_i;
    const REAL vn = dot(w, nrm);
    REAL2 f = -(k * overlap - c * vn) * nrm;
#ifdef WITH_SHEAR
    f += k_t * (w - vn * nrm);
#endif
    return f;
}
#endif

/* Force of the four box walls on one disc: k * overlap along the inward
 * normal minus c_wall times the velocity component along that normal axis,
 * only while touching. c_wall = 2 zeta sqrt(k m). */
inline REAL2 wall_force(const REAL2 x, const REAL2 v, const REAL radius, const REAL box_w,
                        const REAL box_h, const REAL k, const REAL c_wall)
{
    REAL2 f = (REAL2)((REAL)0, (REAL)0);
    if (x.x < radius)
        f.x += k * (radius - x.x) - c_wall * v.x;
    if (x.x > box_w - radius)
        f.x -= k * (x.x - (box_w - radius)) + c_wall * v.x;
    if (x.y < radius)
        f.y += k * (radius - x.y) - c_wall * v.y;
    if (x.y > box_h - radius)
        f.y -= k * (x.y - (box_h - radius)) + c_wall * v.y;
    return f;
}

#ifdef COMPENSATED
/* wall_force for the position x + x_lo against walls given as pairs too: the float32
 * radius alone is off by up to ulp(radius) / 2 (4.7e-11 m at 1 mm), a percent of a
 * stiff resting overlap. radius + radius_lo is the disc radius, box_w - radius +
 * right_lo and box_h - radius + top_lo (box_w - radius rounded in float, as here) the
 * centre's limits. Overlaps are formed from the hi parts first (exact near a wall, by
 * Sterbenz), then the small parts are added. A test on the hi part, with a relative
 * slack far wider than the low parts, skips the walls a disc is nowhere near (most
 * discs, most steps: a third of the kernel's time without it). */
inline REAL2 wall_force_compensated(const REAL2 x, const REAL2 x_lo, const REAL2 v,
                                    const REAL radius, const REAL radius_lo, const REAL box_w,
                                    const REAL box_h, const REAL right_lo, const REAL top_lo,
                                    const REAL k, const REAL c_wall)
{
    const REAL slack = (REAL)1e-6;
    const REAL near_low = radius * ((REAL)1 + slack);
    const REAL right = box_w - radius;
    const REAL top = box_h - radius;
    REAL2 f = (REAL2)((REAL)0, (REAL)0);
    if (x.x < near_low) {
        const REAL overlap = ((radius - x.x) + radius_lo) - x_lo.x;
        if (overlap > (REAL)0)
            f.x += k * overlap - c_wall * v.x;
    }
    if (x.x > right * ((REAL)1 - slack)) {
        const REAL overlap = ((x.x - right) + x_lo.x) - right_lo;
        if (overlap > (REAL)0)
            f.x -= k * overlap + c_wall * v.x;
    }
    if (x.y < near_low) {
        const REAL overlap = ((radius - x.y) + radius_lo) - x_lo.y;
        if (overlap > (REAL)0)
            f.y += k * overlap - c_wall * v.y;
    }
    if (x.y > top * ((REAL)1 - slack)) {
        const REAL overlap = ((x.y - top) + x_lo.y) - top_lo;
        if (overlap > (REAL)0)
            f.y -= k * overlap + c_wall * v.y;
    }
    return f;
}
#endif
