"""What each ``hetsim`` subcommand does: ``run``, ``figure4``, ``sweep``, ``report``,
``graph`` and ``devices`` (their options: :mod:`sim_tasks.app.cli`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from ..errors import CheckpointError, InputFileError, OptionError, OutputError
from ..model.footprint import parse_size
from ..model.scene import check_memory, load_scene
from .outputs import atomic_write, describe_files, prepare_out


def cmd_run(args) -> int:
    from .interrupts import StopOnSignal
    from .runner import RunFailed, format_summary, run_scene

    if args.checkpoint_every < 0:
        raise OptionError(f"--checkpoint-every must be 0 or more, got {args.checkpoint_every}")
    if args.resume is not None and not Path(args.resume).is_file():
        raise CheckpointError(f"--resume {args.resume!r}: no such checkpoint file")
    out = prepare_out(args.out, force=args.force, resume=args.resume)  # before any compute
    limit = parse_size(args.max_memory, "--max-memory") if args.max_memory else None
    scene = load_scene(args.scene, memory_limit_bytes=limit, cpu_workers=args.cpu_workers)
    if scene.accuracy:
        from ..studies.sweep import apply_targets

        scene, chosen, why = apply_targets(scene, args.sweep)
        print(why)
        args.mode = args.mode if args.mode_given else chosen["mode"]
        if args.cpu_workers is None:
            args.cpu_workers = chosen["cpu_workers"]
            check_memory(scene, args.cpu_workers, limit)
    from taskgraph import default_cpu_workers

    from ..studies.placement import resolve_placement
    from .runner import open_run_device

    # An automatic placement is calibrated as the run will run: its workers, on its
    # device with its PoCL thread cap.
    device = open_run_device(args.pocl_threads, args.device) if args.placement == "auto" else None
    workers = args.cpu_workers or default_cpu_workers()
    placement, choice = resolve_placement(args.placement, scene, args.mode, workers, device=device)
    if choice is not None:
        print(f"placement: {choice.chosen.placement.label()} ({choice.reason})")
    with StopOnSignal(ignore_after=True) as interrupt:
        try:
            result = run_scene(
                scene,
                args.steps,
                cpu_workers=args.cpu_workers,
                mode=args.mode,
                out=out,
                pocl_threads=args.pocl_threads,
                device_name=args.device,
                progress=False if args.no_progress else None,
                checkpoint_every=args.checkpoint_every,
                resume=args.resume,
                keep_first=args.keep_first,
                keep_last=args.keep_last,
                stream=args.stream,
                interrupt=interrupt,
                log=lambda line: print(line, file=sys.stderr),
                placement=placement,
            )
        except RunFailed as exc:
            print(f"hetsim run: {exc}", file=sys.stderr)
            print(f"hetsim run: {out} holds {exc.files}", file=sys.stderr)
            return 1
        print(format_summary(result.summary))
        if result.interrupted:
            done = result.summary["step_reached"]
            left = args.steps - result.summary["steps"]
            print(
                f"hetsim run: {result.interrupted} after {done} steps; {out} holds "
                f"{describe_files(out)}; continue with: hetsim run --scene {args.scene} "
                f"--resume {out / 'state.npz'} --out {out} --steps {left}",
                file=sys.stderr,
            )
            return interrupt.exit_status or 130
        print(f"\nwrote {describe_files(out)} in {out}")
        return 0


def _step_arg(value: str):
    from profiles.report import STEP_CHOICES

    if value in STEP_CHOICES:
        return value
    try:
        return int(value)
    except ValueError:
        raise OptionError(
            f"--step must be one of {', '.join(STEP_CHOICES)} or a step number, got {value!r}"
        ) from None


def cmd_figure4(args) -> int:
    from ..studies.figure4 import check_step, format_figure4, placement_folders, run_figure4

    _check_extent(args.extent_ms)
    step = _step_arg(args.step)
    check_step(step, args.steps)  # before any folder is made
    folders = placement_folders(args.placement)
    for name in folders:  # each run has a folder of its own
        prepare_out(Path(args.out) / name, force=args.force)
    for r in range(2, args.repeat + 1):
        for name in folders:
            prepare_out(Path(args.out) / f"repeat-{r}" / name, force=args.force)
    summary = run_figure4(
        load_scene(args.scene),
        args.out,
        steps=args.steps,
        cpu_workers=args.cpu_workers,
        pocl_threads=args.pocl_threads,
        step=step,
        extent_ms=args.extent_ms,
        progress=False if args.no_progress else None,
        repeat=args.repeat,
        placement=args.placement,
        device_name=args.device,
    )
    print(format_figure4(summary))
    if args.predict:
        from ..studies.prediction import figure4_predictions

        try:
            predicted = figure4_predictions(
                args.out, args.predict, step=step, extent_ms=args.extent_ms
            )
        except ValueError as exc:  # a step the predicted timelines cannot draw
            raise OptionError(f"--step {args.step}: {exc}") from None
        for machine, modes in predicted.items():
            for mode, entry in modes.items():
                median = entry["step_ms"]["median"]
                print(f"predicted on {machine}, {mode}: median step {median:.3f} ms")
    print(
        f"\nwrote {Path(args.out) / 'figure4.html'}, {Path(args.out) / 'summary.json'} and "
        "per mode timeline.json and trace.json"
    )
    return 0


def _list(value: str, name: str, parse=str, allowed=None) -> list:
    items = [v.strip() for v in value.split(",") if v.strip()]
    try:
        out = [parse(v) for v in items]
    except ValueError:
        raise OptionError(f"--{name} must be a comma-separated list, got {value!r}") from None
    if not out or (allowed is not None and any(v not in allowed for v in out)):
        raise OptionError(f"--{name}: expected values from {sorted(allowed or [])}, got {value!r}")
    return out


def cmd_sweep(args) -> int:
    from ..studies.cluster import open_pool
    from ..studies.sweep import format_fronts, run_sweep, write_sweep

    scene = load_scene(args.scene)
    sorts = {"on": True, "off": False}
    grid: dict[str, Any] = {
        "steps_per_contact": _list(args.steps_per_contact, "steps-per-contact", float),
        "precisions": _list(args.precisions, "precisions", allowed={"float32", "float64"}),
        "sorts": [sorts[v] for v in _list(args.sort, "sort", allowed=set(sorts))],
        "modes": _list(args.modes, "modes", allowed={"shared", "mapped", "copy"}),
        "workers": _list(args.cpu_workers, "cpu-workers", int),
    }
    with open_pool(args.workers, args.cluster) as pool:  # options checked first
        sweep = run_sweep(
            scene,
            **grid,
            horizon=args.horizon,
            warmup=args.warmup,
            cost_steps=args.cost_steps,
            cost_blocks=args.cost_blocks,
            pool=pool,
        )
    json_path, html_path = write_sweep(sweep, args.out, scene.accuracy)
    print(format_fronts(sweep))
    print(f"\nwrote {json_path} and {html_path}")
    return 0


def _load_timeline(path: str):
    """A timeline file named on the command line, or a one-line error naming it."""
    from profiles import Timeline

    if not Path(path).exists():
        raise InputFileError(f"timeline file {path!r} does not exist")
    if Path(path).is_dir():
        raise InputFileError(f"{path!r} is a folder; give its timeline.json")
    try:
        return Timeline.load(path)
    except UnicodeDecodeError:
        raise InputFileError(f"{path!r} is not a hetsim timeline (not UTF-8 text)") from None
    except OSError as exc:
        raise InputFileError(f"{path!r} cannot be read: {exc.strerror}") from None
    except (ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
        if isinstance(exc, ValueError):
            detail = f": {str(exc)[:200]}"
        elif isinstance(exc, KeyError):
            detail = f": no {exc.args[0]!r}" if exc.args else ""
        else:
            detail = ""  # a JSON value of another shape: its traceback says nothing useful
        raise InputFileError(
            f"{path!r} is not a hetsim timeline (an object with lanes, events and steps){detail}"
        ) from None


def _check_step(step, path: str, timeline) -> None:
    """``--step N`` must name a step the timeline keeps."""
    if isinstance(step, int) and step not in {s for s, _, _ in timeline.steps}:
        raise OptionError(
            f"--step {step}: {path} keeps steps {timeline.kept_steps_text()} "
            "(or use median, typical, p90, max)"
        )


def _check_extent(extent_ms: float | None) -> None:
    if extent_ms is not None and not extent_ms > 0:
        raise OptionError(f"--extent-ms must be a positive number of ms, got {extent_ms}")


def cmd_report(args) -> int:
    from profiles import Timeline, write_report

    _check_extent(args.extent_ms)
    step = _step_arg(args.step)
    if Path(args.out).is_dir():
        raise OutputError(f"--out {args.out!r} is a folder; name the HTML file to write")
    panels: list[tuple[str, Timeline]] = []
    for path in [args.timeline, *args.vs]:
        tl = _load_timeline(path)
        _check_step(step, path, tl)
        label = " ".join(str(v) for v in (tl.run.scene, tl.run.mode) if v)
        label = label or str(path)
        if label in {lb for lb, _ in panels}:  # two runs of one scene and mode
            label = f"{label} ({path})"
        panels.append((label, tl))
    try:
        out = atomic_write(
            args.out,
            lambda tmp: write_report(
                panels, tmp, step=step, extent_ms=args.extent_ms, title=args.title
            ),
        )
    except OSError as exc:
        raise OutputError(f"--out {args.out!r} cannot be written: {exc.strerror}") from None
    except ValueError as exc:  # a step or extent the timelines cannot draw
        raise OptionError(str(exc)) from None
    if args.vs:  # one trace of the compared runs, each from its first step's start
        from profiles.trace import save_merged_chrome_trace

        runs: dict = {}
        for label, tl in panels:
            runs[label if label not in runs else f"{label} #{len(runs) + 1}"] = tl
        trace = save_merged_chrome_trace(runs, Path(out).with_suffix(".trace.json"))
        print(f"wrote {trace}")
    print(f"wrote {out}")
    return 0


def cmd_graph(args) -> int:
    if args.format in ("svg", "html"):
        from .graphpage import write_step_graph_picture

        if args.out == "-":
            raise OptionError(f"--format {args.format} needs --out FILE, got '-'")
        tl = _load_timeline(args.timeline) if args.timeline is not None else None
        scene = load_scene(args.scene)
        try:
            path = write_step_graph_picture(
                scene, args.cpu_workers, args.format, args.mode, args.out, tl
            )
        except OSError as exc:
            raise OutputError(f"--out {args.out!r} cannot be written: {exc.strerror}") from None
        print(f"wrote {path}")
        return 0
    from .drawing import step_graph_text

    text = step_graph_text(load_scene(args.scene), args.cpu_workers, args.format, args.mode)
    if args.out == "-":
        print(text)
    else:
        try:
            Path(args.out).write_text(text + "\n")
        except OSError as exc:
            raise OutputError(f"--out {args.out!r} cannot be written: {exc.strerror}") from None
    return 0


def format_devices(described: list[dict]) -> str:
    """One block per device, the default (what a command opens) first."""
    lines = []
    for d in described:
        svm = ", ".join(k for k, v in d["svm"].items() if v) or "none"
        mode = "shared (zero-copy)" if d["zero_copy"] else "copy (no zero-copy memory)"
        lines += [
            f"{'*' if d['rank'] == 0 else ' '} {d['name']}",
            f"    type {d['type']}; {d['version']}; driver {d['driver']}",
            f"    host-unified memory: {'yes' if d['host_unified_memory'] else 'no'}; "
            f"SVM: {svm}; fp64: {'yes' if d['fp64'] else 'no'}",
            f"    {d['compute_units']} compute units, work-groups up to "
            f"{d['max_work_group_size']}, {d['global_mem_mib']} MiB; default mode {mode}",
        ]
    lines.append("* the default device (--device, $HETSIM_DEVICE or $PYOPENCL_CTX choose another)")
    return "\n".join(lines)


def cmd_devices(args) -> int:
    import json

    from taskgraph import describe_devices
    from taskgraph.device import missing_gpu_note

    described = describe_devices()
    print(json.dumps(described, indent=1) if args.json else format_devices(described))
    note = missing_gpu_note()
    if note is not None:
        print(f"hetsim devices: warning: {note}", file=sys.stderr)
    return 0
