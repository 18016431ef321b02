"""The host cores' efficiency once threads outnumber them: the sharing rule, the replay's
clock under it, and its fit from a recording (synthetic timelines with a known answer)."""

import pytest

from profiles import Recorder
from profiles.costmodel import FittedCosts, fit_costs
from profiles.costmodel.contention import fit_efficiency
from taskgraph import FixedCosts, Machine, MachineError, Overheads, ReplayExecutor
from taskgraph.replay import graph_from_description, sharing_rate

MS = 1e-3
US = 1e-6


def test_the_sharing_rate_loses_throughput_only_above_the_cores():
    assert sharing_rate(2, 2, 0.5) == 1.0  # the threads fit: no loss
    assert sharing_rate(3, 2) == pytest.approx(2 / 3)
    assert sharing_rate(3, 2, 0.75) == pytest.approx(0.5)
    assert sharing_rate(8, None, 0.5) == 1.0  # a core each


class AlternatingKernel(FixedCosts):
    """``k`` lasts 1 ms on even steps and 0.2 ms on odd ones (labels ``long``/``short``), so
    the 0.3 ms CPU task ``c`` beside it runs oversubscribed for all or part of itself."""

    def commands(self, task, kind, step):
        if task == "k":
            return [
                ("long", "gpu_kernel", 1 * MS)
                if step % 2 == 0
                else ("short", "gpu_kernel", 0.2 * MS)
            ]
        return super().commands(task, kind, step)


DESCRIPTION = {
    "name": "g",
    "tasks": [
        {"name": "k", "affinity": "gpu", "reads": [], "writes": ["x"], "after": []},
        {"name": "c", "affinity": "cpu", "reads": [], "writes": ["y"], "after": []},
    ],
    "handles": {},
}
CORES = {"host_cores": 2, "device_host_threads": 2}


def record(efficiency, steps=11, **machine):
    costs = AlternatingKernel(
        cpu={"c": 0.3 * MS},
        dispatch={"k": 10 * US},
        overheads=Overheads(worker_start_s=100 * US),
    )
    recorder = Recorder()
    graph = graph_from_description(DESCRIPTION)
    fields = {**CORES, **machine}
    executor = ReplayExecutor(
        Machine(cpu_workers=1, oversubscribed_efficiency=efficiency, **fields), costs, recorder
    )
    executor.run(graph, steps=steps, meta={"memory": "host", "graph": DESCRIPTION})
    return executor, recorder.timeline()


def test_the_clock_slows_every_busy_thread_by_the_efficiency_when_oversubscribed():
    ideal, _ = record(1.0, steps=1)
    half, tl = record(0.5, steps=1)
    # c (ready at 100 us) beside the 2-thread kernel: rate 2/3 ideally, 1/3 at 0.5
    assert ideal.step_times_s == [pytest.approx(1.16 * MS, abs=1e-12)]
    (c,) = [e for e in tl.events if e.kind == "cpu"]
    assert (c.end_ns - c.start_ns) * 1e-9 == pytest.approx(0.9 * MS, abs=1e-12)
    # the kernel did 1/3 * 900 us of work beside c, then runs alone: 10 + 1000 + 600 us
    assert half.step_times_s == [pytest.approx(1.61 * MS, abs=1e-12)]


@pytest.mark.parametrize("efficiency", [1.0, 0.8, 0.6])
def test_the_fit_recovers_the_efficiency_that_made_a_timeline(efficiency):
    _, tl = record(efficiency)
    fitted = fit_costs(tl, **CORES)
    assert fitted.efficiency == efficiency
    assert fitted.efficiency_fit["oversubscribed_spans"] > 0
    assert fitted.tasks["c"].median_us == pytest.approx(300, abs=1e-3)
    # every step's kernel work undone exactly: 1 ms on even steps, 0.2 ms on odd ones
    assert fitted.tasks["k"].work_by_step_us == pytest.approx([200, 1000] * 5, abs=1e-3)
    # the replay applies the efficiency the model carries
    assert ReplayExecutor(Machine(cpu_workers=1, **CORES), fitted).efficiency() == efficiency
    # and it survives JSON
    assert FittedCosts.from_dict(fitted.to_dict()).efficiency == efficiency


def test_a_recording_that_never_ran_oversubscribed_fits_ideal_sharing():
    _, tl = record(0.5, host_cores=4)  # 3 host threads at most on 4 cores: no loss to see
    fitted = fit_costs(tl, host_cores=4, device_host_threads=2)
    assert fitted.efficiency == 1.0
    assert fitted.efficiency_fit["oversubscribed_spans"] == 0
    assert fit_efficiency([([(0, 10, 3)], [("c", 0, 10, 1)])], None) == (
        None,
        {"spans": 0, "oversubscribed_spans": 0},
    )


def test_a_given_efficiency_is_used_as_given_and_the_machines_wins():
    _, tl = record(0.6)
    fitted = fit_costs(tl, efficiency=1.0, **CORES)
    assert fitted.efficiency == 1.0 and fitted.efficiency_fit == {"given": 1.0, "efficiency": 1.0}
    executor = ReplayExecutor(Machine(cpu_workers=1, oversubscribed_efficiency=0.7), fitted)
    assert executor.efficiency() == 0.7


@pytest.mark.parametrize("value", [0, 1.5, -0.2])
def test_a_bad_machine_efficiency_is_named(value):
    with pytest.raises(MachineError, match=rf"oversubscribed_efficiency.*{value}"):
        Machine.from_dict({"oversubscribed_efficiency": value}, where="machine file 'box.toml'")
