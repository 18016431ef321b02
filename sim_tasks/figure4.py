"""The seed's Figure 4: the same scene in shared and copy memory modes, drawn as
per-thread timelines of one step, with the statistics that explain the difference."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from profiles import (
    Timeline,
    critical_path,
    idle_by_cause,
    median_step,
    overlap_fraction,
    save_chrome_trace,
    task_stats,
    utilisation,
    write_report,
)

from .runner import run_scene, write_json
from .scene import Scene

MODES = ("shared", "copy")


def timeline_stats(tl: Timeline, skip_steps: int) -> dict[str, Any]:
    """The statistics of one mode for ``summary.json``."""
    step = median_step(tl, skip_steps)
    return {
        "tasks": task_stats(tl, skip_steps),
        "utilisation": utilisation(tl, skip_steps),
        "idle_ms_by_cause": idle_by_cause(tl, skip_steps),
        "cpu_gpu_overlap": overlap_fraction(tl, skip_steps),
        "median_step": step,
        "critical_path": critical_path(tl, step),
    }


def run_figure4(
    scene: Scene,
    out: str | Path,
    steps: int = 200,
    cpu_workers: int = 3,
    pocl_threads: int | None = None,
    step: str | int = "median",
    extent_ms: float | None = None,
    progress: bool | None = None,
    extra_panels: list[tuple[str, Timeline]] | None = None,
) -> dict[str, Any]:
    """Run ``scene`` in both memory modes and write the report, traces and summary.

    Writes ``out/figure4.html``, ``out/<mode>/timeline.json``, ``out/<mode>/trace.json``
    and ``out/summary.json``; returns the summary.
    """
    out = Path(out)
    summary: dict[str, Any] = {
        "scene": scene.name,
        "steps": steps,
        "cpu_workers": cpu_workers,
        "modes": {},
    }
    panels: list[tuple[str, Timeline]] = []
    for mode in MODES:
        result = run_scene(
            scene,
            steps,
            cpu_workers=cpu_workers,
            mode=mode,
            out=out / mode,
            pocl_threads=pocl_threads,
            progress=progress,
        )
        save_chrome_trace(result.timeline, out / mode / "trace.json")
        s = result.summary
        skip = s["warmup_steps"]
        summary["device"] = s["device"]
        summary["pocl_threads"] = s["pocl_threads"]
        summary["modes"][mode] = {
            "step_ms": s["step_ms"],
            "phases_ms": s["phases_ms"],
            **timeline_stats(result.timeline, skip),
        }
        summary[mode] = {"step_ms": s["step_ms"], "phases_ms": s["phases_ms"]}
        panels.append((f"({'ab'[len(panels)]}) {mode} memory", result.timeline))
    summary["copy_over_shared"] = (
        summary["copy"]["step_ms"]["median"] / summary["shared"]["step_ms"]["median"]
    )
    panels += extra_panels or []
    write_report(
        panels,
        out / "figure4.html",
        step=step,
        extent_ms=extent_ms,
        title=f"hetsim Figure 4: {scene.name}, shared vs copy, {cpu_workers} CPU worker(s)",
    )
    write_json(out / "summary.json", summary)
    return summary


def format_figure4(summary: dict[str, Any]) -> str:
    lines = [
        f"scene {summary['scene']}, {summary['cpu_workers']} CPU worker(s), "
        f"{summary['steps']} steps a mode, device {summary['device']}",
        f"{'mode':<8}{'median ms':>10}{'p10':>8}{'p90':>8}{'overlap':>9}",
    ]
    for mode in MODES:
        m = summary["modes"][mode]
        s = m["step_ms"]
        lines.append(
            f"{mode:<8}{s['median']:>10.3f}{s['p10']:>8.3f}{s['p90']:>8.3f}"
            f"{100 * m['cpu_gpu_overlap']:>8.0f}%"
        )
    lines.append(f"copy / shared = {summary['copy_over_shared']:.3f}")
    return "\n".join(lines)
