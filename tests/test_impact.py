"""Impact and resting-contact probes derived from a scene (sim_tasks.studies.impact)."""

import math

import numpy as np
import pytest

from sim_tasks.model.contact import contact_times, time_step
from sim_tasks.model.scene import SceneError, load_scene, scene_from_dict
from sim_tasks.model.simulation import Simulation
from sim_tasks.studies.impact import (
    GAP_SPACINGS,
    measure_pair_impact,
    measure_resting,
    pair_errors_over_phases,
    pair_impact_scene,
    probe_points,
    probe_speeds,
    resting_scene,
    scene_probe_errors,
)
from taskgraph import AfterStep

pytestmark = pytest.mark.timeout(300)

# At e = 0.5, dt = t_c / 50 the restitution error over contact phases spans -1.49 ..
# +1.43% (tests/test_impact_phases.py, 8 phases, small box); a float64 probe in any box must
# stay inside it: 1.2 times the extreme.
FLOAT64_RESTITUTION_TOL = 0.018


@pytest.fixture(scope="module")
def paper():
    return load_scene("paper")


def paper_dt(precision="float64"):
    """The paper scene's dt (t_c / 50 of its small-small contact: 2.55 us)."""
    return time_step(box_scene().with_(precision=precision))


def box_scene(width=0.8, height=0.7, stiffness=1000.0, gravity=(0.0, -9.81), large=True):
    """The paper scene's box and material with a few discs: probes need only those."""
    data = {
        "name": "paper-box",
        "gravity": list(gravity),
        "box": {"width": width, "height": height},
        "material": {"stiffness": stiffness, "restitution": 0.5, "density": 1.0},
        "small": {"radius": 0.001, "positions": [[0.1, 0.1], [0.2, 0.1]]},
    }
    if large:
        data["large"] = {"radii": [0.004, 0.012], "positions": [[0.3, 0.1], [0.4, 0.1]]}
    return scene_from_dict(data)


def test_probe_speeds_come_from_gravity_radius_contact_time_and_initial_motion(paper):
    speeds = probe_speeds(paper)
    assert speeds["settling"] == pytest.approx(math.sqrt(9.81 * 0.001))
    assert speeds["slowest bounce"] == pytest.approx(9.81 * contact_times(paper)["small-small"])
    assert "initial" not in speeds  # the paper scene starts at rest
    assert probe_speeds(load_scene("binary")) == {"initial": pytest.approx(0.2)}
    still = load_scene("binary").with_(small_vel=np.zeros((2, 2)))
    with pytest.raises(SceneError, match="'binary' has no gravity and no initial motion"):
        probe_speeds(still)


def test_probe_points_reach_the_far_corner_and_keep_off_the_walls(paper):
    largest = float(paper.large_radii.max())  # the large-small probe's large disc
    for pair, (ra, rb) in {"small-small": (1e-3, 1e-3), "large-small": (largest, 1e-3)}.items():
        points = probe_points(paper, pair)
        assert list(points) == ["origin", "middle", "far corner"]
        x, y = points["far corner"]
        assert x == pytest.approx(0.8 - 2 * rb - 2e-3)
        assert y == pytest.approx(0.7 - max(ra, rb) - 2e-3)
        x, y = points["origin"]
        assert x - 2 * ra >= 2e-3 - 1e-12 and y - max(ra, rb) >= 2e-3 - 1e-12
    # 2 x 12 mm + 2 mm clearance + a small disc's 2 mm + 2 mm: not inside 28 mm
    assert probe_points(box_scene().with_(box_size=(0.028, 0.7)), "large-small") == {}
    assert list(probe_points(box_scene().with_(box_size=(0.028, 0.7)), "small-small")) == [
        "origin",
        "middle",
        "far corner",
    ]


@pytest.mark.parametrize("pair", ["small-small", "large-small"])
def test_a_probe_meets_at_its_point_in_the_centre_of_mass_frame(paper, pair):
    scene = paper.with_(box_origin=(5.0, -3.0))  # positions are absolute
    scene = scene.with_(
        small_pos=scene.small_pos + (5.0, -3.0), large_pos=scene.large_pos + (5.0, -3.0)
    )
    dt = paper_dt()
    probe = pair_impact_scene(scene, pair, (0.6, 0.5), 0.02, dt, "float32")
    masses = np.concatenate([probe.large_masses, np.full(probe.n_small, probe.small_mass)])
    vel = np.concatenate([probe.large_vel, probe.small_vel])
    pos = np.concatenate([probe.large_pos, probe.small_pos]) - (5.0, -3.0)
    radii = np.concatenate([probe.large_radii, np.full(probe.n_small, probe.small_radius)])
    assert np.abs(masses @ vel).max() < 1e-20  # no net momentum
    assert vel[0, 0] - vel[1, 0] == pytest.approx(0.02)
    assert pos[:, 1] == pytest.approx([0.5, 0.5])
    gap = pos[1, 0] - pos[0, 0] - radii.sum()
    # four steps of travel would be under a float32 spacing here: the gap is four spacings
    assert gap == pytest.approx(GAP_SPACINGS * float(np.spacing(np.float32(0.6 + radii[1]))))
    # the discs' surfaces meet at (0.6, 0.5) when the gap has closed
    t = gap / 0.02
    assert pos[0, 0] + radii[0] + vel[0, 0] * t == pytest.approx(0.6, abs=1e-12)
    later = pair_impact_scene(scene, pair, (0.6, 0.5), 0.02, dt, "float32", phase=0.25)
    moved = (later.large_pos if pair == "large-small" else later.small_pos[:1]) - (
        probe.large_pos if pair == "large-small" else probe.small_pos[:1]
    )
    assert moved[0, 0] == pytest.approx(-0.25 * dt * vel[0, 0], rel=1e-6)


def _direct_restitution(probe, device):
    """The probe run by hand: the first and last relative velocity, and whether the
    surfaces ever met, from Simulation.state() after every step (no interpolation)."""
    sim = Simulation(probe, cpu_workers=1, device=device)
    both = ("large", 0) if probe.n_large else ("small", 0)
    right = 0 if probe.n_large else 1
    r_left = probe.large_radii[0] if probe.n_large else probe.small_radius
    met, rel_v = [], []

    def sample(_):
        st = sim.state()
        xa, va = st[f"{both[0]}_pos"][both[1]], st[f"{both[0]}_vel"][both[1]]
        xb, vb = st["small_pos"][right], st["small_vel"][right]
        met.append(np.hypot(*(xb - xa)) < r_left + probe.small_radius)
        rel_v.append(vb[0] - va[0])

    sim.run(
        int(6 * contact_times(probe)["small-small"] / probe.dt) + 400, observer=AfterStep(sample)
    )
    return any(met), -rel_v[-1] / rel_v[0]


@pytest.mark.slow
def test_a_slow_impact_far_out_is_reported_as_each_precision_gives_it(device):
    """The paper material at 0.02 m/s meeting at (0.6, 0.5) m: float64 gets the analytic
    restitution within the phase range of a small box; the probe reports float32's
    result as the simulation gives it: "missed" exactly when the surfaces never met in a
    run at least three times as long, else the restitution measured by hand. (On float32
    positions that round each step, the discs never meet: each moves 2.6e-8 m a step,
    under half the float32 spacing of 6e-8 m at x = 0.6 m.)"""
    scene = box_scene()
    found = {}
    for precision in ("float64", "float32"):
        dt = paper_dt(precision)
        spread, missed = pair_errors_over_phases(
            scene, "small-small", (0.6, 0.5), 0.02, dt, precision, phases=4, device=device
        )
        found[precision] = spread, missed
        for phase, error in zip(spread.phases, spread.restitution_errors, strict=True):
            probe = pair_impact_scene(scene, "small-small", (0.6, 0.5), 0.02, dt, precision, phase)
            met, e_direct = _direct_restitution(probe, device)
            if not met:
                assert error == math.inf, (precision, phase, error)
            else:
                assert error == pytest.approx(e_direct / 0.5 - 1.0, abs=1e-9), (precision, phase)
    spread64, missed64 = found["float64"]
    assert missed64 == 0
    assert max(abs(x) for x in spread64.restitution_errors) < FLOAT64_RESTITUTION_TOL


def test_discs_that_never_meet_are_a_missed_contact_with_infinite_errors(device):
    """The probe reversed (the discs fly apart): no contact in the planned steps, so the
    impact is "no contact" and both errors are infinite, not a number made up."""
    probe = pair_impact_scene(box_scene(), "small-small", (0.6, 0.5), 0.1, paper_dt(), "float64")
    impact = measure_pair_impact(probe.with_(small_vel=-probe.small_vel), device=device)
    assert impact.outcome == "no contact"
    assert impact.restitution_error == math.inf == impact.contact_time_error
    assert impact.steps > 3 * contact_times(probe)["small-small"] / probe.dt


@pytest.mark.parametrize("stiffness", [1000.0, 5000.0])
def test_float64_rests_at_m_g_over_k_on_the_far_side_of_the_floor(device, stiffness):
    """Released touching the floor, the float64 disc settles to m g / k within 1e-4
    (measured: -1.2e-6 at k = 1000)."""
    scene = box_scene(stiffness=stiffness, large=False)
    dt = time_step(scene.with_(precision="float64"))
    probe = resting_scene(scene, dt, "float64")
    assert probe.small_pos[0] == pytest.approx([0.8 - 3e-3, 1e-3])
    rest = measure_resting(probe, device=device)
    assert rest.expected_overlap == pytest.approx(scene.small_mass * 9.81 / stiffness)
    assert abs(rest.error) < 1e-4, rest


def test_sideways_gravity_rests_the_probe_on_that_wall(device):
    scene = box_scene(gravity=(9.81, 0.0), large=False)
    probe = resting_scene(scene, time_step(scene), "float64")
    assert probe.small_pos[0] == pytest.approx([0.8 - 1e-3, 0.7 - 3e-3])
    rest = measure_resting(probe, device=device)
    assert abs(rest.error) < 1e-4, rest
    with pytest.raises(SceneError, match="has no gravity: no resting contact"):
        resting_scene(box_scene(gravity=(0.0, 0.0)), 1e-6, "float64")


@pytest.mark.slow
def test_scene_probe_errors_cover_pairs_places_speeds_and_the_worst(device):
    scene = box_scene()
    dt = paper_dt()
    found = scene_probe_errors(scene, dt, "float64", phases=2, device=device)
    keys = {(i["pair"], i["place"], i["speed_name"]) for i in found["impacts"]}
    assert keys == {
        (pair, place, speed)
        for pair in ("small-small", "large-small")
        for place in ("origin", "middle", "far corner")
        for speed in ("settling", "slowest bounce")
    }
    worst = max(max(-i["restitution"]["min"], i["restitution"]["max"]) for i in found["impacts"])
    assert found["restitution_error"] == worst
    for i in found["impacts"]:
        assert i["missed"] == 0
        assert i["restitution"]["min"] <= i["restitution"]["mean"] <= i["restitution"]["max"]
    assert found["resting_error"] == abs(found["resting"]["error"]) < 1e-4
