/* Reductions over the small discs (needs common.cl; GROUP_SIZE from grid.cl). */

/* Work-group g finds the smallest of nearest[g * chunk .. (g + 1) * chunk) and whose
 * it is: chunk_min[g], and chunk_disc[g] = ids[slot] of the first slot holding it
 * (n_chunks = ceil(n / chunk) groups of GROUP_SIZE work items). The result is that of
 * a serial loop that keeps the first value and replaces it by any strictly smaller
 * one: a NaN in the first slot gives NaN there, NaNs elsewhere are never chosen. The
 * guard reads these few values instead of every disc's, so it never waits for the
 * big arrays. Work items read consecutive slots (strided by GROUP_SIZE), then the
 * group reduces their candidates in local memory by (value, slot), lowest first. */
__kernel __attribute__((reqd_work_group_size(GROUP_SIZE, 1, 1)))
void nearest_chunks(__global const REAL *nearest, __global const int *ids, const int n,
                    const int chunk, __global REAL *chunk_min, __global int *chunk_disc)
{
    __local REAL best_value[GROUP_SIZE];
    __local int best_slot[GROUP_SIZE];
    const int lid = get_local_id(0);
    const int g = get_group_id(0);
    const int begin = g * chunk;
    const int end = min(begin + chunk, n);
    const int none = end; /* no candidate yet: greater than every slot */
    REAL value = (REAL)0;
    int slot = none;
    for (int i = begin + lid; i < end; i += GROUP_SIZE) {
        const REAL x = nearest[i];
        if (!isnan(x) && (slot == none || x < value)) {
            value = x;
            slot = i;
        }
    }
    best_value[lid] = value;
    best_slot[lid] = slot;
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int width = GROUP_SIZE / 2; width > 0; width >>= 1) {
        if (lid < width) {
            const REAL v = best_value[lid + width];
            const int s = best_slot[lid + width];
            const int mine = best_slot[lid];
            if (s != none && (mine == none || v < best_value[lid]
                              || (v == best_value[lid] && s < mine))) {
                best_value[lid] = v;
                best_slot[lid] = s;
            }
        }
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (lid == 0 && begin < n) {
        const REAL first = nearest[begin];
        const int where = isnan(first) || best_slot[0] == none ? begin : best_slot[0];
        chunk_min[g] = isnan(first) ? first : best_value[0];
        chunk_disc[g] = ids[where];
    }
}
