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
"""

from __future__ import annotations

import argparse
import os
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from profiles import Recorder, Timeline, save_chrome_trace, step_summary, write_report
from profiles.costmodel import FittedCosts, fit_costs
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
from taskgraph.scheduler import describe_graph

from ..errors import InputFileError, OptionError
from ..model.scene import Scene, SceneError, load_scene

#: The 2-core development machine's copies (PoCL's CPU device: a memcpy within one DRAM),
#: least squares over 84 copies (1 kB to 560 kB) of copy-mode runs of the paper scene,
#: a 20,000-disc version of it and a 250-disc scene: see docs/replay.md.
THIS_MACHINE_LINK = Link(bandwidth_gb_s=15.8, latency_us=0.1)

#: How a family of tasks' work changes with its number of parts when the step graph is
#: rebuilt for another worker count (see ``FittedCosts.repartitioned``): each merge slice
#: sums every group's local buffer over its rows, so its work stays the same per part.
FAMILY_SCALING = {"merge": 1.0}

#: The seed's processors relative to the 2-core development machine (docs/replay.md).
SEED_CPU_SPEED = 0.4
SEED_GPU_SPEED = 0.066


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


APU = Machine(
    name="apu",
    host_cores=4,
    device_host_threads=0,
    zero_copy=True,
    link=Link(bandwidth_gb_s=8.0, latency_us=10.0),
    description="an APU: 4 CPU cores and a GPU on one die sharing one DRAM (zero-copy)",
    source=(
        "the seed's AMD A8-3510MX (4 cores, Radeon HD 6620G on die); copies within DRAM at "
        "8 GB/s, an assumed third of dual-channel DDR3-1600's 25.6 GB/s peak"
    ),
)
PCIE2_X16 = Machine(
    name="pcie2-x16",
    host_cores=4,
    device_host_threads=0,
    zero_copy=False,
    link=Link(bandwidth_gb_s=6.0, latency_us=10.0),
    description="a discrete GPU over PCIe 2.0 x16 on a quad-core host",
    source=(
        "PCIe 2.0: 5 GT/s x 16 lanes, 8b/10b coding = 8 GB/s per direction; ~6 GB/s "
        "measured with pinned memory; ~10 us per copy command"
    ),
)
PCIE4_X16 = Machine(
    name="pcie4-x16",
    host_cores=8,
    device_host_threads=0,
    zero_copy=False,
    link=Link(bandwidth_gb_s=25.0, latency_us=8.0),
    description="a discrete GPU over PCIe 4.0 x16 on an 8-core host",
    source=(
        "PCIe 4.0: 16 GT/s x 16 lanes, 128b/130b coding = 31.5 GB/s per direction; ~25 GB/s "
        "measured with pinned memory; ~8 us per copy command"
    ),
)
SEED_APU = replace(
    APU,
    name="seed-apu",
    cpu_workers=3,
    cpu_speed=SEED_CPU_SPEED,
    gpu_speed=SEED_GPU_SPEED,
    description="the seed's AMD A8-3510MX APU relative to the 2-core development machine",
    source=APU.source + "; speed factors: docs/replay.md",
)
SEED_PCIE2 = replace(
    PCIE2_X16,
    name="seed-pcie2",
    cpu_workers=3,
    cpu_speed=SEED_CPU_SPEED,
    gpu_speed=SEED_GPU_SPEED,
    description="the seed's processors with the GPU on PCIe 2.0 x16 instead of on die",
    source=PCIE2_X16.source + "; speed factors: docs/replay.md",
)


def presets() -> dict[str, Machine]:
    """Every preset by name (``this-machine`` read from this machine now)."""
    return {
        "this-machine": this_machine(),
        "apu": APU,
        "pcie2-x16": PCIE2_X16,
        "pcie4-x16": PCIE4_X16,
        "seed-apu": SEED_APU,
        "seed-pcie2": SEED_PCIE2,
    }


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
    device = str(timeline.meta.get("device") or "")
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


def _simulation_graph(scene: Scene, workers: int, mode: str) -> tuple[dict, dict[str, float]]:
    """The step graph of ``scene`` for ``workers`` workers, as ``describe_graph`` writes it
    into a timeline, and its tasks' cost hints (s). Building it opens the OpenCL device
    and builds the kernels (about a second), so it is kept per scene and worker count."""
    from ..model.simulation import Simulation

    mode = "copy" if mode == "copy" else "mapped"  # mapped: allowed on every device
    key = (
        scene.name,
        scene.n_small,
        scene.n_large,
        scene.sort,
        tuple(scene.box_size),
        scene.small_radius,
        workers,
        mode,
    )
    if key not in _GRAPHS:
        sim = Simulation(scene, cpu_workers=workers, mode=mode)
        _GRAPHS[key] = (
            describe_graph(sim.graph, sim.data),
            {t.name: t.cost_hint for t in sim.graph},
        )
    return _GRAPHS[key]


def _scene_for(timeline: Timeline, scene: Scene | str | Path | None) -> Scene:
    if isinstance(scene, Scene):
        return scene
    name = scene if scene is not None else timeline.meta.get("scene")
    assert name is not None  # called only when the timeline records a scene
    try:
        loaded = load_scene(name)
    except SceneError as exc:
        raise SceneError(
            f"the step graph for another worker count is rebuilt from the recorded scene: {exc}"
            " (pass the scene's TOML file with --scene)"
        ) from None
    particles = timeline.meta.get("particles")
    if particles and (particles.get("small"), particles.get("large")) != (
        loaded.n_small,
        loaded.n_large,
    ):
        raise SceneError(
            f"scene {name!r} has {loaded.n_small} + {loaded.n_large} discs, the recording "
            f"{particles.get('small')} + {particles.get('large')}: pass the recorded scene"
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
        timeline: a recorded threaded run with ``meta["graph"]``.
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
            of its split task families are rescaled (:data:`FAMILY_SCALING`).
        variability: ``steps`` (each replayed step takes every task's cost and the
            overheads from one recorded step drawn at random, reproducibly from ``seed``:
            the predicted steps vary as the recorded ones did, slow steps included),
            ``sample`` (each task's cost is drawn from its own recorded spread,
            independently) or ``median`` (every task costs its median every step).
        seed: the draws' seed.
        costs: a fitted cost model to use instead of fitting ``timeline``.

    Returns the predicted timeline (``meta["predicted"]`` true, ``meta["machine"]``,
    ``meta["replay"]`` with the recording's facts, the link's source and any task the
    cost model had no figure for).
    """
    machine = load_machine(machine)
    meta = timeline.meta
    if "graph" not in meta or "tasks" not in meta:
        raise InputFileError(
            "the timeline has no meta['graph']: it was recorded before timelines carried "
            "their graph; record it again"
        )
    recorded_mode = recorded_memory(meta.get("memory", "host"))
    # What the recording's device really did: maps on a device without host-unified
    # memory copied whole handles (older timelines lack the field: go by the mode).
    recorded_zero_copy = bool(meta.get("zero_copy", recorded_mode in ZERO_COPY_MODES))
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
            f"the recording's maps copied whole handles ({meta.get('device')} has no "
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
    recorded_workers = int(meta.get("cpu_workers") or 1)
    workers = cpu_workers or machine.cpu_workers or recorded_workers
    machine = replace(machine, cpu_workers=workers)
    description, hints = meta["graph"], None
    rebuilt = False
    if workers != recorded_workers and "scene" in meta:
        loaded = _scene_for(timeline, scene)
        _check_same_graph(meta["graph"], _simulation_graph(loaded, recorded_workers, mode)[0])
        description, hints = _simulation_graph(loaded, workers, mode)
        costs = costs.repartitioned([t["name"] for t in description["tasks"]], FAMILY_SCALING)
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
    run_meta: dict[str, Any] = {
        k: meta[k] for k in ("scene", "particles", "dt", "dt_s", "precision") if k in meta
    }
    run_meta.update(
        {
            "mode": asked_mode,
            "memory": mode,
            "device": f"{machine.name} (predicted)",
            "recorded_device": meta.get("device"),
            "graph": description,
            "inserted": inserted_rows(plan.inserted),
            "replay": {
                "recorded_mode": recorded_mode,
                "recorded_zero_copy": recorded_zero_copy,
                "recorded_device_memory": meta.get("device_memory"),
                "recorded_cpu_workers": recorded_workers,
                "recorded_steps": len(timeline.steps),
                "recorded_step_ms_median": float(np.median(recorded_steps))
                if recorded_steps
                else None,
                "graph_rebuilt_for_workers": rebuilt,
                "link_source": link_source,
                "variability": costs.variability,
                "cost_model": costs.summary(),
            },
        }
    )
    executor.run(plan.graph, steps=len(timeline.steps) if steps is None else steps, meta=run_meta)
    out = recorder.timeline()
    out.meta["replay"]["unmodelled"] = dict(executor.unmodelled)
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


# -- hetsim replay -------------------------------------------------------------------------
def _positive(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {n}")
    return n


def add_replay_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``hetsim replay`` to the ``hetsim`` command's subparsers."""
    rep = subparsers.add_parser(
        "replay", help="predict a recorded run on another machine, memory mode or worker count"
    )
    rep.add_argument("timeline", help="a recorded timeline.json")
    rep.add_argument(
        "--machine",
        required=True,
        help=f"a preset ({', '.join(preset_names())}) or a .json/.toml machine file",
    )
    rep.add_argument(
        "--mode",
        choices=["shared", "mapped", "svm", "copy"],
        default=None,
        help="memory mode to predict: shared (the best zero-copy: the recording's "
        "mechanism, else mapped), mapped (zero-copy through maps), svm (zero-copy, no "
        "maps) or copy (default: the recorded one; copy without zero-copy)",
    )
    rep.add_argument(
        "--cpu-workers", type=_positive, default=None, help="worker count (default: recorded)"
    )
    rep.add_argument("--steps", type=_positive, default=None, help="default: as recorded")
    rep.add_argument(
        "--scene",
        default=None,
        help="the recorded scene (preset or TOML), to rebuild the step graph for another "
        "worker count when it is not a preset",
    )
    rep.add_argument(
        "--variability",
        choices=["steps", "sample", "median"],
        default="steps",
        help="each replayed step costs what a recorded step drawn at random did (default), "
        "each task a draw from its own spread, or its median",
    )
    rep.add_argument("--out", required=True, help="output folder")
    return rep


def cmd_replay(args: argparse.Namespace) -> int:
    """``hetsim replay``: writes ``timeline.json`` (predicted), ``trace.json``,
    ``report.html`` (recorded above predicted) and ``summary.json`` under ``--out``."""
    from ..app.runner import write_json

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
    label_rec = (
        f"recorded: {recorded.meta.get('memory', '')}, {recorded.meta.get('cpu_workers')} worker(s)"
    )
    label_pred = (
        f"predicted on {machine.name}: {predicted.meta['memory']}, "
        f"{predicted.meta['cpu_workers']} worker(s)"
    )
    write_report(
        [(label_rec, recorded), (label_pred, predicted)],
        out / "report.html",
        title=f"hetsim replay: {recorded.graph} on {machine.name}",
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
    unmodelled = predicted.meta["replay"].get("unmodelled")
    if unmodelled:
        print(f"no recorded cost for: {', '.join(sorted(unmodelled))} (cost hints used)")
    print(f"\nwrote {out / 'timeline.json'}, trace.json, report.html and summary.json")
    return 0


def replay_summary(recorded: Timeline, predicted: Timeline) -> dict[str, Any]:
    """``summary.json`` of a replay: step-time percentiles (ms) of both timelines, warm-up
    step left out, and the machine."""

    def part(tl: Timeline) -> dict[str, Any]:
        skip = min(s for s, _, _ in tl.steps) + 1 if len(tl.steps) > 2 else 0
        stats = step_summary(tl, skip_steps=skip)
        return {
            "memory": tl.meta.get("memory"),
            "cpu_workers": tl.meta.get("cpu_workers"),
            "steps_measured": stats["steps_measured"],
            "step_ms": stats["step_ms"],
            "phases_ms": dict(sorted(stats["phases_ms"].items(), key=lambda kv: -kv[1])),
        }

    rec, pred = part(recorded), part(predicted)
    return {
        "machine": predicted.meta.get("machine"),
        "recorded": rec,
        "predicted": pred,
        "predicted_over_recorded": pred["step_ms"]["median"] / rec["step_ms"]["median"],
        "replay": predicted.meta.get("replay"),
    }


# -- hetsim figure4 --predict --------------------------------------------------------------
def predicted_panels(measured: dict[str, Timeline], preset: str | Path | Machine) -> list:
    """Panels ``(label, predicted timeline)`` for ``hetsim figure4 --predict PRESET``: each
    measured mode replayed on the machine in the same mode, and in copy mode only when the
    machine has no zero-copy memory (from the copy recording, else the shared one)."""
    machine = load_machine(preset)
    panels: list[tuple[str, Timeline]] = []
    modes = [m for m in ("shared", "copy") if m in measured]
    wanted = modes if machine.zero_copy else ["copy"]
    letters = "cdefghijklmnopqrstuvwxyz"
    for mode in wanted:
        source = measured.get(mode) or measured.get("copy") or measured.get("shared")
        if source is None:
            continue
        predicted = replay_timeline(source, machine, mode=mode)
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
    entry: dict[str, Any] = {}
    for name in presets_wanted:
        extra = predicted_panels(measured, name)
        for label, tl in extra:
            letter = "abcdefghijklmnopqrstuvwxyz"[len(panels)]
            label = f"({letter}) " + label.split(") ", 1)[1]
            panels.append((label, tl))
            machine = tl.meta["machine"]["name"]
            mode = "shared" if tl.meta["memory"] in ZERO_COPY_MODES else tl.meta["memory"]
            folder = out / "predicted" / f"{machine}-{mode}"
            tl.save(folder / "timeline.json")
            save_chrome_trace(tl, folder / "trace.json")
            skip = min(s for s, _, _ in tl.steps) + 1 if len(tl.steps) > 2 else 0
            entry.setdefault(machine, {})[mode] = {
                "step_ms": step_summary(tl, skip_steps=skip)["step_ms"]
            }
    scene = next(iter(measured.values())).meta.get("scene", "")
    write_report(
        panels,
        out / "figure4.html",
        step=step,
        extent_ms=extent_ms,
        title=f"hetsim Figure 4: {scene}, measured and predicted",
    )
    summary_path = out / "summary.json"
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        summary["predicted"] = entry
        summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    return entry
