import copy
import hashlib
import os
import tracemalloc

import numpy as np
import pytest

from sim_tasks.model.scene import SCENE_DIR, SceneError, load_scene, preset_names, scene_from_dict
from sim_tasks.model.scene import layout as scene_layout

BASE = {
    "name": "t",
    "gravity": [0.0, 0.0],
    "box": {"width": 0.02, "height": 0.01},
    "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0},
    "small": {"radius": 0.001, "positions": [[0.005, 0.005], [0.015, 0.005]]},
}


def with_(path, value):
    data = copy.deepcopy(BASE)
    *parents, key = path.split(".")
    node = data
    for p in parents:
        node = node.setdefault(p, {})
    node[key] = value
    return data


def test_presets_load():
    assert {"paper", "binary", "wall", "pile"} <= set(preset_names())
    paper = load_scene("paper")
    assert (paper.n_small, paper.n_large) == (50000, 512)
    radii = paper.large_radii / paper.small_radius
    assert 4 <= radii.min() and radii.max() <= 12


@pytest.mark.parametrize(
    "path,value,message",
    [
        ("material.stiffness", -1.0, r"material.stiffness must be a positive number, got -1.0"),
        ("material.restitution", 1.5, r"material.restitution must be in \(0, 1\], got 1.5"),
        ("material.density", "heavy", r"material.density must be a number, got 'heavy'"),
        ("material.shear", -0.1, r"material.shear must be a non-negative number"),
        ("box.width", 0, r"box.width must be a positive number, got 0"),
        ("small.radius", float("nan"), r"small.radius must be finite"),
        ("gravity", [0.0], r"gravity must be a pair \[x, y\]"),
        ("time.dt", -1e-6, r"time.dt must be a positive number"),
        ("sort.block", 0, r"sort.block must be a positive integer, got 0"),
        ("sort.enabled", "yes", r"sort.enabled must be true or false"),
        ("precision", "float16", r"precision must be 'float32' or 'float64'"),
        ("material.stifness", 1.0, r"unknown field 'material.stifness'"),
        ("small.positions", [[-0.0005, 0.005]], r"small.positions\[0\] = \[-0.0005, 0.005\] puts"),
        ("small.positions", [[0.0005, 0.005]], r"small.positions\[0\] and the left wall overlap"),
        ("small.positions", [[float("nan"), 0.005]], r"small.positions\[0\] is not finite"),
        ("small.velocities", [[1.0, 0.0]], r"small.velocities has 1 entries, expected 2"),
    ],
)
def test_bad_fields_are_named_with_their_value(path, value, message):
    with pytest.raises(SceneError, match=message):
        scene_from_dict(with_(path, value))


def test_missing_table_and_unknown_preset(tmp_path):
    data = copy.deepcopy(BASE)
    del data["material"]
    with pytest.raises(SceneError, match=r"missing table \[material\]"):
        scene_from_dict(data)
    with pytest.raises(SceneError, match="no scene 'nope': not a file, and not a preset"):
        load_scene("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = ")
    with pytest.raises(SceneError, match="is not valid TOML"):
        load_scene(bad)


def test_toml_file_round_trip(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text(
        'name = "two"\ngravity = [0.0, -1.0]\n[box]\nwidth = 0.02\nheight = 0.01\n'
        "origin = [100.0, 50.0]\n[material]\nstiffness = 10.0\nrestitution = 0.9\n"
        "density = 2.0\n[small]\nradius = 0.001\n"
        "positions = [[100.005, 50.005]]\n[large]\nradii = [0.002]\n"
        "positions = [[100.015, 50.005]]\nvelocities = [[-0.1, 0.0]]\n"
    )
    s = load_scene(path)
    assert s.box_origin == (100.0, 50.0) and s.gravity == (0.0, -1.0)
    np.testing.assert_array_equal(s.large_vel, [[-0.1, 0.0]])
    assert s.large_masses[0] == pytest.approx(2.0 * np.pi * 0.002**2)


def test_generated_layouts_do_not_overlap():
    s = load_scene("pile")
    allpos = np.vstack([s.small_pos, s.large_pos])
    radii = np.concatenate([np.full(s.n_small, s.small_radius), s.large_radii])
    d = np.hypot(*(allpos[:, None] - allpos[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert (d >= radii[:, None] + radii[None]).all()


def test_too_many_small_discs_is_refused():
    data = with_("small", {"radius": 0.001, "count": 10**6})
    with pytest.raises(SceneError, match=r"small.count = 1000000 discs do not fit"):
        scene_from_dict(data)


# -- generated layouts: the same discs as the whole-box lattice built them -------------------
#: sha256 of small_pos, small_vel, large_pos, large_vel, large_radii (float64 bytes, in that
#: order) as the original code (commit a2057f6, the lattice over the whole box) made them.
GOLDEN = {
    "paper": "cb7cedee8efee5d915b929ed6406edf4db2400b371560473380061e49bd11806",
    "pile": "a078e2818e48074ddbe1a189c6e5483017e3e76eb95a5e8340d461d7fb7a952d",
}


def layout_digest(scene):
    h = hashlib.sha256()
    for name in ("small_pos", "small_vel", "large_pos", "large_vel", "large_radii"):
        h.update(np.ascontiguousarray(getattr(scene, name), np.float64).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("preset", sorted(GOLDEN))
def test_generated_presets_are_the_original_discs_bit_for_bit(preset):
    assert layout_digest(load_scene(preset)) == GOLDEN[preset]


def test_dense_scene_is_the_original_discs_bit_for_bit():
    from simscenes import dense_scene

    digest = "a6cb1c80aaca058984347174318cceb9434f585fb4e2c2f8499cd38fe4b05c57"
    assert layout_digest(dense_scene()) == digest


@pytest.mark.parametrize("chunk", [1, 7, 300])
def test_lattice_chunks_do_not_change_the_discs(monkeypatch, chunk):
    """Made a few sites at a time, across rows and large discs, the lattice is the same;
    so are the velocities drawn after it (the generator skips the unmade sites)."""
    data = with_(
        "small",
        {"radius": 0.001, "count": 150, "speed": 0.2, "jitter": 0.4, "seed": 8},
    )
    data["box"] = {"width": 0.05, "height": 0.04, "origin": [1.5, -2.0]}
    data["large"] = {"count": 3, "radius_min": 0.002, "radius_max": 0.004, "seed": 9}
    whole = scene_from_dict(data)
    monkeypatch.setattr(scene_layout, "LATTICE_CHUNK", chunk)
    assert layout_digest(scene_from_dict(data)) == layout_digest(whole)


def test_large_discs_taking_the_room_are_counted():
    data = with_("small", {"radius": 0.001, "count": 130, "packing": 0.3})
    data["box"] = {"width": 0.05, "height": 0.03}
    assert scene_from_dict(data).n_small == 130  # of 15 x 9 sites
    data["large"] = {"count": 3, "radius_min": 0.004, "radius_max": 0.005, "seed": 9}
    with pytest.raises(SceneError, match=r"small.count = 130 discs do not fit .* \(room for \d+\)"):
        scene_from_dict(data)


def test_a_count_past_the_lattice_is_refused_before_building_it():
    data = with_("small", {"radius": 0.001, "count": 10**12})
    tracemalloc.start()
    try:
        with pytest.raises(SceneError, match=r"\(a lattice of 8 x 4 = 32 sites\)"):
            scene_from_dict(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20


def test_too_many_cells_are_refused_before_the_lattice():
    data = with_("small", {"radius": 1e-5, "count": 100})
    data["box"] = {"width": 1.0, "height": 1.0}
    with pytest.raises(SceneError, match=r"gives more than 2\^28 cells"):
        scene_from_dict(data)
    data["box"] = {"width": 1e308, "height": 1e308}
    data["small"]["radius"] = 5e-324
    with pytest.raises(SceneError, match=r"gives more than 2\^28 cells"):
        scene_from_dict(data)


def test_extreme_sizes_are_refused_before_they_overflow():
    """Values near float64's ends would turn the lattice's sizes into inf or NaN."""
    data = with_("small", {"radius": 1e308, "count": 1})
    data["box"] = {"width": 1e-300, "height": 1e-300}
    with pytest.raises(SceneError, match=r"small.radius = 1e\+308 is more than half the box"):
        scene_from_dict(data)
    data = with_("box.origin", [1e308, 0.0])
    data["box"]["width"] = 1.7e308
    with pytest.raises(SceneError, match=r"box.origin \[1e\+308, 0.0\] \+ the box size passes"):
        scene_from_dict(data)
    data = with_("small", {"radius": 1e299, "count": 1})
    data["box"] = {"width": 1e300, "height": 1e300}
    data["large"] = {"count": 2, "radius_min": 1e299, "radius_max": 1.5e299}
    assert scene_from_dict(data).n_large == 2  # the area test does not overflow
    data = with_("small", {"radius": 0.001, "count": 10**400})
    with pytest.raises(SceneError, match=r"small.count = ~10\^400 discs do not fit"):
        scene_from_dict(data)
    with pytest.raises(SceneError, match=r"material.density must be finite, got ~10\^5000"):
        scene_from_dict(with_("material.density", 10**5000))
    data = with_("large", {"count": 10**400, "radius_min": 0.002, "radius_max": 0.003})
    with pytest.raises(SceneError, match=r"large.count = ~10\^400: needs ~10\^402 B of memory"):
        scene_from_dict(data)


@pytest.mark.parametrize(
    "path,value,message",
    [
        (
            "small",
            {"radius": 0.001, "count": 5, "jitter": 0.6},
            r"small.jitter must be in \[0, 0.5\] \(more can make neighbours overlap\)",
        ),
        ("material.stiffness", 10**400, r"material.stiffness must be finite"),
        ("small.positions", [[10**400, 0.005]], r"small.positions\[0\]\[0\] must be finite"),
        (
            "large",
            {"count": 2, "radius_min": 0.006, "radius_max": 0.007},
            r"large.radius_min = 0.006 does not fit the box",
        ),
        (
            "large",
            {"count": 2, "radius_min": 0.004, "radius_max": 1e308},
            r"large disc \d has radius .* too large for the box",
        ),
        (
            "large",
            {"count": 200, "radius_min": 0.001, "radius_max": 0.001},
            r"large.count = 200 discs of at least large.radius_min = 0.001 m cover more",
        ),
    ],
)
def test_generated_values_that_cannot_work_are_refused(path, value, message):
    with pytest.raises(SceneError, match=message):
        scene_from_dict(with_(path, value))


# -- scene files that cannot be read ----------------------------------------------------------
def paper_bytes():
    return (SCENE_DIR / "paper.toml").read_bytes()


@pytest.mark.parametrize(
    "content,message",
    [
        (
            paper_bytes().replace(b"# The seed", b"# The s\xe9ed"),
            r"is not UTF-8 text: byte 0xe9 at offset 7 \(line 1, column 8\)$",
        ),
        (
            bytes(range(256)) * 4,
            r"is not UTF-8 text: byte 0x80 at offset 128 \(line 2, column 118\)",
        ),
        ("name = 'caf\u00e9'\n".encode("utf-16"), r"is not UTF-8 text: byte 0xff at offset 0"),
        (b"name = \n", r"is not valid TOML: Invalid value \(at line 1, column 8\)"),
        (b"a = " + b"[" * 5000 + b"]" * 5000, r"nests arrays or tables too deeply"),
        (b"a = " + b"1" * 5000, r"is not valid TOML: Exceeds the limit \(4300 digits\)"),
    ],
)
def test_unreadable_scene_files_name_the_file_and_the_problem(tmp_path, content, message):
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(SceneError, match=r"^scene file '.*bad.toml' " + message) as err:
        load_scene(path)
    assert "\n" not in str(err.value)


def test_a_directory_or_a_device_is_not_a_scene_file(tmp_path):
    (tmp_path / "dir.toml").mkdir()
    with pytest.raises(SceneError, match=r"dir.toml' is a directory, not a scene file"):
        load_scene(tmp_path / "dir.toml")
    with pytest.raises(SceneError, match=r"'/dev/zero' is not a regular file"):
        load_scene("/dev/zero")
    with pytest.raises(SceneError, match=r"missing.toml' does not exist"):
        load_scene(tmp_path / "missing.toml")


def test_an_unreadable_file_is_named(tmp_path, monkeypatch):
    path = tmp_path / "locked.toml"
    path.write_bytes(paper_bytes())
    path.chmod(0)
    if os.geteuid() == 0:  # root reads any file: refuse it as the kernel would

        def read_bytes(self):
            raise PermissionError(13, "Permission denied", str(self))

        monkeypatch.setattr(type(path), "read_bytes", read_bytes)
    with pytest.raises(SceneError, match=r"locked.toml' cannot be read: Permission denied"):
        load_scene(path)
