/* Uniform grid build by counting sort (needs common.cl).
 *
 * Sequence, all on one in-order queue, with cell_count zero on entry (fill_int
 * once, before the first build: order_cells leaves it zero for the next one):
 *   count_cells(...)                                global size >= n
 *   the scan, by chunks (CPU devices):
 *     scan_chunks(cell_count, ..., chunk, ...)      global size >= n_chunks
 *     add_chunk_offsets(cell_start, ..., chunk, ..) global size >= n_chunks
 *   or by blocks (GPUs):
 *     scan_blocks(cell_count, n_cells, ...)         n_blocks groups of GROUP_SIZE
 *     add_block_offsets(cell_start, ..., block_sum) n_blocks groups of GROUP_SIZE
 *   scatter(..., scattered)                         global size >= n
 *   order_cells(..., scattered, ..., sorted_idx)    global size >= n
 * with n_chunks = ceil(n_cells / chunk), n_blocks = ceil(n_cells / SCAN_BLOCK),
 * SCAN_BLOCK = GROUP_SIZE * SCAN_ITEMS cells (GROUP_SIZE is a build option, a power
 * of two). The result (cell_start (n_cells + 1), sorted_idx (n), each cell's members
 * ascending) depends neither on the order in which the atomics ran nor on the
 * shape, chunk or GROUP_SIZE.
 */

#ifndef GROUP_SIZE
#define GROUP_SIZE 256
#endif
/* Cells per work item of the scan: a block of GROUP_SIZE * SCAN_ITEMS cells per group. */
#ifndef SCAN_ITEMS
#define SCAN_ITEMS 4
#endif
#define SCAN_BLOCK (GROUP_SIZE * SCAN_ITEMS)

__kernel void fill_int(__global int *a, const int n, const int value)
{
    const int gid = get_global_id(0);
    if (gid >= n)
        return;
    a[gid] = value;
}

/* cell_of[i] = cell id of disc i, rank_in_cell[i] = arrival rank in that cell;
 * cell_count (n_cells) must be zero on entry and holds the counts on exit. */
__kernel void count_cells(__global const REAL2 *pos, const int n, const REAL inv_cell,
                          const int grid_w, const int grid_h, __global int *cell_of,
                          __global int *rank_in_cell, __global int *cell_count)
{
    const int gid = get_global_id(0);
    if (gid >= n)
        return;
    const REAL2 p = pos[gid];
    const int cell = cell_coordinate(p.y, inv_cell, grid_h) * grid_w
                     + cell_coordinate(p.x, inv_cell, grid_w);
    cell_of[gid] = cell;
    rank_in_cell[gid] = atomic_inc(&cell_count[cell]);
}

/* The scan in two shapes: by chunks (a serial loop per work item, for CPU devices, where
 * a work-group barrier costs more than the loop it saves) and by blocks (work-group
 * algorithms in local memory, for GPUs). Both give the same cell_start. */

/* Work item g scans cells [g * chunk, (g + 1) * chunk) serially: cell_start gets
 * the exclusive prefix within the chunk, chunk_sum[g] the chunk's total. */
__kernel void scan_chunks(__global const int *cell_count, const int n_cells, const int chunk,
                          __global int *cell_start, __global int *chunk_sum)
{
    const int gid = get_global_id(0);
    const int n_chunks = (n_cells + chunk - 1) / chunk;
    if (gid >= n_chunks)
        return;
    const int begin = gid * chunk;
    const int end = min(begin + chunk, n_cells);
    int running = 0;
    for (int c = begin; c < end; ++c) {
        cell_start[c] = running;
        running += cell_count[c];
    }
    chunk_sum[gid] = running;
}

/* Work item g adds chunk g's offset to its cells: the sum of chunk_sum[0 .. g), which
 * it adds up itself (a few dozen values: the chunk count follows the device's compute
 * units), so no kernel scans the chunk sums. The last work item writes the grand total
 * (the number of discs) to cell_start[n_cells]. */
__kernel void add_chunk_offsets(__global int *cell_start, const int n_cells, const int chunk,
                                __global const int *chunk_sum)
{
    const int gid = get_global_id(0);
    const int n_chunks = (n_cells + chunk - 1) / chunk;
    if (gid >= n_chunks)
        return;
    int offset = 0;
    for (int g = 0; g < gid; ++g)
        offset += chunk_sum[g];
    const int begin = gid * chunk;
    const int end = min(begin + chunk, n_cells);
    for (int c = begin; c < end; ++c)
        cell_start[c] += offset;
    if (gid == n_chunks - 1)
        cell_start[n_cells] = offset + chunk_sum[gid];
}

/* Exclusive prefix sum over the work-group, in local memory (Hillis-Steele: log2
 * GROUP_SIZE rounds, each a read and an add between barriers). Every work item
 * passes its value and gets the sum of the values of the items below it; *total
 * gets the group's sum. tmp: GROUP_SIZE ints of local memory. */
inline int group_exclusive_scan(const int value, __local int *tmp, int *total)
{
    const int lid = get_local_id(0);
    tmp[lid] = value;
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int d = 1; d < GROUP_SIZE; d <<= 1) {
        const int below = lid >= d ? tmp[lid - d] : 0;
        barrier(CLK_LOCAL_MEM_FENCE);
        tmp[lid] += below;
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    *total = tmp[GROUP_SIZE - 1];
    return tmp[lid] - value;
}

/* Work-group g scans cells [g * SCAN_BLOCK, (g + 1) * SCAN_BLOCK): cell_start gets
 * the exclusive prefix within the block, block_sum[g] the block's total. The block
 * is loaded into local memory with consecutive work items reading consecutive cells,
 * then each work item sums SCAN_ITEMS neighbouring cells and the group scans those
 * sums. Global size n_blocks * GROUP_SIZE, local size GROUP_SIZE. */
__kernel __attribute__((reqd_work_group_size(GROUP_SIZE, 1, 1)))
void scan_blocks(__global const int *cell_count, const int n_cells,
                 __global int *cell_start, __global int *block_sum)
{
    __local int cells[SCAN_BLOCK];
    __local int sums[GROUP_SIZE];
    const int lid = get_local_id(0);
    const int base = get_group_id(0) * SCAN_BLOCK;
    for (int k = 0; k < SCAN_ITEMS; ++k) {
        const int c = base + k * GROUP_SIZE + lid;
        cells[k * GROUP_SIZE + lid] = c < n_cells ? cell_count[c] : 0;
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    int prefix[SCAN_ITEMS];
    int running = 0;
    for (int k = 0; k < SCAN_ITEMS; ++k) {
        prefix[k] = running;
        running += cells[lid * SCAN_ITEMS + k];
    }
    int total;
    const int offset = group_exclusive_scan(running, sums, &total);
    for (int k = 0; k < SCAN_ITEMS; ++k)
        cells[lid * SCAN_ITEMS + k] = offset + prefix[k];
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int k = 0; k < SCAN_ITEMS; ++k) {
        const int c = base + k * GROUP_SIZE + lid;
        if (c < n_cells)
            cell_start[c] = cells[k * GROUP_SIZE + lid];
    }
    if (lid == 0)
        block_sum[get_group_id(0)] = total;
}

/* Work-group g adds block g's offset (the sum of block_sum[0 .. g), which the group
 * adds up itself: no separate scan of the block sums) to its cells; the last group
 * writes the grand total (the number of discs) to cell_start[n_cells]. Global size
 * n_blocks * GROUP_SIZE exactly, local size GROUP_SIZE. */
__kernel __attribute__((reqd_work_group_size(GROUP_SIZE, 1, 1)))
void add_block_offsets(__global int *cell_start, const int n_cells,
                       __global const int *block_sum)
{
    __local int partial[GROUP_SIZE];
    const int lid = get_local_id(0);
    const int g = get_group_id(0);
    int s = 0;
    for (int b = lid; b < g; b += GROUP_SIZE)
        s += block_sum[b];
    partial[lid] = s;
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int width = GROUP_SIZE / 2; width > 0; width >>= 1) {
        if (lid < width)
            partial[lid] += partial[lid + width];
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    const int offset = partial[0];
    const int base = g * SCAN_BLOCK;
    for (int k = 0; k < SCAN_ITEMS; ++k) {
        const int c = base + k * GROUP_SIZE + lid;
        if (c < n_cells)
            cell_start[c] += offset;
    }
    if (lid == 0 && g == (int)get_num_groups(0) - 1)
        cell_start[n_cells] = offset + block_sum[g];
}

/* scattered: each cell's members, in the order the atomics counted them. */
__kernel void scatter(__global const int *cell_of, __global const int *rank_in_cell,
                      __global const int *cell_start, const int n, __global int *scattered)
{
    const int gid = get_global_id(0);
    if (gid >= n)
        return;
    scattered[cell_start[cell_of[gid]] + rank_in_cell[gid]] = gid;
}

/* Removes the atomics' order: disc i goes to slot cell_start[c] + (how many of its
 * cell's members have a smaller index), so each cell's members come out ascending.
 * One work item per disc: cells hold a handful of discs (a collapsed cluster in one
 * cell is quadratic but correct). Also zeroes the cell's count, read by the scan
 * already, for the next build: every non-empty cell has a member to do it. */
__kernel void order_cells(__global const int *cell_of, __global const int *cell_start,
                          __global const int *scattered, const int n,
                          __global int *sorted_idx, __global int *cell_count)
{
    const int i = get_global_id(0);
    if (i >= n)
        return;
    const int cell = cell_of[i];
    const int begin = cell_start[cell];
    const int end = cell_start[cell + 1];
    int rank = 0;
    for (int p = begin; p < end; ++p)
        rank += scattered[p] < i;
    sorted_idx[begin + rank] = i;
    cell_count[cell] = 0;
}
