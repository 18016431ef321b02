"""The coupled simulation: graph shape, conservation, accuracy, repeatability."""

import numpy as np
import pytest
from simscenes import dense_scene, gas_scene

from kernels.reference import reference_step
from sim_tasks.model import metrics
from sim_tasks.model.scene import load_scene
from sim_tasks.model.simulation import Simulation
from sim_tasks.studies.impact import impact_errors_over_phases, impact_scene, measure_impact
from taskgraph import AfterStep

pytestmark = pytest.mark.timeout(300)


def test_step_graph_has_the_seed_figure3_shape(device):
    sim = Simulation(load_scene("pile"), cpu_workers=3, device=device)
    g = sim.graph
    gpu = [t.name for t in g if t.affinity.value == "gpu"]
    assert gpu == ["build_grid", "collide_ss", "nearest_chunks", "integrate_small"]
    edges = set(g.scheduling_dag().edges())
    # first sync: the large-small collision reads the grid the GPU built
    assert {("build_grid", f"collide_ls[{i}]") for i in range(3)} <= edges
    # second sync: the small-disc integration reads the merged force
    assert {(f"merge[{i}]", "integrate_small") for i in range(3)} <= edges
    # the sort runs beside the grid build and is applied by the integration
    assert not any(u == "build_grid" and v.startswith("zsort") for u, v in edges)
    assert ("zsort_phase1[0]", "integrate_small") in edges
    assert ("collide_ss", "integrate_small") in edges


def test_only_needed_phases_are_built(device):
    sim = Simulation(gas_scene(large=False, sort=False), cpu_workers=2, device=device)
    assert sim.graph.names == [
        "guard",
        "build_grid",
        "collide_ss",
        "nearest_chunks",
        "integrate_small",
    ]


def test_large_small_forces_are_equal_and_opposite(device):
    """After every step the merged force on the small discs is minus the force on the
    large discs (float64, so the merge's sums round at 1e-16)."""
    sim = Simulation(gas_scene("float64"), cpu_workers=3, device=device)
    checked = []

    def check(step):
        on_large = sim.data["force_LS_L"].sum(axis=0)
        if np.abs(sim.data["force_LS_L"]).max() > 0:
            on_small = sim.data["force_ls"].sum(axis=0)
            scale = np.abs(sim.data["force_LS_L"]).sum()
            np.testing.assert_allclose(on_small, -on_large, rtol=0, atol=1e-13 * scale)
            checked.append(step)

    sim.run(800, observer=AfterStep(check))
    assert len(checked) > 50, "the large discs must touch small ones for many steps"


@pytest.mark.parametrize("precision,bound", [("float32", 1e-6), ("float64", 1e-14)])
def test_momentum_is_conserved_without_walls_and_gravity(device, precision, bound):
    """1,000 steps of a gas with large discs, viscous shear and no wall contact: every
    force is applied equal and opposite, so momentum changes only by rounding. Bound: the
    change relative to the sum of |m v|, measured 9e-9 (float32) and 3e-17 (float64)."""
    scene = gas_scene(precision)
    sim = Simulation(scene, cpu_workers=2, device=device)
    p0 = metrics.momentum(scene, sim.state())
    scale = metrics.momentum_scale(scene, sim.state())
    touched = []
    sim.run(
        1000, observer=AfterStep(lambda s: touched.append(np.abs(sim.data["force_LS_L"]).max()))
    )
    assert max(touched) > 0, "the large discs must reach the small ones"
    p1 = metrics.momentum(scene, sim.state())
    assert np.abs(p1 - p0).max() / scale < bound


# Normal impacts over contact phases at t_c / 20 and t_c / 100 (tests/test_impact_phases.py
# covers t_c / 50). The errors are of first order in omega dt: the damping term lags by
# half a step (about zeta omega dt / 2 in zeta, which the restitution amplifies most at
# low e, where d ln e / d zeta = -pi / (1 - zeta^2)^1.5), and where in a step the contact
# begins and ends moves the error between two levels. Measured, float32, 8 phases, disc
# and wall (%, mean and range over the phases, the wider of disc and wall):
#   t_c/20:  e = 0.1 -19.6 (-32.5 .. -11.5); 0.5 -1.06 (-4.03 .. +3.71);
#            0.9 -0.09 .. +0.04 (-0.18 .. +0.96); 1.0 +0.013 (-0.026 .. +0.039);
#            contact time -3.0 .. -0.09
#   t_c/100: e = 0.1 -4.3 (-6.6 .. -1.9); 0.5 -0.19 (-0.77 .. +0.74);
#            0.9 -0.016 (-0.15 .. +0.20); 1.0 -0.014 (-0.071 .. +0.070, float32
#            rounding: it does not shrink with dt); contact time -0.64 .. +0.012
# Tolerances: (bound on |mean|, bound on every phase's |error|), 1.3 times the measured
# extreme, 3 times for means near zero (e = 0.9, 1.0) so that a shifted level fails.
PHASE_TOL = {
    (20, 0.1): (0.26, 0.43),
    (20, 0.5): (0.014, 0.053),
    (20, 0.9): (0.003, 0.0125),
    (20, 1.0): (4e-4, 6e-4),
    (100, 0.1): (0.056, 0.087),
    (100, 0.5): (0.0026, 0.010),
    (100, 0.9): (5e-4, 0.0026),
    (100, 1.0): (4.5e-4, 0.001),
}
CONTACT_TIME_TOL = {20: 0.04, 100: 0.0085}


@pytest.mark.parametrize("steps_per_contact", [20, pytest.param(100, marks=pytest.mark.slow)])
@pytest.mark.parametrize("target", ["disc", "wall"])
@pytest.mark.parametrize("e", [0.1, 0.5, 0.9, 1.0])
def test_normal_impact_over_contact_phases_matches_the_analytic_values(
    device, steps_per_contact, target, e
):
    spread = impact_errors_over_phases(
        e, target, steps_per_contact=steps_per_contact, phases=8, device=device
    )
    mean, low, high = spread.restitution
    mean_tol, every_tol = PHASE_TOL[steps_per_contact, e]
    assert abs(mean) < mean_tol, spread
    assert max(-low, high) < every_tol, spread
    assert max(abs(x) for x in spread.contact_time_errors) < CONTACT_TIME_TOL[steps_per_contact]


def test_impact_error_shrinks_with_dt(device):
    coarse = measure_impact(impact_scene(0.5, steps_per_contact=25), device=device)
    fine = measure_impact(impact_scene(0.5, steps_per_contact=200), device=device)
    assert abs(fine.restitution_error) < abs(coarse.restitution_error) / 3
    assert abs(fine.contact_time_error) < abs(coarse.contact_time_error) / 3


def reference_run(scene, dt, zeta, steps):
    o = np.asarray(scene.box_origin)
    ps, vs = scene.small_pos - o, scene.small_vel.copy()
    pl, vl = scene.large_pos - o, scene.large_vel.copy()
    m = scene.material
    for _ in range(steps):
        reference_step(
            ps,
            vs,
            pl,
            vl,
            scene.large_radii.copy(),
            scene.large_masses.copy(),
            scene.small_radius,
            scene.small_mass,
            m.stiffness,
            zeta,
            m.shear,
            dt,
            scene.gravity[0],
            scene.gravity[1],
            *scene.box_size,
        )
    return ps + o, vs, pl + o, vl


def test_float32_opencl_step_tracks_the_float64_reference(device):
    """100 steps of a dense, fast scene with contacts. float32 positions round by about
    1e-6 r a step near x = 0.04 m, and contact forces amplify differences; measured:
    positions 1.8e-4 r, velocities 0.4% of the fastest disc, large discs 1e-5 r."""
    scene = dense_scene("float32")
    sim = Simulation(scene, cpu_workers=2, device=device)
    overlaps = []
    sim.run(
        100,
        observer=AfterStep(lambda s: overlaps.append(metrics.largest_overlap(scene, sim.state()))),
    )
    assert max(overlaps) > 0.005, "the test scene must have real contacts"
    ps, vs, pl, vl = reference_run(scene, sim.dt, sim.zeta, 100)
    st = sim.state()
    r = scene.small_radius
    assert np.abs(st["small_pos"] - ps).max() / r < 1e-3
    assert np.abs(st["small_vel"] - vs).max() / np.abs(vs).max() < 0.02
    assert np.abs(st["large_pos"] - pl).max() / r < 1e-4


def test_float64_opencl_step_equals_the_reference_to_round_off(device):
    scene = dense_scene("float64")
    sim = Simulation(scene, cpu_workers=2, device=device)
    sim.run(100)
    ps, vs, pl, vl = reference_run(scene, sim.dt, sim.zeta, 100)
    st = sim.state()
    assert np.abs(st["small_pos"] - ps).max() / scene.small_radius < 1e-9
    assert np.abs(st["small_vel"] - vs).max() / np.abs(vs).max() < 1e-7


def test_same_configuration_twice_is_bit_identical(device):
    states = []
    for _ in range(2):
        sim = Simulation(dense_scene(), cpu_workers=3, device=device)
        sim.run(150)
        states.append({k: sim.data.read(k).copy() for k in ("pos_s", "vel_s", "ids_s", "pos_L")})
    for k in states[0]:
        assert states[0][k].tobytes() == states[1][k].tobytes(), k


def test_paper_scene_repeats_bit_for_bit(device):
    runs = []
    for workers in (1, 3):
        sim = Simulation(load_scene("paper"), cpu_workers=workers, device=device)
        sim.run(4)
        runs.append(sim.state())
    for k in runs[0]:
        assert runs[0][k].tobytes() == runs[1][k].tobytes(), k


def test_serial_executor_gives_the_threaded_result(device):
    a = Simulation(dense_scene(), cpu_workers=2, device=device)
    b = Simulation(dense_scene(), cpu_workers=2, device=device)
    a.run(50)
    b.run(50, serial=True)
    for k in ("pos_s", "vel_s", "pos_L", "vel_L"):
        assert a.data.read(k).tobytes() == b.data.read(k).tobytes(), k


def test_sort_on_or_off_gives_the_same_physics(device):
    """The sort only reorders memory; float32 sums in another order differ by rounding,
    which the contacts amplify a little over 100 steps (measured 1e-4 r)."""
    on = Simulation(dense_scene(sort=True), cpu_workers=2, device=device)
    off = Simulation(dense_scene(sort=False), cpu_workers=2, device=device)
    on.run(100)
    off.run(100)
    assert not np.array_equal(on.data.read("ids_s"), np.arange(on.scene.n_small))  # sorted
    a, b = on.state(), off.state()
    assert np.abs(a["small_pos"] - b["small_pos"]).max() / on.scene.small_radius < 1e-3
    assert np.abs(a["large_pos"] - b["large_pos"]).max() / on.scene.small_radius < 1e-3


@pytest.mark.slow
def test_pile_settles_inside_the_box(device):
    """Discs fall, pile up and come to rest: the kinetic energy peaks during the fall and
    decays to under 2% of the peak (measured 0.7% after 12,000 steps), nobody leaves."""
    scene = load_scene("pile")
    sim = Simulation(scene, cpu_workers=2, device=device)
    energies = []

    def sample(step):
        if step % 250 == 249:
            energies.append(metrics.kinetic_energy(scene, sim.state()))

    sim.run(10000, observer=AfterStep(sample))
    st = sim.state()
    w, h = scene.box_size
    for pos in (st["small_pos"], st["large_pos"]):
        assert (pos > 0).all() and (pos[:, 0] < w).all() and (pos[:, 1] < h).all()
    assert metrics.largest_overlap(scene, st) < 0.05
    assert energies[-1] < 0.02 * max(energies)


@pytest.mark.parametrize(
    "scene_fn,steps",
    [pytest.param(lambda: load_scene("paper"), 3, marks=pytest.mark.slow), (dense_scene, 300)],
)
def test_shared_mapped_and_copy_modes_give_identical_results(device, scene_fn, steps):
    """Every mode, and mapped and copy mode on the discrete double (``Device.as_discrete``:
    separate device memory, maps that copy), where a missing map or copy would show."""
    double = device.as_discrete()
    runs = [(device, "copy"), (device, "mapped"), (double, "mapped"), (double, "copy")]
    if device.zero_copy:  # shared is refused without zero-copy memory
        runs.append((device, "shared"))
    states = []
    for dev, mode in runs:
        sim = Simulation(scene_fn(), cpu_workers=2, device=dev, mode=mode)
        sim.run(steps)
        states.append(sim.state())
    assert not np.array_equal(states[0]["small_pos"], scene_fn().small_pos)  # they moved
    for (dev, mode), other in zip(runs[1:], states[1:], strict=True):
        for k in states[0]:
            assert states[0][k].tobytes() == other[k].tobytes(), (dev.name, mode, k)


def test_copy_mode_inserts_the_seed_transfers(device):
    sim = Simulation(load_scene("pile"), cpu_workers=2, device=device, mode="copy")
    plan = sim.data.policy.plan(sim.graph, sim.data)
    moved = {(s.kind, s.handle) for s in plan.inserted}
    # small-disc state (the positions' low parts too, float32) and grid down for the CPU
    # side, the merged force and the permutation up for the integration, and the contact
    # depths down for the guard
    assert moved == {
        ("d2h", "pos_s"),
        ("d2h", "pos_s_lo"),
        ("d2h", "vel_s"),
        ("d2h", "cell_start"),
        ("d2h", "sorted_idx"),
        ("h2d", "force_ls"),
        ("h2d", "perm"),
        ("d2h", "nearest_min"),
        ("d2h", "nearest_disc"),
    }


def test_no_shear_compiles_no_shear_term():
    """Programs are cached per (precision, shear, compensated): on a fresh context, a
    scene without shear builds the kernels without -DWITH_SHEAR, one with shear builds
    the other."""
    from kernels.opencl import build_options
    from taskgraph import open_device

    assert "-DWITH_SHEAR" not in build_options("float", shear=False)
    assert "-DWITH_SHEAR" in build_options("float", shear=True)
    fresh = open_device(pocl_threads=None)
    Simulation(dense_scene(), cpu_workers=1, device=fresh)  # shear = 0
    plain, sheared = ("hetsim", "float", False, True), ("hetsim", "float", True, True)
    assert {k for k in fresh.programs if k[0] == "hetsim"} == {plain}
    Simulation(gas_scene(shear=0.01), cpu_workers=1, device=fresh)
    assert {plain, sheared} <= set(fresh.programs)


def test_each_step_leaves_the_block_grid_counts_zero_for_the_next_build(device, monkeypatch):
    """The "blocks" build (a GPU's) counts up from zero: each step leaves the counts zero.
    The "chunks" build (a CPU device's) zeroes its rows itself and keeps no cell counts."""
    from sim_tasks.model import simulation

    monkeypatch.setattr(simulation.cl_kernels, "shape_for", lambda dev: "chunks")
    assert "cell_count" not in Simulation(load_scene("pile"), cpu_workers=1, device=device).data
    monkeypatch.setattr(simulation.cl_kernels, "shape_for", lambda dev: "blocks")
    sim = Simulation(load_scene("pile"), cpu_workers=1, device=device)
    sim.run(3)
    assert sim.data.read("cell_count").any() == 0
    assert sim.data.read("cell_start")[-1] == sim.scene.n_small  # the grid was built


def test_both_kernel_shapes_give_the_same_paper_state(device, monkeypatch):
    """The grid build and the guard's reduction by serial chunks (CPU devices) and by
    atomics and work-groups in local memory (GPUs): the same state, bit for bit, after
    5 steps."""
    from sim_tasks.model import simulation

    states = []
    for shape in ("chunks", "blocks"):
        monkeypatch.setattr(simulation.cl_kernels, "shape_for", lambda dev, s=shape: s)
        sim = Simulation(load_scene("paper"), cpu_workers=2, device=device)
        assert sim.shape == shape
        sim.run(5)
        states.append({**sim.state(), "nearest_min": sim.data.read("nearest_min").copy()})
    for k in states[0]:
        assert states[0][k].tobytes() == states[1][k].tobytes(), k


def test_float64_on_a_device_without_fp64_is_one_clear_error(device, monkeypatch):
    from sim_tasks.model.scene import SceneError
    from sim_tasks.studies.sweep import run_sweep
    from taskgraph import Device, DeviceError

    monkeypatch.setattr(Device, "fp64", property(lambda self: False))
    scene = load_scene("binary").with_(precision="float64")
    with pytest.raises(SceneError, match=r"needs cl_khr_fp64, which .* lacks: use float32"):
        Simulation(scene, cpu_workers=1, device=device)
    Simulation(load_scene("binary"), cpu_workers=1, device=device)  # float32 still runs
    with pytest.raises(DeviceError, match="float64 reference, and .* lacks cl_khr_fp64"):
        run_sweep(load_scene("binary"), device=device, log=lambda _: None)
