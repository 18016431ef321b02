"""``sim_tasks.studies.placement``: the calibration's fitted costs without outlying steps, and
``hetsim place`` calibrating on the device and workers ``hetsim run`` runs with."""

import numpy as np
import pytest
from test_placement import CLEAN_US

from profiles.costmodel import QUANTILES, FittedCosts, TaskCost
from sim_tasks.studies.placement import without_outliers

pytestmark = pytest.mark.timeout(60)


def quantiles(values):
    return [float(v) for v in np.percentile(values, QUANTILES)]


def fitted(work_us, dispatch_us=None):
    tasks = {
        "k": TaskCost(
            kind="kernel",
            work_us=quantiles(work_us),
            dispatch_us=quantiles(dispatch_us) if dispatch_us else None,
            commands=[["k", "gpu_kernel", float(np.median(work_us))]],
            steps=len(work_us),
            work_by_step_us=list(work_us),
            dispatch_by_step_us=list(dispatch_us or []),
        ),
        "short": TaskCost(
            kind="cpu", work_us=quantiles([5.0, 900.0]), steps=2, work_by_step_us=[5.0, 900.0]
        ),
    }
    return FittedCosts(tasks=tasks, step_numbers=list(range(1, len(work_us) + 1)))


def test_an_outlying_step_moves_neither_the_work_the_commands_nor_the_dispatch():
    disturbed = [*CLEAN_US[:3], 2500.0, *CLEAN_US[3:]]
    dispatch = [20.0, 21.0, 19.0, 400.0, 20.5, 20.0, 19.5, 21.0, 20.0]
    raw = fitted(disturbed, dispatch)
    robust = without_outliers(raw)
    task = robust.tasks["k"]
    assert task.median_us == pytest.approx(float(np.median(CLEAN_US)))
    assert raw.tasks["k"].median_us != task.median_us  # the plain fit moved
    assert task.work_by_step_us[3] is None and task.work_by_step_us[:3] == CLEAN_US[:3]
    assert task.commands[0][2] == pytest.approx(task.median_us)
    assert task.dispatch_by_step_us[3] is None
    assert task.dispatch_us[QUANTILES.index(100)] == 21.0
    # the replay reads the robust figures, in every variability
    assert robust.commands("k", "kernel", 0)[0][2] == pytest.approx(task.median_us * 1e-6)
    steps = robust.with_variability("steps", 0)
    drawn = [steps.commands("k", "kernel", s)[0][2] * 1e6 for s in range(40)]
    assert max(drawn) <= max(CLEAN_US) + 1e-9
    # a task measured in 2 steps is kept as fitted
    assert robust.tasks["short"] == raw.tasks["short"]


def test_undisturbed_costs_are_kept_as_fitted():
    raw = fitted(CLEAN_US, [20.0, 21.0, 19.0, 20.5, 20.0, 19.5, 21.0, 20.0])
    assert without_outliers(raw) == raw


def test_a_disturbed_steps_overheads_take_the_others_median():
    """A wake-up latency 20 times the others in one step is replaced by the others'
    median; a field no step disturbs, and a field only some steps have, stay as fitted."""
    raw = fitted(CLEAN_US)
    latency = [30e-6, 31e-6, 29e-6, 600e-6, 30.5e-6, 30e-6, 29.5e-6, 31e-6]
    raw = FittedCosts(
        tasks=raw.tasks,
        step_numbers=raw.step_numbers,
        overheads_by_step=[
            {"wake_s": w, "loop_s": 5e-6 + i * 1e-7, **({"late_s": 1e-6} if i < 2 else {})}
            for i, w in enumerate(latency)
        ],
    )
    steady = without_outliers(raw).overheads_by_step
    others = [w for i, w in enumerate(latency) if i != 3]
    assert steady[3]["wake_s"] == pytest.approx(float(np.median(others)))
    assert [o["wake_s"] for i, o in enumerate(steady) if i != 3] == others
    assert [o["loop_s"] for o in steady] == [o["loop_s"] for o in raw.overheads_by_step]
    assert [o.get("late_s") for o in steady] == [o.get("late_s") for o in raw.overheads_by_step]
    assert raw.overheads_by_step[3]["wake_s"] == 600e-6  # the fitted costs are not changed


def test_calibration_rounds_share_the_steps_and_run_the_warm_up_first():
    from sim_tasks.studies.placement import round_steps

    assert round_steps(25, 3) == [9, 8, 8]
    assert round_steps(4, 3) == [2, 1, 1]
    assert round_steps(2, 3) == [2] and round_steps(1, 3) == [1]
    assert sum(round_steps(26, 4)) == 26
    with pytest.raises(ValueError, match="1 step and 1 round or more, got steps=0, rounds=3"):
        round_steps(0, 3)


@pytest.mark.timeout(300)
def test_hetsim_place_calibrates_as_hetsim_run_runs(monkeypatch, tmp_path):
    import sim_tasks.studies.placement as placement
    from sim_tasks.app.cli import main
    from taskgraph import default_cpu_workers

    seen = {}
    real_open, real_calibrate = placement.open_run_device, placement.calibrate_scene

    def open_device(pocl_threads=None, device_name=None):
        seen["open"] = (pocl_threads, device_name)
        seen["device"] = real_open(None, device_name)  # the cap in force: no warning
        return seen["device"]

    def calibrate(scene, mode, workers, **options):
        seen["calibrated"] = (workers, options.get("device"))
        return real_calibrate(scene, mode, workers, **options)

    monkeypatch.setattr(placement, "open_run_device", open_device)
    monkeypatch.setattr(placement, "calibrate_scene", calibrate)
    args = ["place", "--scene", "pile", "--no-measure", "--pocl-threads", "2"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    assert seen["open"] == (2, None)
    # the run's default workers, on the device the run opens
    assert seen["calibrated"] == (default_cpu_workers(), seen["device"])
    assert (tmp_path / "placement.json").exists()
