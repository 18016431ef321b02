"""The memory a scene needs, and the refusal of one that does not fit.

Before anything is allocated, the memory the scene needs (:func:`scene_memory_bytes`, see
``sim_tasks.model.footprint``) is compared with the memory available and with a limit the
user sets (``memory_limit_bytes=``, else the environment variable ``HETSIM_MAX_MEMORY``,
e.g. ``2G``); a scene over it is refused with a :class:`SceneError` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from taskgraph.schema import Reader, show

from ...errors import OptionError, SceneError
from ..footprint import SceneSize, default_workers, exact, footprint, human, memory_limit
from .fields import BOX, MAX_LATTICE_PACKING, SCENE, SMALL
from .layout import lattice_shape
from .types import Scene

#: Most cells of ``2 * small.radius`` over the box (cell indices stay far from int32's end).
MAX_CELLS = 2**28


def table(r: Reader, data: dict[str, Any], key: str) -> dict[str, Any]:
    """The required table ``[key]`` of a scene file."""
    value = data.get(key)
    if not isinstance(value, dict):
        raise SceneError(f"{r.where}: missing table [{key}]")
    return value


def scene_size(scene: Scene) -> SceneSize:
    """The sizes of a loaded scene, for the memory estimate (nothing left to load)."""
    return SceneSize(
        scene.n_small,
        scene.n_large,
        (scene.box_size[0], scene.box_size[1]),
        scene.small_radius,
        4 if scene.precision == "float32" else 8,
    )


def scene_memory_bytes(
    scene_or_spec: Scene | dict[str, Any], cpu_workers: int | None = None
) -> dict[str, int]:
    """Bytes a scene needs to load and to simulate with ``cpu_workers`` workers (default:
    cores - 1, at least 1), by part; ``total`` is the peak. ``scene_or_spec`` is a
    :class:`Scene` (nothing left to load: no ``lattice`` or ``file`` part) or a parsed
    scene file (read only as far as the sizes, so nothing is allocated). The parts are
    described in ``sim_tasks.model.footprint``.

    Raises:
        SceneError: a field the sizes depend on is invalid.
    """
    check_workers(cpu_workers)
    if isinstance(scene_or_spec, Scene):
        s = scene_or_spec
        refuse_box_sizes(f"scene {s.name!r}", s.box_size, s.small_radius)
        size = scene_size(s)
    elif isinstance(scene_or_spec, dict):
        reader = Reader("scene file '<dict>'", SceneError)
        size = spec_size(reader, scene_or_spec, (0, 0))
    else:
        raise SceneError(f"expected a Scene or a scene dict, got {type(scene_or_spec).__name__}")
    return footprint(size, cpu_workers)


def check_workers(cpu_workers: Any) -> None:
    if cpu_workers is not None and (
        isinstance(cpu_workers, bool) or not isinstance(cpu_workers, int) or cpu_workers < 1
    ):
        raise OptionError(f"cpu_workers must be a positive integer, got {cpu_workers!r}")


def refuse_box_sizes(where: str, box_size: tuple[float, float], radius: float) -> None:
    """Refuse a small disc wider than the box, or more than MAX_CELLS cells of a diameter
    over it; computed without overflow, so the sizes derived from them stay finite."""
    if radius > min(box_size) / 2:
        raise SceneError(
            f"{where}: small.radius = {radius:g} is more than half the box "
            f"{box_size[0]:g} x {box_size[1]:g} m"
        )
    cell = 2.0 * radius
    across, up = (side / cell for side in box_size)
    if (
        not (across <= MAX_CELLS and up <= MAX_CELLS)
        or math.ceil(across) * math.ceil(up) > MAX_CELLS
    ):
        raise SceneError(
            f"{where}: box {tuple(box_size)} over cells of 2 small.radius = {cell:g} m gives "
            f"more than 2^28 cells"
        )


def small_large_precision(
    r: Reader, data: dict[str, Any]
) -> tuple[dict[str, Any], float, dict[str, Any], str]:
    """The ``[small]`` table and its radius (m), the ``[large]`` table and the precision,
    as both readers of a scene file (full, and sizes only) need them first."""
    small = table(r, data, "small")
    radius = r.get(SMALL, small, "radius", "small")
    large = data.get("large", {})
    if not isinstance(large, dict):
        raise SceneError(f"{r.where}: [large] must be a table, got {large!r}")
    precision = r.get(SCENE, data, "precision")
    return small, radius, large, precision


def spec_size(r: Reader, data: dict[str, Any], text_size: tuple[int, int]) -> SceneSize:
    """The sizes of a parsed scene file, read without building anything; ``text_size``:
    the file's bytes and its longest number-like token (0, 0 for a dict)."""
    box = table(r, data, "box")
    width = r.get(BOX, box, "width", "box")
    height = r.get(BOX, box, "height", "box")
    small, radius, large, precision = small_large_precision(r, data)
    refuse_box_sizes(r.where, (width, height), radius)  # and so keep the sizes finite
    # Fields of the wrong type count as 0 here; the full reading names them.
    sites = 0
    if isinstance(small.get("positions"), list):
        n_small = len(small["positions"])
    else:
        n_small = _count(small.get("count"))
        packing = small.get("packing", 0.5)
        if _number(packing) and 0 < packing <= MAX_LATTICE_PACKING:
            nx, ny, _, _ = lattice_shape(width, height, radius, packing)
            sites = nx * ny
    if "count" in large:
        n_large = _count(large["count"])
    else:
        n_large = len(large["radii"]) if isinstance(large.get("radii"), list) else 0
    real = 4 if precision == "float32" else 8
    return SceneSize(n_small, n_large, (width, height), radius, real, sites, *text_size)


def _count(value: Any) -> int:
    return value if isinstance(value, int) and not isinstance(value, bool) and value > 0 else 0


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_memory(
    scene: Scene, cpu_workers: int | None = None, memory_limit_bytes: int | None = None
) -> dict[str, int]:
    """Refuse a loaded scene that needs more memory, with ``cpu_workers`` workers, than the
    limit (see :func:`~sim_tasks.model.scene.load_scene`); for a run whose workers are
    chosen after loading. Returns :func:`scene_memory_bytes` of the scene.

    Raises:
        SceneError: naming the costliest part, the bytes needed and the bytes allowed.
    """
    estimate = scene_memory_bytes(scene, cpu_workers)
    size = scene_size(scene)
    labels = (f"the {scene.n_small:,} small discs", f"the {scene.n_large:,} large discs")
    where = f"scene {scene.name!r}"
    refuse_over_memory(where, size, labels, cpu_workers, memory_limit(memory_limit_bytes))
    return estimate


def field_labels(data: dict[str, Any], size: SceneSize) -> tuple[str, str]:
    """How a refusal names the small and the large discs of a scene file."""
    small, large = data["small"], data.get("large", {})
    return (
        f"small.positions ({size.n_small:,} discs)"
        if "positions" in small
        else f"small.count = {show(size.n_small)}",
        f"large.count = {show(size.n_large)}"
        if "count" in large
        else f"large.radii ({size.n_large:,} discs)",
    )


def refuse_over_memory(
    where: str,
    size: SceneSize,
    labels: tuple[str, str],
    cpu_workers: int | None,
    limit: tuple[int | None, str],
) -> None:
    """A SceneError naming the part that costs the most (``labels``: the small and the
    large discs), when the scene needs more than the limit."""
    check_workers(cpu_workers)
    limit_bytes, limit_source = limit
    total = footprint(size, cpu_workers)["total"]
    if limit_bytes is None or total <= limit_bytes:
        return
    w, h = size.box_size
    # Blame the field whose removal saves the most.
    without = {
        labels[0]: replace(size, n_small=0, lattice_sites=0),
        labels[1]: replace(size, n_large=0),
        (
            f"box.width x box.height = {w:g} x {h:g} m over grid cells of 2 small.radius "
            f"= {size.cell:.4g} m ({size.n_cells:,} cells)"
        ): replace(size, box_size=(size.cell, size.cell)),
        f"the scene file ({size.text_bytes:,} bytes)": replace(size, text_bytes=0, longest_token=0),
    }
    blamed = min(without, key=lambda label: footprint(without[label], cpu_workers)["total"])
    workers = cpu_workers if cpu_workers is not None else default_workers()
    plural = "s" if workers != 1 else ""
    raise SceneError(
        f"{where}: {blamed}: needs {human(total)} of memory ({exact(total)} with {workers} "
        f"CPU worker{plural}), more than the {human(limit_bytes)} ({exact(limit_bytes)}) "
        f"{limit_source}"
    )
