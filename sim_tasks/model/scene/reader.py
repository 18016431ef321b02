"""Reading a scene: a preset by name or a TOML file, checked field by field against
``fields.py`` into a :class:`~sim_tasks.model.scene.Scene`.

A scene file::

    name = "binary"
    [box]                       # the walls
    width = 0.02                # m
    height = 0.01
    origin = [0.0, 0.0]         # lower-left corner, m
    [material]
    stiffness = 1000.0          # N/m, normal spring
    restitution = 0.5           # (0, 1]
    density = 1.0               # kg/m^2
    shear = 0.0                 # N s/m; 0 leaves the shear term out of the kernels
    [small]
    radius = 0.001              # m, every small disc
    positions = [[0.008, 0.005], [0.012, 0.005]]
    velocities = [[0.1, 0.0], [-0.1, 0.0]]
    [large]                     # optional
    radii = [0.004]
    positions = [[0.01, 0.008]]
    [time]
    dt = 2.5e-6                 # s; default: the small-small contact time / 50

Instead of explicit positions, ``[small]`` may give ``count`` and ``layout = "lattice"``
(a jittered square lattice at ``packing`` area fraction, filled row by row from the
bottom, around the large discs), and ``[large]`` may give ``count``, ``radius_min`` and
``radius_max`` (radii uniform in that range, placed at random without overlap in the
lower ``fill_height`` fraction of the box), with ``seed`` for the generator. Nothing is
allocated before the scene is known to fit in memory (``memory.py``).
"""

from __future__ import annotations

import math
import stat
import sys
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from taskgraph.schema import Reader

from ...errors import SceneError
from ..footprint import SceneSize, footprint, human, longest_token, memory_limit
from .checks import validate_state
from .fields import ACCURACY, BOX, CHECKS, MATERIAL, SCENE, SORT, TIME
from .layout import large_discs, refuse_lattice_overflow, small_discs
from .memory import (
    field_labels,
    refuse_box_sizes,
    refuse_over_memory,
    small_large_precision,
    spec_size,
    table,
)
from .types import CheckOptions, Material, Scene, SortOptions, TimeOptions

SCENE_DIR = Path(__file__).resolve().parent.parent / "scenes"


def preset_names() -> list[str]:
    """The preset scenes' names (the files in ``sim_tasks/model/scenes/``)."""
    return sorted(p.stem for p in SCENE_DIR.glob("*.toml"))


def load_scene(
    name_or_path: str | Path,
    *,
    memory_limit_bytes: int | None = None,
    cpu_workers: int | None = None,
) -> Scene:
    """A preset by name (``paper``, ``binary``, ``wall``, ``pile``, ...) or a TOML file.

    memory_limit_bytes: refuse a scene needing more (default: ``HETSIM_MAX_MEMORY``, if
    set); a scene is always refused past the memory available. cpu_workers: the worker
    threads it will run with, for the estimate (default: cores - 1, at least 1).

    Raises:
        SceneError: one line naming the file, or the field and its value.
    """
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        candidate = SCENE_DIR / f"{name_or_path}.toml"
        if not candidate.exists():
            raise SceneError(
                f"no scene {str(name_or_path)!r}: not a file, and not a preset "
                f"({', '.join(preset_names())})"
            )
        path = candidate
    limit = memory_limit(memory_limit_bytes)
    text, text_size = _read_scene_text(path, limit)
    try:
        data = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer of over 4300 digits
        raise SceneError(f"scene file {str(path)!r} is not valid TOML: {exc}") from None
    except RecursionError:
        raise SceneError(f"scene file {str(path)!r} nests arrays or tables too deeply") from None
    return _build_scene(data, str(path), limit, cpu_workers, text_size)


def _read_scene_text(path: Path, limit: tuple[int | None, str]) -> tuple[str, tuple[int, int]]:
    """The file's text, UTF-8, and its size and longest number-like token in bytes; a
    SceneError naming the file and what is wrong with it."""
    where = f"scene file {str(path)!r}"
    try:
        info = path.stat()
    except FileNotFoundError:
        raise SceneError(f"{where} does not exist") from None
    except OSError as exc:
        raise SceneError(f"{where} cannot be read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(info.st_mode):
        raise SceneError(f"{where} is a directory, not a scene file")
    if not stat.S_ISREG(info.st_mode):
        raise SceneError(f"{where} is not a regular file")
    size = SceneSize(0, 0, (1.0, 1.0), 1.0, 8, text_bytes=info.st_size)
    needed = footprint(size, 1)["file"]
    limit_bytes, limit_source = limit
    if limit_bytes is not None and needed > limit_bytes:
        raise SceneError(
            f"{where} is {info.st_size:,} bytes; reading it needs about {human(needed)} "
            f"({needed:,} bytes), more than the {human(limit_bytes)} ({limit_bytes:,} bytes) "
            f"{limit_source}"
        )
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{where} cannot be read: {exc.strerror or exc}") from None
    try:
        return raw.decode("utf-8"), (len(raw), longest_token(raw))
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise SceneError(
            f"{where} is not UTF-8 text: byte 0x{raw[exc.start]:02x} at offset {exc.start} "
            f"(line {line}, column {column})"
        ) from None


def scene_from_dict(
    data: dict[str, Any],
    source: str = "<dict>",
    *,
    memory_limit_bytes: int | None = None,
    cpu_workers: int | None = None,
) -> Scene:
    """Validate a parsed scene file into a :class:`Scene`; see the module docstring and
    :func:`load_scene` for the keywords."""
    if not isinstance(data, dict):
        raise SceneError(f"a scene must be a table of fields, got {type(data).__name__}")
    return _build_scene(data, source, memory_limit(memory_limit_bytes), cpu_workers, (0, 0))


def _build_scene(
    data: dict[str, Any],
    source: str,
    limit: tuple[int | None, str],
    cpu_workers: int | None,
    text_size: tuple[int, int],
) -> Scene:
    r = Reader(f"scene file {source!r}", SceneError)
    name = r.field(SCENE["name"], data.get("name", Path(source).stem))
    r.where = f"scene {name!r}"
    r.no_unknown(SCENE, data, "")
    box = r.table(BOX, table(r, data, "box"), "box")
    width, height, origin = box["width"], box["height"], box["origin"]
    if not all(math.isfinite(o + side) for o, side in zip(origin, (width, height), strict=True)):
        raise SceneError(f"{r.where}: box.origin {origin} + the box size passes float64's range")
    gravity = r.get(SCENE, data, "gravity")
    material = Material(**r.table(MATERIAL, table(r, data, "material"), "material"))
    small, radius, large, precision = small_large_precision(r, data)
    # Nothing is allocated before the scene is known to fit.
    refuse_box_sizes(r.where, (width, height), radius)
    refuse_lattice_overflow(r, small, (width, height), radius)
    size = spec_size(r, data, text_size)
    refuse_over_memory(r.where, size, field_labels(data, size), cpu_workers, limit)
    # Positions are relative to the box origin from here until the Scene is built.
    large_radii, large_pos, large_vel = large_discs(r, large, width, height, origin)
    small_pos, small_vel = small_discs(
        r, small, radius, width, height, large_radii, large_pos, origin
    )
    time_t = r.table(TIME, data.get("time", {}), "time")
    dt = time_t.pop("dt")
    checks = CheckOptions(**r.table(CHECKS, data.get("checks", {}), "checks"))
    acc_t = data.get("accuracy", {})
    acc = r.table(ACCURACY, acc_t, "accuracy")
    accuracy = {k: acc[k] for k in acc_t if k != "sweep"}  # in the file's order
    sort = SortOptions(**r.table(SORT, data.get("sort", {}), "sort"))
    scene = Scene(
        name=name,
        box_size=(width, height),
        box_origin=(origin[0], origin[1]),
        gravity=(gravity[0], gravity[1]),
        material=material,
        small_radius=radius,
        small_pos=small_pos + np.asarray(origin),
        small_vel=small_vel,
        large_radii=large_radii,
        large_pos=large_pos + np.asarray(origin),
        large_vel=large_vel,
        dt=dt,
        sort=sort,
        precision=precision,
        source=source,
        time=TimeOptions(**time_t),
        checks=checks,
        accuracy=accuracy,
        accuracy_sweep=acc["sweep"],
    )
    validate_state(scene)
    return scene
