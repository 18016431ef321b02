"""Run a scene, record it, and summarise it: the Python API behind ``hetsim run``."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from profiles import Recorder, Timeline, step_summary, warmup_steps
from profiles.recorder import DEFAULT_KEEP_FIRST
from taskgraph import AfterStep, RunFailure, TaskFailed, confine_pocl, open_device

from ..model.guard import GuardError
from ..model.scene import Scene
from ..model.simulation import Simulation
from .interrupts import StopOnSignal
from .outputs import OutputError, atomic_write, describe_files, prepare_out, write_json
from .progress import Progress


@dataclass
class RunResult:
    """What a recorded run leaves: the simulation, its timeline and its summary."""

    simulation: Simulation
    timeline: Timeline
    summary: dict[str, Any]
    #: the signal that stopped the run early (``"SIGINT"``, ``"SIGTERM"``), else None
    interrupted: str | None = None


def default_pocl_threads() -> int:
    """PoCL's thread cap for simulations: every core.

    The seed's step has the device side (grid, small-small collision) on its critical
    path, so the device gets every core; scenes with heavy CPU work may prefer fewer
    (``--pocl-threads``; measured figures in ``docs/simulation.md``).
    """
    return os.cpu_count() or 1


def confine_run_pocl(pocl_threads: int | None = None) -> None:
    """Cap PoCL's CPU device at ``pocl_threads`` threads, default
    :func:`default_pocl_threads` (the cap takes only before PoCL first loads in the
    process)."""
    confine_pocl(pocl_threads if pocl_threads is not None else default_pocl_threads())


def open_run_device(pocl_threads: int | None = None, device_name: str | None = None) -> Any:
    """The OpenCL device a run uses, as :func:`run_scene` opens it: PoCL capped
    (:func:`confine_run_pocl`), then ``taskgraph.open_device(device_name)``. A placement
    calibrated on it (``--placement auto``, ``hetsim place``) is chosen for the device the
    run then has."""
    confine_run_pocl(pocl_threads)
    return open_device(device_name, pocl_threads=None)


def needs_device(scene: Scene, placement: Any) -> bool:
    """Whether a run of ``scene`` opens a device: for its small discs, or for a placement,
    which may put large-disc phases on the device."""
    return bool(scene.n_small) or placement is not None


def summarise(sim: Simulation, timeline: Timeline, steps: int, warmup: int) -> dict[str, Any]:
    """The ``summary.json`` of a run (keys documented in ``docs/simulation.md``): the
    timeline's run description, the step times of the ``steps`` steps of this run less
    its first ``warmup``, and what only the simulation knows (why its memory mode, the
    device's PoCL threads)."""
    run = timeline.run
    stats = step_summary(timeline, skip_steps=sim.steps_done - steps + warmup)
    return {
        "scene": run.scene,
        "mode": run.mode,
        "mode_reason": sim.mode_reason,
        "memory": run.memory,
        "zero_copy": run.zero_copy if run.zero_copy is not None else True,
        "steps": steps,
        "warmup_steps": warmup,
        "steps_measured": stats["steps_measured"],
        "cpu_workers": run.cpu_workers,
        "device": run.device,
        "pocl_threads": sim.device.pocl_threads if sim.device is not None else None,
        "precision": run.precision,
        "dt_s": run.dt_s,
        "particles": asdict(run.particles) if run.particles is not None else None,
        "step_ms": stats["step_ms"],
        "phases_ms": dict(sorted(stats["phases_ms"].items(), key=lambda kv: -kv[1])),
        "placement": sim.placement.as_dict() if sim.placement is not None else None,
    }


class RunFailed(RunFailure):
    """A run stopped by a failure; what it recorded and its last good state are kept.

    Attributes:
        result: the run's simulation, timeline and summary up to the failure.
        checkpoint: the last good checkpoint file and its step, or None.
        failed_state: the file with the state that failed the check, or None.
        files: one line naming every file the run left in its folder ("" without one).
    """

    def __init__(
        self,
        cause: BaseException,
        result: RunResult,
        checkpoint: tuple[Path, int] | None,
        failed_state: Path | None,
        files: str = "",
    ):
        self.result, self.checkpoint, self.failed_state = result, checkpoint, failed_state
        self.files = files
        kept = (
            f"last good state: {checkpoint[0]} (after {checkpoint[1]} steps)"
            if checkpoint
            else "no checkpoint was written (see --checkpoint-every)"
        )
        super().__init__(f"{cause}; {kept}")


def run_scene(
    scene: Scene,
    steps: int,
    cpu_workers: int | None = None,
    mode: str | None = None,
    out: str | Path | None = None,
    pocl_threads: int | None = None,
    device_name: str | None = None,
    progress: bool | None = None,
    warmup: int | None = None,
    checkpoint_every: int = 0,
    resume: str | Path | None = None,
    force: bool = False,
    keep_first: int | None = None,
    keep_last: int | None = None,
    stream: bool = False,
    interrupt: StopOnSignal | None = None,
    log: Callable[[str], None] | None = None,
    placement: Any = None,
) -> RunResult:
    """Simulate ``scene`` for ``steps`` steps with recording; write outputs under ``out``.

    ``warmup`` steps (default: 1 when there are more than 2 steps) are run but left out
    of the summary's timings: the first step pays for first-time kernel set-up. With
    ``out``, the final state goes to ``out/state.npz`` (a checkpoint: ``resume`` takes it)
    and, every ``checkpoint_every`` steps, the state to ``out/checkpoint.npz``. ``out`` is
    checked before anything is computed (:func:`~sim_tasks.app.outputs.prepare_out`; ``force``
    replaces an earlier run there). Every file is written atomically.

    With ``interrupt`` (a :class:`~sim_tasks.app.interrupts.StopOnSignal`), a signal stops the
    run after the step in flight; the run then writes what a finished run writes, with
    ``summary["stopped"] = "interrupted"``, and :attr:`RunResult.interrupted` names the
    signal. ``log`` receives one-line notes (the step a resumed run starts from).
    ``placement`` (a ``taskgraph.Placement`` or ``"hand"``) pins the placeable phases
    (``Simulation``'s argument); None runs the seed's pinned graph.

    ``timeline.json`` keeps every span of the first ``keep_first`` (default
    :data:`~profiles.recorder.DEFAULT_KEEP_FIRST`) and last ``keep_last`` steps and
    statistics of every step, so memory stays bounded however long the run;
    ``stream`` also writes every span to ``out/events.jsonl`` as the run goes.

    Raises:
        RunFailed: a task or the guard failed; the timeline so far, the summary and the
            state that failed (``out/failed_state.npz``) are written, and the last
            checkpoint is kept.
        OutputError: ``out`` cannot take the results (raised before any compute).
    """
    out = prepare_out(out, force=force, resume=resume) if out is not None else None
    confine_run_pocl(pocl_threads)
    device = open_device(device_name, pocl_threads=None) if needs_device(scene, placement) else None
    sim = Simulation(scene, cpu_workers=cpu_workers, device=device, mode=mode, placement=placement)
    if resume is not None:
        step = sim.load_checkpoint(resume)
        if log is not None:
            log(f"resumed from {resume} after {step} steps")
    warmup = warmup_steps(steps) if warmup is None else warmup
    # Recorder keyword arguments (ints); Any, as ** could name any of its parameters.
    window: dict[str, Any] = {
        "keep_first": DEFAULT_KEEP_FIRST if keep_first is None else keep_first
    }
    if keep_last is not None:
        window["keep_last"] = keep_last
    if window["keep_first"] < warmup:
        raise OutputError(
            f"--keep-first must keep the {warmup} warm-up step(s), got {window['keep_first']}"
        )
    if stream and out is None:
        raise OutputError("stream needs an output folder")
    try:
        recorder = Recorder(
            stream=out / "events.jsonl" if stream and out is not None else None,
            **window,
        )
    except ValueError as exc:
        raise OutputError(str(exc)) from None
    bar = Progress(steps, label=f"{scene.name} ({sim.mode})", enabled=progress)
    first = sim.steps_done
    last_checkpoint: list[tuple[Path, int]] = []

    def checkpoint(step: int) -> None:
        if out is not None and checkpoint_every and (step + 1 - first) % checkpoint_every == 0:
            # The guard checks a step's result during the next step; a checkpoint must
            # hold a checked state, so check this one now (a GuardError stops the run).
            sim.check()
            path = sim.save_checkpoint(out / "checkpoint.npz")
            last_checkpoint[:] = [(path, sim.steps_done)]

    progress_bar = AfterStep(lambda step: bar.update(step + 1 - first))

    failure: BaseException | None = None
    stop = interrupt.stop if interrupt is not None else None
    try:
        sim.run(steps, observer=[recorder, progress_bar, AfterStep(checkpoint)], stop=stop)
    except (TaskFailed, GuardError) as exc:
        failure = exc
    except BaseException:
        # Refused before stepping (threads the system would not start, say): keep what
        # was recorded, if anything, and leave the folder free for the next try.
        bar.close()
        if out is not None and sim.steps_done > first:
            atomic_write(out / "timeline.json", recorder.timeline().save)
        raise
    bar.close()
    timeline = recorder.timeline()
    if out is not None:
        atomic_write(out / "timeline.json", timeline.save)
    done = sim.steps_done - first
    summary = summarise(sim, timeline, done, min(warmup, max(done - 1, 0)))
    interrupted = None
    if failure is not None:
        summary["stopped"], summary["error"] = "failed", str(failure)
    elif done < steps and interrupt is not None and interrupt.signal_name:
        interrupted = interrupt.signal_name
        summary["stopped"], summary["signal"] = "interrupted", interrupted
    else:
        summary["stopped"] = None
    summary["steps_requested"], summary["step_reached"] = steps, sim.steps_done
    summary["steps_kept"] = timeline.kept_steps_text()
    if out is not None:
        write_json(out / "summary.json", summary)
    result = RunResult(sim, timeline, summary, interrupted)
    if failure is not None:
        failed = sim.save_checkpoint(out / "failed_state.npz") if out is not None else None
        raise RunFailed(
            failure,
            result,
            last_checkpoint[0] if last_checkpoint else None,
            failed,
            describe_files(out) if out is not None else "",
        ) from failure
    if out is not None:
        sim.save_checkpoint(out / "state.npz")
    return result


def format_summary(summary: dict[str, Any], top: int = 12) -> str:
    """A short table of a run's summary for the terminal."""
    p = summary["particles"]
    s = summary["step_ms"]
    lines = [
        f"scene {summary['scene']}: {p['small']} small + {p['large']} large discs, "
        f"mode {summary['mode']} ({summary.get('memory', '?')} memory), "
        f"{summary['cpu_workers']} CPU worker(s)",
        f"device {summary['device']} (PoCL threads: {summary['pocl_threads']})",
        f"memory: {summary.get('mode_reason', '?')}",
        f"{summary['steps']} steps (dt = {summary['dt_s']:.3g} s), "
        f"{summary['steps_measured']} measured",
        f"step  median {s['median']:.3f} ms   p10 {s['p10']:.3f} ms   p90 {s['p90']:.3f} ms",
        "",
        f"{'phase':<22}{'median ms':>10}",
    ]
    for name, ms in list(summary["phases_ms"].items())[:top]:
        lines.append(f"{name:<22}{ms:>10.3f}")
    if len(summary["phases_ms"]) > top:
        lines.append(f"... {len(summary['phases_ms']) - top} more in summary.json")
    return "\n".join(lines)
