"""What-if replay of recorded runs: machine presets, ``hetsim replay`` and the predicted
panels of ``hetsim figure4 --predict``.

A recorded timeline (``hetsim run``, ``hetsim figure4``) is fitted with a cost model
(``profiles.costmodel.fit_costs``) and replayed by ``taskgraph.replay.ReplayExecutor`` on
a machine: a preset below, or a JSON/TOML file with ``taskgraph.replay.Machine``'s
fields. See ``docs/replay.md``.

Presets (speed factors are relative to the recorded machine: 1.0 keeps its processors)
------------------------------------------------------------------------------------------
========================  ===================================================================
``this-machine``          the machine hetsim runs on: ``host_cores`` = its cores, PoCL's CPU
                          device on ``device_host_threads`` = PoCL's thread cap of them
                          (``POCL_MAX_PTHREAD_COUNT``, default every core), zero-copy; the
                          link as fitted from the recording, else the 2-core development
                          machine's, :data:`THIS_MACHINE_LINK` (fitted from copy-mode runs).
``apu``                   an APU like the seed's AMD A8-3510MX: 4 CPU cores, the GPU on the
                          same die with its own shader cores (``device_host_threads`` = 0),
                          one shared DRAM (zero-copy); a copy (copy mode) is a DRAM-to-DRAM
                          copy at 8 GB/s + 10 µs (it reads and writes the one DRAM, so at
                          most half of dual-channel DDR3-1600's 25.6 GB/s peak; a third is
                          an assumption, not a measurement).
``pcie2-x16``             a discrete GPU over PCIe 2.0 x16: 5 GT/s x 16 lanes, 8b/10b = 8 GB/s
                          per direction in theory, 6 GB/s with pinned memory in practice;
                          10 µs per copy (command submission and DMA set-up); no zero-copy;
                          a quad-core host (4 cores).
``pcie4-x16``             a discrete GPU over PCIe 4.0 x16: 16 GT/s x 16, 128b/130b =
                          31.5 GB/s in theory, 25 GB/s pinned in practice; 8 µs per copy; no
                          zero-copy; an 8-core host.
``seed-apu``              ``apu`` with the seed's processors relative to the development
                          machine: CPU work 0.4x as fast, the device 0.066x (docs/replay.md
                          says how these were chosen), 3 CPU workers as in the seed.
``seed-pcie2``            ``pcie2-x16`` with the same processors as ``seed-apu``.
========================  ===================================================================

Each preset but ``this-machine`` is a machine file in ``sim_tasks/studies/machines/``
(:data:`MACHINE_DIR`), named by its stem.
"""

from __future__ import annotations

import argparse
import functools
import os
import warnings
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from profiles import (
    Recorder,
    Timeline,
    default_skip_steps,
    save_chrome_trace,
    step_summary,
    write_report,
)
from profiles.costmodel import FittedCosts, fit_costs
from taskgraph import GraphError
from taskgraph.replay import (
    MEMORY_MODES,
    ZERO_COPY_MODES,
    Link,
    Machine,
    MachineError,
    ReplayExecutor,
    inserted_rows,
    plan_replay,
    recorded_memory,
    replay_memory,
)

from ..app.outputs import write_json
from ..errors import InputFileError, OptionError
from ..model.scene import Scene, SceneError, load_scene

#: The 2-core development machine's copies (PoCL's CPU device: a memcpy within one DRAM),
#: least squares over 84 copies (1 kB to 560 kB) of copy-mode runs of the paper scene,
#: a 20,000-disc version of it and a 250-disc scene: see docs/replay.md.
THIS_MACHINE_LINK = Link(bandwidth_gb_s=15.8, latency_us=0.1)

#: The preset machines' files, one per preset named by its stem (``this-machine`` aside:
#: it is read from the machine hetsim runs on).
MACHINE_DIR = Path(__file__).resolve().parent / "machines"


def _pocl_threads(cores: int) -> int:
    try:
        return max(1, min(cores, int(os.environ.get("POCL_MAX_PTHREAD_COUNT", cores))))
    except ValueError:
        return cores


def this_machine() -> Machine:
    """The machine hetsim runs on, with PoCL's CPU device sharing its cores."""
    cores = os.cpu_count() or 1
    return Machine(
        name="this-machine",
        host_cores=cores,
        device_host_threads=_pocl_threads(cores),
        zero_copy=True,
        description=(
            f"this machine: {cores} core(s) shared by the CPU workers, the control thread "
            "and PoCL's CPU device"
        ),
        source=(
            "os.cpu_count() and POCL_MAX_PTHREAD_COUNT; link as fitted from the recording, "
            f"else {THIS_MACHINE_LINK.bandwidth_gb_s} GB/s + {THIS_MACHINE_LINK.latency_us} us "
            "fitted on the 2-core development machine"
        ),
    )


@functools.cache
def _file_presets() -> dict[str, Machine]:
    """The presets in :data:`MACHINE_DIR`, by file stem, in name order."""
    out = {}
    for path in sorted(MACHINE_DIR.glob("*.toml")):
        machine = Machine.load(path)
        if machine.name != path.stem:
            raise MachineError(
                f"machine file {str(path)!r}: name {machine.name!r} is not the file's stem"
            )
        out[path.stem] = machine
    return out


def presets() -> dict[str, Machine]:
    """Every preset by name: ``this-machine`` read from this machine now, then the files
    of :data:`MACHINE_DIR`."""
    return {"this-machine": this_machine(), **_file_presets()}


def preset_names() -> list[str]:
    return list(presets())


def load_machine(name_or_path: str | Path | Machine) -> Machine:
    """A preset by name or a machine file (``.json`` / ``.toml``); raises
    :class:`~taskgraph.errors.MachineError` naming the bad preset, file, field or value."""
    if isinstance(name_or_path, Machine):
        return name_or_path
    known = presets()
    if str(name_or_path) in known:
        return known[str(name_or_path)]
    path = Path(name_or_path)
    if path.suffix not in (".json", ".toml"):
        raise MachineError(
            f"no machine {str(name_or_path)!r}: not a preset ({', '.join(known)}) "
            "and not a .json or .toml file"
        )
    return Machine.load(path)


def recorded_on(timeline: Timeline) -> Machine:
    """The machine a timeline was recorded on, as far as the fit needs it: PoCL's CPU
    device shares this machine's cores (:func:`this_machine`); any other device is
    assumed to have processors of its own and the threads a core each."""
    device = timeline.run.device or ""
    if "Portable Computing Language" in device or device.lower().startswith("pocl"):
        return this_machine()
    return Machine(name="recorded", host_cores=None, device_host_threads=0)


def fit_timeline(timeline: Timeline, variability: str = "median", seed: int = 0) -> FittedCosts:
    """The cost model of a recorded timeline, with the host sharing of
    :func:`recorded_on`."""
    rec = recorded_on(timeline)
    costs = fit_costs(
        timeline, host_cores=rec.host_cores, device_host_threads=rec.device_host_threads
    )
    return costs.with_variability(variability, seed)


_GRAPHS: dict[tuple, tuple[dict, dict[str, float]]] = {}


def _simulation_graph(
    scene: Scene, workers: int, mode: str, layout: Any = None
) -> tuple[dict, dict[str, float]]:
    """The step graph of ``scene`` for ``workers`` workers, as ``describe_graph`` writes it
    into a timeline, and its tasks' cost hints (s). Built without a device
    (``sim_tasks.model.stepgraph``) with the recorded run's ``layout`` (a
    ``DeviceLayout``; None: a CPU device's on one unit); ``mode`` does not change it (the
    replay plans the mode's tasks). Kept per scene, worker count and layout."""
    from ..model.stepgraph import StepGraph

    key = (
        scene.name,
        scene.n_small,
        scene.n_large,
        scene.sort,
        tuple(scene.box_size),
        scene.small_radius,
        scene.precision,
        workers,
        layout,
    )
    if key not in _GRAPHS:
        steps = StepGraph(scene, cpu_workers=workers, layout=layout)
        _GRAPHS[key] = (steps.describe(), {t.name: t.cost_hint for t in steps.graph})
    return _GRAPHS[key]


def recorded_layout(recorded: Any) -> Any:
    """The ``DeviceLayout`` a run (a ``profiles.RunDescription``) built its step graph
    with: the one it recorded (``grid_layout``), else read off its handles."""
    from ..model.layout import DeviceLayout

    try:
        return DeviceLayout.recorded(recorded.grid_layout, recorded.handles)
    except GraphError as exc:
        raise InputFileError(f"the timeline's run: {exc}") from None


def _scene_for(timeline: Timeline, scene: Scene | str | Path | None) -> Scene:
    if isinstance(scene, Scene):
        return scene
    name = scene if scene is not None else timeline.run.scene
    assert name is not None  # called only when the timeline records a scene
    try:
        loaded = load_scene(name)
    except SceneError as exc:
        raise SceneError(
            f"the step graph for another worker count is rebuilt from the recorded scene: {exc}"
            " (pass the scene's TOML file with --scene)"
        ) from None
    particles = timeline.run.particles
    if particles and (particles.small, particles.large) != (loaded.n_small, loaded.n_large):
        raise SceneError(
            f"scene {name!r} has {loaded.n_small} + {loaded.n_large} discs, the recording "
            f"{particles.small} + {particles.large}: pass the recorded scene"
        )
    return loaded


def replay_timeline(
    timeline: Timeline,
    machine: Machine | str | Path,
    mode: str | None = None,
    steps: int | None = None,
    *,
    cpu_workers: int | None = None,
    scene: Scene | str | Path | None = None,
    variability: str = "steps",
    seed: int = 0,
    costs: FittedCosts | None = None,
) -> Timeline:
    """Predict ``timeline``'s run on ``machine`` (a :class:`Machine`, preset name or file).

    Args:
        timeline: a recorded threaded run whose description has the graph's ``structure``.
        machine: where to replay it.
        mode: memory mode ``shared`` (the best zero-copy memory: the recording's zero-copy
            mechanism, else ``mapped``; ``taskgraph.replay.replay_memory``), ``mapped``
            (zero-copy through maps), ``svm`` (zero-copy with no maps) or ``copy``
            (default: the recorded one, or ``copy`` on a machine without zero-copy
            memory).
        steps: steps to replay (default: as many as were recorded).
        cpu_workers: worker count (default: the machine's, else the recorded one). For a
            simulation run with another count than recorded, the step graph is rebuilt
            for it from the scene (``scene``, default the recorded preset) and the costs
            of its split task families are rescaled (``FittedCosts.repartitioned``).
        variability: ``steps`` (each replayed step takes every task's cost and the
            overheads from one recorded step drawn at random, reproducibly from ``seed``:
            the predicted steps vary as the recorded ones did, slow steps included),
            ``sample`` (each task's cost is drawn from its own recorded spread,
            independently) or ``median`` (every task costs its median every step).
        seed: the draws' seed.
        costs: a fitted cost model to use instead of fitting ``timeline``.

    Returns the predicted timeline (``run.predicted`` true, ``run.machine``,
    ``run.replay`` with the recording's facts, the link's source and any task the
    cost model had no figure for).
    """
    machine = load_machine(machine)
    recorded = timeline.run
    if recorded.structure is None:
        raise InputFileError(
            "the timeline's run description has no graph structure: it was recorded before "
            "timelines carried their graph; record it again"
        )
    recorded_mode = recorded_memory(recorded.memory or "host")
    # What the recording's device really did: maps on a device without host-unified
    # memory copied whole handles (older timelines lack the field: go by the mode).
    recorded_zero_copy = (
        recorded.zero_copy if recorded.zero_copy is not None else recorded_mode in ZERO_COPY_MODES
    )
    if mode is None:
        zero_copy_recorded = recorded_mode in ZERO_COPY_MODES
        mode = recorded_mode if (machine.zero_copy or not zero_copy_recorded) else "copy"
    asked_mode, mode = mode, replay_memory(mode, recorded_mode)
    if (
        mode == "mapped"
        and recorded_mode == "mapped"
        and not recorded_zero_copy
        and machine.map_us is None
    ):
        warnings.warn(
            f"the recording's maps copied whole handles ({recorded.device} has no "
            "host-unified memory): its map costs are copy costs; give the machine a map_us "
            "to predict zero-copy maps",
            stacklevel=2,
        )
    if mode not in MEMORY_MODES:
        raise OptionError(
            f"mode must be one of {', '.join(('shared', *MEMORY_MODES))}, got {mode!r}"
        )
    if mode in ZERO_COPY_MODES and not machine.zero_copy:
        raise MachineError(
            f"machine {machine.name!r} has no zero-copy memory (zero_copy = false): "
            "replay it in copy mode"
        )
    if costs is None:
        try:
            costs = fit_timeline(timeline, variability, seed)
        except ValueError as exc:
            raise InputFileError(f"cannot fit a cost model to the timeline: {exc}") from None
    recorded_workers = recorded.cpu_workers or 1
    workers = cpu_workers or machine.cpu_workers or recorded_workers
    machine = replace(machine, cpu_workers=workers)
    description, hints = recorded.structure, None
    rebuilt = False
    estimated: dict[str, float] = {}
    if workers != recorded_workers and recorded.scene is not None:
        loaded = _scene_for(timeline, scene)
        layout = recorded_layout(recorded)
        built = _simulation_graph(loaded, recorded_workers, mode, layout)[0]
        _check_same_graph(recorded.structure, built)
        description, hints = _simulation_graph(loaded, workers, mode, layout)
        # a split family's parts: a fixed call cost, the bytes each touches over the
        # recording machine's memory copies (the fitted link, else this machine's) and
        # a share of the family's compute (a family the recording lacks: none)
        memory_bw = (costs.link or THIS_MACHINE_LINK).bandwidth_gb_s
        try:
            costs, estimated = costs.repartitioned(recorded.structure, description, memory_bw)
        except ValueError as exc:  # a cost model given for another graph
            raise InputFileError(
                f"cannot rebuild the costs for cpu_workers={workers}: {exc}"
            ) from None
        rebuilt = True
    link_source = "machine" if machine.link is not None else "recording"
    if mode == "copy" and machine.link is None and costs.link is None:
        machine = replace(machine, link=THIS_MACHINE_LINK)
        link_source = (
            f"{costs.link_note}; took the development machine's link "
            f"({THIS_MACHINE_LINK.bandwidth_gb_s} GB/s + {THIS_MACHINE_LINK.latency_us} us)"
        )
    hints = _hints(description, costs, hints)
    plan = plan_replay(description, mode, hints)
    recorder = Recorder()
    executor = ReplayExecutor(machine, costs, recorder)
    recorded_steps = [(e - s) * 1e-6 for _, s, e in timeline.steps]
    # The recording's facts the replay keeps (RunDescription field names).
    kept = {"scene": recorded.scene, "dt_s": recorded.dt_s, "precision": recorded.precision}
    run_meta: dict[str, Any] = {k: v for k, v in kept.items() if v is not None}
    if recorded.particles is not None:
        run_meta["particles"] = asdict(recorded.particles)
    run_meta.update(
        {
            "mode": asked_mode,
            "memory": mode,
            "device": f"{machine.name} (predicted)",
            "recorded_device": recorded.device,
            "graph": description,
            "inserted": inserted_rows(plan.inserted),
            "replay": {
                "recorded_mode": recorded_mode,
                "recorded_zero_copy": recorded_zero_copy,
                "recorded_device_memory": recorded.device_memory,
                "recorded_cpu_workers": recorded_workers,
                "recorded_steps": len(timeline.steps),
                "recorded_step_ms_median": float(np.median(recorded_steps))
                if recorded_steps
                else None,
                "graph_rebuilt_for_workers": rebuilt,
                # µs: tasks of families the recording lacks, estimated from their bytes
                "estimated_us": estimated,
                "link_source": link_source,
                # which cost term each inserted task's dispatch takes (none is free)
                "dispatch_terms": {
                    t.name: costs.dispatch_term(t.name, t.kind) for t in plan.inserted
                },
                "variability": costs.variability,
                "cost_model": costs.summary(),
            },
        }
    )
    executor.run(plan.graph, steps=len(timeline.steps) if steps is None else steps, meta=run_meta)
    out = recorder.timeline()
    replayed = {
        **(out.run.replay or {}),
        "unmodelled": dict(executor.unmodelled),
        "cpu_slowdown": costs.slowdown_note(executor.cpu_slowdown, machine),
    }
    out.run = replace(out.run, replay=replayed)
    return out


def _check_same_graph(recorded: dict, rebuilt: dict) -> None:
    """Raise :class:`~sim_tasks.errors.InputFileError` when this hetsim builds another
    step graph for the recorded scene and worker count than the one recorded (a recording
    from another version): the graph for a new worker count would not be the recorded
    run's."""
    keys = ("name", "affinity", "reads", "writes", "after")

    def rows(description: dict) -> list[tuple]:
        return [
            tuple(tuple(t[k]) if isinstance(t[k], list) else t[k] for k in keys)
            for t in description["tasks"]
        ]

    old, new = rows(recorded), rows(rebuilt)
    if old == new:
        return
    only_old = sorted({r[0] for r in old} - {r[0] for r in new})
    only_new = sorted({r[0] for r in new} - {r[0] for r in old})
    changed = [a[0] for a, b in zip(old, new, strict=False) if a != b and a[0] == b[0]]
    raise InputFileError(
        "this hetsim builds another step graph for the recorded scene than the recording's "
        f"(only recorded: {only_old or '-'}; only rebuilt: {only_new or '-'}; changed: "
        f"{changed[:3] or '-'}): record the run again to replay it with another worker count"
    )


def _hints(description: dict, costs: FittedCosts, hints: dict[str, float] | None) -> dict:
    """Cost hints (s) for the first replayed step's priorities: the fitted medians where
    the model has the task, else the simulation's own hints."""
    out = dict(hints or {})
    for t in description["tasks"]:
        tc = costs.tasks.get(t["name"])
        if tc is not None:
            out[t["name"]] = tc.median_us * 1e-6
    return out


# -- hetsim replay (its options are in sim_tasks.app.cli) -------------------------------
def cmd_replay(args: argparse.Namespace) -> int:
    """``hetsim replay``: writes ``timeline.json`` (predicted), ``trace.json``,
    ``report.html`` (recorded above predicted) and ``summary.json`` under ``--out``."""
    try:
        recorded = Timeline.load(args.timeline)
    except FileNotFoundError:
        raise InputFileError(f"timeline file {args.timeline!r} does not exist") from None
    except (ValueError, KeyError) as exc:
        raise InputFileError(f"{args.timeline}: {exc}") from None
    machine = load_machine(args.machine)
    predicted = replay_timeline(
        recorded,
        machine,
        mode=args.mode,
        steps=args.steps,
        cpu_workers=args.cpu_workers,
        scene=args.scene,
        variability=args.variability,
    )
    out = Path(args.out)
    predicted.save(out / "timeline.json")
    save_chrome_trace(predicted, out / "trace.json")
    label_rec = f"recorded: {recorded.run.memory}, {recorded.run.cpu_workers} worker(s)"
    label_pred = (
        f"predicted on {machine.name}: {predicted.run.memory}, "
        f"{predicted.run.cpu_workers} worker(s)"
    )
    write_report(
        [(label_rec, recorded), (label_pred, predicted)],
        out / "report.html",
        title=f"hetsim replay: {recorded.graph} on {machine.name}",
        follows={label_pred: label_rec},
    )
    summary = replay_summary(recorded, predicted)
    write_json(out / "summary.json", summary)
    rec, pred = summary["recorded"]["step_ms"], summary["predicted"]["step_ms"]
    print(
        f"recorded  {summary['recorded']['memory']:<7} {summary['recorded']['cpu_workers']} "
        f"worker(s): median step {rec['median']:.3f} ms (p10 {rec['p10']:.3f}, "
        f"p90 {rec['p90']:.3f})"
    )
    print(
        f"predicted {summary['predicted']['memory']:<7} {summary['predicted']['cpu_workers']} "
        f"worker(s) on {machine.name}: median step {pred['median']:.3f} ms "
        f"(p10 {pred['p10']:.3f}, p90 {pred['p90']:.3f})"
    )
    unmodelled = (predicted.run.replay or {}).get("unmodelled")
    if unmodelled:
        print(f"no recorded cost for: {', '.join(sorted(unmodelled))} (cost hints used)")
    print(f"CPU tasks: {(predicted.run.replay or {}).get('cpu_slowdown', 'processor sharing')}")
    print(f"\nwrote {out / 'timeline.json'}, trace.json, report.html and summary.json")
    return 0


def replay_summary(recorded: Timeline, predicted: Timeline) -> dict[str, Any]:
    """``summary.json`` of a replay: step-time percentiles (ms) of both timelines, warm-up
    steps left out (:func:`profiles.default_skip_steps`), and the machine."""

    def part(tl: Timeline) -> dict[str, Any]:
        stats = step_summary(tl, skip_steps=default_skip_steps(tl))
        return {
            "memory": tl.run.memory,
            "cpu_workers": tl.run.cpu_workers,
            "steps_measured": stats["steps_measured"],
            "step_ms": stats["step_ms"],
            "phases_ms": dict(sorted(stats["phases_ms"].items(), key=lambda kv: -kv[1])),
        }

    rec, pred = part(recorded), part(predicted)
    return {
        "machine": predicted.run.machine,
        "recorded": rec,
        "predicted": pred,
        "predicted_over_recorded": pred["step_ms"]["median"] / rec["step_ms"]["median"],
        "replay": predicted.run.replay,
    }


# -- hetsim figure4 --predict --------------------------------------------------------------
def predicted_panels(measured: dict[str, Timeline], preset: str | Path | Machine) -> list:
    """Panels ``(label, predicted timeline)`` for ``hetsim figure4 --predict PRESET``: each
    measured mode replayed on the machine in the same mode, and in copy mode only when the
    machine has no zero-copy memory (from the copy recording, else the shared one). Each
    predicted timeline's ``run.replay["recorded_from"]`` names the measured mode it
    was replayed from (the report draws it at that recording's step)."""
    machine = load_machine(preset)
    panels: list[tuple[str, Timeline]] = []
    modes = [m for m in ("shared", "copy") if m in measured]
    wanted = modes if machine.zero_copy else ["copy"]
    letters = "cdefghijklmnopqrstuvwxyz"
    for mode in wanted:
        source_mode = next((m for m in (mode, "copy", "shared") if m in measured), None)
        if source_mode is None:
            continue
        source = measured[source_mode]
        predicted = replay_timeline(source, machine, mode=mode)
        (predicted.run.replay or {})["recorded_from"] = source_mode
        label = f"({letters[len(panels)]}) {mode} memory, predicted on {machine.name}"
        panels.append((label, predicted))
    return panels


def figure4_predictions(
    out: str | Path,
    presets_wanted: list[str],
    step: str | int = "median",
    extent_ms: float | None = None,
) -> dict[str, Any]:
    """After ``run_figure4(scene, out)``: replay ``out/<mode>/timeline.json`` on each
    machine of ``presets_wanted`` and write ``out/figure4.html`` again with the predicted
    panels under the measured ones, ``out/predicted/<machine>-<mode>/timeline.json`` and
    ``trace.json``, and a ``predicted`` entry in ``out/summary.json``. Returns that entry
    (per machine and mode, the predicted ``step_ms``)."""
    import json

    out = Path(out)
    measured = {
        mode: Timeline.load(out / mode / "timeline.json")
        for mode in ("shared", "copy")
        if (out / mode / "timeline.json").exists()
    }
    if not measured:
        raise InputFileError(f"no measured timelines under {out} (run figure4 first)")
    panels = [(f"({'ab'[i]}) {mode} memory", tl) for i, (mode, tl) in enumerate(measured.items())]
    label_of = {mode: label for (label, _), mode in zip(panels, measured, strict=True)}
    follows: dict[str, str] = {}
    entry: dict[str, Any] = {}
    for name in presets_wanted:
        extra = predicted_panels(measured, name)
        for label, tl in extra:
            letter = "abcdefghijklmnopqrstuvwxyz"[len(panels)]
            label = f"({letter}) " + label.split(") ", 1)[1]
            panels.append((label, tl))
            follows[label] = label_of[(tl.run.replay or {})["recorded_from"]]
            machine = (tl.run.machine or {})["name"]
            mode = "shared" if tl.run.memory in ZERO_COPY_MODES else tl.run.memory
            folder = out / "predicted" / f"{machine}-{mode}"
            tl.save(folder / "timeline.json")
            save_chrome_trace(tl, folder / "trace.json")
            entry.setdefault(machine, {})[mode] = {
                "step_ms": step_summary(tl, skip_steps=default_skip_steps(tl))["step_ms"]
            }
    scene = next(iter(measured.values())).run.scene or ""
    write_report(
        panels,
        out / "figure4.html",
        step=step,
        extent_ms=extent_ms,
        title=f"hetsim Figure 4: {scene}, measured and predicted",
        follows=follows,
    )
    summary_path = out / "summary.json"
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        summary["predicted"] = entry
        write_json(summary_path, summary)
    return entry
