"""The ``recording`` section: the paper scene in shared memory with the recording on and
off, in alternating blocks (ABBA) on one simulation: the recording's share of the step,
measured and modelled (spans per step times the cost of one ``Recorder.on_span``)."""

from __future__ import annotations

import statistics
import time
from typing import Any

from profiles.stats import median, percentiles

from ..config import SuiteConfig
from ..figures import RECORDING_ABS, RECORDING_MODEL_ABS, TIME_FACTOR, figure, low
from .common import log, step_periods


def recorder_span_cost_us(calls: int = 20_000) -> float:
    """Cost in us of one ``Recorder.on_span`` call (median of 5 batches of ``calls``)."""
    from profiles import Recorder
    from taskgraph.observer import RunInfo, SpanKind, now_ns

    samples = []
    for _ in range(5):
        rec = Recorder()
        rec.on_run_start(RunInfo("g", ("a", "b"), "bench"))
        t0 = time.perf_counter_ns()
        for i in range(calls):
            rec.on_span(0, i, "task", SpanKind.DISPATCH, now_ns(), now_ns(), "")
        samples.append((time.perf_counter_ns() - t0) / calls * 1e-3)
    return statistics.median(samples)


def bench_recording(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """The recording's share of the paper scene's shared-memory step (module docstring)."""
    from profiles import Recorder
    from sim_tasks.model.scene import load_scene
    from sim_tasks.model.simulation import Simulation

    log(progress, f"recording on / off: {2 * config.recording_blocks} blocks")
    sim = Simulation(load_scene(config.paper_scene), config.cpu_workers, device)
    step_periods(sim, 3)  # first-time set-up
    on: list[float] = []
    off: list[float] = []
    on_blocks: list[float] = []
    off_blocks: list[float] = []
    spans_per_step: list[float] = []
    for b in range(config.recording_blocks):
        order = (True, False) if b % 2 == 0 else (False, True)  # ABBA against drift
        for recorded in order:
            rec = Recorder() if recorded else None
            periods = step_periods(sim, config.recording_block_steps, rec)
            (on if recorded else off).extend(periods)
            (on_blocks if recorded else off_blocks).append(low(periods))
            if rec is not None:
                tl = rec.timeline()
                spans_per_step.append(len(tl.events) / max(1, len(tl.steps)))
    span_us = recorder_span_cost_us()
    on_ms, off_ms = median(on), median(off)
    # A small difference of two noisy times: the medians of all the steps of each kind,
    # interleaved ABBA, were steadier here (2-7 %) than the best blocks (-7 to +8 %).
    share = (on_ms - off_ms) / on_ms
    spans = median(spans_per_step)
    section = {
        "recorded_period_ms": percentiles(on),
        "unrecorded_period_ms": percentiles(off),
        "recorded_blocks_ms": on_blocks,
        "unrecorded_blocks_ms": off_blocks,
        "steps_each": len(on),
        "spans_per_step": spans,
        "span_cost_us": span_us,
    }
    figures = {
        "recording.recorded_period_ms": figure(on_ms, "ms", "info"),
        "recording.unrecorded_period_ms": figure(off_ms, "ms", "time", factor=TIME_FACTOR),
        "recording.fraction": figure(
            share,
            "1",
            "fraction",
            abs_tol=RECORDING_ABS,
            note="(recorded - unrecorded) / recorded, medians of alternating blocks (ABBA)",
        ),
        "recording.model_fraction": figure(
            spans * span_us * 1e-3 / on_ms,
            "1",
            "fraction",
            abs_tol=RECORDING_MODEL_ABS,
            note="spans per step x cost of one Recorder.on_span / recorded period",
        ),
        "recording.spans_per_step": figure(spans, "count", "info"),
        "recording.span_cost_us": figure(span_us, "us", "info"),
    }
    return section, figures
