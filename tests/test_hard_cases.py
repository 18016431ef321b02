"""Hard cases for numerical stability, each with its expectation written down: the case
either runs stably within the stated bounds or is refused with a clear message.
(``docs/accuracy.md`` lists them with what hetsim does in each.)"""

import math

import numpy as np
import pytest

from kernels.reference import reference_step
from sim_tasks.model import metrics
from sim_tasks.model.contact import critical_dt, shear_critical_dt, step_bounds, time_step
from sim_tasks.model.guard import ENERGY_CHECK_EVERY, GuardError
from sim_tasks.model.scene import SceneError, scene_from_dict
from sim_tasks.model.simulation import Simulation
from taskgraph import AfterStep, TaskFailed

pytestmark = pytest.mark.timeout(300)
R = 0.001  # small radius, m


def scene(
    small,
    large=None,
    gravity=(0.0, 0.0),
    box=(0.04, 0.04),
    origin=(0.0, 0.0),
    time=None,
    checks=None,
    precision="float32",
    restitution=0.5,
    sort=None,
    shear=0.0,
):
    data = {
        "name": "hard",
        "gravity": list(gravity),
        "precision": precision,
        "box": {"width": box[0], "height": box[1], "origin": list(origin)},
        "material": {
            "stiffness": 1000.0,
            "restitution": restitution,
            "density": 1.0,
            "shear": shear,
        },
        "small": {"radius": R, **small},
        "time": time or {},
        "checks": checks or {},
        "sort": sort or {"enabled": False},
    }
    if large:
        data["large"] = large
    return scene_from_dict(data)


def guard_failure(run):
    with pytest.raises((TaskFailed, GuardError)) as info:
        run()
    err = info.value
    return err.__cause__ if isinstance(err, TaskFailed) else err


def resting_disc(dt_factor, guard=True):
    """One disc resting on the floor under gravity: a contact that lasts."""
    m = 1.0 * math.pi * R**2
    zeta = scene({"positions": [[0.02, R]]}).material.damping_ratio
    dt = dt_factor * critical_dt(1000.0, m, zeta)
    # 1e-8 m off the rest position: the perturbation an unstable step amplifies (compensated
    # float32, like float64, holds the exact rest position too finely to seed it).
    return scene(
        {"positions": [[0.02, R - m * 9.81 / 1000.0 + 1e-8]]},
        gravity=(0, -9.81),
        time={"dt": dt, "allow_unsafe_dt": True},
        checks={"guard": guard},
    )


def column_critical_dt(n, mass, k, zeta):
    """The largest stable dt in s of symplectic Euler for a column of ``n`` discs of
    ``mass`` resting on the floor, linearised about rest: every contact closed (the
    floor's with c = 2 zeta sqrt(k m), the pairs' with 2 zeta sqrt(k m / 2)); the
    amplification matrix of (v, x) has spectral radius <= 1 up to it (bisection)."""
    stiff, damp = np.zeros((n, n)), np.zeros((n, n))
    stiff[0, 0], damp[0, 0] = k, 2 * zeta * math.sqrt(k * mass)
    c_pair = 2 * zeta * math.sqrt(k * mass / 2)
    for i in range(1, n):
        for a, b, sign in ((i, i, 1), (i - 1, i - 1, 1), (i, i - 1, -1), (i - 1, i, -1)):
            stiff[a, b] += sign * k
            damp[a, b] += sign * c_pair
    stiff, damp, eye = stiff / mass, damp / mass, np.eye(n)

    def radius(dt):
        kick = eye - dt * damp
        amp = np.block([[kick, -dt * stiff], [dt * kick, eye - dt * dt * stiff]])
        return np.abs(np.linalg.eigvals(amp)).max()

    lo, hi = 0.0, 4.0 / math.sqrt(k / mass)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if radius(mid) > 1 + 1e-12 else (mid, hi)
    return lo


def column(dt_factor, n=10, restitution=0.9):
    """``n`` small discs stacked on the floor at rest (each contact compressed by the
    weight above it), at ``dt_factor`` times the column's critical step."""
    m, g = math.pi * R**2, 9.81
    ys, y = [], R - n * m * g / 1000.0
    for i in range(n):
        ys.append(y)
        y += 2 * R - (n - 1 - i) * m * g / 1000.0
    probe = scene({"positions": [[0.005, R]]}, restitution=restitution)
    dt = dt_factor * column_critical_dt(n, m, 1000.0, probe.material.damping_ratio)
    return scene(
        {"positions": [[0.005, y] for y in ys]},
        gravity=(0, -g),
        box=(0.01, 2 * R * n + 0.01),
        restitution=restitution,
        time={"dt": dt, "allow_unsafe_dt": True},
    )


def test_dt_over_the_stability_bound_is_refused_naming_the_pair_type():
    s = scene({"positions": [[0.01, 0.02], [0.0125, 0.02]]}, time={"dt": 2e-5})
    with pytest.raises(
        SceneError,
        match=r"time.dt = 2e-05 s is over the bound .* set by "
        r"stability of small-small contacts",
    ):
        time_step(s)


def oblique_pair(shear, dt=None, guard=True):
    """Two small discs meeting at 0.2 m/s with an impact parameter of one radius, the
    contact about to begin; float64, no gravity."""
    half = 0.5 * math.sqrt((2.02 * R) ** 2 - R**2)
    return scene(
        {
            "positions": [[0.02 - half, 0.02 - R / 2], [0.02 + half, 0.02 + R / 2]],
            "velocities": [[0.1, 0.0], [-0.1, 0.0]],
        },
        shear=shear,
        precision="float64",
        time={"dt": dt, "allow_unsafe_dt": True} if dt else None,
        checks={"guard": guard},
    )


def test_dt_over_only_the_shear_bound_is_refused_naming_it():
    """k_t = 2 N s/m between discs of 3.1e-6 kg: dt = 1 us is well inside the normal
    spring's bound (16 us) and the travel bound, but k_t dt / m* = 1.3 there, over the
    shear bound safety * 2 m* / (3 k_t) = 0.26 us; the default dt respects it."""
    pair = {"positions": [[0.01, 0.02], [0.0125, 0.02]]}
    bounds = step_bounds(scene(pair, shear=2.0))
    assert min(bounds.stability.values()) > 1e-5 and bounds.travel > 1e-5
    assert set(bounds.shear) == {"small-small"}  # the walls apply no shear
    with pytest.raises(
        SceneError,
        match=r"time.dt = 1e-06 s is over the bound 2.618e-07 s set by shear stability "
        r"of small-small contacts \(material.shear = 2 N s/m, time.safety = 0.5",
    ):
        time_step(scene(pair, shear=2.0, time={"dt": 1e-6}))
    s = scene(pair, shear=2.0)
    m_star = s.small_mass / 2
    assert time_step(s) == pytest.approx(0.5 * shear_critical_dt(2.0, m_star) / 3.0)
    assert time_step(scene(pair, shear=2.0, time={"dt": 2.5e-7})) == 2.5e-7


@pytest.mark.parametrize("rate,grows", [(1.9, False), (2.2, True)])
def test_explicit_shear_amplifies_past_its_critical_step(device, rate, grows):
    """One pair's tangential relative velocity is multiplied by 1 - k_t dt / m* a step:
    an oblique impact at k_t dt / m* = 1.9 loses energy (the shear velocity flips sign
    each step but decays); at 2.2 it grows 1.2-fold a step while the contact lasts
    (measured: x1.05e5 in 156 steps at the old default dt of the k_t = 2 scene, 3.25)."""
    dt = 2.55e-6
    m_star = math.pi * R**2 / 2
    s = oblique_pair(rate * m_star / dt, dt=dt, guard=False)
    sim = Simulation(s, cpu_workers=1, device=device)
    before = metrics.kinetic_energy(s, sim.state())
    sim.run(160)
    ratio = metrics.kinetic_energy(s, sim.state()) / before
    assert (ratio > 100) if grows else (ratio < 1)
    if grows:  # the disc stays far from the walls; the energy check stops it
        sim = Simulation(oblique_pair(rate * m_star / dt, dt=dt), cpu_workers=1, device=device)
        assert guard_failure(lambda: sim.run(160)).quantity == "energy"


def test_dt_just_under_the_single_contact_limit_rests_and_just_over_it_does_not(device):
    """Symplectic Euler's limit for one damped contact is omega dt < 2 (sqrt(1 + zeta^2) -
    zeta). A disc 1e-8 m off its rest on the floor at 0.9 of it stays at rest (within 1e-3 r;
    measured 1.1e-5 r), and the guard stays quiet; at 1.1 the integrator feeds the contact
    energy until the disc jumps off the floor (measured 15% of r high with the float32
    compensation, guard off; the bouncing is chaotic). A one-sided contact cannot blow up,
    since it lets go, so no overlap check fires; the guard's energy check stops it."""
    heights = {}
    for factor in (0.9, 1.1):
        sim = Simulation(resting_disc(factor, guard=factor < 1), cpu_workers=1, device=device)
        ys = []
        sim.run(
            400,
            observer=AfterStep(lambda _, sim=sim, ys=ys: ys.append(sim.data.read("pos_s")[0, 1])),
        )
        heights[factor] = (min(ys), max(ys))
    rest = R - math.pi * R**2 * 9.81 / 1000.0
    assert max(abs(y - rest) for y in heights[0.9]) < 1e-3 * R
    assert heights[1.1][1] > 1.05 * R
    sim = Simulation(resting_disc(1.1), cpu_workers=1, device=device)
    err = guard_failure(lambda: sim.run(400))
    assert err.quantity == "energy" and err.value > err.limit


@pytest.mark.slow
def test_a_column_at_its_critical_step_is_not_stopped(device):
    """Ten discs stacked on the floor (e = 0.9) at 0.95 of the column's critical step
    stay at rest: no disc moves by 1e-3 r in 8,000 steps (measured: 4e-6 r at 0.9), and
    the guard, energy check included, stays quiet."""
    s = column(0.95)
    sim = Simulation(s, cpu_workers=1, device=device)
    sim.run(8000)
    assert np.abs(sim.state()["small_pos"] - s.small_pos).max() < 1e-3 * R


@pytest.mark.slow
@pytest.mark.parametrize("factor", [1.05, 1.2])
def test_a_column_just_over_its_critical_step_is_stopped_by_the_energy_check(device, factor):
    """Ten discs stacked on the floor (e = 0.9) just over the column's critical step (its
    highest mode, which runs faster than one contact: 0.965 / sqrt(k / m) here against a
    single floor contact's 1.93 / sqrt(k / m)). The integrator pumps energy in slowly and
    the discs bounce, but no contact ever gets deep: without the energy check the guard
    stayed silent for 20,000 steps at 1.05 (the energy grew by 77%, discs jumped 10 r),
    and at 1.2 caught a wall depth only after 1,873 steps (plain float32). The energy
    check stops both, naming the step and the bound. With compensated float32 positions
    the column tracks float64 and 1.05 pumps more slowly, chaotically: measured stopped
    after step 23,039 at 1.05 (8,447 to over 30,000 for start offsets of 1e-8 to 1e-6 m),
    after 63 at 1.2; hence 40,000 steps."""
    sim = Simulation(column(factor), cpu_workers=1, device=device)
    err = guard_failure(lambda: sim.run(40_000))
    assert err.quantity == "energy" and err.value > err.limit
    assert err.limit == pytest.approx(sim.energy_budget.bound)
    assert f"after step {err.step}: kinetic + gravitational energy" in str(err)
    assert f"over the bound {err.limit:.4g} J" in str(err)
    # checked every ENERGY_CHECK_EVERY steps, in the step after the state it checks
    assert sim.steps_done == err.step + 1 and (err.step + 1) % ENERGY_CHECK_EVERY == 0


@pytest.mark.slow
def test_radius_ratio_12_large_disc_finds_every_small_contact(device):
    """A large disc of 12 small radii spans 13 x 13 grid cells; pressed into a bed of
    small discs, the grid-scanning large-small collision matches the brute-force float64
    reference (100 steps: positions within 1e-9 r)."""
    xs = np.arange(8) * 2.05 * R + 0.011
    bed = np.stack(np.meshgrid(xs, [R * 1.05, 3.1 * R]), -1).reshape(-1, 2)
    s = scene(
        {"positions": bed.tolist()},
        gravity=(0, -9.81),
        precision="float64",
        large={
            "radii": [12 * R],
            "positions": [[0.0182, 4.12 * R + 12 * R]],
            "velocities": [[0.0, -0.3]],
        },
    )
    sim = Simulation(s, cpu_workers=2, device=device)
    touched = []
    sim.run(100, observer=AfterStep(lambda _: touched.append(sim.data["deepest_ls"].max())))
    assert max(touched) > 0.005 * R
    o = np.asarray(s.box_origin)
    ps, vs, pl, vl = s.small_pos - o, s.small_vel.copy(), s.large_pos - o, s.large_vel.copy()
    for _ in range(100):
        reference_step(
            ps,
            vs,
            pl,
            vl,
            s.large_radii.copy(),
            s.large_masses.copy(),
            R,
            s.small_mass,
            1000.0,
            sim.zeta,
            0.0,
            sim.dt,
            0.0,
            -9.81,
            *s.box_size,
        )
    st = sim.state()
    assert np.abs(st["small_pos"] - o - ps).max() < 1e-9 * R
    assert np.abs(st["large_pos"] - o - pl).max() < 1e-9 * R


@pytest.mark.slow
def test_mass_ratio_1000_heavy_disc_does_not_drive_small_ones_through_the_floor(device):
    """A large disc of 32 small radii (1,024 times the mass) lands on two layers of small
    discs and rests on them for 4,000 steps: no small disc leaves the box or sinks more
    than 5% of its radius into the floor, and no contact is deeper than 10% of it
    (bound: the disc's weight over the bed's springs gives about 1%)."""
    xs = np.arange(30) * 2.02 * R + 1.2 * R
    bed = np.stack(np.meshgrid(xs, [R * 1.0, 3.02 * R]), -1).reshape(-1, 2)
    s = scene(
        {"positions": bed.tolist()},
        gravity=(0, -9.81),
        box=(0.064, 0.1),
        large={"radii": [32 * R], "positions": [[0.032, 4.05 * R + 32 * R]]},
    )
    assert s.large_masses[0] / s.small_mass == pytest.approx(1024)
    sim = Simulation(s, cpu_workers=2, device=device)
    sim.run(4000)
    st = sim.state()
    assert st["small_pos"][:, 1].min() > R * 0.95
    assert metrics.largest_overlap(s, st) < 0.1


def test_initial_overlap_is_refused_naming_both_discs():
    with pytest.raises(
        SceneError,
        match=r"small.positions\[0\] and small.positions\[1\] "
        r"overlap by 0.5 small radii at the start",
    ):
        scene({"positions": [[0.01, 0.02], [0.0115, 0.02]]})


def test_allowed_initial_overlap_sets_dt_from_the_release_speed_and_runs(device):
    """Overlap delta releases speed delta sqrt(k / m*): the default dt keeps the travel
    per step within 0.1 r at that speed, and the pair separates without a blow-up
    (kinetic energy after separation at most the stored k delta^2 / 2)."""
    s = scene({"positions": [[0.01, 0.02], [0.0115, 0.02]]}, checks={"allow_overlap": True})
    bounds = step_bounds(s)
    release = 0.5 * R * math.sqrt(1000.0 / (s.small_mass / 2))
    assert bounds.speed_bound == pytest.approx(release, rel=1e-6)
    sim = Simulation(s, cpu_workers=1, device=device)
    assert sim.dt * release <= 0.1 * R * (1 + 1e-9)
    sim.run(300)
    st = sim.state()
    assert metrics.largest_overlap(s, st) == 0.0
    assert metrics.kinetic_energy(s, st) <= 0.5 * 1000.0 * (0.5 * R) ** 2


def test_travel_per_step_near_the_radius_is_refused_and_default_dt_respects_it():
    fast = {"positions": [[0.01, 0.02], [0.03, 0.02]], "velocities": [[40.0, 0], [-40.0, 0]]}
    with pytest.raises(SceneError, match=r"set by travel per step at 40 m/s"):
        time_step(scene(fast, time={"dt": 0.8 * R / 40.0}))
    s = scene(fast)
    assert time_step(s) * 40.0 <= 0.1 * R * (1 + 1e-9)


def test_every_disc_in_one_cell_is_refused_and_when_allowed_all_contacts_are_found(device):
    """Ten discs in one grid cell overlap deeply: refused. Allowed, one step of the
    OpenCL path equals the float64 reference, so the grid dropped no contact."""
    rng = np.random.default_rng(1)
    pos = (0.02 + rng.uniform(0, 1.9 * R, (10, 2))).tolist()
    with pytest.raises(SceneError, match="overlap by"):
        scene({"positions": pos})
    s = scene(
        {"positions": pos}, checks={"allow_overlap": True, "guard": False}, precision="float64"
    )
    sim = Simulation(s, cpu_workers=1, device=device)
    sim.run(1)
    o = np.asarray(s.box_origin)
    ps, vs = s.small_pos - o, s.small_vel.copy()
    empty = np.zeros((0, 2))
    reference_step(
        ps,
        vs,
        empty,
        empty.copy(),
        np.zeros(0),
        np.zeros(0),
        R,
        s.small_mass,
        1000.0,
        sim.zeta,
        0.0,
        sim.dt,
        0.0,
        0.0,
        *s.box_size,
    )
    np.testing.assert_allclose(sim.state()["small_vel"], vs, rtol=1e-12, atol=1e-12)


def test_a_disc_leaving_the_box_is_stopped_and_named(device):
    """At 200 m/s with dt allowed over the travel bound, a disc crosses its own diameter
    each step and ends up deep in the wall: the guard names it."""
    s = scene(
        {"positions": [[0.02, 0.02], [0.005, 0.03]], "velocities": [[200.0, 0], [0, 0]]},
        time={"dt": 1e-5, "allow_unsafe_dt": True},
    )
    sim = Simulation(s, cpu_workers=1, device=device)
    err = guard_failure(lambda: sim.run(50))
    assert err.quantity == "wall depth" and err.disc == 0
    assert "small disc 0: wall depth" in str(err)


def test_nan_in_the_input_is_refused():
    with pytest.raises(SceneError, match=r"small.velocities\[1\] is not finite"):
        scene({"positions": [[0.01, 0.02], [0.03, 0.02]], "velocities": [[0, 0], [math.nan, 0]]})


def test_nan_in_the_state_stops_the_next_step_naming_the_disc(device):
    s = scene({"positions": [[0.01, 0.02], [0.03, 0.02]]})
    sim = Simulation(s, cpu_workers=1, device=device)
    sim.run(3)
    vel = sim.data.read("vel_s").copy()
    slot = int(np.flatnonzero(sim.data.read("ids_s") == 1)[0])
    vel[slot] = np.nan
    sim.data.write("vel_s", vel)
    err = guard_failure(lambda: sim.run(3))
    assert err.step == 2 and err.disc == 1 and err.quantity == "velocity"


def test_float32_far_from_the_origin_matches_the_origin(device):
    """Positions are stored relative to the box: a box at (1e5, 1e5) m (where a float32
    absolute coordinate would round by 8 small radii) behaves like one at the origin."""
    rng = np.random.default_rng(2)
    base = np.stack(np.meshgrid(np.arange(6), np.arange(6)), -1).reshape(-1, 2) * 2.2 * R
    rel = 0.01 + base + rng.uniform(-1e-4, 1e-4, base.shape)
    vel = rng.normal(0, 0.3, rel.shape).tolist()
    runs = []
    for origin in ((0.0, 0.0), (1e5, 1e5)):
        s = scene(
            {"positions": (rel + origin).tolist(), "velocities": vel},
            origin=origin,
            gravity=(0, -9.81),
        )
        sim = Simulation(s, cpu_workers=1, device=device)
        sim.run(300)
        runs.append(sim.state()["small_pos"] - np.asarray(origin))
    assert np.abs(runs[0] - runs[1]).max() < 1e-5 * R


def test_coincident_discs_are_refused_and_when_allowed_give_no_nan(device):
    """Two discs at one point have no contact normal: refused (overlap 2 radii). Allowed,
    the force is zero rather than NaN, and the guard reports the overlap."""
    with pytest.raises(SceneError, match="overlap by 2 small radii"):
        scene({"positions": [[0.02, 0.02], [0.02, 0.02]]})
    s = scene({"positions": [[0.02, 0.02], [0.02, 0.02]]}, checks={"allow_overlap": True})
    sim = Simulation(s, cpu_workers=1, device=device)
    err = guard_failure(lambda: sim.run(2))
    assert err.quantity == "overlap"
    assert np.isfinite(sim.data.read("vel_s")).all()


def test_the_guard_names_an_overlapping_disc_by_its_scene_index_under_sorting(device):
    """The Z-order sort moves the coincident pair (scene discs 9 and 10, in the corner
    where Morton keys are smallest) to the first slots; the guard names one of them."""
    top = [[0.004 + 0.004 * i, 0.035] for i in range(9)]
    s = scene(
        {"positions": [*top, [0.003, 0.003], [0.003, 0.003]]},
        checks={"allow_overlap": True},
        sort={"enabled": True, "phases_per_step": 2, "block": 2},
    )
    sim = Simulation(s, cpu_workers=1, device=device)
    assert list(sim.data.read("ids_s")[:2]) == [9, 10]
    err = guard_failure(lambda: sim.run(2))
    assert err.quantity == "overlap" and err.disc in (9, 10)
    assert f"small disc {err.disc}: overlap" in str(err)
