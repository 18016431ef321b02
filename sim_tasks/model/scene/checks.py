"""The initial state of a loaded scene: finite, inside the box, no deep overlaps."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...errors import SceneError
from .memory import refuse_box_sizes
from .types import Scene


def validate_state(scene: Scene) -> None:
    """Check the initial state: finite, inside the box; name the first bad disc."""
    where = f"scene {scene.name!r}"
    ox, oy = scene.box_origin
    w, h = scene.box_size
    for label, pos, vel, radii in (
        ("small", scene.small_pos, scene.small_vel, np.full(scene.n_small, scene.small_radius)),
        ("large", scene.large_pos, scene.large_vel, scene.large_radii),
    ):
        for what, arr in (("positions", pos), ("velocities", vel)):
            bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
            if bad.size:
                i = int(bad[0])
                raise SceneError(f"{where}: {label}.{what}[{i}] is not finite: {arr[i].tolist()}")
        rel = pos - (ox, oy)
        # A centre past a wall is outside; a disc touching a wall is an overlap, which
        # the initial-overlap check judges with its tolerance.
        outside = np.flatnonzero(
            (rel[:, 0] < 0)
            | (rel[:, 0] > w)
            | (rel[:, 1] < 0)
            | (rel[:, 1] > h)
            | (radii > min(w, h) / 2)
        )
        if outside.size:
            i = int(outside[0])
            raise SceneError(
                f"{where}: {label}.positions[{i}] = {pos[i].tolist()} puts the disc "
                f"(radius {radii[i]:g}) outside the box {scene.box_origin} + {scene.box_size}"
            )
    if scene.n_large and (scene.large_radii < scene.small_radius).any():
        i = int(np.flatnonzero(scene.large_radii < scene.small_radius)[0])
        raise SceneError(
            f"{where}: large.radii[{i}] = {scene.large_radii[i]:g} is smaller than "
            f"small.radius = {scene.small_radius:g}"
        )
    refuse_box_sizes(where, scene.box_size, scene.small_radius)
    if not scene.checks.allow_overlap:
        _refuse_initial_overlap(scene, where)


def _refuse_initial_overlap(scene: Scene, where: str) -> None:
    """Overlapping discs store k delta^2 / 2 and fly apart at delta sqrt(k / m*): refuse
    them, naming the deepest pair, unless the scene allows it."""
    from kernels.metrics import LARGE, WALL, deepest_contact

    from ..metrics import contact_arguments  # metrics imports the scene

    search: Any = deepest_contact  # a numba dispatcher: its stub takes no *args
    overlap, kind_a, a, kind_b, b = search(
        *contact_arguments(scene, scene.small_pos, scene.large_pos)
    )
    ratio = overlap / scene.small_radius
    if ratio <= scene.checks.initial_overlap:
        return
    names = {0: "small", LARGE: "large"}
    first = f"{names[kind_a]}.positions[{a}]"
    second = (
        f"the {['left', 'right', 'bottom', 'top'][b]} wall"
        if kind_b == WALL
        else f"{names[kind_b]}.positions[{b}]"
    )
    raise SceneError(
        f"{where}: {first} and {second} overlap by {ratio:.3g} small radii at the start "
        f"(more than checks.initial_overlap = {scene.checks.initial_overlap:g}); the stored "
        "spring energy would throw them apart. Move them, or set checks.allow_overlap = true"
    )
