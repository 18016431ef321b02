import threading

import pytest

from profiles import Recorder
from taskgraph import DataStore, RunInfo, SpanKind, TaskGraph, ThreadedExecutor

pytestmark = pytest.mark.timeout(60)


def test_recorder_buffers_per_lane_and_merges_sorted():
    rec = Recorder(meta={"scene": "x"})
    rec.on_run_start(RunInfo("g", ("a", "b"), "threaded", {"device": "d"}))
    rec.on_span(1, 0, "t1", SpanKind.CPU, 50, 60)
    rec.on_span(0, 0, "t0", SpanKind.DISPATCH, 10, 20, "k")
    rec.on_step_end(0, 0, 70)
    tl = rec.timeline()
    assert [e.task for e in tl.events] == ["t0", "t1"]
    assert tl.events[0].kind == "dispatch" and tl.events[0].detail == "k"
    assert tl.meta == {"scene": "x", "device": "d"}
    assert tl.steps == [(0, 0, 70)]


def test_spans_are_recorded_by_the_thread_that_did_the_work():
    """Each lane's buffer only ever receives spans from one thread."""
    owners: dict[int, set[str]] = {}

    class Spy(Recorder):
        def on_span(self, lane, *args):
            owners.setdefault(lane, set()).add(threading.current_thread().name)
            super().on_span(lane, *args)

    g = TaskGraph("spy")
    for i in range(8):
        g.add_task(f"t{i}", lambda ctx: sum(range(2000)), "cpu", writes=[f"o{i}"])
    spy = Spy()
    ThreadedExecutor(3, observer=spy).run(g, DataStore(), steps=5)
    for lane, threads in owners.items():
        assert len(threads) == 1, (lane, threads)
        if lane > 0:
            assert threads == {spy.lanes[lane]}


def test_a_resumed_run_appends_and_other_lanes_are_refused():
    g = TaskGraph("r")
    g.add_task("a", lambda ctx: None, "cpu", writes=["a"])
    rec = Recorder()
    ThreadedExecutor(1, observer=rec).run(g, DataStore(), steps=2)
    ThreadedExecutor(1, observer=rec).run(g, DataStore(), steps=2, first_step=2)
    assert [s for s, _, _ in rec.timeline().steps] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="needs a recorder of its own"):
        ThreadedExecutor(2, observer=rec).run(g, DataStore(), steps=1)


def test_device_spans_are_moved_by_the_drift_between_the_two_clock_calibrations():
    """Spans were put on the host clock with the offset calibrated at the run's start;
    the one at its end differs by 1 us, and a span half way through moves by half."""
    start = {"offset_ns": 5000, "uncertainty_ns": 300, "host_ns": 1_000_000}
    end = {"offset_ns": 6000, "uncertainty_ns": 700, "host_ns": 3_000_000}
    rec = Recorder()
    roles = {"gpu-control": "control", "opencl-queue": "queue"}
    meta = {"clock": start, "lane_roles": roles}
    rec.on_run_start(RunInfo("g", ("gpu-control", "opencl-queue"), "threaded", meta))
    rec.on_span(1, 0, "k", SpanKind.GPU_KERNEL, 2_000_000, 2_100_000)
    rec.on_span(0, 0, "k", SpanKind.DISPATCH, 2_000_000, 2_100_000)
    rec.on_clock(end)
    tl = rec.timeline()
    kernel = next(e for e in tl.events if e.kind == "gpu_kernel")
    dispatch = next(e for e in tl.events if e.kind == "dispatch")
    assert (kernel.start_ns, kernel.end_ns) == (2_000_500, 2_100_550)
    assert (dispatch.start_ns, dispatch.end_ns) == (2_000_000, 2_100_000)  # host clock
    clock = tl.meta["clock"]
    assert clock["drift_ns"] == 1000 and clock["residual_ns"] == 700
    assert abs(clock["drift_ppm"] - 500.0) < 1e-9
