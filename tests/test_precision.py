"""float32 positions far from the box corner: slow motion, slow impacts and stiff resting
contacts track float64 on both sides (small discs on OpenCL, large discs in numba),
bit for bit repeatable across runs, memory modes and checkpoints.

Every scene sits in the paper's box (0.8 m x 0.7 m) at (0.6, 0.5) m, where one float32
ulp of a coordinate is 6e-8 m, with the paper's material (k = 1000 N/m, e = 0.5, density
1 kg/m^2) and dt = 2.55 us: a step moves a disc at 2 mm/s by 5.1e-9 m, a twelfth of an
ulp. Without the compensation (``Simulation(compensate=False)``, the float32 path before
it) such a disc does not move at all, two discs closing at 0.02 m/s never touch and a
disc resting on the floor at k = 5000 N/m freezes 2% away from m g / k.
"""

import math

import numpy as np
import pytest

from sim_tasks.model.scene import scene_from_dict
from sim_tasks.model.simulation import STATE_HANDLES, Simulation
from taskgraph import AfterStep

pytestmark = pytest.mark.timeout(300)

R = 0.001  # small radius, m
R_LARGE = 0.004  # large radius, m
DT = 2.55e-6  # the paper scene's time step, s
AT = (0.6, 0.5)  # where the slow discs start, m
BODIES = ("small", "large")


def scene(precision, discs, body, gravity=(0.0, 0.0), stiffness=1000.0, sort=None):
    """A scene in the paper box whose discs ``[(x, y, vx, vy), ...]`` are all small (on the
    device) or all large of radius R_LARGE (on the CPU workers)."""
    pos = [[x, y] for x, y, _, _ in discs]
    vel = [[vx, vy] for _, _, vx, vy in discs]
    data = {
        "name": f"precision-{body}",
        "gravity": list(gravity),
        "precision": precision,
        "box": {"width": 0.8, "height": 0.7},
        "material": {"stiffness": stiffness, "restitution": 0.5, "density": 1.0},
        "small": {"radius": R, "count": 0},
        "time": {"dt": DT},
        "sort": sort or {"enabled": False},
    }
    if body == "small":
        data["small"] = {"radius": R, "positions": pos, "velocities": vel}
    else:
        data["large"] = {"radii": [R_LARGE] * len(discs), "positions": pos, "velocities": vel}
    return scene_from_dict(data)


def positions(sim, body):
    """Absolute float64 positions (n, 2) of ``body``'s discs, in scene order (m)."""
    return sim.state()[f"{body}_pos"]


def velocities(sim, body):
    return sim.state()[f"{body}_vel"]


def run(precision, discs, body, steps, device, **kw):
    sim = Simulation(scene(precision, discs, body, **kw), cpu_workers=1, device=device)
    sim.run(steps)
    return sim


# -- a free disc ---------------------------------------------------------------------------
@pytest.mark.parametrize("body", BODIES)
@pytest.mark.parametrize("speed", [0.002, 0.02])
def test_slow_free_disc_travels_the_float64_distance(device, body, speed):
    """800 steps at 2 mm/s (5.1e-9 m a step) and at 0.02 m/s, along (0.8, 0.6): the
    float32 displacement is the float64 one within 0.1% (measured 5e-8 relative; the
    plain float32 path: no motion at all, and +65%)."""
    disc = [(*AT, 0.8 * speed, 0.6 * speed)]
    moved = {}
    for precision in ("float32", "float64"):
        sim = run(precision, disc, body, 800, device)
        moved[precision] = positions(sim, body)[0] - AT
    expected = 800 * DT * speed
    assert np.hypot(*moved["float64"]) == pytest.approx(expected, rel=1e-9)
    error = np.hypot(*(moved["float32"] - moved["float64"])) / np.hypot(*moved["float64"])
    assert error < 1e-3


@pytest.mark.parametrize("body", BODIES)
def test_disc_falling_from_rest_far_up_falls_as_in_float64(device, body):
    """From rest at y = 0.65 m the first steps fall by g dt^2 (6.4e-11 m, a thousandth of
    an ulp): after 800 steps the drop is the float64 drop within 0.1% (measured -3.9e-6,
    the float32 velocity's rounding; the plain float32 path: -2.8%, frozen at first)."""
    disc = [(AT[0], 0.65, 0.0, 0.0)]
    drop = {}
    for precision in ("float32", "float64"):
        sim = run(precision, disc, body, 800, device, gravity=(0.0, -9.81))
        drop[precision] = 0.65 - positions(sim, body)[0, 1]
    assert drop["float64"] == pytest.approx(0.5 * 9.81 * (800 * DT) ** 2, rel=3e-3)
    assert abs(drop["float32"] / drop["float64"] - 1) < 1e-3


# -- a slow impact -------------------------------------------------------------------------
def impact(precision, body, device, closing=0.02):
    """Two discs closing at ``closing`` m/s along x at AT, 1e-6 m apart: the restitution
    -v_after / v_before of their relative velocity, once they have separated."""
    radius = R if body == "small" else R_LARGE
    half = radius + 0.5e-6
    discs = [(AT[0] - half, AT[1], closing / 2, 0.0), (AT[0] + half, AT[1], -closing / 2, 0.0)]
    # contact time (51 steps for the small discs, 204 for the large) plus the approach
    steps = 200 if body == "small" else 500
    sim = run(precision, discs, body, steps, device)
    pos, vel = positions(sim, body), velocities(sim, body)
    assert pos[1, 0] - pos[0, 0] > 2 * radius, "the discs must have separated"
    return (vel[1, 0] - vel[0, 0]) / closing


@pytest.mark.parametrize("body", BODIES)
def test_slow_impact_restitution_is_the_float64_one(device, body):
    """At 0.02 m/s the discs touch and part with the float64 restitution within 0.3
    percentage points (measured 0.4928 against 0.4927 small, 0.4982 against 0.4982
    large; the plain float32 path: they never touch, their relative velocity stays
    -0.02 m/s, a 'restitution' of -1)."""
    e64 = impact("float64", body, device)
    e32 = impact("float32", body, device)
    assert 0.4 < e64 < 0.6
    assert abs(e32 - e64) < 3e-3


# -- a stiff resting contact -----------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("body", [pytest.param("small", marks=pytest.mark.slow), "large"])
def test_resting_overlap_on_the_floor_is_m_g_over_k(device, body):
    """k = 5000 N/m: a disc released half a rest overlap into the floor settles at the
    rest overlap m g / k (6.2e-9 m small, 9.9e-8 m large) within 0.05% (measured 3e-8
    and 2e-10 relative, with float32 velocities: they need no compensation; the plain
    float32 path: +1.2% and +2.7%, a false equilibrium plus the float32 radius)."""
    radius = R if body == "small" else R_LARGE
    mass = math.pi * radius**2
    rest = mass * 9.81 / 5000.0
    disc = [(AT[0], radius - 0.5 * rest, 0.0, 0.0)]
    # the damped oscillation decays as exp(-zeta omega t): 1e-14 / 1e-8 after 1,500 / 8,000
    steps = 1500 if body == "small" else 8000
    overlaps = {}
    for precision in ("float32", "float64"):
        sim = run(precision, disc, body, steps, device, gravity=(0.0, -9.81), stiffness=5000.0)
        overlaps[precision] = radius - positions(sim, body)[0, 1]
    assert overlaps["float64"] == pytest.approx(rest, rel=1e-6)
    assert abs(overlaps["float32"] / rest - 1) < 5e-4


@pytest.mark.slow
@pytest.mark.parametrize("body", BODIES)
def test_resting_overlap_between_stacked_discs_is_m_g_over_k(device, body):
    """k = 5000 N/m: two discs stacked on the floor settle with the contact between them
    at m g / k and the floor's at 2 m g / k within 0.05% (measured 9e-8 small, 3e-8
    large; plain float32: 3.3% and 1.9% off). Between two small discs that takes the
    overlap formed in float pairs: a float |r| near 2 mm is resolved to 2.3e-10 m, 4% of
    the 6.2e-9 m overlap; and near the floor hi_j - hi_i is not exact (0.003 and 0.001
    are not within a factor 2), which left a 1e-10 m oscillation undamped until its
    error went into the pair too."""
    radius = R if body == "small" else R_LARGE
    rest = math.pi * radius**2 * 9.81 / 5000.0
    low = radius - rest  # half the rest overlaps, to settle from
    discs = [(AT[0], low, 0.0, 0.0), (AT[0], low + 2 * radius - 0.5 * rest, 0.0, 0.0)]
    steps = 2000 if body == "small" else 10000
    sim = run("float32", discs, body, steps, device, gravity=(0.0, -9.81), stiffness=5000.0)
    y = positions(sim, body)[:, 1]
    assert abs((radius - y[0]) / (2 * rest) - 1) < 5e-4
    assert abs((2 * radius - (y[1] - y[0])) / rest - 1) < 5e-4


@pytest.mark.slow
def test_column_slow_mode_follows_float64(device):
    """A column of 30 small discs resting on the floor at x = 0.6 m (k = 1000 N/m),
    released stretched 1e-8 m along its slowest mode (3e-10 m a contact): over 3,000
    steps the top disc follows the float64 run within 1% of the amplitude (measured
    2e-4). The plain float32 path does not move it at all, and float overlaps (resolved
    to 2.3e-10 m) damped the mode to 1% of its amplitude in 20,000 steps where float64
    keeps 66%."""
    n, k, g = 30, 1000.0, 9.81
    weight = math.pi * R**2 * g
    rest = [R - n * weight / k]
    for i in range(1, n):  # contact i carries the n - i discs above it
        rest.append(rest[-1] + 2 * R - (n - i) * weight / k)
    start = np.array(rest) + 1e-8 * np.arange(1, n + 1) / n
    tops = {}
    for precision in ("float32", "float64"):
        s = scene_from_dict(
            {
                "name": "column",
                "gravity": [0.0, -g],
                "precision": precision,
                "box": {"width": 0.8, "height": 0.7},
                "material": {"stiffness": k, "restitution": 0.5, "density": 1.0},
                "small": {"radius": R, "positions": [[AT[0], y] for y in start]},
                "time": {"dt": DT},
                "sort": {"enabled": False},
            }
        )
        sim = Simulation(s, cpu_workers=1, device=device)
        top = []
        sim.run(
            3000,
            observer=AfterStep(
                lambda _, sim=sim, top=top: top.append(positions(sim, "small")[-1, 1])
            ),
        )
        tops[precision] = np.array(top)
    amplitude = np.abs(tops["float64"] - rest[-1]).max()
    assert amplitude > 5e-9
    assert np.abs(tops["float32"] - tops["float64"]).max() < 0.01 * amplitude


# -- repeatability, memory modes, checkpoints ------------------------------------------------
def slow_heap(precision="float32", sort=None):
    """A large disc on the floor with small discs settling onto it and beside it, and slow
    small discs drifting at AT: contacts of every kind, all motion under an ulp a step at
    first. Two lanes of fast discs (3 m/s, opposite ways, 3 radii apart) pass each other
    above, crossing cells every 260 steps, so the sort keeps reordering the slots."""
    rng = np.random.default_rng(3)
    x0 = AT[0]
    small = [[x0 + dx, 2 * R_LARGE + R + 0.2e-6] for dx in (-2.1 * R, 0.0, 2.1 * R)]
    # on the floor, and drifting at AT, each row touching (1e-9 m apart or overlapping)
    small += [[x0 + R_LARGE + R + (2 * R - 1e-9) * i, R] for i in range(4)]
    small += [[AT[0] + (2 * R + 1e-9) * i, AT[1] + 3 * R * j] for i in range(3) for j in range(3)]
    vel = rng.normal(0.0, 0.002, (len(small), 2)).tolist()
    for lane, speed in ((0, 3.0), (1, -3.0)):
        for i in range(12):
            small.append([0.3 + 3.3 * R * i + 1.7 * R * lane, 0.3 + 3 * R * lane])
            vel.append([speed, 0.0])
    return scene_from_dict(
        {
            "name": "slow-heap",
            "gravity": [0.0, -9.81],
            "precision": precision,
            "box": {"width": 0.8, "height": 0.7},
            "material": {"stiffness": 5000.0, "restitution": 0.5, "density": 1.0},
            "small": {"radius": R, "positions": small, "velocities": vel},
            "large": {"radii": [R_LARGE], "positions": [[x0, R_LARGE]], "velocities": [[0, 0]]},
            "time": {"dt": DT},
            "sort": sort or {"enabled": True, "block": 4, "phases_per_step": 2},
        }
    )


def raw_state(sim):
    return {name: sim.data.read(name).copy() for name in STATE_HANDLES}


def test_slow_heap_is_bit_identical_across_runs_and_memory_modes(device):
    """float32 with its compensation in play (the low parts are non-zero): two runs in
    shared memory and one each in mapped and copy memory agree bit for bit, raw state and
    float64 state alike, on 2 workers."""
    states = []
    for mode in ("shared", "shared", "mapped", "copy"):
        sim = Simulation(slow_heap(), cpu_workers=2, device=device, mode=mode)
        sim.run(300)
        states.append({**raw_state(sim), **sim.state()})
    assert np.abs(states[0]["pos_s_lo"]).max() > 0
    assert np.abs(states[0]["pos_L_lo"]).max() > 0
    assert not np.array_equal(states[0]["ids_s"], np.arange(len(states[0]["ids_s"])))
    for other in states[1:]:
        for k in states[0]:
            assert states[0][k].tobytes() == other[k].tobytes(), k


def test_sort_moves_each_low_part_with_its_disc(device):
    """The sort permutes the slots (the fast lanes keep it busy); a low part left behind
    would misplace its disc by up to half an ulp (3e-8 m: measured 2.7e-8 m with the
    integration reading the low part from the wrong slot). Sorted and unsorted runs
    differ only in the order of force sums: measured 0 m apart after 300 steps (bound
    1e-12 m)."""
    runs = []
    for sort in ({"enabled": True, "block": 4, "phases_per_step": 2}, {"enabled": False}):
        sim = Simulation(slow_heap(sort=sort), cpu_workers=1, device=device)
        sim.run(300)
        runs.append(sim.state())
    for k in ("small_pos", "large_pos"):
        assert np.abs(runs[0][k] - runs[1][k]).max() < 1e-12, k


def test_resume_from_a_checkpoint_is_bit_identical(device, tmp_path):
    whole = Simulation(slow_heap(), cpu_workers=2, device=device)
    whole.run(200)
    first = Simulation(slow_heap(), cpu_workers=2, device=device)
    first.run(100)
    path = first.save_checkpoint(tmp_path / "heap.npz")
    with np.load(path) as z:
        assert np.abs(z["pos_s_lo"]).max() > 0 and np.abs(z["pos_L_lo"]).max() > 0
    resumed = Simulation(slow_heap(), cpu_workers=2, device=device)
    assert resumed.load_checkpoint(path) == 100
    resumed.run(100)
    a, b = {**raw_state(whole), **whole.state()}, {**raw_state(resumed), **resumed.state()}
    for k in a:
        assert a[k].tobytes() == b[k].tobytes(), k


def test_state_adds_the_low_parts(device):
    sim = Simulation(slow_heap(), cpu_workers=1, device=device)
    sim.run(50)
    d, origin = sim.data, np.asarray(sim.scene.box_origin)
    small = np.empty((sim.scene.n_small, 2))
    small[d.read("ids_s")] = d.read("pos_s").astype(np.float64) + d.read("pos_s_lo")
    st = sim.state()
    assert st["small_pos"].tobytes() == (small + origin).tobytes()
    large = d.read("pos_L").astype(np.float64) + d.read("pos_L_lo")
    assert st["large_pos"].tobytes() == (large + origin).tobytes()


@pytest.mark.parametrize("precision,compensate", [("float64", True), ("float32", False)])
def test_low_parts_stay_zero_without_compensation(device, precision, compensate):
    """float64 needs no compensation and the plain float32 path (kept to measure the
    cost) has none: their low parts stay exactly zero. (float64 results are those of the
    code before the compensation, checked byte for byte on the paper scene after 50
    steps in shared and copy memory when it was written.)"""
    sim = Simulation(slow_heap(precision), cpu_workers=2, device=device, compensate=compensate)
    sim.run(100)
    assert sim.compensated is False
    for name in ("pos_s_lo", "pos_L_lo"):
        assert not sim.data.read(name).any(), name


def test_plain_float32_path_is_what_the_compensation_fixes(device):
    """The failure the compensation removes, shown on the plain path: the slow small disc
    does not move at all."""
    sim = Simulation(
        scene("float32", [(*AT, 0.0016, 0.0012)], "small"), cpu_workers=1, device=device,
        compensate=False,
    )  # fmt: skip
    sim.run(200)
    assert (positions(sim, "small")[0] == np.array(AT, np.float32)).all()
