"""A user's own task graph in the regression suite: ``hetsim bench --graph MOD:build``.

:func:`bench_graph` runs a graph the way the ``paper`` section runs the simulation:
warm-up steps, then ``blocks`` recorded blocks of ``block_steps`` steps, each between two
blocks of an optional reference step measured in the same run. Its figures (step time
and every task's time with their spread, device commands per step, the scheduler's
exposed share, and over the reference the in-run ratios) go into a results document of
the suite's format, so ``hetsim bench --baseline`` gates them as it gates hetsim's own.

The two callables the user names (:func:`load_callable` resolves ``pkg.module:name`` or
``path/to/file.py:name``):

- ``build(device) -> (TaskGraph, DataStore)``: the step graph and its data. A store
  without a memory policy gets the one of the chosen mode (the device's default mode
  unless ``mode`` is given); ``device`` is a ``taskgraph.Device`` (None without OpenCL).
- ``reference(device) -> step``: a zero-argument function running one step of the
  computation the graph is compared with (a hand-written loop, a library call).
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from profiles.stats import median, percentiles

from ..app.outputs import finite_or_none
from ..errors import OptionError
from .analysis import fold_block, summarise_analysis
from .environment import LoadMeter, machine_info
from .figures import (
    FRACTION_ABS,
    PHASE_FLOOR_MS,
    PHASE_RATIO_FACTOR,
    RATIO_FACTOR,
    TIME_FACTOR,
    best_ratio,
    figure,
    low,
)
from .results import results_header


@dataclass(frozen=True)
class GraphBenchConfig:
    """How a user graph is measured (counts of steps) and gated.

    ``gate_factor`` None keeps the suite's gates (:mod:`sim_tasks.bench.figures`); a
    number F makes every time and ratio figure regress only beyond xF and every fraction
    only beyond +0.05 F (for graphs whose steps are short against the machine's noise).
    """

    name: str = "graph"
    warmup_steps: int = 3
    block_steps: int = 30  #: recorded steps per block (its first step is left out)
    blocks: int = 4  #: recorded blocks, each between two reference blocks
    reference_steps: int = 30  #: reference steps per block
    cpu_workers: int | None = None  #: None: cores - 1, at least 1
    mode: str | None = None  #: memory mode; None: the device's default
    gate_factor: float | None = None


QUICK_GRAPH = GraphBenchConfig(name="graph-quick", block_steps=15, blocks=3, reference_steps=15)


def load_callable(spec: str, option: str = "--graph") -> Callable[..., Any]:
    """The callable ``name`` of ``pkg.module:name`` (imported) or ``file.py:name``.

    Raises:
        OptionError: the spec has no ``:``, the module or file cannot be imported, or it
            has no callable of that name (the message names ``option`` and the spec).
    """
    module_name, sep, attr = spec.rpartition(":")
    if not sep or not module_name or not attr:
        raise OptionError(f"{option} {spec!r}: expected MODULE:FUNCTION or FILE.py:FUNCTION")
    try:
        if module_name.endswith(".py"):
            path = Path(module_name)
            if not path.is_file():
                raise OptionError(f"{option} {spec!r}: no file {module_name!r}")
            # imported by name from its folder: numba's cache needs an importable module
            folder = str(path.resolve().parent)
            if folder not in sys.path:
                sys.path.insert(0, folder)
            module = importlib.import_module(path.stem)
            where = Path(getattr(module, "__file__", "") or "").resolve()
            if where != path.resolve():
                raise OptionError(
                    f"{option} {spec!r}: a module {path.stem!r} from {str(where)!r} is "
                    "already imported; rename the file"
                )
        else:
            module = importlib.import_module(module_name)
    except OptionError:
        raise
    except Exception as exc:  # noqa: BLE001 - any import failure is the user's module
        raise OptionError(
            f"{option} {spec!r}: cannot import {module_name!r}: {type(exc).__name__}: {exc}"
        ) from None
    found = getattr(module, attr, None)
    if not callable(found):
        raise OptionError(f"{option} {spec!r}: {module_name!r} has no callable {attr!r}")
    return found


def _gates(config: GraphBenchConfig) -> dict[str, float]:
    f = config.gate_factor
    if f is None:
        return {
            "time": TIME_FACTOR,
            "ratio": RATIO_FACTOR,
            "phase_ratio": PHASE_RATIO_FACTOR,
            "fraction": FRACTION_ABS,
        }
    if not f > 1:
        raise OptionError(f"--gate-factor must be above 1, got {f:g}")
    return {"time": f, "ratio": f, "phase_ratio": f, "fraction": FRACTION_ABS * f}


def _built(build: Callable[..., Any], device: Any, config: GraphBenchConfig):
    from taskgraph import DataStore, TaskGraph, policy_for, resolve_mode

    made = build(device)
    if not (isinstance(made, tuple) and len(made) == 2):
        raise OptionError(
            f"--graph: {getattr(build, '__name__', build)!r} must return (TaskGraph, "
            f"DataStore), got {type(made).__name__}"
        )
    graph, data = made
    if not isinstance(graph, TaskGraph) or not isinstance(data, DataStore):
        raise OptionError(
            f"--graph: {getattr(build, '__name__', build)!r} must return (TaskGraph, "
            f"DataStore), got ({type(graph).__name__}, {type(data).__name__})"
        )
    mode = None
    if device is not None and data.policy is None:
        mode = resolve_mode(config.mode, device)[0]
        data.attach(policy_for(mode, device))
    return graph, data, mode


def _sample(step: Callable[[], Any], steps: int) -> list[float]:
    """ms per call of ``step`` over ``steps`` calls after one unmeasured call."""
    step()
    out = []
    for _ in range(steps):
        t0 = time.perf_counter_ns()
        step()
        out.append((time.perf_counter_ns() - t0) * 1e-6)
    return out


def bench_graph(
    build: Callable[..., Any],
    reference: Callable[..., Any] | None = None,
    config: GraphBenchConfig = GraphBenchConfig(),
    device: Any = None,
    progress: Callable[[str], None] | None = None,
    spec: str | None = None,
    reference_spec: str | None = None,
) -> dict[str, Any]:
    """Measure the graph ``build(device)`` returns (module docstring); returns a results
    document of the suite's format (:mod:`sim_tasks.bench.results`) with one section,
    ``graph``, and figures named ``graph.<graph name>.*``.

    ``device`` defaults to :func:`taskgraph.open_device` with PoCL given every core, as
    :func:`sim_tasks.bench.suite.run_suite` opens it.
    """
    from profiles import Recorder
    from sim_tasks.app.runner import default_pocl_threads
    from taskgraph import ThreadedExecutor, confine_pocl, open_device

    if min(config.block_steps, config.blocks, config.reference_steps) < 1:
        raise OptionError(
            "block_steps, blocks and reference_steps must be at least 1, got "
            f"{config.block_steps}, {config.blocks}, {config.reference_steps}"
        )
    gates = _gates(config)
    if device is None:
        from sim_tasks.studies.cluster import pocl_threads_here

        confine_pocl(pocl_threads_here() or default_pocl_threads())
        device = open_device(pocl_threads=None)
    t0 = time.perf_counter()
    meter = LoadMeter()
    graph, data, mode = _built(build, device, config)
    cpu_workers = config.cpu_workers or max(1, (os.cpu_count() or 2) - 1)
    ref_step = reference(device) if reference is not None else None
    if reference is not None and not callable(ref_step):
        raise OptionError(f"--reference: {reference_spec!r} must return a step function")

    def executor(observer=None):
        return ThreadedExecutor(cpu_workers=cpu_workers, device=device, observer=observer)

    if progress is not None:
        progress(f"graph {graph.name!r}: {config.warmup_steps} warm-up steps")
    if config.warmup_steps:
        executor().run(graph, data, steps=config.warmup_steps)
    ref_ms: list[float] = []
    ref_blocks: list[float] = []
    if ref_step is not None:
        block = _sample(ref_step, config.reference_steps)
        ref_ms += block
        ref_blocks.append(low(block))
    durations: dict[str, list[float]] = defaultdict(list)
    block_phases: list[dict[str, float]] = []
    per_step: dict[str, list] = defaultdict(list)
    block_lows, block_medians = [], []
    skip = 1  # each block's first step starts the worker threads
    for b in range(config.blocks):
        if progress is not None:
            progress(f"graph {graph.name!r}: block {b + 1}/{config.blocks}")
        rec = Recorder()
        executor(rec).run(graph, data, steps=config.block_steps + skip)
        task_lows, steps_ms = fold_block(rec.timeline(), skip, durations, per_step)
        block_phases.append(task_lows)
        block_lows.append(low(steps_ms))
        block_medians.append(median(steps_ms))
        if ref_step is not None:
            block = _sample(ref_step, config.reference_steps)
            ref_ms += block
            ref_blocks.append(low(block))
    step = percentiles(per_step["step_ms"])
    analysis = summarise_analysis(per_step)
    phases = {task: percentiles(v) for task, v in durations.items()}
    phases = dict(sorted(phases.items(), key=lambda kv: -kv[1]["median"]))
    section: dict[str, Any] = {
        "graph": graph.name,
        "build": spec,
        "reference": reference_spec,
        "tasks": len(list(graph.dag.nodes)),
        "mode": mode,
        "cpu_workers": cpu_workers,
        "blocks": config.blocks,
        "steps_per_block": config.block_steps,
        "steps_measured": len(per_step["step_ms"]),
        "step_ms": step,
        "block_medians_ms": block_medians,
        "block_lows_ms": block_lows,
        "phases_ms": phases,
        "analysis": analysis,
    }
    p = f"graph.{graph.name}"
    figs: dict[str, Any] = {
        f"{p}.step_ms": figure(step["median"], "ms", "time", factor=gates["time"]),
        f"{p}.step_p10_ms": figure(step["p10"], "ms", "info"),
        f"{p}.step_p90_ms": figure(step["p90"], "ms", "info"),
    }
    if ref_step is not None:
        ref = median(ref_ms)
        ratio = best_ratio(block_lows, ref_blocks)
        section["reference_ms"] = percentiles(ref_ms)
        section["reference_blocks_ms"] = ref_blocks
        section["step_per_reference"] = ratio
        figs[f"{p}.reference_ms"] = figure(ref, "ms", "time", factor=gates["time"])
        figs[f"{p}.step_per_reference"] = figure(
            ratio,
            "1",
            "ratio",
            factor=gates["ratio"],
            note="best block / best reference block (lower quartiles of their steps)",
        )
    for task, pc in phases.items():
        gated = pc["median"] >= PHASE_FLOOR_MS
        figs[f"{p}.task.{task}_ms"] = figure(
            pc["median"],
            "ms",
            "time" if gated else "info",
            factor=gates["time"],
            abs_tol=PHASE_FLOOR_MS,
        )
        if ref_step is not None:
            figs[f"{p}.task.{task}_per_reference"] = figure(
                best_ratio((bp[task] for bp in block_phases if task in bp), ref_blocks),
                "1",
                "ratio" if gated else "info",
                factor=gates["phase_ratio"],
                abs_tol=PHASE_FLOOR_MS / max(ref, 1e-9),
            )
    for what in ("kernels", "maps", "copies"):
        figs[f"{p}.launches.{what}_per_step"] = figure(
            analysis[what]["median"], "count", "count", abs_tol=0
        )
    figs[f"{p}.overhead.sched_fraction"] = figure(
        analysis["sched_fraction"]["median"], "1", "fraction", abs_tol=gates["fraction"]
    )
    figs[f"{p}.overhead.nonwork_fraction"] = figure(
        analysis["nonwork_fraction"]["median"], "1", "info"
    )
    load = meter.read()
    return {
        **results_header(config.name, dataclasses.asdict(config), ["graph"]),
        "graph": finite_or_none(section),
        "machine": machine_info(device),
        "figures": figs,
        "targets": [],
        "section_s": {"graph": load.get("wall_s")},
        "load": {"graph": load},
        "wall_s": time.perf_counter() - t0,
    }


def run_graph_bench(
    spec: str,
    reference_spec: str | None = None,
    config: GraphBenchConfig = GraphBenchConfig(),
    device: Any = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """:func:`bench_graph` of the callables named by ``spec`` and ``reference_spec``
    (:func:`load_callable`); the Python form of ``hetsim bench --graph``."""
    build = load_callable(spec, "--graph")
    reference = load_callable(reference_spec, "--reference") if reference_spec else None
    return bench_graph(build, reference, config, device, progress, spec, reference_spec)


def format_graph(results: dict[str, Any]) -> str:
    """The terminal lines of a user graph's results: step, reference, tasks, launches."""
    sec = results["graph"]
    st, an = sec["step_ms"], sec["analysis"]
    lines = [
        f"graph {sec['graph']!r} ({sec['build']}, {sec['tasks']} tasks, {sec['cpu_workers']} "
        f"CPU workers, memory {sec['mode']}): ms, median [p10, p90] over "
        f"{sec['steps_measured']} steps in {sec['blocks']} blocks",
        f"  step {st['median']:.3f} [{st['p10']:.3f}, {st['p90']:.3f}]  blocks "
        + ", ".join(f"{x:.3f}" for x in sec["block_medians_ms"]),
    ]
    if "reference_ms" in sec:
        ref = sec["reference_ms"]
        lines.append(
            f"  reference {sec['reference']}: {ref['median']:.3f} [{ref['p10']:.3f}, "
            f"{ref['p90']:.3f}]  step/reference {sec['step_per_reference'] or math.nan:.2f} "
            "(best block over best reference block, same run)"
        )
    lines.append(
        f"  launches/step: {an['kernels']['median']:.0f} kernels, {an['maps']['median']:.0f} "
        f"maps, {an['copies']['median']:.0f} copies; scheduler share "
        f"{an['sched_fraction']['median']:.3f}, nothing computing "
        f"{an['nonwork_fraction']['median']:.3f}"
    )
    for task, pc in sec["phases_ms"].items():
        lines.append(f"  task {task:<24} {pc['median']:9.3f} [{pc['p10']:.3f}, {pc['p90']:.3f}]")
    return "\n".join(lines)
