"""The memory estimate of a scene (sim_tasks/model/footprint.py) against the real allocations,
and the refusals and limits built on it (sim_tasks/model/scene.py)."""

import copy
import re
import tracemalloc

import numpy as np
import pytest
from simscenes import dense_scene, gas_scene

from sim_tasks.errors import OptionError
from sim_tasks.model import footprint
from sim_tasks.model.footprint import SceneSize, available_memory, memory_limit, parse_size
from sim_tasks.model.scene import (
    SCENE_DIR,
    SceneError,
    check_memory,
    load_scene,
    scene_from_dict,
    scene_memory_bytes,
)
from sim_tasks.model.scene.memory import scene_size

SIMULATION_PARTS = ("per_disc", "double_buffers", "local_buffers", "per_cell", "large_discs")

LATTICE = {
    "name": "lat",
    "gravity": [0.0, -9.81],
    "box": {"width": 0.06, "height": 0.04},
    "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0},
    "small": {"radius": 0.001, "count": 150, "seed": 3},
    "large": {"count": 3, "radius_min": 0.002, "radius_max": 0.004, "seed": 4},
}


def spec(**changes):
    """LATTICE with dotted fields replaced: ``spec(**{"small.count": 10})``."""
    data = copy.deepcopy(LATTICE)
    for dotted, value in changes.items():
        *parents, key = dotted.split(".")
        node = data
        for p in parents:
            node = node.setdefault(p, {})
        node[key] = value
    return data


def test_constants_match_their_sources():
    from sim_tasks.model import simulation
    from taskgraph import default_cpu_workers
    from taskgraph.memory import HOST_ALIGNMENT

    assert footprint.HOST_ALIGNMENT == HOST_ALIGNMENT
    assert footprint.NEAREST_CHUNK == simulation.NEAREST_CHUNK
    from kernels.opencl import GRID_ROW_ENTRIES

    assert footprint.GRID_ROW_ENTRIES == GRID_ROW_ENTRIES
    assert footprint.default_workers() == default_cpu_workers()


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "make,workers",
    [
        (lambda: load_scene("pile"), 1),
        (lambda: load_scene("pile"), 3),
        (lambda: load_scene("binary"), 2),
        (lambda: gas_scene(precision="float64", n_side=12), 3),
        (lambda: dense_scene(sort=False), 4),
        (lambda: scene_from_dict(spec(**{"large.count": 0})), 2),
    ],
)
def test_estimate_is_the_simulations_data(device, make, workers):
    """Array by array: the parts sum to the DataStore's bytes, exactly but for the
    scan's partial sums (bounded by one entry per cell: their number is the device's
    choice), one page of alignment per array on top, and the build peak is bounded by
    simulation_build."""
    from sim_tasks.model.simulation import Simulation

    scene = make()
    sim = Simulation(scene, cpu_workers=workers, device=device)
    est = footprint.footprint(scene_size(scene), workers, sim.grid_rows)
    assert scene_memory_bytes(scene, workers)["simulation"] >= est["simulation"]
    tracemalloc.start()
    try:
        sim._initial_data()  # what the constructor built, once more
        build_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    arrays = [sim.data[name] for name in sim.data]
    fewer = 2 if sim.grid_rows else 0  # the "chunks" grid build's scratch
    assert len(arrays) == footprint.SIMULATION_ARRAYS - fewer + sim.compensated
    actual = sum(a.nbytes for a in arrays)
    scan_bound = 4 * sim.n_cells - sim.data["scan_sum"].nbytes
    assert sum(est[p] for p in SIMULATION_PARTS) == actual + scan_bound
    padded = actual + scan_bound + footprint.HOST_ALIGNMENT * len(arrays)
    assert actual <= est["simulation"] <= padded
    # The store, the arrays it copies from, the sort's temporaries.
    assert build_peak <= est["simulation"] + est["simulation_build"]
    assert est["local_buffers"] == (
        min(workers, scene.n_large) * scene.n_small * 2 * sim.real.itemsize
        if min(workers, scene.n_large) > 1
        else 0
    )


def test_dict_and_scene_estimates_agree_on_the_simulation():
    data = spec()
    scene = scene_from_dict(data)
    from_dict, from_scene = scene_memory_bytes(data, 3), scene_memory_bytes(scene, 3)
    for part in (*SIMULATION_PARTS, "simulation", "scene", "checks"):
        assert from_dict[part] == from_scene[part], part
    assert from_dict["lattice"] > 0 and from_scene["lattice"] == 0


@pytest.mark.parametrize(
    "data",
    [
        spec(),
        spec(**{"small.count": 2000, "box.width": 0.2, "box.height": 0.2}),
        spec(**{"box.width": 3.0, "box.height": 3.0, "small.count": 5}),
        spec(**{"precision": "float64", "small.speed": 0.2}),
    ],
)
def test_loading_allocates_no_more_than_the_load_estimate(data):
    scene_from_dict(data)  # compiled kernels and caches are not the scene's
    tracemalloc.start()
    try:
        scene_from_dict(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= scene_memory_bytes(data, 1)["load"]


def test_more_workers_more_local_buffers():
    data = spec()
    one, two, eight = (scene_memory_bytes(data, w)["local_buffers"] for w in (1, 2, 8))
    assert one == 0 and 0 < two < eight
    # Groups never outnumber the large discs (3 here).
    assert eight == scene_memory_bytes(data, 3)["local_buffers"]


def test_estimate_scales_with_counts_and_cells_without_allocating():
    tracemalloc.start()
    try:
        huge = scene_memory_bytes(spec(**{"small.count": 10**12, "box.width": 1e3}), 2)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert huge["per_disc"] > 10**12 * 40 and peak < 1 << 20
    size = SceneSize(0, 0, (1.0, 1.0), 0.001, 4)
    assert footprint.footprint(size, 1)["per_cell"] >= 8 * size.n_cells


@pytest.mark.parametrize(
    "changes,blamed",
    [
        ({"small.count": 60000, "box.width": 1.0, "box.height": 1.0}, r"small.count = 60000"),
        (
            {"small.count": 5, "box.width": 4.0, "box.height": 4.0},
            r"box.width x box.height = 4 x 4 m over grid cells of 2 small.radius = 0.002002 m "
            r"\(3,996,001 cells\)",
        ),
        (
            {
                "large.count": 100000,
                "large.radius_min": 0.0011,
                "large.radius_max": 0.0011,
                "box.width": 2.0,
                "box.height": 2.0,
                "small.count": 1,
            },
            r"large.count = 100000",
        ),
    ],
)
def test_refusal_names_the_costliest_field_and_the_bytes(changes, blamed):
    limit = 16 << 20
    needed = scene_memory_bytes(spec(**changes), 2)["total"]
    with pytest.raises(SceneError) as err:
        scene_from_dict(spec(**changes), memory_limit_bytes=limit, cpu_workers=2)
    message = str(err.value)
    assert "\n" not in message
    assert f"{needed:,} bytes with 2 CPU workers" in message
    given = "allowed by the memory limit given (--max-memory)"
    assert f"more than the 16 MiB ({limit:,} bytes) {given}" in message
    assert re.search(blamed + ": needs", message), message


def test_explicit_positions_are_blamed_by_count():
    pos = (0.002 + 0.0025 * np.stack(np.meshgrid(np.arange(40), np.arange(40)), -1)).reshape(-1, 2)
    data = spec(**{"small.positions": pos.tolist(), "box.width": 0.2, "box.height": 0.2})
    del data["small"]["count"], data["large"]
    with pytest.raises(SceneError, match=r"small.positions \(1,600 discs\): needs"):
        scene_from_dict(data, memory_limit_bytes=200_000)
    assert scene_from_dict(data).n_small == 1600


def test_a_big_scene_file_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "long.toml"
    path.write_text((SCENE_DIR / "pile.toml").read_text() + "#" * 100_000)
    with pytest.raises(SceneError, match=r"long.toml' is 100,\d{3} bytes; reading it needs"):
        load_scene(path, memory_limit_bytes=1 << 20)
    assert load_scene(path, memory_limit_bytes=64 << 20).name == "pile"


def test_environment_limit_and_keyword(monkeypatch):
    monkeypatch.setenv("HETSIM_MAX_MEMORY", "1M")
    with pytest.raises(SceneError, match=r"allowed by HETSIM_MAX_MEMORY=1M"):
        load_scene("paper")
    # The keyword replaces the variable.
    assert load_scene("paper", memory_limit_bytes=1 << 30).n_small == 50000
    monkeypatch.setenv("HETSIM_MAX_MEMORY", "lots")
    with pytest.raises(OptionError, match=r"HETSIM_MAX_MEMORY must be bytes or a size like 2G"):
        load_scene("pile")
    monkeypatch.setenv("HETSIM_MAX_MEMORY", "2G")
    assert memory_limit()[0] == min(2 << 30, available_memory()[0])


@pytest.mark.parametrize(
    "text,expected",
    [
        ("2147483648", 2 << 30),
        ("2G", 2 << 30),
        ("500M", 500 << 20),
        ("500m", 500 << 20),
        ("1.5GiB", 3 << 29),
        ("64 KB", 64 << 10),
        ("1T", 1 << 40),
    ],
)
def test_parse_size(text, expected):
    assert parse_size(text) == expected


@pytest.mark.parametrize("text", ["", "G", "-1G", "2X", "1e9", "0", "two"])
def test_parse_size_refuses(text):
    with pytest.raises(OptionError, match="HETSIM_MAX_MEMORY must be"):
        parse_size(text)


@pytest.mark.parametrize("value", [0, -5, 1.5e9, True, "2G"])
def test_bad_keyword_limit_and_workers(value):
    with pytest.raises(OptionError, match=r"memory_limit_bytes must be a positive integer"):
        scene_from_dict(spec(), memory_limit_bytes=value)
    with pytest.raises(OptionError, match=r"cpu_workers must be a positive integer"):
        scene_from_dict(spec(), cpu_workers=value)


def test_available_memory_falls_back_to_sysconf(monkeypatch, tmp_path):
    from_meminfo, source = available_memory()
    assert from_meminfo > 0 and "MemAvailable" in source
    monkeypatch.setattr(footprint, "MEMINFO", tmp_path / "missing")
    fallback, source = available_memory()
    assert fallback > 0 and "free physical memory" in source


def test_unknown_available_memory_leaves_only_the_user_limit(monkeypatch):
    monkeypatch.setattr(footprint, "available_memory", lambda: (None, "available (unknown)"))
    assert memory_limit() == (None, "available (unknown)")
    assert memory_limit(123) == (123, "allowed by the memory limit given (--max-memory)")


def test_human():
    assert footprint.human(512) == "512 B"
    assert footprint.human(3 << 29) == "1.5 GiB"
    assert footprint.human(7_640_000_000_000) == "6.95 TiB"


def test_check_memory_for_the_workers_chosen_after_loading():
    scene = scene_from_dict(spec(**{"small.count": 2000, "box.width": 0.2, "box.height": 0.2}))
    needed = scene_memory_bytes(scene, 3)["total"]
    assert check_memory(scene, 3, memory_limit_bytes=needed)["total"] == needed
    # Three large-disc groups need three local buffers: more than one worker does.
    assert scene_memory_bytes(scene, 1)["total"] < needed
    with pytest.raises(SceneError, match=r"the 2,000 small discs: needs .* with 3 CPU"):
        check_memory(scene, 3, memory_limit_bytes=needed - 1)


def test_a_scene_must_be_a_table():
    with pytest.raises(SceneError, match="a scene must be a table of fields, got list"):
        scene_from_dict([1, 2])


def test_a_long_number_literal_is_counted_by_its_length(tmp_path):
    """The TOML parser's regular expressions take ~150 bytes per digit of one number."""
    assert footprint.longest_token(b"a = 1.5\nb = [1, 2]\n") == 0
    digits = b"1" + b"0" * 5000
    assert footprint.longest_token(b"a = " + digits + b"\n") == len(digits)
    path = tmp_path / "long.toml"
    path.write_bytes(b"m = " + digits + b"\n")
    tracemalloc.start()
    try:
        with pytest.raises(SceneError, match=r"is not valid TOML: Exceeds the limit"):
            load_scene(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    size = SceneSize(
        0, 0, (1.0, 1.0), 1.0, 8, text_bytes=path.stat().st_size, longest_token=len(digits)
    )
    assert footprint.LOAD_OVERHEAD < peak <= footprint.footprint(size)["file"]
