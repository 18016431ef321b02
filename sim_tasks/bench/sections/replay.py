"""The ``replay`` section: the what-if replay (:mod:`sim_tasks.studies.prediction`) against measured
runs: rounds of a shared-memory run on 3 workers (the recording), a copy-memory run on 3
workers and a shared run on 1 worker, interleaved; each round's shared run replayed on
``this-machine`` as copy memory, on 1 worker and as itself, over the round's measured
median step (the median of the rounds' ratios)."""

from __future__ import annotations

from typing import Any

from profiles.stats import median

from ..config import SuiteConfig
from ..figures import REPLAY_FACTOR, REPLAY_TOLERANCE, figure
from ..scenes import replay_scene
from .common import log

#: The runs of a replay round: ``(key, memory mode, CPU workers)``; the first is the
#: recording the others are predicted from.
REPLAY_RUNS = (("shared3", "shared", 3), ("copy3", "copy", 3), ("shared1", "shared", 1))


#: What each prediction replays the round's shared recording as (``replay_timeline``
#: arguments, besides the ``this-machine`` preset and, for another worker count, the scene).
REPLAY_PREDICTIONS: dict[str, dict[str, Any]] = {
    "shared3": {},
    "copy3": {"mode": "copy"},
    "shared1": {"cpu_workers": 1},
}


def bench_replay(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """The replay's predictions over measured runs, rounds interleaved (module docstring).

    A ratio is taken within a round (its shared recording, predicted, over its run of the
    target, measured seconds apart), so that a change in the machine's speed between
    rounds cancels; the figure is the median of the rounds' ratios.
    """
    from profiles import default_skip_steps, step_summary
    from sim_tasks.app.runner import run_scene
    from sim_tasks.studies.prediction import THIS_MACHINE_LINK, replay_timeline

    scene = replay_scene(config.replay_small, config.replay_large)
    pocl_threads = device.pocl_threads if device is not None else None
    rounds = max(1, config.replay_rounds)
    log(progress, f"replay: {rounds} rounds of shared 3 workers, copy 3 workers, shared 1")

    def median_ms(tl) -> float:
        return step_summary(tl, skip_steps=default_skip_steps(tl))["step_ms"]["median"]

    measured: dict[str, list[float]] = {key: [] for key, _, _ in REPLAY_RUNS}
    predicted: dict[str, list[float]] = {key: [] for key in REPLAY_PREDICTIONS}
    link_source = ""
    for _ in range(rounds):
        recording = None
        for key, mode, workers in REPLAY_RUNS:
            result = run_scene(
                scene,
                config.replay_steps,
                cpu_workers=workers,
                mode=mode,
                pocl_threads=pocl_threads,
                progress=False,
            )
            measured[key].append(median_ms(result.timeline))
            if recording is None:
                recording = result.timeline
        assert recording is not None  # REPLAY_RUNS is not empty
        for key, args in REPLAY_PREDICTIONS.items():
            extra = {"scene": scene} if "cpu_workers" in args else {}
            tl = replay_timeline(recording, "this-machine", **args, **extra)
            predicted[key].append(median_ms(tl))
            if args.get("mode") == "copy":
                link_source = (tl.run.replay or {})["link_source"]
    section: dict[str, Any] = {
        "scene": scene.name,
        "particles": [scene.n_small, scene.n_large],
        "steps": config.replay_steps,
        "rounds": rounds,
        "recording": "shared memory, 3 CPU workers",
        "machine": "this-machine",
        "link_source": link_source,
        "default_link": {
            "bandwidth_gb_s": THIS_MACHINE_LINK.bandwidth_gb_s,
            "latency_us": THIS_MACHINE_LINK.latency_us,
        },
        "measured_ms": measured,
        "predicted_ms": predicted,
        "tolerance": REPLAY_TOLERANCE,
    }
    figures: dict[str, Any] = {}
    for key in REPLAY_PREDICTIONS:
        ratios = [p / m for p, m in zip(predicted[key], measured[key], strict=True)]
        ratio = median(ratios)
        section[key] = {
            "ratios": ratios,
            "predicted_over_measured": ratio,
            "within_tolerance": bool(abs(ratio - 1.0) <= REPLAY_TOLERANCE),
        }
        figures[f"replay.{key}_predicted_over_measured"] = figure(
            ratio,
            "1",
            "ratio",
            better="one",
            factor=REPLAY_FACTOR,
            note="median over rounds of the shared recording's prediction over the round's "
            "measured median step",
        )
        figures[f"replay.{key}_measured_ms"] = figure(median(measured[key]), "ms", "info")
        figures[f"replay.{key}_predicted_ms"] = figure(median(predicted[key]), "ms", "info")
    return section, figures
