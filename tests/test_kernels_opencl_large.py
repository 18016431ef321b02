"""kernels/opencl/large.cl (the large-disc phases on the device) against kernels.large
(numba, float64 arithmetic) and the float64 reference step.

Tolerances. kernels.large computes in float64 whatever the storage; large.cl in REAL.
float64 builds: the same formulas, summed in another order (index order against the sweep
order) and contracted into fused multiply-adds by the OpenCL compiler, so forces agree
within 1e-12 k r and states within that carried through dt / m. Float32 builds: the
device's overlap comes from float32 arithmetic; compensated (positions and radii as
float pairs) it is accurate to far below an ulp of the position, so forces agree within
1e-6 of the largest pair force (a few ulp of float32, over up to ~6 contacts) and
positions within 1e-14 m plus dt^2 / m times that; plain float32 forms the overlap from
float32 positions (ulp(0.5 m) = 6e-8 m against overlaps of ~1e-5 m), so its forces agree
within k ulp(box) per contact only. A GPU widens the float32 bounds by
``devicekinds.ulp_factor``.
"""

import math

import numpy as np
import pyopencl as cl
import pytest
from devicekinds import need_fp64, ulp_factor

from kernels.large import collide_large_large, integrate_large
from kernels.opencl import build_large_program, large_source_files, split_real
from kernels.reference import reference_step
from sim_tasks.model.contact import damping_ratio

pytest_plugins = ["devices"]  # the any_device fixture
pytestmark = pytest.mark.timeout(120)

K = 1.0e3
K_T = 0.02
ZETA = damping_ratio(0.5)
BOX_W, BOX_H = 0.8, 0.7
DT = 2.5e-6
GRAVITY = (0.0, -9.81)
DENSITY = 1.0
MF = cl.mem_flags
BUILDS = ["float", "float+c", "double"]


def large_discs(n, seed):
    """n discs of radii 4-12 mm on a jittered lattice at 1.9 times the largest radius,
    neighbours overlapping by up to ~30%, the outer ones against the walls; float64
    positions, velocities (n, 2), radii and masses (n,)."""
    rng = np.random.default_rng(seed)
    rad = rng.uniform(0.004, 0.012, n)
    side = int(math.ceil(math.sqrt(n)))
    ys, xs = np.divmod(np.arange(n), side)
    pos = 0.011 + 0.019 * np.stack([xs, ys], axis=1).astype(float)
    pos += rng.normal(0.0, 0.001, pos.shape)
    pos[xs == side - 1, 0] = BOX_W - 0.9 * rad[xs == side - 1]  # on the right wall
    return pos, rng.normal(0.0, 0.1, (n, 2)), rad, DENSITY * math.pi * rad**2


class Build:
    """One build's device kernels and its stored inputs."""

    _programs: dict = {}

    def __init__(self, device, build, shear=True):
        if build == "double":
            need_fp64(device)
        self.device, self.queue = device, device.queue
        self.compensated = build == "float+c"
        self.dtype = np.dtype(np.float64 if build == "double" else np.float32)
        self.real = self.dtype.type
        key = (device.name, build, shear)
        if key not in Build._programs:
            program = build_large_program(
                device.context, "double" if build == "double" else "float", shear,
                compensated=self.compensated,
            )  # fmt: skip
            Build._programs[key] = {k.function_name: k for k in program.all_kernels()}
        self.kernels = Build._programs[key]

    def store(self, values):
        """float64 values as the stored (hi, lo) pair (lo zero unless compensated)."""
        hi, lo = split_real(values, self.dtype)
        return hi, (lo if self.compensated else np.zeros_like(hi))

    def buffer(self, array):
        array = np.ascontiguousarray(array)
        return cl.Buffer(self.queue.context, MF.READ_WRITE | MF.COPY_HOST_PTR, hostbuf=array)

    def read(self, buffer, like):
        out = np.empty_like(like)
        cl.enqueue_copy(self.queue, out, buffer)
        return out

    def collide(self, pos, pos_lo, vel, rad, rad_lo, mass, k_t=K_T):
        """(force (n, 2), deepest (n,)) of collide_large_large."""
        n, r = len(pos), self.real
        force = self.buffer(np.zeros((n, 2), self.dtype))
        deepest = self.buffer(np.zeros(n, self.dtype))
        args = [self.buffer(a) for a in (pos, pos_lo, vel, rad, rad_lo, mass)]
        self.kernels["collide_large_large"](
            self.queue, (max(n, 1),), None, *args, np.int32(n), r(K), r(ZETA), r(k_t),
            force, deepest,
        )  # fmt: skip
        return self.read(force, pos), self.read(deepest, rad)

    def integrate(self, pos, pos_lo, vel, force_a, force_b, mass, rad, rad_lo):
        """(pos, pos_lo, vel) after integrate_large."""
        n, r = len(pos), self.real
        bufs = [self.buffer(a) for a in (pos, pos_lo, vel, force_a, force_b, mass, rad, rad_lo)]
        box, box_lo = self.store(np.array([BOX_W, BOX_H]))
        self.kernels["integrate_large"](
            self.queue, (max(n, 1),), None, *bufs, np.int32(n), r(DT), r(GRAVITY[0]),
            r(GRAVITY[1]), r(box[0]), r(box[1]), r(box_lo[0]), r(box_lo[1]), r(K), r(ZETA),
        )  # fmt: skip
        return tuple(self.read(b, a) for b, a in zip(bufs[:3], (pos, pos_lo, vel), strict=True))


def assert_within(got, want, atol):
    """|got - want| <= atol elementwise (atol broadcast against them)."""
    excess = np.abs(np.asarray(got, np.float64) - want) - atol
    worst = np.unravel_index(np.argmax(excess), excess.shape)
    assert excess[worst] <= 0, f"at {worst}: got {got[worst]!r}, want {want[worst]!r}"


def cpu_collide(pos, pos_lo, vel, rad, mass, k_t=K_T):
    force = np.zeros(pos.shape, pos.dtype)
    deepest = collide_large_large(pos, pos_lo, vel, rad, mass, K, ZETA, k_t, force)
    return force, deepest


def test_the_program_is_common_and_large():
    assert [p.name for p in large_source_files()] == ["common.cl", "large.cl"]


@pytest.mark.parametrize("build", BUILDS)
def test_collide_large_large_agrees_with_numba(any_device, build):
    b = Build(any_device, build)
    pos64, vel64, rad64, mass64 = large_discs(512, seed=1)
    pos, pos_lo = b.store(pos64)
    rad, rad_lo = b.store(rad64)
    vel = vel64.astype(b.dtype)
    mass = mass64.astype(b.dtype)
    force, deepest = b.collide(pos, pos_lo, vel, rad, rad_lo, mass)
    # kernels.large with the simulation's storage: float64 radii and masses when
    # compensated, the stored precision otherwise.
    body = np.float64 if b.compensated or b.dtype == np.float64 else b.dtype
    want, want_deepest = cpu_collide(pos, pos_lo, vel, rad64.astype(body), mass64.astype(body))
    biggest = np.abs(want).max()
    assert biggest > 5.0 and want_deepest > 0.002  # overlapping contacts, walls aside
    if b.dtype == np.float64:
        f_tol, d_tol = 1e-12 * K * 0.004, 1e-15
    elif b.compensated:
        # deepest is formed from the rounded float r: ulp(contact distance) off.
        f_tol, d_tol = (
            1e-6 * biggest * ulp_factor(any_device),
            4 * float(np.spacing(np.float32(0.024))),
        )
    else:  # a float32 position's ulp at 0.8 m in every overlap
        f_tol = 4 * K * float(np.spacing(np.float32(BOX_W))) * 6 + 1e-6 * biggest
        f_tol, d_tol = f_tol * ulp_factor(any_device), 1e-7
    np.testing.assert_allclose(force, want, rtol=0, atol=f_tol)
    np.testing.assert_allclose(deepest.max(), want_deepest, rtol=0, atol=d_tol)


@pytest.mark.parametrize("build", BUILDS)
def test_pair_forces_are_exactly_opposite_and_lone_discs_feel_none(any_device, build):
    b = Build(any_device, build)
    pos64 = np.array([[0.3, 0.3], [0.3 + 0.015, 0.302], [0.6, 0.6]])
    vel64 = np.array([[0.1, 0.0], [-0.1, 0.05], [0.0, 0.0]])
    rad64 = np.array([0.008, 0.008, 0.005])
    pos, pos_lo = b.store(pos64)
    rad, rad_lo = b.store(rad64)
    mass = (DENSITY * math.pi * rad64**2).astype(b.dtype)
    force, deepest = b.collide(pos, pos_lo, vel64.astype(b.dtype), rad, rad_lo, mass)
    assert (force[0] == -force[1]).all() and (force[0] != 0).all()
    assert (force[2] == 0).all() and deepest[2] == 0
    stored = pos.astype(np.float64) + pos_lo
    gap = np.hypot(*(stored[1] - stored[0]))
    np.testing.assert_allclose(deepest[:2], 0.016 - gap, rtol=0, atol=1e-8)
    one, one_deep = b.collide(pos[2:], pos_lo[2:], vel64[2:].astype(b.dtype), rad[2:],
                              rad_lo[2:], mass[2:])  # fmt: skip
    assert (one == 0).all() and one_deep[0] == 0


@pytest.mark.parametrize("build", BUILDS)
def test_integrate_large_agrees_with_numba(any_device, build):
    b = Build(any_device, build)
    pos64, vel64, rad64, mass64 = large_discs(512, seed=2)
    pos, pos_lo = b.store(pos64)
    rad, rad_lo = b.store(rad64)
    vel = vel64.astype(b.dtype)
    rng = np.random.default_rng(3)
    force_a = rng.normal(0.0, 1.0, pos.shape).astype(b.dtype)
    force_b = rng.normal(0.0, 0.1, pos.shape).astype(b.dtype)
    got = b.integrate(pos, pos_lo, vel, force_a, force_b, mass64.astype(b.dtype), rad, rad_lo)
    body = np.float64 if b.compensated or b.dtype == np.float64 else b.dtype
    want = [pos.copy(), pos_lo.copy(), vel.copy()]
    integrate_large(
        *want, force_a, force_b, mass64.astype(body), rad64.astype(body), DT, *GRAVITY,
        BOX_W, BOX_H, K, ZETA, b.compensated,
    )  # fmt: skip
    x = pos64
    walls = (x < rad64[:, None]).any(axis=1) | (x[:, 0] > BOX_W - rad64)
    assert walls.sum() >= 10  # discs the walls push
    eps = np.finfo(b.dtype).eps * ulp_factor(any_device)
    # Velocity: a few ulp of the wall and contact accelerations times dt.
    accel = (np.abs(force_a) + np.abs(force_b) + K * 0.002) / mass64[:, None]
    v_tol = 4 * eps * accel * DT + 2 * eps
    plain = b.dtype == np.float32 and not b.compensated
    if plain:  # the wall overlap x - (box - r) from float32 x and box: ulp(box) off
        v_tol = v_tol + 2 * K * float(np.spacing(np.float32(BOX_W))) * DT / mass64[:, None]
    assert_within(got[2], want[2], v_tol)
    if b.compensated or b.dtype == np.float64:
        x_got = got[0].astype(np.float64) + got[1]
        x_want = want[0].astype(np.float64) + want[1]
        # The step dt v is added to the pair in REAL: its own rounding, eps |dt v|.
        x_tol = 2 * eps * DT * np.abs(want[2]) + v_tol * DT + 1e-15
    else:
        x_got, x_want = got[0], want[0]
        x_tol = float(np.spacing(np.float32(BOX_W))) + v_tol * DT
    assert_within(x_got, x_want, x_tol)


@pytest.mark.parametrize("build", BUILDS)
def test_large_step_tracks_the_float64_reference(any_device, build):
    """collide_large_large then integrate_large, against reference_step (large discs
    only, 200 discs, two steps)."""
    b = Build(any_device, build)
    pos64, vel64, rad64, mass64 = large_discs(200, seed=4)
    pos, pos_lo = b.store(pos64)
    rad, rad_lo = b.store(rad64)
    vel, mass = vel64.astype(b.dtype), mass64.astype(b.dtype)
    zeros = np.zeros(pos.shape, b.dtype)
    ref_pos, ref_vel = pos.astype(np.float64) + pos_lo, vel.astype(np.float64)
    none = np.zeros((0, 2))
    for _ in range(2):
        force, _ = b.collide(pos, pos_lo, vel, rad, rad_lo, mass)
        pos, pos_lo, vel = b.integrate(pos, pos_lo, vel, force, zeros, mass, rad, rad_lo)
        reference_step(
            none, none.copy(), ref_pos, ref_vel, rad64, mass64, 0.001, 1.0, K, ZETA, K_T, DT,
            *GRAVITY, BOX_W, BOX_H,
        )  # fmt: skip
    eps = np.finfo(b.dtype).eps * ulp_factor(any_device)
    forces = K * 0.012 * 6  # the deepest contacts' forces, six of them
    v_tol = 2 * (4 * eps * forces / mass64[:, None] * DT + 2 * eps)
    if b.dtype == np.float32 and not b.compensated:
        v_tol = v_tol + 2 * 6 * K * float(np.spacing(np.float32(BOX_W))) * DT / mass64[:, None]
    assert_within(vel, ref_vel, v_tol)
    got = pos.astype(np.float64) + pos_lo
    plain = b.dtype == np.float32 and not b.compensated
    x_tol = (2 * float(np.spacing(np.float32(BOX_W))) if plain else 1e-14) + v_tol * DT
    assert_within(got, ref_pos, x_tol)
