"""The ``replay`` section: the what-if replay (:mod:`sim_tasks.studies.prediction`) against
measured runs. Each round runs the replay scene in shared memory on 3, 2 and 1 workers and in
copy memory on 3 and 1, one after another; each prediction replays one of the round's runs
on ``this-machine`` as another (:data:`REPLAY_PREDICTIONS`: the other memory mode, worker
count or both; in the memory mechanism that run used, SVM or mapped for shared mode) and is
divided by the round's measured median step of that other run. The
figure is the median of the rounds' ratios.

After its five runs a round runs them again in reverse order (ABCDE EDCBA: a drift of
the machine's speed that is linear across the round moves both halves alike). The first
run of each configuration is the one recorded, replayed and divided by; the second
measures the machine's own repeatability: its median step over the first's is the
*repeat ratio* (:func:`repeat_ratios`), and ``exp(median |log r|)`` over the ratios is the
*repeat spread* (:func:`repeat_spread`), the factor by which two measurements of one
configuration, seconds apart, typically differ. A prediction whose miss is within the
spread (:func:`within_repeat_spread`) is as close as a second measurement typically is.
The spread pooled over every run and round is the yardstick: one run's own, a median of
a few rounds, moves too much from one suite run to the next."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from profiles.stats import median

from ..config import SuiteConfig
from ..figures import REPLAY_FACTOR, REPLAY_TOLERANCE, figure, plain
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


def repeat_ratios(
    first_ms: Mapping[str, Sequence[float]], repeat_ms: Mapping[str, Sequence[float]]
) -> dict[str, list[float]]:
    """By run key, per round, the repeat run's median step over the first run's (both ms;
    NaN where the first is not positive or either is NaN). Keys of ``first_ms``; each pair
    of lists must have one value per round."""
    out: dict[str, list[float]] = {}
    for key, firsts in first_ms.items():
        out[key] = [
            second / first if first > 0 and second == second else math.nan
            for first, second in zip(firsts, repeat_ms[key], strict=True)
        ]
    return out


def repeat_spread(ratios: Iterable[float]) -> float:
    """``exp(median |log r|)`` over the positive finite ``ratios``: the factor (>= 1) by
    which two measurements typically differ, either way; NaN when there are none."""
    logs = [abs(math.log(r)) for r in ratios if r > 0 and math.isfinite(r)]
    return math.exp(median(logs)) if logs else math.nan


def within_repeat_spread(ratio: float | None, spread: float | None) -> bool | None:
    """Whether a prediction over a measurement (``ratio``) misses by no more than the
    target's repeat spread (a factor >= 1): ``|log ratio| <= |log spread|``; None when
    either is not a positive finite number."""
    if ratio is None or spread is None:
        return None
    if not (ratio > 0 and spread > 0 and math.isfinite(ratio) and math.isfinite(spread)):
        return None
    return bool(abs(math.log(ratio)) <= abs(math.log(spread)))


def repeatability(
    first_ms: Mapping[str, Sequence[float]], repeat_ms: Mapping[str, Sequence[float]]
) -> dict[str, Any]:
    """The section's ``repeat`` entry from the first and repeat median steps (ms) by run
    key, per round: ``ratios`` (by key, per round, repeat / first), ``repeat_over_first``
    (by key, their median), ``spread_by_run`` (by key, :func:`repeat_spread` of its
    ratios) and ``spread`` (:func:`repeat_spread` over every key and round). Plain data
    for JSON: an undefined number (no valid ratio) is None."""
    ratios = repeat_ratios(first_ms, repeat_ms)
    return {
        "ratios": {key: [plain(r) for r in rs] for key, rs in ratios.items()},
        "repeat_over_first": {
            key: plain(median(r for r in rs if r == r)) for key, rs in ratios.items()
        },
        "spread_by_run": {key: plain(repeat_spread(rs)) for key, rs in ratios.items()},
        "spread": plain(repeat_spread(r for rs in ratios.values() for r in rs)),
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
    repeat_ms: dict[str, list[float]] = {key: [] for key, _, _ in REPLAY_RUNS}
    measured: dict[str, list[float]] = {key: [] for key in REPLAY_PREDICTIONS}
    predicted: dict[str, list[float]] = {key: [] for key in REPLAY_PREDICTIONS}
    link_source = ""
    predicted_memory: dict[str, str] = {}

    def run(mode: str, workers: int):
        return run_scene(
            scene,
            config.replay_steps,
            cpu_workers=workers,
            mode=mode,
            pocl_threads=pocl_threads,
            progress=False,
        ).timeline

    for _ in range(rounds):
        recordings = {}
        for key, mode, workers in REPLAY_RUNS:
            recordings[key] = run(mode, workers)
            runs_ms[key].append(median_ms(recordings[key]))
        for key, mode, workers in reversed(REPLAY_RUNS):
            repeat_ms[key].append(median_ms(run(mode, workers)))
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
    repeat = repeatability(runs_ms, repeat_ms)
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
        # by run key: the same configuration run again later in the round (reverse order)
        "repeat_ms": repeat_ms,
        "repeat": repeat,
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
            # an extra judgement: as close as one configuration measured twice typically is
            "within_repeat_spread": within_repeat_spread(ratio, repeat["spread"]),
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
    for key in runs_ms:
        figures[f"replay.{key}_repeat_over_first"] = figure(
            repeat["repeat_over_first"][key],
            "1",
            "info",
            note=f"median over rounds of the {key} run's second median step in the round "
            "over its first",
        )
    figures["replay.repeat_spread"] = figure(
        repeat["spread"],
        "1",
        "info",
        note="exp(median over runs and rounds of |log(repeat / first)|): the factor by "
        "which two measurements of one configuration in a round typically differ",
    )
    return section, figures


def format_replay(results: dict[str, Any]) -> list[str]:
    """The report's replay lines (none without a ``replay`` section): the prediction table,
    then each run measured twice in its rounds (the lines are left out for results written
    before the repeat runs)."""
    rp = results.get("replay")
    if not rp:
        return []
    lines = [
        "",
        f"replay ({rp['particles'][0]} + {rp['particles'][1]} discs, {rp['rounds']} rounds "
        f"of {rp['steps']} steps): each recording replayed on this-machine as another "
        "run, predicted / measured median step (median of the rounds; within "
        f"{rp['tolerance']:.0%}?):",
    ]
    for key, (source, target) in REPLAY_PREDICTIONS.items():
        sec = rp[key]
        measured = ", ".join(f"{x:.3f}" for x in rp["measured_ms"][key])
        lines.append(
            f"  {source + ' -> ' + target:<18} measured {measured}"
            f"  predicted {', '.join(f'{x:.3f}' for x in rp['predicted_ms'][key])} ms"
            f"  ratio {sec['predicted_over_measured']:.3f} "
            f"({'within' if sec['within_tolerance'] else 'OUTSIDE'})"
        )
    if rp.get("link_source"):
        lines.append(f"  copy-mode link: {rp['link_source']}")
    repeat = rp.get("repeat")
    if not repeat:
        return lines
    lines.append(
        "  each run measured twice a round (the runs again in reverse order): median step, "
        "first / repeat ms, repeat / first, its median and spread over the rounds"
    )
    for key in rp["runs_ms"]:
        lines.append(
            f"  {key:<18} first {_numbers(rp['runs_ms'][key])}  repeat "
            f"{_numbers(rp['repeat_ms'][key])} ms  ratio {_numbers(repeat['ratios'][key])} "
            f"(median {_number(repeat['repeat_over_first'][key])}, "
            f"spread x{_number(repeat['spread_by_run'][key])})"
        )
    judged = [rp[key].get("within_repeat_spread") for key in REPLAY_PREDICTIONS if key in rp]
    lines.append(
        "  same configuration measured twice in a round: typically "
        f"x{_number(repeat['spread'], 2)} apart (median over runs and rounds); predictions "
        f"within that: {sum(1 for j in judged if j)} of {len(judged)}"
    )
    return lines


def _number(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _numbers(values: Iterable[float | None]) -> str:
    return ", ".join(_number(v) for v in values)
