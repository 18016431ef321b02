"""The ``hetsim bench`` command: its options (:func:`add_bench_parser`, which
``sim_tasks.app.cli`` plugs into the ``hetsim`` parser) and what it does (:func:`cmd_bench`)."""

from __future__ import annotations

import argparse
import sys
import time

from .config import FULL, QUICK
from .report import format_comparison, format_number, format_results
from .results import BenchFileError, compare, load_results, save_results
from .suite import SECTIONS, run_suite


def _add_arguments(parser: argparse.ArgumentParser) -> None:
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
        help=f"comma-separated sections to run ({','.join(SECTIONS)}; default: all)",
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


def add_bench_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``bench`` to the ``hetsim`` command's subparsers; returns its parser."""
    parser = subparsers.add_parser(
        "bench",
        help="the regression-benchmark suite; --baseline compares (docs/benchmarks.md)",
        description="Run the benchmark suite, write its figures as JSON, and compare them "
        "with a baseline (docs/benchmarks.md).",
    )
    _add_arguments(parser)
    return parser


def cmd_bench(args: argparse.Namespace) -> int:
    """``hetsim bench``: 0 when nothing regressed, 1 on a regression (or a missed target
    with ``--require-targets``), 2 when a file or an option is wrong."""

    def progress(text: str) -> None:
        if not args.quiet:
            print(f"[bench {time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)

    try:
        baseline = load_results(args.baseline) if args.baseline else None
        if args.results:
            if baseline is None:
                print("hetsim bench: error: --results needs --baseline", file=sys.stderr)
                return 2
            current = load_results(args.results)
        else:
            sections = None
            if args.only:
                sections = [s.strip() for s in args.only.split(",") if s.strip()]
                bad = [s for s in sections if s not in SECTIONS]
                if bad:
                    print(
                        f"hetsim bench: error: unknown section(s) {', '.join(bad)}; "
                        f"choose from {', '.join(SECTIONS)}",
                        file=sys.stderr,
                    )
                    return 2
            config = QUICK if args.quick else FULL
            current = run_suite(config, sections, progress=progress)
            print(format_results(current))
            if args.json:
                save_results(current, args.json)
                print(f"\nwrote {args.json}")
    except BenchFileError as exc:
        print(f"hetsim bench: error: {exc}", file=sys.stderr)
        return 2
    status = 0
    if baseline is not None:
        comparison = compare(baseline, current)
        print()
        print(format_comparison(comparison, baseline, current, all_rows=args.all_rows))
        if comparison.regressions:
            status = 1
    if args.require_targets:
        missed = [t for t in current.get("targets", []) if t["met"] is False]
        for t in missed:
            print(f"target missed: {t['target']} = {format_number(t['value'])} > {t['limit']:g}")
        if missed:
            status = 1
    return status
