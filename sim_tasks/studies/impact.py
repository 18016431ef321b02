"""Impact and resting-contact measurements: restitution, contact duration, resting overlap.

Two kinds of measurement scene:

* the fixed small cases (:func:`impact_scene`): two small discs head-on, or one into the
  left wall, in a 0.02 m x 0.01 m box with k = 1000 N/m, used by the accuracy tests;
* probes derived from a scene (:func:`pair_impact_scene`, :func:`resting_scene`,
  :func:`scene_probe_errors`): the scene's box (size and origin), material, small radius,
  largest large radius and gravity, at the speeds the scene reaches
  (:func:`probe_speeds`) and placed where its discs are, up to the far corner
  (:func:`probe_points`). Float32 positions are spaced by about 1.2e-7 times the
  coordinate, so slow motion far from the box origin is where float32 goes wrong; a
  fixed small box cannot show it.

The overlap is sampled after every step (from ``Simulation.state()``, positions in
float64 whatever the precision) and its zero crossings are interpolated linearly, so the
contact duration is resolved well below one step. A contact that never begins, or never
ends, within the steps planned for it makes the errors infinite: the setting cannot
reproduce that impact at all.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from taskgraph import AfterStep

from ..model.contact import contact_time, contact_times
from ..model.metrics import PhaseSpread
from ..model.scene import Scene, SceneError, SortOptions, scene_from_dict, validate_state
from ..model.simulation import Simulation

#: Pair types a probe impact can have (a small disc against a small or a large disc).
PAIRS = ("small-small", "large-small")

#: Steps of travel between the discs at the start of a probe impact.
APPROACH_STEPS = 4

#: Smallest starting gap of a probe, in float32 position spacings at its coordinate, so
#: that rounding the start to float32 cannot make the discs overlap (each position rounds
#: by at most half a spacing).
GAP_SPACINGS = 4

#: The resting probe settles until its oscillation has decayed to this fraction (e^N).
RESTING_DECAY = 1e-4


@dataclass
class Impact:
    """Measured and analytic figures of one impact (times in s).

    ``outcome`` is ``"bounced"``, ``"no contact"`` (the discs never touched in ``steps``
    steps) or ``"stuck"`` (the contact had not ended); only a bounce has finite errors.
    """

    restitution: float
    contact_time: float
    expected_restitution: float
    expected_contact_time: float
    steps: int
    outcome: str = "bounced"

    @property
    def restitution_error(self) -> float:
        """measured / analytic - 1; infinite when the impact did not happen."""
        if self.outcome != "bounced":
            return math.inf
        return self.restitution / self.expected_restitution - 1.0

    @property
    def contact_time_error(self) -> float:
        """measured / analytic - 1; infinite when the impact did not happen."""
        if self.outcome != "bounced":
            return math.inf
        return self.contact_time / self.expected_contact_time - 1.0


def _restitution(scene: Scene) -> float:
    zeta = scene.material.damping_ratio
    return math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))


def impact_scene(
    restitution: float,
    target: str = "disc",
    speed: float = 0.1,
    steps_per_contact: float = 50.0,
    precision: str = "float32",
) -> Scene:
    """Two small discs head-on (``target="disc"``) or one disc into the left wall
    (``"wall"``), no gravity, starting a few steps from contact, dt = t_c / steps.
    ``speed`` is each disc's speed in m/s."""
    r = 0.001
    gap = 4 * speed * 2.5e-6 * 2  # a few steps of travel before contact
    if target == "disc":
        small = {
            "positions": [[0.01 - r - gap, 0.005], [0.01 + r + gap, 0.005]],
            "velocities": [[speed, 0.0], [-speed, 0.0]],
        }
    elif target == "wall":
        small = {"positions": [[r + 2 * gap, 0.005]], "velocities": [[-speed, 0.0]]}
    else:
        raise ValueError(f"target must be 'disc' or 'wall', got {target!r}")
    data = {
        "name": f"impact-{target}-e{restitution:g}",
        "gravity": [0.0, 0.0],
        "box": {"width": 0.02, "height": 0.01},
        "material": {"stiffness": 1000.0, "restitution": restitution, "density": 1.0},
        "small": {"radius": r, **small},
        "sort": {"enabled": False},
        "precision": precision,
    }
    scene = scene_from_dict(data)
    m_star = scene.small_mass / 2 if target == "disc" else scene.small_mass
    t_c = contact_time(1000.0, m_star, scene.material.damping_ratio)
    scene.dt = t_c / steps_per_contact
    return scene


def _run_contact(
    sim: Simulation, gap_and_speed, steps: int, stop_after_contact: bool = False
) -> tuple[np.ndarray, list]:
    """Run up to ``steps`` steps sampling ``gap_and_speed(state) -> (overlap m, approach
    m/s)``; with ``stop_after_contact``, stop at the first sample after the contact ends
    (without gravity nothing changes the speeds after that)."""
    overlaps, speeds = [], []
    done = threading.Event()
    touched = [False]

    def sample(_step):
        delta, v = gap_and_speed(sim.state())
        overlaps.append(delta)
        speeds.append(v)
        touched[0] = touched[0] or delta > 0
        if stop_after_contact and touched[0] and delta <= 0:
            done.set()

    sim.run(steps, observer=AfterStep(sample), stop=done)
    return np.asarray(overlaps), speeds


def _impact_from_samples(
    delta: np.ndarray, speeds: list, dt: float, e: float, t_c: float, steps: int
) -> Impact:
    inside = np.flatnonzero(delta > 0)
    if inside.size == 0 or inside[0] == 0:
        # Never touched (or touching from the first sample on: no approach to measure).
        return Impact(math.nan, math.nan, e, t_c, steps, "no contact")
    a, b = inside[0], inside[-1]
    if b + 1 >= len(delta):
        return Impact(math.nan, math.nan, e, t_c, steps, "stuck")
    t_in = (a - 1) + (-delta[a - 1]) / (delta[a] - delta[a - 1])
    t_out = b + delta[b] / (delta[b] - delta[b + 1])
    before, after = speeds[0], speeds[-1]
    return Impact(-after / before, (t_out - t_in) * dt, e, t_c, steps)


def measure_impact(scene: Scene, target: str = "disc", device=None) -> Impact:
    """Run ``scene`` (from :func:`impact_scene`) through the contact and measure it.

    Raises:
        RuntimeError: the discs never touched, or the contact did not end.
    """
    assert scene.dt is not None  # impact_scene sets the step
    sim = Simulation(scene, cpu_workers=1, device=device)
    r = scene.small_radius
    m_star = scene.small_mass / 2 if target == "disc" else scene.small_mass
    t_c = contact_time(scene.material.stiffness, m_star, scene.material.damping_ratio)
    left = int(np.argmin(scene.small_pos[:, 0]))

    def disc_pair(state):
        pos, vel = state["small_pos"], state["small_vel"]
        a, b = left, 1 - left
        return 2 * r - abs(pos[b, 0] - pos[a, 0]), vel[b, 0] - vel[a, 0]

    def wall(state):
        return r - (state["small_pos"][0, 0] - scene.box_origin[0]), -state["small_vel"][0, 0]

    steps = int(3 * t_c / scene.dt) + 20
    delta, speeds = _run_contact(sim, disc_pair if target == "disc" else wall, steps)
    found = _impact_from_samples(delta, speeds, scene.dt, _restitution(scene), t_c, steps)
    if found.outcome == "no contact":
        raise RuntimeError(f"{scene.name}: the discs never touched in {steps} steps")
    if found.outcome == "stuck":
        raise RuntimeError(f"{scene.name}: the contact did not end in {steps} steps")
    return found


# -- probes derived from a scene ---------------------------------------------------------
def probe_speeds(scene: Scene) -> dict[str, float]:
    """Approach speeds in m/s at which the scene's discs meet:

    * ``settling``: ``sqrt(|g| r)`` (r the small radius), a disc falling half a radius,
      the scale of the impacts in a settling pile;
    * ``slowest bounce``: ``|g| t_c`` (t_c the shortest contact time), the speed gained
      falling for one contact time; slower approaches under gravity are not separate
      impacts but a resting contact (:func:`resting_scene`);
    * ``initial``: twice the fastest initial disc's speed (two such discs head-on).

    Raises:
        SceneError: the scene has neither gravity nor initial motion.
    """
    g = math.hypot(*scene.gravity)
    out: dict[str, float] = {}
    if g > 0:
        out["settling"] = math.sqrt(g * scene.small_radius)
        out["slowest bounce"] = g * min(contact_times(scene).values())
    v0 = 0.0
    for vel in (scene.small_vel, scene.large_vel):
        if len(vel):
            v0 = max(v0, float(np.hypot(vel[:, 0], vel[:, 1]).max()))
    if v0 > 0:
        out["initial"] = 2.0 * v0
    if not out:
        raise SceneError(
            f"scene {scene.name!r} has no gravity and no initial motion: no impact speed "
            "to measure its errors at"
        )
    return out


def _pair_radii(scene: Scene, pair: str) -> tuple[float, float]:
    """Radii (left, right) of a probe pair: the large disc is the scene's largest."""
    if pair == "small-small":
        return scene.small_radius, scene.small_radius
    if pair == "large-small":
        if not scene.n_large:
            raise SceneError(f"scene {scene.name!r} has no large discs for a large-small probe")
        return float(scene.large_radii.max()), scene.small_radius
    raise ValueError(f"pair must be one of {PAIRS}, got {pair!r}")


def _start_gap(scene: Scene, speed: float, dt: float, far_coordinate: float) -> float:
    """The gap in m a probe starts with: a few steps of travel, and at least a few float32
    position spacings at its coordinate (relative to the box origin)."""
    spacing = float(np.spacing(np.float32(abs(far_coordinate))))
    return max(APPROACH_STEPS * speed * dt, GAP_SPACINGS * spacing)


def probe_points(scene: Scene, pair: str) -> dict[str, tuple[float, float]]:
    """Contact points (x, y) in m relative to the box origin where a head-on ``pair``
    impact fits: ``origin`` (as near the lower-left corner as the discs fit, two small
    radii off the walls), ``middle`` and ``far corner`` (the upper right, where float32
    spacing is coarsest). Empty when the pair does not fit the box."""
    ra, rb = _pair_radii(scene, pair)
    clear = 2.0 * scene.small_radius
    left, right, up = 2 * ra + clear, 2 * rb + clear, max(ra, rb) + clear
    w, h = scene.box_size
    if w < left + right or h < 2 * up:
        return {}
    return {
        "origin": (left, up),
        "middle": (min(max(w / 2, left), w - right), h / 2),
        "far corner": (w - right, h - up),
    }


def pair_impact_scene(
    scene: Scene,
    pair: str,
    at: tuple[float, float],
    speed: float,
    dt: float,
    precision: str,
    phase: float = 0.0,
) -> Scene:
    """A head-on impact along x with the scene's box, material and radii, no gravity.

    Args:
        pair: ``"small-small"`` (two small discs, indices 0 left and 1 right) or
            ``"large-small"`` (the scene's largest large disc on the left, a small disc
            on the right).
        at: the contact point in m relative to the box origin.
        speed: the approach speed in m/s; the discs move in their centre-of-mass frame.
        dt: the time step in s (the setting's, so the probe runs as the scene would).
        phase: in [0, 1): the contact starts this fraction of a step later (each disc
            starts ``phase * |v| * dt`` further back), as
            :func:`shift_contact_phase` does.
    """
    if not 0.0 <= phase < 1.0:
        raise ValueError(f"phase must be in [0, 1), got {phase!r}")
    if speed <= 0:
        raise ValueError(f"speed must be positive, got {speed!r}")
    ra, rb = _pair_radii(scene, pair)
    rho = scene.material.density
    ma, mb = rho * math.pi * ra**2, rho * math.pi * rb**2
    va, vb = speed * mb / (ma + mb), -speed * ma / (ma + mb)
    gap = _start_gap(scene, speed, dt, at[0] + 2 * rb) + phase * speed * dt
    origin = np.asarray(scene.box_origin)
    xa = np.array([at[0] - ra - gap * va / speed, at[1]]) + origin
    xb = np.array([at[0] + rb - gap * vb / speed, at[1]]) + origin
    none = np.zeros((0, 2))
    if pair == "small-small":
        small_pos, small_vel = np.array([xa, xb]), np.array([[va, 0.0], [vb, 0.0]])
        large = dict(large_radii=np.zeros(0), large_pos=none, large_vel=none.copy())
    else:
        small_pos, small_vel = xb[None, :], np.array([[vb, 0.0]])
        large = dict(
            large_radii=np.array([ra]), large_pos=xa[None, :], large_vel=np.array([[va, 0.0]])
        )
    return _isolated_probe(
        scene,
        f"{scene.name}-{pair}-at-{at[0]:.4g},{at[1]:.4g}-v{speed:.3g}-phase{phase:g}",
        dt,
        precision,
        gravity=(0.0, 0.0),
        small_pos=small_pos,
        small_vel=small_vel,
        **large,
    )


def _isolated_probe(scene: Scene, name: str, dt: float, precision: str, **state) -> Scene:
    """``scene``'s box and material with only ``state``'s discs, at ``dt`` and
    ``precision``, with no sort and no accuracy targets (a probe measures one contact)."""
    probe = scene.with_(
        name=name,
        **state,
        dt=dt,
        precision=precision,
        sort=SortOptions(enabled=False),
        accuracy={},
        accuracy_sweep=None,
    )
    validate_state(probe)
    return probe


def measure_pair_impact(probe: Scene, device=None) -> Impact:
    """Run a probe from :func:`pair_impact_scene` through its contact and measure it; a
    contact that never begins or never ends is an :class:`Impact` with that outcome."""
    assert probe.dt is not None  # pair_impact_scene sets the step
    r = probe.small_radius
    # (body, index) of the left and the right disc: see pair_impact_scene.
    if probe.n_large:
        left, right = ("large", 0), ("small", 0)
        m_a, r_a = float(probe.large_masses[0]), float(probe.large_radii[0])
    else:
        left, right = ("small", 0), ("small", 1)
        m_a, r_a = probe.small_mass, r
    m_b = probe.small_mass

    def disc(state, which):
        body, i = which
        return state[f"{body}_pos"][i], state[f"{body}_vel"][i]

    start = {
        "small_pos": probe.small_pos,
        "small_vel": probe.small_vel,
        "large_pos": probe.large_pos,
        "large_vel": probe.large_vel,
    }
    centres = disc(start, right)[0] - disc(start, left)[0]
    normal = centres / np.linalg.norm(centres)

    def gap_and_speed(state):
        (xa, va), (xb, vb) = disc(state, left), disc(state, right)
        return r_a + r - float(np.hypot(*(xb - xa))), float((vb - va) @ normal)

    m_star = m_a * m_b / (m_a + m_b)
    t_c = contact_time(probe.material.stiffness, m_star, probe.material.damping_ratio)
    gap, approach = gap_and_speed(start)
    steps = math.ceil(gap / (approach * probe.dt)) + int(3 * t_c / probe.dt) + 20
    sim = Simulation(probe, cpu_workers=1, device=device)
    delta, speeds = _run_contact(sim, gap_and_speed, steps, stop_after_contact=True)
    return _impact_from_samples(delta, speeds, probe.dt, _restitution(probe), t_c, len(delta))


def pair_errors_over_phases(
    scene: Scene,
    pair: str,
    at: tuple[float, float],
    speed: float,
    dt: float,
    precision: str,
    phases: int = 8,
    device=None,
) -> tuple[PhaseSpread, int]:
    """Restitution and contact-time errors of a :func:`pair_impact_scene` probe at
    ``phases`` contact phases evenly spaced over one step, and how many of them missed
    (no contact, or stuck: their errors are infinite)."""
    fractions = tuple(i / phases for i in range(phases))
    found = [
        measure_pair_impact(
            pair_impact_scene(scene, pair, at, speed, dt, precision, phase=f), device=device
        )
        for f in fractions
    ]
    spread = PhaseSpread(
        fractions,
        tuple(i.restitution_error for i in found),
        tuple(i.contact_time_error for i in found),
    )
    return spread, sum(i.outcome != "bounced" for i in found)


@dataclass(frozen=True)
class Resting:
    """A disc resting on the wall gravity points at: its overlap (m) averaged over the
    last two contact times against the analytic ``m |g_axis| / k``."""

    overlap: float
    expected_overlap: float
    steps: int

    @property
    def error(self) -> float:
        """measured / analytic - 1."""
        return self.overlap / self.expected_overlap - 1.0


def _gravity_axis(scene: Scene) -> int:
    g = np.asarray(scene.gravity, dtype=float)
    if not np.any(g):
        raise SceneError(f"scene {scene.name!r} has no gravity: no resting contact to measure")
    return int(np.argmax(np.abs(g)))


def resting_scene(scene: Scene, dt: float, precision: str) -> Scene:
    """One small disc at rest touching the wall gravity points at (the floor, for gravity
    down), at the far side of that wall (three small radii from the far corner), with the
    scene's box, material and gravity."""
    axis = _gravity_axis(scene)
    r = scene.small_radius
    size = scene.box_size
    toward = scene.gravity[axis]
    pos = np.empty(2)
    pos[axis] = r if toward < 0 else size[axis] - r
    pos[1 - axis] = size[1 - axis] - 3 * r
    return _isolated_probe(
        scene,
        f"{scene.name}-resting",
        dt,
        precision,
        small_pos=(pos + np.asarray(scene.box_origin))[None, :],
        small_vel=np.zeros((1, 2)),
        large_radii=np.zeros(0),
        large_pos=np.zeros((0, 2)),
        large_vel=np.zeros((0, 2)),
    )


def measure_resting(probe: Scene, device=None) -> Resting:
    """Settle a :func:`resting_scene` probe (released touching the wall, at rest) until
    its oscillation has decayed to ``RESTING_DECAY`` (e^N over N contact times, at most
    100; 4 at e = 1), then average the overlap over two contact times (one period)."""
    assert probe.dt is not None  # resting_scene sets the step
    axis = _gravity_axis(probe)
    r, m, k = probe.small_radius, probe.small_mass, probe.material.stiffness
    t_c = contact_time(k, m, probe.material.damping_ratio)
    e = probe.material.restitution
    settle = 4 if e >= 1.0 else min(100, max(4, math.ceil(math.log(RESTING_DECAY) / math.log(e))))
    settle_steps = math.ceil(settle * t_c / probe.dt)
    window = max(1, round(2 * t_c / probe.dt))
    toward = probe.gravity[axis]
    wall = probe.box_origin[axis] + (0.0 if toward < 0 else probe.box_size[axis])
    sim = Simulation(probe, cpu_workers=1, device=device)
    sim.run(settle_steps)
    overlaps = []
    sim.run(
        window,
        observer=AfterStep(
            lambda _s: overlaps.append(r - abs(sim.state()["small_pos"][0, axis] - wall))
        ),
    )
    return Resting(float(np.mean(overlaps)), m * abs(toward) / k, settle_steps + window)


def _summary(values: tuple[float, ...]) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "min": min(values), "max": max(values)}


def scene_probe_errors(
    scene: Scene, dt: float, precision: str, phases: int = 8, device=None
) -> dict:
    """Every probe of ``scene`` at time step ``dt`` (s) and ``precision``: each pair type it
    has (small-small; large-small with its largest large disc) at each
    :func:`probe_points` place and each :func:`probe_speeds` speed over ``phases``
    contact phases, and the resting contact when it has gravity.

    Returns:
        The probes and the worst errors,
        ``{"impacts": [...], "resting": {...} or None, "restitution_error": worst,
        "contact_time_error": worst, "resting_error": |error| or 0.0}``: each impact as
        ``{"pair", "place", "at" (m from the origin), "speed_name", "speed" (m/s),
        "restitution": {"mean", "min", "max"}, "contact_time": {...}, "missed"}``; the
        worst is the largest ``|error|`` of any phase of any impact (infinite when one
        missed).
    """
    impacts: list[dict[str, Any]] = []
    pairs = ["small-small"] + (["large-small"] if scene.n_large else [])
    speeds = probe_speeds(scene)
    for pair in pairs:
        for place, at in probe_points(scene, pair).items():
            for speed_name, speed in speeds.items():
                spread, missed = pair_errors_over_phases(
                    scene, pair, at, speed, dt, precision, phases, device
                )
                impacts.append(
                    {
                        "pair": pair,
                        "place": place,
                        "at": [float(at[0]), float(at[1])],
                        "speed_name": speed_name,
                        "speed": speed,
                        "restitution": _summary(spread.restitution_errors),
                        "contact_time": _summary(spread.contact_time_errors),
                        "missed": missed,
                    }
                )
    resting = None
    if any(scene.gravity):
        found = measure_resting(resting_scene(scene, dt, precision), device=device)
        resting = {
            "overlap_m": found.overlap,
            "expected_overlap_m": found.expected_overlap,
            "error": found.error,
        }

    def worst(key: str) -> float:
        return max((max(-i[key]["min"], i[key]["max"]) for i in impacts), default=0.0)

    return {
        "impacts": impacts,
        "resting": resting,
        "restitution_error": worst("restitution"),
        "contact_time_error": worst("contact_time"),
        "resting_error": abs(resting["error"]) if resting else 0.0,
    }


def shift_contact_phase(scene: Scene, phase: float, target: str = "disc") -> Scene:
    """``scene`` (from ``sim_tasks.studies.impact.impact_scene``) with the contact starting
    ``phase`` of a step later: the gap widened by ``phase`` times the closing speed times
    ``dt`` (each disc moved back along its velocity by ``phase * |v| * dt``)."""
    if not 0.0 <= phase < 1.0:
        raise ValueError(f"phase must be in [0, 1), got {phase!r}")
    if scene.dt is None:
        raise ValueError(f"scene {scene.name!r}: an impact scene needs its dt set")
    if target not in ("disc", "wall"):
        raise ValueError(f"target must be 'disc' or 'wall', got {target!r}")
    pos = scene.small_pos - phase * scene.dt * scene.small_vel
    return scene.with_(small_pos=pos, name=f"{scene.name}-phase{phase:g}")


def impact_errors_over_phases(
    restitution: float,
    target: str = "disc",
    steps_per_contact: float = 50.0,
    phases: int = 8,
    precision: str = "float32",
    device=None,
) -> PhaseSpread:
    """Restitution and contact-time errors of the binary (``target="disc"``) or wall
    impact at ``dt = t_c / steps_per_contact``, for ``phases`` contact phases evenly
    spaced over one step (where in a step the contact begins changes both errors by
    about as much as their mean)."""
    base = impact_scene(
        restitution, target, steps_per_contact=steps_per_contact, precision=precision
    )
    fractions = tuple(i / phases for i in range(phases))
    found = [
        measure_impact(shift_contact_phase(base, f, target), target, device=device)
        for f in fractions
    ]
    return PhaseSpread(
        fractions,
        tuple(i.restitution_error for i in found),
        tuple(i.contact_time_error for i in found),
    )
