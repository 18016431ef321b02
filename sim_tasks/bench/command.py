"""What ``hetsim bench`` does (:func:`cmd_bench`); its options are in ``sim_tasks.app.cli``."""

from __future__ import annotations

import argparse
import sys
import time

from .config import FULL, QUICK
from .report import format_comparison, format_number, format_results
from .results import BenchFileError, compare, load_results, save_results
from .suite import SECTIONS, run_suite


def _run_graph_or_matrix(args: argparse.Namespace, progress) -> dict | None:
    """The results of ``--graph`` (:mod:`sim_tasks.bench.usergraph`) or ``--matrix``
    (:mod:`sim_tasks.bench.matrix`); None after printing an error about the options."""
    if args.graph and args.matrix:
        print("hetsim bench: error: give --graph or --matrix, not both", file=sys.stderr)
        return None
    if args.matrix:
        from .matrix import run_matrix

        return run_matrix(args.matrix, args.workers, args.cluster, quick=args.quick)
    if args.reference and not args.graph:
        print("hetsim bench: error: --reference needs --graph", file=sys.stderr)
        return None
    from dataclasses import replace

    from .usergraph import QUICK_GRAPH, GraphBenchConfig, run_graph_bench

    config = QUICK_GRAPH if args.quick else GraphBenchConfig()
    config = replace(config, gate_factor=args.gate_factor)
    return run_graph_bench(args.graph, args.reference, config, progress=progress)


def cmd_bench(args: argparse.Namespace) -> int:
    """``hetsim bench``: 0 when nothing regressed, 1 on a regression (or a missed target
    with ``--require-targets``, or a failed configuration of ``--matrix``), 2 when a file
    or an option is wrong."""

    def progress(text: str) -> None:
        if not args.quiet:
            print(f"[bench {time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)

    if (args.workers or args.cluster) and not args.matrix:
        print("hetsim bench: error: --workers and --cluster go with --matrix", file=sys.stderr)
        return 2
    try:
        baseline = load_results(args.baseline) if args.baseline else None
        if args.results:
            if baseline is None:
                print("hetsim bench: error: --results needs --baseline", file=sys.stderr)
                return 2
            current = load_results(args.results)
        elif args.graph or args.matrix:
            measured = _run_graph_or_matrix(args, progress)
            if measured is None:
                return 2
            current = measured
            if "matrix" in current:
                from .matrix import format_matrix

                print(format_matrix(current))
            else:
                from .usergraph import format_graph

                print(format_results(current))
                print(format_graph(current))
            if args.json:
                save_results(current, args.json)
                print(f"\nwrote {args.json}")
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
    # a configuration of a matrix that failed (its error is in the table)
    status = 1 if any(not row["ok"] for row in current.get("matrix", [])) else 0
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
