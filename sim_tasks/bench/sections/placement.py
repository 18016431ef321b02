"""The ``placement`` section: the paper scene's placed configuration per memory mode.

For each mode the placeable phases are calibrated and the placement chosen as ``hetsim
place`` does on this machine (``sim_tasks.studies.placement``: ``calibrate_scene``, then
``search``, which keeps the hand placement unless another is predicted
``taskgraph.placement.MARGIN`` faster). Then ``paper_repeats`` rounds, interleaved: a
block of ``paper_steps`` steps of the hand placement, one of the chosen placement (each a
simulation of its own, kept warm between its blocks), and a block of the hand-written
numba reference step on the same small discs. Each block's figure is the lower quartile of
its steps (``sim_tasks.bench.figures.low``); the ratios divide the best blocks
(``best_ratio``). Figures ``paper.<mode>.placed_over_hand`` and
``paper.<mode>.placed_step_per_reference`` (the target is on the shared mode's).

Each block's CPU time over all the process's threads is measured too
(:func:`~sim_tasks.bench.sections.common.with_use`), so that the chosen step's ratio to
the reference splits into CPU work and core use
(:func:`~sim_tasks.bench.sections.common.work_and_packing`): ``placed_cpu_per_reference``
(the CPU work a step needs, over the reference's), ``placed_cores_busy`` and
``reference_cores_busy`` (the share of the cores each kept busy) and
``placed_packed_per_reference`` (the ratio that work would give with every core busy: no
schedule of it does better). All four are information, never gated."""

from __future__ import annotations

from functools import partial
from typing import Any

from profiles.stats import median

from ..config import SuiteConfig
from ..figures import RATIO_FACTOR, best_ratio, figure, low
from ..reference import Reference
from .common import BlockUse, log, step_periods, with_use, work_and_packing

#: The chosen placement over the hand one, both measured in the same run: flagged beyond
#: this factor. Generous: two noisy steps divided, and the chosen one may change with them.
PLACED_FACTOR = 1.3


def bench_placement(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """The hand and the chosen placement per memory mode, with the reference
    interleaved (module docstring)."""
    from sim_tasks.model.scene import load_scene
    from sim_tasks.model.simulation import Simulation
    from sim_tasks.studies.placement import calibrate_scene, load_machine, search
    from taskgraph import available_cores, default_cpu_workers

    scene = load_scene(config.paper_scene)
    workers = config.cpu_workers or default_cpu_workers()
    reference = Reference(scene)
    cores = available_cores()
    section: dict[str, Any] = {"scene": scene.name, "cpu_workers": workers, "cores": cores}
    figures: dict[str, Any] = {}
    for mode in config.modes:
        if mode == "shared" and device is not None and not device.zero_copy:
            from taskgraph.memory import shared_refusal

            section[mode] = {"skipped": shared_refusal(device)}
            continue
        log(progress, f"placement, {mode} memory: calibrating, then {config.paper_repeats} rounds")
        cal = calibrate_scene(scene, mode, workers, device=device)
        choice = search(cal, load_machine("this-machine"))
        placements = {"hand": cal.hand, "placed": choice.chosen.placement}
        sims = {
            label: Simulation(scene, workers, device, mode, placement=p)
            for label, p in placements.items()
        }
        blocks: dict[str, list[float]] = {"hand": [], "placed": [], "reference": []}
        medians: dict[str, list[float]] = {"hand": [], "placed": [], "reference": []}
        uses: dict[str, list[BlockUse]] = {"hand": [], "placed": [], "reference": []}
        for sim in sims.values():
            sim.run(2)  # warm-up: numba compiles, kernels built and bound, buffers mapped
        for _ in range(config.paper_repeats):
            for label, sim in sims.items():
                times, use = with_use(
                    partial(step_periods, sim, config.paper_steps), config.paper_steps
                )
                blocks[label].append(low(times))
                medians[label].append(median(times))
                uses[label].append(use)
            # sample(n) runs n + 1 steps (the first wakes numba's threads)
            ref, use = with_use(
                lambda: reference.sample(config.reference_steps), config.reference_steps + 1
            )
            blocks["reference"].append(low(ref))
            medians["reference"].append(median(ref))
            uses["reference"].append(use)
        use_split = work_and_packing(uses["placed"], uses["reference"], cores)
        over_hand = best_ratio(blocks["placed"], blocks["hand"])
        per_ref = best_ratio(blocks["placed"], blocks["reference"])
        hand_per_ref = best_ratio(blocks["hand"], blocks["reference"])
        predicted = {c.placement: c.predicted_s * 1e3 for c in choice.candidates}
        section[mode] = {
            "hand": cal.hand.as_dict(),
            "placed": choice.chosen.placement.as_dict(),
            "placed_is_hand": choice.chosen.placement == cal.hand,
            "reason": choice.reason,
            "predicted_ms": {
                "hand": predicted.get(cal.hand),
                "placed": predicted.get(choice.chosen.placement),
            },
            "candidates": choice.as_dict()["candidates"],
            "rounds": config.paper_repeats,
            "steps_per_block": config.paper_steps,
            "blocks_ms": blocks,
            "block_medians_ms": medians,
            "placed_over_hand": over_hand,
            "placed_step_per_reference": per_ref,
            "hand_step_per_reference": hand_per_ref,
            # per block: CPU time of all threads and wall time, ms per step
            "cpu_ms_per_step": {k: [u.cpu_ms_per_step for u in v] for k, v in uses.items()},
            "wall_ms_per_step": {k: [u.wall_ms_per_step for u in v] for k, v in uses.items()},
            "work_and_packing": use_split,
        }
        p = f"paper.{mode}"
        note = (
            "the chosen placement is the hand one (no other predicted faster by the margin)"
            if choice.chosen.placement == cal.hand
            else f"chosen: {choice.chosen.placement.label()}"
        )
        figures[f"{p}.placed_over_hand"] = figure(
            over_hand, "1", "ratio", better="lower", factor=PLACED_FACTOR, note=note
        )
        figures[f"{p}.placed_step_per_reference"] = figure(
            per_ref,
            "1",
            "ratio",
            factor=RATIO_FACTOR,
            note="best placed block / best reference block (lower quartiles of their steps)",
        )
        figures[f"{p}.hand_step_per_reference"] = figure(hand_per_ref, "1", "info")
        for key, name, about in (
            ("cpu_per_reference", "placed_cpu_per_reference", "CPU time per step, all threads"),
            ("cores_busy", "placed_cores_busy", f"CPU time / (wall time x {cores} cores)"),
            ("reference_cores_busy", "reference_cores_busy", "the reference's, the same way"),
            (
                "packed_per_reference",
                "placed_packed_per_reference",
                f"the chosen step's CPU time over {cores} cores / the reference's mean step",
            ),
        ):
            figures[f"{p}.{name}"] = figure(use_split[key], "1", "info", note=about)
    return section, figures


def format_placement(results: dict[str, Any]) -> list[str]:
    """The report's lines of the section (none when it did not run)."""
    section = results.get("placement")
    if not section:
        return []
    from taskgraph import Placement

    lines = [
        "",
        f"placement ({section['scene']}, {section['cpu_workers']} worker(s)): best blocks, "
        "lower quartiles, same run",
    ]
    for mode in results["config"]["modes"]:
        sec = section.get(mode)
        if not sec or "skipped" in sec:
            continue
        chosen = "hand" if sec["placed_is_hand"] else Placement.of(sec["placed"]).label()
        lines.append(
            f"  {mode:<6} chosen/hand {sec['placed_over_hand']:.3f}  chosen/reference "
            f"{sec['placed_step_per_reference']:.3f}  hand/reference "
            f"{sec['hand_step_per_reference']:.3f}  chosen: {chosen}"
        )
        split = sec.get("work_and_packing")
        if split:  # results from before the CPU times were measured have none
            lines.append(
                f"         chosen/reference {split['step_per_reference']:.3f} (mean steps) = CPU "
                f"per step x{split['cpu_per_reference']:.3f} x core use "
                f"{split['reference_cores_busy']:.0%} (reference) / {split['cores_busy']:.0%} "
                f"(chosen); with every core busy: {split['packed_per_reference']:.3f}"
            )
    return lines
