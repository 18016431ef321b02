"""Small scenes built in code for the simulation tests (the gas is the bench's:
``sim_tasks.bench.scenes.gas_scene``)."""

from sim_tasks.bench.scenes import gas_scene
from sim_tasks.model.scene import scene_from_dict

__all__ = ["dense_scene", "gas_scene", "large_only_scene"]


def dense_scene(precision="float32", sort=True):
    """250 small and 4 large discs packed tight and moving fast, under gravity."""
    return scene_from_dict(
        {
            "name": "dense",
            "gravity": [0.0, -9.81],
            "box": {"width": 0.04, "height": 0.04, "origin": [0.0, 0.0]},
            "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0},
            "small": {
                "radius": 0.001,
                "count": 250,
                "packing": 0.7,
                "jitter": 0.3,
                "speed": 0.3,
                "seed": 5,
            },
            "large": {"count": 4, "radius_min": 0.003, "radius_max": 0.005, "seed": 6},
            "precision": precision,
            "sort": {"enabled": sort, "block": 32},
        }
    )


def large_only_scene():
    """Two large discs at rest in a 10 cm box and no small discs: a step of CPU tasks alone
    (guard, large-large collision, integration)."""
    return scene_from_dict(
        {
            "name": "large-only",
            "gravity": [0.0, -9.81],
            "box": {"width": 0.1, "height": 0.1},
            "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0},
            "small": {"radius": 0.001, "count": 0},
            "large": {
                "radii": [0.004, 0.006],
                "positions": [[0.03, 0.03], [0.07, 0.05]],
                "velocities": [[0.0, 0.0], [0.0, 0.0]],
            },
        }
    )
