/* Shared definitions for the hetsim OpenCL kernels.
 *
 * REAL / REAL2 are float / float2 or double / double2 (set by build_program);
 * a REAL2 buffer has the memory layout of a contiguous (n, 2) numpy array.
 * Positions are relative to the box origin: the box is [0, box_w] x [0, box_h].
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

/* Linear spring-dashpot force on disc i from disc j (zero when not touching):
 * F_i = -(k delta - c vn) n [+ k_t (v_ij - vn n) under WITH_SHEAR], with
 * r_ij = x_j - x_i, n = r_ij / |r_ij|, delta = contact_distance - |r_ij|,
 * v_ij = v_j - v_i, vn = v_ij . n. The normal part is not clipped at zero. */
inline REAL2 pair_force(const REAL2 x_i, const REAL2 v_i, const REAL2 x_j, const REAL2 v_j,
                        const REAL contact_distance, const REAL k, const REAL c, const REAL k_t)
{
    const REAL2 r = x_j - x_i;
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
