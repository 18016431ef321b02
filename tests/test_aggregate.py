import json
import math

import numpy as np
import pytest

from profiles import Event, Histogram, RunAggregates, Timeline
from profiles.aggregate import LOG_RATIO, SERIES_BLOCKS, HistogramSet, StepSeries
from profiles.stats import (
    idle_by_cause,
    overlap_fraction,
    step_summary,
    task_stats,
    unrecorded_ms,
    utilisation,
)

pytestmark = pytest.mark.timeout(60)

#: The stated accuracy: half a bin of relative width 1 %.
REL = math.sqrt(LOG_RATIO) - 1 + 1e-12


# -- histograms against exact percentiles ------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_log_histogram_quantiles_are_within_half_a_bin_of_exact(seed):
    rng = np.random.default_rng(seed)
    values = rng.lognormal(mean=13, sigma=1.5, size=5000).astype(np.int64) + 1
    hist = Histogram("log")
    hist.add(values[:3000])
    hist.add(values[3000:])
    for q in (0, 1, 10, 25, 50, 75, 90, 99, 100):
        exact = np.percentile(values, q)
        assert hist.quantile(q) == pytest.approx(exact, rel=REL), q
    assert hist.n == values.size and hist.total == int(values.sum())
    assert (hist.lo, hist.hi) == (values.min(), values.max())


def test_zero_is_exact_small_values_within_5_ns_and_empty_is_nan():
    hist = Histogram("log")
    hist.add([0, 0, 0, 3, 7])
    assert hist.quantile(50) == 0.0 and hist.quantile(0) == 0.0
    assert abs(hist.quantile(100) - 7) <= 5
    assert math.isnan(Histogram("log").quantile(50))
    one = Histogram("log")
    one.add(123_456)
    assert one.percentiles() == {"p10": 123_456, "median": 123_456, "p90": 123_456}


def test_linear_histogram_of_fractions():
    rng = np.random.default_rng(5)
    values = np.concatenate([np.zeros(300), rng.uniform(0, 1, 700), [1.0]])
    hist = Histogram("linear")
    hist.add(values)
    for q in (10, 30, 50, 90, 100):
        assert abs(hist.quantile(q) - np.percentile(values, q)) <= 5e-4 + 1e-12
    assert hist.quantile(20) == 0.0  # zeros have a bin of their own


def test_remove_takes_values_back_out_and_refuses_others():
    hist = Histogram("log")
    hist.add([1000, 2000, 3000])
    hist.remove([2000])
    assert hist.n == 2 and hist.total == 4000 and hist.quantile(50) == pytest.approx(2000, rel=REL)
    with pytest.raises(ValueError, match="not all added"):
        hist.remove([10**9])
    rows = HistogramSet()
    rows.add(np.array([0, 3, 3]), np.array([10, 500, 700]))
    rows.remove(np.array([3]), np.array([700]))
    assert rows.histogram(3).n == 1 and rows.histogram(3).total == 500
    with pytest.raises(ValueError, match="not all added"):
        rows.remove(np.array([0]), np.array([10**6]))


def test_histogram_json_round_trip():
    hist = Histogram("log")
    hist.add([0, 5, 10_000, 10_001, 2 * 10**9])
    back = Histogram.from_dict(json.loads(json.dumps(hist.to_dict())))
    assert (back.counts == hist.counts).all()
    assert (back.n, back.total, back.lo, back.hi) == (hist.n, hist.total, hist.lo, hist.hi)


# -- the step series -----------------------------------------------------------------------
def test_step_series_stays_bounded_and_keeps_sums_and_extremes():
    series = StepSeries(capacity=8)
    durations = [(i * 37) % 101 + 1 for i in range(1000)]
    for i, ns in enumerate(durations):
        series.add(100 + i, ns)
    rows = series.all_rows()
    assert len(rows) <= 8 and series.block == 128
    assert sum(r[1] for r in rows) == 1000 and sum(r[3] for r in rows) == sum(durations)
    assert rows[0][0] == 100 and min(r[2] for r in rows) == 1 and max(r[4] for r in rows) == 101
    assert StepSeries.from_dict(series.to_dict()).all_rows() == rows
    assert SERIES_BLOCKS % 2 == 0
    with pytest.raises(ValueError, match="even number"):
        StepSeries(capacity=3)


# -- run aggregates against the exact statistics of the same events ------------------------
MS = 1_000_000
LANES = ["gpu-control", "cpu-worker-0", "cpu-worker-1", "opencl-queue"]


def events_of(step: int, t0: int) -> list[Event]:
    """One step: a GPU task (dispatch, kernel), two CPU tasks on two workers, idle and
    wait spans, a host-only GPU task timed by its dispatch; durations vary by step."""
    k = 1 + step % 5
    spans = [
        (0, "a", "dispatch", 0, 1, ""),
        (3, "a", "gpu_kernel", 1, 3 + k, "a_kernel"),
        (0, "a", "wait", 1, 3 + k, ""),
        (1, "b", "idle", 0, 3 + k, "a"),
        (1, "b", "cpu", 3 + k, 6 + k, ""),
        (2, "c", "cpu", 0, 2 + 2 * k, ""),
        (2, "c", "idle", 2 + 2 * k, 10 + k, "step end"),
        (0, "host", "dispatch", 6 + k, 7 + k, ""),
        (3, "d", "copy", 5 + k, 8 + k, "to host"),
    ]
    return [
        Event(step, lane, t, kind, t0 + s * MS, t0 + e * MS, d) for lane, t, kind, s, e, d in spans
    ]


def synthetic(steps: int) -> Timeline:
    events, bounds, t0 = [], [], 10**12
    for s in range(steps):
        length = (10 + s % 5) * MS
        bounds.append((s, t0, t0 + length))
        events += events_of(s, t0)
        t0 += length + MS
    events.sort(key=lambda e: (e.start_ns, e.lane))
    return Timeline(LANES, events, bounds)


def aggregate(tl: Timeline, batch: int = 7) -> RunAggregates:
    agg = RunAggregates(tl.lanes, 3)
    rows = [(e.step, e.lane, e.task, e.kind, e.start_ns, e.end_ns, e.detail) for e in tl.events]
    for i in range(0, len(tl.steps), batch):
        chunk = tl.steps[i : i + batch]
        numbers = {s for s, _, _ in chunk}
        agg.fold(chunk, [r for r in rows if r[0] in numbers])
    return agg


def test_aggregates_equal_the_exact_statistics_of_the_same_steps():
    tl = synthetic(40)
    agg = aggregate(tl)
    assert agg.steps == 40 and (agg.first_step, agg.last_step) == (0, 39)
    exact = step_summary(tl)
    for key, value in agg.step_ms().items():
        assert value == pytest.approx(exact["step_ms"][key], rel=REL)
    assert agg.phases_ms().keys() == exact["phases_ms"].keys()
    for task, ms in agg.phases_ms().items():
        assert ms == pytest.approx(exact["phases_ms"][task], rel=REL)
    stats, mine = task_stats(tl), agg.task_stats()
    assert list(mine) == list(stats)  # same order of first appearance
    for task in stats:
        assert mine[task]["lanes"] == stats[task]["lanes"]
        assert mine[task]["steps"] == stats[task]["steps"]
        for key in ("median_ms", "p90_ms"):
            assert mine[task][key] == pytest.approx(stats[task][key], rel=REL)
    assert agg.utilisation() == pytest.approx(utilisation(tl))
    assert agg.unrecorded_ms() == pytest.approx(unrecorded_ms(tl))
    exact_idle = idle_by_cause(tl)
    assert agg.idle_by_cause() == {k: pytest.approx(v) for k, v in exact_idle.items()}
    assert abs(agg.overlap_fraction() - overlap_fraction(tl)) <= 5e-4 + 1e-12


def test_batches_fold_to_the_same_aggregates_and_json_round_trips():
    tl = synthetic(25)
    one, many = aggregate(tl, batch=25), aggregate(tl, batch=4)
    assert one.to_dict() == many.to_dict()
    back = RunAggregates.from_dict(json.loads(json.dumps(one.to_dict())))
    assert back.to_dict() == one.to_dict()
    assert back.task_stats() == one.task_stats()
    with pytest.raises(ValueError, match="not hetsim aggregates"):
        RunAggregates.from_dict({"format": "x"})


def test_taking_steps_out_gives_the_aggregates_of_the_others():
    tl = synthetic(30)
    agg = aggregate(tl)
    leave_out = tl.steps[:4]
    rows = [
        (e.step, e.lane, e.task, e.kind, e.start_ns, e.end_ns, e.detail)
        for e in tl.events
        if e.step < 4
    ]
    agg.fold(leave_out, rows, sign=-1)
    rest = aggregate(tl.only_steps(4, 29))
    mine, other = agg.to_dict(), rest.to_dict()
    for key in ("steps", "step_total_ns", "step_ns", "overlap", "work", "dispatch", "lane_stats"):
        if key in ("step_ns", "overlap"):  # min and max stay as bounds
            assert mine[key]["bins"] == other[key]["bins"] and mine[key]["n"] == other[key]["n"]
        elif key in ("work", "dispatch"):
            for task in other[key]:
                assert mine[key][task]["bins"] == other[key][task]["bins"]
        elif key == "lane_stats":
            for a, b in zip(mine[key], other[key], strict=True):
                assert (a["busy"]["bins"], a["busy_ns"], a["covered_ns"]) == (
                    b["busy"]["bins"],
                    b["busy_ns"],
                    b["covered_ns"],
                )
                assert {c: ns for c, ns in a["idle_ns"].items() if ns} == b["idle_ns"]
        else:
            assert mine[key] == other[key]


def test_late_spans_enter_the_sums_only_and_other_steps_are_ignored():
    agg = RunAggregates(LANES, 3)
    agg.fold([(0, 0, 10 * MS)], [(0, 1, "b", "cpu", 0, 4 * MS, ""), (9, 1, "x", "cpu", 0, MS, "")])
    agg.fold([], [], late=[(0, 1, "", "idle", 4 * MS, 12 * MS, "step end")])
    assert agg.idle_by_cause()["cpu-worker-0"] == {"step end": pytest.approx(8.0)}
    # covered time is clipped to the step: 4 ms of work and 6 of the late idle span
    assert agg.unrecorded_ms()["cpu-worker-0"] == pytest.approx(0.0)
    assert list(agg.task_stats()) == ["b"] and agg.late_work == 0
