"""Small scenes built in code for the simulation tests."""

import numpy as np

from sim_tasks.model.scene import scene_from_dict


def gas_scene(
    precision="float32",
    n_side=20,
    speed=0.5,
    seed=5,
    shear=0.01,
    large=True,
    restitution=0.7,
    sort=True,
):
    """A square of small discs in the middle of a big box, no gravity, random velocities,
    with two large discs aimed at it: nothing reaches a wall within 1,000 steps."""
    rng = np.random.default_rng(seed)
    spacing = 0.0022
    grid = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side)), -1).reshape(-1, 2)
    grid = grid * spacing
    pos = 0.1 - grid.mean(0) + grid + rng.uniform(-1e-4, 1e-4, grid.shape)
    vel = rng.normal(0, speed, grid.shape)
    data = {
        "name": "gas",
        "gravity": [0.0, 0.0],
        "box": {"width": 0.2, "height": 0.2},
        "precision": precision,
        "material": {
            "stiffness": 1000.0,
            "restitution": restitution,
            "density": 1.0,
            "shear": shear,
        },
        "small": {"radius": 0.001, "positions": pos.tolist(), "velocities": vel.tolist()},
        "sort": {"enabled": sort, "block": 64},
    }
    if large:
        half = spacing * (n_side - 1) / 2 + 0.001
        data["large"] = {
            "radii": [0.004, 0.006],
            "positions": [[0.1, 0.1 + half + 0.0045], [0.1 - half - 0.0065, 0.1]],
            "velocities": [[0.0, -0.5], [0.6, 0.0]],
        }
    return scene_from_dict(data)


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
