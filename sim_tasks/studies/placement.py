"""``hetsim place``: choose where the simulation's placeable phases run, predict it on the
replay presets, and measure the chosen placement against the seed's on this machine.

The phases with a second implementation (``sim_tasks.model.phases.PLACEABLE_PHASES``)
are calibrated on scratch simulations (``taskgraph.placement.calibrate``: the hand
placement and its flip, ``CALIBRATION_STEPS`` steps each), the hand run's recording fitted
(``profiles.costmodel.fit_costs``) for the pinned tasks and the scheduling overheads, each
task's outlying steps dropped (:func:`without_outliers`), and the search
(``taskgraph.placement.choose``, HEFT as its baseline) replays every candidate on each
machine asked for, keeping a move only when its gain exceeds the predictions' spread
under :data:`CONFIRM_DRAWS` draws of the calibration's steps.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from profiles import Recorder
from profiles.costmodel import QUANTILES, FittedCosts, TaskCost, quantiles_of
from taskgraph import Machine, Observers, Placement, default_cpu_workers
from taskgraph.placement import (
    CALIBRATION_STEPS,
    Choice,
    CostRecorder,
    PlacedCosts,
    SideCosts,
    choose,
    crossing_transfers,
    heft,
    predict_step,
)
from taskgraph.replay import replay_memory
from taskgraph.samples import OUTLIER_MADS, inlier_mask

from ..app.outputs import write_json
from ..app.runner import open_run_device
from ..model.phases import PLACEABLE_PHASES, SMALL_PHASES
from ..model.scene import Scene, load_scene
from ..model.simulation import Simulation
from ..model.stepgraph import StepGraph
from .prediction import THIS_MACHINE_LINK, fit_timeline, load_machine, presets

#: The replay presets ``hetsim place`` shows the best placement on, besides this machine.
LINK_PRESETS = ("apu", "pcie2-x16", "pcie4-x16")
#: ``--phases``: which placeable phases the search may move.
PHASE_SETS = {"all": tuple(PLACEABLE_PHASES), "small": SMALL_PHASES}
#: Interleaved rounds the calibration's steps are run in (:func:`calibrate_scene`).
CALIBRATION_ROUNDS = 3
#: Cost models the confirm guard predicts the start and the best placement under, each
#: replayed step drawing every task's cost from one calibration step (``steps``
#: variability, seeds 0 to 7): enough for an interquartile range.
CONFIRM_DRAWS = 8


def _without_outlying(
    quantiles: list[float], by_step: list[float | None], mads: float
) -> tuple[list[float], list[float | None]]:
    """Quantiles and per-step values (µs) of one cost with its outlying steps dropped
    (None in ``by_step``); as given when none is."""
    present = [(i, v) for i, v in enumerate(by_step) if v is not None]
    mask = inlier_mask([v for _, v in present], mads)
    if all(mask):
        return quantiles, by_step
    out = list(by_step)
    for (i, _), keep in zip(present, mask, strict=True):
        if not keep:
            out[i] = None
    return quantiles_of([v for v in out if v is not None]), out


def without_outliers(fitted: FittedCosts, mads: float = OUTLIER_MADS) -> FittedCosts:
    """``fitted`` with each task's work and dispatch taken from its steps within ``mads``
    scaled median absolute deviations of its median (``taskgraph.samples.inlier_mask``):
    their quantiles, the others None in the per-step values, the device commands scaled
    to the new median. Tasks measured in fewer than 3 steps are kept as fitted. Each
    per-step overhead (a wake-up latency, the control loop, ...) outlying among the
    steps' values is replaced by the median of the others, so that a disturbed step's
    overheads do not widen the predictions drawn from the steps either."""
    tasks: dict[str, TaskCost] = {}
    for name, tc in fitted.tasks.items():
        work_us, work_by_step = _without_outlying(tc.work_us, tc.work_by_step_us, mads)
        dispatch_us, dispatch_by_step = tc.dispatch_us, tc.dispatch_by_step_us
        if tc.dispatch_us is not None:
            dispatch_us, dispatch_by_step = _without_outlying(
                tc.dispatch_us, tc.dispatch_by_step_us, mads
            )
        scale = work_us[QUANTILES.index(50)] / tc.median_us if tc.median_us > 0 else 1.0
        tasks[name] = replace(
            tc,
            work_us=work_us,
            work_by_step_us=work_by_step,
            dispatch_us=dispatch_us,
            dispatch_by_step_us=dispatch_by_step,
            commands=[[lab, kind, us * scale] for lab, kind, us in tc.commands],
        )
    return replace(fitted, tasks=tasks, overheads_by_step=_steady_overheads(fitted, mads))


def _steady_overheads(fitted: FittedCosts, mads: float) -> list[dict[str, float]]:
    """``fitted.overheads_by_step`` with each field's outlying values (among the steps
    that have the field) replaced by the median of its others."""
    steps = [dict(own) for own in fitted.overheads_by_step]
    for key in sorted({k for own in steps for k in own}):
        having = [own for own in steps if key in own]
        keep = inlier_mask([own[key] for own in having], mads)
        kept = [own[key] for own, k in zip(having, keep, strict=True) if k]
        if len(kept) == len(having):
            continue
        typical = statistics.median(kept)
        for own, k in zip(having, keep, strict=True):
            if not k:
                own[key] = typical
    return steps


def hand_placement(scene: Scene, phases: str = "all") -> Placement:
    """The seed's sides of the placeable phases of ``phases`` (:data:`PHASE_SETS`) that
    ``scene``'s step has."""
    steps = StepGraph(scene, 1, placeable=PHASE_SETS[phases])
    return steps.hand_placement()


@dataclass
class Calibration:
    """What the search needs of a scene: the measured side costs, the fitted model (the
    hand run's, each placeable task on its other side the flipped run's), that model under
    each of :data:`CONFIRM_DRAWS` draws of the calibration steps, the handles' sizes, the
    step graph with its ``any`` tasks and the hand placement."""

    sides: SideCosts
    fitted: Any
    draws: list[Any]
    handles: dict[str, list[int]]
    graph: Any
    hand: Placement
    mode: str
    memory: str
    cpu_workers: int


def round_steps(steps: int, rounds: int) -> list[int]:
    """The steps each of ``rounds`` calibration rounds runs of a placement's ``steps``: the
    first round also runs the warm-up step, the measured ones are shared out as evenly as
    they go, the earlier rounds taking one more (never a round of none)."""
    if steps < 1 or rounds < 1:
        raise ValueError(
            f"calibration needs 1 step and 1 round or more, got steps={steps}, rounds={rounds}"
        )
    measured = steps - 1
    rounds = max(1, min(rounds, measured))
    share = [measured // rounds + (1 if i < measured % rounds else 0) for i in range(rounds)]
    share[0] += 1  # the warm-up step
    return share


def calibrate_scene(
    scene: Scene,
    mode: str | None,
    cpu_workers: int,
    steps: int = CALIBRATION_STEPS,
    phases: str = "all",
    device: Any = None,
    rounds: int = CALIBRATION_ROUNDS,
) -> Calibration:
    """Run the hand placement of ``phases`` (:data:`PHASE_SETS`) and its flip ``steps``
    steps each on scratch simulations (on ``device``, default the one ``Simulation``
    opens), in ``rounds`` interleaved rounds (:func:`round_steps`; hand, flip, hand, ...:
    a burst of load on the shared machine falls on both), recording both; fit each."""
    hand_sides = hand_placement(scene, phases)
    probe = Simulation(scene, cpu_workers, device, mode, placement=hand_sides)
    hand = probe.step_graph.hand_placement()
    graph = probe.bound_graph
    flip = hand.flipped()
    sims = {
        hand: probe,
        flip: Simulation(scene, cpu_workers, probe.device, probe.mode, placement=flip),
    }
    observers = {p: (Recorder(), CostRecorder()) for p in sims}
    for count in round_steps(steps, rounds):
        for placement, sim in sims.items():
            sim.run(count, Observers(*observers[placement]))
    recorded: list[Any] = []
    merged = SideCosts()
    for placement, (recorder, costs) in observers.items():
        recorded.append(recorder.timeline())
        measured = costs.costs(skip=1)
        for table, new in (
            (merged.cpu, measured.cpu),
            (merged.dispatch, measured.dispatch),
            (merged.device, measured.device),
        ):
            for task, value in new.items():
                if placement == hand or task in hand.as_dict():
                    table.setdefault(task, value)  # type: ignore[arg-type]
    hand_fit = without_outliers(fit_timeline(recorded[0]))
    flip_fit = without_outliers(fit_timeline(recorded[1]))

    def placed(hand_model: FittedCosts, flip_model: FittedCosts) -> PlacedCosts:
        # Each side's figures from a fit of the run that had the task there: the fit takes
        # the sharing of this machine's cores out, as the replay puts it back.
        models = {}
        for task, side in hand.sides:
            other = "cpu" if side == "gpu" else "gpu"
            models[(task, side)], models[(task, other)] = hand_model, flip_model
        return PlacedCosts(hand_model, models)

    fitted = placed(hand_fit, flip_fit)
    draws = [
        placed(hand_fit.with_variability("steps", seed), flip_fit.with_variability("steps", seed))
        for seed in range(CONFIRM_DRAWS)
    ]
    handles = {k: list(v) for k, v in probe.step_graph.describe()["handles"].items()}
    memory = replay_memory(probe.mode, recorded[0].run.memory)
    return Calibration(merged, fitted, draws, handles, graph, hand, probe.mode, memory, cpu_workers)


def search(cal: Calibration, machine: Machine, memory: str | None = None) -> Choice:
    """The placement search on ``machine`` (``memory``: the mechanism to predict, default
    the calibration's; a machine without zero-copy memory is predicted in copy mode)."""
    memory = memory or cal.memory
    if not machine.zero_copy:
        memory = "copy"
    if memory == "copy" and machine.link is None and cal.fitted.link is None:
        machine = replace(machine, link=THIS_MACHINE_LINK)
    graph = cal.graph
    costs = cal.fitted

    def cost(task: str, side: str) -> float:
        value = cal.sides.cost(task, side)
        speed = machine.speed(task, side)
        return (graph[task].cost_hint if value is None else value) / speed

    link = (machine.link or cal.fitted.link) if memory == "copy" else None
    baseline, _ = heft(graph, cost, crossing_transfers(graph, cal.handles, link), cal.cpu_workers)

    def predict(p: Placement, model: Any = costs) -> float:
        return predict_step(graph, p, model, machine, memory, cal.handles, cal.cpu_workers)

    return choose(
        graph,
        predict,
        start=cal.hand,
        baseline=baseline,
        confirm=lambda p: [predict(p, model) for model in cal.draws],
    )


def measure_pairs(
    scene: Scene,
    mode: str,
    cpu_workers: int,
    placements: dict[str, Placement],
    pairs: int,
    steps: int,
    device: Any = None,
) -> dict[str, list[float]]:
    """Median step (s) of each placement, ``pairs`` times interleaved, each a fresh
    simulation run ``steps`` steps (the first dropped), on ``device`` (default: the
    default device)."""
    out: dict[str, list[float]] = {k: [] for k in placements}
    sims = {
        k: Simulation(scene, cpu_workers, device, mode=mode, placement=p)
        for k, p in placements.items()
    }
    for _ in range(pairs):
        for label, sim in sims.items():
            times: list[float] = []

            def stamp(step: int, times=times) -> None:
                times.append(time.perf_counter())

            from taskgraph import AfterStep

            t0 = time.perf_counter()
            sim.run(steps, AfterStep(stamp))
            edges = [t0, *times]
            per = [b - a for a, b in zip(edges, edges[1:], strict=False)][1:]
            out[label].append(statistics.median(per))
    return out


def _table(choice: Choice) -> list[str]:
    rows = []
    for c in sorted(choice.candidates, key=lambda c: c.predicted_s):
        mark = "*" if c is choice.chosen else " "
        rows.append(f"  {mark} {c.predicted_s * 1e3:8.3f} ms  {c.placement.label():60s} {c.origin}")
    return rows


def cmd_place(args: argparse.Namespace) -> int:
    """``hetsim place``: the search on this machine (or ``--machine``) and the link presets."""
    scene = load_scene(args.scene)
    # Calibrated and measured as `hetsim run` runs: its default workers, its device
    # with its PoCL thread cap.
    workers = args.workers or default_cpu_workers()
    device = open_run_device(args.pocl_threads, args.device)
    cal = calibrate_scene(scene, args.mode, workers, device=device, phases=args.phases)
    machines: list[tuple[str, Machine]] = [
        ("this-machine", load_machine(args.machine or "this-machine"))
    ]
    if args.machine:
        machines[0] = (str(args.machine), machines[0][1])
    known = presets()
    machines += [(n, known[n]) for n in LINK_PRESETS if n in known and n != args.machine]
    report: dict[str, Any] = {"scene": scene.name, "mode": cal.mode, "cpu_workers": workers}
    print(
        f"scene {scene.name}, mode {cal.mode} ({cal.memory}), {workers} worker(s); "
        f"hand placement: {cal.hand.label()}"
    )
    chosen_here: Placement | None = None
    for name, machine in machines:
        choice = search(cal, machine)
        report[name] = choice.as_dict()
        print(f"\n{name}: {machine.description or machine.name}")
        print("\n".join(_table(choice)))
        print(f"  chosen: {choice.chosen.placement.label()}\n  why: {choice.reason}")
        if chosen_here is None:
            chosen_here = choice.chosen.placement
    assert chosen_here is not None
    if args.measure and not args.machine:
        pairs = measure_pairs(
            scene,
            cal.mode,
            workers,
            {"chosen": chosen_here, "hand": cal.hand},
            args.pairs,
            args.steps,
            device=device,
        )
        ratios = [c / h for c, h in zip(pairs["chosen"], pairs["hand"], strict=True)]
        report["measured_s"] = pairs
        print(
            f"\nmeasured on this machine ({args.pairs} interleaved pairs, {args.steps} steps each):"
        )
        for c, h, r in zip(pairs["chosen"], pairs["hand"], ratios, strict=True):
            print(f"  chosen {c * 1e3:8.3f} ms   hand {h * 1e3:8.3f} ms   ratio {r:.3f}")
        print(f"  median ratio chosen / hand: {statistics.median(ratios):.3f}")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        chosen_here.save(out / "placement.json", scene=scene.name, mode=cal.mode)
        write_json(out / "place.json", report)
        print(f"\nwrote {out / 'placement.json'} (give it back with --placement)")
    return 0


def resolve_placement(
    value: str | None,
    scene: Scene,
    mode: str | None,
    workers: int,
    phases: str = "all",
    device: Any = None,
):
    """``--placement``: None (the seed's pinned graph), ``hand``, ``auto`` (calibrate on
    ``device`` with ``workers`` workers, default the default device, and search on this
    machine now) or a placement file."""
    if value is None:
        return None, None
    if value == "hand":
        return "hand", None
    if value == "auto":
        cal = calibrate_scene(scene, mode, workers, device=device, phases=phases)
        choice = search(cal, load_machine("this-machine"))
        return choice.chosen.placement, choice
    return Placement.load(value), None
