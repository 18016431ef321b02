import math
from dataclasses import replace

import numpy as np
import pytest

from sim_tasks.model.contact import (
    SHEAR_PACKING_FACTOR,
    contact_time,
    contact_times,
    damping_ratio,
    default_dt,
    pair_reduced_masses,
    shear_critical_dt,
    step_bounds,
)
from sim_tasks.model.scene import load_scene


def test_damping_ratio_gives_the_restitution():
    for e in (0.1, 0.5, 0.9):
        zeta = damping_ratio(e)
        assert math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2)) == pytest.approx(e, rel=1e-12)
    assert damping_ratio(1.0) == 0.0
    with pytest.raises(ValueError, match="restitution must lie in"):
        damping_ratio(0.0)


def test_contact_time_formula():
    # undamped: half a period of sqrt(k/m)
    assert contact_time(100.0, 1.0, 0.0) == pytest.approx(math.pi / 10.0)


def test_pair_types_of_the_paper_scene():
    s = load_scene("paper")
    m = pair_reduced_masses(s)
    assert set(m) == {"small-small", "small-wall", "large-small", "large-large", "large-wall"}
    assert m["small-small"] == pytest.approx(s.small_mass / 2)
    assert min(m, key=m.get) == "small-small"
    assert default_dt(s) == pytest.approx(min(contact_times(s).values()) / 50)


def test_binary_scene_has_only_its_pairs():
    assert set(pair_reduced_masses(load_scene("binary"))) == {"small-small", "small-wall"}


def shear_rate(points, contacts):
    """Largest eigenvalue of the shear-damping operator of equal discs of unit mass with
    unit k_t (sum over contacts of t t^T in pair form): the fastest decay rate of
    tangential relative motion, in k_t / m."""
    op = np.zeros((2 * len(points), 2 * len(points)))
    for i, j in contacts:
        n = (points[j] - points[i]) / np.linalg.norm(points[j] - points[i])
        tt = np.outer([-n[1], n[0]], [-n[1], n[0]])
        for a, b, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            op[2 * a : 2 * a + 2, 2 * b : 2 * b + 2] += sign * tt
    return np.linalg.eigvalsh(op).max()


def touching(points):
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    return [(i, j) for i, j in zip(*np.nonzero(np.abs(d - 1) < 1e-9), strict=True) if i < j]


def test_shear_packing_factor_covers_the_densest_packing():
    """One pair decays at k_t / m* = 2 k_t / m; a hexagonal patch (six contacts a disc)
    reaches 3 k_t / m* (5.89 on a 12 x 12 patch, 6 in the infinite lattice), a square
    patch and a chain 2 k_t / m*: SHEAR_PACKING_FACTOR = 3 covers them all, tightly."""
    pair = shear_rate(np.array([[0.0, 0.0], [1.0, 0.0]]), [(0, 1)])
    assert pair == pytest.approx(2.0)
    hexagonal = np.array(
        [[x + 0.5 * (y % 2), y * math.sqrt(3) / 2] for y in range(12) for x in range(12)]
    )
    square = np.array([[x, y] for y in range(12) for x in range(12)], float)
    chain = np.array([[x, 0] for x in range(40)], float)
    rates = {
        name: shear_rate(p, touching(p)) / pair
        for name, p in (("hex", hexagonal), ("square", square), ("chain", chain))
    }
    assert max(rates.values()) <= SHEAR_PACKING_FACTOR
    assert rates["hex"] > 0.95 * SHEAR_PACKING_FACTOR
    assert rates["square"] < 2.0 and rates["chain"] < 2.0


def test_shear_critical_dt_formula():
    assert shear_critical_dt(2.0, 1.0) == 1.0
    assert shear_critical_dt(0.0, 1.0) == math.inf


def test_shear_bounds_every_pair_type_with_shear_and_no_wall():
    s = load_scene("pile")
    assert step_bounds(s).shear == {}  # no shear, no bound
    sheared = s.with_(material=replace(s.material, shear=0.01))
    bounds = step_bounds(sheared)
    masses = pair_reduced_masses(sheared)
    assert set(bounds.shear) == {"small-small", "large-small", "large-large"}
    for pair, dt in bounds.shear.items():
        assert dt == pytest.approx(0.5 * 2 * masses[pair] / (3 * 0.01))
    # pile's springs are soft: its stability bound is looser than the shear one here
    strong = s.with_(material=replace(s.material, shear=1.0))
    limit, name = step_bounds(strong).limit
    assert name == "shear stability of small-small contacts"
    assert default_dt(strong) == limit
