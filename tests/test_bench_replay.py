"""The bench's ``replay`` section (``sim_tasks.bench.sections.replay``) on fabricated
numbers: the repeat runs' order and bookkeeping (simulations replaced by stand-ins that
number their runs), the repeat ratios and spread, the report lines, and a baseline
comparison with results written before the repeat figures. Nothing here runs a
simulation or asserts a measured time; the section's real run is in
``test_bench_suite.py``."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import pytest

import profiles
import sim_tasks.app.runner as runner
import sim_tasks.studies.prediction as prediction
from sim_tasks.bench.config import QUICK
from sim_tasks.bench.report import format_comparison, format_results
from sim_tasks.bench.results import compare
from sim_tasks.bench.sections.replay import (
    REPLAY_PREDICTIONS,
    REPLAY_RUNS,
    bench_replay,
    format_replay,
    repeat_ratios,
    repeat_spread,
    repeatability,
    within_repeat_spread,
)

pytestmark = pytest.mark.timeout(60)

RUN_KEYS = [key for key, _, _ in REPLAY_RUNS]


# -- the arithmetic ----------------------------------------------------------------------
def test_repeat_ratios_divide_each_round_second_by_first():
    ratios = repeat_ratios({"a": [2.0, 4.0], "b": [1.0, 0.0]}, {"a": [3.0, 2.0], "b": [1.1, 1.0]})
    assert ratios["a"] == [1.5, 0.5]
    assert ratios["b"][0] == pytest.approx(1.1)
    assert math.isnan(ratios["b"][1])  # a first run of 0 ms has no ratio
    with pytest.raises(ValueError):  # one value per round on both sides
        repeat_ratios({"a": [1.0, 2.0]}, {"a": [1.0]})


def test_repeat_spread_is_the_median_log_distance_either_way():
    # |log| of 1.5, 0.5, 1.1: 0.405, 0.693, 0.095 -> median 0.405 -> x1.5
    assert repeat_spread([1.5, 0.5, 1.1]) == pytest.approx(1.5)
    assert repeat_spread([2.0, 0.5]) == pytest.approx(2.0)  # slower and faster alike
    assert repeat_spread([0.8]) == pytest.approx(1.25)
    assert repeat_spread([1.0, 1.0, 1.3]) == pytest.approx(1.0)
    assert repeat_spread([1.2, math.nan, 0.0]) == pytest.approx(1.2)  # no ratio is skipped
    assert math.isnan(repeat_spread([]))
    assert math.isnan(repeat_spread([math.nan]))


def test_within_repeat_spread_compares_log_distances():
    assert within_repeat_spread(1.1, 1.2) is True
    assert within_repeat_spread(0.85, 1.2) is True  # |log 0.85| 0.163 <= log 1.2 0.182
    assert within_repeat_spread(0.8, 1.2) is False  # 0.223 > 0.182
    assert within_repeat_spread(1.3, 1.2) is False
    assert within_repeat_spread(1.0, 1.0) is True
    assert within_repeat_spread(1.1, None) is None
    assert within_repeat_spread(None, 1.2) is None
    assert within_repeat_spread(0.0, 1.2) is None
    assert within_repeat_spread(1.1, math.nan) is None


def test_repeatability_gives_ratios_medians_spreads_as_plain_data():
    first = {"x": [2.0, 4.0, 1.0], "y": [1.0, 1.0, 0.0]}
    again = {"x": [3.0, 2.0, 1.1], "y": [1.0, 1.25, 1.0]}
    rep = repeatability(first, again)
    assert rep["ratios"]["x"] == pytest.approx([1.5, 0.5, 1.1])
    assert rep["ratios"]["y"][:2] == pytest.approx([1.0, 1.25])
    assert rep["ratios"]["y"][2] is None  # JSON-friendly, not NaN
    assert rep["repeat_over_first"]["x"] == pytest.approx(1.1)
    assert rep["repeat_over_first"]["y"] == pytest.approx(1.125)
    assert rep["spread_by_run"]["x"] == pytest.approx(1.5)
    assert rep["spread_by_run"]["y"] == pytest.approx(math.exp(math.log(1.25) / 2))
    # over 1.5, 0.5, 1.1, 1.0, 1.25: |log| 0.405, 0.693, 0.095, 0, 0.223 -> 0.223
    assert rep["spread"] == pytest.approx(1.25)
    empty = repeatability({"z": [0.0]}, {"z": [1.0]})
    assert empty["repeat_over_first"]["z"] is None and empty["spread"] is None


# -- the runner's bookkeeping, simulations replaced ----------------------------------------
@pytest.fixture()
def numbered_runs(monkeypatch):
    """Stand-ins for the simulation and the replay: run ``i`` (from 1) of ``(mode,
    workers)`` has a median step of ``i`` ms; a replay predicts 10x the recording's."""
    calls: list[tuple[str, int]] = []

    def run_scene(scene, steps, cpu_workers=None, mode=None, **_):
        calls.append((mode, cpu_workers))
        memory = "svm" if mode == "shared" else mode
        return SimpleNamespace(
            timeline=SimpleNamespace(ms=float(len(calls)), run=SimpleNamespace(memory=memory))
        )

    def replay_timeline(timeline, machine, mode=None, cpu_workers=None, scene=None):
        return SimpleNamespace(
            ms=10 * timeline.ms, run=SimpleNamespace(replay={"link_source": "L"})
        )

    monkeypatch.setattr(runner, "run_scene", run_scene)
    monkeypatch.setattr(prediction, "replay_timeline", replay_timeline)
    monkeypatch.setattr(
        profiles, "step_summary", lambda tl, skip_steps: {"step_ms": {"median": tl.ms}}
    )
    monkeypatch.setattr(profiles, "default_skip_steps", lambda tl: 0)
    return calls


def test_each_round_runs_the_configurations_then_again_in_reverse(numbered_runs):
    config = dataclasses.replace(QUICK, replay_small=2000, replay_large=20, replay_rounds=2)
    section, figs = bench_replay(config, None)
    order = [(mode, workers) for _, mode, workers in REPLAY_RUNS]
    assert numbered_runs == (order + order[::-1]) * 2
    n = len(REPLAY_RUNS)  # run i of a round of 2n: key j first at i = j + 1, again at 2n - j
    for j, key in enumerate(RUN_KEYS):
        assert section["runs_ms"][key] == [j + 1, 2 * n + j + 1]
        assert section["repeat_ms"][key] == [2 * n - j, 4 * n - j]
        assert section["repeat"]["ratios"][key] == pytest.approx(
            [(2 * n - j) / (j + 1), (4 * n - j) / (2 * n + j + 1)]
        )
        fig = figs[f"replay.{key}_repeat_over_first"]
        assert fig["kind"] == "info" and fig["gate"] is None
        assert fig["value"] == pytest.approx(section["repeat"]["repeat_over_first"][key])
    assert figs["replay.repeat_spread"]["kind"] == "info"
    assert figs["replay.repeat_spread"]["value"] == pytest.approx(section["repeat"]["spread"])
    # predictions replay the first runs and are divided by the first runs
    for key, (source, target) in REPLAY_PREDICTIONS.items():
        assert section["measured_ms"][key] == section["runs_ms"][target]
        assert section["predicted_ms"][key] == [10 * x for x in section["runs_ms"][source]]
        assert section[key]["within_repeat_spread"] == within_repeat_spread(
            section[key]["predicted_over_measured"], section["repeat"]["spread"]
        )
    assert section["predicted_memory"]["copy3_to_shared1"] == "svm"


# -- the report --------------------------------------------------------------------------
def fabricated_section(with_repeat: bool = True) -> dict:
    """A replay section as the runner writes it, with made-up numbers: two rounds, every
    run's first median step 2.0 and 2.5 ms, its repeat 2.2 and 2.0 ms (x1.1 and x0.8);
    every prediction 2.1 ms (x1.05, x0.84 -> median 0.945)."""
    first = {key: [2.0, 2.5] for key in RUN_KEYS}
    again = {key: [2.2, 2.0] for key in RUN_KEYS}
    section: dict = {
        "particles": [200, 4],
        "rounds": 2,
        "steps": 10,
        "tolerance": 0.15,
        "runs_ms": first,
        "measured_ms": {key: first[t] for key, (_, t) in REPLAY_PREDICTIONS.items()},
        "predicted_ms": {key: [2.1, 2.1] for key in REPLAY_PREDICTIONS},
        "link_source": "the development machine's link",
    }
    for key in REPLAY_PREDICTIONS:
        section[key] = {"predicted_over_measured": 0.945, "within_tolerance": True}
    if with_repeat:
        section["repeat_ms"] = again
        section["repeat"] = repeatability(first, again)
        # the spread of each run: exp(median(log 1.1, |log 0.8|)) = sqrt(1.1 / 0.8) = 1.173
        for i, key in enumerate(REPLAY_PREDICTIONS):
            section[key]["within_repeat_spread"] = i < 4  # 4 of 11, whatever the numbers
    return section


def test_report_lists_each_run_twice_and_the_spread_under_the_table():
    lines = format_replay({"replay": fabricated_section()})
    old = format_replay({"replay": fabricated_section(with_repeat=False)})
    assert lines[: len(old)] == old  # the prediction table as before, then the new lines
    assert old[-1] == "  copy-mode link: the development machine's link"
    new = lines[len(old) :]
    assert len(new) == 1 + len(REPLAY_RUNS) + 1
    assert "reverse order" in new[0]
    for key, line in zip(RUN_KEYS, new[1:-1], strict=True):
        assert line.split()[0] == key
        assert "first 2.000, 2.500  repeat 2.200, 2.000 ms  ratio 1.100, 0.800" in line
        assert "(median 0.950, spread x1.173)" in line
    assert new[-1] == (
        "  same configuration measured twice in a round: typically x1.17 apart (median over "
        "runs and rounds); predictions within that: 4 of 11"
    )
    text = format_results({"replay": fabricated_section()})
    assert "\n".join(lines) in text


def test_report_shows_undefined_repeat_numbers_as_dashes():
    section = fabricated_section()
    section["repeat"] = repeatability({k: [0.0, 2.5] for k in RUN_KEYS}, section["repeat_ms"])
    line = format_replay({"replay": section})[-2]
    assert "ratio -, 0.800" in line and "(median 0.800, spread x1.250)" in line


def test_old_sections_without_repeats_report_only_the_table():
    lines = format_replay({"replay": fabricated_section(with_repeat=False)})
    assert len(lines) == 2 + len(REPLAY_PREDICTIONS) + 1
    assert not any("measured twice" in line for line in lines)
    assert format_replay({}) == []


# -- comparing with a baseline written before the repeat figures --------------------------
def results_with(figures: dict) -> dict:
    machine = {"cpu_model": "cpu", "cores": 2, "opencl_device": "pocl"}
    return {"format": "hetsim-bench", "suite": "quick", "machine": machine, "figures": figures}


def replay_figures(with_repeat: bool, spread: float = 1.1) -> dict:
    ratio = {"unit": "1", "kind": "ratio", "better": "one", "gate": {"factor": 1.2, "abs": None}}
    info = {"unit": "1", "kind": "info", "better": "lower", "gate": None}
    figs = {
        f"replay.{key}_predicted_over_measured": {"value": 1.05, **ratio}
        for key in REPLAY_PREDICTIONS
    }
    if with_repeat:
        figs.update(
            {f"replay.{key}_repeat_over_first": {"value": 0.97, **info} for key in RUN_KEYS}
        )
        figs["replay.repeat_spread"] = {"value": spread, **info}
    return figs


def test_a_baseline_without_the_repeat_figures_still_compares():
    old, new = results_with(replay_figures(False)), results_with(replay_figures(True))
    comparison = compare(old, new)
    verdicts = {r["figure"]: r["verdict"] for r in comparison.rows}
    assert verdicts["replay.repeat_spread"] == "new"
    assert all(verdicts[f"replay.{key}_repeat_over_first"] == "new" for key in RUN_KEYS)
    assert verdicts["replay.copy3_predicted_over_measured"] == "ok"
    assert not comparison.regressions
    text = format_comparison(comparison, old, new)
    assert text.endswith("no regression beyond the thresholds")
    # and the other way round: a current run without them lists them as not measured
    back = compare(new, old)
    assert {r["verdict"] for r in back.rows if "repeat" in r["figure"]} == {"not measured"}
    assert not back.regressions


def test_the_repeat_figures_are_never_a_regression():
    old = results_with(replay_figures(True, spread=1.05))
    new = results_with(replay_figures(True, spread=3.0))
    comparison = compare(old, new)
    row = next(r for r in comparison.rows if r["figure"] == "replay.repeat_spread")
    assert row["verdict"] == "info" and not comparison.regressions
