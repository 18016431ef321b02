/* Uniform grid build by counting sort (needs common.cl).
 *
 * Sequence, all on one in-order queue, with cell_count zero on entry (fill_int
 * once, before the first build: order_cells leaves it zero for the next one):
 *   count_cells(...)                               global size >= n
 *   scan_chunks(cell_count, ..., chunk, ...)       global size >= n_chunks
 *   scan_chunk_sums(chunk_sum, n_chunks, ...)      global size 1
 *   scan_add_offsets(cell_start, ..., chunk, ...)  global size >= n_chunks
 *   scatter(..., scattered)                        global size >= n
 *   order_cells(..., scattered, ..., sorted_idx)   global size >= n
 * with n_chunks = ceil(n_cells / chunk). The result (cell_start (n_cells + 1),
 * sorted_idx (n), each cell's members ascending) does not depend on the order
 * in which the atomics ran.
 */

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

/* One work item: exclusive scan of chunk_sum in place; the grand total (the
 * number of discs) goes to cell_start[n_cells]. */
__kernel void scan_chunk_sums(__global int *chunk_sum, const int n_chunks,
                              __global int *cell_start, const int n_cells)
{
    if (get_global_id(0) != 0)
        return;
    int running = 0;
    for (int g = 0; g < n_chunks; ++g) {
        const int total = chunk_sum[g];
        chunk_sum[g] = running;
        running += total;
    }
    cell_start[n_cells] = running;
}

/* Work item g adds chunk g's offset to its cells: one work item per chunk, a
 * serial loop over the chunk, so no per-cell division and few work items. */
__kernel void scan_add_offsets(__global int *cell_start, const int n_cells, const int chunk,
                               __global const int *chunk_sum)
{
    const int gid = get_global_id(0);
    const int n_chunks = (n_cells + chunk - 1) / chunk;
    if (gid >= n_chunks)
        return;
    const int offset = chunk_sum[gid];
    const int begin = gid * chunk;
    const int end = min(begin + chunk, n_cells);
    for (int c = begin; c < end; ++c)
        cell_start[c] += offset;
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
