"""The scene as the simulation takes it: :class:`Scene` and its option groups.

Units are SI in 2D: lengths in m, masses in kg, a disc of radius r and areal density rho
has mass ``rho * pi * r**2``; stiffness in N/m, shear (viscous tangential damping) in
N s/m, time in s. Positions in a scene are absolute; the simulation stores them relative
to the box origin so that float32 keeps its precision far from the origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Material:
    stiffness: float  #: N/m
    restitution: float  #: 1
    density: float  #: kg/m^2
    shear: float = 0.0  #: N s/m

    @property
    def damping_ratio(self) -> float:
        """zeta of the restitution (``sim_tasks.model.contact.damping_ratio``)."""
        from ..contact import damping_ratio  # contact imports the scene

        return damping_ratio(self.restitution)


@dataclass(frozen=True)
class SortOptions:
    """Z-order re-sorting of the small discs on spare CPU time (the seed's 2.2)."""

    enabled: bool = True
    phases_per_step: int = 2
    block: int = 512


@dataclass(frozen=True)
class TimeOptions:
    """How the time step is chosen (see ``sim_tasks.model.contact``)."""

    steps_per_contact: float = 50.0  #: default dt = shortest contact time / this
    safety: float = 0.5  #: fraction of the dense-packing stability limit allowed
    travel_fraction: float = 0.1  #: largest travel per step, in small radii
    allow_unsafe_dt: bool = False  #: run a given dt over a bound, knowingly


@dataclass(frozen=True)
class CheckOptions:
    """The initial-state check and the per-step guard."""

    allow_overlap: bool = False  #: accept an initial state whose discs overlap
    initial_overlap: float = 0.01  #: largest initial overlap accepted, in small radii
    guard: bool = True  #: check every step for NaN, escapes and deep overlaps
    max_overlap: float = 0.5  #: the guard stops a run past this overlap, in small radii
    #: the guard stops a run whose kinetic + gravitational energy exceeds the initial total
    #: by this fraction of (initial total + every disc lifted one small radius)
    energy_tolerance: float = 0.02


#: Accuracy targets a scene may state (``[accuracy]``), and what they bound.
ACCURACY_METRICS = {
    "max_overlap": "largest overlap over the small radius in the scene's run",
    "energy_drift": "relative drift of kinetic plus spring energy on an elastic gas",
    "restitution_error": "largest relative restitution error of the scene's impact probes",
    "contact_time_error": "largest relative contact-time error of the scene's impact probes",
    "resting_error": "relative error of a resting disc's overlap against m g / k",
    "deviation": "largest position deviation from a float64 small-dt run, in small radii",
}


@dataclass
class Scene:
    """Everything a run needs. Arrays: ``(n, 2)`` float64 positions and velocities in m and
    m/s (absolute coordinates), ``(n_large,)`` radii in m."""

    name: str
    box_size: tuple[float, float]
    box_origin: tuple[float, float]
    gravity: tuple[float, float]
    material: Material
    small_radius: float
    small_pos: np.ndarray
    small_vel: np.ndarray
    large_radii: np.ndarray
    large_pos: np.ndarray
    large_vel: np.ndarray
    dt: float | None = None
    sort: SortOptions = field(default_factory=SortOptions)
    precision: str = "float32"
    source: str = ""
    time: TimeOptions = field(default_factory=TimeOptions)
    checks: CheckOptions = field(default_factory=CheckOptions)
    accuracy: dict[str, float] = field(default_factory=dict)
    accuracy_sweep: str | None = None

    @property
    def n_small(self) -> int:
        return len(self.small_pos)

    @property
    def n_large(self) -> int:
        return len(self.large_radii)

    @property
    def small_mass(self) -> float:
        return self.material.density * math.pi * self.small_radius**2

    @property
    def large_masses(self) -> np.ndarray:
        return self.material.density * math.pi * self.large_radii**2

    def with_(self, **changes: Any) -> Scene:
        """A copy with fields replaced (arrays are shared, not copied)."""
        return replace(self, **changes)
