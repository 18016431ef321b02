import math

import pytest

from profiles import Event, Timeline
from profiles.report import shown_step, step_breakdown, typical_distance, typical_step
from profiles.report.steps import StepIndexed, indexed
from profiles.report.styles import fmt, fmt_pct

MS = 1_000_000
LANES = ["gpu-control", "cpu-worker-0", "opencl-queue"]


def run(work_ms) -> Timeline:
    """Steps of 10 ms; step k runs task a for work_ms[k][0] and b for work_ms[k][1] ms
    on the worker, back to back from the step's start."""
    events, steps = [], []
    for k, (a, b) in enumerate(work_ms):
        t0 = k * 10 * MS
        steps.append((k, t0, t0 + int((a + b + 1) * MS)))
        events.append(Event(k, 1, "a", "cpu", t0, t0 + int(a * MS)))
        events.append(Event(k, 1, "b", "cpu", t0 + int(a * MS), t0 + int((a + b) * MS)))
    return Timeline(LANES, events, steps)


def test_typical_is_the_step_closest_to_every_tasks_median():
    # step 0 is warm-up. Medians over steps 1-5: a 2, b 4. Step 2 has both at their
    # median; step 3 has the median step time (a + b = 6) from an atypical mix.
    tl = run([(9, 9), (2, 5), (2, 4), (5, 1), (3, 4), (1, 3)])
    assert typical_step(tl) == 2
    assert typical_distance(tl)[2] == pytest.approx(0.0)
    f = 0.001
    expected = math.sqrt((math.log((5 + f) / (2 + f)) ** 2 + math.log((1 + f) / (4 + f)) ** 2) / 2)
    assert typical_distance(tl)[3] == pytest.approx(expected)
    assert 0 not in typical_distance(tl)  # warm-up left out
    assert shown_step(tl, "typical") == 2


def test_named_steps_by_duration():
    tl = run([(9, 9), (2, 5), (2, 4), (5, 1), (3, 4), (1, 3)])  # 8, 7, 7, 8, 5 ms
    # sorted by (duration, number): 5, 2, 3, 1, 4
    assert shown_step(tl, "max") == 4  # 8 ms, the higher number of a tie
    assert shown_step(tl, "p90") == 4  # rank round(0.9 * 4) = 4 of 0..4
    assert shown_step(tl, "median") == 3  # 7 ms, steps 2 and 3 sorted by number
    assert shown_step(tl, 0) == 0


def test_a_missing_step_is_one_line_naming_the_ranges():
    tl = run([(1, 1)] * 40)
    with pytest.raises(ValueError) as info:
        shown_step(tl, 999)
    message = str(info.value)
    assert "\n" not in message and "steps 0-39" in message and "999" in message
    with pytest.raises(ValueError, match="median, typical, p90, max"):
        shown_step(tl, "fastest")


def test_step_breakdown_sums_to_the_step_time():
    tl = run([(2, 3)])
    parts = step_breakdown(tl, 0)
    assert sum(parts.values()) == pytest.approx(6.0)  # the step is 6 ms long
    assert parts["CPU work"] == pytest.approx(5 / 3)  # 5 ms of 3 lanes' 18
    assert parts["no span"] == pytest.approx((6 + 1 + 6) / 3)


def test_numbers_are_rounded_to_their_precision():
    assert fmt(44.777) == "44.8" and fmt(0.026345) == "0.0263" and fmt(1234.5) == "1230"
    assert fmt(0.0) == "0" and fmt(float("nan")) == "–"
    assert fmt_pct(0.44777) == "45 %" and fmt_pct(0.0312) == "3.1 %"


def test_a_step_indexed_timeline_looks_up_what_of_step_scans_for():
    tl = run([(2, 3), (1, 1), (4, 2)])
    tl.events.sort(key=lambda e: (e.start_ns % (10 * MS), e.step))  # steps interleaved
    fast = indexed(tl)
    assert isinstance(fast, StepIndexed) and indexed(fast) is fast
    assert fast.events is tl.events and fast.steps == tl.steps and fast.run is tl.run
    for step in (0, 1, 2, 99):
        assert fast.of_step(step) == Timeline.of_step(tl, step)
    assert fast.of_step(99) == []
    fast.of_step(0).clear()  # a copy: the index is not changed through it
    assert fast.of_step(0) == tl.of_step(0)
    assert step_breakdown(fast, 1) == step_breakdown(tl, 1)
