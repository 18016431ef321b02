/* Uniform grid build by counting sort (needs common.cl), in two shapes with the same
 * result: cell_start (n_cells + 1), the exclusive prefix sum of the cell counts, and
 * sorted_idx (n), cell c's members sorted_idx[cell_start[c] .. cell_start[c + 1]) in
 * ascending index; cell_of (n), each disc's cell cy * grid_w + cx.
 *
 * "chunks" (CPU devices: no atomics, one work item per chunk of discs or of cells, a
 * serial loop each, where a work-group barrier or a contended atomic costs more than
 * the loop it saves), all on one in-order queue:
 *   count_chunks(...)        global size >= disc_chunks
 *   chunk_totals(...)        global size >= n_ranges
 *   chunk_scan(...)          global size >= n_ranges
 *   scatter_chunks(...)      global size >= disc_chunks
 * with disc_chunks the rows of chunk_count (disc_chunks * n_cells ints: chunk t's
 * histogram at t * n_cells + c; each chunk writes only its own row) and n_ranges =
 * ceil(n_cells / range). Chunk t holds discs [n t / disc_chunks, n (t + 1) /
 * disc_chunks); the scan gives chunk u's members of a cell the slots after those of
 * chunks below u, and each chunk scatters its discs in ascending order, so each cell's
 * members come out ascending with no sort. Nothing needs to be zero on entry.
 *
 * "blocks" (GPUs: atomics and work-group scans in local memory), with cell_count zero
 * on entry (fill_int once, before the first build: order_cells leaves it zero for the
 * next one):
 *   count_cells(...)                                global size >= n
 *   scan_blocks(cell_count, n_cells, ...)           n_blocks groups of GROUP_SIZE
 *   add_block_offsets(cell_start, ..., block_sum)   n_blocks groups of GROUP_SIZE
 *   scatter(..., scattered)                         global size >= n
 *   order_cells(..., scattered, ..., sorted_idx)    global size >= n
 * with n_blocks = ceil(n_cells / SCAN_BLOCK), SCAN_BLOCK = GROUP_SIZE * SCAN_ITEMS
 * cells (GROUP_SIZE is a build option, a power of two). The result depends neither on
 * the order in which the atomics ran nor on GROUP_SIZE.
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

/* -- "chunks" ------------------------------------------------------------------------ */

/* Chunk t (work item t of disc_chunks) zeroes its histogram row, then writes each of its
 * discs' cell to cell_of and counts it in the row. */
__kernel void count_chunks(__global const REAL2 *pos, const int n, const REAL inv_cell,
                           const int grid_w, const int grid_h, const int disc_chunks,
                           __global int *cell_of, __global int *chunk_count)
{
    const int t = get_global_id(0);
    if (t >= disc_chunks)
        return;
    const int n_cells = grid_w * grid_h;
    __global int *own = chunk_count + (size_t)t * n_cells;
    for (int c = 0; c < n_cells; ++c)
        own[c] = 0;
    const int end = (int)((long)n * (t + 1) / disc_chunks);
    for (int i = (int)((long)n * t / disc_chunks); i < end; ++i) {
        const REAL2 p = pos[i];
        const int cell = cell_coordinate(p.y, inv_cell, grid_h) * grid_w
                         + cell_coordinate(p.x, inv_cell, grid_w);
        cell_of[i] = cell;
        own[cell] += 1;
    }
}

/* Work item g sums the counts of cells [g * range, (g + 1) * range) over every chunk's
 * row into range_sum[g]. */
__kernel void chunk_totals(__global const int *chunk_count, const int n_cells,
                           const int disc_chunks, const int range, __global int *range_sum)
{
    const int g = get_global_id(0);
    if (g >= (n_cells + range - 1) / range)
        return;
    const int begin = g * range;
    const int end = min(begin + range, n_cells);
    int total = 0;
    for (int u = 0; u < disc_chunks; ++u) {
        __global const int *row = chunk_count + (size_t)u * n_cells;
        for (int c = begin; c < end; ++c)
            total += row[c];
    }
    range_sum[g] = total;
}

/* Work item g takes its offset, the sum of range_sum[0 .. g) (a few dozen values: the
 * range count follows the compute units), and scans its cells: cell_start[c] gets the
 * members of every cell below c, and each chunk's count of cell c becomes the chunk's
 * first slot in the cell (chunks in order). The last work item writes cell_start[n_cells]. */
__kernel void chunk_scan(__global int *chunk_count, const int n_cells, const int disc_chunks,
                         const int range, __global const int *range_sum,
                         __global int *cell_start)
{
    const int g = get_global_id(0);
    const int n_ranges = (n_cells + range - 1) / range;
    if (g >= n_ranges)
        return;
    int running = 0;
    for (int r = 0; r < g; ++r)
        running += range_sum[r];
    const int begin = g * range;
    const int end = min(begin + range, n_cells);
    for (int c = begin; c < end; ++c) {
        cell_start[c] = running;
        for (int u = 0; u < disc_chunks; ++u) {
            const size_t at = (size_t)u * n_cells + c;
            const int members = chunk_count[at];
            chunk_count[at] = running;
            running += members;
        }
    }
    if (g == n_ranges - 1)
        cell_start[n_cells] = running;
}

/* Chunk t puts its discs, in ascending index, at its next slot in their cells. */
__kernel void scatter_chunks(__global const int *cell_of, const int n, const int n_cells,
                             const int disc_chunks, __global int *chunk_count,
                             __global int *sorted_idx)
{
    const int t = get_global_id(0);
    if (t >= disc_chunks)
        return;
    __global int *own = chunk_count + (size_t)t * n_cells;
    const int end = (int)((long)n * (t + 1) / disc_chunks);
    for (int i = (int)((long)n * t / disc_chunks); i < end; ++i)
        sorted_idx[own[cell_of[i]]++] = i;
}

/* -- "blocks" ------------------------------------------------------------------------ */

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
