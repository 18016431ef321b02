"""Large-disc numba kernels: large-small, large-large, merge, integration."""

import math

import numpy as np
import pytest

from kernels.grid_cpu import build_grid_cpu, grid_dims
from kernels.large import (
    collide_large_large,
    collide_large_small,
    integrate_large,
    merge_local_forces,
)

pytestmark = pytest.mark.timeout(60)

K = 2.0e4
ZETA = 0.2
K_T = 3.0
RADIUS_S = 0.01
MASS_S = 1.0e-3
BOX_W, BOX_H = 1.0, 0.8


def brute_pair_forces(pos_a, vel_a, rad_a, mass_a, pos_b, vel_b, rad_b, mass_b, k, zeta, k_t):
    """Force (n_a, n_b, 2) on each a from each b, float64 numpy."""
    r = pos_b[None, :, :] - pos_a[:, None, :]
    dist = np.sqrt((r**2).sum(-1))
    d = rad_a[:, None] + rad_b[None, :]
    touching = (dist < d) & (dist > 0)
    safe = np.where(touching, dist, 1.0)
    n = r / safe[..., None]
    w = vel_b[None, :, :] - vel_a[:, None, :]
    vn = (w * n).sum(-1)
    m_star = mass_a[:, None] * mass_b[None, :] / (mass_a[:, None] + mass_b[None, :])
    c = 2 * zeta * np.sqrt(k * m_star)
    f = -(k * (d - dist) - c * vn)[..., None] * n + k_t * (w - vn[..., None] * n)
    return np.where(touching[..., None], f, 0.0)


def zero(pos):
    """The low part of positions stored exactly: zeros of pos's shape and dtype."""
    return np.zeros_like(pos)


def split32(pos):
    """float64 positions as a float32 pair (hi, lo) with hi + lo = pos to ~1e-15 pos."""
    hi = pos.astype(np.float32)
    return hi, (pos - hi).astype(np.float32)


def make_scene(rng, n_small=1500, n_large=20):
    pos_s = rng.uniform(RADIUS_S, [BOX_W - RADIUS_S, BOX_H - RADIUS_S], size=(n_small, 2))
    vel_s = rng.normal(0.0, 0.1, size=(n_small, 2))
    rad_L = rng.uniform(4, 12, size=n_large) * RADIUS_S
    # Some large discs hang over the box edges to exercise the grid clamping.
    pos_L = rng.uniform(-0.05, [BOX_W + 0.05, BOX_H + 0.05], size=(n_large, 2))
    vel_L = rng.normal(0.0, 0.1, size=(n_large, 2))
    mass_L = MASS_S * (rad_L / RADIUS_S) ** 2
    return pos_s, vel_s, pos_L, vel_L, rad_L, mass_L


def grid_for(pos_s):
    cell = 2 * RADIUS_S
    grid_w, grid_h = grid_dims(BOX_W, BOX_H, cell)
    cell_start, sorted_idx = build_grid_cpu(pos_s, 1.0 / cell, grid_w, grid_h)
    return cell_start, sorted_idx, 1.0 / cell, grid_w, grid_h


@pytest.mark.parametrize("k_t", [0.0, K_T])
def test_large_small_matches_brute_force_and_is_opposite(k_t):
    rng = np.random.default_rng(1)
    pos_s, vel_s, pos_L, vel_L, rad_L, mass_L = make_scene(rng)
    cell_start, sorted_idx, inv_cell, grid_w, grid_h = grid_for(pos_s)
    n_s, n_L = len(pos_s), len(pos_L)
    force_s = np.full((n_s, 2), np.nan)
    force_L = np.full((n_L, 2), np.nan)
    collide_large_small(
        0, n_L, pos_L, zero(pos_L), vel_L, rad_L, mass_L, pos_s, zero(pos_s), vel_s, RADIUS_S,
        MASS_S, cell_start, sorted_idx, inv_cell, grid_w, grid_h, K, ZETA, k_t, force_s, force_L,
    )  # fmt: skip
    pair = brute_pair_forces(
        pos_s,
        vel_s,
        np.full(n_s, RADIUS_S),
        np.full(n_s, MASS_S),
        pos_L,
        vel_L,
        rad_L,
        mass_L,
        K,
        ZETA,
        k_t,
    )
    assert np.count_nonzero(pair.any(-1)) > 50  # the scene really has contacts
    scale = np.abs(pair).max()
    np.testing.assert_allclose(force_s, pair.sum(1), rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(force_L, -pair.sum(0), rtol=0, atol=1e-12 * scale)
    total = force_s.sum(0) + force_L.sum(0)
    assert np.all(np.abs(total) <= 1e-12 * scale)


def test_large_small_split_ranges_merge_to_full_result():
    rng = np.random.default_rng(2)
    pos_s, vel_s, pos_L, vel_L, rad_L, mass_L = make_scene(rng)
    cell_start, sorted_idx, inv_cell, grid_w, grid_h = grid_for(pos_s)
    n_s, n_L = len(pos_s), len(pos_L)
    args = (pos_L, zero(pos_L), vel_L, rad_L, mass_L, pos_s, zero(pos_s), vel_s, RADIUS_S, MASS_S)
    args += (cell_start, sorted_idx)
    grid_args = (inv_cell, grid_w, grid_h, K, ZETA, K_T)

    full_s = np.zeros((n_s, 2))
    full_L = np.zeros((n_L, 2))
    collide_large_small(0, n_L, *args, *grid_args, full_s, full_L)

    bounds = [0, 7, 8, 15, n_L]  # uneven ranges, one of length 1
    local = np.full((len(bounds) - 1, n_s, 2), np.nan)  # stale content must be cleared
    split_L = np.full((n_L, 2), np.nan)
    for g in range(len(bounds) - 1):
        collide_large_small(bounds[g], bounds[g + 1], *args, *grid_args, local[g], split_L)
    merged = np.full((n_s, 2), np.nan)
    merge_local_forces(local, 0, 600, merged)
    merge_local_forces(local, 600, n_s, merged)
    np.testing.assert_array_equal(split_L, full_L)  # per-large-disc sums unchanged
    np.testing.assert_allclose(merged, full_s, rtol=0, atol=1e-12 * np.abs(full_s).max())


def test_large_small_leaves_other_large_rows_untouched():
    rng = np.random.default_rng(3)
    pos_s, vel_s, pos_L, vel_L, rad_L, mass_L = make_scene(rng, n_small=300, n_large=6)
    cell_start, sorted_idx, inv_cell, grid_w, grid_h = grid_for(pos_s)
    force_L = np.full((6, 2), 7.0)
    force_s = np.zeros((300, 2))
    collide_large_small(
        2, 4, pos_L, zero(pos_L), vel_L, rad_L, mass_L, pos_s, zero(pos_s), vel_s, RADIUS_S,
        MASS_S, cell_start, sorted_idx, inv_cell, grid_w, grid_h, K, ZETA, K_T, force_s, force_L,
    )  # fmt: skip
    assert np.all(force_L[[0, 1, 4, 5]] == 7.0)


def test_large_small_float32_small_state():
    # The small discs' state comes back from the device in float32.
    rng = np.random.default_rng(4)
    pos_s, vel_s, pos_L, vel_L, rad_L, mass_L = make_scene(rng)
    pos32, vel32 = pos_s.astype(np.float32), vel_s.astype(np.float32)
    cell_start, sorted_idx, inv_cell, grid_w, grid_h = grid_for(pos32)
    force_s = np.zeros((len(pos_s), 2))
    force_L = np.zeros((len(pos_L), 2))
    collide_large_small(
        0, len(pos_L), pos_L, zero(pos_L), vel_L, rad_L, mass_L, pos32, zero(pos32), vel32,
        RADIUS_S, MASS_S, cell_start, sorted_idx, inv_cell, grid_w, grid_h, K, ZETA, K_T,
        force_s, force_L,
    )  # fmt: skip
    n_s = len(pos_s)
    pair = brute_pair_forces(
        pos32.astype(np.float64), vel32.astype(np.float64), np.full(n_s, RADIUS_S),
        np.full(n_s, MASS_S), pos_L, vel_L, rad_L, mass_L, K, ZETA, K_T,
    )  # fmt: skip
    np.testing.assert_allclose(force_s, pair.sum(1), rtol=0, atol=1e-12 * np.abs(pair).max())


@pytest.mark.parametrize("k_t", [0.0, K_T])
def test_large_large_matches_brute_force(k_t):
    rng = np.random.default_rng(5)
    n = 120
    rad = rng.uniform(0.02, 0.06, size=n)
    pos = rng.uniform(0.0, [1.0, 1.0], size=(n, 2))
    vel = rng.normal(0.0, 0.2, size=(n, 2))
    mass = rad**2
    force = np.full((n, 2), np.nan)
    collide_large_large(pos, zero(pos), vel, rad, mass, K, ZETA, k_t, force)
    pair = brute_pair_forces(pos, vel, rad, mass, pos, vel, rad, mass, K, ZETA, k_t)
    assert np.count_nonzero(pair.any(-1)) > 40
    scale = np.abs(pair).max()
    np.testing.assert_allclose(force, pair.sum(1), rtol=0, atol=1e-12 * scale)
    assert np.all(np.abs(force.sum(0)) <= 1e-12 * scale)
    again = np.zeros((n, 2))
    collide_large_large(pos, zero(pos), vel, rad, mass, K, ZETA, k_t, again)
    np.testing.assert_array_equal(again, force)


def test_large_large_empty_and_single():
    force = np.zeros((0, 2))
    none = np.zeros((0, 2))
    collide_large_large(none, none, none, np.zeros(0), np.zeros(0), K, ZETA, K_T, force)
    one = np.full((1, 2), np.nan)
    collide_large_large(
        np.ones((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.ones(1), np.ones(1), K, ZETA,
        K_T, one,
    )  # fmt: skip
    assert np.all(one == 0.0)


def test_merge_local_forces_sums_in_order():
    rng = np.random.default_rng(6)
    local = rng.normal(size=(3, 50, 2))
    out = np.full((50, 2), np.nan)
    merge_local_forces(local, 10, 30, out)
    expected = (local[0] + local[1]) + local[2]
    np.testing.assert_array_equal(out[10:30], expected[10:30])
    assert np.all(np.isnan(out[:10])) and np.all(np.isnan(out[30:]))


def test_integrate_large_symplectic_euler_with_walls():
    rng = np.random.default_rng(7)
    n = 40
    rad = rng.uniform(0.02, 0.06, size=n)
    pos = rng.uniform(0.0, [BOX_W, BOX_H], size=(n, 2))
    vel = rng.normal(0.0, 0.2, size=(n, 2))
    mass = rad**2
    force_a = rng.normal(size=(n, 2))
    force_b = rng.normal(size=(n, 2))
    dt, gx, gy = 1e-4, 0.5, -9.81

    c_wall = 2 * ZETA * np.sqrt(K * mass)
    wall = np.zeros((n, 2))
    for axis, size in ((0, BOX_W), (1, BOX_H)):
        low = pos[:, axis] < rad
        high = pos[:, axis] > size - rad
        wall[:, axis] += np.where(low, K * (rad - pos[:, axis]) - c_wall * vel[:, axis], 0.0)
        wall[:, axis] += np.where(
            high, -K * (pos[:, axis] - (size - rad)) - c_wall * vel[:, axis], 0.0
        )
    assert np.count_nonzero(wall) > 3
    v_new = vel + dt * ((force_a + force_b + wall) / mass[:, None] + np.array([gx, gy]))
    x_new = pos + dt * v_new

    lo = zero(pos)
    integrate_large(
        pos, lo, vel, force_a, force_b, mass, rad, dt, gx, gy, BOX_W, BOX_H, K, ZETA, True
    )
    np.testing.assert_allclose(vel, v_new, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(pos, x_new, rtol=1e-13, atol=1e-15)
    assert not lo.any()  # float64 storage: nothing left over


def test_bounding_box_covers_discs_on_cell_borders():
    # Small discs exactly on cell borders around a large disc: none missed.
    cell = 2 * RADIUS_S
    grid_w, grid_h = grid_dims(BOX_W, BOX_H, cell)
    x_L = np.array([[0.5, 0.4]])
    rad_L = np.array([0.05])
    angles = np.linspace(0, 2 * math.pi, 64, endpoint=False)
    reach = 0.05 + RADIUS_S * 0.999
    pos_s = np.stack([0.5 + reach * np.cos(angles), 0.4 + reach * np.sin(angles)], axis=1)
    pos_s = np.round(pos_s / cell) * cell  # snap to cell borders
    keep = np.hypot(*(pos_s - x_L).T) < 0.05 + RADIUS_S
    pos_s = pos_s[keep]
    cell_start, sorted_idx = build_grid_cpu(pos_s, 1.0 / cell, grid_w, grid_h)
    force_s = np.zeros_like(pos_s)
    force_L = np.zeros((1, 2))
    collide_large_small(
        0, 1, x_L, zero(x_L), np.zeros((1, 2)), rad_L, np.ones(1), pos_s, zero(pos_s),
        np.zeros_like(pos_s), RADIUS_S, MASS_S, cell_start, sorted_idx, 1.0 / cell, grid_w, grid_h,
        K, ZETA, 0.0, force_s, force_L,
    )  # fmt: skip
    assert len(pos_s) > 0 and np.all(np.abs(force_s).sum(1) > 0)


def test_large_small_and_large_large_read_the_low_parts():
    """float32 pairs (hi, lo) of float64 positions give the float64 forces (rounding of
    the pair: ~1e-15 m); hi alone misses up to ulp / 2 (3e-8 m) of every position, which
    the stiff springs turn into force errors a thousand times larger."""
    rng = np.random.default_rng(8)
    pos_s, vel_s, pos_L, vel_L, rad_L, mass_L = make_scene(rng)
    hi_s, lo_s = split32(pos_s)
    hi_L, lo_L = split32(pos_L)
    cell_start, sorted_idx, inv_cell, grid_w, grid_h = grid_for(hi_s)
    n_s, n_L = len(pos_s), len(pos_L)
    pair = brute_pair_forces(
        pos_s, vel_s, np.full(n_s, RADIUS_S), np.full(n_s, MASS_S), pos_L, vel_L, rad_L, mass_L,
        K, ZETA, K_T,
    )  # fmt: skip
    scale = np.abs(pair).max()
    errors = []
    for low_s, low_L in ((lo_s, lo_L), (zero(lo_s), zero(lo_L))):
        force_s, force_L = np.zeros((n_s, 2)), np.zeros((n_L, 2))
        collide_large_small(
            0, n_L, hi_L, low_L, vel_L, rad_L, mass_L, hi_s, low_s, vel_s, RADIUS_S, MASS_S,
            cell_start, sorted_idx, inv_cell, grid_w, grid_h, K, ZETA, K_T, force_s, force_L,
        )  # fmt: skip
        errors.append(np.abs(force_s - pair.sum(1)).max() / scale)
    assert errors[0] < 1e-11 < 1e-8 < errors[1]

    pos, vel = pos_L[:, :], vel_L
    hi, lo = split32(pos)
    expected = brute_pair_forces(pos, vel, rad_L, mass_L, pos, vel, rad_L, mass_L, K, ZETA, K_T)
    scale = np.abs(expected).max()
    assert scale > 0
    force = np.zeros((n_L, 2))
    collide_large_large(hi, lo, vel, rad_L, mass_L, K, ZETA, K_T, force)
    assert np.abs(force - expected.sum(1)).max() < 1e-11 * scale


def test_integrate_large_compensated_keeps_sub_ulp_steps():
    """float32 storage, 3,000 steps of up to 5e-9 m (a twelfth of an ulp at 0.6 m): the
    pair follows the float64 sum to 1e-11 m (measured 1e-12 m: the low part's own float32
    rounding, 2e-15 m a step); without compensation the discs never move."""
    n = 8
    rng = np.random.default_rng(9)
    start = rng.uniform(0.3, 0.7, (n, 2))
    vel64 = rng.uniform(-2e-3, 2e-3, (n, 2))
    rad = np.full(n, 0.004)
    mass = np.pi * rad**2
    none = np.zeros((n, 2))
    dt = 2.55e-6
    runs = {}
    for compensate in (True, False):
        hi, lo = split32(start)
        if not compensate:
            lo[:] = 0
        vel = vel64.astype(np.float32)
        for _ in range(3000):
            integrate_large(
                hi, lo, vel, none, none, mass, rad, dt, 0.0, 0.0, BOX_W, BOX_H, K, ZETA, compensate
            )
        runs[compensate] = hi.astype(np.float64) + lo
    x64 = start.copy()
    v = vel64.astype(np.float32).astype(np.float64)
    for _ in range(3000):
        x64 += dt * v
    assert np.abs(runs[True] - x64).max() < 1e-11
    assert np.array_equal(runs[False], start.astype(np.float32).astype(np.float64))
