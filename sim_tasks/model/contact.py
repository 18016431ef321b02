"""The contact model's derived quantities: reduced masses, contact times, the time step.

Linear spring-dashpot (see ``docs/simulation.md``): for a pair of reduced mass
``m* = m_i m_j / (m_i + m_j)`` (``m`` against a wall), ``omega_0 = sqrt(k / m*)``,
damping ratio ``zeta = -ln(e) / sqrt(pi^2 + ln(e)^2)``, damping coefficient
``c = 2 zeta sqrt(k m*)``, contact duration ``t_c = pi / (omega_0 sqrt(1 - zeta^2))``.

Time step (``docs/accuracy.md``):

* stability: symplectic Euler with the damping force taken at the start of the step is
  stable for one contact while ``omega_0 dt < 2 (sqrt(1 + zeta^2) - zeta)`` (the
  amplification matrix has trace ``2 - 2 zeta a - a^2`` and determinant ``1 - 2 zeta a``
  with ``a = omega_0 dt``). In a dense packing the highest mode runs faster: a chain's
  reaches ``2 omega_0``, so the limit is halved (``DENSE_PACKING_FACTOR``), and
  ``time.safety`` of that is allowed;
* shear stability: the viscous shear force ``k_t v_t`` is taken at the start of the
  step too, so one pair's tangential relative velocity is multiplied each step by
  ``1 - k_t dt / m*`` (both discs' velocities change by ``dt k_t v_t / m``): it decays
  while ``k_t dt / m* < 2`` and grows without bound past it (``docs/accuracy.md`` shows
  an oblique impact doing so). In a packing the fastest tangential mode is
  faster: a hexagonal patch's largest rate is ``3 k_t / m*`` (``SHEAR_PACKING_FACTOR``),
  so the bound is ``time.safety * 2 m* / (SHEAR_PACKING_FACTOR k_t)``, for every pair
  type with shear (small-small, large-small, large-large; walls apply no tangential
  force, so they add no shear bound);
* travel: a disc may move at most ``time.travel_fraction`` small radii a step, or contacts
  are found late (tunnelling) and the grid's 3 x 3 search can miss neighbours. The speed
  bound is the fastest initial disc plus free fall across the box plus the speed an
  initial overlap releases (``delta sqrt(k / m*)``);
* accuracy: by default ``dt = t_c / time.steps_per_contact`` (50) of the lightest pair.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .scene import Scene, SceneError

#: How much faster than one contact the highest mode of a dense packing runs.
DENSE_PACKING_FACTOR = 2.0

#: How much faster than one pair the fastest tangential (shear) mode of a packing decays:
#: the largest eigenvalue of the shear-damping operator of a hexagonal patch of equal
#: discs is 6 k_t / m = 3 k_t / m*, against k_t / m* for one pair (a square patch and a
#: chain reach 2; ``tests/test_model.py`` computes them).
SHEAR_PACKING_FACTOR = 3.0

#: Pair types that carry the viscous shear force (the walls apply none).
SHEAR_PAIRS = ("small-small", "large-small", "large-large")


def damping_ratio(restitution: float) -> float:
    """Damping ratio zeta (dimensionless) that gives the coefficient of restitution
    ``restitution`` (e, 0 < e <= 1): ``zeta = -ln(e) / sqrt(pi^2 + ln(e)^2)``.

    Raises:
        ValueError: ``restitution`` outside (0, 1] (a scene refuses it when read).
    """
    if not 0.0 < restitution <= 1.0:
        raise ValueError(f"restitution must lie in (0, 1], got {restitution!r}")
    log_e = math.log(restitution)
    return -log_e / math.sqrt(math.pi**2 + log_e**2)


def contact_time(stiffness: float, reduced_mass: float, zeta: float) -> float:
    """Duration in s of one linear spring-dashpot contact."""
    omega0 = math.sqrt(stiffness / reduced_mass)
    return math.pi / (omega0 * math.sqrt(1.0 - zeta**2))


def critical_dt(stiffness: float, reduced_mass: float, zeta: float) -> float:
    """Largest stable dt in s of symplectic Euler for one damped contact."""
    omega0 = math.sqrt(stiffness / reduced_mass)
    return 2.0 * (math.sqrt(1.0 + zeta**2) - zeta) / omega0


def shear_critical_dt(shear: float, reduced_mass: float) -> float:
    """Largest dt in s at which the explicit viscous shear of one pair does not amplify:
    ``2 m* / k_t`` (``k_t`` in N s/m, ``m*`` in kg); infinite without shear."""
    return math.inf if shear <= 0.0 else 2.0 * reduced_mass / shear


def pair_reduced_masses(scene: Scene) -> dict[str, float]:
    """The smallest reduced mass in kg of each pair type the scene has."""
    ms = scene.small_mass
    out: dict[str, float] = {}
    if scene.n_small >= 1:
        out["small-wall"] = ms
    if scene.n_small >= 2:
        out["small-small"] = ms / 2
    if scene.n_large:
        ml = scene.large_masses
        lightest = float(ml.min())
        out["large-wall"] = lightest
        if scene.n_small:
            out["large-small"] = ms * lightest / (ms + lightest)
        if scene.n_large >= 2:
            a, b = sorted(ml)[:2]
            out["large-large"] = a * b / (a + b)
    return out


def contact_times(scene: Scene) -> dict[str, float]:
    """Contact duration in s of each pair type present (its lightest pair)."""
    zeta = scene.material.damping_ratio
    k = scene.material.stiffness
    return {p: contact_time(k, m, zeta) for p, m in pair_reduced_masses(scene).items()}


@dataclass(frozen=True)
class StepBounds:
    """The largest safe dt in s and what sets it.

    Attributes:
        stability: per pair type, ``safety * critical_dt / DENSE_PACKING_FACTOR``.
        travel: ``travel_fraction * r_small / speed_bound``.
        speed_bound: the speed in m/s the travel bound assumes.
        shear: per pair type with shear, ``safety * shear_critical_dt /
            SHEAR_PACKING_FACTOR``; empty when ``material.shear`` is 0.
    """

    stability: dict[str, float]
    travel: float
    speed_bound: float
    shear: dict[str, float] = field(default_factory=dict)

    @property
    def limit(self) -> tuple[float, str]:
        """The tightest bound and its name."""
        named = {f"stability of {p} contacts": dt for p, dt in self.stability.items()}
        named.update({f"shear stability of {p} contacts": dt for p, dt in self.shear.items()})
        named[f"travel per step at {self.speed_bound:.3g} m/s"] = self.travel
        name = min(named, key=named.__getitem__)
        return named[name], name


def speed_bound(scene: Scene) -> float:
    """Fastest speed in m/s to plan for: the fastest initial disc, plus free fall across
    the box, plus what the deepest initial overlap releases."""
    v0 = 0.0
    for vel in (scene.small_vel, scene.large_vel):
        if len(vel):
            v0 = max(v0, float(np.hypot(vel[:, 0], vel[:, 1]).max()))
    g = math.hypot(*scene.gravity)
    fall = math.sqrt(2.0 * g * max(scene.box_size))
    release = 0.0
    if scene.checks.allow_overlap and scene.n_small:
        from .metrics import largest_overlap

        state = {"small_pos": scene.small_pos, "large_pos": scene.large_pos}
        delta = largest_overlap(scene, state) * scene.small_radius
        m_star = min(pair_reduced_masses(scene).values())
        release = delta * math.sqrt(scene.material.stiffness / m_star)
    return v0 + fall + release


def step_bounds(scene: Scene) -> StepBounds:
    """Every bound on dt for ``scene`` (see the module docstring)."""
    zeta = scene.material.damping_ratio
    k = scene.material.stiffness
    opts = scene.time
    stability = {
        p: opts.safety * critical_dt(k, m, zeta) / DENSE_PACKING_FACTOR
        for p, m in pair_reduced_masses(scene).items()
    }
    kt = scene.material.shear
    shear = {
        p: opts.safety * shear_critical_dt(kt, m) / SHEAR_PACKING_FACTOR
        for p, m in pair_reduced_masses(scene).items()
        if kt > 0 and p in SHEAR_PAIRS
    }
    v = speed_bound(scene)
    travel = opts.travel_fraction * scene.small_radius / v if v > 0 else math.inf
    return StepBounds(stability, travel, v, shear)


def default_dt(scene: Scene) -> float:
    """``min t_c / steps_per_contact``, within every bound, in s."""
    times = contact_times(scene)
    accurate = min(times.values()) / scene.time.steps_per_contact if times else 1e-3
    return min(accurate, step_bounds(scene).limit[0])


def time_step(scene: Scene) -> float:
    """The scene's dt if it gives one and it is within the bounds, else :func:`default_dt`.

    Raises:
        SceneError: a given dt over a bound, naming the bound, unless
            ``time.allow_unsafe_dt`` is set.
    """
    if scene.dt is None:
        return default_dt(scene)
    limit, name = step_bounds(scene).limit
    if scene.dt > limit and not scene.time.allow_unsafe_dt:
        shear = f"material.shear = {scene.material.shear:g} N s/m, " if "shear" in name else ""
        raise SceneError(
            f"scene {scene.name!r}: time.dt = {scene.dt:.4g} s is over the bound "
            f"{limit:.4g} s set by {name} ({shear}time.safety = {scene.time.safety:g}, "
            f"time.travel_fraction = {scene.time.travel_fraction:g}); lower time.dt, or set "
            "time.allow_unsafe_dt = true to run it knowingly"
        )
    return scene.dt
