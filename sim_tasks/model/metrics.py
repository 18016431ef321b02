"""Physical metrics of a simulation state: energy, momentum, overlaps, restitution."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from kernels.grid_cpu import host_grid
from kernels.metrics import contact_overlaps

from .scene import Scene


def momentum(scene: Scene, state: dict[str, np.ndarray]) -> np.ndarray:
    """Total linear momentum (2,) in kg m/s."""
    p = scene.small_mass * state["small_vel"].sum(axis=0)
    if scene.n_large:
        p = p + (scene.large_masses[:, None] * state["large_vel"]).sum(axis=0)
    return p


def kinetic_energy(scene: Scene, state: dict[str, np.ndarray]) -> float:
    """Total kinetic energy in J."""
    e = 0.5 * scene.small_mass * float((state["small_vel"] ** 2).sum())
    if scene.n_large:
        e += 0.5 * float((scene.large_masses[:, None] * state["large_vel"] ** 2).sum())
    return e


def contact_arguments(
    scene: Scene, small_pos: np.ndarray, large_pos: np.ndarray
) -> tuple[Any, ...]:
    """The arguments of ``kernels.metrics``' contact searches (``contact_overlaps``,
    ``deepest_contact``) for discs of ``scene`` at ``small_pos`` (n, 2) and ``large_pos``
    (m, 2) in m: positions relative to the box origin, radii, the simulation's grid of
    the small discs built on the CPU (``kernels.grid_cpu.host_grid``), the box size."""
    rel_s = small_pos - np.asarray(scene.box_origin)
    rel_l = large_pos - np.asarray(scene.box_origin)
    grid = host_grid(rel_s, scene.small_radius, *scene.box_size)
    radii = scene.large_radii.astype(np.float64)
    return (rel_s, scene.small_radius, rel_l, radii, *grid, *scene.box_size)


def _overlaps(scene: Scene, state: dict[str, np.ndarray]) -> tuple[float, float]:
    search: Any = contact_overlaps  # a numba dispatcher: its stub takes no *args
    return search(*contact_arguments(scene, state["small_pos"], state["large_pos"]))


def largest_overlap(scene: Scene, state: dict[str, np.ndarray]) -> float:
    """The largest overlap of any disc pair or disc and wall, over the small radius."""
    return float(_overlaps(scene, state)[0] / scene.small_radius)


def spring_energy(scene: Scene, state: dict[str, np.ndarray]) -> float:
    """Energy in J stored in the contact springs: ``k / 2 * sum(overlap^2)``."""
    return 0.5 * scene.material.stiffness * float(_overlaps(scene, state)[1])


def total_energy(scene: Scene, state: dict[str, np.ndarray]) -> float:
    """Kinetic plus spring energy in J (gravity's potential is not included)."""
    return kinetic_energy(scene, state) + spring_energy(scene, state)


def energy_series(scene: Scene, sim: Any, sample_at: Iterable[int]) -> list[float]:
    """The total energy in J (:func:`total_energy`) of ``sim``'s state (a
    ``Simulation`` of ``scene``) now and after each count of steps done in ``sample_at``
    (ascending, from ``sim.steps_done`` on): ``sim`` is run up to each in turn."""
    energies = [total_energy(scene, sim.state())]
    for done in sample_at:
        sim.run(done - sim.steps_done)
        energies.append(total_energy(scene, sim.state()))
    return energies


def momentum_scale(scene: Scene, state: dict[str, np.ndarray]) -> float:
    """Sum of ``|m v|`` over every disc and axis in kg m/s: the scale for momentum errors."""
    s = scene.small_mass * float(np.abs(state["small_vel"]).sum())
    if scene.n_large:
        s += float((scene.large_masses[:, None] * np.abs(state["large_vel"])).sum())
    return s


@dataclass(frozen=True)
class PhaseSpread:
    """Relative errors of an impact over contact phases (``sim_tasks.studies.impact.Impact``).

    Attributes:
        phases: the phases measured, fractions of a step in [0, 1).
        restitution_errors, contact_time_errors: measured / analytic - 1, per phase.
    """

    phases: tuple[float, ...]
    restitution_errors: tuple[float, ...]
    contact_time_errors: tuple[float, ...]

    @staticmethod
    def _spread(values: tuple[float, ...]) -> tuple[float, float, float]:
        return float(np.mean(values)), min(values), max(values)

    @property
    def restitution(self) -> tuple[float, float, float]:
        """``(mean, min, max)`` of the restitution error over the phases."""
        return self._spread(self.restitution_errors)

    @property
    def contact_time(self) -> tuple[float, float, float]:
        """``(mean, min, max)`` of the contact-time error over the phases."""
        return self._spread(self.contact_time_errors)
