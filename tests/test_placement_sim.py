"""The simulation's placeable phases: wired as 'any' tasks, agreeing across sides, and a
frozen placement repeating a run bit for bit."""

import numpy as np
import pytest
from simscenes import dense_scene

from sim_tasks.model.simulation import Simulation
from sim_tasks.model.stepgraph import PLACEABLE_PHASES, StepGraph
from taskgraph import GraphError, Placement

pytestmark = pytest.mark.timeout(300)


def test_the_default_step_graph_has_no_any_task_and_placeable_one_has_the_phases():
    scene = dense_scene()
    assert StepGraph(scene, 2).graph.unplaced() == []
    steps = StepGraph(scene, 2, placeable=True)
    assert steps.graph.unplaced() == list(PLACEABLE_PHASES)
    assert steps.hand_placement() == Placement.of(PLACEABLE_PHASES)
    pinned = StepGraph(scene, 2)
    for name in PLACEABLE_PHASES:  # same reads and writes as the pinned task
        assert steps.graph[name].reads == pinned.graph[name].reads
        assert steps.graph[name].writes == pinned.graph[name].writes


def run_state(placement, steps=6, mode="shared", precision="float32"):
    sim = Simulation(dense_scene(precision), 2, mode=mode, placement=placement)
    sim.run(steps)
    return sim.state()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["shared", "copy"])
def test_each_phase_on_the_cpu_agrees_with_the_gpu(mode):
    hand = run_state("hand", mode=mode)
    for name in PLACEABLE_PHASES:
        moved = Placement.of({**PLACEABLE_PHASES, name: "cpu"})
        other = run_state(moved, mode=mode)
        for key in hand:
            # kernels.small_cpu reproduces PoCL's float32 operations; on another device
            # the two sides agree within float32 rounding of the positions (6e-8 m per
            # step at 4 cm: 1e-6 m over 6 steps) and of the velocities.
            np.testing.assert_allclose(other[key], hand[key], rtol=0, atol=1e-6, err_msg=name)


@pytest.mark.slow
def test_the_cpu_phases_agree_with_the_float64_run():
    placed = run_state(Placement.uniform(StepGraph(dense_scene(), 2, placeable=True).graph, "cpu"))
    reference = run_state(None, precision="float64")
    for key in placed:
        # float32 against float64 after 6 steps: positions within 1e-6 m (250 discs of
        # 1 mm radius; float32 ulp at 4 cm is 4e-9 m), velocities within 1e-4 m/s.
        tol = 1e-6 if key.endswith("pos") else 1e-4
        np.testing.assert_allclose(placed[key], reference[key], rtol=0, atol=tol, err_msg=key)


@pytest.mark.slow
def test_a_frozen_placement_repeats_a_run_bit_for_bit(tmp_path):
    mixed = Placement.of({"build_grid": "cpu", "collide_ss": "gpu", "integrate_small": "cpu"})
    path = mixed.save(tmp_path / "placement.json")
    first = run_state(Placement.load(path), steps=8)
    again = run_state(Placement.load(path), steps=8)
    for key in first:
        assert first[key].tobytes() == again[key].tobytes(), key


def test_re_placing_is_recorded_at_the_step_boundary():
    sim = Simulation(dense_scene(), 2, mode="shared", placement="hand")
    sim.run(2)
    flipped = sim.placement.flipped()
    sim.replace_at_boundary(flipped)
    sim.run(1)
    assert sim.placements == [(0, dict(PLACEABLE_PHASES)), (2, flipped.as_dict())]
    with pytest.raises(GraphError, match="without placement"):
        Simulation(dense_scene(), 2, mode="shared").replace_at_boundary(flipped)
