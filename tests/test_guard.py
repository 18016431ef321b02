"""The guard's energy check (sim_tasks.model.guard): the budget, the check, the message."""

import math

import numpy as np
import pytest

from sim_tasks.model import metrics
from sim_tasks.model.guard import GuardError, check_energy, energy_budget, mechanical_energy
from sim_tasks.model.scene import scene_from_dict

R = 0.001


def scene(positions, velocities=None, gravity=(0.0, -9.81), checks=None, large=None):
    data = {
        "name": "energy",
        "gravity": list(gravity),
        "box": {"width": 0.02, "height": 0.01, "origin": [3.0, -1.0]},
        "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0},
        "small": {"radius": R, "positions": positions, "velocities": velocities or []},
        "checks": checks or {},
    }
    if not velocities:
        del data["small"]["velocities"]
    if large:
        data["large"] = large
    return scene_from_dict(data)


def relative(s):
    o = np.asarray(s.box_origin)
    return {
        "pos_s": s.small_pos - o,
        "vel_s": s.small_vel,
        "pos_L": s.large_pos - o,
        "vel_L": s.large_vel,
    }


def test_budget_is_kinetic_plus_height_above_the_floor_plus_initial_springs():
    s = scene([[3.005, -1 + 0.004], [3.012, -1 + 0.004]], [[0.2, 0.0], [0.0, 0.0]])
    m = s.small_mass
    b = energy_budget(s)
    assert b.initial == pytest.approx(0.5 * m * 0.04 + 2 * m * 9.81 * (0.004 - R))
    assert b.lift == pytest.approx(2 * m * 9.81 * R)
    assert b.bound == pytest.approx(b.initial + 0.02 * (b.initial + b.lift))
    overlapping = scene([[3.005, -0.996], [3.0068, -0.996]], checks={"allow_overlap": True})
    spring = metrics.spring_energy(
        overlapping, {"small_pos": overlapping.small_pos, "large_pos": overlapping.large_pos}
    )
    assert spring == pytest.approx(0.5 * 1000.0 * (0.2 * R) ** 2)
    assert energy_budget(overlapping).initial == pytest.approx(
        2 * overlapping.small_mass * 9.81 * (0.004 - R) + spring
    )


def test_large_discs_count_with_their_own_mass_and_radius():
    s = scene(
        [[3.002, -0.998]],
        large={"radii": [0.003], "positions": [[3.01, -0.995]], "velocities": [[0.0, -0.1]]},
    )
    ml = s.large_masses[0]
    energy, body, slot, speed = mechanical_energy(s, relative(s))
    assert energy == pytest.approx(
        s.small_mass * 9.81 * 0.001 + 0.5 * ml * 0.01 + ml * 9.81 * 0.002
    )
    assert (body, slot, speed) == ("large", 0, pytest.approx(0.1))


def test_the_check_passes_the_initial_state_and_stops_a_gain_naming_step_and_bound():
    s = scene([[3.005, -0.996], [3.012, -0.996]], [[0.2, 0.0], [0.0, 0.0]])
    b = energy_budget(s)
    state = relative(s)
    check_energy(s, b, state, -1)
    state["vel_s"] = state["vel_s"] * 1.3
    with pytest.raises(GuardError) as info:
        check_energy(s, b, state, 127)
    err = info.value
    assert err.quantity == "energy" and err.step == 127 and err.limit == b.bound
    assert err.body == "small" and err.slot == 0 and err.speed == pytest.approx(0.26)
    err.name_disc(0)
    assert str(err) == (
        f"after step 127: kinetic + gravitational energy {err.value:.4g} J is over the "
        f"bound {b.bound:.4g} J (initial total {b.initial:.4g} J + "
        f"checks.energy_tolerance = 0.02 of {b.initial + b.lift:.4g} J): the time step "
        "pumps energy in; lower time.dt (fastest: small disc 0, 0.26 m/s)"
    )


def test_a_looser_tolerance_lets_the_same_gain_pass_and_nan_never_passes():
    s = scene([[3.005, -0.996]], [[0.2, 0.0]], checks={"energy_tolerance": 0.5})
    state = relative(s)
    state["vel_s"] = state["vel_s"] * 1.1
    check_energy(s, energy_budget(s), state, 3)
    state["vel_s"] = state["vel_s"] * math.nan
    with pytest.raises(GuardError, match="energy nan J"):
        check_energy(s, energy_budget(s), state, 3)


def test_energy_tolerance_is_validated():
    with pytest.raises(ValueError, match=r"checks.energy_tolerance must be a positive number"):
        scene([[3.005, -0.996]], checks={"energy_tolerance": -1})
