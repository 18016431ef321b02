"""The hand-written numba reference step agrees with the float64 reference step."""

import numpy as np
import pytest

from kernels.grid_cpu import grid_for
from kernels.numba_dem import NumbaDEM, build_cell_list, dem_step
from kernels.reference import reference_step
from sim_tasks.model.contact import damping_ratio

pytestmark = pytest.mark.timeout(120)

RADIUS = 0.001  # m
MASS = 1.0 * np.pi * RADIUS**2  # kg, areal density 1 kg/m^2
K = 1000.0  # N/m


def lattice(n_side, spacing, origin, jitter, speed, seed):
    """A jittered square of discs: positions (m) and random velocities (m/s)."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side)), -1).reshape(-1, 2)
    pos = np.asarray(origin) + grid * spacing + rng.uniform(-jitter, jitter, grid.shape)
    vel = rng.normal(0.0, speed, grid.shape)
    order = rng.permutation(len(pos))  # memory order must not matter
    return pos[order], vel[order]


def reference(pos, vel, zeta, k_t, dt, gravity, box, steps):
    pos, vel = pos.copy(), vel.copy()
    empty = np.zeros((0, 2))
    for _ in range(steps):
        reference_step(
            pos,
            vel,
            empty,
            empty.copy(),
            np.zeros(0),
            np.zeros(0),
            RADIUS,
            MASS,
            K,
            zeta,
            k_t,
            dt,
            gravity[0],
            gravity[1],
            box[0],
            box[1],
        )
    return pos, vel


def scenes():
    """(name, pos, vel, restitution, shear, gravity, box): a free gas in the middle of a
    box, and a dense pack pressed into a corner (walls and gravity)."""
    gas_pos, gas_vel = lattice(16, 0.0021, (0.08, 0.08), 1e-4, 0.5, 1)
    pack_pos, pack_vel = lattice(20, 0.00195, (0.00098, 0.00098), 5e-5, 0.3, 2)
    return [
        ("gas", gas_pos, gas_vel, 0.7, 0.01, (0.0, 0.0), (0.2, 0.2)),
        ("pack", pack_pos, pack_vel, 0.5, 0.0, (0.0, -9.81), (0.06, 0.05)),
    ]


@pytest.mark.parametrize("scene", scenes(), ids=lambda s: s[0])
def test_agrees_with_float64_reference_step(scene):
    _, pos, vel, e, k_t, gravity, box = scene
    zeta = damping_ratio(e)
    dt = 2.5e-6
    steps = 40
    want_pos, want_vel = reference(pos, vel, zeta, k_t, dt, gravity, box, steps)
    dem = NumbaDEM(pos, vel, RADIUS, MASS, K, zeta, k_t, dt, gravity, box)
    dem.run(steps)
    # Only the order of the force sums differs: round-off.
    assert np.allclose(dem.pos, want_pos, rtol=0, atol=1e-15)
    scale = np.abs(want_vel - vel).max()  # what the steps changed
    assert scale > 1e-3  # the scene has contacts, walls or gravity at work
    assert np.allclose(dem.vel, want_vel, rtol=0, atol=1e-9 * scale)


def test_dem_step_is_pure_and_matches_one_reference_step():
    _, pos, vel, e, k_t, gravity, box = scenes()[1]
    zeta = damping_ratio(e)
    before = pos.copy(), vel.copy()
    new_pos, new_vel = dem_step(pos, vel, RADIUS, MASS, K, zeta, k_t, 2.5e-6, gravity, box)
    assert np.array_equal(pos, before[0]) and np.array_equal(vel, before[1])
    want_pos, want_vel = reference(pos, vel, zeta, k_t, 2.5e-6, gravity, box, 1)
    assert np.allclose(new_pos, want_pos, rtol=0, atol=1e-15)
    assert np.allclose(new_vel, want_vel, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("chunks", [1, 2, 3, 7])
def test_cell_list_is_a_stable_counting_sort(chunks):
    rng = np.random.default_rng(3)
    box = (0.05, 0.03)
    pos = rng.uniform((0, 0), box, (500, 2))
    inv_cell, gw, gh = grid_for(*box, RADIUS)
    n_cells = gw * gh
    cell_of = np.empty(len(pos), np.int32)
    counts = np.empty(n_cells * chunks, np.int32)
    cell_start = np.empty(n_cells + 1, np.int32)
    sorted_idx = np.empty(len(pos), np.int32)
    build_cell_list(pos, inv_cell, gw, gh, cell_of, counts, cell_start, sorted_idx)
    cx = np.clip(np.floor(pos[:, 0] * inv_cell), 0, gw - 1).astype(int)
    cy = np.clip(np.floor(pos[:, 1] * inv_cell), 0, gh - 1).astype(int)
    want_cell = cy * gw + cx
    assert np.array_equal(cell_of, want_cell)
    assert np.array_equal(sorted_idx, np.argsort(want_cell, kind="stable"))
    assert np.array_equal(cell_start, np.searchsorted(np.sort(want_cell), np.arange(n_cells + 1)))


def test_float32_storage_stays_close_to_float64():
    _, pos, vel, e, k_t, gravity, box = scenes()[1]
    zeta = damping_ratio(e)
    want_pos, _ = reference(pos, vel, zeta, k_t, 2.5e-6, gravity, box, 20)
    dem = NumbaDEM(
        pos.astype(np.float32),
        vel.astype(np.float32),
        RADIUS,
        MASS,
        K,
        zeta,
        k_t,
        2.5e-6,
        gravity,
        box,
    )
    dem.run(20)
    assert dem.pos.dtype == np.float32
    assert np.abs(dem.pos - want_pos).max() < 1e-3 * RADIUS
