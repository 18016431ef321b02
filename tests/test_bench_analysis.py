"""Where a recorded step's time went (``sim_tasks.bench.analysis``), on a hand-made step."""

import pytest

from profiles import Timeline
from profiles.run import RunDescription
from profiles.timeline import Event
from sim_tasks.bench.analysis import analyse_timeline


def test_analyse_timeline_on_a_hand_made_step():
    """One 1000 ns step: the device runs two kernels of one task (100-300, 310-500) and a
    map (600-610); a worker computes 400-700; the control thread dispatches 0-80
    (kernels) and 550-590 (the map), waits 80-450 and idles 600-1000; the rest of its time
    (450-550, 590-600) is unrecorded bookkeeping."""
    lanes = ["gpu-control", "cpu-worker-0", "opencl-queue"]
    ev = [
        Event(0, 0, "k", "dispatch", 0, 80),
        Event(0, 0, "k", "wait", 80, 450),
        Event(0, 0, "map:x", "dispatch", 550, 590),
        Event(0, 0, "next", "idle", 600, 1000),
        Event(0, 2, "k", "gpu_kernel", 100, 300, "a"),
        Event(0, 2, "k", "gpu_kernel", 310, 500, "b"),
        Event(0, 2, "map:x", "map", 600, 610),
        Event(0, 1, "c", "cpu", 400, 700),
    ]
    tl = Timeline(
        lanes,
        ev,
        steps=[(0, 0, 1000)],
        run=RunDescription.from_meta({"inserted": [["map:x", "map", "x", "c"]]}),
    )
    a = analyse_timeline(tl, 0)
    assert a["kernels"] == [2] and a["maps"] == [1] and a["copies"] == [0]
    assert a["enqueue_kernels_ms"] == [pytest.approx(80e-6)]
    assert a["enqueue_sync_ms"] == [pytest.approx(40e-6)]
    assert a["launch_gap_ms"] == [pytest.approx(10e-6)]
    # device busy: 100-300, 310-500, 600-610 = 400 ns
    assert a["device_busy_fraction"] == [pytest.approx(0.4)]
    # control overhead 0-80, 450-600 (bookkeeping 450-550 and 590-600, dispatch 550-590)
    # outside the device's spans: 0-80 and 500-600 -> 180 ns
    assert a["sched_fraction"] == [pytest.approx(0.18)]
    # nothing computes: 0-100, 300-310, 700-1000 -> 410 ns
    assert a["nonwork_fraction"] == [pytest.approx(0.41)]
    assert a["nonwork_dispatch_kernels_ms"] == [pytest.approx(80e-6)]
    assert a["nonwork_idle_ms"] == [pytest.approx(300e-6)]
