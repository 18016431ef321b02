"""Impact errors over contact phases (sim_tasks.studies.impact.impact_errors_over_phases)."""

import numpy as np
import pytest

from sim_tasks.studies.impact import (
    impact_errors_over_phases,
    impact_scene,
    measure_impact,
    shift_contact_phase,
)

pytestmark = pytest.mark.timeout(300)

# Where in a step a contact begins and ends changes the restitution error by about as
# much as its mean: the unclipped force at the first and last step inside the contact
# (the damping term c v_n, largest there) acts for a whole step whatever fraction of it
# the discs overlapped, an impulse of up to 2 zeta omega_0 dt relative to the
# momentum. So the error takes one of two levels, by whether the contact covers one step
# more or less. Measured with 8 phases (and 16 and 32: the same levels), float32,
# dt = t_c / 50, disc-disc and disc-wall alike (%, mean and range over the phases):
#   e = 0.1: mean -7.6 (disc) / -7.5 (wall), range -13.3 .. -3.9
#   e = 0.5: mean -0.39, range -1.49 .. +1.43
#   e = 0.9: mean -0.006 .. -0.036, range -0.17 .. +0.39 (disc), -0.04 .. -0.03 (wall)
#   e = 1.0: mean +-0.007, range -0.068 .. +0.052 (float32 rounding of the positions:
#            float64 gives +-0.0015)
#   contact time: -1.33 .. -0.003 over every e and phase.
# Tolerances: (bound on |mean|, bound on every phase's |error|), 1.2-1.5 times the
# measured extreme for the ranges and the larger means, 3 times for the means near zero
# (e = 0.9, 1.0), so that a shift of either level fails the test.
RESTITUTION_TOL = {0.1: (0.10, 0.16), 0.5: (0.006, 0.018), 0.9: (0.001, 0.005), 1.0: (2e-4, 1e-3)}
CONTACT_TIME_TOL = 0.015


@pytest.mark.slow  # 8 cases of ~1 s; tests/test_simulation.py covers t_c/20 in the fast set
@pytest.mark.parametrize("target", ["disc", "wall"])
@pytest.mark.parametrize("e", [0.1, 0.5, 0.9, 1.0])
def test_impact_errors_over_eight_contact_phases(device, target, e):
    spread = impact_errors_over_phases(e, target, phases=8, device=device)
    mean, low, high = spread.restitution
    mean_tol, every_tol = RESTITUTION_TOL[e]
    assert abs(mean) < mean_tol, spread
    assert max(-low, high) < every_tol, spread
    assert low <= mean <= high
    assert max(abs(x) for x in spread.contact_time_errors) < CONTACT_TIME_TOL, spread
    assert spread.phases == tuple(i / 8 for i in range(8))


def test_the_phase_moves_the_contact_start_by_that_fraction_of_a_step(device):
    """Phase 0 is the scene as built (the same bits); phase p starts each disc p * |v| * dt
    further away, so the contact begins p of a step later."""
    base = impact_scene(0.5)
    assert np.array_equal(shift_contact_phase(base, 0.0).small_pos, base.small_pos)
    moved = shift_contact_phase(base, 0.25)
    gap = np.diff(moved.small_pos[:, 0]) - np.diff(base.small_pos[:, 0])
    assert gap[0] == pytest.approx(2 * 0.25 * 0.1 * base.dt, rel=1e-9)
    first = measure_impact(base, device=device)
    assert measure_impact(shift_contact_phase(base, 0.0), device=device) == first


def test_a_phase_outside_one_step_is_refused():
    with pytest.raises(ValueError, match=r"phase must be in \[0, 1\), got 1.5"):
        shift_contact_phase(impact_scene(0.5), 1.5)
    with pytest.raises(ValueError, match="target must be 'disc' or 'wall', got 'floor'"):
        shift_contact_phase(impact_scene(0.5), 0.5, "floor")
