import numpy as np
import pytest

from profiles import Event, Timeline
from profiles.report.compare import differences, ratio_of_medians, ratio_text

MS = 1_000_000


def test_ratio_within_noise_when_the_interval_holds_one():
    rng = np.random.default_rng(1)
    a = rng.normal(10, 1, 60)
    same = ratio_of_medians(a, rng.normal(10, 1, 60))
    assert same["low"] <= 1 <= same["high"] and same["within_noise"]
    assert "within noise" in ratio_text(same)
    slower = ratio_of_medians(a, rng.normal(13, 1, 60))
    assert not slower["within_noise"] and slower["low"] > 1
    assert 1.2 < slower["ratio"] < 1.4
    assert "within noise" not in ratio_text(slower)


def test_ratio_is_reproducible_and_nan_without_data():
    a, b = [1.0, 2.0, 3.0], [2.0, 4.0, 6.0]
    assert ratio_of_medians(a, b) == ratio_of_medians(a, b)
    assert ratio_of_medians(a, b)["ratio"] == 2.0
    assert np.isnan(ratio_of_medians([], b)["ratio"])


def one_task(ms_per_step) -> Timeline:
    events, steps = [], []
    for k, ms in enumerate(ms_per_step):
        t0 = k * 100 * MS
        steps.append((k, t0, t0 + int((ms + 1) * MS)))
        events.append(Event(k, 0, "t", "cpu", t0, t0 + int(ms * MS)))
        events.append(Event(k, 0, "u", "idle", t0 + int(ms * MS), t0 + int((ms + 1) * MS), "t"))
    return Timeline(["cpu-worker-0"], events, steps)


def test_differences_are_sorted_by_absolute_effect_step_time_first():
    a = one_task([50, 10, 11, 9, 10, 10])
    b = one_task([50, 20, 21, 19, 20, 20])
    rows = differences(a, b)
    assert rows[0]["part"] == "step"
    assert rows[0]["difference_ms"] == pytest.approx(10)
    others = [abs(r["difference_ms"]) for r in rows[1:]]
    assert others == sorted(others, reverse=True)
    task = next(r for r in rows if r["name"] == "t")
    assert task["ratio"]["ratio"] == pytest.approx(2.0) and not task["ratio"]["within_noise"]
    idle = next(r for r in rows if r["part"] == "cause")
    assert idle["difference_ms"] == pytest.approx(0) and idle["ratio"]["within_noise"]
