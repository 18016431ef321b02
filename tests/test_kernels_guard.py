import numpy as np
import pytest

from kernels.guard import (
    OK,
    OUTSIDE_BOX,
    POSITION_NOT_FINITE,
    VELOCITY_NOT_FINITE,
    closest_pair,
    first_bad_disc,
    mechanical_energy,
)

EMPTY = np.zeros(0)


def check(pos, vel, radii=EMPTY, limit=0.5):
    return first_bad_disc(
        np.asarray(pos, float), np.asarray(vel, float), radii, 1.0, 10.0, 10.0, limit
    )


def test_good_state_passes():
    assert check([[5, 5], [2, 2]], [[1, 0], [0, 1]]) == (OK, -1, 0.0)


def test_each_failure_is_named_with_its_disc():
    assert check([[5, 5], [np.nan, 2]], [[0, 0], [0, 0]])[:2] == (POSITION_NOT_FINITE, 1)
    assert check([[5, 5], [2, 2]], [[0, np.inf], [0, 0]])[:2] == (VELOCITY_NOT_FINITE, 0)
    code, i, depth = check([[5, 5], [0.2, 5]], [[0, 0], [0, 0]])
    assert (code, i) == (OUTSIDE_BOX, 1) and depth == 0.8
    # per-disc radii: a radius-3 disc at x = 2 is 1 deep in the left wall
    assert check([[2, 5]], [[0, 0]], radii=np.array([3.0]), limit=0.9)[:2] == (OUTSIDE_BOX, 0)


def test_closest_pair():
    assert closest_pair(np.array([3.0, 1.5, 2.0])) == (1, 1.5)


def test_mechanical_energy_measures_height_from_the_lowest_resting_place():
    pos = np.array([[2.0, 3.0], [5.0, 1.0]])
    vel = np.array([[3.0, 4.0], [0.0, 0.0]])
    # gravity -2 along y, radius 1: heights 2 and 0 above the floor's resting place
    e, i, k = mechanical_energy(pos, vel, EMPTY, 0.5, EMPTY, 1.0, 0.0, -2.0, 10.0, 10.0)
    assert (e, i, k) == (pytest.approx(0.5 * 0.5 * 25 + 0.5 * 2 * 2), 0, pytest.approx(6.25))
    # gravity +3 along x, per-disc masses and radii: measured from the right wall
    masses, radii = np.array([1.0, 2.0]), np.array([1.0, 0.5])
    e, i, _ = mechanical_energy(pos, vel, masses, 0.0, radii, 0.0, 3.0, 0.0, 10.0, 10.0)
    assert e == pytest.approx(0.5 * 25 + 1.0 * 3 * 7.0 + 2.0 * 3 * 4.5) and i == 0


def test_mechanical_energy_of_no_discs_and_float32_state():
    none = np.zeros((0, 2))
    assert mechanical_energy(none, none, EMPTY, 1.0, EMPTY, 1.0, 0.0, -9.8, 1.0, 1.0) == (
        0.0,
        -1,
        0.0,
    )
    pos = np.array([[0.5, 0.25]], np.float32)
    vel = np.array([[0.0, 0.1]], np.float32)
    e, _, _ = mechanical_energy(pos, vel, EMPTY, 2.0, EMPTY, 0.25, 0.0, -10.0, 1.0, 1.0)
    assert e == pytest.approx(0.5 * 2.0 * float(np.float32(0.1)) ** 2, rel=1e-12)
