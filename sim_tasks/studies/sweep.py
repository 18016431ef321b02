"""Speed against error: a grid of settings, each measured for cost and for error.

Settings: the time step as a fraction of the shortest contact time (``t_c / n``), float32
or float64, Z-order sort on or off, memory mode, CPU workers. For each setting:

* cost: the median step in ms on the scene, and ms per simulated second;
* error, measured on the scene's own box, material, radii, gravity and speeds, at the
  setting's time step (settings that differ only in memory mode or workers compute the
  same bits, so each error is measured once per time step, precision and sort; the probe
  errors once per time step and precision: a two-disc probe does not sort):

  - ``restitution_error``, ``contact_time_error``: the largest ``|measured / analytic - 1|``
    over the scene's impact probes (``sim_tasks.studies.impact.scene_probe_errors``): head-on
    small-small and large-small impacts near the origin, in the middle and at the far
    corner of the box, at its settling and slowest-bounce speeds (and its initial
    speed), each over ``phases`` contact phases; infinite when a probe's discs never
    met or never parted. The mean and range of each probe are kept in ``probes``;
  - ``resting_error``: ``|overlap / (m g / k) - 1|`` of a small disc resting on the floor at
    the far side of the box (0 without gravity);
  - ``energy_drift``: the largest ``|E(t) / E(0) - 1|`` of kinetic plus spring energy on an
    elastic gas (the scene's radius and material with e = 1, no gravity) at the far
    corner of the box, at the settling speed, over 20 contact times;
  - ``max_overlap``: the largest overlap over the small radius in the scene over
    ``horizon`` contact times;
  - ``deviation``: the largest position difference, in small radii, between the setting
    and a float64 run at ``t_c / 200`` of the scene after the same simulated time.

The Pareto front of each error metric against cost is the set of settings that no other
setting beats on both. ``sweep.json`` keeps everything (an infinite error is written as
``null``); ``choose_setting`` picks the cheapest setting that meets a scene's accuracy
targets.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from profiles import Recorder, percentiles
from taskgraph import AfterStep, DeviceError, open_device

from ..app.outputs import finite_or_none, write_json
from ..errors import InputFileError, OptionError
from ..model import metrics
from ..model.contact import contact_times, time_step
from ..model.scene import ACCURACY_METRICS, Scene, SceneError, SortOptions, validate_state
from ..model.simulation import Simulation
from .impact import probe_speeds, scene_probe_errors

REFERENCE_STEPS_PER_CONTACT = 200
ERROR_METRICS = tuple(ACCURACY_METRICS)


def with_setting(scene: Scene, steps_per_contact: float, precision: str, sort: bool) -> Scene:
    """``scene`` with the time step, precision and sort of a setting."""
    return scene.with_(
        dt=None,
        precision=precision,
        sort=replace(scene.sort, enabled=sort) if sort else SortOptions(enabled=False),
        time=replace(scene.time, steps_per_contact=float(steps_per_contact)),
    )


def gas_speed(scene: Scene) -> float:
    """The rms speed in m/s of the scene's elastic gas: the settling speed, or the fastest
    initial disc's speed in a scene without gravity (``sim_tasks.studies.impact.probe_speeds``)."""
    speeds = probe_speeds(scene)
    return speeds["settling"] if "settling" in speeds else speeds["initial"] / 2


def elastic_gas(scene: Scene, precision: str, n_side: int = 16, seed: int = 11) -> Scene:
    """A square of up to ``n_side`` x ``n_side`` small discs (fewer where the box is
    smaller) at the far corner of the scene's box, three small radii from the walls, with
    the scene's radius, stiffness and density, e = 1, no shear, no gravity, moving at
    random with rms speed :func:`gas_speed`."""
    rng = np.random.default_rng(seed)
    r = scene.small_radius
    spacing = 2.15 * r
    room = min(scene.box_size) - 6 * r
    n_side = min(n_side, int(room // spacing) + 1)
    if n_side < 2:
        raise SceneError(
            f"scene {scene.name!r}: box {scene.box_size} is too small for an elastic gas "
            f"of discs of radius {r:g}"
        )
    grid = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side)), -1).reshape(-1, 2)
    far = np.asarray(scene.box_size) - 3 * r - (n_side - 1) * spacing
    pos = np.asarray(scene.box_origin) + far + grid * spacing
    pos = pos + rng.uniform(-0.05 * r, 0.05 * r, pos.shape)
    vel = rng.normal(0, gas_speed(scene) / math.sqrt(2), pos.shape)
    gas = scene.with_(
        name=f"{scene.name}-elastic-gas",
        gravity=(0.0, 0.0),
        material=replace(scene.material, restitution=1.0, shear=0.0),
        small_pos=pos,
        small_vel=vel,
        large_radii=np.zeros(0),
        large_pos=np.zeros((0, 2)),
        large_vel=np.zeros((0, 2)),
        precision=precision,
        sort=SortOptions(enabled=False),
        accuracy={},
        accuracy_sweep=None,
    )
    validate_state(gas)
    return gas


def energy_drift(
    scene: Scene, dt: float, precision: str, device=None, contact_times_run: int = 20
) -> float:
    """Largest relative drift of kinetic plus spring energy on the scene's
    :func:`elastic_gas` at time step ``dt`` (s) over ``contact_times_run`` of its contact
    times, sampled about ten times a contact."""
    gas = elastic_gas(scene, precision).with_(dt=dt)
    sim = Simulation(gas, cpu_workers=1, device=device)
    steps_per_contact = contact_times(gas)["small-small"] / dt
    every = max(1, int(steps_per_contact // 10))
    steps = int(round(contact_times_run * steps_per_contact))
    # sampled after steps 1, 1 + every, ...: after the first step, then every `every`
    energies = metrics.energy_series(gas, sim, range(1, steps + 1, every))
    sim.run(steps - sim.steps_done)
    return max(abs(e / energies[0] - 1.0) for e in energies)


def _scene_run(scene: Scene, steps: int, device, sample_every: int) -> tuple[Simulation, float]:
    sim = Simulation(scene, cpu_workers=1, device=device)
    worst = [0.0]

    def sample(step: int) -> None:
        if step % sample_every == sample_every - 1:
            worst[0] = max(worst[0], metrics.largest_overlap(scene, sim.state()))

    sim.run(steps, observer=AfterStep(sample))
    return sim, worst[0]


def measure_cost(
    scene: Scene, mode: str, workers: int, steps: int, blocks: int = 3, device=None
) -> dict:
    """Median step (ms) of ``steps`` steps after a warm-up step, measured in ``blocks``
    recorded runs one after another on the same simulation, and ms per simulated s.

    ``step_ms_blocks`` holds each block's median step, so that the spread between blocks
    (the machine's drift over the measurement) shows beside the spread of single steps
    (``step_ms_p10``, ``step_ms_p90``)."""
    if blocks < 1 or steps < blocks:
        raise ValueError(f"cost blocks must be 1 to steps ({steps}), got {blocks}")
    sim = Simulation(scene, cpu_workers=workers, device=device, mode=mode)
    sim.run(1)
    per_block = [steps // blocks + (1 if b < steps % blocks else 0) for b in range(blocks)]
    every: list[float] = []
    block_medians: list[float] = []
    for n in per_block:
        rec = Recorder()
        sim.run(n, observer=rec)
        ms = [(end - start) * 1e-6 for _, start, end in rec.timeline().steps]
        every += ms
        block_medians.append(percentiles(ms)["median"])
    stats = percentiles(every)
    return {
        "step_ms": stats["median"],
        "step_ms_p10": stats["p10"],
        "step_ms_p90": stats["p90"],
        "step_ms_blocks": block_medians,
        "ms_per_sim_s": stats["median"] / sim.dt,
    }


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (cost, error) that no other point beats on both (lower is
    better; ties in both keep the first), in order of increasing cost."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1], i))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def warm_scene(scene: Scene, warmup: float, device=None) -> dict[str, np.ndarray]:
    """The state after ``warmup`` contact times at the scene's own setting."""
    steps = int(round(warmup * scene.time.steps_per_contact))
    warm = Simulation(scene, cpu_workers=1, device=device)
    warm.run(steps)
    st = warm.state()
    return {k: st[k] for k in ("small_pos", "small_vel", "large_pos", "large_vel")}


def probe_run(probe_scene: Scene, n: float, precision: str, phases: int, device=None) -> dict:
    """The impact probes and the energy drift of one time step and precision."""
    dt = time_step(with_setting(probe_scene, n, precision, False))
    found = scene_probe_errors(probe_scene, dt, precision, phases, device)
    found["energy_drift"] = energy_drift(probe_scene, dt, precision, device)
    return found


def state_run(
    s: Scene, horizon: float, sample: bool = True, device=None
) -> tuple[dict[str, np.ndarray], float]:
    """Positions after ``horizon`` contact times of setting scene ``s``, and the largest
    overlap over the small radius seen on the way (0 when not ``sample``)."""
    steps = int(round(horizon * s.time.steps_per_contact))
    sim, overlap = _scene_run(s, steps, device, max(1, steps // 8) if sample else steps + 1)
    st = sim.state()
    return {"small_pos": st["small_pos"], "large_pos": st["large_pos"]}, overlap


def _results(pool, runs, log) -> dict[str, Any]:
    """Each run's value by key; the first failure is raised as it was raised in the run
    (so a sweep on a cluster fails with the error it fails with in process)."""
    from .cluster import StudyProgress, raise_failure

    values: dict[str, Any] = {}
    progress = StudyProgress(len(runs), "sweep")
    try:
        for outcome in pool.run(runs, progress):
            if not outcome.ok:
                raise_failure(outcome)
            values[outcome.key] = outcome.value
            log(f"  {outcome.key}: done on {outcome.machine.get('host', '?')}")
    finally:
        progress.close()
    return values


def run_sweep(
    scene: Scene,
    steps_per_contact=(10, 20, 50, 100),
    precisions=("float32", "float64"),
    sorts=(True, False),
    modes=("shared",),
    workers=(1,),
    horizon: float = 4.0,
    warmup: float = 100.0,
    cost_steps: int = 60,
    cost_blocks: int = 3,
    phases: int = 8,
    device=None,
    log=print,
    pool=None,
) -> dict[str, Any]:
    """Measure every setting of the grid (see the module docstring); returns sweep.json's
    content.

    Args:
        horizon: the scene's simulated time, in contact times, over which ``max_overlap``
            and ``deviation`` are measured.
        warmup: contact times the scene runs first (at its own setting) so that every
            setting starts from a state with contacts; 0 starts from the scene's state.
        cost_steps, cost_blocks: each setting's cost is the median of ``cost_steps``
            steps, measured in ``cost_blocks`` recorded runs (:func:`measure_cost`).
        phases: contact phases per impact probe (evenly spaced over one step).
        pool: where the independent runs go (:func:`sim_tasks.studies.cluster.open_pool`):
            the warm-up first, then the reference, every probe, every setting's run and
            every cost measurement at once. None: in this process, on ``device``. Each run
            on a cluster opens its worker's device.
    """
    from .cluster import InProcessPool, Run, with_worker_device

    if not 1 <= cost_blocks <= cost_steps:
        raise OptionError(
            f"--cost-blocks must be 1 to --cost-steps ({cost_steps}), got {cost_blocks}"
        )
    if pool is None:
        pool = InProcessPool()
    local = isinstance(pool, InProcessPool)
    if local and device is None and scene.n_small:
        device = open_device()
    if device is not None and not device.fp64:
        raise DeviceError(
            f"the sweep measures against a float64 reference, and {device.name} lacks "
            "cl_khr_fp64: choose a device with it (--device; 'hetsim devices' lists them)"
        )
    t_c = min(contact_times(scene).values())
    probe_scene = scene  # the probes take the box, material and speeds, not the state

    def run(key: str, fn, *args) -> Run:
        if local:
            return Run(key, fn, args, {"device": device})
        return Run(key, with_worker_device, (fn, *args))

    if warmup > 0:
        steps = int(round(warmup * scene.time.steps_per_contact))
        log(f"warm-up: {steps} steps at the scene's own setting")
        warm = _results(pool, [run("warm-up", warm_scene, scene, warmup)], log)
        scene = scene.with_(**warm["warm-up"])
    ref_steps = int(round(horizon * REFERENCE_STEPS_PER_CONTACT))
    log(
        f"reference: float64, dt = t_c/{REFERENCE_STEPS_PER_CONTACT}, {ref_steps} steps; "
        f"probes, settings and costs: {pool.describe()}"
    )
    grid = list(itertools.product(steps_per_contact, precisions))
    states = list(itertools.product(steps_per_contact, precisions, sorts))
    costs = list(itertools.product(steps_per_contact, precisions, sorts, modes, workers))
    ref_scene = with_setting(scene, REFERENCE_STEPS_PER_CONTACT, "float64", scene.sort.enabled)
    runs = [run("reference", state_run, ref_scene, horizon, False)]
    runs += [run(f"probes t_c/{n:g} {p}", probe_run, probe_scene, n, p, phases) for n, p in grid]
    runs += [
        run(f"state {_key(n, p, so)}", state_run, with_setting(scene, n, p, so), horizon)
        for n, p, so in states
    ]
    runs += [
        run(
            f"cost {_key(n, p, so)} {mode} {k}w",
            measure_cost,
            with_setting(scene, n, p, so),
            mode,
            k,
            cost_steps,
            cost_blocks,
        )
        for n, p, so, mode, k in costs
    ]
    values = _results(pool, runs, log)
    reference = values["reference"][0]
    probes: dict[tuple, dict[str, Any]] = {}
    for n, precision in grid:
        probes[(n, precision)] = values[f"probes t_c/{n:g} {precision}"]
        log(f"dt = t_c/{n:g} {precision} probes: " + format_probe_line(probes[(n, precision)]))
    errors: dict[tuple, dict[str, float]] = {}
    for n, precision, sort in states:
        st, overlap = values[f"state {_key(n, precision, sort)}"]
        deviation = (
            max(
                float(np.abs(st["small_pos"] - reference["small_pos"]).max(initial=0.0)),
                float(np.abs(st["large_pos"] - reference["large_pos"]).max(initial=0.0)),
            )
            / scene.small_radius
        )
        found = probes[(n, precision)]
        errors[(n, precision, sort)] = {
            "restitution_error": found["restitution_error"],
            "contact_time_error": found["contact_time_error"],
            "resting_error": found["resting_error"],
            "energy_drift": found["energy_drift"],
            "max_overlap": overlap,
            "deviation": deviation,
        }
        log(
            f"dt = t_c/{n:g} {precision} sort {'on' if sort else 'off'}: "
            + ", ".join(f"{k} {v:.3g}" for k, v in errors[(n, precision, sort)].items())
        )
    settings = []
    for n, precision, sort, mode, k in costs:
        cost = values[f"cost {_key(n, precision, sort)} {mode} {k}w"]
        settings.append(
            {
                "steps_per_contact": n,
                "dt_s": t_c / n,
                "precision": precision,
                "sort": sort,
                "mode": mode,
                "cpu_workers": k,
                **cost,
                **errors[(n, precision, sort)],
            }
        )
        log(f"  {label(settings[-1])}: {cost['step_ms']:.3f} ms/step")
    fronts = {
        metric: pareto_front([(x["ms_per_sim_s"], x[metric]) for x in settings])
        for metric in ERROR_METRICS
    }
    speeds = probe_speeds(probe_scene)
    return {
        "scene": scene.name,
        "t_c_s": t_c,
        "horizon_contact_times": horizon,
        "warmup_contact_times": warmup,
        "reference": {"precision": "float64", "steps_per_contact": REFERENCE_STEPS_PER_CONTACT},
        "cost_steps": cost_steps,
        "cost_blocks": cost_blocks,
        "phases": phases,
        "probe_speeds": speeds,
        "gas_speed": gas_speed(probe_scene),
        "ran_on": pool.describe(),
        "settings": settings,
        "probes": [
            {"steps_per_contact": n, "precision": precision, **found}
            for (n, precision), found in probes.items()
        ],
        "pareto": fronts,
    }


def _key(n: float, precision: str, sort: bool) -> str:
    return f"t_c/{n:g} {precision} sort {'on' if sort else 'off'}"


def _range(errors: dict[str, float]) -> str:
    if not math.isfinite(errors["max"]):
        return "missed"
    return (
        f"{100 * errors['mean']:+.2f}% ({100 * errors['min']:+.2f} .. {100 * errors['max']:+.2f})"
    )


def format_probe_line(found: dict[str, Any]) -> str:
    """One line: the worst restitution and contact-time probes and the resting error."""
    parts = []
    for key in ("restitution", "contact_time"):
        if not found["impacts"]:
            continue
        worst = max(found["impacts"], key=lambda i: max(-i[key]["min"], i[key]["max"]))
        parts.append(
            f"{key.replace('_', ' ')} worst {worst['pair']} {worst['place']} "
            f"{worst['speed_name']} ({worst['speed']:.3g} m/s): {_range(worst[key])}"
        )
    if found["resting"] is not None:
        parts.append(f"resting overlap {100 * found['resting']['error']:+.3g}%")
    return "; ".join(parts)


def format_probes(sweep: dict[str, Any]) -> str:
    """Every probe's restitution and contact-time error, mean and range over the contact
    phases, per time step and precision."""
    lines = [f"Impact probes (errors over {sweep['phases']} contact phases: mean (min .. max)):"]
    for entry in sweep["probes"]:
        lines.append(f"  t_c/{entry['steps_per_contact']:g} {entry['precision']}:")
        for i in entry["impacts"]:
            lines.append(
                f"    {i['pair']:<11} {i['place']:<10} {i['speed_name']:<14} "
                f"{i['speed']:8.3g} m/s  restitution {_range(i['restitution']):<28} "
                f"contact time {_range(i['contact_time'])}"
            )
        if entry["resting"] is not None:
            lines.append(
                f"    resting on the floor: overlap {entry['resting']['overlap_m']:.4g} m "
                f"against m g / k = {entry['resting']['expected_overlap_m']:.4g} m "
                f"({100 * entry['resting']['error']:+.3g}%)"
            )
    return "\n".join(lines)


def label(s: dict[str, Any]) -> str:
    return (
        f"{_key(s['steps_per_contact'], s['precision'], s['sort'])} {s['mode']} {s['cpu_workers']}w"
    )


def format_fronts(sweep: dict[str, Any]) -> str:
    """Each metric's front, then every probe (:func:`format_probes`)."""
    lines = []
    for metric, front in sweep["pareto"].items():
        lines.append(f"Pareto front, {metric} against cost:")
        if not front:
            lines.append("  (none: every setting missed a probe contact, the error is unbounded)")
        for i in front:
            s = sweep["settings"][i]
            lines.append(
                f"  {label(s):<36} {s['step_ms']:8.3f} ms/step "
                f"{s['ms_per_sim_s'] / 1000:10.1f} s per simulated s  "
                f"{metric} {s[metric]:.3g}"
            )
    if sweep.get("probes"):
        lines.append(format_probes(sweep))
    return "\n".join(lines)


def write_sweep(
    sweep: dict[str, Any], out: str | Path, targets: dict[str, float] | None = None
) -> tuple[Path, Path]:
    """``out/sweep.json`` (an unbounded error, from a missed probe contact, as ``null``)
    and ``out/speed_vs_error.html`` (:mod:`sim_tasks.studies.sweeppage`; ``targets``: the
    scene's ``[accuracy]`` targets, whose cheapest setting the page names)."""
    from .sweeppage import write_sweep_page

    out = Path(out)
    path = write_json(out / "sweep.json", finite_or_none(sweep))
    return path, write_sweep_page(sweep, out / "speed_vs_error.html", targets)


def choose_setting(sweep: dict[str, Any], targets: dict[str, float]) -> dict[str, Any]:
    """The cheapest measured setting meeting every target (metric -> upper bound).

    Raises:
        SceneError: no setting meets them, naming the best each target could get.
    """
    unknown = sorted(set(targets) - set(ERROR_METRICS))
    if unknown:
        raise SceneError(
            f"accuracy targets {unknown} are not metrics of the sweep ({', '.join(ERROR_METRICS)})"
        )
    absent = sorted(m for m in targets if any(m not in s for s in sweep["settings"]))
    if absent:
        raise InputFileError(
            f"the sweep of scene {sweep['scene']!r} does not measure {absent} (an older "
            "sweep): run 'hetsim sweep' again"
        )
    ok = [s for s in sweep["settings"] if all(s[m] <= v for m, v in targets.items())]
    if not ok:
        best = {m: min(s[m] for s in sweep["settings"]) for m in targets}

        def said(m: str) -> str:
            if math.isfinite(best[m]):
                return f"best measured {best[m]:.3g}"
            return "every setting missed a probe contact"

        raise SceneError(
            "no measured setting meets the accuracy targets "
            + ", ".join(f"{m} <= {v:g} ({said(m)})" for m, v in targets.items())
            + f" in the sweep of scene {sweep['scene']!r}; widen the sweep or the targets"
        )
    return min(ok, key=lambda s: (s["ms_per_sim_s"], s["steps_per_contact"]))


def load_sweep(path: str | Path) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputFileError(
            f"no sweep at {str(path)!r}: run 'hetsim sweep --scene NAME --out DIR' first"
        ) from None
    except json.JSONDecodeError as exc:
        raise InputFileError(f"{path}: not valid JSON ({exc})") from None
    if "settings" not in data or "scene" not in data:
        raise InputFileError(f"{path}: not a hetsim sweep (no 'settings')")
    for s in data["settings"]:
        for metric in ERROR_METRICS:
            if metric in s and s[metric] is None:  # written for an unbounded error
                s[metric] = math.inf
    return data


def apply_targets(scene: Scene, sweep_path: str | Path | None) -> tuple[Scene, dict, str]:
    """The scene with the cheapest setting that meets its accuracy targets, the setting,
    and a sentence saying which it chose and why."""
    path = sweep_path or scene.accuracy_sweep
    if path is None:
        raise SceneError(
            f"scene {scene.name!r} states accuracy targets but names no sweep: give "
            "accuracy.sweep in the scene or --sweep FILE (from 'hetsim sweep')"
        )
    sweep = load_sweep(path)
    if sweep["scene"] != scene.name:
        raise InputFileError(
            f"the sweep {str(path)!r} measured scene {sweep['scene']!r}, not {scene.name!r}"
        )
    chosen = choose_setting(sweep, scene.accuracy)
    tuned = with_setting(scene, chosen["steps_per_contact"], chosen["precision"], chosen["sort"])
    met = ", ".join(f"{m} {chosen[m]:.3g} <= {v:g}" for m, v in scene.accuracy.items())
    why = (
        f"accuracy targets met by the cheapest measured setting: {label(chosen)} "
        f"({chosen['step_ms']:.3f} ms/step; {met}) from {path}"
    )
    return tuned, chosen, why
