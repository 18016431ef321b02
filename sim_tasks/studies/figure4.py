"""The seed's Figure 4: the same scene in shared and copy memory modes, drawn as
per-thread timelines of one step, with the statistics that explain the difference.

With ``placement="auto"`` each mode's placement is chosen by cost
(``sim_tasks.studies.placement``: calibrate, search on this machine) and run beside the
seed's hand placement: four panels, the page comparing the chosen with the hand
placement in each mode.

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
from profiles.report.compare import comparison_table, ratio_of_medians, ratio_text, step_ms
from profiles.report.styles import fmt
from taskgraph import DeviceError, GraphError, Placement, open_device

from ..app.outputs import write_json
from ..app.runner import confine_run_pocl, needs_device, run_scene
from ..errors import OptionError
from ..model.scene import Scene

MODES = ("shared", "copy")
#: The folder suffix of the chosen placement's runs (``out/<mode>-placed``).
PLACED = "-placed"


def placement_folders(placement: str | None) -> list[str]:
    """The run folders under ``out`` of one repeat: ``<mode>``, and ``<mode>-placed`` with
    ``placement="auto"``."""
    suffixes = ["", PLACED] if placement == "auto" else [""]
    return [mode + suffix for mode in MODES for suffix in suffixes]


def resolve_placements(
    scene: Scene, placement: str | None, cpu_workers: int, device: Any = None
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """Per mode, the placements to run, ``{label: placement}`` in panel order, and what
    ``summary.json`` records of them. ``placement``: None (the seed's pinned graph),
    ``hand``, ``auto`` (the hand placement and the one chosen for the mode, calibrated on
    ``device``, default the default device) or a placement file
    (``taskgraph.Placement.load``)."""
    if placement is None:
        return {mode: {"": None} for mode in MODES}, {"given": None}
    if placement == "hand":
        return {mode: {"hand": "hand"} for mode in MODES}, {"given": "hand"}
    if placement != "auto":
        try:
            fixed = Placement.load(placement)
        except GraphError as exc:
            raise OptionError(f"--placement: {exc}") from None
        given = {"given": str(placement), "placement": fixed.as_dict()}
        return {mode: {"placement": fixed} for mode in MODES}, given
    from .placement import calibrate_scene, load_machine, search

    chosen: dict[str, dict[str, Any]] = {}
    record: dict[str, Any] = {"given": "auto", "chosen": {}}
    for mode in MODES:
        cal = calibrate_scene(scene, mode, cpu_workers, device=device)
        choice = search(cal, load_machine("this-machine"))
        chosen[mode] = {"hand": cal.hand, "chosen": choice.chosen.placement}
        record["hand"] = cal.hand.as_dict()
        record["chosen"][mode] = {
            "placement": choice.chosen.placement.as_dict(),
            "reason": choice.reason,
            "search": choice.as_dict(),
        }
    return chosen, record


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
    placement: str | None = None,
    device_name: str | None = None,
) -> dict[str, Any]:
    """Run ``scene`` in both memory modes and write the report, traces and summary.

    ``device_name`` chooses the OpenCL device as ``taskgraph.open_device`` does (None:
    ``HETSIM_DEVICE``, ``PYOPENCL_CTX``, else the best one).

    Writes ``out/figure4.html``, ``out/<mode>/timeline.json``, ``out/<mode>/trace.json``,
    both modes in one trace ``out/trace.json`` and ``out/summary.json``; returns the
    summary. With ``repeat`` N > 1 the modes run N times, interleaved (shared, copy,
    shared, copy, ...), the later runs' files under ``out/repeat-<k>/<mode>/``; the page
    draws the first runs and the summary's ``repeats`` and ``copy_over_shared_spread``
    give the ratio's spread (:func:`ratio_spread`).

    ``placement`` (:func:`resolve_placements`): ``hand`` or a file runs that placement;
    ``auto`` runs, after each mode's hand run, the placement chosen for the mode, in
    ``out/<mode>-placed/``: the summary's ``placement`` records both placements (and the
    search), ``modes[mode]["placed"]`` the chosen run's statistics and
    ``placed_over_hand[mode]`` the ratio of their median steps per repeat.
    """
    if repeat < 1:
        raise OptionError(f"--repeat must be 1 or more, got {repeat}")
    check_step(step, steps)
    # PoCL reads its thread cap once, when it loads: confine it as the runs will
    # (run_scene) before this first device use.
    confine_run_pocl(pocl_threads)
    device = open_device(device_name) if needs_device(scene, placement) else None
    if device is not None and not device.zero_copy:
        raise DeviceError(
            f"figure4 compares zero-copy shared memory with copies, and {device.name} has "
            "no zero-copy memory: compare `hetsim run --mode mapped` (maps that copy) and "
            "`--mode copy` with `hetsim report A/timeline.json --vs B/timeline.json`"
        )
    out = Path(out)
    per_mode, record = resolve_placements(scene, placement, cpu_workers, device)
    summary: dict[str, Any] = {
        "scene": scene.name,
        "steps": steps,
        "cpu_workers": cpu_workers,
        "modes": {},
        "placement": record,
    }
    panels: list[tuple[str, Timeline]] = []
    runs: dict[str, list[Timeline]] = {mode: [] for mode in MODES}
    placed: dict[str, list[Timeline]] = {mode: [] for mode in MODES}
    for k in range(1, repeat + 1):
        for mode in MODES:
            for label, placed_as in per_mode[mode].items():
                name = mode + (PLACED if label == "chosen" else "")
                folder = out / name if k == 1 else out / f"repeat-{k}" / name
                result = run_scene(
                    scene,
                    steps,
                    cpu_workers=cpu_workers,
                    mode=mode,
                    out=folder,
                    pocl_threads=pocl_threads,
                    device_name=device_name,
                    progress=progress,
                    placement=placed_as,
                )
                save_chrome_trace(result.timeline, folder / "trace.json")
                (placed if label == "chosen" else runs)[mode].append(result.timeline)
                if k > 1:
                    continue
                s = result.summary
                skip = s["warmup_steps"]
                summary["device"] = s["device"]
                summary["pocl_threads"] = s["pocl_threads"]
                stats = {
                    "step_ms": s["step_ms"],
                    "phases_ms": s["phases_ms"],
                    **timeline_stats(result.timeline, skip),
                }
                panel = f"({'abcd'[len(panels)]}) {mode} memory"
                if label == "chosen":
                    summary["modes"][mode]["placed"] = stats
                    panels.append((f"{panel}, chosen placement", result.timeline))
                    continue
                summary["modes"][mode] = stats
                summary[mode] = {"step_ms": s["step_ms"], "phases_ms": s["phases_ms"]}
                panels.append(
                    (f"{panel}{', ' + label + ' placement' if label else ''}", result.timeline)
                )
    summary["copy_over_shared"] = (
        summary["copy"]["step_ms"]["median"] / summary["shared"]["step_ms"]["median"]
    )
    spread = ratio_spread(runs["shared"], runs["copy"])
    summary["repeats"] = spread["repeats"]
    summary["copy_over_shared_spread"] = {k: v for k, v in spread.items() if k != "repeats"}
    sections = [repeat_section(summary)]
    if placement == "auto":
        summary["placed_over_hand"] = {
            mode: placed_ratio(runs[mode], placed[mode]) for mode in MODES
        }
        sections.append(placement_section(summary, panels))
    # One trace of both modes (their first placement), each from its first step's start.
    first = {mode: runs[mode][0] for mode in MODES}
    save_merged_chrome_trace(first, out / "trace.json")
    panels += extra_panels or []
    try:
        write_report(
            panels,
            out / "figure4.html",
            step=step,
            extent_ms=extent_ms,
            title=f"hetsim Figure 4: {scene.name}, shared vs copy, {cpu_workers} CPU worker(s)",
            sections=sections,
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


def placed_ratio(hand: list[Timeline], chosen: list[Timeline]) -> dict[str, Any]:
    """The chosen placement's median step over the hand placement's, per repeat (run k
    of each), and their median."""
    repeats = []
    for a, b in zip(hand, chosen, strict=True):
        ma, mb = statistics.median(step_ms(a)), statistics.median(step_ms(b))
        repeats.append({"hand_ms": ma, "chosen_ms": mb, "ratio": mb / ma})
    return {"repeats": repeats, "median": statistics.median(r["ratio"] for r in repeats)}


def placement_section(summary: dict[str, Any], panels: list[tuple[str, Timeline]]) -> str:
    """HTML: each mode's chosen placement, why, its step over the hand placement's, and
    (the page compares every panel with the first) the copy panels against each other."""
    record = summary["placement"]
    rows = "".join(
        f"<tr><td>{mode}</td><td>{html.escape(Placement.of(c['placement']).label())}</td>"
        f"<td class='num'>{fmt(summary['placed_over_hand'][mode]['median'])}</td>"
        f"<td>{html.escape(c['reason'])}</td></tr>"
        for mode, c in record["chosen"].items()
    )
    hand = html.escape(Placement.of(record["hand"]).label())
    by_mode: dict[str, list[tuple[str, Timeline]]] = {}
    for label, tl in panels:
        by_mode.setdefault(label.split(" ")[1], []).append((label, tl))
    copy_pair = by_mode.get("copy", [])
    table_html = comparison_table(*copy_pair[0], *copy_pair[1]) if len(copy_pair) == 2 else ""
    return (
        "<section class='placements'><h2>chosen against hand placement</h2>"
        f"<p>hand placement (the seed's): {hand}. Each mode's placement is chosen before "
        "its runs (calibration, then the search replayed on this machine) and frozen.</p>"
        "<table><thead><tr><th>mode</th><th>chosen placement</th><th>chosen / hand "
        f"(median step)</th><th>why</th></tr></thead><tbody>{rows}</tbody></table>"
        f"{table_html}</section>"
    )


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
        if "placed" in m:
            p, chosen = m["placed"], summary["placement"]["chosen"][mode]
            s = p["step_ms"]
            lines.append(
                f"{'  placed':<8}{s['median']:>10.3f}{s['p10']:>8.3f}{s['p90']:>8.3f}"
                f"{100 * p['cpu_gpu_overlap']:>8.0f}%  "
                f"x{summary['placed_over_hand'][mode]['median']:.3f} of hand: "
                f"{Placement.of(chosen['placement']).label()}"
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
