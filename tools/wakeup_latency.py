"""Wake-up latency on the paper scene, and what cuts it: an experiment, not part of hetsim.

Runs ``--steps`` steps of a scene (default: the paper scene, shared memory) once per
variant per round, each run in a fresh process (PoCL's thread count is fixed when it
loads), the variants interleaved within each round and their order rotated so that
machine drift hits them alike. Each process also times blocks of the hand-written numba
reference step (:class:`sim_tasks.bench.reference.Reference`) before and after its run.
Printed per variant (medians over rounds, ranges in brackets): the median step (ms); its
ratio to the baseline's in the same round; the wake-up latency
(``profiles.kinds.WAKE_UP_CAUSE``) per step on the control thread and on the workers, and
its share of the mean step, and the share of the wake-ups on each step's critical path
(:func:`sim_tasks.bench.sections.latency.latency_of`); the
step over the reference step measured in the same process (lower quartiles of each).

Variants (each leaves the computation untouched):

``wait``          ``ThreadedExecutor(release="wait")``: only the control thread's wait on
                  a GPU task's events releases its CPU successors (the baseline).
``callback``      ``release="callback"``: an OpenCL completion callback releases them.
``waiter``        ``release="waiter"``: a helper thread blocked on the events releases them.
``wait-first``,
``callback-wait-first``
                  ``wait_first=True``: the control thread waits on a GPU task a CPU task
                  needs before dispatching further GPU work.
``pocl-1``        ``callback`` with PoCL confined to one thread (``--pocl-threads 1``).
``wait-pocl-1``   ``wait`` with PoCL confined to one thread.
``pocl-nice``     ``callback`` with PoCL's own threads at nice 10 (``os.setpriority`` per
                  thread), so that a woken worker or control thread preempts them sooner.
``short-slice``  ``callback`` with a 0.1 ms scheduler slice (``sched_setattr``'s
                  ``sched_runtime``, Linux 6.12 and later) for the Python threads (the
                  control thread, the workers and pyopencl's callback threads; PoCL's keep
                  the default), so that the kernel's EEVDF scheduler lets them preempt.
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
from typing import Any, NamedTuple


class Variant(NamedTuple):
    """How a variant runs: ThreadedExecutor keyword arguments, PoCL's thread cap, the
    interpreter's switch interval (s), workers pinned, the nice of PoCL's threads, the
    scheduler slice of this process's Python threads (us)."""

    options: dict[str, Any]
    pocl_threads: int | None = None
    switch_s: float | None = None
    pin: bool = False
    pocl_nice: int | None = None
    slice_us: int | None = None


CALLBACK = {"release": "callback"}
VARIANTS: dict[str, Variant] = {
    "wait": Variant({"release": "wait"}),
    "callback": Variant(CALLBACK),
    "waiter": Variant({"release": "waiter"}),
    "wait-first": Variant({"release": "wait", "wait_first": True}),
    "callback-wait-first": Variant({"release": "callback", "wait_first": True}),
    "pocl-1": Variant(CALLBACK, pocl_threads=1),
    "wait-pocl-1": Variant({"release": "wait"}, pocl_threads=1),
    "pocl-nice": Variant(CALLBACK, pocl_nice=10),
    "short-slice": Variant(CALLBACK, slice_us=100),
    "switch-0.2ms": Variant(CALLBACK, switch_s=2e-4),
    "pinned": Variant(CALLBACK, pin=True),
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


def start_pocl(nice: int | None) -> int:
    """Start PoCL (one small kernel) and give the threads it started ``nice`` (None:
    leave them); return how many. PoCL's pthread device starts its threads once per
    process."""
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
    for tid in started if nice is not None else ():
        os.setpriority(os.PRIO_PROCESS, tid, nice)
    return len(started)


def set_slice(slice_us: int) -> None:
    """Give the calling thread (and the threads it starts later) a scheduler slice of
    ``slice_us`` (``sched_setattr``, SCHED_OTHER, its nice kept)."""
    import ctypes

    class SchedAttr(ctypes.Structure):
        _fields_ = [
            ("size", ctypes.c_uint32),
            ("sched_policy", ctypes.c_uint32),
            ("sched_flags", ctypes.c_uint64),
            ("sched_nice", ctypes.c_int32),
            ("sched_priority", ctypes.c_uint32),
            ("sched_runtime", ctypes.c_uint64),
            ("sched_deadline", ctypes.c_uint64),
            ("sched_period", ctypes.c_uint64),
            ("sched_util_min", ctypes.c_uint32),
            ("sched_util_max", ctypes.c_uint32),
        ]

    libc = ctypes.CDLL(None, use_errno=True)
    attr = SchedAttr(
        size=ctypes.sizeof(SchedAttr),
        sched_nice=os.getpriority(os.PRIO_PROCESS, 0),
        sched_runtime=slice_us * 1000,
    )
    if libc.syscall(314, 0, ctypes.byref(attr), 0):  # SYS_sched_setattr on x86-64
        raise OSError(ctypes.get_errno(), "sched_setattr")


def measure_one(name: str, scene_name: str, mode: str, steps: int, ref_steps: int) -> dict:
    """One run of variant ``name`` in this process, with reference blocks around it."""
    from sim_tasks.app.runner import run_scene
    from sim_tasks.bench.figures import low
    from sim_tasks.bench.reference import Reference
    from sim_tasks.bench.sections.latency import latency_of, threaded_options
    from sim_tasks.model.scene import load_scene

    v = VARIANTS[name]
    if (v.pocl_nice is not None or v.slice_us is not None) and not start_pocl(v.pocl_nice):
        raise RuntimeError("PoCL started no thread of its own")
    scene = load_scene(scene_name)
    reference = Reference(scene)  # numba's threads start here, before the slice is set
    if v.slice_us is not None:
        set_slice(v.slice_us)
    before = low(reference.sample(ref_steps))
    with ExitStack() as stack:
        stack.enter_context(threaded_options(**v.options))
        if v.pin:
            stack.enter_context(pinned_workers())
        if v.switch_s is not None:
            saved = sys.getswitchinterval()
            sys.setswitchinterval(v.switch_s)
            stack.callback(sys.setswitchinterval, saved)
        result = run_scene(scene, steps, mode=mode, pocl_threads=v.pocl_threads, progress=False)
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
        f"{'wake ctl ms':>11} {'wake wkr ms':>11} {'wake share':>22} "
        f"{'on critical path':>22} {'step / numba':>22}"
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
            f"{spread([m.get('path_share', float('nan')) for m in runs], '.1%'):>22} "
            f"{spread([m['step_per_reference'] for m in runs], '.2f'):>22}"
        )


if __name__ == "__main__":
    main()
