"""The ``accuracy`` section: the restitution and contact-time errors of the binary impact
(:func:`sim_tasks.studies.impact.measure_impact`) and the relative drift of the total energy
(kinetic + spring, :func:`sim_tasks.model.metrics.total_energy`) of an elastic gas
(:func:`sim_tasks.bench.scenes.elastic_gas_scene`: e = 1, no shear, no gravity, away from
the walls) over a fixed number of steps."""

from __future__ import annotations

from typing import Any

from ..config import SuiteConfig
from ..figures import ENERGY_ABS, IMPACT_ABS, figure
from ..scenes import elastic_gas_scene
from .common import log


def bench_accuracy(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """Restitution of the binary impact and energy drift of the elastic gas."""
    from sim_tasks.model.metrics import energy_series
    from sim_tasks.model.simulation import Simulation
    from sim_tasks.studies.impact import impact_scene, measure_impact

    log(progress, "accuracy: binary impact, elastic gas")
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
        per = max(1, config.gas_steps // max(1, config.gas_samples))
        sample_at = [*range(per, config.gas_steps, per), config.gas_steps]
        energies = energy_series(scene, sim, sample_at if config.gas_steps else [])
        e0 = energies[0]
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
