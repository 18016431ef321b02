import math
import threading
from dataclasses import replace

import numpy as np
import pytest

from profiles import (
    Recorder,
    RunDescription,
    Timeline,
    overlap_fraction,
    step_summary,
    task_stats,
    unrecorded_ms,
    utilisation,
    whole_run,
)
from profiles.aggregate import LOG_RATIO
from taskgraph import (
    AfterStep,
    DataStore,
    RunInfo,
    SpanKind,
    TaskFailed,
    TaskGraph,
    ThreadedExecutor,
)

pytestmark = pytest.mark.timeout(120)


def store_for(graph: TaskGraph) -> DataStore:
    """A store holding one small array for every handle the graph's tasks name."""
    return DataStore({name: np.zeros(1) for name in graph.handles()})


#: The aggregates' stated accuracy: half a log bin of relative width 1 %.
REL = math.sqrt(LOG_RATIO) - 1 + 1e-12


def test_recorder_buffers_per_lane_and_merges_sorted():
    rec = Recorder(meta={"scene": "x"})
    rec.on_run_start(RunInfo("g", ("a", "b"), "threaded", {"device": "d"}))
    rec.on_span(1, 0, "t1", SpanKind.CPU, 50, 60)
    rec.on_span(0, 0, "t0", SpanKind.DISPATCH, 10, 20, "k")
    rec.on_step_end(0, 0, 70)
    tl = rec.timeline()
    assert [e.task for e in tl.events] == ["t0", "t1"]
    assert tl.events[0].kind == "dispatch" and tl.events[0].detail == "k"
    assert tl.run == RunDescription(scene="x", device="d")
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
    ThreadedExecutor(3, observer=spy).run(g, store_for(g), steps=5)
    for lane, threads in owners.items():
        assert len(threads) == 1, (lane, threads)
        if lane > 0:
            assert threads == {spy.lanes[lane]}


def test_a_resumed_run_appends_and_other_lanes_are_refused():
    g = TaskGraph("r")
    g.add_task("a", lambda ctx: None, "cpu", writes=["a"])
    rec = Recorder()
    data = store_for(g)
    ThreadedExecutor(1, observer=rec).run(g, data, steps=2)
    ThreadedExecutor(1, observer=rec).run(g, data, steps=2, first_step=2)
    assert [s for s, _, _ in rec.timeline().steps] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="needs a recorder of its own"):
        ThreadedExecutor(2, observer=rec).run(g, data, steps=1)


# -- bounded memory: a window of full events, every step in the aggregates -----------------
def cpu_graph(tasks: int = 3) -> TaskGraph:
    g = TaskGraph("bounded")
    for i in range(tasks):
        g.add_task(f"t{i}", lambda ctx: sum(range(500)), "cpu", writes=[f"o{i}"])
    return g


def record(steps: int, workers: int = 2, tasks: int = 3, **window) -> tuple[Recorder, list[int]]:
    """Run ``steps`` steps; return the recorder and, after each step, how many step
    bounds the executor held and how many spans waited in the recorder's buffers."""
    rec = Recorder(**window)
    held: list[int] = []

    def after(step):
        held.append(len(ex._step_bounds) + sum(len(b) for b in rec._buffers))

    ex = ThreadedExecutor(workers, observer=[rec, AfterStep(after)])
    graph = cpu_graph(tasks)
    ex.run(graph, store_for(graph), steps=steps)
    return rec, held


@pytest.mark.slow
def test_kept_events_and_held_state_do_not_grow_with_the_run():
    sizes = {}
    for steps in (150, 600):
        rec, held = record(steps, workers=3, tasks=1, keep_first=4, keep_last=10)
        tl = rec.timeline()
        assert tl.trimmed and tl.aggregates["steps"] == steps
        assert [s for s, _, _ in tl.steps] == [*range(4), *range(steps - 10, steps)]
        assert {e.step for e in tl.events} <= {s for s, _, _ in tl.steps}
        # One CPU task for three workers: two of them idle through most steps. How many
        # step bounds the executor holds then depends on when the OS runs the idle ones
        # (a few, more on a loaded machine), not on the run's length: see the next test
        # for the bound where every worker works every step.
        sizes[steps] = (len(tl.events), len(rec._first) + len(rec._last), len(rec._open))
    assert sizes[150][1:] == sizes[600][1:] == (14, 0)
    assert abs(sizes[150][0] - sizes[600][0]) <= 4  # the same spans a step, give or take


@pytest.mark.timeout(60)
def test_step_bounds_are_forgotten_once_every_worker_reported_them():
    """Three tasks that must meet at a barrier, on three workers: every worker works in
    every step, whatever the load, so the executor holds the bounds of the step in
    flight and the one before at most (before, it held one per step: 600 here)."""
    meet = threading.Barrier(3, timeout=30)
    g = TaskGraph("meeting")
    for i in range(3):
        g.add_task(f"t{i}", lambda ctx: meet.wait(), "cpu", writes=[f"o{i}"])
    rec = Recorder(keep_first=2, keep_last=5)
    held: list[int] = []
    ex = ThreadedExecutor(3, observer=[rec, AfterStep(lambda s: held.append(len(ex._step_bounds)))])
    ex.run(g, store_for(g), steps=600)
    assert len(held) == 600 and max(held) <= 2, max(held)


def test_every_worker_lane_is_covered_in_every_step():
    rec, _ = record(80, workers=3, tasks=1, keep_last=None)
    tl = rec.timeline()
    assert not tl.trimmed
    for lane, gap in unrecorded_ms(tl, 1).items():
        if lane.startswith("cpu-worker"):
            assert gap == pytest.approx(0.0, abs=1e-9), lane
    per_step = {(e.lane, e.step) for e in tl.events}
    workers = [i for i, name in enumerate(tl.lanes) if name.startswith("cpu-worker")]
    assert all((w, s) in per_step for w in workers for s, _, _ in tl.steps)


def test_window_arguments_are_checked():
    with pytest.raises(
        ValueError, match="keep_last must be a non-negative integer or None, got -1"
    ):
        Recorder(keep_last=-1)
    with pytest.raises(ValueError, match="keep_first must be a non-negative integer, got 2.5"):
        Recorder(keep_first=2.5)


def test_late_idle_spans_join_their_kept_step_and_the_sums():
    rec = Recorder(keep_first=1, keep_last=1)
    rec.on_run_start(RunInfo("g", ("a", "b"), "threaded"))
    rec.on_span(1, 0, "t", SpanKind.CPU, 0, 40)
    rec.on_step_end(0, 0, 100)
    rec.on_span(1, 0, "", SpanKind.IDLE, 40, 100, "step end")  # reported during step 1
    for step in (1, 2):
        rec.on_span(1, step, "t", SpanKind.CPU, 100 * step, 100 * step + 40)
        rec.on_step_end(step, 100 * step, 100 * step + 100)
    rec.on_span(1, 1, "", SpanKind.IDLE, 140, 200, "step end")  # step 1 is no longer kept
    tl = rec.timeline()
    assert [s for s, _, _ in tl.steps] == [0, 2]
    assert [(e.step, e.kind) for e in tl.events] == [(0, "cpu"), (0, "idle"), (2, "cpu")]
    assert tl.events[1].kind == "idle" and type(tl.events[1].kind) is str
    idle = whole_run(tl).idle_by_cause()["b"]
    assert idle == {"step end": pytest.approx(120 * 1e-6 / 3)}


def test_a_failed_run_keeps_the_events_of_its_unfinished_step():
    g = TaskGraph("fails")

    def task(ctx):
        if ctx.step == 3:
            raise RuntimeError("boom")

    g.add_task("t", task, "cpu", writes=["x"])
    rec = Recorder(keep_first=1, keep_last=1)
    with pytest.raises(TaskFailed):
        ThreadedExecutor(1, observer=rec).run(g, store_for(g), steps=6)
    tl = rec.timeline()
    assert [s for s, _, _ in tl.steps] == [0, 2] and tl.aggregates["steps"] == 3
    assert 3 in {e.step for e in tl.events} and "boom" in tl.error


# -- statistics of the whole run ---------------------------------------------------------
def pile_run(steps: int, **window) -> Timeline:
    from sim_tasks.model.scene import load_scene
    from sim_tasks.model.simulation import Simulation

    rec = Recorder(**window)
    Simulation(load_scene("pile"), cpu_workers=2).run(steps, observer=rec)
    return rec.timeline()


def close(a: float, b: float) -> bool:
    return a == pytest.approx(b, rel=REL, abs=1e-9)


@pytest.mark.slow
def test_aggregates_equal_the_exact_statistics_when_every_step_is_kept():
    tl = pile_run(120, keep_last=None)
    assert not tl.trimmed
    exact = step_summary(tl, 1)
    agg = whole_run(tl, 1)
    assert agg.steps == exact["steps_measured"] == 119
    assert all(close(agg.step_ms()[k], v) for k, v in exact["step_ms"].items())
    assert agg.phases_ms().keys() == exact["phases_ms"].keys()
    assert all(close(agg.phases_ms()[t], v) for t, v in exact["phases_ms"].items())
    stats = task_stats(tl, 1)
    assert agg.task_stats().keys() == stats.keys()
    for task, s in agg.task_stats().items():
        assert s["steps"] == stats[task]["steps"] and s["lanes"] == stats[task]["lanes"]
        assert close(s["median_ms"], stats[task]["median_ms"])
        assert close(s["p90_ms"], stats[task]["p90_ms"])
    assert agg.utilisation() == pytest.approx(utilisation(tl, 1))
    assert agg.unrecorded_ms() == pytest.approx(unrecorded_ms(tl, 1))
    assert abs(agg.overlap_fraction() - overlap_fraction(tl, 1)) <= 5e-4 + 1e-12
    assert agg.late_work == 0


# -- streaming ---------------------------------------------------------------------------
@pytest.mark.slow
def test_a_stream_reads_back_as_every_event_and_matches_a_trimmed_summary(tmp_path):
    path = tmp_path / "events.jsonl"
    tl = pile_run(150, keep_first=3, keep_last=10, stream=path)
    back = Timeline.load(path)
    assert tl.trimmed and not back.trimmed
    assert [s for s, _, _ in back.steps] == list(range(150))
    kept = {s for s, _, _ in tl.steps}
    streamed = [e for e in back.events if e.step in kept]
    # The stream holds device spans as converted at the run's start; the timeline moves
    # them by the clock drift measured at its end (a few ns here), nothing else.
    drift = abs((tl.clock or {}).get("drift_ns", 0))
    assert len(streamed) == len(tl.events)
    for a, b in zip(streamed, tl.events, strict=True):
        assert replace(a, start_ns=0, end_ns=0) == replace(b, start_ns=0, end_ns=0)
        assert abs(a.start_ns - b.start_ns) <= drift and abs(a.end_ns - b.end_ns) <= drift
    assert back.aggregates == tl.aggregates

    # the stream knows the start calibration, not the drift measured at the end
    assert back.run == tl.run and back.clock is None
    trimmed, exact = step_summary(tl, 1), step_summary(back, 1)
    assert trimmed["steps_measured"] == exact["steps_measured"] == 149
    assert all(close(trimmed["step_ms"][k], v) for k, v in exact["step_ms"].items())
    assert all(close(trimmed["phases_ms"][t], v) for t, v in exact["phases_ms"].items())
    window = Timeline.load(path, steps=(140, 149))
    assert [s for s, _, _ in window.steps] == list(range(140, 150))
    assert window.events == [e for e in back.events if e.step >= 140]


def test_a_stream_is_flushed_each_step_and_a_cut_last_line_is_left_out(tmp_path):
    path = tmp_path / "s.jsonl"
    rec = Recorder(stream=path)
    rec.on_run_start(RunInfo("g", ("a",), "serial"))
    rec.on_span(0, 0, "t,1", SpanKind.CPU, 1, 2, 'say "hi"')
    rec.on_step_end(0, 0, 3)
    mid_run = Timeline.load(path)  # the writer has not ended: what it flushed reads back
    assert mid_run.steps == [(0, 0, 3)] and mid_run.events[0].detail == 'say "hi"'
    rec.on_run_end(None)
    with open(path, "a") as fh:
        fh.write('[1,0,"t","cpu",5')  # a writer killed mid-line
    assert Timeline.load(path).events == mid_run.events
    with open(path, "a") as fh:
        fh.write("\n")
    with pytest.raises(ValueError, match="line 5 is not JSON"):
        Timeline.load(path)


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
    clock = tl.clock
    assert clock is not None and tl.run.clock == start
    assert clock["drift_ns"] == 1000 and clock["residual_ns"] == 700
    assert abs(clock["drift_ppm"] - 500.0) < 1e-9


def test_the_run_description_takes_each_fact_once_and_refuses_a_wrong_type():
    rec = Recorder(meta={"precision": "float32"})
    facts = {"scene": "s", "dt": 1e-5, "cpu_workers": 2, "particles": {"small": 3, "large": 1}}
    rec.on_run_start(RunInfo("g", ("a",), "threaded", facts))
    run = rec.timeline().run
    assert (run.scene, run.dt_s, run.cpu_workers, run.precision) == ("s", 1e-5, 2, "float32")
    assert run.particles is not None and run.particles.small == 3 and run.extra == {}
    bad = Recorder()
    with pytest.raises(ValueError, match="run description: cpu_workers is 'two'"):
        bad.on_run_start(RunInfo("g", ("a",), "threaded", {"cpu_workers": "two"}))
