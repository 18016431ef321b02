"""Scenes: what is simulated, read from TOML and validated.

Units are SI in 2D: lengths in m, masses in kg, a disc of radius r and areal density rho
has mass ``rho * pi * r**2``; stiffness in N/m, shear (viscous tangential damping) in
N s/m, time in s. Positions in a scene are absolute; the simulation stores them relative
to the box origin so that float32 keeps its precision far from the origin.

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
lower ``fill_height`` fraction of the box), with ``seed`` for the generator.

Before anything is allocated, the memory the scene needs (:func:`scene_memory_bytes`, see
``sim_tasks.model.footprint``) is compared with the memory available and with a limit the user
sets (``memory_limit_bytes=``, else the environment variable ``HETSIM_MAX_MEMORY``, e.g.
``2G``); a scene over it is refused with a :class:`SceneError` naming the field.
"""

from __future__ import annotations

import math
import stat
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from ..errors import OptionError, SceneError
from .footprint import (
    LATTICE_CHUNK,
    SceneSize,
    default_workers,
    exact,
    footprint,
    human,
    longest_token,
    memory_limit,
)

SCENE_DIR = Path(__file__).resolve().parent / "scenes"
#: Most cells of ``2 * small.radius`` over the box (cell indices stay far from int32's end).
MAX_CELLS = 2**28
#: Densest packing a square lattice of discs allows (pi / 4, rounded down).
MAX_LATTICE_PACKING = 0.78
#: Densest packing of equal discs in the plane: no placement can cover more of an area.
MAX_DISC_PACKING = math.pi / (2 * math.sqrt(3))


@dataclass(frozen=True)
class Material:
    stiffness: float  #: N/m
    restitution: float  #: 1
    density: float  #: kg/m^2
    shear: float = 0.0  #: N s/m

    @property
    def damping_ratio(self) -> float:
        """zeta of the restitution (``sim_tasks.model.contact.damping_ratio``)."""
        from .contact import damping_ratio  # contact imports this module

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


# -- loading ---------------------------------------------------------------------------
def preset_names() -> list[str]:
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
    r = _Reader(data, source)
    name = r.string("name", default=Path(source).stem)
    r.where = f"scene {name!r}"
    allowed = {
        "name",
        "box",
        "gravity",
        "material",
        "small",
        "large",
        "time",
        "sort",
        "precision",
        "checks",
        "accuracy",
    }
    r.no_unknown(data, allowed, "")
    box = r.table("box")
    r.no_unknown(box, {"width", "height", "origin"}, "box")
    width = r.positive("box.width", box.get("width"))
    height = r.positive("box.height", box.get("height"))
    origin = r.vector("box.origin", box.get("origin", [0.0, 0.0]))
    if not all(math.isfinite(o + side) for o, side in zip(origin, (width, height), strict=True)):
        raise SceneError(f"{r.where}: box.origin {origin} + the box size passes float64's range")
    gravity = r.vector("gravity", data.get("gravity", [0.0, -9.81]))
    mat = r.table("material")
    r.no_unknown(mat, {"stiffness", "restitution", "density", "shear"}, "material")
    restitution = r.number("material.restitution", mat.get("restitution"))
    if not 0.0 < restitution <= 1.0:
        raise SceneError(f"{r.where}: material.restitution must be in (0, 1], got {restitution}")
    material = Material(
        stiffness=r.positive("material.stiffness", mat.get("stiffness")),
        restitution=restitution,
        density=r.positive("material.density", mat.get("density")),
        shear=r.non_negative("material.shear", mat.get("shear", 0.0)),
    )
    small, radius, large, precision = _small_large_precision(r, data)
    # Nothing is allocated before the scene is known to fit.
    _refuse_box_sizes(r.where, (width, height), radius)
    _refuse_lattice_overflow(r, small, (width, height), radius)
    size = _spec_size(r, data, text_size)
    _refuse_over_memory(r.where, size, _field_labels(data, size), cpu_workers, limit)
    # Positions are relative to the box origin from here until the Scene is built.
    large_radii, large_pos, large_vel = _large_discs(r, large, width, height, origin)
    small_pos, small_vel = _small_discs(
        r, small, radius, width, height, large_radii, large_pos, origin
    )
    time_t = data.get("time", {})
    r.no_unknown(
        time_t, {"dt", "steps_per_contact", "safety", "travel_fraction", "allow_unsafe_dt"}, "time"
    )
    dt = time_t.get("dt")
    if dt is not None:
        dt = r.positive("time.dt", dt)
    defaults = TimeOptions()
    time_options = TimeOptions(
        steps_per_contact=r.positive(
            "time.steps_per_contact", time_t.get("steps_per_contact", defaults.steps_per_contact)
        ),
        safety=r.fraction("time.safety", time_t.get("safety", defaults.safety)),
        travel_fraction=r.fraction(
            "time.travel_fraction", time_t.get("travel_fraction", defaults.travel_fraction)
        ),
        allow_unsafe_dt=r.boolean("time.allow_unsafe_dt", time_t.get("allow_unsafe_dt", False)),
    )
    checks_t = data.get("checks", {})
    r.no_unknown(
        checks_t,
        {"allow_overlap", "initial_overlap", "guard", "max_overlap", "energy_tolerance"},
        "checks",
    )
    check_defaults = CheckOptions()
    checks = CheckOptions(
        allow_overlap=r.boolean("checks.allow_overlap", checks_t.get("allow_overlap", False)),
        initial_overlap=r.non_negative(
            "checks.initial_overlap",
            checks_t.get("initial_overlap", check_defaults.initial_overlap),
        ),
        guard=r.boolean("checks.guard", checks_t.get("guard", True)),
        max_overlap=r.positive(
            "checks.max_overlap", checks_t.get("max_overlap", check_defaults.max_overlap)
        ),
        energy_tolerance=r.positive(
            "checks.energy_tolerance",
            checks_t.get("energy_tolerance", check_defaults.energy_tolerance),
        ),
    )
    acc_t = data.get("accuracy", {})
    r.no_unknown(acc_t, set(ACCURACY_METRICS) | {"sweep"}, "accuracy")
    accuracy = {k: r.positive(f"accuracy.{k}", v) for k, v in acc_t.items() if k != "sweep"}
    sweep_file = acc_t.get("sweep")
    if sweep_file is not None and not isinstance(sweep_file, str):
        raise r.fail("accuracy.sweep", "a file name", sweep_file)
    sort_t = data.get("sort", {})
    r.no_unknown(sort_t, {"enabled", "phases_per_step", "block"}, "sort")
    enabled = sort_t.get("enabled", True)
    if not isinstance(enabled, bool):
        raise SceneError(f"{r.where}: sort.enabled must be true or false, got {enabled!r}")
    sort = SortOptions(
        enabled=enabled,
        phases_per_step=r.integer("sort.phases_per_step", sort_t.get("phases_per_step", 2), 0),
        block=r.integer("sort.block", sort_t.get("block", 512), 1),
    )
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
        time=time_options,
        checks=checks,
        accuracy=accuracy,
        accuracy_sweep=sweep_file,
    )
    validate_state(scene)
    return scene


# -- memory ----------------------------------------------------------------------------
def _scene_size(scene: Scene) -> SceneSize:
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
    _check_workers(cpu_workers)
    if isinstance(scene_or_spec, Scene):
        s = scene_or_spec
        _refuse_box_sizes(f"scene {s.name!r}", s.box_size, s.small_radius)
        size = _scene_size(s)
    elif isinstance(scene_or_spec, dict):
        size = _spec_size(_Reader(scene_or_spec, "<dict>"), scene_or_spec, (0, 0))
    else:
        raise SceneError(f"expected a Scene or a scene dict, got {type(scene_or_spec).__name__}")
    return footprint(size, cpu_workers)


def _check_workers(cpu_workers: Any) -> None:
    if cpu_workers is not None and (
        isinstance(cpu_workers, bool) or not isinstance(cpu_workers, int) or cpu_workers < 1
    ):
        raise OptionError(f"cpu_workers must be a positive integer, got {cpu_workers!r}")


def _refuse_box_sizes(where: str, box_size: tuple[float, float], radius: float) -> None:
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


def _small_large_precision(
    r: _Reader, data: dict[str, Any]
) -> tuple[dict[str, Any], float, dict[str, Any], str]:
    """The ``[small]`` table and its radius (m), the ``[large]`` table and the precision,
    as both readers of a scene file (full, and sizes only) need them first."""
    small = r.table("small")
    radius = r.positive("small.radius", small.get("radius"))
    large = data.get("large", {})
    if not isinstance(large, dict):
        raise SceneError(f"{r.where}: [large] must be a table, got {large!r}")
    precision = data.get("precision", "float32")
    if precision not in ("float32", "float64"):
        raise SceneError(f"{r.where}: precision must be 'float32' or 'float64', got {precision!r}")
    return small, radius, large, precision


def _spec_size(r: _Reader, data: dict[str, Any], text_size: tuple[int, int]) -> SceneSize:
    """The sizes of a parsed scene file, read without building anything; ``text_size``:
    the file's bytes and its longest number-like token (0, 0 for a dict)."""
    box = r.table("box")
    width = r.positive("box.width", box.get("width"))
    height = r.positive("box.height", box.get("height"))
    small, radius, large, precision = _small_large_precision(r, data)
    _refuse_box_sizes(r.where, (width, height), radius)  # and so keep the sizes finite
    # Fields of the wrong type count as 0 here; the full reading names them.
    sites = 0
    if isinstance(small.get("positions"), list):
        n_small = len(small["positions"])
    else:
        n_small = _count(small.get("count"))
        packing = small.get("packing", 0.5)
        if _number(packing) and 0 < packing <= MAX_LATTICE_PACKING:
            nx, ny, _, _ = _lattice_shape(width, height, radius, packing)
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
    limit (see :func:`load_scene`); for a run whose workers are chosen after loading.
    Returns :func:`scene_memory_bytes` of the scene.

    Raises:
        SceneError: naming the costliest part, the bytes needed and the bytes allowed.
    """
    estimate = scene_memory_bytes(scene, cpu_workers)
    size = _scene_size(scene)
    labels = (f"the {scene.n_small:,} small discs", f"the {scene.n_large:,} large discs")
    where = f"scene {scene.name!r}"
    _refuse_over_memory(where, size, labels, cpu_workers, memory_limit(memory_limit_bytes))
    return estimate


def _field_labels(data: dict[str, Any], size: SceneSize) -> tuple[str, str]:
    """How a refusal names the small and the large discs of a scene file."""
    small, large = data["small"], data.get("large", {})
    return (
        f"small.positions ({size.n_small:,} discs)"
        if "positions" in small
        else f"small.count = {_show(size.n_small)}",
        f"large.count = {_show(size.n_large)}"
        if "count" in large
        else f"large.radii ({size.n_large:,} discs)",
    )


def _refuse_over_memory(
    where: str,
    size: SceneSize,
    labels: tuple[str, str],
    cpu_workers: int | None,
    limit: tuple[int | None, str],
) -> None:
    """A SceneError naming the part that costs the most (``labels``: the small and the
    large discs), when the scene needs more than the limit."""
    _check_workers(cpu_workers)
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
    _refuse_box_sizes(where, scene.box_size, scene.small_radius)
    if not scene.checks.allow_overlap:
        _refuse_initial_overlap(scene, where)


def _refuse_initial_overlap(scene: Scene, where: str) -> None:
    """Overlapping discs store k delta^2 / 2 and fly apart at delta sqrt(k / m*): refuse
    them, naming the deepest pair, unless the scene allows it."""
    from kernels.metrics import LARGE, WALL, deepest_contact

    from .metrics import contact_arguments  # metrics imports this module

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


def _show(value: Any) -> str:
    """``repr(value)``, but an integer past 30 digits by its size (Python refuses to
    print more than 4300 digits)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        return f"{'-' if value < 0 else ''}~10^{int(abs(value).bit_length() * 0.30103)}"
    return repr(value)


class _Reader:
    """Typed field access with errors that name the field and the value."""

    def __init__(self, data: dict[str, Any], source: str):
        self.data = data
        self.where = f"scene file {source!r}"

    def fail(self, field_name: str, what: str, value: Any) -> SceneError:
        return SceneError(f"{self.where}: {field_name} must be {what}, got {_show(value)}")

    def table(self, key: str) -> dict[str, Any]:
        value = self.data.get(key)
        if not isinstance(value, dict):
            raise SceneError(f"{self.where}: missing table [{key}]")
        return value

    def no_unknown(self, table: dict[str, Any], allowed: set[str], prefix: str) -> None:
        if not isinstance(table, dict):
            raise SceneError(f"{self.where}: [{prefix}] must be a table, got {table!r}")
        unknown = sorted(set(table) - allowed)
        if unknown:
            label = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
            raise SceneError(
                f"{self.where}: unknown field {label!r} (expected one of {sorted(allowed)})"
            )

    def string(self, key: str, default: str) -> str:
        value = self.data.get(key, default)
        if not isinstance(value, str) or not value:
            raise self.fail(key, "a non-empty string", value)
        return value

    def number(self, name: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(name, "a number", value)
        try:
            x = float(value)
        except OverflowError:  # an integer past float64's range
            raise self.fail(name, "finite", value) from None
        if not math.isfinite(x):
            raise self.fail(name, "finite", value)
        return x

    def positive(self, name: str, value: Any) -> float:
        x = self.number(name, value)
        if x <= 0:
            raise self.fail(name, "a positive number", value)
        return x

    def non_negative(self, name: str, value: Any) -> float:
        x = self.number(name, value)
        if x < 0:
            raise self.fail(name, "a non-negative number", value)
        return x

    def fraction(self, name: str, value: Any) -> float:
        x = self.number(name, value)
        if not 0 < x <= 1:
            raise self.fail(name, "in (0, 1]", value)
        return x

    def boolean(self, name: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise self.fail(name, "true or false", value)
        return value

    def integer(self, name: str, value: Any, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise self.fail(name, f"an integer >= {minimum}", value)
        return value

    def vector(self, name: str, value: Any) -> list[float]:
        if not isinstance(value, list) or len(value) != 2:
            raise self.fail(name, "a pair [x, y]", value)
        return [self.number(f"{name}[{i}]", v) for i, v in enumerate(value)]

    def points(self, name: str, value: Any, count: int | None = None) -> np.ndarray:
        if not isinstance(value, list) or not all(
            isinstance(p, list) and len(p) == 2 for p in value
        ):
            raise self.fail(name, "a list of pairs [[x, y], ...]", value)
        if count is not None and len(value) != count:
            raise SceneError(f"{self.where}: {name} has {len(value)} entries, expected {count}")
        for i, p in enumerate(value):
            for j, v in enumerate(p):
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise self.fail(f"{name}[{i}][{j}]", "a number", v)
                if isinstance(v, int) and not -(2**1023) < v < 2**1023:
                    raise self.fail(f"{name}[{i}][{j}]", "finite", v)
        return np.asarray(value, dtype=np.float64).reshape(-1, 2)


def _large_discs(r: _Reader, large: dict[str, Any], width: float, height: float, origin):
    r.no_unknown(
        large,
        {
            "radii",
            "positions",
            "velocities",
            "count",
            "radius_min",
            "radius_max",
            "seed",
            "fill_height",
        },
        "large",
    )
    if not large:
        empty = np.zeros((0, 2))
        return np.zeros(0), empty, empty.copy()
    if "count" in large:
        count = r.integer("large.count", large["count"], 0)
        rmin = r.positive("large.radius_min", large.get("radius_min"))
        rmax = r.positive("large.radius_max", large.get("radius_max"))
        if rmax < rmin:
            raise SceneError(f"{r.where}: large.radius_max ({rmax}) < large.radius_min ({rmin})")
        fill = r.positive("large.fill_height", large.get("fill_height", 1.0))
        fill_height = height * min(fill, 1.0)
        if rmin > min(width, height) / 2:
            raise SceneError(
                f"{r.where}: large.radius_min = {rmin:g} does not fit the box "
                f"{width:g} x {height:g} m"
            )
        if count * math.pi * rmin * rmin > MAX_DISC_PACKING * width * fill_height:
            raise SceneError(
                f"{r.where}: large.count = {_show(count)} discs of at least large.radius_min = "
                f"{rmin:g} m cover more than the densest packing of the {width:g} x "
                f"{fill_height:g} m they are placed in; lower large.count or the radii"
            )
        rng = np.random.default_rng(r.integer("large.seed", large.get("seed", 1), 0))
        radii = rng.uniform(rmin, rmax, count)
        if count and radii.max() > min(width, height) / 2:
            i = int(np.argmax(radii))
            raise SceneError(
                f"{r.where}: large disc {i} has radius {radii[i]:g} m (large.radius_max = "
                f"{rmax:g}), too large for the box {width:g} x {height:g} m"
            )
        pos = _place_without_overlap(r, radii, width, fill_height, rng)
        return radii, pos, np.zeros_like(pos)
    radii_list = large.get("radii")
    if not isinstance(radii_list, list):
        raise r.fail("large.radii", "a list of radii", radii_list)
    radii = np.array([r.positive(f"large.radii[{i}]", v) for i, v in enumerate(radii_list)])
    pos = r.points("large.positions", large.get("positions"), len(radii)) - np.asarray(origin)
    vel = (
        r.points("large.velocities", large["velocities"], len(radii))
        if "velocities" in large
        else np.zeros_like(pos)
    )
    return radii, pos, vel


def _place_without_overlap(r, radii, width, height, rng, tries=20000):
    """Largest first, uniform at random, rejecting overlaps (gap of 1% of the radii)."""
    order = np.argsort(-radii, kind="stable")
    placed = np.zeros((len(radii), 2))
    done: list[int] = []
    for i in order:
        rad = radii[i]
        for _ in range(tries):
            p = rng.uniform([rad, rad], [width - rad, height - rad])
            if not done:
                break
            d = np.hypot(*(placed[done] - p).T)
            if (d > 1.01 * (radii[done] + rad)).all():
                break
        else:
            raise SceneError(
                f"{r.where}: could not place {len(radii)} large discs without overlap in "
                f"{width:g} x {height:g} m; lower large.count or the radii"
            )
        placed[i] = p
        done.append(int(i))
    return placed


def _small_discs(r, small, radius, width, height, large_radii, large_pos, origin):
    r.no_unknown(
        small,
        {
            "radius",
            "positions",
            "velocities",
            "count",
            "layout",
            "packing",
            "seed",
            "jitter",
            "speed",
        },
        "small",
    )
    if "positions" in small:
        pos = r.points("small.positions", small["positions"]) - np.asarray(origin)
        vel = (
            r.points("small.velocities", small["velocities"], len(pos))
            if "velocities" in small
            else np.zeros_like(pos)
        )
        return pos, vel
    count = r.integer("small.count", small.get("count"), 0)
    layout = small.get("layout", "lattice")
    if layout != "lattice":
        raise r.fail("small.layout", "'lattice'", layout)
    packing = _lattice_packing(r, small)
    jitter = r.non_negative("small.jitter", small.get("jitter", 0.1))
    if jitter > 0.5:
        raise r.fail("small.jitter", "at most 0.5 (more can make neighbours overlap)", jitter)
    rng = np.random.default_rng(r.integer("small.seed", small.get("seed", 2), 0))
    pos = _lattice(r, count, packing, jitter, rng, radius, width, height, large_radii, large_pos)
    speed = r.non_negative("small.speed", small.get("speed", 0.0))
    angle = rng.uniform(0, 2 * math.pi, count)
    vel = speed * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return pos, vel


def _lattice_packing(r: _Reader, small: dict[str, Any]) -> float:
    packing = r.positive("small.packing", small.get("packing", 0.5))
    if packing > MAX_LATTICE_PACKING:
        raise r.fail(
            "small.packing", f"at most {MAX_LATTICE_PACKING} for a square lattice", packing
        )
    return packing


def _lattice_shape(
    width: float, height: float, radius: float, packing: float
) -> tuple[int, int, float, float]:
    """``(nx, ny, spacing, gap)`` of the square lattice at ``packing`` in the box: sites
    across and up, their spacing and the gap between neighbours (m)."""
    spacing = radius * math.sqrt(math.pi / packing)
    gap = spacing - 2 * radius
    nx = max(0, int((width - 2 * radius) // spacing) + 1)
    ny = max(0, int((height - 2 * radius) // spacing) + 1)
    return nx, ny, spacing, gap


def _refuse_lattice_overflow(r: _Reader, small: dict[str, Any], size: tuple[float, float], radius):
    """``small.count`` past the lattice's sites cannot fit, whatever the large discs."""
    if "positions" in small or not isinstance(small.get("count"), int):
        return
    count = r.integer("small.count", small["count"], 0)
    nx, ny, _, _ = _lattice_shape(*size, radius, _lattice_packing(r, small))
    if count > nx * ny:
        raise SceneError(
            f"{r.where}: small.count = {_show(count)} discs do not fit the box at packing "
            f"{small.get('packing', 0.5)} (a lattice of {nx} x {ny} = {nx * ny} sites)"
        )


def _lattice(r, count, packing, jitter, rng, radius, width, height, large_radii, large_pos):
    """The first ``count`` free sites of the jittered lattice, row by row from the bottom:
    ``(count, 2)`` positions in m relative to the box origin.

    The sites are made LATTICE_CHUNK at a time until ``count`` are free, so memory follows
    the discs placed, not the box. The generator is then advanced past the jitter of the
    sites never made: the draws, and so every position and velocity, are those of jittering
    the whole lattice at once.
    """
    nx, ny, spacing, gap = _lattice_shape(width, height, radius, packing)
    total = nx * ny
    clearance = large_radii + radius * 1.01
    # Rows whose unjittered height is farther than this from a large disc's centre keep
    # all their sites: the jitter moves a site by at most jitter * gap, and the extra
    # spacing covers rounding.
    reach = clearance + jitter * gap + spacing
    base = radius + gap / 2
    row_lo = np.ceil((large_pos[:, 1] - reach - base) / spacing)
    row_hi = np.floor((large_pos[:, 1] + reach - base) / spacing)
    found: list[np.ndarray] = []
    n_found = start = 0
    while n_found < count and start < total:
        stop = min(total, start + LATTICE_CHUNK)
        row, col = np.divmod(np.arange(start, stop), nx)
        sites = np.stack([col, row], axis=1) * spacing + radius + gap / 2
        sites += rng.uniform(-jitter, jitter, sites.shape) * gap
        keep = (sites[:, 0] <= width - radius) & (sites[:, 1] <= height - radius)
        keep &= (sites >= radius).all(axis=1)
        # Each large disc is tested against the sites of the rows it can reach only.
        first = np.clip(row_lo, start // nx, (stop - 1) // nx + 1).astype(np.int64) * nx
        last = np.clip(row_hi + 1, start // nx, (stop - 1) // nx + 1).astype(np.int64) * nx
        lo, hi = np.maximum(first, start) - start, np.minimum(last, stop) - start
        for b in np.flatnonzero(lo < hi):
            a, z = lo[b], hi[b]
            keep[a:z] &= np.hypot(*(sites[a:z] - large_pos[b]).T) > clearance[b]
        found.append(sites[keep])
        n_found += len(found[-1])
        start = stop
    # One 64-bit draw per double: skip the jitter of the sites not made.
    rng.bit_generator.advance(2 * (total - start))
    if n_found < count:
        raise SceneError(
            f"{r.where}: small.count = {_show(count)} discs do not fit the box at packing {packing}"
            f" around the large discs (room for {n_found})"
        )
    return np.concatenate(found)[:count] if found else np.zeros((0, 2))
