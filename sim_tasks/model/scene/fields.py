"""The fields of a scene file, declared once (``taskgraph.schema``): their kinds, ranges,
defaults, units and meaning; the reader (``reader.py``) and the docs' field list follow
them. ``small.positions`` and ``large.positions`` are read by ``layout.py`` (arrays)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from taskgraph.schema import (
    OMIT,
    Boolean,
    Choice,
    Field,
    Integer,
    Items,
    Number,
    Pair,
    Reader,
    Table,
    Text,
)

from .types import ACCURACY_METRICS, CheckOptions, SortOptions, TimeOptions

#: Densest packing a square lattice of discs allows (pi / 4, rounded down).
MAX_LATTICE_PACKING = 0.78
#: Densest packing of equal discs in the plane: no placement can cover more of an area.
MAX_DISC_PACKING = math.pi / (2 * math.sqrt(3))

POSITIVE = Number(low=0, low_open=True)
NON_NEGATIVE = Number(low=0)
FRACTION = Number(low=0, high=1, low_open=True)  # (0, 1]


class Points:
    """A list of pairs ``[[x, y], ...]`` of finite numbers, read into an ``(n, 2)``
    float64 array (its length is checked by the table's reader, ``layout.py``)."""

    expected = "a list of pairs [[x, y], ...]"

    def read(self, reader: Reader, label: str, value: Any) -> np.ndarray:
        if not isinstance(value, list) or not all(
            isinstance(p, list) and len(p) == 2 for p in value
        ):
            raise reader.fail(label, self.expected, value)
        for i, p in enumerate(value):
            for j, v in enumerate(p):
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise reader.fail(f"{label}[{i}][{j}]", "a number", v)
                if isinstance(v, int) and not -(2**1023) < v < 2**1023:
                    raise reader.fail(f"{label}[{i}][{j}]", "finite", v)
        return np.asarray(value, dtype=np.float64).reshape(-1, 2)


BOX = Table(
    (
        Field("width", POSITIVE, unit="m", doc="the box's width"),
        Field("height", POSITIVE, unit="m", doc="the box's height"),
        Field("origin", Pair(), default=[0.0, 0.0], unit="m", doc="the lower-left corner"),
    )
)
MATERIAL = Table(
    (
        Field("restitution", FRACTION, doc="coefficient of restitution of every contact"),
        Field("stiffness", POSITIVE, unit="N/m", doc="normal spring"),
        Field("density", POSITIVE, unit="kg/m^2", doc="areal density of every disc"),
        Field("shear", NON_NEGATIVE, default=0.0, unit="N s/m", doc="0 leaves the term out"),
    )
)
SMALL = Table(
    (
        Field("radius", POSITIVE, unit="m", doc="every small disc's radius"),
        Field("positions", Points(), default=OMIT, unit="m", doc="explicit centres"),
        Field("velocities", Points(), default=OMIT, unit="m/s", doc="default: at rest"),
        Field("count", Integer(0), default=OMIT, doc="discs on the lattice (no positions)"),
        Field("layout", Choice(("lattice",)), default="lattice", doc="how count is placed"),
        Field(
            "packing",
            Number(0, MAX_LATTICE_PACKING, low_open=True, why="a square lattice's densest"),
            default=0.5,
            doc="area fraction of the lattice",
        ),
        Field("seed", Integer(0), default=2, doc="generator of the jitter and velocities"),
        Field(
            "jitter",
            Number(0, 0.5, why="more can make neighbours overlap"),
            default=0.1,
            doc="site jitter, in gaps",
        ),
        Field("speed", NON_NEGATIVE, default=0.0, unit="m/s", doc="speed, random direction"),
    )
)
LARGE = Table(
    (
        Field(
            "radii",
            Items(POSITIVE, "a list of radii"),
            default=OMIT,
            unit="m",
            doc="explicit radii (a list)",
        ),
        Field("positions", Points(), default=OMIT, unit="m", doc="their centres"),
        Field("velocities", Points(), default=OMIT, unit="m/s", doc="default: at rest"),
        Field("count", Integer(0), default=OMIT, doc="random discs (no radii)"),
        Field("radius_min", POSITIVE, unit="m", doc="their radii are uniform from here"),
        Field("radius_max", POSITIVE, unit="m", doc="to here"),
        Field("seed", Integer(0), default=1, doc="generator of the radii and places"),
        Field("fill_height", POSITIVE, default=1.0, doc="fraction of the box filled, from below"),
    )
)
TIME = Table(
    (
        Field("dt", POSITIVE, default=None, unit="s", doc="default: from the contact times"),
        Field("steps_per_contact", POSITIVE, default=TimeOptions.steps_per_contact),
        Field("safety", FRACTION, default=TimeOptions.safety),
        Field("travel_fraction", FRACTION, default=TimeOptions.travel_fraction),
        Field("allow_unsafe_dt", Boolean(), default=TimeOptions.allow_unsafe_dt),
    )
)
CHECKS = Table(
    (
        Field("allow_overlap", Boolean(), default=CheckOptions.allow_overlap),
        Field("initial_overlap", NON_NEGATIVE, default=CheckOptions.initial_overlap),
        Field("guard", Boolean(), default=CheckOptions.guard),
        Field("max_overlap", POSITIVE, default=CheckOptions.max_overlap),
        Field("energy_tolerance", POSITIVE, default=CheckOptions.energy_tolerance),
    )
)
ACCURACY = Table(
    tuple(Field(name, POSITIVE, default=OMIT, doc=doc) for name, doc in ACCURACY_METRICS.items())
    + (Field("sweep", Text(what="a file name"), default=None, doc="the sweep file to check"),)
)
SORT = Table(
    (
        Field("enabled", Boolean(), default=SortOptions.enabled),
        Field("phases_per_step", Integer(0), default=SortOptions.phases_per_step),
        Field("block", Integer(1), default=SortOptions.block),
    )
)
#: The top level: tables and the fields beside them.
SCENE = Table(
    (
        Field("name", Text(nonempty=True), default=OMIT, doc="default: the file's stem"),
        Field("box", BOX),
        Field("gravity", Pair(), default=[0.0, -9.81], unit="m/s^2"),
        Field("material", MATERIAL),
        Field("small", SMALL),
        Field("large", LARGE, default={}),
        Field("time", TIME, default={}),
        Field("sort", SORT, default={}),
        Field("precision", Choice(("float32", "float64")), default="float32"),
        Field("checks", CHECKS, default={}),
        Field("accuracy", ACCURACY, default={}),
    )
)
