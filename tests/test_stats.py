import math

import numpy as np
import pytest

from profiles import (
    Event,
    Timeline,
    critical_path,
    default_skip_steps,
    idle_by_cause,
    median_step,
    overlap_fraction,
    percentiles,
    step_summary,
    task_durations_ms,
    task_stats,
    unrecorded_ms,
    utilisation,
    warmup_steps,
    whole_run,
)
from profiles.run import RunDescription

pytestmark = pytest.mark.timeout(120)


def test_percentiles_and_empty():
    p = percentiles(range(101))
    assert p == {"p10": 10.0, "median": 50.0, "p90": 90.0}
    assert math.isnan(percentiles([])["median"])


def test_percentile_and_median_match_numpy_and_are_nan_when_empty():
    from profiles.stats import median, percentile

    values = [3.0, 1.0, 4.0, 1.5, 9.0, 2.6]
    assert percentile(values, 25) == float(np.percentile(values, 25))
    assert percentile(values, 10) == percentiles(values)["p10"]
    assert median(values) == (2.6 + 3.0) / 2  # the mean of the middle two
    assert median([5.0, 1.0, 2.0]) == 2.0
    assert math.isnan(percentile([], 25)) and math.isnan(median([]))


def test_step_summary_counts_work_not_waiting():
    ms = 1_000_000
    tl = Timeline(
        lanes=["gpu-control", "cpu-worker-0", "opencl-queue"],
        events=[
            Event(0, 0, "k", "dispatch", 0, 1 * ms),
            Event(0, 2, "k", "gpu_kernel", 1 * ms, 3 * ms),
            Event(0, 2, "k", "gpu_kernel", 3 * ms, 4 * ms),
            Event(0, 0, "k", "wait", 1 * ms, 4 * ms),
            Event(0, 1, "c", "cpu", 0, 2 * ms),
            Event(1, 1, "c", "cpu", 5 * ms, 9 * ms),
        ],
        steps=[(0, 0, 4 * ms), (1, 5 * ms, 11 * ms)],
    )
    assert task_durations_ms(tl) == {"k": [3.0], "c": [2.0, 4.0]}
    s = step_summary(tl)
    assert s["phases_ms"] == {"k": 3.0, "c": 3.0}
    assert s["step_ms"]["median"] == pytest.approx(5.0)
    assert step_summary(tl, skip_steps=1)["phases_ms"] == {"c": 4.0}


# -- lane and task statistics on a hand-built run with known answers ---------------------
MS = 1_000_000
ORIGIN_NS = 10**12  # a host clock far from zero: every time must be taken relative
LANES = ["gpu-control", "cpu-worker-0", "cpu-worker-1", "opencl-queue"]
EDGES = [["a", "b"], ["a", "c"], ["b", "d"], ["c", "d"]]
TASKS = {"a": "gpu", "b": "cpu", "c": "cpu", "d": "gpu", "x": "cpu"}


def diamond_step(step: int, with_x: bool, device_times: bool = True):
    """Spans ``(lane, task, kind, start_ms, end_ms, detail)`` of one 10 ms step of the
    graph a(gpu) -> b, c (cpu) -> d(gpu), with an independent CPU task x on worker 1 when
    ``with_x``. b lasts 1 + 0.5 * step ms; d's copy overlaps the end of its kernel."""
    b_end = 4.5 + 1 + 0.5 * step
    spans = [
        ("gpu-control", "a", "dispatch", 0, 1, ""),
        ("gpu-control", "a", "wait", 1, 4, ""),
        ("gpu-control", "d", "idle", 4, 7, "c"),
        ("gpu-control", "d", "dispatch", 7, 8, ""),
        ("gpu-control", "d", "wait", 8, 10, ""),
        ("cpu-worker-0", "b", "idle", 0, 4.5, "a"),
        ("cpu-worker-0", "b", "cpu", 4.5, b_end, ""),
        ("cpu-worker-1", "c", "cpu", 4.5, 7, ""),
    ]
    if device_times:
        spans += [
            ("opencl-queue", "a", "gpu_kernel", 1, 4, "a_kernel"),
            ("opencl-queue", "d", "gpu_kernel", 8, 9.5, "d_kernel"),
            ("opencl-queue", "d", "copy", 9.25, 10, "read back"),
        ]
    if with_x:
        spans += [
            ("cpu-worker-1", "x", "idle", 0, 1, ""),
            ("cpu-worker-1", "x", "cpu", 1, 3, ""),
            ("cpu-worker-1", "c", "idle", 3, 4.5, "a"),
        ]
    else:
        spans.append(("cpu-worker-1", "c", "idle", 0, 4.5, "a"))
    return spans


def diamond(steps=(True, False, True), device_times=True, edges=True) -> Timeline:
    """Steps of 10 ms back to back; ``steps[k]``: whether step k runs x."""
    events, bounds = [], []
    for k, with_x in enumerate(steps):
        t0 = ORIGIN_NS + k * 10 * MS
        bounds.append((k, t0, t0 + 10 * MS))
        for lane, task, kind, start, end, detail in diamond_step(k, with_x, device_times):
            events.append(
                Event(
                    k,
                    LANES.index(lane),
                    task,
                    kind,
                    t0 + int(start * MS),
                    t0 + int(end * MS),
                    detail,
                )
            )
    events.sort(key=lambda e: (e.start_ns, e.lane))
    meta = {"tasks": TASKS, "mode": "shared"}
    if edges:
        meta["edges"] = EDGES
    return Timeline(
        lanes=LANES,
        events=events,
        steps=bounds,
        graph="diamond",
        run=RunDescription.from_meta(meta),
    )


def test_utilisation_counts_work_kinds_and_overlapping_spans_once():
    u = utilisation(diamond())
    assert u["gpu-control"] == pytest.approx(2 / 10)  # dispatch counts, wait and idle not
    assert u["opencl-queue"] == pytest.approx(5 / 10)  # kernel d and its copy overlap
    assert u["cpu-worker-0"] == pytest.approx((1 + 1.5 + 2) / 30)
    assert u["cpu-worker-1"] == pytest.approx((4.5 + 2.5 + 4.5) / 30)
    assert utilisation(diamond(), skip_steps=1)["cpu-worker-0"] == pytest.approx(3.5 / 20)


def test_utilisation_clips_spans_to_their_step():
    tl = Timeline(
        lanes=["cpu-worker-0"],
        events=[Event(0, 0, "c", "cpu", -5 * MS, 5 * MS)],
        steps=[(0, 0, 10 * MS)],
    )
    assert utilisation(tl) == {"cpu-worker-0": pytest.approx(0.5)}


def test_idle_by_cause_is_mean_ms_per_step():
    idle = idle_by_cause(diamond())
    assert idle["gpu-control"] == pytest.approx({"wait:a": 3.0, "c": 3.0, "wait:d": 2.0})
    # a's kernel ends at 4 ms, the workers start at 4.5 ms: 0.5 ms of each idle is wake-up
    assert idle["cpu-worker-0"] == pytest.approx({"a": 4.0, "wake-up": 0.5})
    assert idle["cpu-worker-1"] == pytest.approx(
        {"a": (1 + 4 + 1) / 3, "wake-up": 0.5, "step start": 2 / 3}
    )
    assert idle["opencl-queue"] == {}
    assert list(idle["gpu-control"])[-1] == "wait:d"  # largest first
    assert idle_by_cause(diamond(), skip_steps=2)["cpu-worker-1"] == pytest.approx(
        {"a": 1.0, "wake-up": 0.5, "step start": 1.0}
    )


def late_wake_timeline() -> Timeline:
    """One 10 ms step with known wake-up latency: the wait on g returns 0.3 ms after g's
    last device command ended (at 3 ms), and worker 0 starts c 0.2 ms after b, which
    released it, ended on worker 1 (at 6 ms); worker 1's idle before b has no releaser."""
    rows = [
        ("gpu-control", "g", "dispatch", 0, 1, ""),
        ("gpu-control", "g", "wait", 1, 3.3, "g"),
        ("opencl-queue", "g", "gpu_kernel", 1, 2, "k1"),
        ("opencl-queue", "g", "copy", 2, 3, "read back"),
        ("cpu-worker-1", "b", "idle", 0, 3.5, "g"),
        ("cpu-worker-1", "b", "cpu", 3.5, 6, ""),
        ("cpu-worker-0", "c", "idle", 0, 6.2, "b"),
        ("cpu-worker-0", "c", "cpu", 6.2, 9, ""),
        ("gpu-control", "h", "idle", 3.3, 9.1, "c"),
        ("gpu-control", "h", "dispatch", 9.1, 9.5, ""),
    ]
    lanes = ["gpu-control", "cpu-worker-0", "cpu-worker-1", "opencl-queue"]
    events = [
        Event(0, lanes.index(lane), task, kind, int(a * MS), int(b * MS), detail)
        for lane, task, kind, a, b, detail in rows
    ]
    return Timeline(lanes=lanes, events=events, steps=[(0, 0, 10 * MS)])


def test_wake_up_latency_is_its_own_cause():
    idle = idle_by_cause(late_wake_timeline())
    assert idle["gpu-control"] == pytest.approx({"wait:g": 2.0, "c": 5.7, "wake-up": 0.4})
    assert idle["cpu-worker-0"] == pytest.approx({"b": 6.0, "wake-up": 0.2})
    assert idle["cpu-worker-1"] == pytest.approx({"g": 3.0, "wake-up": 0.5})


def test_wake_up_latency_of_the_aggregates_matches_the_events():
    from profiles.aggregate import RunAggregates

    tl = late_wake_timeline()
    agg = RunAggregates(tl.lanes, queue_lane=3)
    agg.fold(tl.steps, [tuple(vars(e).values()) for e in tl.events])
    exact = idle_by_cause(tl)
    assert agg.idle_by_cause() == {k: pytest.approx(v) for k, v in exact.items()}


def test_unrecorded_time_is_what_no_span_covers():
    gaps = unrecorded_ms(diamond())
    assert gaps["gpu-control"] == pytest.approx(0.0)
    assert gaps["cpu-worker-0"] == pytest.approx((4.5 + 4.0 + 3.5) / 3)  # after b
    assert gaps["opencl-queue"] == pytest.approx(1 + 4)  # before a and between a and d


def test_overlap_fraction_is_median_over_steps():
    # Steps 0 and 2: x (1..3 ms) runs while kernel a (1..4 ms) does: 2 ms of 10; step 1: 0.
    assert overlap_fraction(diamond()) == pytest.approx(0.2)
    assert overlap_fraction(diamond(), skip_steps=1) == pytest.approx(0.1)
    assert overlap_fraction(diamond((False, False))) == 0.0
    assert math.isnan(overlap_fraction(diamond(), skip_steps=9))


def test_overlap_fraction_counts_device_copies_but_not_host_ones():
    lanes = ["gpu-control", "cpu-worker-0", "opencl-queue"]
    tl = Timeline(
        lanes=lanes,
        events=[
            Event(0, 0, "g", "copy", 0, 4 * MS),  # the control thread's copy: not device
            Event(0, 1, "c", "cpu", 0, 6 * MS),
            Event(0, 2, "g", "copy", 5 * MS, 8 * MS),
        ],
        steps=[(0, 0, 10 * MS)],
    )
    assert overlap_fraction(tl) == pytest.approx(0.1)


def test_critical_path_follows_latest_predecessors_with_gaps():
    path = critical_path(diamond(), 0)
    assert [c["task"] for c in path] == ["a", "c", "d"]
    assert [c["lane"] for c in path] == ["opencl-queue", "cpu-worker-1", "opencl-queue"]
    assert [c["start_ms"] for c in path] == pytest.approx([1.0, 4.5, 8.0])
    assert [c["end_ms"] for c in path] == pytest.approx([4.0, 7.0, 10.0])  # d's copy included
    assert [c["gap_ms"] for c in path] == pytest.approx([1.0, 0.5, 1.0])


def test_critical_path_uses_dispatch_without_device_spans():
    path = critical_path(diamond(device_times=False), 1)
    assert [c["task"] for c in path] == ["a", "c", "d"]
    assert [c["start_ms"] for c in path] == pytest.approx([0.0, 4.5, 7.0])
    assert [c["gap_ms"] for c in path] == pytest.approx([0.0, 3.5, 0.0])
    assert path[0]["lane"] == "gpu-control"


def test_critical_path_needs_edges_and_a_completed_step():
    with pytest.raises(ValueError, match="no edges"):
        critical_path(diamond(edges=False), 0)
    with pytest.raises(ValueError, match="step 7"):
        critical_path(diamond(), 7)


def test_task_stats_medians_p90_and_lanes():
    stats = task_stats(diamond())
    assert stats["b"]["median_ms"] == pytest.approx(1.5)
    assert stats["b"]["p90_ms"] == pytest.approx(1.9)
    assert stats["b"]["lanes"] == ["cpu-worker-0"]
    assert stats["d"]["median_ms"] == pytest.approx(2.0)  # kernel and copy, union
    assert stats["d"]["lanes"] == ["opencl-queue"]
    assert stats["x"]["steps"] == 2
    assert set(stats) == {"a", "b", "c", "d", "x"}
    no_device = task_stats(diamond(device_times=False), skip_steps=1)
    assert no_device["a"] == {
        "median_ms": pytest.approx(1.0),
        "p90_ms": pytest.approx(1.0),
        "steps": 2,
        "lanes": ["gpu-control"],
    }


def test_warm_up_and_median_step():
    def steps_of(durations_ms):
        bounds, t = [], 0
        for k, d in enumerate(durations_ms):
            bounds.append((k + 5, t, t + int(d * MS)))
            t += int(d * MS)
        return Timeline(lanes=["serial"], steps=bounds)

    five = steps_of([100, 10, 12, 11, 30])  # steps 5..9; step 5 is warm-up
    assert default_skip_steps(five) == 6
    assert median_step(five) == 8  # 10, 11, 12, 30: the lower middle, 11 ms
    three = steps_of([100, 10, 12])  # more than 2: the first is warm-up (warmup_steps)
    assert default_skip_steps(three) == 6
    assert median_step(three) == 6
    two = steps_of([100, 10])  # too few to leave one out
    assert default_skip_steps(two) == 5
    assert median_step(two) == 6
    assert [warmup_steps(n) for n in range(5)] == [0, 0, 0, 1, 1]
    with pytest.raises(ValueError):
        median_step(Timeline(lanes=["serial"]))


# -- trimmed timelines: the summary of every step comes from the aggregates ---------------
def trimmed(steps: int = 60, keep_first: int = 3, keep_last: int = 5):
    """A recorded run of ``steps`` 10-ms steps (a CPU task of 1 + step % 4 ms) whose
    recorder kept its first ``keep_first`` and last ``keep_last`` steps."""
    from profiles import Recorder
    from taskgraph import RunInfo, SpanKind

    rec = Recorder(keep_first=keep_first, keep_last=keep_last)
    rec.on_run_start(RunInfo("g", ("gpu-control", "cpu-worker-0"), "threaded"))
    for s in range(steps):
        t0 = ORIGIN_NS + s * 10 * MS
        rec.on_span(1, s, "c", SpanKind.CPU, t0, t0 + (1 + s % 4) * MS)
        rec.on_step_end(s, t0, t0 + (10 + s % 3) * MS)
    return rec.timeline()


def test_step_summary_of_a_trimmed_timeline_covers_every_step():
    tl = trimmed()
    assert tl.trimmed and len(tl.steps) == 8
    s = step_summary(tl, skip_steps=1)
    assert s["steps_measured"] == 59
    steps_ms = [10 + k % 3 for k in range(1, 60)]
    work_ms = [1 + k % 4 for k in range(1, 60)]
    for key, q in (("p10", 10), ("median", 50), ("p90", 90)):
        assert s["step_ms"][key] == pytest.approx(np.percentile(steps_ms, q), rel=0.005)
    assert s["phases_ms"] == {"c": pytest.approx(np.median(work_ms), rel=0.005)}
    assert step_summary(tl, skip_steps=3)["steps_measured"] == 57


def test_whole_run_needs_the_left_out_steps_kept():
    tl = trimmed()
    with pytest.raises(ValueError, match=r"step 3 is not kept \(kept steps: 0-2, 55-59\)"):
        step_summary(tl, skip_steps=10)
    with pytest.raises(ValueError, match="no aggregates"):
        whole_run(Timeline(lanes=["a"]))
