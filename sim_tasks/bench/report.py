"""The terminal text of ``hetsim bench``: one run's report (:func:`format_results`) and
the table of changes against a baseline (:func:`format_comparison`)."""

from __future__ import annotations

import fnmatch
import math
from collections import defaultdict
from typing import Any

from .environment import BUSY_CORES
from .results import MACHINE_KEYS, Comparison
from .sections.placement import format_placement
from .sections.replay import format_replay

#: Figures the comparison table always lists (besides every regression and improvement).
HEADLINE_FIGURES = (
    "paper.*.step_ms",
    "paper.*.step_per_reference",
    "paper.*.launches.kernels_per_step",
    "paper.*.overhead.sched_fraction",
    "recording.fraction",
    "scaling.small_step_per_reference",
    "scaling.hetsim_exponent",
    "accuracy.*",
    "replay.*_predicted_over_measured",
)


def format_number(value: Any) -> str:
    if value is None:
        return "-"
    if value == 0:
        return "0"
    if abs(value) >= 1000 or abs(value) < 1e-3:
        return f"{value:.3g}"
    return f"{value:.4g}"


def format_comparison(
    comparison: Comparison, baseline: dict[str, Any], current: dict[str, Any], all_rows=False
) -> str:
    """The table of changes: every regression and improvement and the headline figures
    (:data:`HEADLINE_FIGURES`); ``all_rows``: every figure."""

    def commit(res):
        g = res.get("git") or {}
        c = (g.get("commit") or "?")[:10]
        return c + ("+dirty" if g.get("dirty") else "")

    lines = [
        f"baseline {commit(baseline)} ({baseline.get('created_utc', '?')}, "
        f"{baseline.get('suite', '?')})  vs  current {commit(current)} "
        f"({current.get('created_utc', '?')}, {current.get('suite', '?')})",
    ]
    if not comparison.same_machine:
        mb, mc = baseline.get("machine", {}), current.get("machine", {})
        lines.append(
            "machines differ ("
            + "; ".join(f"{k}: {mb.get(k)!r} -> {mc.get(k)!r}" for k in MACHINE_KEYS)
            + "): absolute times are not judged, in-run ratios still are"
        )
    for label, res in (("baseline", baseline), ("current", current)):
        busy = [
            name
            for name, meter in (res.get("load") or {}).items()
            if (meter.get("foreign_cores") or 0.0) >= BUSY_CORES
        ]
        if busy:
            lines.append(
                f"the machine was busy during the {label}'s {', '.join(busy)} (other processes "
                f"used >= {BUSY_CORES} cores): timing verdicts there may be noise; rerun"
            )
    shown = [
        r
        for r in comparison.rows
        if all_rows
        or r["verdict"] in ("REGRESSED", "improved")
        or (
            r["verdict"] != "not measured"
            and any(fnmatch.fnmatchcase(r["figure"], pat) for pat in HEADLINE_FIGURES)
        )
    ]
    width = max([len(r["figure"]) for r in shown] + [6])
    lines.append(
        f"{'figure':<{width}}  {'baseline':>10}  {'current':>10}  {'change':>9}  "
        f"{'limit':>11}  verdict"
    )
    for r in shown:
        lines.append(
            f"{r['figure']:<{width}}  {format_number(r['old']):>10}  "
            f"{format_number(r['new']):>10}  {r['change']:>9}  {r['limit']:>11}  {r['verdict']}"
        )
    counts: defaultdict[str, int] = defaultdict(int)
    for r in comparison.rows:
        counts[r["verdict"]] += 1
    lines.append(", ".join(f"{n} {v}" for v, n in sorted(counts.items())))
    reg = comparison.regressions
    if reg:
        lines.append(
            "REGRESSED: "
            + "; ".join(
                f"{r['figure']} ({format_number(r['old'])} -> {format_number(r['new'])}, "
                f"{r['change']}, limit {r['limit']})"
                for r in reg
            )
        )
    else:
        lines.append("no regression beyond the thresholds")
    return "\n".join(lines)


def format_results(results: dict[str, Any]) -> str:
    """The terminal report of a run: every section's figures, then the targets."""
    figs = results.get("figures", {})
    m = results.get("machine", {})
    g = results.get("git", {})
    lines = [
        f"hetsim bench ({results.get('suite')}), {results.get('wall_s', 0):.0f} s; "
        f"commit {(g.get('commit') or '?')[:10]}{'+dirty' if g.get('dirty') else ''}",
        f"machine: {m.get('cpu_model')}, {m.get('cores')} cores; device {m.get('opencl_device')}"
        f" (PoCL threads {m.get('pocl_threads')}); numba {m.get('numba_threads')} threads",
    ]
    paper = results.get("paper")
    if paper:
        lines += [
            "",
            f"paper scene ({paper['particles'][0]} small + {paper['particles'][1]} "
            "large discs): ms, median [p10, p90] over the measured steps of all runs;",
            "  step/reference: best run over best numba block (lower quartiles, same run)",
        ]
        for mode in results["config"]["modes"]:
            sec = paper.get(mode)
            if not sec:
                continue
            st, ref, an = sec["step_ms"], sec["reference_ms"], sec["analysis"]
            lines.append(
                f"  {mode:<6} ({sec.get('memory', '?')}) step {st['median']:.3f} "
                f"[{st['p10']:.3f}, {st['p90']:.3f}]  "
                f"period {an['period_ms']['median']:.3f}  numba reference {ref['median']:.3f}  "
                f"step/reference {figs[f'paper.{mode}.step_per_reference']['value']:.2f}  "
                f"runs {', '.join(f'{x:.3f}' for x in sec['run_medians_ms'])}"
            )
            lines.append(
                f"         launches/step: {an['kernels']['median']:.0f} kernels, "
                f"{an['maps']['median']:.0f} maps, {an['copies']['median']:.0f} copies; "
                f"enqueue {an['enqueue_kernels_ms']['median']:.3f} ms "
                f"({an['enqueue_us_per_kernel']:.1f} us/kernel), sync tasks "
                f"{an['enqueue_sync_ms']['median']:.3f} ms, device gaps "
                f"{an['launch_gap_ms']['median']:.3f} ms"
            )
            nw = {
                k[len("nonwork_") : -len("_ms")]: an[k]["median"]
                for k in an
                if k.startswith("nonwork_") and k.endswith("_ms")
            }
            di = {
                k[len("device_idle_") : -len("_ms")]: an[k]["median"]
                for k in an
                if k.startswith("device_idle_") and k.endswith("_ms")
            }
            lines.append(
                "         device idle while the control thread was: "
                + ", ".join(f"{k} {v:.3f}" for k, v in di.items())
                + " ms"
            )
            lines.append(
                f"         device busy {an['device_busy_fraction']['median']:.0%}; scheduler "
                f"exposed {an['sched_fraction']['median']:.1%}; nothing computing "
                f"{an['nonwork_fraction']['median']:.1%} ("
                + ", ".join(f"{k} {v:.3f}" for k, v in nw.items())
                + f" ms); between steps {an['interstep_gap_ms']['median']:.3f} ms"
            )
            path = sec.get("critical_path_of_median_step") or []
            if path:
                lines.append(
                    "         critical path of the median step: "
                    + " -> ".join(
                        f"{p['task']} {p['end_ms'] - p['start_ms']:.2f}"
                        + (f" (+{p['gap_ms']:.2f} gap)" if p["gap_ms"] > 0.05 else "")
                        for p in path
                    )
                )
            top = list(sec["phases_ms"].items())[:8]
            lines.append(
                "         phases: "
                + ", ".join(
                    f"{t} {p['median']:.3f} [{p['p10']:.2f}, {p['p90']:.2f}]" for t, p in top
                )
            )
    lines += format_placement(results)
    lat = results.get("latency")
    if lat and "skipped" not in lat:
        lines += ["", f"wake-up latency, paper scene, shared ({lat['rounds']} rounds):"]
        releases = [r for r in ("wait", "callback", "waiter") if r in lat]
        for release in releases:
            f = f"latency.{release}"
            lines.append(
                f"  release={release:<8} step {figs[f + '.step_ms']['value']:.3f} ms "
                f"(/ numba {figs[f + '.step_per_reference']['value']:.2f}); wake-up "
                f"{figs[f + '.wake_up_share']['value']:.0%} of the step, "
                f"{figs[f + '.path_wake_up_share']['value']:.0%} on the critical path"
            )
        for release in releases[1:]:
            pair = lat[f"{release}_over_wait"]
            lines.append(
                f"  {release} / wait step {pair['median']:.3f} "
                f"(range {pair['min']:.3f}..{pair['max']:.3f})"
            )
    rec = results.get("recording")
    if rec:
        lines += [
            "",
            f"recording: period {rec['recorded_period_ms']['median']:.3f} ms recorded, "
            f"{rec['unrecorded_period_ms']['median']:.3f} ms unrecorded -> share "
            f"{figs['recording.fraction']['value']:.1%}; model "
            f"{rec['spans_per_step']:.0f} spans x {rec['span_cost_us']:.2f} us = "
            f"{figs['recording.model_fraction']['value']:.1%}",
        ]
    ov = results.get("overhead")
    if ov:
        lines += [
            "",
            f"scheduler overhead per task, us (Python reference "
            f"{ov['python_reference_us']:.3f} us):",
        ]
        cases = sorted({k.split("/")[0] for k in ov["per_task_us"]})
        for case in cases:
            on = ov["per_task_us"].get(f"{case}/recorded")
            off = ov["per_task_us"].get(f"{case}/unrecorded")
            lines.append(
                f"  {case:<10} unrecorded {format_number(off):>7}  recorded {format_number(on):>7}"
            )
    sc = results.get("scaling")
    if sc:
        lines += [
            "",
            "small-disc step against N (ms per step, median; ns per disc; ratio: best hetsim"
            " block over best numba block, lower quartiles):",
            f"  {'N':>9} {'hetsim':>9} {'numba':>9} {'ratio':>6} {'ns/disc':>8}  slowest phases",
        ]
        for row in sc["rows"]:
            slowest = ", ".join(f"{t} {v:.2f}" for t, v in list(row["phases_ms"].items())[:3])
            lines.append(
                f"  {row['n']:>9,} {row['hetsim_ms']['median']:>9.3f} "
                f"{row['reference_ms']['median']:>9.3f} {row['hetsim_per_reference']:>6.2f} "
                f"{row['hetsim_ns_per_disc']:>8.1f}  {slowest}"
            )
        fit = {
            k: sc.get(k, math.nan)
            for k in (
                "hetsim_fixed_ms",
                "hetsim_marginal_ns_per_disc",
                "reference_fixed_ms",
                "reference_marginal_ns_per_disc",
            )
        }
        lines.append(
            f"  exponent: hetsim {sc['hetsim_exponent']:.3f}, numba {sc['reference_exponent']:.3f};"
            f" t = t0 + c N: hetsim t0 {fit['hetsim_fixed_ms']:.2f} ms, c "
            f"{fit['hetsim_marginal_ns_per_disc']:.1f} ns; numba t0 "
            f"{fit['reference_fixed_ms']:.2f} ms, c {fit['reference_marginal_ns_per_disc']:.1f} ns"
        )
    acc = results.get("accuracy")
    if acc:
        lines += ["", "accuracy:"]
        for imp in acc["impacts"]:
            lines.append(
                f"  binary impact e={imp['restitution']:g}: restitution error "
                f"{imp['restitution_error']:+.2e}, contact time error "
                f"{imp['contact_time_error']:+.2e}"
            )
        for gas in acc["gas"]:
            lines.append(
                f"  elastic gas {gas['precision']} ({gas['discs'][0]}+{gas['discs'][1]} discs, "
                f"{gas['steps']} steps): energy drift {gas['drift']:+.2e}, "
                f"max deviation {gas['max_deviation']:.2e}"
            )
    lines += format_replay(results)
    load = results.get("load", {})
    if load:
        parts, busy = [], []
        for name, meter in load.items():
            fc = meter.get("foreign_cores")
            parts.append(f"{name} {'?' if fc is None else f'{fc:.2f}'}")
            if fc is not None and fc >= BUSY_CORES:
                busy.append(name)
        lines += ["", "other processes' CPU use during each section (cores): " + ", ".join(parts)]
        if busy:
            lines.append(
                f"  WARNING: the machine was busy during {', '.join(busy)}: its timings, "
                "ratios included, are suspect; rerun on a quieter machine"
            )
    if results.get("targets"):  # a user graph (bench --graph) has none
        lines += ["", "targets (2-core machine):"]
    for t in results.get("targets", []):
        verdict = {True: "met", False: "MISSED", None: "-"}[t["met"]]
        limit = "" if t["limit"] is None else f" (limit {t['limit']:g})"
        extra = ""
        if t.get("recording_fraction") is not None:
            extra = f"; recording on/off {t['recording_fraction']:+.1%}"
        if t.get("enqueue_us_per_kernel") is not None:
            extra = (
                f"; enqueue {t['enqueue_ms_per_step']:.3f} ms a step, "
                f"{t['enqueue_us_per_kernel']:.1f} us a kernel"
            )
        lines.append(f"  {t['target']:<44} {format_number(t['value']):>8}{limit}  {verdict}{extra}")
    return "\n".join(lines)
