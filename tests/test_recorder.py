import threading

import numpy as np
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
    data = DataStore({f"o{i}": np.zeros(1) for i in range(8)})
    ThreadedExecutor(3, observer=spy).run(g, data, steps=5)
    for lane, threads in owners.items():
        assert len(threads) == 1, (lane, threads)
        if lane > 0:
            assert threads == {spy.lanes[lane]}


def test_a_resumed_run_appends_and_other_lanes_are_refused():
    g = TaskGraph("r")
    g.add_task("a", lambda ctx: None, "cpu", writes=["a"])
    rec = Recorder()
    data = DataStore({"a": np.zeros(1)})
    ThreadedExecutor(1, observer=rec).run(g, data, steps=2)
    ThreadedExecutor(1, observer=rec).run(g, data, steps=2, first_step=2)
    assert [s for s, _, _ in rec.timeline().steps] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="needs a recorder of its own"):
        ThreadedExecutor(2, observer=rec).run(g, data, steps=1)
