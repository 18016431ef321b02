"""Float64 reference step of the whole coupled system."""

import math

import numpy as np
import pytest

from kernels.reference import reference_step
from sim_tasks.model.contact import damping_ratio

pytestmark = pytest.mark.timeout(60)

RADIUS_S = 0.01
MASS_S = 1.0e-3
K = 1.0e3
NO_LARGE = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0))


def contact_time(k, reduced_mass, zeta):
    return math.pi / (math.sqrt(k / reduced_mass) * math.sqrt(1.0 - zeta**2))


def step(pos_s, vel_s, large, zeta, dt, box=(10.0, 10.0), g=(0.0, 0.0), k_t=0.0):
    pos_L, vel_L, rad_L, mass_L = large
    reference_step(
        pos_s,
        vel_s,
        pos_L,
        vel_L,
        rad_L,
        mass_L,
        RADIUS_S,
        MASS_S,
        K,
        zeta,
        k_t,
        dt,
        g[0],
        g[1],
        box[0],
        box[1],
    )


@pytest.mark.parametrize("restitution", [0.3, 0.6, 0.9, 1.0])
def test_head_on_small_small_restitution(restitution):
    zeta = damping_ratio(restitution)
    dt = contact_time(K, MASS_S / 2, zeta) / 50
    v0 = 0.1
    pos_s = np.array([[5.0 - RADIUS_S - 1e-4, 5.0], [5.0 + RADIUS_S + 1e-4, 5.0]])
    vel_s = np.array([[v0, 0.0], [-v0, 0.0]])
    for _ in range(400):
        step(pos_s, vel_s, NO_LARGE, zeta, dt)
    assert pos_s[1, 0] - pos_s[0, 0] > 2 * RADIUS_S  # separated again
    measured = (vel_s[1, 0] - vel_s[0, 0]) / (2 * v0)
    assert measured == pytest.approx(restitution, rel=0.02)
    assert vel_s[:, 1] == pytest.approx([0.0, 0.0], abs=1e-15)
    assert vel_s[:, 0].sum() == pytest.approx(0.0, abs=1e-15)  # equal masses


@pytest.mark.parametrize("restitution", [0.4, 0.8])
def test_head_on_small_large_restitution(restitution):
    zeta = damping_ratio(restitution)
    mass_L = np.array([30 * MASS_S])
    m_star = MASS_S * mass_L[0] / (MASS_S + mass_L[0])
    dt = contact_time(K, m_star, zeta) / 50
    rad_L = np.array([0.05])
    pos_L = np.array([[5.0, 5.0]])
    vel_L = np.array([[-0.02, 0.0]])
    pos_s = np.array([[5.0 - 0.05 - RADIUS_S - 1e-4, 5.0]])
    vel_s = np.array([[0.2, 0.0]])
    approach = vel_s[0, 0] - vel_L[0, 0]
    for _ in range(400):
        step(pos_s, vel_s, (pos_L, vel_L, rad_L, mass_L), zeta, dt)
    measured = (vel_L[0, 0] - vel_s[0, 0]) / approach
    assert measured == pytest.approx(restitution, rel=0.02)


@pytest.mark.parametrize("restitution", [0.5, 0.9])
def test_wall_impact_restitution(restitution):
    zeta = damping_ratio(restitution)
    dt = contact_time(K, MASS_S, zeta) / 50  # m* = m at a wall
    pos_s = np.array([[RADIUS_S + 1e-4, 5.0]])
    vel_s = np.array([[-0.1, 0.0]])
    for _ in range(300):
        step(pos_s, vel_s, NO_LARGE, zeta, dt)
    assert vel_s[0, 0] / 0.1 == pytest.approx(restitution, rel=0.02)


def packed_scene(rng, n_side=24, n_large=6):
    """Small discs on a slightly compressed lattice around large ones, far from the walls."""
    spacing = 1.9 * RADIUS_S
    xs = 4.0 + spacing * np.arange(n_side)
    pos_s = np.stack(np.meshgrid(xs, xs), axis=-1).reshape(-1, 2)
    pos_s += rng.normal(0.0, 0.05 * RADIUS_S, size=pos_s.shape)
    vel_s = rng.normal(0.0, 0.05, size=pos_s.shape)
    rad_L = rng.uniform(3, 6, size=n_large) * RADIUS_S
    pos_L = rng.uniform(4.0, 4.0 + spacing * n_side, size=(n_large, 2))
    vel_L = rng.normal(0.0, 0.05, size=(n_large, 2))
    mass_L = MASS_S * (rad_L / RADIUS_S) ** 2
    return pos_s, vel_s, (pos_L, vel_L, rad_L, mass_L)


def momentum(vel_s, large):
    return MASS_S * vel_s.sum(0) + (large[3][:, None] * large[1]).sum(0)


@pytest.mark.parametrize("k_t", [0.0, 0.05])
def test_momentum_conserved_without_walls_and_gravity(k_t):
    rng = np.random.default_rng(0)
    pos_s, vel_s, large = packed_scene(rng)
    zeta = damping_ratio(0.5)
    dt = contact_time(K, MASS_S / 2, zeta) / 50
    p0 = momentum(vel_s, large)
    scale = MASS_S * np.abs(vel_s).sum() + (large[3][:, None] * np.abs(large[1])).sum()
    kinetic0 = 0.5 * MASS_S * (vel_s**2).sum() + 0.5 * (large[3][:, None] * large[1] ** 2).sum()
    for _ in range(100):
        step(pos_s, vel_s, large, zeta, dt, k_t=k_t)
    assert np.all(np.abs(momentum(vel_s, large) - p0) <= 1e-12 * scale)
    assert pos_s.min() > 3.0 and pos_s.max() < 7.0  # never touched a wall
    kinetic = 0.5 * MASS_S * (vel_s**2).sum() + 0.5 * (large[3][:, None] * large[1] ** 2).sum()
    assert kinetic != kinetic0  # discs really interacted


def test_gravity_free_fall_and_rest_on_floor():
    zeta = damping_ratio(0.2)
    dt = contact_time(K, MASS_S, zeta) / 30
    pos_s = np.array([[0.5, 0.5]])
    vel_s = np.zeros((1, 2))
    step(pos_s, vel_s, NO_LARGE, zeta, dt, box=(1.0, 1.0), g=(0.0, -9.81))
    assert vel_s[0, 1] == pytest.approx(-9.81 * dt)
    assert pos_s[0, 1] == pytest.approx(0.5 - 9.81 * dt * dt)
    for _ in range(20000):
        step(pos_s, vel_s, NO_LARGE, zeta, dt, box=(1.0, 1.0), g=(0.0, -9.81))
    # Resting on the floor: spring holds the weight, overlap m g / k.
    assert pos_s[0, 1] == pytest.approx(RADIUS_S - MASS_S * 9.81 / K, rel=1e-3)
    assert abs(vel_s[0, 1]) < 1e-6


def test_small_small_pairs_found_across_cells():
    # A dense cluster with all pairs found by the cell list agrees with O(N^2).
    rng = np.random.default_rng(5)
    n = 400
    pos_s = rng.uniform(1.0, 1.3, size=(n, 2))
    vel_s = rng.normal(0.0, 0.1, size=(n, 2))
    zeta = 0.3
    dt = 1e-5
    r = pos_s[None] - pos_s[:, None]
    dist = np.sqrt((r**2).sum(-1))
    touching = (dist < 2 * RADIUS_S) & (dist > 0)
    n_hat = r / np.where(touching, dist, 1.0)[..., None]
    w = vel_s[None] - vel_s[:, None]
    vn = (w * n_hat).sum(-1)
    c = 2 * zeta * math.sqrt(K * MASS_S / 2)
    f = np.where(
        touching[..., None], -(K * (2 * RADIUS_S - dist) - c * vn)[..., None] * n_hat, 0.0
    ).sum(1)
    expected_v = vel_s + dt * f / MASS_S
    step(pos_s, vel_s, NO_LARGE, zeta, dt, box=(2.0, 2.0))
    np.testing.assert_allclose(vel_s, expected_v, rtol=1e-12, atol=1e-12)
