"""Contact-force helpers shared by the numba kernels.

Linear spring-dashpot of physics.md. For a pair i, j with r_ij = x_j - x_i,
dist = ``|r_ij|``, contact distance d = r_i + r_j (contact iff 0 < dist < d),
n = r_ij / dist, overlap delta = d - dist, v_ij = v_j - v_i, vn = v_ij . n:

    F_i = -(k delta - c vn) n + k_t (v_ij - vn n),    F_j = -F_i

The normal part is deliberately not clipped at zero, so it may turn slightly
attractive just before separation; that keeps the analytic restitution exact.
The damping coefficient c = 2 zeta sqrt(k m*) uses the reduced mass m* of the
pair (m* = m for a wall); the damping ratio zeta comes from the restitution
(``sim_tasks.model.contact.damping_ratio``). Walls apply no shear. Both damping terms use
the velocities at the start of the step, so an explicit step multiplies a pair's tangential relative
velocity by 1 - k_t dt / m*: it amplifies past k_t dt / m* = 2 (the time step's shear
bound keeps dt well under that). Units are whatever the caller uses consistently
(e.g. SI: m, m/s, kg, N/m, N s/m, N).

All helpers work on scalars and return float64 scalars; the kernels call them
in their inner loops (LLVM inlines them).
"""

import math

import numba


@numba.njit(nogil=True, cache=True)
def reduced_mass(mass_i, mass_j):
    """Reduced mass m* = m_i m_j / (m_i + m_j) (mass units)."""
    return mass_i * mass_j / (mass_i + mass_j)


@numba.njit(nogil=True, cache=True)
def damping_coefficient(k, zeta, reduced_mass_ij):
    """Normal damping coefficient c = 2 zeta sqrt(k m*) (force / speed)."""
    return 2.0 * zeta * math.sqrt(k * reduced_mass_ij)


@numba.njit(nogil=True, cache=True)
def pair_force(x_i, y_i, x_j, y_j, vx_i, vy_i, vx_j, vy_j, contact_distance, k, c, k_t):
    """Force (fx, fy) on disc i from disc j; (0, 0) when they do not touch.

    Positions (length), velocities (length/time); contact_distance = r_i + r_j
    (length); k spring stiffness (force/length); c normal damping and k_t
    viscous shear coefficient (force/speed; k_t = 0 disables shear). The force
    on j is exactly the negation of the returned value.
    """
    rx = x_j - x_i
    ry = y_j - y_i
    dist2 = rx * rx + ry * ry
    # Coincident centres have no normal: treat as no contact rather than NaN.
    if dist2 >= contact_distance * contact_distance or dist2 == 0.0:
        return 0.0, 0.0
    dist = math.sqrt(dist2)
    nx = rx / dist
    ny = ry / dist
    overlap = contact_distance - dist
    wx = vx_j - vx_i
    wy = vy_j - vy_i
    vn = wx * nx + wy * ny
    normal = -(k * overlap - c * vn)
    fx = normal * nx + k_t * (wx - vn * nx)
    fy = normal * ny + k_t * (wy - vn * ny)
    return fx, fy


@numba.njit(nogil=True, cache=True)
def wall_force(x, y, vx, vy, radius, box_w, box_h, k, c_wall):
    """Force (fx, fy) of the four box walls on one disc (box [0, box_w] x [0, box_h]).

    Each wall in contact pushes with k * overlap along its inward normal and
    damps the normal velocity with c_wall = 2 zeta sqrt(k m) (the disc's own
    mass). Lengths, speeds, force/length and force/speed as in pair_force.
    """
    fx = 0.0
    fy = 0.0
    if x < radius:
        fx += k * (radius - x) - c_wall * vx
    if x > box_w - radius:
        fx -= k * (x - (box_w - radius)) + c_wall * vx
    if y < radius:
        fy += k * (radius - y) - c_wall * vy
    if y > box_h - radius:
        fy -= k * (y - (box_h - radius)) + c_wall * vy
    return fx, fy
