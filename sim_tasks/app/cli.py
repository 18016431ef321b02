"""The ``hetsim`` command's parser, every subcommand's options, and ``main``.

What each subcommand does is in :mod:`sim_tasks.app.commands` (``bench``:
:mod:`sim_tasks.bench.command`, ``replay``: :mod:`sim_tasks.studies.prediction`); the
handlers are imported when their command runs, so ``hetsim --help`` stays quick."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from collections.abc import Callable

from taskgraph import HetsimError, RunFailure

from ..model.scene import preset_names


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


STEP_HELP = (
    "the step to draw: median, typical (closest to every task's median), p90, max, or a step number"
)
DEVICE_HELP = (
    "OpenCL device: a substring of '<platform>: <device>' (default: $HETSIM_DEVICE, then "
    "$PYOPENCL_CTX, then the best device; 'hetsim devices' lists them)"
)


def _add_cluster_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers N`` and ``--cluster ADDR``: where a study's independent runs go."""
    parser.add_argument(
        "--workers",
        type=_positive,
        default=None,
        metavar="N",
        help="run the independent runs on a local Dask cluster of N single-threaded worker "
        "processes (needs pip install hetsim[dask]; docs/scale-out.md)",
    )
    parser.add_argument(
        "--cluster",
        default=None,
        metavar="ADDR",
        help="'local' (a local Dask cluster, one worker per core unless --workers) or a "
        "Dask scheduler's address, tcp://HOST:PORT",
    )


# -- parsers of the bench and replay subcommands ------------------------------------------
def _add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="the short suite (40-70 s on 2 cores)")
    parser.add_argument("--json", metavar="FILE", help="write the results to FILE")
    parser.add_argument(
        "--baseline",
        metavar="OLD.json",
        help="compare with these results; exit 1 if a figure regresses beyond its threshold",
    )
    parser.add_argument(
        "--results",
        metavar="NEW.json",
        help="compare these saved results with --baseline instead of running the suite",
    )
    parser.add_argument(
        "--only",
        metavar="SECTIONS",
        default=None,
        help=f"comma-separated sections to run ({','.join(bench_sections())}; default: all)",
    )
    parser.add_argument(
        "--all-rows", action="store_true", help="list every figure in the comparison table"
    )
    parser.add_argument(
        "--require-targets",
        action="store_true",
        help="also exit 1 when a performance target is missed",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    parser.add_argument(
        "--graph",
        metavar="MOD:FUNC",
        default=None,
        help="benchmark your own graph instead of the suite: FUNC(device) returns "
        "(TaskGraph, DataStore); MOD is a module or a .py file (docs/benchmarks.md)",
    )
    parser.add_argument(
        "--reference",
        metavar="MOD:FUNC",
        default=None,
        help="with --graph: FUNC(device) returns a one-step function, timed in blocks "
        "interleaved with the graph's (the in-run ratio)",
    )
    parser.add_argument(
        "--gate-factor",
        type=float,
        default=None,
        metavar="F",
        help="with --graph: time and ratio figures regress only beyond xF (default: the "
        "suite's gates)",
    )
    parser.add_argument(
        "--matrix",
        metavar="FILE",
        default=None,
        help="run a TOML or JSON list of benchmark configurations, one Dask task each "
        "(docs/scale-out.md)",
    )
    _add_cluster_arguments(parser)


def add_bench_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``bench`` to the ``hetsim`` command's subparsers; returns its parser."""
    parser = subparsers.add_parser(
        "bench",
        help="the regression-benchmark suite; --baseline compares (docs/benchmarks.md)",
        description="Run the benchmark suite, write its figures as JSON, and compare them "
        "with a baseline (docs/benchmarks.md).",
    )
    _add_bench_arguments(parser)
    return parser


PLACEMENT_HELP = (
    "declare the placeable phases (build_grid, collide_ss, integrate_small, collide_ll, "
    "integrate_large) with both "
    "implementations and pin them: 'hand' (the seed's sides), 'auto' (calibrate and choose "
    "now: hetsim place) or a placement.json / summary.json to repeat a run bit for bit "
    "(default: the seed's pinned graph)"
)


def add_place_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``hetsim place`` to the ``hetsim`` command's subparsers."""
    place = subparsers.add_parser(
        "place",
        help="choose where the placeable phases run (calibrate, replay the candidates, "
        "measure the chosen against the hand placement)",
    )
    place.add_argument("--scene", required=True, help="a scene preset or .toml file")
    place.add_argument(
        "--machine",
        default=None,
        help=f"predict on this preset or machine file ({', '.join(machine_names())}) "
        "instead of this machine (nothing is measured then)",
    )
    place.add_argument("--mode", choices=["shared", "mapped", "svm", "copy"], default=None)
    place.add_argument(
        "--workers",
        type=_positive,
        default=None,
        help="CPU workers (default: as hetsim run, the cores less one, at least 1)",
    )
    add_device_arguments(place)
    place.add_argument("--pairs", type=_positive, default=3, help="measured pairs (default 3)")
    place.add_argument("--steps", type=_positive, default=12, help="steps per measured run")
    place.add_argument(
        "--no-measure", dest="measure", action="store_false", help="predict only, measure nothing"
    )
    place.add_argument("--out", default=None, help="write placement.json and place.json here")
    add_phases_argument(place)
    return place


def add_device_arguments(parser: argparse.ArgumentParser) -> None:
    """``--pocl-threads N`` and ``--device NAME``: the device a run opens
    (``sim_tasks.app.runner.open_run_device``)."""
    parser.add_argument(
        "--pocl-threads",
        type=_positive,
        default=None,
        help="thread cap of PoCL's CPU device (default: every core)",
    )
    parser.add_argument("--device", default=None, help=DEVICE_HELP)


def add_phases_argument(parser: argparse.ArgumentParser) -> None:
    """``--phases all|small``: which placeable phases a search may move."""
    parser.add_argument(
        "--phases",
        choices=["all", "small"],
        default="all",
        help="the phases the search may move: all placeable ones (default), or only the "
        "small discs' (build_grid, collide_ss, integrate_small; the large discs' stay on "
        "the CPU)",
    )


def add_replay_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``hetsim replay`` to the ``hetsim`` command's subparsers."""
    rep = subparsers.add_parser(
        "replay", help="predict a recorded run on another machine, memory mode or worker count"
    )
    rep.add_argument("timeline", help="a recorded timeline.json")
    rep.add_argument(
        "--machine",
        required=True,
        help=f"a preset ({', '.join(machine_names())}) or a .json/.toml machine file",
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


def add_devices_parser(sub) -> None:
    devices = sub.add_parser(
        "devices", help="list OpenCL platforms and devices with their memory facts"
    )
    devices.add_argument("--json", action="store_true", help="print the facts as JSON")


def bench_sections() -> tuple[str, ...]:
    from ..bench.suite import SECTIONS

    return tuple(SECTIONS)


def machine_names() -> list[str]:
    from ..studies.prediction import preset_names as machine_presets

    return machine_presets()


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
    add_device_arguments(run)
    run.add_argument("--placement", default=None, metavar="hand|auto|FILE", help=PLACEMENT_HELP)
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
    add_device_arguments(fig)
    fig.add_argument("--step", default="median", help=STEP_HELP)
    fig.add_argument(
        "--repeat",
        type=_positive,
        default=1,
        help="run the modes this many times, interleaved, for the copy/shared ratio's spread",
    )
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
    fig.add_argument(
        "--placement",
        default=None,
        metavar="auto|hand|FILE",
        help="run the modes with this placement of the placeable phases: 'hand' (the "
        "seed's sides), a placement.json, or 'auto': each mode's placement chosen by cost "
        "(as hetsim place) drawn beside the hand placement's (default: the seed's pinned "
        "graph)",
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
    sw.add_argument(
        "--cost-blocks",
        type=_positive,
        default=3,
        help="each cost measured in this many recorded runs: the range over them is the "
        "cost's error bar (default 3)",
    )
    sw.add_argument("--device", default=None, help=DEVICE_HELP)

    _add_cluster_arguments(sw)

    batch = sub.add_parser(
        "batch",
        help="run many scenes, one folder each, with a combined table (docs/scale-out.md)",
    )
    batch.add_argument(
        "scenes", nargs="+", metavar="SCENE_OR_DIR", help="presets, TOML files or folders of them"
    )
    batch.add_argument("--steps", type=_positive, default=100, help="steps per scene")
    batch.add_argument("--out", required=True, help="output folder: OUT/<scene>/, batch.json")
    batch.add_argument("--cpu-workers", type=_positive, default=None)
    batch.add_argument("--mode", default=None, choices=["shared", "mapped", "copy"])
    batch.add_argument(
        "--resume", action="store_true", help="skip the scenes OUT already holds a finished run of"
    )
    batch.add_argument("--force", action="store_true", help="run every scene again")
    _add_cluster_arguments(batch)

    rep = sub.add_parser("report", help="the timeline report of any recorded run")
    rep.add_argument("timeline", help="a timeline.json")
    rep.add_argument(
        "--vs",
        action="append",
        default=[],
        metavar="OTHER",
        help="another timeline.json drawn below it (repeatable)",
    )
    rep.add_argument("--step", default="median", help=STEP_HELP)
    rep.add_argument("--extent-ms", type=float, default=None)
    rep.add_argument("--title", default=None)
    rep.add_argument("--out", required=True, help="the HTML file to write")

    add_bench_parser(sub).add_argument("--device", default=None, help=DEVICE_HELP)
    add_replay_parser(sub)
    add_place_parser(sub)

    graph = sub.add_parser(
        "graph", help="write a scene's step graph (Mermaid or DOT text, an SVG or HTML picture)"
    )
    graph.add_argument("--scene", default="paper")
    graph.add_argument("--cpu-workers", type=_positive, default=3)
    graph.add_argument("--format", choices=["mermaid", "dot", "svg", "html"], default="mermaid")
    graph.add_argument(
        "--timeline",
        default=None,
        help="a timeline.json: show each task's measured median time (svg and html)",
    )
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


def _handler(module: str, name: str) -> Callable[[argparse.Namespace], int]:
    """The subcommand handler ``module.name``, imported when the command runs (so that
    ``hetsim --help`` imports no simulation code)."""

    def run(args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(module, __package__), name)(args)

    return run


#: Every subcommand's handler by name.
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "run": _handler(".commands", "cmd_run"),
    "figure4": _handler(".commands", "cmd_figure4"),
    "sweep": _handler(".commands", "cmd_sweep"),
    "bench": _handler("..bench.command", "cmd_bench"),
    "replay": _handler("..studies.prediction", "cmd_replay"),
    "place": _handler("..studies.placement", "cmd_place"),
    "batch": _handler("..studies.batch", "cmd_batch"),
    "report": _handler(".commands", "cmd_report"),
    "graph": _handler(".commands", "cmd_graph"),
    "devices": _handler(".commands", "cmd_devices"),
}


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


if __name__ == "__main__":
    sys.exit(main())
