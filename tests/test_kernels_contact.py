"""Pair and wall spring-dashpot helpers of kernels.contact."""

import numpy as np
import pytest

from kernels.contact import (
    damping_coefficient,
    pair_force,
    reduced_mass,
    wall_force,
)

pytestmark = pytest.mark.timeout(60)

K = 1.0e4
C = 3.0
K_T = 0.7


def test_pair_force_matches_formula():
    xi, yi, xj, yj = 0.1, 0.2, 0.25, 0.3
    vi, vj = np.array([0.3, -0.1]), np.array([-0.2, 0.4])
    d = 0.2
    fx, fy = pair_force(xi, yi, xj, yj, vi[0], vi[1], vj[0], vj[1], d, K, C, K_T)
    r = np.array([xj - xi, yj - yi])
    dist = np.linalg.norm(r)
    n = r / dist
    w = vj - vi
    vn = w @ n
    expected = -(K * (d - dist) - C * vn) * n + K_T * (w - vn * n)
    np.testing.assert_allclose([fx, fy], expected, rtol=1e-14, atol=1e-12)


def test_pair_force_is_antisymmetric():
    args_i = (0.1, 0.2, 0.3, -0.1)
    args_j = (0.25, 0.3, -0.2, 0.4)
    fx, fy = pair_force(
        args_i[0],
        args_i[1],
        args_j[0],
        args_j[1],
        args_i[2],
        args_i[3],
        args_j[2],
        args_j[3],
        0.2,
        K,
        C,
        K_T,
    )
    gx, gy = pair_force(
        args_j[0],
        args_j[1],
        args_i[0],
        args_i[1],
        args_j[2],
        args_j[3],
        args_i[2],
        args_i[3],
        0.2,
        K,
        C,
        K_T,
    )
    assert fx == -gx and fy == -gy


def test_pair_force_zero_out_of_contact_and_at_coincidence():
    assert pair_force(0.0, 0.0, 0.3, 0.0, 0.0, 0.0, -1.0, 0.0, 0.2, K, C, K_T) == (0.0, 0.0)
    assert pair_force(0.0, 0.0, 0.2, 0.0, 0.0, 0.0, -1.0, 0.0, 0.2, K, C, K_T) == (0.0, 0.0)
    assert pair_force(0.5, 0.5, 0.5, 0.5, 0.0, 0.0, 1.0, 0.0, 0.2, K, C, K_T) == (0.0, 0.0)


def test_normal_force_may_turn_attractive():
    # Separating fast with a small overlap: damping outweighs the spring.
    fx, _ = pair_force(0.0, 0.0, 0.199, 0.0, 0.0, 0.0, 10.0, 0.0, 0.2, K, C, 0.0)
    assert fx > 0.0  # disc i pulled towards j


def test_wall_force_each_side():
    r, w, h, c = 0.1, 1.0, 2.0, 5.0
    assert wall_force(0.5, 1.0, 3.0, 3.0, r, w, h, K, c) == (0.0, 0.0)
    fx, fy = wall_force(0.08, 1.0, -0.5, 0.0, r, w, h, K, c)
    assert fx == pytest.approx(K * 0.02 + c * 0.5) and fy == 0.0
    fx, fy = wall_force(0.93, 1.0, 0.5, 0.0, r, w, h, K, c)
    assert fx == pytest.approx(-K * 0.03 - c * 0.5) and fy == 0.0
    fx, fy = wall_force(0.5, 0.05, 0.0, -1.0, r, w, h, K, c)
    assert fy == pytest.approx(K * 0.05 + c) and fx == 0.0
    fx, fy = wall_force(0.5, 1.96, 0.0, 1.0, r, w, h, K, c)
    assert fy == pytest.approx(-K * 0.06 - c) and fx == 0.0
    # Corner: two walls at once.
    fx, fy = wall_force(0.05, 0.05, 0.0, 0.0, r, w, h, K, c)
    assert fx == pytest.approx(K * 0.05) and fy == pytest.approx(K * 0.05)


def test_damping_helpers():
    assert reduced_mass(2.0, 2.0) == 1.0
    assert reduced_mass(1.0, 3.0) == pytest.approx(0.75)
    assert damping_coefficient(4.0, 0.5, 9.0) == pytest.approx(6.0)
