"""asv benchmarks of accuracy (``hetsim bench``'s accuracy section): the restitution and
contact-time errors of the binary impact, the relative energy drift of an elastic gas.
Deterministic on one machine: a change is a change of the physics or its round-off."""

import math

from ._common import device, suite

#: Sizes; the tests shrink them.
SIZES = {"gas_side": 20, "gas_steps": 2000, "gas_samples": 10}
RESTITUTIONS = [0.3, 0.5, 0.9]
PRECISIONS = ["float32", "float64"]


class BinaryImpact:
    """Relative errors of the measured restitution and contact time, two discs head-on."""

    params = RESTITUTIONS
    param_names = ["restitution"]
    timeout = 300

    def setup(self, restitution):
        try:
            from sim_tasks.studies.impact import impact_scene, measure_impact
        except ImportError as exc:  # pragma: no cover - a commit before impacts
            raise NotImplementedError(str(exc)) from exc
        self.impact = measure_impact(impact_scene(restitution, "disc"), "disc", device())

    def track_restitution_error(self, restitution):
        return self.impact.restitution_error

    track_restitution_error.unit = "relative error"

    def track_contact_time_error(self, restitution):
        return self.impact.contact_time_error

    track_contact_time_error.unit = "relative error"


class ElasticGas:
    """Relative drift of the total energy (kinetic + spring) of an elastic gas."""

    params = PRECISIONS
    param_names = ["precision"]
    timeout = 300

    def setup(self, precision):
        import dataclasses

        bs = suite()
        config = dataclasses.replace(
            bs.QUICK,
            impact_restitutions=(),
            gas_side=SIZES["gas_side"],
            gas_steps=SIZES["gas_steps"],
            gas_samples=SIZES["gas_samples"],
            gas_precisions=(precision,),
        )
        _, self.figures = bs.bench_accuracy(config, device())
        self.key = f"accuracy.gas_{precision}"

    def _get(self, name):
        value = self.figures.get(f"{self.key}.{name}", {}).get("value")
        return math.nan if value is None else value

    def track_energy_drift(self, precision):
        return self._get("energy_drift")

    track_energy_drift.unit = "relative"

    def track_energy_max_deviation(self, precision):
        return self._get("energy_max_deviation")

    track_energy_max_deviation.unit = "relative"
