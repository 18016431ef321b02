"""OpenCL small-disc kernels on every OpenCL device found (``tests/devices.py``: PoCL's
CPU device, and a GPU where there is one). Round-off bounds are widened per device kind
(``devicekinds.ulp_factor``); float64 tests skip on a device without ``cl_khr_fp64``.
The ``compensated`` tests check float32 positions held as pairs pos + pos_lo (common.cl)."""

import math

import numpy as np
import pyopencl as cl
import pytest
from devicekinds import need_fp64, ulp_factor

from kernels.grid_cpu import build_grid_cpu, grid_dims
from kernels.large import collide_large_large, collide_large_small, integrate_large
from kernels.opencl import (
    build_options,
    build_program,
    chunk_local_size,
    chunk_plan,
    grid_rows,
    group_size,
    local_size,
    n_scan_blocks,
    shape_for,
    source_files,
    wall_lows,
)
from kernels.reference import reference_step
from sim_tasks.model.contact import damping_ratio

pytest_plugins = ["devices"]  # the any_device fixture
pytestmark = pytest.mark.timeout(60)

RADIUS = 0.01
MASS = 1.0e-3
K = 1.0e3
K_T = 0.02
ZETA = damping_ratio(0.5)
C_SS = 2 * ZETA * math.sqrt(K * MASS / 2)
C_WALL = 2 * ZETA * math.sqrt(K * MASS)
BOX_W, BOX_H = 0.9, 0.7
CELL = 2 * RADIUS
MF = cl.mem_flags


@pytest.fixture
def queue(any_device):
    return any_device.queue


class KernelSet:
    """Kernels of one Program, each retrieved once (pyopencl warns on repeats)."""

    def __init__(self, program):
        self.kernels = {kernel.function_name: kernel for kernel in program.all_kernels()}

    def __getattr__(self, name):
        try:
            return self.__dict__["kernels"][name]
        except KeyError:
            raise AttributeError(name) from None


class Programs:
    """``programs[real, shear]``: the kernels built for one device, each variant built on
    first use; real "float+c" is float with compensated positions. A float64 variant
    skips the test on a device without fp64."""

    def __init__(self, device):
        self.device = device
        self.built = {}

    def __getitem__(self, key):
        real, shear = key
        if real == "double":
            need_fp64(self.device)
        if key not in self.built:
            compensated = real == "float+c"
            real = "float" if compensated else real
            program = build_program(self.device.context, real, shear, compensated=compensated)
            self.built[key] = KernelSet(program)
        return self.built[key]


_PROGRAMS = {}


@pytest.fixture
def programs(any_device):
    if any_device.name not in _PROGRAMS:
        _PROGRAMS[any_device.name] = Programs(any_device)
    return _PROGRAMS[any_device.name]


def group_of(queue):
    return group_size(queue.context.devices)


def to_device(queue, array):
    return cl.Buffer(
        queue.context, MF.READ_WRITE | MF.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(array)
    )


def from_device(queue, buffer, shape, dtype):
    out = np.empty(shape, dtype)
    cl.enqueue_copy(queue, out, buffer)
    return out


def run_block_scan(queue, program, count, n_cells, cell_start):
    """The "blocks" scan of grid.cl over the cell counts ``count``, as a GPU launches it."""
    group = group_of(queue)
    parts = n_scan_blocks(n_cells, group)
    size = (parts * group,), (group,)
    sums = cl.Buffer(queue.context, MF.READ_WRITE, 4 * parts)
    program.scan_blocks(queue, *size, count, np.int32(n_cells), cell_start, sums)
    program.add_block_offsets(queue, *size, cell_start, np.int32(n_cells), sums)


def run_chunk_scan(queue, program, chunk_count, rows, n_cells, cell_start):
    """The "chunks" scan of grid.cl (chunk_totals, chunk_scan) over ``rows`` histogram
    rows in ``chunk_count``, as a CPU device launches it."""
    units = queue.device.max_compute_units
    parts, chunk = chunk_plan(n_cells, units)
    local = chunk_local_size(parts, units)
    size = (-(-parts // local) * local,), (local,)
    sums = cl.Buffer(queue.context, MF.READ_WRITE, 4 * parts)
    args = (np.int32(n_cells), np.int32(rows), np.int32(chunk))
    program.chunk_totals(queue, *size, chunk_count, *args, sums)
    program.chunk_scan(queue, *size, chunk_count, *args, sums, cell_start)


def device_grid(
    queue, program, pos_buf, n, real, inv_cell, grid_w, grid_h, count=None, shape=None, rows=None
):
    """Run the grid.cl sequence of ``shape`` (default: the device's, ``shape_for``);
    returns (cell_start_buf, sorted_idx_buf). "blocks": ``count`` is a cell-count buffer
    left zero by a previous build (else a new one, zero-filled). "chunks": ``count`` is the
    histogram rows (else new ones, never filled: the build needs nothing zero), ``rows``
    their number (default ``grid_rows`` of the device)."""
    n_cells = grid_w * grid_h
    i_n, i_w, i_h, i_cells = (np.int32(v) for v in (n, grid_w, grid_h, n_cells))
    empty = lambda count: cl.Buffer(queue.context, MF.READ_WRITE, 4 * max(count, 1))  # noqa: E731
    cell_of, cell_start, sorted_idx = empty(n), empty(n_cells + 1), empty(n)
    if (shape or shape_for(queue.device)) == "chunks":
        units = queue.device.max_compute_units
        rows = grid_rows(n, units, n_cells) if rows is None else rows
        count = empty(rows * n_cells) if count is None else count
        one_each = ((rows,), (1,))
        i_rows = np.int32(rows)
        program.count_chunks(
            queue, *one_each, pos_buf, i_n, real(inv_cell), i_w, i_h, i_rows, cell_of, count
        )
        run_chunk_scan(queue, program, count, rows, n_cells, cell_start)
        program.scatter_chunks(queue, *one_each, cell_of, i_n, i_cells, i_rows, count, sorted_idx)
        return cell_start, sorted_idx
    rank, scattered = empty(n), empty(n)
    if count is None:
        count = empty(n_cells)
        program.fill_int(queue, (n_cells,), None, count, i_cells, np.int32(0))
    program.count_cells(
        queue, (max(n, 1),), None, pos_buf, i_n, real(inv_cell), i_w, i_h, cell_of, rank, count
    )
    run_block_scan(queue, program, count, n_cells, cell_start)
    program.scatter(queue, (max(n, 1),), None, cell_of, rank, cell_start, i_n, scattered)
    program.order_cells(
        queue, (max(n, 1),), None, cell_of, cell_start, scattered, i_n, sorted_idx, count
    )
    return cell_start, sorted_idx


def grid_on_device(queue, program, pos, cell=CELL, box=(BOX_W, BOX_H), shape=None):
    grid_w, grid_h = grid_dims(box[0], box[1], cell)
    real = pos.dtype.type
    cell_start, sorted_idx = device_grid(
        queue, program, to_device(queue, pos), len(pos), real, 1.0 / cell, grid_w, grid_h,
        shape=shape,
    )  # fmt: skip
    return (
        from_device(queue, cell_start, grid_w * grid_h + 1, np.int32),
        from_device(queue, sorted_idx, len(pos), np.int32),
    )


def collide_on_device(queue, program, pos, vel, k_t=K_T, pos_lo=None, radius_lo=0.0):
    """Small-small forces on the device (n, 2)."""
    return collide_with_nearest(queue, program, pos, vel, k_t, pos_lo, radius_lo)[0]


def collide_with_nearest(queue, program, pos, vel, k_t=K_T, pos_lo=None, radius_lo=0.0):
    """Forces (n, 2) and each disc's nearest-neighbour distance (n,) on the device;
    pos_lo: the positions' low parts (zeros when None; a plain program ignores them);
    radius_lo: the radius's (likewise)."""
    real = pos.dtype.type
    n = len(pos)
    grid_w, grid_h = grid_dims(BOX_W, BOX_H, CELL)
    pos_buf, vel_buf = to_device(queue, pos), to_device(queue, vel)
    lo_buf = to_device(queue, np.zeros_like(pos) if pos_lo is None else pos_lo)
    cell_start, sorted_idx = device_grid(
        queue, program, pos_buf, n, real, 1.0 / CELL, grid_w, grid_h
    )
    force_buf = cl.Buffer(queue.context, MF.READ_WRITE, pos.nbytes)
    nearest_buf = cl.Buffer(queue.context, MF.READ_WRITE, pos.nbytes // 2)
    program.collide_small(
        queue, (n,), None, pos_buf, lo_buf, vel_buf, np.int32(n), cell_start, sorted_idx,
        real(1.0 / CELL), np.int32(grid_w), np.int32(grid_h), real(RADIUS), real(radius_lo),
        real(K), real(C_SS), real(k_t), force_buf, nearest_buf,
    )  # fmt: skip
    return (
        from_device(queue, force_buf, pos.shape, pos.dtype),
        from_device(queue, nearest_buf, (n,), pos.dtype),
    )


def packed_small(rng, n_target=1200, spacing=1.9 * RADIUS):
    """Jittered, slightly compressed lattice inside the box: most discs touch."""
    nx = int((BOX_W - 4 * RADIUS) / spacing)
    ny = int(math.ceil(n_target / nx))
    xs = 2 * RADIUS + spacing * np.arange(nx)
    ys = 2 * RADIUS + spacing * np.arange(ny)
    pos = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)[:n_target]
    pos += rng.normal(0.0, 0.08 * RADIUS, size=pos.shape)
    vel = rng.normal(0.0, 0.1, size=pos.shape)
    return pos, vel


def split32(pos):
    """float64 positions as a float32 pair (hi, lo), hi + lo = pos to ~1e-15 pos."""
    hi = pos.astype(np.float32)
    return hi, (pos - hi).astype(np.float32)


def brute_small_forces(pos, vel, k_t):
    r = pos[None] - pos[:, None]
    dist = np.sqrt((r**2).sum(-1))
    touching = (dist < 2 * RADIUS) & (dist > 0)
    n_hat = r / np.where(touching, dist, 1.0)[..., None]
    w = vel[None] - vel[:, None]
    vn = (w * n_hat).sum(-1)
    f = -(K * (2 * RADIUS - dist) - C_SS * vn)[..., None] * n_hat + k_t * (
        w - vn[..., None] * n_hat
    )
    return np.where(touching[..., None], f, 0.0).sum(1), touching.sum()


def test_sources_and_options():
    names = ["common.cl", "grid.cl", "small.cl", "reduce.cl"]
    assert [p.name for p in source_files()] == names
    assert all(p.is_file() for p in source_files())
    assert build_options("double", True, 64) == [
        "-DREAL=double",
        "-DREAL2=double2",
        "-DGROUP_SIZE=64",
        "-DREAL_IS_DOUBLE",
        "-DWITH_SHEAR",
    ]
    with pytest.raises(ValueError):
        build_options("half")
    with pytest.raises(ValueError, match="power of two"):
        build_options("float", group=96)
    assert build_options("float", compensated=True)[-1] == "-DCOMPENSATED"
    with pytest.raises(ValueError, match="compensated positions are for real='float' only"):
        build_options("double", compensated=True)
    # The compensated pair needs IEEE arithmetic the compiler does not re-associate.
    for real, shear, comp in (("float", True, True), ("double", True, False)):
        for option in build_options(real, shear, compensated=comp):
            assert not any(w in option for w in ("fast", "unsafe", "finite", "mad")), option


def test_chunk_plans_cover_the_length_with_a_few_chunks_per_compute_unit():
    for length in (1, 5, 64, 65, 139251):
        for units in (1, 2, 132):
            chunks, chunk = chunk_plan(length, units)
            assert chunks * chunk >= length > (chunks - 1) * chunk
            assert chunks <= max(1, 32 * units)
            assert 1 <= chunk_local_size(chunks, units) <= max(1, chunks)


def test_group_and_local_sizes_follow_the_device(queue, programs):
    device = queue.device
    group = group_of(queue)
    assert group & (group - 1) == 0 and group <= min(256, device.max_work_group_size)
    kernel = programs["float", False].collide_small
    info = cl.kernel_work_group_info
    multiple = kernel.get_work_group_info(info.PREFERRED_WORK_GROUP_SIZE_MULTIPLE, device)
    local = local_size(kernel, device)
    assert local % multiple == 0 and 0 < local <= 128
    assert local <= kernel.get_work_group_info(info.WORK_GROUP_SIZE, device)


# Cell sides: the scan covers blocks of GROUP_SIZE * 4 cells; these give grids of one
# partial block, several blocks with a partial last one, and over a hundred blocks.
@pytest.mark.parametrize("shape", ["chunks", "blocks"])
@pytest.mark.parametrize("cell", [0.2, 0.03, CELL, 0.5 * CELL])
def test_grid_matches_cpu_random_positions(queue, programs, cell, shape):
    rng = np.random.default_rng(int(1 / cell))
    pos = rng.uniform(0.0, [BOX_W, BOX_H], size=(3000, 2)).astype(np.float32)
    pos[:4] = [[0.0, 0.0], [BOX_W, BOX_H], [-0.1, 0.3], [0.3, 5.0]]  # borders and clamping
    pos[4:40] = np.round(pos[4:40] / cell) * cell  # exactly on cell borders
    cell_start, sorted_idx = grid_on_device(queue, programs["float", False], pos, cell, shape=shape)
    dims = grid_dims(BOX_W, BOX_H, cell)
    expected_start, expected_idx = build_grid_cpu(pos, np.float32(1.0 / cell), *dims)
    np.testing.assert_array_equal(cell_start, expected_start)
    np.testing.assert_array_equal(sorted_idx, expected_idx)


@pytest.mark.parametrize("n_cells", [1, 2, 63, 64, 65, 1023, 1024, 1025, 4096 * 3 + 5, 139251])
def test_block_scan_is_the_exclusive_prefix_sum_with_the_total_last(queue, programs, n_cells):
    """The "blocks" scan against numpy, for lengths around block boundaries (a block is
    GROUP_SIZE * 4 cells) and about the paper scene's grid (140,000 cells), counts up to
    50 a cell."""
    program = programs["float", False]
    counts = np.random.default_rng(n_cells).integers(0, 50, n_cells).astype(np.int32)
    start = cl.Buffer(queue.context, MF.READ_WRITE, 4 * (n_cells + 1))
    run_block_scan(queue, program, to_device(queue, counts), n_cells, start)
    expected = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    np.testing.assert_array_equal(from_device(queue, start, n_cells + 1, np.int32), expected)


@pytest.mark.parametrize("rows", [1, 2, 3])
@pytest.mark.parametrize("n_cells", [1, 2, 63, 64, 65, 1025, 4096 * 3 + 5, 139251])
def test_chunk_scan_gives_each_row_its_first_slots(queue, programs, n_cells, rows):
    """The "chunks" scan against numpy, for lengths around the range boundaries and about
    the paper scene's grid (140,000 cells): cell_start is the exclusive prefix sum of the
    cells' totals over every row, and row u's count of cell c becomes the slot after the
    cell's members in the cells below c and in rows below u."""
    program = programs["float", False]
    counts = np.random.default_rng(n_cells + rows).integers(0, 20, (rows, n_cells))
    counts = counts.astype(np.int32)
    buffer = to_device(queue, counts)
    start = cl.Buffer(queue.context, MF.READ_WRITE, 4 * (n_cells + 1))
    run_chunk_scan(queue, program, buffer, rows, n_cells, start)
    flat = counts.T.reshape(-1)  # cell by cell, rows in order
    slots = np.concatenate([[0], np.cumsum(flat)[:-1]]).reshape(n_cells, rows).T
    totals = counts.sum(axis=0)
    expected = np.concatenate([[0], np.cumsum(totals)]).astype(np.int32)
    np.testing.assert_array_equal(from_device(queue, start, n_cells + 1, np.int32), expected)
    got = from_device(queue, buffer, (rows, n_cells), np.int32)
    np.testing.assert_array_equal(got, slots.astype(np.int32))


def test_block_grid_build_leaves_the_counts_zero_for_the_next_one(queue, programs):
    program = programs["float", False]
    rng = np.random.default_rng(3)
    grid_w, grid_h = grid_dims(BOX_W, BOX_H, CELL)
    n_cells = grid_w * grid_h
    count = cl.Buffer(queue.context, MF.READ_WRITE, 4 * n_cells)
    program.fill_int(queue, (n_cells,), None, count, np.int32(n_cells), np.int32(0))
    for _ in range(2):  # the second build reuses the first one's counts, unfilled
        pos = rng.uniform(0, [BOX_W, BOX_H], (500, 2)).astype(np.float32)
        cell_start, sorted_idx = device_grid(
            queue, program, to_device(queue, pos), 500, np.float32, 1.0 / CELL, grid_w,
            grid_h, count=count, shape="blocks",
        )  # fmt: skip
        assert not from_device(queue, count, n_cells, np.int32).any()
        expected = build_grid_cpu(pos, 1.0 / CELL, grid_w, grid_h)
        assert np.array_equal(from_device(queue, cell_start, n_cells + 1, np.int32), expected[0])
        assert np.array_equal(from_device(queue, sorted_idx, 500, np.int32), expected[1])


@pytest.mark.parametrize("rows", [1, 2, 5])
def test_chunk_grid_build_needs_nothing_zero_on_entry(queue, programs, rows):
    """The "chunks" build on histogram rows full of another build's slots (and of
    garbage), twice, any number of rows: each time the numpy grid."""
    program = programs["float", False]
    rng = np.random.default_rng(rows)
    grid_w, grid_h = grid_dims(BOX_W, BOX_H, CELL)
    n_cells = grid_w * grid_h
    count = to_device(queue, rng.integers(-9, 999, rows * n_cells).astype(np.int32))
    for n in (500, 37):
        pos = rng.uniform(0, [BOX_W, BOX_H], (n, 2)).astype(np.float32)
        cell_start, sorted_idx = device_grid(
            queue, program, to_device(queue, pos), n, np.float32, 1.0 / CELL, grid_w,
            grid_h, count=count, shape="chunks", rows=rows,
        )  # fmt: skip
        expected = build_grid_cpu(pos, 1.0 / CELL, grid_w, grid_h)
        assert np.array_equal(from_device(queue, cell_start, n_cells + 1, np.int32), expected[0])
        assert np.array_equal(from_device(queue, sorted_idx, n, np.int32), expected[1])


def test_grid_all_discs_in_one_cell(queue, programs):
    rng = np.random.default_rng(1)
    pos = rng.uniform(0.401, 0.419, size=(700, 2)).astype(np.float32)
    cell_start, sorted_idx = grid_on_device(queue, programs["float", False], pos)
    expected_start, expected_idx = build_grid_cpu(pos, 1.0 / CELL, *grid_dims(BOX_W, BOX_H, CELL))
    np.testing.assert_array_equal(cell_start, expected_start)
    np.testing.assert_array_equal(sorted_idx, expected_idx)
    assert np.max(np.diff(cell_start)) == 700
    np.testing.assert_array_equal(sorted_idx, np.arange(700))


def test_grid_double(queue, programs):
    programs["double", False]  # skips without fp64
    rng = np.random.default_rng(2)
    pos = rng.uniform(0.0, [BOX_W, BOX_H], size=(2000, 2))
    cell_start, sorted_idx = grid_on_device(queue, programs["double", False], pos)
    expected_start, expected_idx = build_grid_cpu(pos, 1.0 / CELL, *grid_dims(BOX_W, BOX_H, CELL))
    np.testing.assert_array_equal(cell_start, expected_start)
    np.testing.assert_array_equal(sorted_idx, expected_idx)


@pytest.mark.parametrize("shear", [False, True])
def test_collide_small_float32_matches_float64_brute_force(any_device, queue, programs, shear):
    rng = np.random.default_rng(3)
    pos, vel = packed_small(rng)
    pos32, vel32 = pos.astype(np.float32), vel.astype(np.float32)
    force = collide_on_device(queue, programs["float", shear], pos32, vel32)
    k_t = K_T if shear else 0.0
    expected, n_contacts = brute_small_forces(
        pos32.astype(np.float64), vel32.astype(np.float64), k_t
    )
    assert n_contacts > 2 * len(pos)
    # The float32 overlap d - |r| carries ~1e-7 d of round-off per contact
    # (observed max error 1.3e-7 k d over ~6 contacts on PoCL); tolerance 1e-6 k d
    # (times the device kind's ulp factor), while one typical contact force is ~0.05 k d.
    atol = 1e-6 * K * 2 * RADIUS * ulp_factor(any_device)
    np.testing.assert_allclose(force, expected, rtol=0, atol=atol)


def test_collide_small_reports_each_discs_nearest_neighbour(any_device, queue, programs):
    rng = np.random.default_rng(4)
    pos, vel = packed_small(rng, n_target=400)
    _, nearest = collide_with_nearest(queue, programs["double", False], pos, vel)
    d = np.hypot(*(pos[:, None] - pos[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    # the 3 x 3 cells hold every disc within one diameter; beyond that the kernel
    # may report any distance of at least a diameter (capped at 3 radii)
    close = d.min(axis=1) < 2 * RADIUS
    np.testing.assert_allclose(
        nearest[close], d.min(axis=1)[close], rtol=1e-12 * ulp_factor(any_device)
    )
    assert (nearest[~close] >= 2 * RADIUS * (1 - 1e-12 * ulp_factor(any_device))).all()


def test_collide_small_double_matches_brute_force(any_device, queue, programs):
    rng = np.random.default_rng(4)
    pos, vel = packed_small(rng, n_target=800)
    force = collide_on_device(queue, programs["double", False], pos, vel)
    expected, _ = brute_small_forces(pos, vel, 0.0)
    np.testing.assert_allclose(
        force, expected, rtol=0, atol=1e-12 * K * RADIUS * ulp_factor(any_device)
    )


def test_collide_small_collapsed_cluster(any_device, queue, programs):
    # All discs in one cell: every pair found.
    rng = np.random.default_rng(5)
    pos = rng.uniform(0.401, 0.413, size=(200, 2))  # all pairs closer than 2 r
    vel = np.zeros_like(pos)
    force = collide_on_device(queue, programs["double", False], pos, vel)
    expected, n_contacts = brute_small_forces(pos, vel, 0.0)
    assert n_contacts == 200 * 199
    np.testing.assert_allclose(
        force, expected, rtol=0, atol=1e-12 * K * RADIUS * 200 * ulp_factor(any_device)
    )


@pytest.mark.parametrize("real", ["float", "float+c"])
def test_grid_and_collide_repeat_bit_for_bit(queue, programs, real):
    rng = np.random.default_rng(6)
    pos, vel = packed_small(rng, n_target=3000)
    pos32, lo = split32(pos)  # the plain kernel ignores lo
    vel32 = vel.astype(np.float32)
    radius_lo = wall_lows(RADIUS, BOX_W, BOX_H)[0]
    first, second = (
        collide_on_device(queue, programs[real, True], pos32, vel32, K_T, lo, radius_lo)
        for _ in range(2)
    )
    assert first.tobytes() == second.tobytes()


def integrate_on_device(
    queue, program, pos, vel, force_ss, force_ls, perm, ids, dt, g, pos_lo=None, lows=None
):
    """(pos, vel, ids) after one step; with ``pos_lo`` given (a compensated program),
    (pos, pos_lo, vel, ids). lows: the wall scalars (wall_lows, or zeros)."""
    real = pos.dtype.type
    n = len(pos)
    out = [cl.Buffer(queue.context, MF.READ_WRITE, pos.nbytes) for _ in range(3)]
    ids_out = cl.Buffer(queue.context, MF.READ_WRITE, 4 * n)
    lo_in = to_device(queue, np.zeros_like(pos) if pos_lo is None else pos_lo)
    lows = (real(0.0),) * 3 if lows is None else lows
    program.integrate_small(
        queue, (n,), None, to_device(queue, pos), lo_in, to_device(queue, vel),
        to_device(queue, force_ss), to_device(queue, force_ls),
        to_device(queue, perm.astype(np.int32)), np.int32(n), real(MASS), real(dt), real(g[0]),
        real(g[1]), real(BOX_W), real(BOX_H), real(RADIUS), *lows, real(K), real(C_WALL),
        out[0], out[2], out[1], to_device(queue, ids.astype(np.int32)), ids_out,
    )  # fmt: skip
    result = [
        from_device(queue, out[0], pos.shape, pos.dtype),
        from_device(queue, out[1], pos.shape, pos.dtype),
        from_device(queue, ids_out, n, np.int32),
    ]
    if pos_lo is not None:
        result.insert(1, from_device(queue, out[2], pos.shape, pos.dtype))
    return tuple(result)


@pytest.mark.parametrize("real", ["float", "double"])
def test_integrate_small_with_walls_and_permutation(any_device, queue, programs, real):
    dtype = np.float32 if real == "float" else np.float64
    rng = np.random.default_rng(7)
    n = 1000
    pos = rng.uniform(0.0, [BOX_W, BOX_H], size=(n, 2))
    pos[:20, 0] = rng.uniform(0.0, RADIUS, 20)  # in contact with the walls
    pos[20:40, 1] = BOX_H - rng.uniform(0.0, RADIUS, 20)
    vel = rng.normal(0.0, 0.1, size=(n, 2))
    force_ss = rng.normal(0.0, 1e-2, size=(n, 2))
    force_ls = rng.normal(0.0, 1e-2, size=(n, 2))
    pos, vel, force_ss, force_ls = (a.astype(dtype) for a in (pos, vel, force_ss, force_ls))
    ids = rng.permutation(n) + 1000
    dt, g = 1e-4, (0.3, -9.81)

    identity = np.arange(n)
    x_id, v_id, ids_id = integrate_on_device(
        queue, programs[real, False], pos, vel, force_ss, force_ls, identity, ids, dt, g
    )

    p64, u64 = pos.astype(np.float64), vel.astype(np.float64)
    wall = np.zeros((n, 2))
    for axis, size in ((0, BOX_W), (1, BOX_H)):
        low, high = p64[:, axis] < RADIUS, p64[:, axis] > size - RADIUS
        wall[low, axis] += K * (RADIUS - p64[low, axis]) - C_WALL * u64[low, axis]
        wall[high, axis] -= K * (p64[high, axis] - (size - RADIUS)) + C_WALL * u64[high, axis]
    v_new = u64 + dt * ((force_ss + force_ls.astype(np.float64) + wall) / MASS + np.array(g))
    x_new = p64 + dt * v_new
    if real == "float":
        # The wall overlap x - (box - r) cancels: its error is ~ulp(box), times k dt / m.
        eps = np.finfo(np.float32).eps
        v_tol = 4 * eps * np.abs(v_new).max() + 4 * eps * BOX_W * K * dt / MASS
        x_tol = 4 * eps * BOX_W + dt * v_tol
    else:
        v_tol, x_tol = 1e-13, 1e-15
    v_tol, x_tol = v_tol * ulp_factor(any_device), x_tol * ulp_factor(any_device)
    np.testing.assert_allclose(v_id, v_new, rtol=0, atol=v_tol)
    np.testing.assert_allclose(x_id, x_new, rtol=0, atol=x_tol)
    np.testing.assert_array_equal(ids_id, ids)

    perm = rng.permutation(n)
    x_p, v_p, ids_p = integrate_on_device(
        queue, programs[real, False], pos, vel, force_ss, force_ls, perm, ids, dt, g
    )
    assert x_p.tobytes() == x_id[perm].tobytes()
    assert v_p.tobytes() == v_id[perm].tobytes()
    np.testing.assert_array_equal(ids_p, ids[perm])


def nearest_chunks_on_device(queue, program, nearest, ids, chunk, shape):
    n = len(nearest)
    n_chunks = -(-n // chunk)
    mins = cl.Buffer(queue.context, MF.READ_WRITE, nearest.itemsize * n_chunks)
    discs = cl.Buffer(queue.context, MF.READ_WRITE, 4 * n_chunks)
    args = to_device(queue, nearest), to_device(queue, ids), np.int32(n), np.int32(chunk)
    if shape == "blocks":
        group = group_of(queue)
        program.nearest_blocks(queue, (n_chunks * group,), (group,), *args, mins, discs)
    else:
        local = chunk_local_size(n_chunks, queue.device.max_compute_units)
        size = (-(-n_chunks // local) * local,)
        program.nearest_chunks(queue, size, (local,), *args, mins, discs)
    return (
        from_device(queue, mins, n_chunks, nearest.dtype),
        from_device(queue, discs, n_chunks, np.int32),
    )


def serial_nearest_chunks(nearest, ids, chunk):
    """The kernel's contract: per chunk, a serial loop that keeps the first value and
    replaces it by any strictly smaller one."""
    mins, discs = [], []
    for begin in range(0, len(nearest), chunk):
        best, where = nearest[begin], begin
        for i in range(begin + 1, min(begin + chunk, len(nearest))):
            if nearest[i] < best:
                best, where = nearest[i], i
        mins.append(best)
        discs.append(ids[where])
    return np.array(mins, nearest.dtype), np.array(discs, np.int32)


@pytest.mark.parametrize("shape", ["chunks", "blocks"])
@pytest.mark.parametrize("chunk", [1, 100, 256, 1024, 5000])
def test_nearest_chunks_give_each_chunks_minimum_and_its_disc(queue, programs, chunk, shape):
    program = programs["float", False]
    rng = np.random.default_rng(4)
    nearest = rng.uniform(1.0, 3.0, 3000).astype(np.float32)
    nearest[[5, 7, 700, 2100, 2101]] = [0.5, 0.5, 0.25, 0.75, 0.75]  # ties: first slot
    nearest[[1000, 1500]] = np.inf  # no neighbour found
    nearest[[1030, 2048]] = np.nan  # a NaN in a chunk's first slot wins, elsewhere loses
    nearest[[1024, 2999]] = [-0.0, 0.0]  # equal to each other
    ids = rng.permutation(len(nearest)).astype(np.int32)
    got_min, got_disc = nearest_chunks_on_device(queue, program, nearest, ids, chunk, shape)
    want_min, want_disc = serial_nearest_chunks(nearest, ids, chunk)
    assert got_min.tobytes() == want_min.tobytes()  # NaNs and signed zeros included
    np.testing.assert_array_equal(got_disc, want_disc)


@pytest.mark.parametrize("shape", ["chunks", "blocks"])
def test_nearest_chunks_all_equal_and_all_nan(queue, programs, shape):
    program = programs["float", False]
    ids = np.arange(600, dtype=np.int32) + 7
    for values in (np.full(600, 2.0, np.float32), np.full(600, np.nan, np.float32)):
        got = nearest_chunks_on_device(queue, program, values, ids, 256, shape)
        want = serial_nearest_chunks(values, ids, 256)
        assert got[0].tobytes() == want[0].tobytes()
        np.testing.assert_array_equal(got[1], want[1])


@pytest.mark.parametrize("real", ["float", "double"])
def test_coupled_steps_track_float64_reference(any_device, queue, programs, real):
    """OpenCL small discs + numba large discs vs reference_step over 20 steps.

    In double the two paths agree to round-off; in float32 the positions'
    round-off (ulp ~6e-8 at 0.5) enters each overlap and grows a little per step.
    """
    program = programs[real, True]
    dtype = np.float32 if real == "float" else np.float64
    rng = np.random.default_rng(8)
    pos_s, vel_s = packed_small(rng, n_target=1000, spacing=2.05 * RADIUS)
    rad_L = np.array([0.05, 0.08, 0.06])
    pos_L = np.array([[0.2, 0.08], [0.5, 0.12], [0.636, 0.12]])  # last two touch
    vel_L = np.array([[0.0, 0.5], [0.3, -0.2], [-0.4, 0.0]])
    mass_L = MASS * (rad_L / RADIUS) ** 2
    # Drop the small discs under the large ones, then grow the large ones a
    # little: shallow large-small overlaps (deep ones would explode).
    gap = np.hypot(*(pos_s[:, None] - pos_L[None]).transpose(2, 0, 1)) - rad_L - RADIUS
    keep = gap.min(1) > 0.0
    rad_L = rad_L + 0.2 * RADIUS
    pos_s, vel_s = pos_s[keep].astype(dtype), vel_s[keep].astype(dtype)
    n = len(pos_s)
    dt = math.pi / math.sqrt(K / (MASS / 2)) / 50
    g = (0.0, -9.81)
    grid_w, grid_h = grid_dims(BOX_W, BOX_H, CELL)
    inv_cell = dtype(1.0 / CELL)

    ref = [a.astype(np.float64) for a in (pos_s, vel_s, pos_L, vel_L)]
    pL, vL = pos_L.copy(), vel_L.copy()
    zL, zs = np.zeros_like(pL), np.zeros_like(pos_s)  # the plain path's low parts: zero
    force_ll = np.zeros((3, 2))
    force_lb = np.zeros((3, 2))
    force_s_ls = np.zeros((n, 2))
    ids = np.arange(n)
    largest = np.zeros(3)  # largest |force| seen: small-small, large-small, large-large
    for _ in range(20):
        reference_step(*ref, rad_L, mass_L, RADIUS, MASS, K, ZETA, K_T, dt, *g, BOX_W, BOX_H)

        force_ss = collide_on_device(queue, program, pos_s, vel_s)
        cell_start, sorted_idx = build_grid_cpu(pos_s, inv_cell, grid_w, grid_h)
        collide_large_small(
            0, 3, pL, zL, vL, rad_L, mass_L, pos_s, zs, vel_s, RADIUS, MASS, cell_start,
            sorted_idx, inv_cell, grid_w, grid_h, K, ZETA, K_T, force_s_ls, force_lb,
        )  # fmt: skip
        collide_large_large(pL, zL, vL, rad_L, mass_L, K, ZETA, K_T, force_ll)
        integrate_large(
            pL, zL, vL, force_ll, force_lb, mass_L, rad_L, dt, *g, BOX_W, BOX_H, K, ZETA, False
        )
        pos_s, vel_s, _ = integrate_on_device(
            queue, program, pos_s, vel_s, force_ss, force_s_ls.astype(dtype), ids, ids, dt, g
        )
        largest = np.maximum(largest, [np.abs(f).max() for f in (force_ss, force_s_ls, force_ll)])
    assert np.all(largest > 0)  # every kind of contact took part
    v_scale = np.abs(ref[1]).max()
    if real == "double":
        pos_tol, vel_tol, pos_L_tol, vel_L_tol = 1e-14, 1e-12 * v_scale, 1e-14, 1e-12
    else:
        pos_tol, vel_tol, pos_L_tol, vel_L_tol = 2e-4 * RADIUS, 5e-4 * v_scale, 1e-8, 2e-6
    factor = ulp_factor(any_device)
    pos_tol, vel_tol, pos_L_tol, vel_L_tol = (
        t * factor for t in (pos_tol, vel_tol, pos_L_tol, vel_L_tol)
    )
    np.testing.assert_allclose(pos_s, ref[0], rtol=0, atol=pos_tol)
    np.testing.assert_allclose(vel_s, ref[1], rtol=0, atol=vel_tol)
    np.testing.assert_allclose(pL, ref[2], rtol=0, atol=pos_L_tol)
    np.testing.assert_allclose(vL, ref[3], rtol=0, atol=vel_L_tol)


def test_compensated_collide_small_reads_the_low_parts(any_device, queue, programs):
    """Positions across the box (up to 0.88 m, ulp 6e-8 m) as float32 pairs: the
    compensated kernel gives the float64 forces of the exact positions to float32
    round-off of the overlaps; the plain kernel on the rounded positions misses up to
    ulp / 2 of each and is an order of magnitude further off."""
    rng = np.random.default_rng(10)
    pos, vel = packed_small(rng)
    vel32 = vel.astype(np.float32)
    hi, lo = split32(pos)
    expected, n_contacts = brute_small_forces(pos, vel32.astype(np.float64), 0.0)
    assert n_contacts > 2 * len(pos)
    radius_lo = wall_lows(RADIUS, BOX_W, BOX_H)[0]
    program = programs["float+c", False]
    compensated = collide_on_device(queue, program, hi, vel32, 0.0, lo, radius_lo)
    plain = collide_on_device(queue, programs["float", False], hi, vel32, 0.0, lo)
    # measured 3.1e-8 and 5.1e-6 k d on PoCL: the compensated bound 1e-7 k d counts
    # float32 round-off of the overlaps, so it takes the device kind's ulp factor; the
    # plain error (the positions' rounding, no round-off) stays 30 times that.
    err_c = np.abs(compensated - expected).max() / (K * 2 * RADIUS)
    err_p = np.abs(plain - expected).max() / (K * 2 * RADIUS)
    assert err_c < 1e-7 * ulp_factor(any_device) and err_p > 30 * err_c


def test_compensated_collide_small_resolves_nanometre_overlaps(any_device, queue, programs):
    """Pairs at rest across (0.3-0.75, 0.2-0.65) m overlapping by 1e-10 to 1e-8 m in
    random directions (a stiff pile's resting contacts): the compensated force is
    k delta to an overlap of 1e-13 m (measured 4.6e-14 m on PoCL, the pairs' own 48 bits),
    touching pairs all found; a float |r| resolves an overlap to ulp(2 r) only (1.9e-9 m
    here) and the plain kernel also loses each position's rounding: measured 4.4e-8 m.
    A compiler that does not fuse the exact products (common.cl) fails the first bound."""
    rng = np.random.default_rng(13)
    n_pairs = 100  # on a 10 x 10 lattice of centres 5 radii apart
    delta = 10 ** rng.uniform(-10, -8, n_pairs)
    angle = rng.uniform(0, 2 * np.pi, n_pairs)
    lattice = np.stack(np.meshgrid(np.arange(10), np.arange(10)), -1).reshape(-1, 2)
    centre = np.array([0.3, 0.2]) + 0.05 * lattice
    half = (2 * RADIUS - delta) / 2
    offset = np.stack([np.cos(angle), np.sin(angle)], 1) * half[:, None]
    pos = np.concatenate([centre - offset, centre + offset])
    vel = np.zeros((2 * n_pairs, 2), np.float32)
    hi, lo = split32(pos)
    radius_lo = wall_lows(RADIUS, BOX_W, BOX_H)[0]
    f_c = collide_on_device(queue, programs["float+c", False], hi, vel, 0.0, lo, radius_lo)
    f_p = collide_on_device(queue, programs["float", False], hi, vel, 0.0, lo)
    expected = K * delta
    # the force on the first disc of each pair pushes it away from the second: along -offset
    unit = offset / half[:, None]
    got_c = -(f_c[:n_pairs] * unit).sum(1)
    got_p = -(f_p[:n_pairs] * unit).sum(1)
    err_c = np.abs(got_c - expected).max() / K  # as an overlap, m
    err_p = np.abs(got_p - expected).max() / K
    # 1e-13 m counts the pairs' round-off (the device kind's factor: 3e-13 m on a GPU,
    # still four orders under float resolution); the plain bound is no round-off count.
    assert err_c < 1e-13 * ulp_factor(any_device) and err_p > 1e-10


def test_compensated_integrate_small_keeps_sub_ulp_steps(any_device, queue, programs):
    """3,000 steps of up to 5e-9 m (a twelfth of an ulp at 0.6 m), no force: the
    compensated pair follows the float64 sum to 1e-11 m (measured 1.6e-12 m on PoCL, the
    low part's own rounding); the plain kernel never moves a disc (each step is under
    half an ulp, rounded away with or without a fused multiply-add)."""
    rng = np.random.default_rng(11)
    n, dt = 500, 2.55e-6
    start = rng.uniform(0.3, 0.65, (n, 2))  # clear of the walls (box 0.9 x 0.7)
    vel = rng.uniform(-2e-3, 2e-3, (n, 2)).astype(np.float32)
    none, ids = np.zeros((n, 2), np.float32), np.arange(n)
    lows = wall_lows(RADIUS, BOX_W, BOX_H)
    hi, lo = split32(start)
    plain = hi.copy()
    for _ in range(3000):
        hi, lo, _, _ = integrate_on_device(
            queue, programs["float+c", False], hi, vel, none, none, ids, ids, dt, (0, 0), lo, lows
        )
    for _ in range(100):
        plain, _, _ = integrate_on_device(
            queue, programs["float", False], plain, vel, none, none, ids, ids, dt, (0, 0)
        )
    x64 = start + 3000 * dt * vel.astype(np.float64)
    err = np.abs(hi.astype(np.float64) + lo - x64).max()
    assert err < 1e-11 * ulp_factor(any_device)  # a round-off count: the kind's factor
    assert np.array_equal(plain, start.astype(np.float32))


def test_compensated_walls_see_the_exact_radius_and_position(any_device, queue, programs):
    """Discs at rest 1e-9 to 1e-7 m into each of the four walls (stiff resting contacts),
    one step: the compensated kernel's velocity change is the float64 one of the exact
    positions and radius within 1e-5 (measured 3e-7 on PoCL); the plain kernel, which
    rounds both to float32 (ulp / 2 up to 3e-8 m), is off by up to twice the force
    (measured 2.2)."""
    rng = np.random.default_rng(12)
    n, dt = 400, 1e-6
    depth = rng.uniform(1e-9, 1e-7, n)
    along = rng.uniform(0.1, 0.6, n)
    wall = np.arange(n) % 4  # left, right, bottom, top
    pos = np.empty((n, 2))
    pos[:, 0] = np.select([wall == 0, wall == 1], [RADIUS - depth, BOX_W - RADIUS + depth], along)
    pos[:, 1] = np.select([wall == 2, wall == 3], [RADIUS - depth, BOX_H - RADIUS + depth], along)
    vel = np.zeros((n, 2), np.float32)  # at rest: the change is the spring's alone
    none, ids = np.zeros((n, 2), np.float32), np.arange(n)
    u = vel.astype(np.float64)
    sign = np.select([wall == 0, wall == 1, wall == 2], [1.0, -1.0, 1.0], -1.0)
    axis = (wall >= 2).astype(int)
    expected = np.zeros((n, 2))
    rows = np.arange(n)
    expected[rows, axis] = sign * K * depth - C_WALL * u[rows, axis]
    expected = dt * expected / np.float32(MASS)
    hi, lo = split32(pos)
    lows = wall_lows(RADIUS, BOX_W, BOX_H)
    _, _, v_c, _ = integrate_on_device(
        queue, programs["float+c", False], hi, vel, none, none, ids, ids, dt, (0, 0), lo, lows
    )
    _, v_p, _ = integrate_on_device(
        queue, programs["float", False], hi, vel, none, none, ids, ids, dt, (0, 0)
    )
    scale = np.abs(expected).max(axis=1)
    err_c = (np.abs(v_c - u - expected).max(axis=1) / scale).max()
    err_p = (np.abs(v_p - u - expected).max(axis=1) / scale).max()
    # 1e-5 is a round-off bound (the kind's factor); the plain one is the rounding of the
    # positions and radius themselves, a fixed 0.1.
    assert err_c < 1e-5 * ulp_factor(any_device) and err_p > 0.1


def test_grid_rows_follow_the_units_within_the_discs_and_the_memory_cap():
    from kernels.opencl import GRID_ROW_ENTRIES

    assert grid_rows(50_000, 2, 140_000) == 2  # the paper scene on 2 cores
    assert grid_rows(50_000, 64, 140_000) == GRID_ROW_ENTRIES // 140_000  # 29 rows
    assert grid_rows(3, 8, 100) == 3  # no more chunks than discs
    assert grid_rows(0, 8, 100) == 1
    assert grid_rows(10**6, 16, 10**7) == 1  # a box of many cells: one row
