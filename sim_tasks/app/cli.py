"""The ``hetsim`` command: a thin layer over ``sim_tasks.app.runner`` and ``profiles``."""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

from taskgraph import HetsimError, RunFailure

from ..bench.command import add_bench_parser, cmd_bench
from ..errors import CheckpointError, InputFileError, OptionError, OutputError
from ..model.footprint import parse_size
from ..model.scene import check_memory, load_scene, preset_names
from ..studies.prediction import add_replay_parser, cmd_replay
from .outputs import atomic_write, describe_files, prepare_out


def _positive(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {n}")
    return n


def _non_negative(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 0 or a positive integer, got {value!r}"
        ) from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected 0 or a positive integer, got {n}")
    return n


DEVICE_HELP = (
    "OpenCL device: a substring of '<platform>: <device>' (default: $HETSIM_DEVICE, then "
    "$PYOPENCL_CTX, then the best device; 'hetsim devices' lists them)"
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hetsim", description="Heterogeneous CPU/GPU particle simulation on a task graph."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="simulate a scene and record its timeline")
    run.add_argument(
        "--scene", default="paper", help=f"a preset ({', '.join(preset_names())}) or a TOML file"
    )
    run.add_argument(
        "--mode",
        default=None,
        choices=["shared", "mapped", "copy"],
        help="memory mode: shared (zero-copy, an APU or PoCL; fine-grained SVM where the "
        "device has it; refused on a discrete GPU), mapped (buffers mapped for CPU use: "
        "zero-copy on unified memory, a copy per map on a discrete GPU) or copy (explicit "
        "copies, pinned host memory). Default: shared where the device has zero-copy "
        "memory, else copy (the run says which and why)",
    )
    run.add_argument("--steps", type=_positive, default=100)
    run.add_argument(
        "--cpu-workers",
        type=_positive,
        default=None,
        help="CPU worker threads (default: cores - 1, at least 1)",
    )
    run.add_argument(
        "--pocl-threads",
        type=_positive,
        default=None,
        help="thread cap of PoCL's CPU device (default: every core)",
    )
    run.add_argument("--device", default=None, help=DEVICE_HELP)
    run.add_argument("--out", default="out/run", help="output folder")
    run.add_argument(
        "--force",
        action="store_true",
        help="replace an earlier run's files in --out (other files stay)",
    )
    run.add_argument(
        "--keep-first",
        type=_non_negative,
        default=None,
        metavar="N",
        help="steps whose every span timeline.json keeps from the start (default 20); "
        "every step is in its statistics",
    )
    run.add_argument(
        "--keep-last",
        type=_non_negative,
        default=None,
        metavar="N",
        help="steps kept in full at the end (default 500)",
    )
    run.add_argument(
        "--stream",
        action="store_true",
        help="also write every span of every step to OUT/events.jsonl as the run goes",
    )
    run.add_argument(
        "--max-memory",
        default=None,
        metavar="SIZE",
        help="refuse a scene that needs more memory than SIZE (bytes, or 500M, 2G; "
        "default: HETSIM_MAX_MEMORY, and always the memory available)",
    )
    run.add_argument("--no-progress", action="store_true", help="never draw a progress bar")
    run.add_argument(
        "--checkpoint-every",
        type=int,
        default=100,
        metavar="N",
        help="write OUT/checkpoint.npz every N steps (0: never; the final state "
        "always goes to OUT/state.npz)",
    )
    run.add_argument(
        "--resume",
        default=None,
        metavar="FILE",
        help="continue from a checkpoint (state.npz or checkpoint.npz) for --steps",
    )
    run.add_argument(
        "--sweep",
        default=None,
        metavar="FILE",
        help="sweep.json to choose a setting from when the scene states accuracy targets "
        "(default: the scene's accuracy.sweep)",
    )

    fig = sub.add_parser("figure4", help="the seed's Figure 4: shared and copy timelines")
    fig.add_argument("--scene", default="paper")
    fig.add_argument("--steps", type=_positive, default=200, help="steps per mode")
    fig.add_argument(
        "--cpu-workers", type=_positive, default=3, help="CPU worker threads (the seed used three)"
    )
    fig.add_argument("--pocl-threads", type=_positive, default=None)
    fig.add_argument("--device", default=None, help=DEVICE_HELP)
    fig.add_argument("--step", default="median", help="the step to draw: 'median' or a step number")
    fig.add_argument(
        "--extent-ms",
        type=float,
        default=None,
        help="time axis extent in ms (default: the longest drawn step)",
    )
    fig.add_argument("--out", default="out/figure4")
    fig.add_argument("--force", action="store_true", help="replace an earlier figure4 in --out")
    fig.add_argument("--no-progress", action="store_true")
    fig.add_argument(
        "--predict",
        action="append",
        default=[],
        metavar="MACHINE",
        help="add timelines predicted on a machine preset or .json/.toml file (repeatable)",
    )

    sw = sub.add_parser("sweep", help="speed against error over a grid of settings")
    sw.add_argument("--scene", default="pile")
    sw.add_argument("--out", default="out/sweep")
    sw.add_argument(
        "--steps-per-contact",
        default="10,20,50,100",
        help="dt = t_c / n for each n (comma-separated)",
    )
    sw.add_argument("--precisions", default="float32,float64")
    sw.add_argument("--sort", default="on,off", help="on, off or both")
    sw.add_argument("--modes", default="shared", help="shared, mapped, copy (comma-separated)")
    sw.add_argument("--cpu-workers", default="1", help="worker counts (comma-separated)")
    sw.add_argument(
        "--horizon",
        type=float,
        default=4.0,
        help="simulated time for overlap and deviation, in contact times",
    )
    sw.add_argument(
        "--warmup",
        type=float,
        default=100.0,
        help="contact times to run first so settings start with contacts",
    )
    sw.add_argument("--cost-steps", type=_positive, default=60)
    sw.add_argument("--device", default=None, help=DEVICE_HELP)

    rep = sub.add_parser("report", help="the timeline report of any recorded run")
    rep.add_argument("timeline", help="a timeline.json")
    rep.add_argument(
        "--vs",
        action="append",
        default=[],
        metavar="OTHER",
        help="another timeline.json drawn below it (repeatable)",
    )
    rep.add_argument("--step", default="median")
    rep.add_argument("--extent-ms", type=float, default=None)
    rep.add_argument("--title", default=None)
    rep.add_argument("--out", required=True, help="the HTML file to write")

    add_bench_parser(sub).add_argument("--device", default=None, help=DEVICE_HELP)
    add_replay_parser(sub)

    graph = sub.add_parser("graph", help="write a scene's step graph (Mermaid or DOT)")
    graph.add_argument("--scene", default="paper")
    graph.add_argument("--cpu-workers", type=_positive, default=3)
    graph.add_argument("--format", choices=["mermaid", "dot"], default="mermaid")
    graph.add_argument(
        "--mode",
        choices=["none", "shared", "mapped", "copy"],
        default="none",
        help="draw the graph with a memory mode's inserted tasks",
    )
    graph.add_argument("--out", default="-", help="file, or - for standard output")
    graph.add_argument("--device", default=None, help=DEVICE_HELP)
    add_devices_parser(sub)
    return parser


def _warn_in_one_line(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"hetsim: warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "run":
        args.mode_given = args.mode is not None
    previous_showwarning = warnings.showwarning
    warnings.showwarning = _warn_in_one_line
    restore_device = _device_env(getattr(args, "device", None))
    try:
        code = COMMANDS[args.command](args)
        sys.stdout.flush()  # a reader that went away shows here, not at exit
        return code
    except HetsimError as exc:  # one line, no traceback: the message names what is wrong
        if isinstance(exc, RunFailure):  # the work failed while running
            print(f"hetsim {args.command}: {exc}", file=sys.stderr)
            return 1
        print(f"hetsim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hetsim {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # Whoever read the output stopped (`| head`): the results are written; point
        # standard output at /dev/null so that Python's exit does not fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    finally:
        warnings.showwarning = previous_showwarning
        restore_device()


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
    if value == "median":
        return value
    try:
        return int(value)
    except ValueError:
        raise OptionError(f"--step must be 'median' or a step number, got {value!r}") from None


def cmd_figure4(args) -> int:
    from ..studies.figure4 import MODES as FIGURE4_MODES
    from ..studies.figure4 import check_step, format_figure4, run_figure4

    _check_extent(args.extent_ms)
    step = _step_arg(args.step)
    check_step(step, args.steps)  # before any folder is made
    for mode in FIGURE4_MODES:  # each mode's run has a folder of its own
        prepare_out(Path(args.out) / mode, force=args.force)
    summary = run_figure4(
        load_scene(args.scene),
        args.out,
        steps=args.steps,
        cpu_workers=args.cpu_workers,
        pocl_threads=args.pocl_threads,
        step=step,
        extent_ms=args.extent_ms,
        progress=False if args.no_progress else None,
    )
    print(format_figure4(summary))
    if args.predict:
        from ..studies.prediction import figure4_predictions

        predicted = figure4_predictions(args.out, args.predict, step=step, extent_ms=args.extent_ms)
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
    from ..studies.sweep import format_fronts, run_sweep, write_sweep

    scene = load_scene(args.scene)
    sorts = {"on": True, "off": False}
    sweep = run_sweep(
        scene,
        steps_per_contact=_list(args.steps_per_contact, "steps-per-contact", float),
        precisions=_list(args.precisions, "precisions", allowed={"float32", "float64"}),
        sorts=[sorts[v] for v in _list(args.sort, "sort", allowed=set(sorts))],
        modes=_list(args.modes, "modes", allowed={"shared", "mapped", "copy"}),
        workers=_list(args.cpu_workers, "cpu-workers", int),
        horizon=args.horizon,
        warmup=args.warmup,
        cost_steps=args.cost_steps,
    )
    json_path, html_path = write_sweep(sweep, args.out)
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
        raise OptionError(f"--step {step}: {path} keeps steps {timeline.kept_steps_text()}")


def _check_extent(extent_ms: float | None) -> None:
    if extent_ms is not None and not extent_ms > 0:
        raise OptionError(f"--extent-ms must be a positive number of ms, got {extent_ms}")


def cmd_report(args) -> int:
    from profiles import write_report

    _check_extent(args.extent_ms)
    step = _step_arg(args.step)
    if Path(args.out).is_dir():
        raise OutputError(f"--out {args.out!r} is a folder; name the HTML file to write")
    panels = []
    for path in [args.timeline, *args.vs]:
        tl = _load_timeline(path)
        _check_step(step, path, tl)
        label = " ".join(str(v) for v in (tl.run.scene, tl.run.mode) if v)
        panels.append((label or str(path), tl))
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
    print(f"wrote {out}")
    return 0


def cmd_graph(args) -> int:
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


COMMANDS = {
    "run": cmd_run,
    "figure4": cmd_figure4,
    "sweep": cmd_sweep,
    "bench": cmd_bench,
    "replay": cmd_replay,
    "report": cmd_report,
    "graph": cmd_graph,
    "devices": lambda args: cmd_devices(args),
}


# -- devices (issue 14): the device every command opens, and `hetsim devices` ------------------
def _device_env(name: str | None):
    """Make ``--device NAME`` the device of everything the command opens, through
    ``HETSIM_DEVICE`` (``taskgraph.open_device`` reads it); returns the undo."""
    from taskgraph.device import DEVICE_ENV

    if not name:
        return lambda: None
    previous = os.environ.get(DEVICE_ENV)
    os.environ[DEVICE_ENV] = name

    def restore() -> None:
        if previous is None:
            os.environ.pop(DEVICE_ENV, None)
        else:
            os.environ[DEVICE_ENV] = previous

    return restore


def add_devices_parser(sub) -> None:
    devices = sub.add_parser(
        "devices", help="list OpenCL platforms and devices with their memory facts"
    )
    devices.add_argument("--json", action="store_true", help="print the facts as JSON")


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


if __name__ == "__main__":
    sys.exit(main())
