"""The per-step guard: a simulation that goes wrong stops, saying where and why.

A CPU task at the start of every step checks the state the previous step left (on a
worker, beside the device's grid build), in one cheap pass each: that every
position and velocity is finite, that no disc sits deeper than ``checks.max_overlap``
small radii in a wall or past it, and that no contact is deeper than that: the
small-small depth comes from each disc's nearest-neighbour distance, which the
collision kernel writes as it goes; the large-disc depths are returned by their
collision kernels. The first failure raises :class:`GuardError`.

Every ``ENERGY_CHECK_EVERY`` steps (and after a run, and before a checkpoint) the guard
also checks that the integration is not pumping energy in, which the checks above miss
while the pumping is mild (discs bouncing in a column at 1.05 times its critical step
never reach the overlap limit). With static walls, gravity and dissipative contacts
(``0 < e <= 1``, ``shear >= 0``), the kinetic plus gravitational energy can never exceed
the initial total, kinetic plus gravitational plus the spring energy of initial
overlaps (:class:`EnergyBudget`). The bound allows ``checks.energy_tolerance`` of the
initial total plus the energy of lifting every disc by one small radius, for the
integrator's own error (what it must leave alone: docs/accuracy.md). The check only
reads the state (one O(n) pass, no neighbour search).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kernels import guard as guard_k
from taskgraph.errors import RunFailure

from . import metrics
from .scene import Scene

#: Steps between two energy checks inside a run: one O(n) pass a check, a small share of
#: the step time at this spacing (its cost: docs/accuracy.md, "The energy check").
ENERGY_CHECK_EVERY = 64


class GuardError(RunFailure):
    """A step left the state unusable.

    Attributes:
        step: the step whose result failed (-1: the initial state).
        body: ``"small"`` or ``"large"``.
        slot: the disc's slot in the state arrays (small discs are re-sorted; the scene
            index is ``disc`` once known); -1 when unknown or not one disc.
        quantity: what failed (``position``, ``velocity``, ``wall depth``, ``overlap``,
            ``energy``).
        value: the offending value (depths in small radii, energy in J).
        limit: the bound it broke (same units), None for a value that is not finite.
        disc: the disc's index in the scene (None until mapped from the slot, unless
            given). For ``energy``: the disc with the most kinetic energy.
        detail: more of the message (for ``energy``: what the bound is made of).
        speed: for ``energy``, the speed in m/s of the disc with most kinetic energy.
    """

    def __init__(
        self,
        step: int,
        body: str,
        slot: int,
        quantity: str,
        value: object,
        limit: float | None = None,
        disc: int | None = None,
        detail: str = "",
        speed: float | None = None,
    ):
        self.step, self.body, self.slot = step, body, slot
        self.quantity, self.value, self.limit = quantity, value, limit
        self.disc: int | None = disc
        self.detail, self.speed = detail, speed
        super().__init__(self._message())

    def _message(self) -> str:
        when = "initial state" if self.step < 0 else f"after step {self.step}"
        if self.disc is not None:
            who = f"{self.body} disc {self.disc}"
        elif self.slot < 0:
            who = f"{self.body} discs"
        else:
            who = f"{self.body} disc in slot {self.slot}"
        if self.quantity in ("position", "velocity"):
            return f"{when}: {who}: {self.quantity} is not finite ({self.value})"
        if self.quantity == "energy":
            return (
                f"{when}: kinetic + gravitational energy {self.value:.4g} J is over the "
                f"bound {self.limit:.4g} J{self.detail}: the time step pumps energy in; "
                f"lower time.dt (fastest: {who}, {self.speed:.3g} m/s)"
            )
        return (
            f"{when}: {who}: {self.quantity} {self.value:.3g} small radii is over "
            f"the limit {self.limit:g} (checks.max_overlap)"
        )

    def name_disc(self, disc: int) -> None:
        """Replace the slot by the scene index of the disc in the message."""
        self.disc = disc
        self.args = (self._message(),)


@dataclass(frozen=True)
class EnergyBudget:
    """What the kinetic plus gravitational energy of a scene may reach, in J.

    Attributes:
        initial: the initial total: kinetic + gravitational (from each disc's lowest
            resting place in the box, so >= 0) + spring energy of initial overlaps.
        lift: the energy of lifting every disc by one small radius (0 without gravity).
        tolerance: ``checks.energy_tolerance``, a fraction of ``initial + lift``.
    """

    initial: float
    lift: float
    tolerance: float

    @property
    def bound(self) -> float:
        """``initial + tolerance * (initial + lift)``."""
        return self.initial + self.tolerance * (self.initial + self.lift)

    def describe(self) -> str:
        """The bound's parts, for the error message."""
        return (
            f" (initial total {self.initial:.4g} J + checks.energy_tolerance = "
            f"{self.tolerance:g} of {self.initial + self.lift:.4g} J)"
        )


_NONE = np.zeros(0)


def mechanical_energy(scene: Scene, arrays) -> tuple[float, str, int, float]:
    """Kinetic plus gravitational energy in J of the state in ``arrays`` (``pos_s``,
    ``vel_s``, ``pos_L``, ``vel_L``: (n, 2) relative to the box origin), and the disc with
    the most kinetic energy: ``(energy, body, slot, speed in m/s)``."""
    (gx, gy), (bw, bh) = scene.gravity, scene.box_size
    total, body, slot, best = 0.0, "small", -1, -1.0
    if scene.n_small:
        e, i, k = guard_k.mechanical_energy(
            arrays["pos_s"],
            arrays["vel_s"],
            _NONE,
            scene.small_mass,
            _NONE,
            scene.small_radius,
            gx,
            gy,
            bw,
            bh,
        )
        total, slot, best = total + e, int(i), k
        speed = math.sqrt(2.0 * k / scene.small_mass)
    if scene.n_large:
        masses = scene.large_masses
        e, i, k = guard_k.mechanical_energy(
            arrays["pos_L"], arrays["vel_L"], masses, 0.0, scene.large_radii, 0.0, gx, gy, bw, bh
        )
        total += e
        if k > best:
            body, slot, speed = "large", int(i), math.sqrt(2.0 * k / masses[i])
    return total, body, slot, speed if slot >= 0 else 0.0


def energy_budget(scene: Scene) -> EnergyBudget:
    """The :class:`EnergyBudget` of ``scene``'s initial state."""
    origin = np.asarray(scene.box_origin)
    state = {
        "pos_s": scene.small_pos - origin,
        "vel_s": scene.small_vel,
        "pos_L": scene.large_pos - origin,
        "vel_L": scene.large_vel,
    }
    spring = 0.0
    if scene.n_small or scene.n_large:
        spring = metrics.spring_energy(
            scene, {"small_pos": scene.small_pos, "large_pos": scene.large_pos}
        )
    moving = mechanical_energy(scene, state)[0]
    mass = scene.small_mass * scene.n_small + float(scene.large_masses.sum())
    lift = math.hypot(*scene.gravity) * scene.small_radius * mass
    return EnergyBudget(moving + spring, lift, scene.checks.energy_tolerance)


def check_energy(scene: Scene, budget: EnergyBudget, arrays, step: int) -> None:
    """Raise :class:`GuardError` (quantity ``energy``) when the state after ``step`` has
    more kinetic plus gravitational energy than ``budget`` allows."""
    energy, body, slot, speed = mechanical_energy(scene, arrays)
    # "not <=" also stops a NaN energy.
    if not energy <= budget.bound:
        raise GuardError(
            step, body, slot, "energy", energy, budget.bound, detail=budget.describe(), speed=speed
        )


def check_state(
    scene: Scene, budget: EnergyBudget | None, arrays, step: int, energy: bool = False
) -> None:
    """Check the state after ``step`` of a simulation of ``scene`` (the module docstring);
    raise :class:`GuardError`.

    ``arrays`` maps handle names to host arrays: a task context, or ``DataStore.read``
    through a dict after a run. The energy is checked every ``ENERGY_CHECK_EVERY`` steps,
    or with ``energy``, against ``budget`` (:func:`energy_budget`).
    """
    s = scene
    r = s.small_radius
    limit = s.checks.max_overlap
    (bw, bh) = s.box_size

    def check(body, pos, vel, radii):
        code, i, depth = guard_k.first_bad_disc(pos, vel, radii, r, bw, bh, limit * r)
        if code == guard_k.OK:
            return
        if code == guard_k.OUTSIDE_BOX:
            raise GuardError(step, body, int(i), "wall depth", depth / r, limit)
        kind = "position" if code == guard_k.POSITION_NOT_FINITE else "velocity"
        raise GuardError(step, body, int(i), kind, (pos if kind == "position" else vel)[i].tolist())

    if s.n_small:
        check("small", arrays["pos_s"], arrays["vel_s"], _NONE)
        chunk, nearest = guard_k.closest_pair(arrays["nearest_min"])
        if 2.0 * r - nearest > limit * r:
            # nearest_disc holds scene indices: the slots it was measured in are re-sorted
            # by the integration that followed.
            disc = int(arrays["nearest_disc"][chunk])
            depth = (2 * r - nearest) / r
            raise GuardError(step, "small", -1, "overlap", depth, limit, disc=disc)
    if s.n_large:
        check("large", arrays["pos_L"], arrays["vel_L"], arrays["rad_L"])
        # deepest_ll: one value per disc (the GPU's collide_ll) or element 0 (the CPU's)
        deepest = max(float(arrays["deepest_ls"].max()), float(arrays["deepest_ll"].max()))
        if deepest > limit * r:
            raise GuardError(step, "large", -1, "overlap", deepest / r, limit)
    if energy or (step + 1) % ENERGY_CHECK_EVERY == 0:
        assert budget is not None  # set whenever scene.checks.guard is
        check_energy(s, budget, arrays, step)


def guard_reads(scene: Scene) -> list[str]:
    """The handles :func:`check_state` reads for ``scene``."""
    reads = []
    if scene.n_small:
        reads += ["pos_s", "vel_s", "nearest_min", "nearest_disc"]
    if scene.n_large:
        reads += ["pos_L", "vel_L", "rad_L", "deepest_ls", "deepest_ll"]
    return reads
