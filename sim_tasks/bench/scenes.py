"""The scenes the suite builds besides the presets: the small-disc scenes of the scaling
section, the gas (elastic in the accuracy section; the simulation tests use it too) and
the scaled paper scene of the replay section. Lengths in m, speeds in m/s."""

from __future__ import annotations

import math


def scaling_scene(count: int, radius: float = 0.001):
    """A small-disc-only scene of ``count`` discs: the paper scene without its large discs,
    its 0.8 x 0.7 m box scaled by sqrt(count / 50,000) (so 50,000 discs fill the paper's
    box as far as they do there), packing 0.5, gravity, e = 0.5, the paper's Z-order sort."""
    from sim_tasks.model.scene import scene_from_dict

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


def gas_scene(
    precision: str = "float32",
    n_side: int = 20,
    speed: float = 0.5,
    seed: int = 5,
    shear: float = 0.01,
    large: bool = True,
    restitution: float = 0.7,
    sort: bool = True,
    name: str = "gas",
):
    """A gas: ``n_side^2`` small discs (1 mm) in a jittered square in the middle of a
    0.2 m box, random velocities (m/s, normal with ``speed`` deviation, drawn from
    ``seed``), no gravity, and (``large``) two large discs aimed at it; nothing reaches a
    wall within 1,000 steps. Material: k = 1000 N/m, ``restitution``, ``shear`` (N s/m),
    density 1 kg/m^2."""
    import numpy as np

    from sim_tasks.model.scene import scene_from_dict

    rng = np.random.default_rng(seed)
    spacing = 0.0022
    sites = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side)), -1).reshape(-1, 2)
    grid = sites * spacing
    pos = 0.1 - grid.mean(0) + grid + rng.uniform(-1e-4, 1e-4, grid.shape)
    vel = rng.normal(0.0, speed, grid.shape)
    data: dict = {
        "name": name,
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


def elastic_gas_scene(side: int = 20, precision: str = "float32", speed: float = 0.5):
    """The :func:`gas_scene` of ``side^2`` small discs and the two large ones, elastic:
    e = 1, no shear, no gravity; nothing reaches a wall within 5,000 steps."""
    return gas_scene(
        precision,
        side,
        speed,
        shear=0.0,
        restitution=1.0,
        name=f"elastic-gas-{side * side}",
    )


def replay_scene(n_small: int = 20_000, n_large: int = 200):
    """The paper scene scaled to ``n_small`` small and ``n_large`` large discs: the same
    disc sizes, packing, material and sort in a box of ``n_small / 50,000`` of the area.
    On much smaller scenes the step is mostly the scheduler's own overhead, which the
    replay predicts less well (docs/replay.md gives the figures)."""
    from sim_tasks.model.scene import scene_from_dict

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
