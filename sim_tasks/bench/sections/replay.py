"""The ``replay`` section: the what-if replay (:mod:`sim_tasks.studies.prediction`) against
measured runs. Each round runs the replay scene in shared memory on 3, 2 and 1 workers and in
copy memory on 3 and 1, one after another; each prediction replays one of the round's runs
on ``this-machine`` as another (:data:`REPLAY_PREDICTIONS`: the other memory mode, worker
count or both; in the memory mechanism that run used, SVM or mapped for shared mode) and is
divided by the round's measured median step of that other run. The
figure is the median of the rounds' ratios."""

from __future__ import annotations

from typing import Any

from profiles.stats import median

from ..config import SuiteConfig
from ..figures import REPLAY_FACTOR, REPLAY_TOLERANCE, figure
from ..scenes import replay_scene
from .common import log

#: The runs of a replay round: ``(key, memory mode, CPU workers)``.
REPLAY_RUNS = (
    ("shared3", "shared", 3),
    ("shared2", "shared", 2),
    ("shared1", "shared", 1),
    ("copy3", "copy", 3),
    ("copy1", "copy", 1),
)
_RUN = {key: (mode, workers) for key, mode, workers in REPLAY_RUNS}

#: Each prediction by key: ``(recorded run, predicted run)``. The first three (keyed by
#: their target) predict from the shared 3-worker run, as the section always has; the others
#: cross worker counts (1 <-> 2 <-> 3) and memory modes in both directions.
REPLAY_PREDICTIONS: dict[str, tuple[str, str]] = {
    "shared3": ("shared3", "shared3"),
    "copy3": ("shared3", "copy3"),
    "shared1": ("shared3", "shared1"),
    "shared3_to_shared2": ("shared3", "shared2"),
    "shared1_to_shared3": ("shared1", "shared3"),
    "shared2_to_shared1": ("shared2", "shared1"),
    "shared1_to_shared2": ("shared1", "shared2"),
    "copy3_to_copy1": ("copy3", "copy1"),
    "copy1_to_copy3": ("copy1", "copy3"),
    "copy3_to_shared1": ("copy3", "shared1"),
    "shared1_to_copy3": ("shared1", "copy3"),
}


def bench_replay(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """The replay's predictions over measured runs, rounds interleaved (module docstring).

    A ratio is taken within a round (a recording, predicted, over the round's run of the
    target, measured seconds apart), so that a change in the machine's speed between rounds
    cancels; the figure is the median of the rounds' ratios.
    """
    from profiles import default_skip_steps, step_summary
    from sim_tasks.app.runner import run_scene
    from sim_tasks.studies.prediction import THIS_MACHINE_LINK, replay_timeline

    scene = replay_scene(config.replay_small, config.replay_large)
    pocl_threads = device.pocl_threads if device is not None else None
    rounds = max(1, config.replay_rounds)
    log(progress, f"replay: {rounds} rounds of {', '.join(k for k, _, _ in REPLAY_RUNS)}")

    def median_ms(tl) -> float:
        return step_summary(tl, skip_steps=default_skip_steps(tl))["step_ms"]["median"]

    runs_ms: dict[str, list[float]] = {key: [] for key, _, _ in REPLAY_RUNS}
    measured: dict[str, list[float]] = {key: [] for key in REPLAY_PREDICTIONS}
    predicted: dict[str, list[float]] = {key: [] for key in REPLAY_PREDICTIONS}
    link_source = ""
    predicted_memory: dict[str, str] = {}
    for _ in range(rounds):
        recordings = {}
        for key, mode, workers in REPLAY_RUNS:
            result = run_scene(
                scene,
                config.replay_steps,
                cpu_workers=workers,
                mode=mode,
                pocl_threads=pocl_threads,
                progress=False,
            )
            recordings[key] = result.timeline
            runs_ms[key].append(median_ms(result.timeline))
        for key, (source, target) in REPLAY_PREDICTIONS.items():
            workers = _RUN[target][1]
            # the mechanism the target ran (shared mode is SVM or mapped buffers by the
            # device): a copy recording alone would replay "shared" as mapped
            mechanism = recordings[target].run.memory
            predicted_memory[key] = mechanism
            tl = replay_timeline(
                recordings[source], "this-machine", mode=mechanism, cpu_workers=workers, scene=scene
            )
            predicted[key].append(median_ms(tl))
            measured[key].append(runs_ms[target][-1])
            if key == "copy3":
                link_source = (tl.run.replay or {})["link_source"]
    section: dict[str, Any] = {
        "scene": scene.name,
        "particles": [scene.n_small, scene.n_large],
        "steps": config.replay_steps,
        "rounds": rounds,
        "runs": {key: {"memory": mode, "cpu_workers": w} for key, mode, w in REPLAY_RUNS},
        "predictions": {key: list(pair) for key, pair in REPLAY_PREDICTIONS.items()},
        # by prediction key: the memory mechanism replayed (the target run's)
        "predicted_memory": predicted_memory,
        "machine": "this-machine",
        "link_source": link_source,
        "default_link": {
            "bandwidth_gb_s": THIS_MACHINE_LINK.bandwidth_gb_s,
            "latency_us": THIS_MACHINE_LINK.latency_us,
        },
        "runs_ms": runs_ms,
        # by prediction key: the measured median step of its target, per round
        "measured_ms": measured,
        "predicted_ms": predicted,
        "tolerance": REPLAY_TOLERANCE,
    }
    figures: dict[str, Any] = {}
    for key, (source, target) in REPLAY_PREDICTIONS.items():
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
            note=f"median over rounds of the {source} run replayed as {target}, over the "
            f"round's measured {target} median step",
        )
    for key in runs_ms:
        figures[f"replay.{key}_measured_ms"] = figure(median(runs_ms[key]), "ms", "info")
    for key in ("shared3", "copy3", "shared1"):
        figures[f"replay.{key}_predicted_ms"] = figure(median(predicted[key]), "ms", "info")
    return section, figures
