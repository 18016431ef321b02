"""``hetsim bench``: the regression-benchmark suite, its comparison with a baseline, and
the machine facts that go with a result (``docs/benchmarks.md``).

The suite has six sections, each a function of a :class:`SuiteConfig`:

``paper``
    the paper scene in each memory mode through :func:`sim_tasks.runner.run_scene`,
    ``paper_repeats`` runs interleaved with blocks of the hand-written numba reference
    step (:mod:`kernels.numba_dem`) on the same 50,000 small discs: step time and every
    phase (median, p10, p90 over the measured steps of all runs, in ms), each also over the
    reference's step time measured in the same run; and from the timelines where the step
    goes: kernel launches and other device commands per step, their enqueue cost, the
    control thread's dispatch and bookkeeping not covered by device work, the time when
    nothing computes, the gap between steps, the critical path of the median step;
``recording``
    the paper scene in shared memory with the recording on and off, in alternating blocks
    (ABBA) on one simulation: the recording's share of the step, measured and modelled
    (spans per step times the cost of one ``Recorder.on_span``);
``overhead``
    the scheduler overhead per task from :func:`profiles.overhead.measure` (empty tasks),
    recorded and not, the best of ``overhead_rounds`` calls, each also over a fixed
    pure-Python workload timed beside it;
``scaling``
    small-disc-only scenes (no large discs, packing 0.5, the paper's box scaled with
    sqrt(N), the paper's sort) for N from 10,000 to 1,000,000: hetsim's time per step
    (wall time between step ends, recording on) in blocks alternating with the numba
    reference on the same discs in the same memory order, their ratio, time per disc, and
    fits of each side's best block against N: the exponent b of t = a N^b and
    t = t0 + c N;
``accuracy``
    the restitution and contact-time errors of the binary impact
    (:func:`sim_tasks.impact.measure_impact`) and the relative drift of the total energy
    (kinetic + spring, :func:`sim_tasks.metrics.total_energy`) of an elastic gas (e = 1,
    no shear, no gravity, away from the walls) over a fixed number of steps;
``replay``
    the what-if replay (:mod:`sim_tasks.replay`) against measured runs: rounds of a
    shared-memory run on 3 workers (the recording), a copy-memory run on 3 workers and a
    shared run on 1 worker, interleaved; each round's shared run replayed on
    ``this-machine`` as copy memory, on 1 worker and as itself, over the round's measured
    median step (the median of the rounds' ratios).

Every number a comparison looks at is a *figure* in ``results["figures"]``:
``{"value", "unit", "kind", "better", "gate"}``. The gate says when a change is a
regression (:func:`gate_verdict`): timing figures are compared as ratios measured in the
same run (``kind = "ratio"``) with a factor, absolute times only with a wide factor and
only on the same machine, accuracy figures with tight absolute bounds, counts exactly.
Time units: ms unless a name ends in ``_us``; fractions are of the step (0..1).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import fnmatch
import heapq
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

FORMAT = "hetsim-bench"
VERSION = 1
SECTIONS = ("paper", "recording", "overhead", "scaling", "accuracy", "replay")
REPO_ROOT = Path(__file__).resolve().parents[1]

# -- gates: when a change is a regression ------------------------------------------------
#: In-run ratio of the step (or a phase) to the reference kernel: flagged beyond this factor.
RATIO_FACTOR = 1.35
#: The same for phases and per-task overheads, which are shorter and noisier.
PHASE_RATIO_FACTOR = 1.5
#: Scheduler overhead per task over the Python reference: thread hand-offs are OS wake-ups,
#: which vary with the machine's load more than computation does.
OVERHEAD_RATIO_FACTOR = 2.0
#: Absolute times drift with the machine's load: only a wide factor, same machine only.
TIME_FACTOR = 2.5
#: Phases shorter than this (ms) are reported but not gated: timer noise dominates them.
PHASE_FLOOR_MS = 0.1
#: Fractions of the step (scheduler share, time with nothing computing): absolute rise
#: allowed.
FRACTION_ABS = 0.05
#: The recording's measured share is a small difference of two noisy times (it moved
#: between -7 % and +9 % over quiet runs here): only a large rise is flagged. Its model
#: (spans x cost of one span) is steady and gated tighter.
RECORDING_ABS = 0.10
RECORDING_MODEL_ABS = 0.02
#: Scaling exponents: absolute rise allowed.
EXPONENT_ABS = 0.15
#: Restitution and contact-time errors (relative): rise of ``|error|`` allowed.
IMPACT_ABS = 1e-3
#: Energy drift of the elastic gas (relative): rise of ``|drift|`` allowed, per precision.
ENERGY_ABS = {"float32": 2e-4, "float64": 2e-5}

#: Replay predictions over measured runs (``better = "one"``: judged by max(r, 1/r)):
#: flagged when the error factor grows by more than this. Paired rounds moved the error
#: by up to about 10 % between quiet sets here (docs/replay.md).
REPLAY_FACTOR = 1.2
#: The replay's validation target: a prediction within this fraction of the measured
#: median step (reported beside the figures, not a gate).
REPLAY_TOLERANCE = 0.15

# -- performance targets (issue 6, part 4; 2-core machine) ---------------------------------
TARGET_STEP_MS = 4.0
TARGET_SCHED_FRACTION = 0.10
TARGET_SMALL_RATIO = 1.5


# -- configuration ---------------------------------------------------------------------
@dataclass(frozen=True)
class SuiteConfig:
    """What the suite runs. Times in s, counts of steps unless named otherwise."""

    name: str = "quick"
    paper_scene: str = "paper"  #: a preset or TOML file; its small discs feed the reference
    #: ``shared`` uses the device's best zero-copy mechanism (fine-grained SVM on PoCL);
    #: ``mapped`` forces map/unmap commands, for comparison.
    modes: tuple[str, ...] = ("shared", "mapped", "copy")
    cpu_workers: int | None = None  #: None: cores - 1, at least 1 (as ``hetsim run``)
    paper_steps: int = 200  #: per run (the first is warm-up)
    paper_repeats: int = 3  #: runs per mode
    reference_steps: int = 20  #: reference steps per block (one block before each run, one after)
    recording_blocks: int = 8  #: ABBA pairs of (recorded, unrecorded) blocks
    recording_block_steps: int = 40
    overhead_width: int = 100  #: empty tasks a step
    overhead_steps: int = 10
    overhead_repeats: int = 3
    overhead_rounds: int = 3  #: calls of profiles.overhead.measure; the best of them counts
    scaling_counts: tuple[int, ...] = (10_000, 30_000, 50_000, 100_000, 300_000, 1_000_000)
    scaling_ratio_count: int = 50_000  #: N of the headline hetsim / reference ratio
    scaling_block_s: float = 0.2  #: time budget of one block, s
    scaling_blocks: int = 6  #: hetsim blocks, each between two reference blocks
    scaling_min_steps: int = 4
    scaling_max_steps: int = 150
    impact_restitutions: tuple[float, ...] = (0.5,)
    gas_side: int = 20  #: the gas is gas_side^2 small discs and 2 large ones
    gas_steps: int = 2000
    gas_samples: int = 10  #: energy samples over the run (plus the start)
    gas_precisions: tuple[str, ...] = ("float32", "float64")
    replay_small: int = 20_000  #: small discs of the replay's scene (:func:`replay_scene`)
    replay_large: int = 200
    replay_steps: int = 150  #: per recorded run (the first is warm-up)
    replay_rounds: int = 3  #: rounds of (shared 3 workers, copy 3 workers, shared 1 worker)


QUICK = SuiteConfig()
FULL = SuiteConfig(
    name="full",
    paper_steps=300,
    paper_repeats=5,
    reference_steps=30,
    recording_blocks=8,
    recording_block_steps=50,
    overhead_width=200,
    overhead_steps=20,
    overhead_repeats=5,
    overhead_rounds=3,
    scaling_counts=(10_000, 20_000, 50_000, 100_000, 200_000, 500_000, 1_000_000),
    scaling_block_s=0.6,
    scaling_blocks=7,
    scaling_max_steps=300,
    impact_restitutions=(0.3, 0.5, 0.9),
    gas_steps=5000,
    gas_samples=25,
    replay_steps=200,
    replay_rounds=5,
)


# -- small statistics and interval helpers ------------------------------------------------
def _pct(values: Iterable[float]) -> dict[str, float]:
    """``median``, ``p10``, ``p90`` of ``values`` (NaN when empty)."""
    import numpy as np

    arr = np.asarray(list(values), dtype=float)
    if not arr.size:
        return {"median": math.nan, "p10": math.nan, "p90": math.nan}
    p10, med, p90 = np.percentile(arr, [10, 50, 90])
    return {"median": float(med), "p10": float(p10), "p90": float(p90)}


def _median(values: Iterable[float]) -> float:
    values = list(values)
    return float(statistics.median(values)) if values else math.nan


#: An in-run ratio divides the best block of one side by the best block of the other, a
#: block's figure being the lower quartile of its per-step times. The machine's load comes
#: and goes: the best of several blocks, interleaved in time, is the one least disturbed,
#: and the lower quartile drops the steps preempted inside it. On a quiet machine this is
#: within a few percent of a ratio of medians (the medians are kept in the sections).
RATIO_QUANTILE = 25


def _low(values: Iterable[float]) -> float:
    """The :data:`RATIO_QUANTILE` percentile of ``values`` (NaN when empty)."""
    import numpy as np

    arr = np.asarray(list(values), dtype=float)
    return float(np.percentile(arr, RATIO_QUANTILE)) if arr.size else math.nan


def _best_ratio(blocks: Iterable[float], reference_blocks: Iterable[float]) -> float:
    """min(blocks) / min(reference_blocks): the in-run ratio (NaN when either is empty)."""
    a = [x for x in blocks if x == x]
    b = [x for x in reference_blocks if x == x]
    return min(a) / min(b) if a and b and min(b) > 0 else math.nan


def _union(intervals: Iterable[tuple[int, int]]) -> list[tuple[int, int]]:
    """Sorted disjoint union of ``(start, end)`` intervals (empty ones dropped)."""
    out: list[list[int]] = []
    for s, e in sorted(intervals):
        if e <= s:
            continue
        if out and s <= out[-1][1]:
            out[-1][1] = max(out[-1][1], e)
        else:
            out.append([s, e])
    return [(s, e) for s, e in out]


def _clip(intervals: Iterable[tuple[int, int]], lo: int, hi: int) -> list[tuple[int, int]]:
    return [(max(s, lo), min(e, hi)) for s, e in intervals if min(e, hi) > max(s, lo)]


def _length(merged: Iterable[tuple[int, int]]) -> int:
    return sum(e - s for s, e in merged)


def _complement(merged: list[tuple[int, int]], lo: int, hi: int) -> list[tuple[int, int]]:
    """``[lo, hi)`` minus a sorted disjoint interval list."""
    out, cursor = [], lo
    for s, e in merged:
        if s > cursor:
            out.append((cursor, min(s, hi)))
        cursor = max(cursor, e)
    if cursor < hi:
        out.append((cursor, hi))
    return [(s, e) for s, e in out if e > s]


def _intersection(a: list[tuple[int, int]], b: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Intersection of two sorted disjoint interval lists."""
    i = j = 0
    out = []
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi > lo:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


# -- figures -----------------------------------------------------------------------------
def figure(
    value: float,
    unit: str,
    kind: str,
    better: str = "lower",
    factor: float | None = None,
    abs_tol: float | None = None,
    note: str = "",
) -> dict[str, Any]:
    """One comparable number.

    Args:
        value: the figure.
        unit: ``ms``, ``us``, ``ns``, ``1`` (a ratio or fraction), ``count``.
        kind: ``ratio`` (timing over a reference measured in the same run), ``time``
            (absolute; compared only on the same machine), ``fraction`` (of the step),
            ``count``, ``exponent``, ``accuracy``, or ``info`` (never gated).
        better: ``lower``, ``higher``, ``zero`` (closer to zero is better: signed errors)
            or ``one`` (closer to 1 is better: a prediction over a measurement, judged by
            its error factor max(r, 1/r)).
        factor: a regression needs the figure worse by more than this factor ...
        abs_tol: ... and (or only, without a factor) worse by more than this amount.
    """
    gate = None
    if kind != "info" and (factor is not None or abs_tol is not None):
        gate = {"factor": factor, "abs": abs_tol}
    out = {"value": _plain(value), "unit": unit, "kind": kind, "better": better, "gate": gate}
    if note:
        out["note"] = note
    return out


def _plain(value: Any) -> Any:
    """A JSON-friendly number: NaN and infinities become None."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def gate_verdict(old: dict[str, Any], new: dict[str, Any]) -> tuple[str, str]:
    """``(verdict, change)`` of one figure: verdict ``ok``, ``REGRESSED``, ``improved`` or
    ``info``; change the ratio (``x1.07``) or difference (``+0.0012``) of new to old.

    For a figure whose better direction is ``lower`` (``zero``: compare magnitudes;
    ``one``: compare error factors max(r, 1/r)), the
    worsening is ``new / old`` and ``new - old``. A gate with a factor and an absolute
    floor regresses only when both are exceeded; a gate with one of them, when it is.
    """
    a, b = old.get("value"), new.get("value")
    gate = new.get("gate")
    if a is None or b is None:
        return ("info" if gate is None else "ok"), "n/a"
    if new.get("better") == "zero":
        a, b = abs(a), abs(b)
    elif new.get("better") == "one" and a > 0 and b > 0:
        a, b = max(a, 1.0 / a), max(b, 1.0 / b)
    sign = -1.0 if new.get("better") == "higher" else 1.0
    worse_by = sign * (b - a)
    ratio = (b / a) if a else math.inf if b else 1.0
    worse_ratio = ratio if sign > 0 else (1.0 / ratio if ratio else math.inf)
    use_ratio = gate is not None and gate.get("factor") is not None
    change = f"x{ratio:.3g}" if (use_ratio or (gate is None and a)) else f"{b - a:+.3g}"
    if gate is None:
        return "info", change
    factor, abs_tol = gate.get("factor"), gate.get("abs")
    checks_worse, checks_better = [], []
    if factor is not None:
        checks_worse.append(worse_ratio > factor)
        checks_better.append(worse_ratio < 1.0 / factor)
    if abs_tol is not None:
        checks_worse.append(worse_by > abs_tol)
        checks_better.append(-worse_by > abs_tol)
    if all(checks_worse):
        return "REGRESSED", change
    if all(checks_better):
        return "improved", change
    return "ok", change


def _limit_text(fig: dict[str, Any]) -> str:
    gate = fig.get("gate")
    if gate is None:
        return "-"
    parts = []
    if gate.get("factor") is not None:
        parts.append(f"x{gate['factor']:g}")
    if gate.get("abs") is not None:
        parts.append(f"+{gate['abs']:.3g}")
    return " & ".join(parts)


# -- machine, versions, commit --------------------------------------------------------------
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else :func:`platform.processor`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(device: Any = None) -> dict[str, Any]:
    """CPU model, cores, OS, Python, numba threads and the OpenCL device of this run."""
    import numba

    try:
        usable: int | None = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel function has run yet
        layer = numba.config.THREADING_LAYER  # type: ignore[attr-defined]  # set at import
    info = {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "machine": platform.machine(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "numba_threads": numba.get_num_threads(),
        "numba_threading_layer": layer,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "gomp_spincount": os.environ.get("GOMP_SPINCOUNT"),
        "opencl_device": None,
        "opencl_is_gpu": None,
        "pocl_threads": None,
    }
    if device is not None:
        info["opencl_device"] = device.name
        info["opencl_is_gpu"] = device.is_gpu
        info["pocl_threads"] = device.pocl_threads
        try:
            info["opencl_version"] = device.cl_device.version
            info["opencl_driver"] = device.cl_device.driver_version
        except Exception:  # noqa: BLE001 - a device without these queries
            pass
    return info


PACKAGES = (
    "hetsim",
    "numpy",
    "numba",
    "llvmlite",
    "pyopencl",
    "pocl-binary-distribution",
    "networkx",
    "plotly",
)


def package_versions() -> dict[str, str | None]:
    """Installed versions of Python and the packages a result depends on (None: absent)."""
    from importlib import metadata

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_info(root: Path = REPO_ROOT) -> dict[str, Any]:
    """``commit``, ``branch`` and ``dirty`` (count of changed files) of the checkout at
    ``root``; every value None when it is not a git checkout or git is missing."""

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
            )
        except (OSError, subprocess.TimeoutExpired):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "branch": None, "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {
        "commit": commit,
        "branch": git("rev-parse", "--abbrev-ref", "HEAD"),
        "dirty": len(status.splitlines()) if status is not None else None,
    }


def _cpu_jiffies() -> tuple[int, int] | None:
    """``(busy, steal)`` jiffies of the whole machine from ``/proc/stat`` (None: no such
    file): busy = user + nice + system + irq + softirq."""
    try:
        with open("/proc/stat") as fh:
            fields = fh.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    v = [int(x) for x in fields[1:]] + [0] * 10
    return v[0] + v[1] + v[2] + v[5] + v[6], v[7]


class LoadMeter:
    """CPU time other processes used while a part of the suite ran, in cores.

    ``foreign_cores`` = (machine busy time - this process's CPU time) / wall time;
    ``steal_cores`` = time the hypervisor gave to other guests / wall time. On a quiet
    2-core machine both stay under about 0.05; timings taken at 0.25 or more are suspect.
    """

    def __init__(self):
        self.wall0 = time.perf_counter()
        self.own0 = sum(os.times()[:2])
        self.jiffies0 = _cpu_jiffies()

    def read(self) -> dict[str, float | None]:
        wall = max(time.perf_counter() - self.wall0, 1e-9)
        own = sum(os.times()[:2]) - self.own0
        now = _cpu_jiffies()
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        if now is None or self.jiffies0 is None:
            return {
                "foreign_cores": None,
                "steal_cores": None,
                "loadavg_1min": load,
                "wall_s": wall,
            }
        tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        busy = (now[0] - self.jiffies0[0]) / tick
        steal = (now[1] - self.jiffies0[1]) / tick
        return {
            "foreign_cores": max(0.0, busy - own) / wall,
            "steal_cores": steal / wall,
            "loadavg_1min": load,
            "wall_s": wall,
        }


#: Foreign load (cores) from which a section's timings are flagged as taken on a busy machine.
BUSY_CORES = 0.25


# -- scenes -----------------------------------------------------------------------------
def scaling_scene(count: int, radius: float = 0.001):
    """A small-disc-only scene of ``count`` discs: the paper scene without its large discs,
    its 0.8 x 0.7 m box scaled by sqrt(count / 50,000) (so 50,000 discs fill the paper's
    box as far as they do there), packing 0.5, gravity, e = 0.5, the paper's Z-order sort."""
    from .scene import scene_from_dict

    scale = math.sqrt(count / 50_000)
    return scene_from_dict(
        {
            "name": f"small-{count}",
            "gravity": [0.0, -9.81],
            "box": {"width": 0.8 * scale, "height": 0.7 * scale},
            "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0},
            "small": {
                "radius": radius,
                "count": count,
                "layout": "lattice",
                "packing": 0.5,
                "jitter": 0.1,
                "seed": 2,
            },
            "sort": {"enabled": True, "phases_per_step": 2, "block": 512},
        }
    )


def elastic_gas_scene(side: int = 20, precision: str = "float32", speed: float = 0.5):
    """``side^2`` small discs (1 mm) in a jittered square in the middle of a 0.2 m box with
    random velocities (m/s, normal with ``speed`` deviation) and two large discs aimed at
    it; e = 1, no shear, no gravity: nothing reaches a wall within 5,000 steps."""
    import numpy as np

    from .scene import scene_from_dict

    rng = np.random.default_rng(5)
    spacing = 0.0022
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2) * spacing
    pos = 0.1 - grid.mean(0) + grid + rng.uniform(-1e-4, 1e-4, grid.shape)
    vel = rng.normal(0.0, speed, grid.shape)
    half = spacing * (side - 1) / 2 + 0.001
    return scene_from_dict(
        {
            "name": f"elastic-gas-{side * side}",
            "gravity": [0.0, 0.0],
            "box": {"width": 0.2, "height": 0.2},
            "precision": precision,
            "material": {"stiffness": 1000.0, "restitution": 1.0, "density": 1.0, "shear": 0.0},
            "small": {"radius": 0.001, "positions": pos.tolist(), "velocities": vel.tolist()},
            "large": {
                "radii": [0.004, 0.006],
                "positions": [[0.1, 0.1 + half + 0.0045], [0.1 - half - 0.0065, 0.1]],
                "velocities": [[0.0, -0.5], [0.6, 0.0]],
            },
            "sort": {"enabled": True, "block": 64},
        }
    )


# -- the reference kernel -----------------------------------------------------------------
class Reference:
    """The hand-written numba step (:class:`kernels.numba_dem.NumbaDEM`) on a scene's small
    discs alone (large discs left out), in the memory order and precision hetsim starts
    with (Z-order when the scene sorts), so both sides read the same data the same way."""

    def __init__(self, scene):
        import numpy as np

        from kernels import zorder
        from kernels.contact import damping_ratio_from_restitution
        from kernels.numba_dem import NumbaDEM

        from .model import time_step

        real = np.float32 if scene.precision == "float32" else np.float64
        pos = (scene.small_pos - np.asarray(scene.box_origin)).astype(real)
        vel = scene.small_vel.astype(real)
        if scene.sort.enabled and scene.n_small:
            keys = np.zeros(scene.n_small, np.uint32)
            inv_cell = 1.0 / (2.0 * scene.small_radius * (1.0 + 1e-3))
            zorder.morton_keys(pos, 0, scene.n_small, inv_cell, keys)
            order = np.argsort(keys, kind="stable")
            pos, vel = pos[order], vel[order]
        m = scene.material
        self.n = scene.n_small
        self.dem = NumbaDEM(
            pos,
            vel,
            scene.small_radius,
            scene.small_mass,
            m.stiffness,
            damping_ratio_from_restitution(m.restitution),
            m.shear,
            time_step(scene),
            scene.gravity,
            scene.box_size,
        )
        self.dem.step()  # compiles (or loads from numba's cache) and warms up

    def sample(self, steps: int) -> list[float]:
        """Wall time of each of ``steps`` steps, in ms (the first step of the block is run
        but left out: it pays for waking numba's threads)."""
        self.dem.step()
        out = []
        for _ in range(steps):
            t0 = time.perf_counter_ns()
            self.dem.step()
            out.append((time.perf_counter_ns() - t0) * 1e-6)
        return out


# -- timeline analysis --------------------------------------------------------------------
DEVICE_KINDS = ("gpu_kernel", "copy", "map")


def analyse_timeline(timeline, skip_steps: int) -> dict[str, Any]:
    """Where the measured steps of a recorded run went, per step (lists, one per step).

    Keys (times in ms, fractions of the step):

    - ``step_ms``: the step's wall time; ``period_ms``: end of the previous step to the end
      of this one (the step plus the scheduler's work between steps);
      ``interstep_gap_ms``: end of the previous step to the start of this one;
    - ``kernels``, ``maps``, ``copies``: device commands of each kind in the step;
    - ``enqueue_kernels_ms``: the control thread's dispatch spans of the tasks that launch
      kernels (the Python task function and its ``enqueue_nd_range_kernel`` calls);
      ``enqueue_sync_ms``: dispatch spans of the memory policy's map, unmap and copy tasks;
    - ``launch_gap_ms``: device idle time between consecutive commands of one task (they
      were enqueued together, so this is the device's per-launch latency);
    - ``device_busy_fraction``: the queue lane's busy time over the step;
    - ``sched_fraction``: the control thread's dispatch spans and unrecorded time
      (scheduling, hand-offs, the recorder's own calls) outside every device span, over
      the step: the scheduler's and recording's exposed share;
    - ``nonwork_fraction``: the part of the step when neither the device nor any CPU task
      computes; ``nonwork_<what>_ms``: that time by what the control thread did then
      (``dispatch_kernels``, ``dispatch_sync``, ``wait``, ``idle``, ``bookkeeping``);
    - ``device_idle_<what>_ms``: the device's idle time by what the control thread did
      then (``idle``: it had nothing to enqueue, the device waited on CPU tasks; ``wait``:
      blocked on events the device had finished, a wake-up latency; the others: launching);
    - ``spans``: recorded spans in the step.
    """
    from profiles.stats import queue_lane

    control = 0
    queue = queue_lane(timeline)
    sync_tasks = {row[0] for row in timeline.meta.get("inserted", [])}
    by_step: dict[int, list] = defaultdict(list)
    for e in timeline.events:
        by_step[e.step].append(e)
    steps = sorted(s for s in timeline.steps if s[0] >= skip_steps)
    ends = {s: end for s, _, end in timeline.steps}
    out: dict[str, list] = defaultdict(list)
    for step, start, end in steps:
        length = end - start
        if length <= 0:
            continue
        events = by_step.get(step, [])
        device, cpu, ctrl_all = [], [], []
        ctrl_kind: dict[str, list[tuple[int, int]]] = defaultdict(list)
        counts = {"gpu_kernel": 0, "map": 0, "copy": 0}
        per_task_device: dict[str, list[tuple[int, int]]] = defaultdict(list)
        for e in events:
            iv = (e.start_ns, e.end_ns)
            if e.lane == queue and e.kind in DEVICE_KINDS:
                device.append(iv)
                counts[e.kind] += 1
                per_task_device[e.task].append(iv)
            elif e.kind == "cpu":
                cpu.append(iv)
            if e.lane == control:
                ctrl_all.append(iv)
                kind = e.kind
                if kind == "dispatch":
                    kind = "dispatch_sync" if e.task in sync_tasks else "dispatch_kernels"
                ctrl_kind[kind].append(iv)
        device_u = _union(_clip(device, start, end))
        work_u = _union(_clip(device + cpu, start, end))
        ctrl_covered = _union(_clip(ctrl_all, start, end))
        bookkeeping = _complement(ctrl_covered, start, end)
        ctrl_kind["bookkeeping"] = bookkeeping
        overhead = _union(
            _clip(ctrl_kind["dispatch_kernels"] + ctrl_kind["dispatch_sync"], start, end)
            + bookkeeping
        )
        exposed = _length(overhead) - _length(_intersection(overhead, device_u))
        nonwork = _complement(work_u, start, end)
        gaps = 0
        for ivs in per_task_device.values():
            ivs.sort()
            for (_, prev_end), (nxt_start, _) in zip(ivs, ivs[1:], strict=False):
                gaps += max(0, nxt_start - prev_end)
        ms = 1e-6
        out["step_ms"].append(length * ms)
        if step - 1 in ends:
            out["period_ms"].append((end - ends[step - 1]) * ms)
            out["interstep_gap_ms"].append((start - ends[step - 1]) * ms)
        out["kernels"].append(counts["gpu_kernel"])
        out["maps"].append(counts["map"])
        out["copies"].append(counts["copy"])
        out["enqueue_kernels_ms"].append(
            _length(_union(_clip(ctrl_kind["dispatch_kernels"], start, end))) * ms
        )
        out["enqueue_sync_ms"].append(
            _length(_union(_clip(ctrl_kind["dispatch_sync"], start, end))) * ms
        )
        out["launch_gap_ms"].append(gaps * ms)
        out["device_busy_fraction"].append(_length(device_u) / length)
        out["sched_fraction"].append(exposed / length)
        out["nonwork_fraction"].append(_length(nonwork) / length)
        device_idle = _complement(device_u, start, end)
        for kind in ("dispatch_kernels", "dispatch_sync", "wait", "idle", "bookkeeping"):
            spans = _union(_clip(ctrl_kind[kind], start, end))
            out[f"nonwork_{kind}_ms"].append(_length(_intersection(nonwork, spans)) * ms)
            out[f"device_idle_{kind}_ms"].append(_length(_intersection(device_idle, spans)) * ms)
        out["spans"].append(len(events))
    return dict(out)


def _summarise_analysis(per_step: dict[str, list]) -> dict[str, Any]:
    """Median (and p10, p90) over steps of each list of :func:`analyse_timeline`."""
    out: dict[str, Any] = {}
    for key, values in per_step.items():
        out[key] = _pct(values)
    k = out.get("kernels", {}).get("median", math.nan)
    enq = out.get("enqueue_kernels_ms", {}).get("median", math.nan)
    out["enqueue_us_per_kernel"] = enq * 1e3 / k if k else math.nan
    return out


# -- sections -------------------------------------------------------------------------------
def _log(progress: Callable[[str], None] | None, text: str) -> None:
    if progress is not None:
        progress(text)


def bench_paper(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """The paper scene per memory mode, with the reference interleaved (module docstring)."""
    from profiles import critical_path, median_step, task_durations_ms, utilisation

    from .runner import run_scene
    from .scene import load_scene

    scene = load_scene(config.paper_scene)
    reference = Reference(scene)
    pocl_threads = device.pocl_threads if device is not None else None
    section: dict[str, Any] = {"scene": scene.name, "particles": [scene.n_small, scene.n_large]}
    figures: dict[str, Any] = {}
    for mode in config.modes:
        if mode == "shared" and device is not None and not device.zero_copy:
            from taskgraph.memory import shared_refusal

            section[mode] = {"skipped": shared_refusal(device)}  # no zero-copy memory here
            continue
        _log(progress, f"paper scene, {mode} memory: {config.paper_repeats} runs")
        ref_ms: list[float] = reference.sample(config.reference_steps)
        ref_blocks = [_low(ref_ms)]
        durations: dict[str, list[float]] = defaultdict(list)
        run_phases: list[dict[str, float]] = []
        per_step: dict[str, list] = defaultdict(list)
        run_medians, run_lows, summaries, last = [], [], [], None
        for _ in range(config.paper_repeats):
            result = run_scene(
                scene,
                config.paper_steps,
                cpu_workers=config.cpu_workers,
                mode=mode,
                pocl_threads=pocl_threads,
                device_name=device.name if device is not None else None,
                progress=False,
            )
            block = reference.sample(config.reference_steps)
            ref_ms += block
            ref_blocks.append(_low(block))
            skip = result.summary["warmup_steps"]
            tl = result.timeline
            phase_ms = task_durations_ms(tl, skip)
            for task, values in phase_ms.items():
                durations[task] += values
            run_phases.append({task: _low(v) for task, v in phase_ms.items()})
            run_step: list[float] = []
            for key, values in analyse_timeline(tl, skip).items():
                per_step[key] += values
                if key == "step_ms":
                    run_step = values
            run_medians.append(_median(run_step))
            run_lows.append(_low(run_step))
            summaries.append(result.summary)
            last = (tl, skip)
        assert last is not None  # at least one run
        tl, skip = last
        step = _pct(per_step["step_ms"])
        ref = _median(ref_ms)
        step_ratio = _best_ratio(run_lows, ref_blocks)
        phases = {task: _pct(v) for task, v in durations.items()}
        phases = dict(sorted(phases.items(), key=lambda kv: -kv[1]["median"]))
        phase_ratios = {
            task: _best_ratio((rp[task] for rp in run_phases if task in rp), ref_blocks)
            for task in phases
        }
        analysis = _summarise_analysis(per_step)
        med = median_step(tl, skip)
        section[mode] = {
            "runs": config.paper_repeats,
            "steps_per_run": config.paper_steps,
            "steps_measured": len(per_step["step_ms"]),
            "cpu_workers": summaries[0]["cpu_workers"],
            "memory": tl.meta.get("memory"),
            "device": summaries[0]["device"],
            "pocl_threads": summaries[0]["pocl_threads"],
            "dt_s": summaries[0]["dt_s"],
            "step_ms": step,
            "run_medians_ms": run_medians,
            "period_ms": analysis.get("period_ms"),
            "reference_ms": _pct(ref_ms),
            "reference_blocks_ms": ref_blocks,
            "run_blocks_ms": run_lows,
            "step_per_reference": step_ratio,
            "phases_ms": phases,
            "phases_per_reference": phase_ratios,
            "analysis": analysis,
            "utilisation": utilisation(tl, skip),
            "critical_path_of_median_step": critical_path(tl, med),
        }
        p = f"paper.{mode}"
        figures[f"{p}.step_ms"] = figure(step["median"], "ms", "time", factor=TIME_FACTOR)
        figures[f"{p}.step_p10_ms"] = figure(step["p10"], "ms", "info")
        figures[f"{p}.step_p90_ms"] = figure(step["p90"], "ms", "info")
        figures[f"{p}.period_ms"] = figure(
            analysis["period_ms"]["median"], "ms", "time", factor=TIME_FACTOR
        )
        figures[f"{p}.reference_ms"] = figure(ref, "ms", "time", factor=TIME_FACTOR)
        figures[f"{p}.step_per_reference"] = figure(
            step_ratio,
            "1",
            "ratio",
            factor=RATIO_FACTOR,
            note="best run / best reference block (lower quartiles of their steps)",
        )
        for task, pc in phases.items():
            gated = pc["median"] >= PHASE_FLOOR_MS
            figures[f"{p}.phase.{task}_ms"] = figure(
                pc["median"],
                "ms",
                "time" if gated else "info",
                factor=TIME_FACTOR,
                abs_tol=PHASE_FLOOR_MS,
            )
            figures[f"{p}.phase.{task}_per_reference"] = figure(
                phase_ratios[task],
                "1",
                "ratio" if gated else "info",
                factor=PHASE_RATIO_FACTOR,
                abs_tol=PHASE_FLOOR_MS / ref,
            )
        a = analysis
        figures[f"{p}.launches.kernels_per_step"] = figure(
            a["kernels"]["median"], "count", "count", abs_tol=0
        )
        figures[f"{p}.launches.maps_per_step"] = figure(
            a["maps"]["median"], "count", "count", abs_tol=0
        )
        figures[f"{p}.launches.copies_per_step"] = figure(
            a["copies"]["median"], "count", "count", abs_tol=0
        )
        figures[f"{p}.launches.enqueue_kernels_ms"] = figure(
            a["enqueue_kernels_ms"]["median"], "ms", "time", factor=TIME_FACTOR, abs_tol=0.05
        )
        figures[f"{p}.launches.enqueue_us_per_kernel"] = figure(
            a["enqueue_us_per_kernel"], "us", "time", factor=TIME_FACTOR, abs_tol=5
        )
        figures[f"{p}.launches.enqueue_sync_ms"] = figure(
            a["enqueue_sync_ms"]["median"], "ms", "time", factor=TIME_FACTOR, abs_tol=0.05
        )
        figures[f"{p}.launches.gap_ms"] = figure(a["launch_gap_ms"]["median"], "ms", "info")
        figures[f"{p}.overhead.sched_fraction"] = figure(
            a["sched_fraction"]["median"], "1", "fraction", abs_tol=FRACTION_ABS
        )
        figures[f"{p}.overhead.nonwork_fraction"] = figure(
            a["nonwork_fraction"]["median"], "1", "fraction", abs_tol=FRACTION_ABS
        )
        figures[f"{p}.overhead.device_busy_fraction"] = figure(
            a["device_busy_fraction"]["median"], "1", "info"
        )
        figures[f"{p}.overhead.interstep_gap_ms"] = figure(
            a["interstep_gap_ms"]["median"], "ms", "time", factor=TIME_FACTOR, abs_tol=0.05
        )
    return section, figures


def _step_periods(sim, steps: int, observer=None) -> list[float]:
    """Run ``steps`` steps; the wall time (ms) from each step's end to the next one's."""
    stamps: list[int] = []
    sim.run(steps, observer=observer, on_step_end=lambda _s: stamps.append(time.perf_counter_ns()))
    return [(b - a) * 1e-6 for a, b in zip(stamps, stamps[1:], strict=False)]


def recorder_span_cost_us(calls: int = 20_000) -> float:
    """Cost in us of one ``Recorder.on_span`` call (median of 5 batches of ``calls``)."""
    from profiles import Recorder
    from taskgraph.observer import RunInfo, SpanKind, now_ns

    samples = []
    for _ in range(5):
        rec = Recorder()
        rec.on_run_start(RunInfo("g", ("a", "b"), "bench"))
        t0 = time.perf_counter_ns()
        for i in range(calls):
            rec.on_span(0, i, "task", SpanKind.DISPATCH, now_ns(), now_ns(), "")
        samples.append((time.perf_counter_ns() - t0) / calls * 1e-3)
    return statistics.median(samples)


def bench_recording(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """The recording's share of the paper scene's shared-memory step (module docstring)."""
    from profiles import Recorder

    from .scene import load_scene
    from .simulation import Simulation

    _log(progress, f"recording on / off: {2 * config.recording_blocks} blocks")
    sim = Simulation(load_scene(config.paper_scene), config.cpu_workers, device)
    _step_periods(sim, 3)  # first-time set-up
    on: list[float] = []
    off: list[float] = []
    on_blocks: list[float] = []
    off_blocks: list[float] = []
    spans_per_step: list[float] = []
    for b in range(config.recording_blocks):
        order = (True, False) if b % 2 == 0 else (False, True)  # ABBA against drift
        for recorded in order:
            rec = Recorder() if recorded else None
            periods = _step_periods(sim, config.recording_block_steps, rec)
            (on if recorded else off).extend(periods)
            (on_blocks if recorded else off_blocks).append(_low(periods))
            if rec is not None:
                tl = rec.timeline()
                spans_per_step.append(len(tl.events) / max(1, len(tl.steps)))
    span_us = recorder_span_cost_us()
    on_ms, off_ms = _median(on), _median(off)
    # A small difference of two noisy times: the medians of all the steps of each kind,
    # interleaved ABBA, were steadier here (2-7 %) than the best blocks (-7 to +8 %).
    share = (on_ms - off_ms) / on_ms
    spans = _median(spans_per_step)
    section = {
        "recorded_period_ms": _pct(on),
        "unrecorded_period_ms": _pct(off),
        "recorded_blocks_ms": on_blocks,
        "unrecorded_blocks_ms": off_blocks,
        "steps_each": len(on),
        "spans_per_step": spans,
        "span_cost_us": span_us,
    }
    figures = {
        "recording.recorded_period_ms": figure(on_ms, "ms", "info"),
        "recording.unrecorded_period_ms": figure(off_ms, "ms", "time", factor=TIME_FACTOR),
        "recording.fraction": figure(
            share,
            "1",
            "fraction",
            abs_tol=RECORDING_ABS,
            note="(recorded - unrecorded) / recorded, medians of alternating blocks (ABBA)",
        ),
        "recording.model_fraction": figure(
            spans * span_us * 1e-3 / on_ms,
            "1",
            "fraction",
            abs_tol=RECORDING_MODEL_ABS,
            note="spans per step x cost of one Recorder.on_span / recorded period",
        ),
        "recording.spans_per_step": figure(spans, "count", "info"),
        "recording.span_cost_us": figure(span_us, "us", "info"),
    }
    return section, figures


def python_reference_us(items: int = 2000, repeats: int = 7) -> float:
    """Time in us per item of a fixed pure-Python workload shaped like a scheduler's
    bookkeeping (a lock, a heap push, a dict update; then the heap pops): the reference
    that scheduler overheads are divided by, median of ``repeats``."""
    samples = []
    for _ in range(repeats):
        lock = threading.Lock()
        heap: list[tuple[int, int, int, str]] = []
        counts: dict[int, int] = {}
        t0 = time.perf_counter_ns()
        for i in range(items):
            with lock:
                heapq.heappush(heap, (i % 7, -i, i, "task"))
                counts[i & 63] = counts.get(i & 63, 0) + 1
        while heap:
            heapq.heappop(heap)
        samples.append((time.perf_counter_ns() - t0) / items * 1e-3)
    return statistics.median(samples)


def bench_overhead(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """Scheduler overhead per task (``profiles.overhead``) and its ratio to a Python
    reference timed beside it."""
    from profiles import overhead

    _log(progress, f"scheduler overhead: {config.overhead_width} empty tasks a step")
    refs = [python_reference_us()]
    rounds = []
    for _ in range(max(1, config.overhead_rounds)):
        rounds.append(
            overhead.measure(
                config.overhead_width, config.overhead_steps, config.overhead_repeats, workers=1
            )
        )
        refs.append(python_reference_us())
    ref = min(refs)
    res = {k: min(r[k] for r in rounds) for k in rounds[0] if "/" in k}
    res["device"] = rounds[0].get("device")
    cases = {k: v for k, v in res.items() if "/" in k}
    section = {
        "per_task_us": cases,
        "python_reference_us": ref,
        "width": config.overhead_width,
        "steps": config.overhead_steps,
        "repeats": config.overhead_repeats,
        "rounds": len(rounds),
        "device": res.get("device"),
    }
    figures = {"overhead.python_reference_us": figure(ref, "us", "time", factor=TIME_FACTOR)}
    for key, us in cases.items():
        case, rec = key.split("/")
        name = f"overhead.{case}.{rec}"
        figures[f"{name}_us"] = figure(
            us, "us", "info" if case == "ping-pong" else "time", factor=TIME_FACTOR
        )
        # ping-pong is one OS wake-up per task each way: reported, not gated (it moved
        # by 2.8x between quiet runs here).
        figures[f"{name}_per_python_reference"] = figure(
            us / ref,
            "1",
            "info" if case == "ping-pong" else "ratio",
            factor=OVERHEAD_RATIO_FACTOR,
        )
    for case in sorted({k.split("/")[0] for k in cases}):
        on, off = cases.get(f"{case}/recorded"), cases.get(f"{case}/unrecorded")
        if on is not None and off is not None:
            figures[f"overhead.{case}.recording_us"] = figure(on - off, "us", "info")
    return section, figures


def _fit_exponent(counts: list[int], times: list[float]) -> float:
    """b of the least-squares fit log t = log a + b log N (NaN with fewer than 2 points)."""
    import numpy as np

    pts = [(n, t) for n, t in zip(counts, times, strict=True) if t and t > 0]
    if len(pts) < 2:
        return math.nan
    x = np.log([n for n, _ in pts])
    y = np.log([t for _, t in pts])
    return float(np.polyfit(x, y, 1)[0])


def _fit_line(counts: list[int], times_ms: list[float]) -> tuple[float, float]:
    """``(t0 ms, c ns)`` of the least-squares fit t = t0 + c N, each point weighted by
    1 / t (relative errors), so that the small N pin the fixed cost t0 (NaN with fewer
    than 2 points)."""
    import numpy as np

    pts = [(n, t) for n, t in zip(counts, times_ms, strict=True) if t and t > 0]
    if len(pts) < 2:
        return math.nan, math.nan
    n = np.array([p[0] for p in pts], float)
    t = np.array([p[1] for p in pts], float)
    slope, intercept = np.polyfit(n, t, 1, w=1.0 / t)
    return float(intercept), float(slope * 1e6)


def bench_scaling(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """Small-disc step against N, hetsim and the reference alternating (module docstring)."""
    from profiles import Recorder, step_summary

    from .simulation import Simulation

    rows: list[dict[str, Any]] = []
    figures: dict[str, Any] = {}
    for n in config.scaling_counts:
        _log(progress, f"scaling: {n:,} small discs")
        scene = scaling_scene(n)
        sim = Simulation(scene, config.cpu_workers, device)
        reference = Reference(scene)
        t0 = time.perf_counter()
        _step_periods(sim, 2)  # first-time set-up
        estimate = max((time.perf_counter() - t0) / 2, 1e-4)
        steps = int(
            min(
                config.scaling_max_steps,
                max(config.scaling_min_steps, config.scaling_block_s / estimate),
            )
        )
        het: list[float] = []
        ref = reference.sample(steps)
        ref_blocks = [_low(ref)]
        het_blocks: list[float] = []
        phases: dict[str, list[float]] = defaultdict(list)
        for _ in range(config.scaling_blocks):
            rec = Recorder()
            block = _step_periods(sim, steps + 1, rec)
            het += block
            het_blocks.append(_low(block))
            summary = step_summary(rec.timeline(), skip_steps=sim.steps_done - steps)
            for task, ms in summary["phases_ms"].items():
                phases[task].append(ms)
            block = reference.sample(steps)
            ref += block
            ref_blocks.append(_low(block))
        h, r = _median(het), _median(ref)
        ratio = _best_ratio(het_blocks, ref_blocks)
        row: dict[str, Any] = {
            "n": n,
            "steps_per_block": steps,
            "hetsim_ms": _pct(het),
            "reference_ms": _pct(ref),
            "hetsim_per_reference": ratio,
            "hetsim_best_ms": min(het_blocks),
            "reference_best_ms": min(ref_blocks),
            "hetsim_blocks_ms": het_blocks,
            "reference_blocks_ms": ref_blocks,
            "hetsim_ns_per_disc": h * 1e6 / n,
            "reference_ns_per_disc": r * 1e6 / n,
            "phases_ms": dict(
                sorted(((t, _median(v)) for t, v in phases.items()), key=lambda kv: -kv[1])
            ),
        }
        rows.append(row)
        s = f"scaling.n{n}"
        figures[f"{s}.hetsim_ms"] = figure(h, "ms", "time", factor=TIME_FACTOR)
        figures[f"{s}.reference_ms"] = figure(r, "ms", "time", factor=TIME_FACTOR)
        figures[f"{s}.hetsim_ns_per_disc"] = figure(row["hetsim_ns_per_disc"], "ns", "info")
        # Small N are dominated by the fixed cost per step (scheduling, wake-ups), which
        # varies more with the machine's state: a wider factor than the headline's.
        figures[f"{s}.hetsim_per_reference"] = figure(
            ratio, "1", "ratio", factor=PHASE_RATIO_FACTOR
        )
        del sim, reference
    counts = [row["n"] for row in rows]
    # The fits use each N's best block (as the ratios do): a disturbed block at one N
    # would bend the whole curve.
    het_best = [row["hetsim_best_ms"] for row in rows]
    ref_best = [row["reference_best_ms"] for row in rows]
    het_exp, ref_exp = _fit_exponent(counts, het_best), _fit_exponent(counts, ref_best)
    het_fixed, het_marginal = _fit_line(counts, het_best)
    ref_fixed, ref_marginal = _fit_line(counts, ref_best)
    section = {
        "rows": rows,
        "hetsim_exponent": het_exp,
        "reference_exponent": ref_exp,
        "hetsim_fixed_ms": het_fixed,
        "hetsim_marginal_ns_per_disc": het_marginal,
        "reference_fixed_ms": ref_fixed,
        "reference_marginal_ns_per_disc": ref_marginal,
    }
    figures["scaling.hetsim_fixed_ms"] = figure(het_fixed, "ms", "info")
    figures["scaling.hetsim_marginal_ns_per_disc"] = figure(het_marginal, "ns", "info")
    figures["scaling.reference_fixed_ms"] = figure(ref_fixed, "ms", "info")
    figures["scaling.reference_marginal_ns_per_disc"] = figure(ref_marginal, "ns", "info")
    figures["scaling.hetsim_exponent"] = figure(
        het_exp, "1", "exponent", better="lower", abs_tol=EXPONENT_ABS
    )
    figures["scaling.reference_exponent"] = figure(ref_exp, "1", "info")
    headline = [row for row in rows if row["n"] == config.scaling_ratio_count]
    if headline:
        section["small_step_per_reference"] = headline[0]["hetsim_per_reference"]
        figures["scaling.small_step_per_reference"] = figure(
            headline[0]["hetsim_per_reference"],
            "1",
            "ratio",
            factor=RATIO_FACTOR,
            note=f"hetsim / hand-written numba step, {config.scaling_ratio_count:,} discs",
        )
    return section, figures


def bench_accuracy(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """Restitution of the binary impact and energy drift of the elastic gas."""
    from .impact import impact_scene, measure_impact
    from .metrics import total_energy
    from .simulation import Simulation

    _log(progress, "accuracy: binary impact, elastic gas")
    section: dict[str, Any] = {"impacts": [], "gas": []}
    figures: dict[str, Any] = {}
    for e in config.impact_restitutions:
        imp = measure_impact(impact_scene(e, "disc"), "disc", device=device)
        section["impacts"].append(
            {
                "restitution": e,
                "measured": imp.restitution,
                "expected": imp.expected_restitution,
                "restitution_error": imp.restitution_error,
                "contact_time_s": imp.contact_time,
                "expected_contact_time_s": imp.expected_contact_time,
                "contact_time_error": imp.contact_time_error,
                "steps": imp.steps,
            }
        )
        key = f"accuracy.binary_e{e:g}"
        figures[f"{key}.restitution_error"] = figure(
            imp.restitution_error, "1", "accuracy", better="zero", abs_tol=IMPACT_ABS
        )
        figures[f"{key}.contact_time_error"] = figure(
            imp.contact_time_error, "1", "accuracy", better="zero", abs_tol=IMPACT_ABS
        )
    for precision in config.gas_precisions:
        scene = elastic_gas_scene(config.gas_side, precision)
        sim = Simulation(scene, cpu_workers=1, device=device)
        e0 = total_energy(scene, sim.state())
        samples = max(1, config.gas_samples)
        per = max(1, config.gas_steps // samples)
        energies = [e0]
        while sim.steps_done < config.gas_steps:
            sim.run(min(per, config.gas_steps - sim.steps_done))
            energies.append(total_energy(scene, sim.state()))
        drift = energies[-1] / e0 - 1.0
        worst = max(abs(x / e0 - 1.0) for x in energies)
        section["gas"].append(
            {
                "precision": precision,
                "discs": [scene.n_small, scene.n_large],
                "steps": sim.steps_done,
                "dt_s": sim.dt,
                "energy_j": energies,
                "drift": drift,
                "max_deviation": worst,
            }
        )
        tol = ENERGY_ABS.get(precision, ENERGY_ABS["float32"])
        key = f"accuracy.gas_{precision}"
        figures[f"{key}.energy_drift"] = figure(drift, "1", "accuracy", better="zero", abs_tol=tol)
        figures[f"{key}.energy_max_deviation"] = figure(
            worst, "1", "accuracy", better="zero", abs_tol=tol
        )
    return section, figures


# -- replay: predictions against measured runs -----------------------------------------------
def replay_scene(n_small: int = 20_000, n_large: int = 200):
    """The paper scene scaled to ``n_small`` small and ``n_large`` large discs: the same
    disc sizes, packing, material and sort in a box of ``n_small / 50,000`` of the area
    (20,000 + 200: about 2 ms a step on the 2-core machine). On much smaller scenes the
    step is mostly the scheduler's own overhead and the prediction errs by 15-30 %
    (docs/replay.md)."""
    from .scene import scene_from_dict

    f = math.sqrt(n_small / 50_000)
    return scene_from_dict(
        {
            "name": "small-paper",
            "gravity": [0.0, -9.81],
            "box": {"width": 0.8 * f, "height": 0.7 * f},
            "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0},
            "small": {
                "radius": 0.001,
                "count": n_small,
                "layout": "lattice",
                "packing": 0.5,
                "jitter": 0.1,
                "seed": 2,
            },
            "large": {
                "count": n_large,
                "radius_min": 0.004,
                "radius_max": 0.012,
                "fill_height": 0.85,
                "seed": 1,
            },
            "sort": {"enabled": True, "phases_per_step": 2, "block": 512},
        }
    )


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
    from profiles import step_summary

    from .replay import THIS_MACHINE_LINK, replay_timeline
    from .runner import run_scene

    scene = replay_scene(config.replay_small, config.replay_large)
    pocl_threads = device.pocl_threads if device is not None else None
    rounds = max(1, config.replay_rounds)
    _log(progress, f"replay: {rounds} rounds of shared 3 workers, copy 3 workers, shared 1")

    def median_ms(tl) -> float:
        skip = min(s for s, _, _ in tl.steps) + 1 if len(tl.steps) > 2 else 0
        return step_summary(tl, skip_steps=skip)["step_ms"]["median"]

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
                link_source = tl.meta["replay"]["link_source"]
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
        ratio = _median(ratios)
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
        figures[f"replay.{key}_measured_ms"] = figure(_median(measured[key]), "ms", "info")
        figures[f"replay.{key}_predicted_ms"] = figure(_median(predicted[key]), "ms", "info")
    return section, figures


SECTION_FUNCTIONS = {
    "paper": bench_paper,
    "recording": bench_recording,
    "overhead": bench_overhead,
    "scaling": bench_scaling,
    "accuracy": bench_accuracy,
    "replay": bench_replay,
}


def targets(results: dict[str, Any]) -> list[dict[str, Any]]:
    """The performance targets of issue 6 against this run's figures (``met`` is None
    when the figure was not measured, or the target has no limit)."""
    figs = results.get("figures", {})

    def value(name: str) -> float | None:
        return figs.get(name, {}).get("value")

    sched = value("paper.shared.overhead.sched_fraction")
    rec = value("recording.fraction")
    rows = [
        ("median step, paper scene, shared memory", "paper.shared.step_ms", TARGET_STEP_MS, "ms"),
        (
            "scheduler + recording share of the step",
            "paper.shared.overhead.sched_fraction",
            TARGET_SCHED_FRACTION,
            "1",
        ),
        (
            "small-disc step / hand-written numba step",
            "scaling.small_step_per_reference",
            TARGET_SMALL_RATIO,
            "1",
        ),
        ("kernel launches per step", "paper.shared.launches.kernels_per_step", None, "count"),
    ]
    out = []
    for label, name, limit, unit in rows:
        v = value(name)
        met = None if v is None or limit is None else bool(v <= limit)
        out.append(
            {"target": label, "figure": name, "value": v, "limit": limit, "unit": unit, "met": met}
        )
    out[1]["recording_fraction"] = rec
    out[1]["scheduler_fraction"] = sched
    enq = value("paper.shared.launches.enqueue_kernels_ms")
    out[3]["enqueue_ms_per_step"] = enq
    out[3]["enqueue_us_per_kernel"] = value("paper.shared.launches.enqueue_us_per_kernel")
    return out


def run_suite(
    config: SuiteConfig = QUICK,
    sections: Iterable[str] | None = None,
    device: Any = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the suite (or the named ``sections``) and return the results document.

    ``device`` defaults to :func:`taskgraph.open_device` with PoCL given every core (set
    before PoCL loads, as ``hetsim run`` does; a cap already in the environment is kept).
    """
    from taskgraph import confine_pocl, open_device

    from .runner import default_pocl_threads

    chosen = list(SECTIONS if sections is None else sections)
    unknown = [s for s in chosen if s not in SECTION_FUNCTIONS]
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; the sections are {list(SECTIONS)}")
    if device is None:
        confine_pocl(default_pocl_threads())
        device = open_device(pocl_threads=None)
    t0 = time.perf_counter()
    results: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "suite": config.name,
        "config": dataclasses.asdict(config),
        "sections_run": chosen,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "git": git_info(),
        "versions": package_versions(),
    }
    figures: dict[str, Any] = {}
    section_s: dict[str, float | None] = {}
    load: dict[str, dict] = {}
    for name in SECTIONS:
        if name not in chosen:
            continue
        meter = LoadMeter()
        section, figs = SECTION_FUNCTIONS[name](config, device, progress)
        load[name] = meter.read()
        section_s[name] = load[name].get("wall_s")
        results[name] = section
        figures.update(figs)
    results["machine"] = machine_info(device)  # after the sections: numba's layer is known
    results["figures"] = figures
    results["targets"] = targets(results)
    results["section_s"] = section_s
    results["load"] = load
    results["wall_s"] = time.perf_counter() - t0
    return results


# -- reading and comparing results ------------------------------------------------------------
class BenchFileError(ValueError):
    """A results file that cannot be read; the message names the file."""


def load_results(path: str | Path) -> dict[str, Any]:
    """A results document written by ``hetsim bench --json``."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise BenchFileError(f"results file {str(path)!r} does not exist") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise BenchFileError(f"results file {str(path)!r} is not readable JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise BenchFileError(f"{path}: not a hetsim bench result (no format {FORMAT!r})")
    if not isinstance(data.get("figures"), dict):
        raise BenchFileError(f"{path}: has no 'figures' table")
    return data


def save_results(results: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2, allow_nan=False, default=_json_default) + "\n")
    return path


def _json_default(value: Any) -> Any:
    try:
        return _plain(value)
    except (TypeError, ValueError):
        return str(value)


MACHINE_KEYS = ("cpu_model", "cores", "opencl_device")

#: Figures the comparison table always lists (besides every regression and improvement).
HEADLINE_FIGURES = (
    "paper.*.step_ms",
    "paper.*.step_per_reference",
    "paper.*.launches.kernels_per_step",
    "paper.*.overhead.sched_fraction",
    "recording.fraction",
    "scaling.small_step_per_reference",
    "scaling.hetsim_exponent",
    "accuracy.*",
    "replay.*_predicted_over_measured",
)


def same_machine(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two results come from the same kind of machine (CPU model, cores, device)."""
    ma, mb = a.get("machine", {}), b.get("machine", {})
    return all(ma.get(k) == mb.get(k) for k in MACHINE_KEYS)


@dataclass
class Comparison:
    """The outcome of :func:`compare`: one row per figure, and the regressed ones."""

    rows: list[dict[str, Any]]
    same_machine: bool

    @property
    def regressions(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["verdict"] == "REGRESSED"]


def compare(baseline: dict[str, Any], current: dict[str, Any]) -> Comparison:
    """Compare every figure of ``current`` with the same figure of ``baseline`` using the
    gate ``current`` carries (:func:`gate_verdict`). Absolute times (``kind == "time"``)
    are not judged when the machines differ; figures in only one of them are listed."""
    machine = same_machine(baseline, current)
    old_figs, new_figs = baseline["figures"], current["figures"]
    rows = []
    for name, new in new_figs.items():
        old = old_figs.get(name)
        row = {
            "figure": name,
            "old": None if old is None else old.get("value"),
            "new": new.get("value"),
            "unit": new.get("unit"),
            "limit": _limit_text(new),
        }
        if old is None:
            row["verdict"], row["change"] = "new", ""
        elif new.get("kind") == "time" and not machine:
            row["verdict"], row["change"] = "other machine", ""
        else:
            row["verdict"], row["change"] = gate_verdict(old, new)
        rows.append(row)
    for name, old in old_figs.items():
        if name not in new_figs:
            rows.append(
                {
                    "figure": name,
                    "old": old.get("value"),
                    "new": None,
                    "unit": old.get("unit"),
                    "limit": "",
                    "verdict": "not measured",
                    "change": "",
                }
            )
    return Comparison(rows, machine)


def _num(value: Any) -> str:
    if value is None:
        return "-"
    if value == 0:
        return "0"
    if abs(value) >= 1000 or abs(value) < 1e-3:
        return f"{value:.3g}"
    return f"{value:.4g}"


def format_comparison(
    comparison: Comparison, baseline: dict[str, Any], current: dict[str, Any], all_rows=False
) -> str:
    """The table of changes: every regression and improvement and the headline figures
    (:data:`HEADLINE_FIGURES`); ``all_rows``: every figure."""

    def commit(res):
        g = res.get("git") or {}
        c = (g.get("commit") or "?")[:10]
        return c + ("+dirty" if g.get("dirty") else "")

    lines = [
        f"baseline {commit(baseline)} ({baseline.get('created_utc', '?')}, "
        f"{baseline.get('suite', '?')})  vs  current {commit(current)} "
        f"({current.get('created_utc', '?')}, {current.get('suite', '?')})",
    ]
    if not comparison.same_machine:
        mb, mc = baseline.get("machine", {}), current.get("machine", {})
        lines.append(
            "machines differ ("
            + "; ".join(f"{k}: {mb.get(k)!r} -> {mc.get(k)!r}" for k in MACHINE_KEYS)
            + "): absolute times are not judged, in-run ratios still are"
        )
    for label, res in (("baseline", baseline), ("current", current)):
        busy = [
            name
            for name, meter in (res.get("load") or {}).items()
            if (meter.get("foreign_cores") or 0.0) >= BUSY_CORES
        ]
        if busy:
            lines.append(
                f"the machine was busy during the {label}'s {', '.join(busy)} (other processes "
                f"used >= {BUSY_CORES} cores): timing verdicts there may be noise; rerun"
            )
    shown = [
        r
        for r in comparison.rows
        if all_rows
        or r["verdict"] in ("REGRESSED", "improved")
        or (
            r["verdict"] != "not measured"
            and any(fnmatch.fnmatchcase(r["figure"], pat) for pat in HEADLINE_FIGURES)
        )
    ]
    width = max([len(r["figure"]) for r in shown] + [6])
    lines.append(
        f"{'figure':<{width}}  {'baseline':>10}  {'current':>10}  {'change':>9}  "
        f"{'limit':>11}  verdict"
    )
    for r in shown:
        lines.append(
            f"{r['figure']:<{width}}  {_num(r['old']):>10}  {_num(r['new']):>10}  "
            f"{r['change']:>9}  {r['limit']:>11}  {r['verdict']}"
        )
    counts: defaultdict[str, int] = defaultdict(int)
    for r in comparison.rows:
        counts[r["verdict"]] += 1
    lines.append(", ".join(f"{n} {v}" for v, n in sorted(counts.items())))
    reg = comparison.regressions
    if reg:
        lines.append(
            "REGRESSED: "
            + "; ".join(
                f"{r['figure']} ({_num(r['old'])} -> {_num(r['new'])}, "
                f"{r['change']}, limit {r['limit']})"
                for r in reg
            )
        )
    else:
        lines.append("no regression beyond the thresholds")
    return "\n".join(lines)


# -- the report of one run -------------------------------------------------------------------
def format_results(results: dict[str, Any]) -> str:
    """The terminal report of a run: every section's figures, then the targets."""
    figs = results.get("figures", {})
    m = results.get("machine", {})
    g = results.get("git", {})
    lines = [
        f"hetsim bench ({results.get('suite')}), {results.get('wall_s', 0):.0f} s; "
        f"commit {(g.get('commit') or '?')[:10]}{'+dirty' if g.get('dirty') else ''}",
        f"machine: {m.get('cpu_model')}, {m.get('cores')} cores; device {m.get('opencl_device')}"
        f" (PoCL threads {m.get('pocl_threads')}); numba {m.get('numba_threads')} threads",
    ]
    paper = results.get("paper")
    if paper:
        lines += [
            "",
            f"paper scene ({paper['particles'][0]} small + {paper['particles'][1]} "
            "large discs): ms, median [p10, p90] over the measured steps of all runs;",
            "  step/reference: best run over best numba block (lower quartiles, same run)",
        ]
        for mode in results["config"]["modes"]:
            sec = paper.get(mode)
            if not sec:
                continue
            st, ref, an = sec["step_ms"], sec["reference_ms"], sec["analysis"]
            lines.append(
                f"  {mode:<6} ({sec.get('memory', '?')}) step {st['median']:.3f} "
                f"[{st['p10']:.3f}, {st['p90']:.3f}]  "
                f"period {an['period_ms']['median']:.3f}  numba reference {ref['median']:.3f}  "
                f"step/reference {figs[f'paper.{mode}.step_per_reference']['value']:.2f}  "
                f"runs {', '.join(f'{x:.3f}' for x in sec['run_medians_ms'])}"
            )
            lines.append(
                f"         launches/step: {an['kernels']['median']:.0f} kernels, "
                f"{an['maps']['median']:.0f} maps, {an['copies']['median']:.0f} copies; "
                f"enqueue {an['enqueue_kernels_ms']['median']:.3f} ms "
                f"({an['enqueue_us_per_kernel']:.1f} us/kernel), sync tasks "
                f"{an['enqueue_sync_ms']['median']:.3f} ms, device gaps "
                f"{an['launch_gap_ms']['median']:.3f} ms"
            )
            nw = {
                k[len("nonwork_") : -len("_ms")]: an[k]["median"]
                for k in an
                if k.startswith("nonwork_") and k.endswith("_ms")
            }
            di = {
                k[len("device_idle_") : -len("_ms")]: an[k]["median"]
                for k in an
                if k.startswith("device_idle_") and k.endswith("_ms")
            }
            lines.append(
                "         device idle while the control thread was: "
                + ", ".join(f"{k} {v:.3f}" for k, v in di.items())
                + " ms"
            )
            lines.append(
                f"         device busy {an['device_busy_fraction']['median']:.0%}; scheduler "
                f"exposed {an['sched_fraction']['median']:.1%}; nothing computing "
                f"{an['nonwork_fraction']['median']:.1%} ("
                + ", ".join(f"{k} {v:.3f}" for k, v in nw.items())
                + f" ms); between steps {an['interstep_gap_ms']['median']:.3f} ms"
            )
            path = sec.get("critical_path_of_median_step") or []
            if path:
                lines.append(
                    "         critical path of the median step: "
                    + " -> ".join(
                        f"{p['task']} {p['end_ms'] - p['start_ms']:.2f}"
                        + (f" (+{p['gap_ms']:.2f} gap)" if p["gap_ms"] > 0.05 else "")
                        for p in path
                    )
                )
            top = list(sec["phases_ms"].items())[:8]
            lines.append(
                "         phases: "
                + ", ".join(
                    f"{t} {p['median']:.3f} [{p['p10']:.2f}, {p['p90']:.2f}]" for t, p in top
                )
            )
    rec = results.get("recording")
    if rec:
        lines += [
            "",
            f"recording: period {rec['recorded_period_ms']['median']:.3f} ms recorded, "
            f"{rec['unrecorded_period_ms']['median']:.3f} ms unrecorded -> share "
            f"{figs['recording.fraction']['value']:.1%}; model "
            f"{rec['spans_per_step']:.0f} spans x {rec['span_cost_us']:.2f} us = "
            f"{figs['recording.model_fraction']['value']:.1%}",
        ]
    ov = results.get("overhead")
    if ov:
        lines += [
            "",
            f"scheduler overhead per task, us (Python reference "
            f"{ov['python_reference_us']:.3f} us):",
        ]
        cases = sorted({k.split("/")[0] for k in ov["per_task_us"]})
        for case in cases:
            on = ov["per_task_us"].get(f"{case}/recorded")
            off = ov["per_task_us"].get(f"{case}/unrecorded")
            lines.append(f"  {case:<10} unrecorded {_num(off):>7}  recorded {_num(on):>7}")
    sc = results.get("scaling")
    if sc:
        lines += [
            "",
            "small-disc step against N (ms per step, median; ns per disc; ratio: best hetsim"
            " block over best numba block, lower quartiles):",
            f"  {'N':>9} {'hetsim':>9} {'numba':>9} {'ratio':>6} {'ns/disc':>8}  slowest phases",
        ]
        for row in sc["rows"]:
            slowest = ", ".join(f"{t} {v:.2f}" for t, v in list(row["phases_ms"].items())[:3])
            lines.append(
                f"  {row['n']:>9,} {row['hetsim_ms']['median']:>9.3f} "
                f"{row['reference_ms']['median']:>9.3f} {row['hetsim_per_reference']:>6.2f} "
                f"{row['hetsim_ns_per_disc']:>8.1f}  {slowest}"
            )
        fit = {
            k: sc.get(k, math.nan)
            for k in (
                "hetsim_fixed_ms",
                "hetsim_marginal_ns_per_disc",
                "reference_fixed_ms",
                "reference_marginal_ns_per_disc",
            )
        }
        lines.append(
            f"  exponent: hetsim {sc['hetsim_exponent']:.3f}, numba {sc['reference_exponent']:.3f};"
            f" t = t0 + c N: hetsim t0 {fit['hetsim_fixed_ms']:.2f} ms, c "
            f"{fit['hetsim_marginal_ns_per_disc']:.1f} ns; numba t0 "
            f"{fit['reference_fixed_ms']:.2f} ms, c {fit['reference_marginal_ns_per_disc']:.1f} ns"
        )
    acc = results.get("accuracy")
    if acc:
        lines += ["", "accuracy:"]
        for imp in acc["impacts"]:
            lines.append(
                f"  binary impact e={imp['restitution']:g}: restitution error "
                f"{imp['restitution_error']:+.2e}, contact time error "
                f"{imp['contact_time_error']:+.2e}"
            )
        for gas in acc["gas"]:
            lines.append(
                f"  elastic gas {gas['precision']} ({gas['discs'][0]}+{gas['discs'][1]} discs, "
                f"{gas['steps']} steps): energy drift {gas['drift']:+.2e}, "
                f"max deviation {gas['max_deviation']:.2e}"
            )
    rp = results.get("replay")
    if rp:
        lines += [
            "",
            f"replay ({rp['particles'][0]} + {rp['particles'][1]} discs, {rp['rounds']} rounds "
            f"of {rp['steps']} steps): the shared 3-worker recording replayed on this-machine, "
            "predicted / measured median step (median of the rounds; within "
            f"{rp['tolerance']:.0%}?):",
        ]
        for key in REPLAY_PREDICTIONS:
            sec = rp[key]
            lines.append(
                f"  {key:<8} measured {', '.join(f'{x:.3f}' for x in rp['measured_ms'][key])}"
                f"  predicted {', '.join(f'{x:.3f}' for x in rp['predicted_ms'][key])} ms"
                f"  ratio {sec['predicted_over_measured']:.3f} "
                f"({'within' if sec['within_tolerance'] else 'OUTSIDE'})"
            )
        if rp.get("link_source"):
            lines.append(f"  copy-mode link: {rp['link_source']}")
    load = results.get("load", {})
    if load:
        parts, busy = [], []
        for name, meter in load.items():
            fc = meter.get("foreign_cores")
            parts.append(f"{name} {'?' if fc is None else f'{fc:.2f}'}")
            if fc is not None and fc >= BUSY_CORES:
                busy.append(name)
        lines += ["", "other processes' CPU use during each section (cores): " + ", ".join(parts)]
        if busy:
            lines.append(
                f"  WARNING: the machine was busy during {', '.join(busy)}: its timings, "
                "ratios included, are suspect; rerun on a quieter machine"
            )
    lines += ["", "targets (2-core machine):"]
    for t in results.get("targets", []):
        verdict = {True: "met", False: "MISSED", None: "-"}[t["met"]]
        limit = "" if t["limit"] is None else f" (limit {t['limit']:g})"
        extra = ""
        if t.get("recording_fraction") is not None:
            extra = f"; recording on/off {t['recording_fraction']:+.1%}"
        if t.get("enqueue_us_per_kernel") is not None:
            extra = (
                f"; enqueue {t['enqueue_ms_per_step']:.3f} ms a step, "
                f"{t['enqueue_us_per_kernel']:.1f} us a kernel"
            )
        lines.append(f"  {t['target']:<44} {_num(t['value']):>8}{limit}  {verdict}{extra}")
    return "\n".join(lines)


# -- command line -------------------------------------------------------------------------------
def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="the short suite (40-70 s on 2 cores)")
    parser.add_argument("--json", metavar="FILE", help="write the results to FILE")
    parser.add_argument(
        "--baseline",
        metavar="OLD.json",
        help="compare with these results; exit 1 if a figure regresses beyond its threshold",
    )
    parser.add_argument(
        "--results",
        metavar="NEW.json",
        help="compare these saved results with --baseline instead of running the suite",
    )
    parser.add_argument(
        "--only",
        metavar="SECTIONS",
        default=None,
        help=f"comma-separated sections to run ({','.join(SECTIONS)}; default: all)",
    )
    parser.add_argument(
        "--all-rows", action="store_true", help="list every figure in the comparison table"
    )
    parser.add_argument(
        "--require-targets",
        action="store_true",
        help="also exit 1 when a performance target is missed",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def add_bench_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``bench`` to the ``hetsim`` command's subparsers; returns its parser."""
    parser = subparsers.add_parser(
        "bench",
        help="the regression-benchmark suite; --baseline compares (docs/benchmarks.md)",
        description="Run the benchmark suite, write its figures as JSON, and compare them "
        "with a baseline (docs/benchmarks.md).",
    )
    _add_arguments(parser)
    return parser


def cmd_bench(args: argparse.Namespace) -> int:
    """``hetsim bench``: 0 when nothing regressed, 1 on a regression (or a missed target
    with ``--require-targets``), 2 when a file or an option is wrong."""

    def progress(text: str) -> None:
        if not args.quiet:
            print(f"[bench {time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)

    try:
        baseline = load_results(args.baseline) if args.baseline else None
        if args.results:
            if baseline is None:
                print("hetsim bench: error: --results needs --baseline", file=sys.stderr)
                return 2
            current = load_results(args.results)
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
    status = 0
    if baseline is not None:
        comparison = compare(baseline, current)
        print()
        print(format_comparison(comparison, baseline, current, all_rows=args.all_rows))
        if comparison.regressions:
            status = 1
    if args.require_targets:
        missed = [t for t in current.get("targets", []) if t["met"] is False]
        for t in missed:
            print(f"target missed: {t['target']} = {_num(t['value'])} > {t['limit']:g}")
        if missed:
            status = 1
    return status


def main(argv: list[str] | None = None) -> int:
    """``python -m sim_tasks.benchsuite``: the same options as ``hetsim bench``."""
    parser = argparse.ArgumentParser(prog="hetsim bench", description=cmd_bench.__doc__)
    _add_arguments(parser)
    return cmd_bench(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
