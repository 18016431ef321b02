"""kernels.small_cpu (the small-disc phases in numba) against the OpenCL kernels of grid.cl
and small.cl, and against float64.

Tolerances. Against PoCL's CPU device: bit for bit, in float32, compensated float32 and
float64, with and without shear: the numba kernels do the same float operations in the
same order, with a fused multiply-add wherever PoCL's compiler contracts ``a * b + c``
(clang's FP_CONTRACT ON: the first product of an expression, the builtin ``dot`` not).
Against a GPU, whose compiler may contract elsewhere and whose sqrt and division may be
off by 3 and 2.5 ulp (``devicekinds``): forces within 1e-6 k d per disc in float32 (a few
ulp of the contact forces, ~0.05 k d each, summed over up to 6 contacts) and 1e-12 k r in
float64, states within the same bounds carried through dt / m. Against the float64
brute force and reference step: the float32 round-off of the overlaps, 1e-6 k d per disc
(the bound of tests/test_kernels_opencl.py).
"""

import math

import numpy as np
import pyopencl as cl
import pytest
from devicekinds import need_fp64

from kernels import small_cpu
from kernels.grid_cpu import build_grid_cpu, grid_dims
from kernels.opencl import build_program, wall_lows
from kernels.reference import reference_step
from sim_tasks.model.contact import damping_ratio

pytest_plugins = ["devices"]  # the any_device fixture
pytestmark = pytest.mark.timeout(120)

RADIUS = 1.0e-3
MASS = math.pi * RADIUS**2
K = 1.0e3
ZETA = damping_ratio(0.5)
C_SS = 2 * ZETA * math.sqrt(K * MASS / 2)
C_WALL = 2 * ZETA * math.sqrt(K * MASS)
BOX_W, BOX_H = 0.12, 0.1
CELL = 2 * RADIUS * (1 + 1e-3)
GRID_W, GRID_H = grid_dims(BOX_W, BOX_H, CELL)
DT = 2.5e-6
GRAVITY = (0.0, -9.81)
MF = cl.mem_flags
BUILDS = ["float", "float+c", "double"]
DTYPE = {
    "float": np.dtype(np.float32),
    "float+c": np.dtype(np.float32),
    "double": np.dtype(np.float64),
}


def packing(n, seed, spacing=1.9 * RADIUS):
    """A jittered lattice from 0.9 r off the left and bottom walls (overlapping them), most
    neighbours overlapping; float64 positions and velocities (n, 2)."""
    rng = np.random.default_rng(seed)
    nx = int((BOX_W - 2 * RADIUS) / spacing)
    ys, xs = np.divmod(np.arange(n), nx)
    pos = 0.9 * RADIUS + spacing * np.stack([xs, ys], axis=1).astype(float)
    pos += rng.normal(0.0, 0.08 * RADIUS, size=pos.shape)
    pos[:, 0] = np.minimum(pos[:, 0], BOX_W - 0.9 * RADIUS)  # the right wall overlapped
    return pos, rng.normal(0.0, 0.1, size=pos.shape)


class State:
    """One build's inputs: stored positions (pair), velocities and scalars in its type."""

    def __init__(self, build, pos64, vel64, k_t):
        self.build, self.dtype = build, DTYPE[build]
        self.compensated = build == "float+c"
        r = self.real = self.dtype.type
        self.pos = pos64.astype(self.dtype)
        self.pos_lo = (pos64 - self.pos).astype(self.dtype) if self.compensated else 0 * self.pos
        self.vel = vel64.astype(self.dtype)
        self.n = len(pos64)
        self.k_t = k_t
        lows = wall_lows(RADIUS, BOX_W, BOX_H) if self.compensated else (r(0),) * 3
        self.lows = tuple(r(v) for v in lows)
        self.grid_scalars = (r(1 / CELL), GRID_W, GRID_H)
        self.collide_scalars = (r(RADIUS), self.lows[0], r(K), r(C_SS), r(k_t))
        self.integrate_scalars = (
            r(MASS), r(DT), r(GRAVITY[0]), r(GRAVITY[1]), r(BOX_W), r(BOX_H), r(RADIUS),
            *self.lows, r(K), r(C_WALL),
        )  # fmt: skip


# -- the numba side ---------------------------------------------------------------------
def cpu_grid(state, rows=1):
    """The numba grid on scratch counts of ``rows`` rows of the cells full of garbage (as a
    "chunks" GPU build leaves them): the first row comes back zero, the rest untouched."""
    n_cells = GRID_W * GRID_H
    cell_of = np.zeros(state.n, np.int32)
    count = np.random.default_rng(rows).integers(-5, 900, rows * n_cells).astype(np.int32)
    rest = count[n_cells:].copy()
    cell_start, sorted_idx = np.zeros(n_cells + 1, np.int32), np.zeros(state.n, np.int32)
    small_cpu.build_grid(state.pos, *state.grid_scalars, cell_of, count, cell_start, sorted_idx)
    assert not count[:n_cells].any()  # left zero for the next build, as order_cells leaves it
    assert np.array_equal(count[n_cells:], rest)
    return cell_start, sorted_idx


def cpu_collide(state, grid, ranges=None):
    force = np.full((state.n, 2), np.nan, state.dtype)
    nearest = np.full(state.n, np.nan, state.dtype)
    for lo, hi in ranges or [(0, state.n)]:
        small_cpu.collide_small(
            lo, hi, state.pos, state.pos_lo, state.vel, *grid, *state.grid_scalars,
            *state.collide_scalars, state.compensated, force, nearest,
        )  # fmt: skip
    return force, nearest


def cpu_integrate(state, force_ss, force_ls, perm, ranges=None):
    out = [np.full((state.n, 2), np.nan, state.dtype) for _ in range(3)]
    ids_out = np.full(state.n, -1, np.int32)
    ids = np.arange(100, 100 + state.n, dtype=np.int32)
    for lo, hi in ranges or [(0, state.n)]:
        small_cpu.integrate_small(
            lo, hi, state.pos, state.pos_lo, state.vel, force_ss, force_ls, perm,
            *state.integrate_scalars, state.compensated, *out, ids, ids_out,
        )  # fmt: skip
    return out[0], out[2], out[1], ids_out  # pos, vel, pos_lo, ids


# -- the OpenCL side ----------------------------------------------------------------------
_PROGRAMS: dict = {}


def kernels_for(device, build, shear):
    if build == "double":
        need_fp64(device)
    key = (device.name, build, shear)
    if key not in _PROGRAMS:
        real = "double" if build == "double" else "float"
        program = build_program(device.context, real, shear, compensated=build == "float+c")
        _PROGRAMS[key] = {k.function_name: k for k in program.all_kernels()}
    return _PROGRAMS[key]


def to_device(queue, array):
    array = np.ascontiguousarray(array)
    return cl.Buffer(queue.context, MF.READ_WRITE | MF.COPY_HOST_PTR, hostbuf=array)


def from_device(queue, buffer, like):
    out = np.empty_like(like)
    cl.enqueue_copy(queue, out, buffer)
    return out


def device_phases(device, state, force_ls, perm):
    """The OpenCL grid ("chunks" build, two rows, one scan range), collide_small and
    integrate_small on state: (cell_start, sorted_idx), (force, nearest), (pos, vel,
    pos_lo, ids)."""
    q, kern = device.queue, kernels_for(device, state.build, state.k_t > 0)
    n, n_cells, i32, r = state.n, GRID_W * GRID_H, np.int32, state.real
    ints = lambda size: to_device(q, np.zeros(max(size, 1), np.int32))  # noqa: E731
    rows = 2
    cell_of, count = ints(n), ints(rows * n_cells)
    cell_start, sorted_idx, sums = ints(n_cells + 1), ints(n), ints(1)
    pos, pos_lo, vel = (to_device(q, a) for a in (state.pos, state.pos_lo, state.vel))
    size = (max(n, 1),)
    one_each = ((rows,), (1,))
    grid = (i32(GRID_W), i32(GRID_H), i32(rows))
    kern["count_chunks"](q, *one_each, pos, i32(n), r(1 / CELL), *grid, cell_of, count)
    scan = (i32(n_cells), i32(rows), i32(n_cells))
    kern["chunk_totals"](q, (1,), None, count, *scan, sums)
    kern["chunk_scan"](q, (1,), None, count, *scan, sums, cell_start)
    kern["scatter_chunks"](
        q, *one_each, cell_of, i32(n), i32(n_cells), i32(rows), count, sorted_idx
    )
    force = to_device(q, np.zeros((n, 2), state.dtype))
    nearest = to_device(q, np.zeros(n, state.dtype))
    kern["collide_small"](
        q, size, None, pos, pos_lo, vel, i32(n), cell_start, sorted_idx, r(1 / CELL),
        i32(GRID_W), i32(GRID_H), *state.collide_scalars, force, nearest,
    )  # fmt: skip
    outs = [to_device(q, np.zeros((n, 2), state.dtype)) for _ in range(3)]
    ids_out = ints(n)
    ids = to_device(q, np.arange(100, 100 + n, dtype=np.int32))
    kern["integrate_small"](
        q, size, None, pos, pos_lo, vel, force, to_device(q, force_ls), to_device(q, perm),
        i32(n), *state.integrate_scalars, outs[0], outs[2], outs[1], ids, ids_out,
    )  # fmt: skip
    grid = (from_device(q, cell_start, np.zeros(n_cells + 1, np.int32)),)
    grid += (from_device(q, sorted_idx, np.zeros(n, np.int32)),)
    like = np.zeros((n, 2), state.dtype)
    collided = (from_device(q, force, like), from_device(q, nearest, like[:, 0]))
    stepped = tuple(from_device(q, b, like) for b in outs)
    return grid, collided, (*stepped, from_device(q, ids_out, np.zeros(n, np.int32)))


def assert_agree(device, got, want, atol):
    """Bit for bit on a CPU device, within atol on a GPU (module docstring)."""
    if device.is_gpu:
        np.testing.assert_allclose(got, want, rtol=0, atol=atol)
    else:
        np.testing.assert_array_equal(got, want)


def tolerances(state):
    """(force, velocity, position) bounds for a GPU device and for float64 comparisons."""
    scale = 1e-6 * K * 2 * RADIUS if state.dtype == np.float32 else 1e-12 * K * RADIUS
    return scale, scale * DT / MASS, scale * DT * DT / MASS


# -- tests ------------------------------------------------------------------------------
@pytest.mark.parametrize("build", BUILDS)
@pytest.mark.parametrize("shear", [0.0, 0.02])
def test_phases_agree_with_opencl(any_device, build, shear):
    """Grid, collision and integration (walls, a permutation, large-disc forces) against
    the OpenCL kernels on 2,000 overlapping discs."""
    pos64, vel64 = packing(2000, seed=3)
    state = State(build, pos64, vel64, shear)
    rng = np.random.default_rng(5)
    force_ls = rng.normal(0.0, 1e-3, (state.n, 2)).astype(state.dtype)
    perm = rng.permutation(state.n).astype(np.int32)
    grid, (d_force, d_nearest), d_step = device_phases(any_device, state, force_ls, perm)
    for rows in (1, 2):  # exactly n_cells counts, or a "chunks" build's two rows
        c_grid = cpu_grid(state, rows)
        np.testing.assert_array_equal(c_grid[0], grid[0])
        np.testing.assert_array_equal(c_grid[1], grid[1])
    force, nearest = cpu_collide(state, grid)
    f_tol, v_tol, x_tol = tolerances(state)
    assert_agree(any_device, force, d_force, f_tol)
    assert_agree(any_device, nearest, d_nearest, 1e-6 * RADIUS)
    step = cpu_integrate(state, d_force, force_ls, perm)
    assert_agree(any_device, step[0], d_step[0], x_tol + 4 * np.spacing(state.real(BOX_W)))
    assert_agree(any_device, step[1], d_step[1], v_tol)
    if state.compensated:
        assert_agree(any_device, step[2], d_step[2], x_tol + 4 * np.spacing(state.real(BOX_W)))
    np.testing.assert_array_equal(step[3], d_step[3])


@pytest.mark.parametrize("build", BUILDS)
def test_ranges_give_the_whole_phase(build):
    """Workers sharing a phase by [lo, hi) ranges write what one call over all does."""
    pos64, vel64 = packing(700, seed=4)
    state = State(build, pos64, vel64, 0.02)
    grid = cpu_grid(state)
    whole = cpu_collide(state, grid)
    split = cpu_collide(state, grid, ranges=[(0, 1), (1, 300), (300, 300), (300, 700)])
    for a, b in zip(whole, split, strict=True):
        np.testing.assert_array_equal(a, b)
    perm = np.random.default_rng(1).permutation(state.n).astype(np.int32)
    zeros = np.zeros_like(whole[0])
    one = cpu_integrate(state, whole[0], zeros, perm)
    parts = cpu_integrate(state, whole[0], zeros, perm, ranges=[(0, 350), (350, 700)])
    for name, a, b in zip(("pos", "vel", "pos_lo", "ids"), one, parts, strict=True):
        if name == "pos_lo" and not state.compensated:
            continue
        np.testing.assert_array_equal(a, b, err_msg=name)
    cell_of = np.zeros(state.n, np.int32)
    for lo, hi in [(0, 123), (123, 700)]:
        small_cpu.grid_cells(state.pos, lo, hi, *state.grid_scalars, cell_of)
    count = np.zeros(GRID_W * GRID_H, np.int32)
    cell_start, sorted_idx = np.zeros(len(count) + 1, np.int32), np.zeros(state.n, np.int32)
    small_cpu.grid_sort(cell_of, count, cell_start, sorted_idx)
    np.testing.assert_array_equal(cell_start, grid[0])
    np.testing.assert_array_equal(sorted_idx, grid[1])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_grid_matches_grid_cpu_with_strays_and_a_crowded_cell(dtype):
    """Positions outside the box, NaN, and 40 discs in one cell: kernels.grid_cpu's grid;
    most cells empty."""
    rng = np.random.default_rng(9)
    pos = rng.uniform(-0.02, BOX_W + 0.02, (500, 2))
    pos[:40] = 0.05 + rng.uniform(0, CELL, (40, 2))
    pos[45] = np.nan
    pos = pos.astype(dtype)
    n_cells = GRID_W * GRID_H
    cell_of, count = np.zeros(len(pos), np.int32), np.zeros(n_cells, np.int32)
    cell_start, sorted_idx = np.zeros(n_cells + 1, np.int32), np.zeros(len(pos), np.int32)
    small_cpu.build_grid(
        pos, dtype(1 / CELL), GRID_W, GRID_H, cell_of, count, cell_start, sorted_idx
    )
    assert not count.any()
    want = build_grid_cpu(pos, 1 / CELL, GRID_W, GRID_H)
    np.testing.assert_array_equal(cell_start, want[0])
    np.testing.assert_array_equal(sorted_idx, want[1])
    assert cell_start[-1] == len(pos) and (np.diff(cell_start) == 0).mean() > 0.8


@pytest.mark.parametrize("build", BUILDS)
def test_single_disc_feels_only_walls_and_gravity(build):
    pos64 = np.array([[0.5 * RADIUS, 0.05]])
    state = State(build, pos64, np.array([[-0.2, 0.0]]), 0.02)
    grid = cpu_grid(state)
    force, nearest = cpu_collide(state, grid)
    assert (force == 0).all()
    r = state.real(RADIUS)
    assert nearest[0] == np.sqrt(state.real(9) * r * r)  # "none nearer than 3 radii"
    zeros = np.zeros((1, 2), state.dtype)
    pos, vel, _, ids = cpu_integrate(state, force, zeros, np.zeros(1, np.int32))
    wall = K * 0.5 * RADIUS - C_WALL * -0.2
    np.testing.assert_allclose(vel[0], [-0.2 + DT * wall / MASS, DT * GRAVITY[1]], rtol=1e-6)
    assert ids[0] == 100
    np.testing.assert_allclose(pos[0], pos64[0] + DT * vel[0], rtol=0, atol=1e-8)


@pytest.mark.parametrize("build", BUILDS)
def test_step_tracks_the_float64_reference(build):
    """Grid, collision and integration from kernels.small_cpu against
    kernels.reference.reference_step (small discs only), one step of 1,500 discs."""
    pos64, vel64 = packing(1500, seed=6)
    state = State(build, pos64, vel64, 0.02)
    grid = cpu_grid(state)
    force, _ = cpu_collide(state, grid)
    identity = np.arange(state.n, dtype=np.int32)
    pos, vel, pos_lo, _ = cpu_integrate(state, force, np.zeros_like(force), identity)
    ref_pos = state.pos.astype(np.float64) + state.pos_lo
    ref_vel = state.vel.astype(np.float64)
    none = np.zeros((0, 2))
    reference_step(
        ref_pos, ref_vel, none, none.copy(), np.zeros(0), np.zeros(0), RADIUS, MASS, K, ZETA,
        0.02, DT, *GRAVITY, BOX_W, BOX_H,
    )  # fmt: skip
    # float32 forces: 1e-6 k d per disc (module docstring), plus the rounding of the
    # stored velocity and position (pairs: their low part keeps the position to ~1e-15 m).
    f_tol = 1e-6 * K * 2 * RADIUS if state.dtype == np.float32 else 1e-12 * K * RADIUS
    v_eps = np.finfo(state.dtype).eps
    np.testing.assert_allclose(vel, ref_vel, rtol=v_eps, atol=f_tol * DT / MASS)
    got = pos.astype(np.float64) + (pos_lo if state.compensated else 0.0)
    exact = state.compensated or state.dtype == np.float64
    pos_round = 1e-15 if exact else float(np.spacing(np.float32(BOX_W)))
    np.testing.assert_allclose(got, ref_pos, rtol=0, atol=f_tol * DT * DT / MASS + pos_round)
