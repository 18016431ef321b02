/* Reductions over the small discs (needs common.cl; GROUP_SIZE from grid.cl), in two
 * shapes with one result: by chunks (a serial loop per work item, for CPU devices) and
 * by work-groups (a reduction in local memory, for GPUs). */

/* Work item g finds the smallest of nearest[g * chunk .. (g + 1) * chunk) and whose it
 * is: chunk_min[g], and chunk_disc[g] = ids[slot] of the first slot holding it
 * (n_chunks = ceil(n / chunk) entries). The guard reads these few values instead of
 * every disc's, so it never waits for the big arrays. */
__kernel void nearest_chunks(__global const REAL *nearest, __global const int *ids, const int n,
                             const int chunk, __global REAL *chunk_min, __global int *chunk_disc)
{
    const int g = get_global_id(0);
    const int begin = g * chunk;
    if (begin >= n)
        return;
    const int end = min(begin + chunk, n);
    REAL best = nearest[begin];
    int where = begin;
    for (int i = begin + 1; i < end; ++i) {
        if (nearest[i] < best) {
            best = nearest[i];
            where = i;
        }
    }
    chunk_min[g] = best;
    chunk_disc[g] = ids[where];
}

/* nearest_chunks with work-group g doing chunk g (n_chunks groups of GROUP_SIZE work
 * items). The result is nearest_chunks', the serial loop that keeps the first value and
 * replaces it by any strictly smaller one: a NaN in the first slot gives NaN there,
 * NaNs elsewhere are never chosen. Work items read consecutive slots (strided by
 * GROUP_SIZE), then the group reduces their candidates in local memory by (value,
 * slot), lowest first. */
__kernel __attribute__((reqd_work_group_size(GROUP_SIZE, 1, 1)))
void nearest_blocks(__global const REAL *nearest, __global const int *ids, const int n,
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
