"""The per-step guard's checks: cheap passes over the state (numba, no allocation)."""

import numba
import numpy as np

#: Codes of :func:`first_bad_disc`'s result.
OK, POSITION_NOT_FINITE, VELOCITY_NOT_FINITE, OUTSIDE_BOX = 0, 1, 2, 3


@numba.njit(nogil=True, cache=True)
def first_bad_disc(pos, vel, radii, radius, box_w, box_h, wall_limit):
    """The first disc whose state is not finite or which sits deeper than ``wall_limit``
    (length) in a wall or past it: ``(code, index, value)``, ``(OK, -1, 0.0)`` when all
    are fine.

    pos, vel (n, 2) relative to the box origin (length, length/time); radii (n,) per
    disc, or empty to use ``radius`` for every disc. ``value`` is the wall depth for
    OUTSIDE_BOX.
    """
    n = pos.shape[0]
    for i in range(n):
        x, y = pos[i, 0], pos[i, 1]
        if not (np.isfinite(x) and np.isfinite(y)):
            return POSITION_NOT_FINITE, i, 0.0
        if not (np.isfinite(vel[i, 0]) and np.isfinite(vel[i, 1])):
            return VELOCITY_NOT_FINITE, i, 0.0
        r = radii[i] if radii.shape[0] else radius
        depth = max(max(r - x, x - (box_w - r)), max(r - y, y - (box_h - r)))
        if depth > wall_limit:
            return OUTSIDE_BOX, i, depth
    return OK, -1, 0.0


@numba.njit(nogil=True, cache=True)
def closest_pair(nearest):
    """``(index, distance)`` of the smallest entry of ``nearest`` (n,)."""
    best, where = np.inf, -1
    for i in range(nearest.shape[0]):
        if nearest[i] < best:
            best, where = nearest[i], i
    return where, best


@numba.njit(nogil=True, cache=True)
def mechanical_energy(pos, vel, masses, mass, radii, radius, gx, gy, box_w, box_h):
    """Kinetic plus gravitational energy of a set of discs, and the one moving fastest.

    pos, vel (n, 2) relative to the box origin (length, length/time); masses (n,) per
    disc, or empty to use ``mass`` for every disc; radii (n,) or empty for ``radius``;
    gx, gy gravity (length/time^2); box [0, box_w] x [0, box_h]. The potential of a disc
    is measured from the lowest place it can rest against the walls (its centre one
    radius from the wall that gravity points at, on each axis), so it is >= 0 for a disc
    inside the box whatever the direction of gravity.

    Returns ``(energy, index, kinetic)``: the sum in mass length^2 / time^2 (J in SI),
    accumulated in float64 in disc order (so repeatable), the index of the disc with the
    most kinetic energy and that energy; ``(0.0, -1, 0.0)`` for no discs.
    """
    total = 0.0
    best, where = -1.0, -1
    for i in range(pos.shape[0]):
        m = masses[i] if masses.shape[0] else mass
        r = radii[i] if radii.shape[0] else radius
        # np.float64, not float(): numba's float() keeps a float32 a float32.
        vx, vy = np.float64(vel[i, 0]), np.float64(vel[i, 1])
        x, y = np.float64(pos[i, 0]), np.float64(pos[i, 1])
        kinetic = 0.5 * m * (vx * vx + vy * vy)
        # Height above the resting place along -g, per axis.
        hx = (x - r) if gx < 0.0 else (box_w - r - x)
        hy = (y - r) if gy < 0.0 else (box_h - r - y)
        total += kinetic + m * (abs(gx) * hx + abs(gy) * hy)
        if kinetic > best:
            best, where = kinetic, i
    return total, where, max(best, 0.0)
