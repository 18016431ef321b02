"""The ``scaling`` section: small-disc-only scenes (:func:`sim_tasks.bench.scenes.scaling_scene`:
no large discs, packing 0.5, the paper's box scaled with sqrt(N), the paper's sort) for
N from 10,000 to 1,000,000: hetsim's time per step (wall time between step ends,
recording on) in blocks alternating with the numba reference on the same discs in the
same memory order, their ratio, time per disc, and fits of each side's best block
against N: the exponent b of t = a N^b and t = t0 + c N."""

from __future__ import annotations

import math
import time
from collections import defaultdict
from typing import Any

from profiles.stats import median, percentiles

from ..config import SuiteConfig
from ..figures import (
    EXPONENT_ABS,
    PHASE_RATIO_FACTOR,
    RATIO_FACTOR,
    TIME_FACTOR,
    best_ratio,
    figure,
    low,
)
from ..reference import Reference
from ..scenes import scaling_scene
from .common import log, step_periods


def _fit_exponent(counts: list[int], times: list[float]) -> float:
    """b of the least-squares fit log t = log a + b log N (NaN with fewer than 2 points)."""
    import numpy as np

    pts = [(n, t) for n, t in zip(counts, times, strict=True) if t and t > 0]
    if len(pts) < 2:
        return math.nan
    x = np.log([n for n, _ in pts])
    y = np.log([t for _, t in pts])
    return float(np.polyfit(x, y, 1)[0])


def _fit_line(counts: list[int], times_ms: list[float]) -> tuple[float, float]:
    """``(t0 ms, c ns)`` of the least-squares fit t = t0 + c N, each point weighted by
    1 / t (relative errors), so that the small N pin the fixed cost t0 (NaN with fewer
    than 2 points)."""
    import numpy as np

    pts = [(n, t) for n, t in zip(counts, times_ms, strict=True) if t and t > 0]
    if len(pts) < 2:
        return math.nan, math.nan
    n = np.array([p[0] for p in pts], float)
    t = np.array([p[1] for p in pts], float)
    slope, intercept = np.polyfit(n, t, 1, w=1.0 / t)
    return float(intercept), float(slope * 1e6)


def bench_scaling(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """Small-disc step against N, hetsim and the reference alternating (module docstring)."""
    from profiles import Recorder, step_summary
    from sim_tasks.model.simulation import Simulation

    rows: list[dict[str, Any]] = []
    figures: dict[str, Any] = {}
    for n in config.scaling_counts:
        log(progress, f"scaling: {n:,} small discs")
        scene = scaling_scene(n)
        sim = Simulation(scene, config.cpu_workers, device)
        reference = Reference(scene)
        t0 = time.perf_counter()
        step_periods(sim, 2)  # first-time set-up
        estimate = max((time.perf_counter() - t0) / 2, 1e-4)
        steps = int(
            min(
                config.scaling_max_steps,
                max(config.scaling_min_steps, config.scaling_block_s / estimate),
            )
        )
        het: list[float] = []
        ref = reference.sample(steps)
        ref_blocks = [low(ref)]
        het_blocks: list[float] = []
        phases: dict[str, list[float]] = defaultdict(list)
        for _ in range(config.scaling_blocks):
            rec = Recorder()
            block = step_periods(sim, steps + 1, rec)
            het += block
            het_blocks.append(low(block))
            summary = step_summary(rec.timeline(), skip_steps=sim.steps_done - steps)
            for task, ms in summary["phases_ms"].items():
                phases[task].append(ms)
            block = reference.sample(steps)
            ref += block
            ref_blocks.append(low(block))
        h, r = median(het), median(ref)
        ratio = best_ratio(het_blocks, ref_blocks)
        row: dict[str, Any] = {
            "n": n,
            "steps_per_block": steps,
            "hetsim_ms": percentiles(het),
            "reference_ms": percentiles(ref),
            "hetsim_per_reference": ratio,
            "hetsim_best_ms": min(het_blocks),
            "reference_best_ms": min(ref_blocks),
            "hetsim_blocks_ms": het_blocks,
            "reference_blocks_ms": ref_blocks,
            "hetsim_ns_per_disc": h * 1e6 / n,
            "reference_ns_per_disc": r * 1e6 / n,
            "phases_ms": dict(
                sorted(((t, median(v)) for t, v in phases.items()), key=lambda kv: -kv[1])
            ),
        }
        rows.append(row)
        s = f"scaling.n{n}"
        figures[f"{s}.hetsim_ms"] = figure(h, "ms", "time", factor=TIME_FACTOR)
        figures[f"{s}.reference_ms"] = figure(r, "ms", "time", factor=TIME_FACTOR)
        figures[f"{s}.hetsim_ns_per_disc"] = figure(row["hetsim_ns_per_disc"], "ns", "info")
        # Small N are dominated by the fixed cost per step (scheduling, wake-ups), which
        # varies more with the machine's state: a wider factor than the headline's.
        figures[f"{s}.hetsim_per_reference"] = figure(
            ratio, "1", "ratio", factor=PHASE_RATIO_FACTOR
        )
        del sim, reference
    counts = [row["n"] for row in rows]
    # The fits use each N's best block (as the ratios do): a disturbed block at one N
    # would bend the whole curve.
    het_best = [row["hetsim_best_ms"] for row in rows]
    ref_best = [row["reference_best_ms"] for row in rows]
    het_exp, ref_exp = _fit_exponent(counts, het_best), _fit_exponent(counts, ref_best)
    het_fixed, het_marginal = _fit_line(counts, het_best)
    ref_fixed, ref_marginal = _fit_line(counts, ref_best)
    section = {
        "rows": rows,
        "hetsim_exponent": het_exp,
        "reference_exponent": ref_exp,
        "hetsim_fixed_ms": het_fixed,
        "hetsim_marginal_ns_per_disc": het_marginal,
        "reference_fixed_ms": ref_fixed,
        "reference_marginal_ns_per_disc": ref_marginal,
    }
    figures["scaling.hetsim_fixed_ms"] = figure(het_fixed, "ms", "info")
    figures["scaling.hetsim_marginal_ns_per_disc"] = figure(het_marginal, "ns", "info")
    figures["scaling.reference_fixed_ms"] = figure(ref_fixed, "ms", "info")
    figures["scaling.reference_marginal_ns_per_disc"] = figure(ref_marginal, "ns", "info")
    figures["scaling.hetsim_exponent"] = figure(
        het_exp, "1", "exponent", better="lower", abs_tol=EXPONENT_ABS
    )
    figures["scaling.reference_exponent"] = figure(ref_exp, "1", "info")
    headline = [row for row in rows if row["n"] == config.scaling_ratio_count]
    if headline:
        section["small_step_per_reference"] = headline[0]["hetsim_per_reference"]
        figures["scaling.small_step_per_reference"] = figure(
            headline[0]["hetsim_per_reference"],
            "1",
            "ratio",
            factor=RATIO_FACTOR,
            note=f"hetsim / hand-written numba step, {config.scaling_ratio_count:,} discs",
        )
    return section, figures
