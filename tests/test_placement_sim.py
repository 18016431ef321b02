"""The simulation's placeable phases: wired as 'any' tasks, agreeing across sides, and a
frozen placement repeating a run bit for bit.

Tolerances. The small-disc phases: ``kernels.small_cpu`` reproduces PoCL's float32
operations, so moved to the CPU they agree within float32 rounding of the positions
(6e-8 m per step at 4 cm: 1e-6 m over 6 steps) and velocities. The large-disc phases:
``kernels.large`` computes in float64 whatever the storage, large.cl in the run's
precision (compensated: positions and radii as float pairs), so moved to the GPU they
agree within float32 rounding of the contact and wall forces carried through dt / m
(1e-6 m/s, 1e-9 m over 6 steps of the crowd scene below), and in float64 within 1e-12 of
those (the same formulas summed in another order).
"""

import re

import numpy as np
import pytest
from simscenes import dense_scene

from kernels import opencl as cl_kernels
from sim_tasks.model.phases import PLACEABLE_PHASES, SMALL_PHASES
from sim_tasks.model.scene import scene_from_dict
from sim_tasks.model.simulation import Simulation
from sim_tasks.model.stepgraph import StepGraph
from taskgraph import GraphError, In, InOut, Out, Placement, Unused
from taskgraph.transfers import plan_copies

pytestmark = pytest.mark.timeout(300)

LARGE_PHASES = ("collide_ll", "integrate_large")
LARGE_ON_GPU = Placement.of({**PLACEABLE_PHASES, "collide_ll": "gpu", "integrate_large": "gpu"})


def crowd_scene(precision="float32"):
    """150 small discs and 6 large ones of 4 mm: two pairs overlapping by 0.2 mm and
    closing at 0.2 m/s, one disc 0.2 mm into the left wall, one resting alone."""
    return scene_from_dict(
        {
            "name": "crowd",
            "gravity": [0.0, -9.81],
            "box": {"width": 0.04, "height": 0.04, "origin": [0.0, 0.0]},
            "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0, "shear": 0.02},
            "small": {"radius": 0.001, "count": 150, "packing": 0.5, "seed": 5, "speed": 0.1},
            "large": {
                "radii": [0.004] * 6,
                "positions": [
                    [0.0038, 0.03],
                    [0.012, 0.02],
                    [0.0198, 0.0201],
                    [0.032, 0.006],
                    [0.032, 0.0138],
                    [0.03, 0.032],
                ],
                "velocities": [[0, 0], [0.1, 0], [-0.1, 0], [0, 0.1], [0, -0.1], [0, 0]],
            },
            "precision": precision,
            "sort": {"enabled": True, "block": 32},
            "checks": {"allow_overlap": True},  # the overlapping pairs
        }
    )


def test_the_default_step_graph_has_no_any_task_and_placeable_one_has_the_phases():
    scene = dense_scene()
    assert StepGraph(scene, 2).graph.unplaced() == []
    steps = StepGraph(scene, 2, placeable=True)
    assert steps.graph.unplaced() == list(PLACEABLE_PHASES)
    assert steps.hand_placement() == Placement.of(PLACEABLE_PHASES)
    pinned = StepGraph(scene, 2)
    for name in SMALL_PHASES:  # same reads and writes as the pinned task
        assert steps.graph[name].reads == pinned.graph[name].reads
        assert steps.graph[name].writes == pinned.graph[name].writes
    for name in LARGE_PHASES:  # the CPU's, plus the device-side copies of the bodies
        extra = set(steps.graph[name].reads) - set(pinned.graph[name].reads)
        assert set(pinned.graph[name].reads) <= set(steps.graph[name].reads)
        assert extra <= {"rad_L_real", "rad_L_lo", "mass_L_real", "force_LL", "force_LS_L"}
        assert steps.graph[name].writes == pinned.graph[name].writes
    small = StepGraph(scene, 2, placeable=SMALL_PHASES)
    assert small.graph.unplaced() == list(SMALL_PHASES) and "rad_L_real" not in small.handles
    with pytest.raises(GraphError, match="'merge' has no second implementation"):
        StepGraph(scene, 2, placeable=["merge"])


def _large_kernel_parameters():
    source = "\n".join(p.read_text() for p in cl_kernels.large_source_files())
    source = re.sub(r"/\*.*?\*/", "", source, flags=re.S)
    found = re.findall(r"__kernel\b[^;{]*?\bvoid\s+(\w+)\s*\(([^)]*)\)", source)
    return {name: [p.strip() for p in params.split(",")] for name, params in found}


@pytest.mark.parametrize("precision", ["float32", "float64"])
@pytest.mark.parametrize("compensate", [True, False])
def test_the_large_kernels_arguments_match_large_cl(precision, compensate):
    kernels = _large_kernel_parameters()
    steps = StepGraph(crowd_scene(precision), 2, compensate, placeable=True)
    real = steps.real.type
    for task in LARGE_PHASES:
        (call,) = steps.kernels[task]
        assert call.program == "large"
        params = kernels[call.kernel]
        assert len(call.args) == len(params), task
        for arg, param in zip(call.args, params, strict=True):
            if isinstance(arg, Out | InOut):
                assert "__global" in param and "const" not in param, (task, param)
            elif isinstance(arg, In | Unused):
                assert "__global" in param, (task, param)
                spec = steps.handles[arg.handle]
                assert spec.dtype == steps.real or spec.dtype == np.int32, (task, arg.handle)
            else:
                assert "__global" not in param and isinstance(arg, np.generic), (task, param)
                assert isinstance(arg, np.int32 | real), (task, param, type(arg))


def run_sim(placement, steps=6, mode="shared", precision="float32", scene=dense_scene):
    sim = Simulation(scene(precision), 2, mode=mode, placement=placement)
    sim.run(steps)
    return sim


def run_state(placement, steps=6, mode="shared", precision="float32", scene=dense_scene):
    return run_sim(placement, steps, mode, precision, scene).state()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["shared", "copy"])
def test_each_small_phase_on_the_cpu_agrees_with_the_gpu(mode):
    hand = run_state("hand", mode=mode)
    for name in SMALL_PHASES:
        moved = Placement.of({**PLACEABLE_PHASES, name: "cpu"})
        other = run_state(moved, mode=mode)
        for key in hand:
            np.testing.assert_allclose(other[key], hand[key], rtol=0, atol=1e-6, err_msg=name)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["shared", "copy"])
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_each_large_phase_on_the_gpu_agrees_with_the_cpu(mode, precision):
    hand = run_sim("hand", mode=mode, precision=precision, scene=crowd_scene)
    # the scene's contacts are there: large-large overlaps and a wall
    assert hand.data.read("deepest_ll")[0] > 1e-4
    assert np.abs(hand.data.read("force_LL")).max() > 0.05
    x_tol, v_tol = (1e-9, 1e-6) if precision == "float32" else (1e-15, 1e-12)
    want = hand.state()
    for moved in [*(Placement.of({**PLACEABLE_PHASES, n: "gpu"}) for n in LARGE_PHASES)]:
        sim = run_sim(moved, mode=mode, precision=precision, scene=crowd_scene)
        got = sim.state()
        for key in want:
            tol = x_tol if key.endswith("pos") else v_tol
            np.testing.assert_allclose(got[key], want[key], rtol=0, atol=tol, err_msg=key)
        if moved.side("collide_ll") == "gpu":  # one deepest overlap per disc, the same max
            deepest = sim.data.read("deepest_ll")
            assert (deepest > 0).sum() >= 4
            assert deepest.max() == pytest.approx(hand.data.read("deepest_ll")[0], rel=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("side", ["cpu", "flipped"])
def test_the_other_sides_agree_with_the_float64_run(side):
    graph = StepGraph(dense_scene(), 2, placeable=True).graph
    placement = (
        Placement.uniform(graph, "cpu")
        if side == "cpu"
        else Placement.of(PLACEABLE_PHASES).flipped()
    )
    placed = run_state(placement)
    reference = run_state(None, precision="float64")
    for key in placed:
        # float32 against float64 after 6 steps: positions within 1e-6 m (250 discs of
        # 1 mm radius; float32 ulp at 4 cm is 4e-9 m), velocities within 1e-4 m/s.
        tol = 1e-6 if key.endswith("pos") else 1e-4
        np.testing.assert_allclose(placed[key], reference[key], rtol=0, atol=tol, err_msg=key)


@pytest.mark.slow
def test_a_frozen_placement_repeats_a_run_bit_for_bit(tmp_path):
    mixed = Placement.of(
        {
            "build_grid": "cpu",
            "collide_ss": "gpu",
            "integrate_small": "cpu",
            "collide_ll": "gpu",
            "integrate_large": "gpu",
        }
    )
    path = mixed.save(tmp_path / "placement.json")
    first = run_state(Placement.load(path), steps=8, scene=crowd_scene)
    again = run_state(Placement.load(path), steps=8, scene=crowd_scene)
    for key in first:
        assert first[key].tobytes() == again[key].tobytes(), key


def test_a_placement_of_the_small_phases_keeps_the_large_ones_pinned():
    """A placement file from before the large phases were placeable repeats its run."""
    small = Placement.of({name: PLACEABLE_PHASES[name] for name in SMALL_PHASES})
    sim = Simulation(dense_scene(), 2, mode="shared", placement=small)
    assert sim.bound_graph.unplaced() == list(SMALL_PHASES)
    assert sim.graph["collide_ll"].affinity.value == "cpu"


def _no_copy(ctx):
    pass


def _copies(placement):
    sim = Simulation(crowd_scene(), 2, mode="copy", placement=placement)
    plan = plan_copies(sim.graph, set(sim.step_graph.handles), lambda kind, base, lo, hi: _no_copy)
    return {(s.kind, s.handle.split("[")[0], s.before) for s in plan.inserted}


def test_the_copy_plan_moves_the_large_handles_with_their_phases():
    hand, moved = _copies("hand"), _copies(LARGE_ON_GPU)
    large = {"pos_L", "pos_L_lo", "vel_L", "force_LL", "force_LS_L"}
    assert not {c for c in hand if c[1] in large}
    # integrate_large on the GPU takes the large-small force up and gives the state back
    # to collide_ls on the CPU; collide_ll's force stays on the device.
    assert ("h2d", "force_LS_L", "integrate_large") in moved
    assert {("d2h", h) for h in ("pos_L", "vel_L")} <= {(k, h) for k, h, _ in moved}
    assert not {c for c in moved if c[1] == "force_LL"}


def test_re_placing_is_recorded_at_the_step_boundary():
    sim = Simulation(crowd_scene(), 2, mode="shared", placement=LARGE_ON_GPU)
    sim.run(2)
    flipped = sim.placement.flipped()
    sim.replace_at_boundary(flipped)
    sim.run(1)
    assert sim.placements == [(0, LARGE_ON_GPU.as_dict()), (2, flipped.as_dict())]
    # the CPU's collide_ll writes element 0 and zeroes what the GPU's left per disc
    deepest = sim.data.read("deepest_ll")
    assert deepest[0] > 0 and not deepest[1:].any()
    with pytest.raises(GraphError, match="without placement"):
        Simulation(dense_scene(), 2, mode="shared").replace_at_boundary(flipped)
