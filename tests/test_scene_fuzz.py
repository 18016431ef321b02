"""Mutated scene files (values, types, keys, encodings, sizes) either load or are refused
with a one-line SceneError, and loading never allocates more than the scene's estimate.

Every load runs under a 64 MiB limit, so a mutation asking for more (a huge count, tiny
radii in a huge box) must be refused before anything is allocated: the traced peak,
numpy's and numba's allocations included, is checked against the estimate.
"""

import copy
import json
import math
import sys
import tracemalloc
import warnings

import pytest
import tomllib
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from sim_tasks.model import footprint
from sim_tasks.model.scene import SCENE_DIR, SceneError, load_scene, scene_memory_bytes

LIMIT = 64 << 20
WORKERS = 2

LATTICE = {
    "name": "lat",
    "gravity": [0.0, -9.81],
    "box": {"width": 0.06, "height": 0.04, "origin": [0.5, -0.25]},
    "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0, "shear": 0.01},
    "small": {"radius": 0.001, "count": 150, "packing": 0.5, "jitter": 0.2, "speed": 0.1},
    "large": {"count": 3, "radius_min": 0.002, "radius_max": 0.004, "fill_height": 0.8},
    "time": {"steps_per_contact": 40.0},
    "checks": {"initial_overlap": 0.02},
    "sort": {"enabled": True, "phases_per_step": 2, "block": 64},
}
BASES = [
    LATTICE,
    *(tomllib.loads((SCENE_DIR / f"{p}.toml").read_text()) for p in ("pile", "binary", "wall")),
]

#: Fields a scene may have, whether or not a base has them.
FIELDS = sorted(
    {
        "name",
        "gravity",
        "precision",
        "box.width",
        "box.height",
        "box.origin",
        "material.stiffness",
        "material.restitution",
        "material.density",
        "material.shear",
        "small.radius",
        "small.positions",
        "small.velocities",
        "small.count",
        "small.layout",
        "small.packing",
        "small.seed",
        "small.jitter",
        "small.speed",
        "large.radii",
        "large.positions",
        "large.velocities",
        "large.count",
        "large.radius_min",
        "large.radius_max",
        "large.seed",
        "large.fill_height",
        "time.dt",
        "time.safety",
        "time.allow_unsafe_dt",
        "checks.allow_overlap",
        "checks.guard",
        "checks.max_overlap",
        "sort.enabled",
        "sort.block",
        "accuracy.max_overlap",
        "accuracy.sweep",
    }
)

#: Values of the fields that set a scene's size: what must be refused before it allocates.
SIZES = {
    "small.count": [0, 1, 150, 2000, 20000, 2**28, 10**12, 10**30, 10**400],
    "small.radius": [1e-3, 1e-4, 1e-5, 1e-7, 1e-300, 5e-324],
    "box.width": [0.04, 0.3, 1.0, 10.0, 1e3, 1e300],
    "box.height": [0.04, 0.3, 1.0, 10.0, 1e3, 1e300],
    "large.count": [0, 1, 12, 200, 10**7, 10**12, 10**400],
    "large.radius_min": [1e-3, 2e-3, 1e-5, 1e300],
    "large.radius_max": [2e-3, 5e-3, 1.0, 1e300],
    "small.packing": [0.05, 0.5, 0.78],
}
EXTREMES = [0, 1, -1, 2**31, 2**63, 10**12, 10**30, 10**400, -(10**400), 10**5000, 20000, 2**28]
FLOATS = [0.0, -0.0, 1e-300, 5e-324, 1e-6, 1e-4, 1e-3, 0.5, 0.78, 0.79, 3.0, 40.0, 1e300]
numbers = st.one_of(
    st.integers(-10, 300),
    st.sampled_from(EXTREMES),
    st.sampled_from(FLOATS),
    st.floats(allow_nan=True, allow_infinity=True),
)
pairs = st.lists(st.lists(numbers, min_size=2, max_size=2), max_size=4)
values = st.one_of(
    numbers,
    numbers,
    st.booleans(),
    st.text(max_size=4),
    st.lists(numbers, max_size=3),
    pairs,
    st.dictionaries(st.text(max_size=3), numbers, max_size=2),
)


def toml_value(v):
    """A TOML literal for a value of the mutation space (inline tables for dicts)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        limit = sys.get_int_max_str_digits()
        sys.set_int_max_str_digits(0)  # write 10**5000; the loader keeps Python's limit
        try:
            return str(v)
        finally:
            sys.set_int_max_str_digits(limit)
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return json.dumps(v)  # TOML basic strings share JSON's escapes
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


def to_toml(data):
    """Scalars first, then one [table] per dict (nested dicts inline)."""
    lines = [
        f"{json.dumps(k)} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)
    ]
    for k, table in data.items():
        if isinstance(table, dict):
            lines.append(f"[{json.dumps(k)}]")
            lines += [f"{json.dumps(key)} = {toml_value(v)}" for key, v in table.items()]
    return "\n".join(lines) + "\n"


@st.composite
def mutated_scene(draw):
    """The bytes of a scene file: a valid base with a few mutations, then maybe an
    encoding mutation."""
    data = copy.deepcopy(draw(st.sampled_from(BASES)))
    for _ in range(draw(st.integers(1, 3))):
        kinds = ["size"] * 4 + ["set"] * 3 + ["delete", "unknown", "grow", "table"]
        kind = draw(st.sampled_from(kinds))
        path = draw(st.sampled_from(sorted(SIZES) if kind == "size" else FIELDS))
        *parents, key = path.split(".")
        node = data
        for p in parents:
            if not isinstance(node.get(p), dict):
                node[p] = {}
            node = node[p]
        if kind == "size":
            node[key] = draw(st.sampled_from(SIZES[path]))
            if path == "small.count":
                node.pop("positions", None)
        elif kind == "set":
            node[key] = draw(values)
        elif kind == "delete":
            node.pop(key, None)
        elif kind == "unknown":
            node[draw(st.text(min_size=1, max_size=4))] = draw(values)
        elif kind == "table":
            data[draw(st.sampled_from(["box", "small", "large", "material", "time"]))] = draw(
                values
            )
        else:  # many explicit discs, on a grid or all at one point
            n = draw(st.sampled_from([2, 50, 400, 3000]))
            side = math.isqrt(n) + 1
            step = draw(st.sampled_from([0.0025, 1e-5, 0.0]))
            node = data.setdefault("small", {}) if isinstance(data.get("small"), dict) else {}
            node["positions"] = [
                [0.002 + step * (i % side), 0.002 + step * (i // side)] for i in range(n)
            ]
            node.pop("count", None)
            if draw(st.booleans()):
                node["velocities"] = [[0.0, 0.1]] * n
    raw = to_toml(data).encode()
    encoding = draw(st.sampled_from(["utf-8"] * 6 + ["byte", "insert", "utf-16", "truncate"]))
    if encoding == "byte":
        i = draw(st.integers(0, len(raw) - 1))
        raw = raw[:i] + bytes([draw(st.integers(0, 255))]) + raw[i + 1 :]
    elif encoding == "insert":
        i = draw(st.integers(0, len(raw)))
        raw = (
            raw[:i]
            + draw(st.sampled_from([b"\xe9", b"\xff\xfe", b"\x00", b"\xc3", b"\r"]))
            + raw[i:]
        )
    elif encoding == "utf-16":
        raw = raw.decode().encode("utf-16")
    elif encoding == "truncate":
        raw = raw[: draw(st.integers(0, len(raw)))]
    return raw


def load_budget(raw):
    """What loading these bytes may allocate: reading the text, and the estimate of the
    scene it parses to (fixed overhead only when it does not get that far)."""
    per_byte, per_token = footprint.PARSE_BYTES_PER_BYTE, footprint.PARSE_BYTES_PER_TOKEN_BYTE
    text_part = per_byte * len(raw) + per_token * footprint.longest_token(raw)
    try:
        return text_part + scene_memory_bytes(tomllib.loads(raw.decode()), WORKERS)["load"]
    except (ValueError, SceneError):  # not UTF-8, not TOML, or sizes it cannot read
        return text_part + footprint.LOAD_OVERHEAD


def _outcome(message):
    """A coarse class of refusal, for ``--hypothesis-show-statistics``."""
    for words in ("of memory", "not UTF-8", "not valid TOML", "do not fit", "2^28", "overlap"):
        if words in message:
            return f"refused: {words}"
    return "refused: a field"


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory):
    load_scene("pile")  # compiled kernels and imports are not a scene's allocations
    return tmp_path_factory.mktemp("fuzz") / "scene.toml"


@pytest.mark.slow
@pytest.mark.timeout(120)
@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(raw=mutated_scene())
def test_mutated_scene_files_load_or_are_refused_within_their_estimate(scene_path, raw):
    scene_path.write_bytes(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow warning is a bug the reader missed
        tracemalloc.start()
        try:
            scene = load_scene(scene_path, memory_limit_bytes=LIMIT, cpu_workers=WORKERS)
        except SceneError as exc:
            scene = None
            assert "\n" not in str(exc) and str(exc)
            event(_outcome(str(exc)))
        finally:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
    assert peak <= load_budget(raw)
    if scene is not None:
        event("loaded")
        assert scene_memory_bytes(scene, WORKERS)["total"] <= LIMIT
