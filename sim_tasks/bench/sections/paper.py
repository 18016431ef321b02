"""The ``paper`` section: the paper scene in each memory mode through
:func:`sim_tasks.app.runner.run_scene`, ``paper_repeats`` runs interleaved with blocks of the
hand-written numba reference step on the same 50,000 small discs: step time and every
phase (median, p10, p90 over the measured steps of all runs, in ms), each also over the
reference's step time measured in the same run; and from the timelines where the step
goes (:func:`sim_tasks.bench.analysis.analyse_timeline`): kernel launches and other
device commands per step, their enqueue cost, the control thread's dispatch and
bookkeeping not covered by device work, the time when nothing computes, the gap between
steps, the critical path of the median step."""

from __future__ import annotations

from collections import defaultdict
from typing import Any

from profiles.stats import median, percentiles

from ..analysis import fold_block, summarise_analysis
from ..config import SuiteConfig
from ..figures import (
    FRACTION_ABS,
    PHASE_FLOOR_MS,
    PHASE_RATIO_FACTOR,
    RATIO_FACTOR,
    TIME_FACTOR,
    best_ratio,
    figure,
    low,
)
from ..reference import Reference
from .common import log, run_paper


def bench_paper(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """The paper scene per memory mode, with the reference interleaved (module docstring)."""
    from profiles import critical_path, median_step, utilisation
    from sim_tasks.model.scene import load_scene

    scene = load_scene(config.paper_scene)
    reference = Reference(scene)
    section: dict[str, Any] = {"scene": scene.name, "particles": [scene.n_small, scene.n_large]}
    figures: dict[str, Any] = {}
    for mode in config.modes:
        if mode == "shared" and device is not None and not device.zero_copy:
            from taskgraph.memory import shared_refusal

            section[mode] = {"skipped": shared_refusal(device)}  # no zero-copy memory here
            continue
        log(progress, f"paper scene, {mode} memory: {config.paper_repeats} runs")
        ref_ms: list[float] = reference.sample(config.reference_steps)
        ref_blocks = [low(ref_ms)]
        durations: dict[str, list[float]] = defaultdict(list)
        run_phases: list[dict[str, float]] = []
        per_step: dict[str, list] = defaultdict(list)
        run_medians, run_lows, summaries, last = [], [], [], None
        for _ in range(config.paper_repeats):
            result = run_paper(scene, config, mode, device)
            block = reference.sample(config.reference_steps)
            ref_ms += block
            ref_blocks.append(low(block))
            skip = result.summary["warmup_steps"]
            tl = result.timeline
            task_lows, run_step = fold_block(tl, skip, durations, per_step)
            run_phases.append(task_lows)
            run_medians.append(median(run_step))
            run_lows.append(low(run_step))
            summaries.append(result.summary)
            last = (tl, skip)
        assert last is not None  # at least one run
        tl, skip = last
        step = percentiles(per_step["step_ms"])
        ref = median(ref_ms)
        step_ratio = best_ratio(run_lows, ref_blocks)
        phases = {task: percentiles(v) for task, v in durations.items()}
        phases = dict(sorted(phases.items(), key=lambda kv: -kv[1]["median"]))
        phase_ratios = {
            task: best_ratio((rp[task] for rp in run_phases if task in rp), ref_blocks)
            for task in phases
        }
        analysis = summarise_analysis(per_step)
        med = median_step(tl, skip)
        section[mode] = {
            "runs": config.paper_repeats,
            "steps_per_run": config.paper_steps,
            "steps_measured": len(per_step["step_ms"]),
            "cpu_workers": tl.run.cpu_workers,
            "memory": tl.run.memory,
            "device": tl.run.device,
            "pocl_threads": summaries[0]["pocl_threads"],
            "dt_s": tl.run.dt_s,
            "step_ms": step,
            "run_medians_ms": run_medians,
            "period_ms": analysis.get("period_ms"),
            "reference_ms": percentiles(ref_ms),
            "reference_blocks_ms": ref_blocks,
            "run_blocks_ms": run_lows,
            "step_per_reference": step_ratio,
            "phases_ms": phases,
            "phases_per_reference": phase_ratios,
            "analysis": analysis,
            "utilisation": utilisation(tl, skip),
            "critical_path_of_median_step": critical_path(tl, med),
        }
        p = f"paper.{mode}"
        figures[f"{p}.step_ms"] = figure(step["median"], "ms", "time", factor=TIME_FACTOR)
        figures[f"{p}.step_p10_ms"] = figure(step["p10"], "ms", "info")
        figures[f"{p}.step_p90_ms"] = figure(step["p90"], "ms", "info")
        figures[f"{p}.period_ms"] = figure(
            analysis["period_ms"]["median"], "ms", "time", factor=TIME_FACTOR
        )
        figures[f"{p}.reference_ms"] = figure(ref, "ms", "time", factor=TIME_FACTOR)
        figures[f"{p}.step_per_reference"] = figure(
            step_ratio,
            "1",
            "ratio",
            factor=RATIO_FACTOR,
            note="best run / best reference block (lower quartiles of their steps)",
        )
        for task, pc in phases.items():
            gated = pc["median"] >= PHASE_FLOOR_MS
            figures[f"{p}.phase.{task}_ms"] = figure(
                pc["median"],
                "ms",
                "time" if gated else "info",
                factor=TIME_FACTOR,
                abs_tol=PHASE_FLOOR_MS,
            )
            figures[f"{p}.phase.{task}_per_reference"] = figure(
                phase_ratios[task],
                "1",
                "ratio" if gated else "info",
                factor=PHASE_RATIO_FACTOR,
                abs_tol=PHASE_FLOOR_MS / ref,
            )
        a = analysis
        figures[f"{p}.launches.kernels_per_step"] = figure(
            a["kernels"]["median"], "count", "count", abs_tol=0
        )
        figures[f"{p}.launches.maps_per_step"] = figure(
            a["maps"]["median"], "count", "count", abs_tol=0
        )
        figures[f"{p}.launches.copies_per_step"] = figure(
            a["copies"]["median"], "count", "count", abs_tol=0
        )
        figures[f"{p}.launches.enqueue_kernels_ms"] = figure(
            a["enqueue_kernels_ms"]["median"], "ms", "time", factor=TIME_FACTOR, abs_tol=0.05
        )
        figures[f"{p}.launches.enqueue_us_per_kernel"] = figure(
            a["enqueue_us_per_kernel"], "us", "time", factor=TIME_FACTOR, abs_tol=5
        )
        figures[f"{p}.launches.enqueue_sync_ms"] = figure(
            a["enqueue_sync_ms"]["median"], "ms", "time", factor=TIME_FACTOR, abs_tol=0.05
        )
        figures[f"{p}.launches.gap_ms"] = figure(a["launch_gap_ms"]["median"], "ms", "info")
        figures[f"{p}.overhead.sched_fraction"] = figure(
            a["sched_fraction"]["median"], "1", "fraction", abs_tol=FRACTION_ABS
        )
        figures[f"{p}.overhead.nonwork_fraction"] = figure(
            a["nonwork_fraction"]["median"], "1", "fraction", abs_tol=FRACTION_ABS
        )
        figures[f"{p}.overhead.device_busy_fraction"] = figure(
            a["device_busy_fraction"]["median"], "1", "info"
        )
        figures[f"{p}.overhead.interstep_gap_ms"] = figure(
            a["interstep_gap_ms"]["median"], "ms", "time", factor=TIME_FACTOR, abs_tol=0.05
        )
    return section, figures
