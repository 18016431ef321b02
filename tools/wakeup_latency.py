"""Wake-up latency on the paper scene, and what cuts it: an experiment, not part of hetsim.

Runs ``--steps`` steps of a scene (default: the paper scene, shared memory) once per
variant per round, each run in a fresh process (PoCL's thread count is fixed when it
loads), the variants interleaved within each round and their order rotated so that
machine drift hits them alike. Each process also times blocks of the hand-written numba
reference step (:class:`sim_tasks.bench.reference.Reference`) before and after its run.
Printed per variant (medians over rounds, ranges in brackets): the median step (ms); its
ratio to the baseline's in the same round; the wake-up latency
(``profiles.kinds.WAKE_UP_CAUSE``) per step on the control thread and on the workers, and
its share of the mean step (:func:`sim_tasks.bench.sections.latency.latency_of`); the
step over the reference step measured in the same process (lower quartiles of each).

Variants (each leaves the computation untouched):

``wait``          ``ThreadedExecutor(release="wait")``: only the control thread's wait on
                  a GPU task's events releases its CPU successors (the baseline).
``callback``      ``release="callback"``: an OpenCL completion callback releases them.
``wait-first``,
``callback-wait-first``
                  ``wait_first=True``: the control thread waits on a GPU task a CPU task
                  needs before dispatching further GPU work.
``pocl-1``        ``callback`` with PoCL confined to one thread (``--pocl-threads 1``).
``wait-pocl-1``   ``wait`` with PoCL confined to one thread.
``pocl-nice``     ``callback`` with PoCL's own threads at nice 10 (``os.setpriority`` per
                  thread), so that a woken worker or control thread preempts them sooner.
``switch-0.2ms``  ``callback`` with ``sys.setswitchinterval(2e-4)`` (default 5 ms).
``pinned``        ``callback`` with each CPU worker pinned to one core.

Usage: ``python tools/wakeup_latency.py [--rounds 5] [--steps 200] [--variants a,b]
[--json out.json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from typing import Any

#: variant -> (ThreadedExecutor keyword arguments, PoCL threads or None, switch interval
#: in s or None, pin workers, nice of PoCL's threads or None)
VARIANTS: dict[str, tuple[dict[str, Any], int | None, float | None, bool, int | None]] = {
    "wait": ({"release": "wait"}, None, None, False, None),
    "callback": ({"release": "callback"}, None, None, False, None),
    "wait-first": ({"release": "wait", "wait_first": True}, None, None, False, None),
    "callback-wait-first": (
        {"release": "callback", "wait_first": True},
        None,
        None,
        False,
        None,
    ),
    "pocl-1": ({"release": "callback"}, 1, None, False, None),
    "wait-pocl-1": ({"release": "wait"}, 1, None, False, None),
    "pocl-nice": ({"release": "callback"}, None, None, False, 10),
    "switch-0.2ms": ({"release": "callback"}, None, 2e-4, False, None),
    "pinned": ({"release": "callback"}, None, None, True, None),
}
DEFAULT_VARIANTS = "wait,callback,wait-first,pocl-1"


@contextmanager
def pinned_workers() -> Iterator[None]:
    """Each CPU worker pinned to one core, counting down from the last."""
    from taskgraph import threaded

    saved = threaded.ThreadedExecutor._worker

    def worker(self, lane, lane_name, data) -> None:
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[-lane % len(cores)]})  # 0: this thread
        saved(self, lane, lane_name, data)

    threaded.ThreadedExecutor._worker = worker  # type: ignore[method-assign]
    try:
        yield
    finally:
        threaded.ThreadedExecutor._worker = saved  # type: ignore[method-assign]


def native_threads() -> set[int]:
    """The ids of this process's threads that Python did not start."""
    import threading

    python = {t.native_id for t in threading.enumerate()}
    return {int(tid) for tid in os.listdir("/proc/self/task")} - python


def renice_pocl(nice: int) -> int:
    """Start PoCL (one small kernel) and give the threads it started ``nice``; return
    how many. PoCL's pthread device starts its threads once per process."""
    import pyopencl as cl

    from taskgraph import confine_pocl, open_device

    before = native_threads()
    confine_pocl(os.cpu_count() or 1)  # what run_scene asks for, so it does not warn
    device = open_device(pocl_threads=None)
    prg = cl.Program(device.context, "__kernel void k(__global float *a) { a[0] += 1; }")
    buf = cl.Buffer(device.context, cl.mem_flags.READ_WRITE, 4)
    prg.build().k(device.queue, (1,), None, buf)
    device.queue.finish()
    started = native_threads() - before
    for tid in started:
        os.setpriority(os.PRIO_PROCESS, tid, nice)
    return len(started)


def measure_one(name: str, scene_name: str, mode: str, steps: int, ref_steps: int) -> dict:
    """One run of variant ``name`` in this process, with reference blocks around it."""
    from sim_tasks.app.runner import run_scene
    from sim_tasks.bench.figures import low
    from sim_tasks.bench.reference import Reference
    from sim_tasks.bench.sections.latency import latency_of, threaded_options
    from sim_tasks.model.scene import load_scene

    options, pocl_threads, switch, pin, nice = VARIANTS[name]
    if nice is not None and not renice_pocl(nice):
        raise RuntimeError("PoCL started no thread of its own to renice")
    scene = load_scene(scene_name)
    reference = Reference(scene)
    before = low(reference.sample(ref_steps))
    with ExitStack() as stack:
        stack.enter_context(threaded_options(**options))
        if pin:
            stack.enter_context(pinned_workers())
        if switch is not None:
            saved = sys.getswitchinterval()
            sys.setswitchinterval(switch)
            stack.callback(sys.setswitchinterval, saved)
        result = run_scene(scene, steps, mode=mode, pocl_threads=pocl_threads, progress=False)
    after = low(reference.sample(ref_steps))
    out = latency_of(result.timeline, result.summary["warmup_steps"])
    out["step_low_ms"] = low(out.pop("steps_ms"))
    out["reference_ms"] = min(before, after)
    out["step_per_reference"] = out["step_low_ms"] / out["reference_ms"]
    out["pocl_threads"] = result.summary["pocl_threads"]
    return out


def spread(values: list[float], fmt: str) -> str:
    return f"{statistics.median(values):{fmt}} ({min(values):{fmt}}..{max(values):{fmt}})"


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scene", default="paper")
    parser.add_argument("--mode", default="shared")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--reference-steps", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--variants", default=DEFAULT_VARIANTS)
    parser.add_argument("--json", help="write every run's figures here")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # a child process: one run
    args = parser.parse_args()
    if args.one:
        row = measure_one(args.one, args.scene, args.mode, args.steps, args.reference_steps)
        print(json.dumps(row))
        return
    names = args.variants.split(",")
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        parser.error(f"--variants: unknown {unknown} (known: {list(VARIANTS)})")
    base = names[0]
    results: dict[str, list[dict]] = {n: [] for n in names}
    for r in range(args.rounds):
        order = names[r % len(names) :] + names[: r % len(names)]  # rotate who goes first
        for name in order:
            cmd = [sys.executable, __file__, "--one", name, "--scene", args.scene]
            cmd += ["--mode", args.mode, "--steps", str(args.steps)]
            cmd += ["--reference-steps", str(args.reference_steps)]
            env = {k: v for k, v in os.environ.items() if k != "POCL_MAX_PTHREAD_COUNT"}
            done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
            if done.returncode:
                sys.exit(f"variant {name} failed:\n{done.stderr[-2000:]}")
            results[name].append(json.loads(done.stdout.strip().splitlines()[-1]))
        print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "runs": results}, f, indent=1)
    print(f"{args.scene} / {args.mode}, {args.steps} steps, {args.rounds} rounds interleaved")
    print(
        f"{'variant':20} {'median step ms':>22} {f'/ {base} (same round)':>24} "
        f"{'wake ctl ms':>11} {'wake wkr ms':>11} {'wake share':>22} {'step / numba':>22}"
    )
    for name in names:
        runs = results[name]
        ratios = [m["step_ms"] / b["step_ms"] for m, b in zip(runs, results[base], strict=True)]
        print(
            f"{name:20} {spread([m['step_ms'] for m in runs], '.3f'):>22} "
            f"{spread(ratios, '.3f'):>24} "
            f"{statistics.median(m['control_ms'] for m in runs):11.3f} "
            f"{statistics.median(m['workers_ms'] for m in runs):11.3f} "
            f"{spread([m['share'] for m in runs], '.1%'):>22} "
            f"{spread([m['step_per_reference'] for m in runs], '.2f'):>22}"
        )


if __name__ == "__main__":
    main()
