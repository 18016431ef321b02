"""The seed's Figure 4: the same scene in shared and copy memory modes, drawn as
per-thread timelines of one step, with the statistics that explain the difference.

A run longer than the recorder's window (``profiles.Recorder``: its first
``DEFAULT_KEEP_FIRST`` and last ``DEFAULT_KEEP_LAST`` steps) draws a kept step and takes
its statistics from the aggregates of every step (``profiles.stats.whole_run``)."""

from __future__ import annotations

import html
import statistics
from pathlib import Path
from typing import Any

from profiles import (
    Timeline,
    critical_path,
    idle_by_cause,
    median_step,
    overlap_fraction,
    save_chrome_trace,
    save_merged_chrome_trace,
    task_stats,
    utilisation,
    whole_run,
    write_report,
)
from profiles.recorder import DEFAULT_KEEP_FIRST, DEFAULT_KEEP_LAST
from profiles.report.compare import ratio_of_medians, ratio_text, step_ms
from profiles.report.styles import fmt
from taskgraph import DeviceError, open_device

from ..app.runner import run_scene, write_json
from ..errors import OptionError
from ..model.scene import Scene

MODES = ("shared", "copy")


def timeline_stats(tl: Timeline, skip_steps: int) -> dict[str, Any]:
    """The statistics of one mode for ``summary.json``: of every measured step, from the
    aggregates when the timeline is trimmed; the median step (of the kept ones) and its
    critical path; ``steps_kept``, the kept steps as ranges."""
    step = median_step(tl, skip_steps)
    if tl.trimmed:
        agg = whole_run(tl, skip_steps)
        stats = {
            "tasks": agg.task_stats(),
            "utilisation": agg.utilisation(),
            "idle_ms_by_cause": agg.idle_by_cause(),
            "cpu_gpu_overlap": agg.overlap_fraction(),
        }
    else:
        stats = {
            "tasks": task_stats(tl, skip_steps),
            "utilisation": utilisation(tl, skip_steps),
            "idle_ms_by_cause": idle_by_cause(tl, skip_steps),
            "cpu_gpu_overlap": overlap_fraction(tl, skip_steps),
        }
    return {
        **stats,
        "median_step": step,
        "critical_path": critical_path(tl, step),
        "steps_kept": tl.kept_steps_text(),
    }


def check_step(step: str | int, steps: int) -> None:
    """Raise :class:`~sim_tasks.errors.OptionError` before running when ``step`` (a step
    number) is not one the runs will keep: ``0 .. steps - 1``, among the recorder's first
    :data:`DEFAULT_KEEP_FIRST` or last :data:`DEFAULT_KEEP_LAST`."""
    if not isinstance(step, int) or isinstance(step, bool):
        return
    last_from = max(DEFAULT_KEEP_FIRST, steps - DEFAULT_KEEP_LAST)
    if 0 <= step < steps and (step < DEFAULT_KEEP_FIRST or step >= last_from):
        return
    kept = f"0-{min(DEFAULT_KEEP_FIRST, steps) - 1}"
    if last_from < steps:
        kept += f" and {last_from}-{steps - 1}"
    raise OptionError(f"--step {step}: of {steps} steps a mode, the runs keep steps {kept}")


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
    repeat: int = 1,
) -> dict[str, Any]:
    """Run ``scene`` in both memory modes and write the report, traces and summary.

    Writes ``out/figure4.html``, ``out/<mode>/timeline.json``, ``out/<mode>/trace.json``,
    both modes in one trace ``out/trace.json`` and ``out/summary.json``; returns the
    summary. With ``repeat`` N > 1 the modes run N times, interleaved (shared, copy,
    shared, copy, ...), the later runs' files under ``out/repeat-<k>/<mode>/``; the page
    draws the first runs and the summary's ``repeats`` and ``copy_over_shared_spread``
    give the ratio's spread (:func:`ratio_spread`).
    """
    if repeat < 1:
        raise OptionError(f"--repeat must be 1 or more, got {repeat}")
    check_step(step, steps)
    device = open_device() if scene.n_small else None
    if device is not None and not device.zero_copy:
        raise DeviceError(
            f"figure4 compares zero-copy shared memory with copies, and {device.name} has "
            "no zero-copy memory: compare `hetsim run --mode mapped` (maps that copy) and "
            "`--mode copy` with `hetsim report A/timeline.json --vs B/timeline.json`"
        )
    out = Path(out)
    summary: dict[str, Any] = {
        "scene": scene.name,
        "steps": steps,
        "cpu_workers": cpu_workers,
        "modes": {},
    }
    panels: list[tuple[str, Timeline]] = []
    runs: dict[str, list[Timeline]] = {mode: [] for mode in MODES}
    for k in range(1, repeat + 1):
        for mode in MODES:
            folder = out / mode if k == 1 else out / f"repeat-{k}" / mode
            result = run_scene(
                scene,
                steps,
                cpu_workers=cpu_workers,
                mode=mode,
                out=folder,
                pocl_threads=pocl_threads,
                progress=progress,
            )
            save_chrome_trace(result.timeline, folder / "trace.json")
            runs[mode].append(result.timeline)
            if k > 1:
                continue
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
    spread = ratio_spread(runs["shared"], runs["copy"])
    summary["repeats"] = spread["repeats"]
    summary["copy_over_shared_spread"] = {k: v for k, v in spread.items() if k != "repeats"}
    # One trace of both modes, each from its first step's start.
    save_merged_chrome_trace(
        dict(zip(MODES, (tl for _, tl in panels), strict=True)), out / "trace.json"
    )
    panels += extra_panels or []
    try:
        write_report(
            panels,
            out / "figure4.html",
            step=step,
            extent_ms=extent_ms,
            title=f"hetsim Figure 4: {scene.name}, shared vs copy, {cpu_workers} CPU worker(s)",
            sections=[repeat_section(summary)],
        )
    except ValueError as exc:  # a step the runs did not keep
        raise OptionError(f"--step {step}: {exc}") from None
    write_json(out / "summary.json", summary)
    return summary


def ratio_spread(shared: list[Timeline], copy: list[Timeline]) -> dict[str, Any]:
    """The copy/shared ratio of median step times with its spread: per repeat (run k of
    each mode) its ratio; over the repeats their median, min and max; over the pooled
    kept measured steps of all repeats the bootstrap interval
    (:func:`profiles.report.compare.ratio_of_medians`). Within noise when the bootstrap
    interval or the repeats' range contains 1."""
    repeats = []
    for a, b in zip(shared, copy, strict=True):
        ma, mb = statistics.median(step_ms(a)), statistics.median(step_ms(b))
        repeats.append({"shared_ms": ma, "copy_ms": mb, "ratio": mb / ma})
    ratios = [r["ratio"] for r in repeats]
    pooled = ratio_of_medians(
        [v for tl in shared for v in step_ms(tl)], [v for tl in copy for v in step_ms(tl)]
    )
    within = pooled["within_noise"] or min(ratios) <= 1 <= max(ratios)
    return {
        "repeats": repeats,
        "median": statistics.median(ratios),
        "min": min(ratios),
        "max": max(ratios),
        "pooled": pooled,
        "within_noise": within,
    }


def repeat_section(summary: dict[str, Any]) -> str:
    """HTML: the copy/shared ratio of each repeat and its spread."""
    spread = summary["copy_over_shared_spread"]
    rows = "".join(
        f"<tr><td class='num'>{k}</td><td class='num'>{fmt(r['shared_ms'])}</td>"
        f"<td class='num'>{fmt(r['copy_ms'])}</td><td class='num'>{fmt(r['ratio'])}</td></tr>"
        for k, r in enumerate(summary["repeats"], start=1)
    )
    verdict = "within noise" if spread["within_noise"] else "outside the noise"
    n = len(summary["repeats"])
    return (
        "<section class='repeats'><h2>copy / shared over repeated runs</h2>"
        f"<p>copy / shared = <b>{fmt(spread['median'])}</b> (median of {n} interleaved "
        f"run(s), range {fmt(spread['min'])}–{fmt(spread['max'])}; pooled steps: "
        f"{html.escape(ratio_text(spread['pooled']))}): <b>{verdict}</b>. A ratio is "
        "within noise when the bootstrap interval of the pooled steps or the range over "
        "the repeats contains 1; run with --repeat N for a range.</p>"
        "<table><thead><tr><th>run</th><th>shared median (ms)</th><th>copy median (ms)"
        f"</th><th>copy / shared</th></tr></thead><tbody>{rows}</tbody></table></section>"
    )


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
    spread = summary.get("copy_over_shared_spread")
    if spread is None:
        lines.append(f"copy / shared = {summary['copy_over_shared']:.3f}")
    else:
        verdict = "within noise" if spread["within_noise"] else "outside the noise"
        lines.append(
            f"copy / shared = {fmt(spread['median'])} over {len(summary['repeats'])} run(s) "
            f"(range {fmt(spread['min'])}-{fmt(spread['max'])}; pooled steps "
            f"{ratio_text(spread['pooled'])}): {verdict}"
        )
    return "\n".join(lines)
