"""Memory of a long recorded run: resident set size (``VmRSS`` of /proc/self/status) of a
``hetsim run`` of the pile scene at step 10,000 and at step 200,000 (issue 11, item 5).

Not an asv benchmark (it names no ``time_``/``mem_``/``track_`` function) and not a test:
it takes minutes. Run from the repository root::

    python -m benchmarks.memory_growth                     # 200,000 steps, ~3-10 min here
    python -m benchmarks.memory_growth --steps 30000 --at 10000 --json out/memory.json

It runs what ``hetsim run --scene pile`` runs (``sim_tasks.app.runner.run_scene``'s parts: the
simulation on the default device and workers, a default ``profiles.Recorder``, a
checkpoint every 100 steps, the progress bar's bookkeeping), samples VmRSS at the end of
every ``--every`` steps, then builds, saves and summarises the timeline. The gate: RSS at
the last step exceeds RSS at step ``--at`` by less than :data:`GATE` (5 %); the exit
status is 1 when it does not. Before the fix the recorder alone grew by about 5 KB a step
(``docs/timelines.md``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

#: The largest allowed relative growth of RSS from step ``--at`` to the last step.
GATE = 0.05


def rss_mb() -> float:
    """This process's resident set size in MB (VmRSS of /proc/self/status)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def measure(scene_name: str, steps: int, at: int, every: int, mode: str) -> dict:
    from profiles import Recorder, step_summary
    from sim_tasks.app.progress import Progress
    from sim_tasks.app.runner import default_pocl_threads
    from sim_tasks.model.scene import load_scene
    from sim_tasks.model.simulation import Simulation
    from taskgraph import AfterStep, confine_pocl, open_device

    confine_pocl(default_pocl_threads())
    scene = load_scene(scene_name)
    sim = Simulation(scene, device=open_device(None, pocl_threads=None), mode=mode)
    recorder = Recorder(meta={"dt_s": sim.dt, "precision": scene.precision})
    bar = Progress(steps, label=scene.name, enabled=False)
    samples: list[list[float]] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)

        def on_step_end(step: int) -> None:
            done = step + 1
            bar.update(done)
            if done % 100 == 0:
                sim.save_checkpoint(out / "checkpoint.npz")
            if done % every == 0 or done == at:
                samples.append([done, rss_mb(), time.perf_counter() - t0])
                print(f"step {done:>9,}: RSS {samples[-1][1]:8.1f} MB, {samples[-1][2]:7.1f} s")

        sim.run(steps, observer=[recorder, AfterStep(on_step_end)])
        bar.close()
        timeline = recorder.timeline()
        timeline.save(out / "timeline.json")
        summary = step_summary(timeline, skip_steps=1)
        saved_mb = (out / "timeline.json").stat().st_size / 1e6
    after = rss_mb()
    at_mb = next(mb for s, mb, _ in samples if s == at)
    last_mb = samples[-1][1]
    growth = (last_mb - at_mb) / at_mb
    return {
        "scene": scene_name,
        "mode": mode,
        "steps": steps,
        "cpu_workers": sim.cpu_workers,
        "device": sim.device.name if sim.device is not None else None,
        "samples": [{"step": s, "rss_mb": mb, "wall_s": w} for s, mb, w in samples],
        "rss_at_mb": at_mb,
        "rss_last_mb": last_mb,
        "rss_after_timeline_mb": after,
        "growth": growth,
        "gate": GATE,
        "passed": growth < GATE,
        "timeline_mb": saved_mb,
        "timeline_events": len(timeline.events),
        "steps_kept": timeline.kept_steps_text(),
        "steps_measured": summary["steps_measured"],
        "step_ms": summary["step_ms"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="pile")
    parser.add_argument("--mode", default="shared", choices=["shared", "mapped", "copy"])
    parser.add_argument("--steps", type=int, default=200_000, help="steps to run")
    parser.add_argument("--at", type=int, default=10_000, help="the step compared with the last")
    parser.add_argument("--every", type=int, default=10_000, help="sample RSS every N steps")
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args(argv)
    if not 0 < args.at < args.steps or args.steps % args.every:
        parser.error(
            f"need 0 < --at < --steps and --steps a multiple of --every; got --at {args.at}, "
            f"--steps {args.steps}, --every {args.every}"
        )
    result = measure(args.scene, args.steps, args.at, args.every, args.mode)
    result["machine"] = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
    print(
        f"RSS at step {args.at:,}: {result['rss_at_mb']:.1f} MB; at step {args.steps:,}: "
        f"{result['rss_last_mb']:.1f} MB; growth {100 * result['growth']:+.2f} % "
        f"(gate < {100 * GATE:.0f} %: {'pass' if result['passed'] else 'FAIL'}); "
        f"timeline.json {result['timeline_mb']:.1f} MB, steps kept {result['steps_kept']}"
    )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
