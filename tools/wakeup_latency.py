"""Wake-up latency on the paper scene, and what cuts it: an experiment, not part of hetsim.

Runs ``--steps`` steps of a scene (default: the paper scene, shared memory) once per
variant per round, the variants interleaved within each round so that machine drift hits
them alike, and prints per variant: the median step (ms), its ratio to the baseline's
median in the same round (median and range over rounds), and the wake-up latency per step
(``profiles.kinds.WAKE_UP_CAUSE``: ms per step on the control thread and on the workers,
and the control thread's share of the mean step).

Variants (each leaves the computation untouched):

``baseline``      the threaded executor as it is.
``switch-1ms``,
``switch-0.2ms``  ``sys.setswitchinterval`` (default 5 ms): how long a thread holding the
                  GIL runs before a waiting thread (a woken worker) may take it.
``poll-wait``     the control thread polls its events' status, yielding the GIL between
                  polls (``time.sleep(0)``), instead of ``cl.wait_for_events``.
``callback-wait`` the control thread sleeps on a ``threading.Event`` set by an OpenCL
                  completion callback (``Event.set_callback``) on the last event.
``pinned``        each CPU worker pinned to one core (``os.sched_setaffinity``), the
                  control thread left free.

Usage: ``python tools/wakeup_latency.py [--rounds 5] [--steps 200] [--variants a,b]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import sim_tasks.model.simulation as simulation_module
from profiles.kinds import WAKE_UP_CAUSE
from profiles.stats import default_skip_steps, idle_by_cause, measured_steps
from taskgraph import scheduler
from taskgraph.observer import SpanKind, now_ns


class PollingExecutor(scheduler.ThreadedExecutor):
    """The control thread polls its events' status instead of blocking in OpenCL."""

    def _await(self, state, step, taken, measured, queue_lane) -> None:
        import pyopencl as cl

        complete = cl.command_execution_status.COMPLETE
        events = [ev for _, evs in taken for ev in scheduler._plain(evs)]
        name = taken[-1][0]
        t0 = now_ns()
        try:
            # The queue is in order: the last event completes last.
            while events[-1].command_execution_status != complete:
                time.sleep(0)  # give the GIL to a worker between polls
            cl.wait_for_events(events)  # returns at once; raises on a failed command
        except BaseException as exc:
            self._fail(name, scheduler.GPU_LANE_NAME, exc)
            return
        self._after_wait(state, step, taken, measured, queue_lane, name, t0)

    def _after_wait(self, state, step, taken, measured, queue_lane, name, t0) -> None:
        t1 = now_ns()
        if self.observer is not None:
            covered = ",".join(task for task, _ in taken)
            self.observer.on_span(0, step, name, SpanKind.WAIT, t0, t1, covered)
        for task, evs in taken:
            device_s = self._record_device(step, task, evs, queue_lane)
            if device_s:
                measured[task] = device_s
        with self._cond:
            woken = sum(state.completed(task) for task, _ in taken)
            if woken:
                self._work.notify(woken)


class CallbackExecutor(PollingExecutor):
    """The control thread sleeps until an OpenCL completion callback wakes it."""

    def _await(self, state, step, taken, measured, queue_lane) -> None:
        import pyopencl as cl

        events = [ev for _, evs in taken for ev in scheduler._plain(evs)]
        name = taken[-1][0]
        t0 = now_ns()
        try:
            done = threading.Event()
            events[-1].set_callback(cl.command_execution_status.COMPLETE, lambda _: done.set())
            done.wait()
            cl.wait_for_events(events)
        except BaseException as exc:
            self._fail(name, scheduler.GPU_LANE_NAME, exc)
            return
        self._after_wait(state, step, taken, measured, queue_lane, name, t0)


class PinnedExecutor(scheduler.ThreadedExecutor):
    """Each CPU worker pinned to one core, counting down from the last."""

    def _worker(self, lane, lane_name, data) -> None:
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[-lane % len(cores)]})  # 0: this thread
        super()._worker(lane, lane_name, data)


@contextmanager
def executor(cls: type) -> Iterator[None]:
    saved = simulation_module.ThreadedExecutor
    simulation_module.ThreadedExecutor = cls
    try:
        yield
    finally:
        simulation_module.ThreadedExecutor = saved


@contextmanager
def switch_interval(seconds: float) -> Iterator[None]:
    saved = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        sys.setswitchinterval(saved)


VARIANTS: dict[str, Callable[[], object]] = {
    "baseline": lambda: executor(scheduler.ThreadedExecutor),
    "switch-1ms": lambda: switch_interval(1e-3),
    "switch-0.2ms": lambda: switch_interval(2e-4),
    "poll-wait": lambda: executor(PollingExecutor),
    "callback-wait": lambda: executor(CallbackExecutor),
    "pinned": lambda: executor(PinnedExecutor),
}


def measure(scene, steps: int, mode: str) -> dict[str, float]:
    """One run: median and mean step (ms), wake-up ms per step on the control thread and
    summed over the workers."""
    from sim_tasks.app.runner import run_scene

    tl = run_scene(scene, steps, mode=mode, progress=False).timeline
    skip = default_skip_steps(tl)
    durations = [(e - s) * 1e-6 for _, s, e in measured_steps(tl, skip)]
    idle = idle_by_cause(tl, skip)
    control = idle["gpu-control"].get(WAKE_UP_CAUSE, 0.0)
    workers = sum(v.get(WAKE_UP_CAUSE, 0.0) for k, v in idle.items() if k.startswith("cpu-"))
    return {
        "median": statistics.median(durations),
        "mean": statistics.fmean(durations),
        "control": control,
        "workers": workers,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="paper")
    parser.add_argument("--mode", default="shared")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    args = parser.parse_args()
    from sim_tasks.model.scene import load_scene

    names = args.variants.split(",")
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or "baseline" not in names:
        parser.error(f"--variants: unknown {unknown} (known: {list(VARIANTS)}; baseline needed)")
    scene = load_scene(args.scene)
    results: dict[str, list[dict[str, float]]] = {n: [] for n in names}
    for r in range(args.rounds):
        order = names[r % len(names) :] + names[: r % len(names)]  # rotate who goes first
        for name in order:
            with VARIANTS[name]():  # type: ignore[attr-defined]
                results[name].append(measure(scene, args.steps, args.mode))
        print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)
    base = results["baseline"]
    print(f"{args.scene} / {args.mode}, {args.steps} steps, {args.rounds} rounds interleaved")
    print(
        f"{'variant':14} {'median ms':>9} {'ratio (min..max)':>20} "
        f"{'wake ctl ms':>11} {'ctl share':>9} {'wake wkr ms':>11}"
    )
    for name in names:
        runs = results[name]
        ratios = [m["median"] / b["median"] for m, b in zip(runs, base, strict=True)]
        share = statistics.median(m["control"] / m["mean"] for m in runs)
        print(
            f"{name:14} {statistics.median(m['median'] for m in runs):9.3f} "
            f"{statistics.median(ratios):8.3f} ({min(ratios):.3f}..{max(ratios):.3f}) "
            f"{statistics.median(m['control'] for m in runs):11.3f} {share:9.1%} "
            f"{statistics.median(m['workers'] for m in runs):11.3f}"
        )


if __name__ == "__main__":
    main()
