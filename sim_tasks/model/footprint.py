"""The memory a scene needs, and the memory there is: scenes are refused before allocating.

All sizes are in bytes. The estimate mirrors, array by array, what loading a scene and
building its :class:`~sim_tasks.model.simulation.Simulation` allocate:

* ``per_disc``, ``double_buffers`` (the ``_next`` handles the executor swaps in),
  ``local_buffers`` (the large-small force buffer of each CPU worker group, when there are
  several groups), ``per_cell`` (the uniform grid), ``large_discs`` and ``alignment``
  (each host array is page-aligned): together ``simulation``, the ``DataStore`` built by
  ``sim_tasks.model.state.initial_data``;
* ``simulation_build``: what ``initial_data`` holds while it builds the store (every
  array once more before the store copies it, plus the Z-order sort's temporaries);
* ``scene``: the :class:`~sim_tasks.model.scene.Scene`'s own float64 arrays;
* ``file``: parsing the TOML text (32 bytes per byte of text bounds numbers, lists,
  strings and inline tables; thousands of table headers or dotted keys take more), plus
  192 bytes per character of the longest number-like literal (the parser's regular
  expressions);
* ``lattice``: generating the small discs' lattice, in chunks of at most
  :data:`LATTICE_CHUNK` sites; ``placement``: placing generated large discs;
  ``checks``: the initial-state check (a grid of the small discs and temporaries);
* ``load`` = file + scene + lattice + placement + checks (+ 256 KiB), the peak while loading;
  ``run`` = scene + simulation + simulation_build, the peak while the simulation is
  built; ``total`` = the larger of the two.

The simulation's constants are repeated here (importing ``simulation`` would pull in
OpenCL); ``tests/test_scene_footprint.py`` checks them against their sources and the
estimate against a real ``Simulation``'s data.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import OptionError

#: ``taskgraph.memory.HOST_ALIGNMENT``: every host array carries up to this much padding.
HOST_ALIGNMENT = 4096
#: ``sim_tasks.model.stepgraph.NEAREST_CHUNK``: discs per entry of the guard's reduction.
NEAREST_CHUNK = 1024
#: Arrays in ``sim_tasks.model.state.initial_data`` (each carries ``HOST_ALIGNMENT`` padding), in
#: float64 and plain float32, with the "blocks" grid build (a GPU's); compensated float32
#: adds ``pos_s_lo_next``, the "chunks" build (a CPU device's) has two fewer.
SIMULATION_ARRAYS = 31
#: ``kernels.opencl.GRID_ROW_ENTRIES``: the "chunks" grid build's cell counts in all, at most
#: (a row of every cell per compute unit, fewer rows in a box of many cells).
GRID_ROW_ENTRIES = 1 << 22
#: Sites generated at a time when the small discs fill a lattice.
LATTICE_CHUNK = 1 << 16
#: Bytes of Python objects per byte of TOML text, an upper bound for data-like files.
PARSE_BYTES_PER_BYTE = 32
#: Bytes the TOML parser's regular expressions take per character of one number literal
#: (measured 135-166): a 5,000-digit number takes 0.7 MB to refuse.
PARSE_BYTES_PER_TOKEN_BYTE = 192
#: Runs of number-like characters this long or longer are counted by length; shorter ones
#: fit in LOAD_OVERHEAD.
_LONG_TOKEN = re.compile(rb"[0-9A-Za-z_.+\-:]{256,}")
#: Python objects of a load besides the arrays (the Scene, the reader, messages).
LOAD_OVERHEAD = 256 << 10
#: Where Linux says how much memory is available without swapping.
MEMINFO = Path("/proc/meminfo")
#: Environment variable with a memory limit: bytes, or a size such as ``2G`` or ``500M``.
MEMORY_ENV = "HETSIM_MAX_MEMORY"

_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}
_SIZE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*([kmgt]?)(?:i?b)?\s*$", re.IGNORECASE)


@dataclass(frozen=True)
class SceneSize:
    """What the memory of a scene depends on.

    n_small, n_large: disc counts. box_size: (width, height) in m. small_radius: m.
    real_bytes: 4 (float32) or 8 (float64). lattice_sites: sites of the small discs'
    lattice when they are generated (``count`` and ``layout``), else 0. text_bytes: the
    scene file's size when it is read from one, else 0; longest_token: its longest run
    of number-like characters (:func:`longest_token`).
    """

    n_small: int
    n_large: int
    box_size: tuple[float, float]
    small_radius: float
    real_bytes: int
    lattice_sites: int = 0
    text_bytes: int = 0
    longest_token: int = 0

    @property
    def cell(self) -> float:
        """The simulation's grid cell side in m: a hair over the small diameter."""
        from kernels.grid_cpu import cell_side

        return cell_side(self.small_radius)

    @property
    def n_cells(self) -> int:
        """Cells of the simulation's grid (``kernels.grid_cpu.grid_dims``)."""
        w, h = self.box_size
        return max(1, math.ceil(w / self.cell)) * max(1, math.ceil(h / self.cell))


def default_workers() -> int:
    """``taskgraph.default_cpu_workers()``: cores - 1, at least 1."""
    return max(1, (os.cpu_count() or 2) - 1)


def footprint(
    size: SceneSize, cpu_workers: int | None = None, grid_rows: int | None = None
) -> dict[str, int]:
    """The breakdown described in the module docstring, bytes per entry.

    cpu_workers: the worker threads the simulation will run with (default
    :func:`default_workers`); with several large-disc groups each has a local force
    buffer of ``(n_small, 2)`` reals. grid_rows: the grid build's shape
    (``StepGraph.grid_rows``): 0 for "blocks" (a GPU), else the "chunks" build's rows of
    cell counts (a CPU device); None, before a device is chosen: whichever needs more,
    with a row per core for "chunks".
    """
    if grid_rows is None:
        by_memory = GRID_ROW_ENTRIES // max(1, size.n_cells)
        rows = max(1, min(size.n_small, os.cpu_count() or 1, by_memory))
        layouts = [footprint(size, cpu_workers, g) for g in (0, rows)]
        return max(layouts, key=lambda parts: parts["simulation"])
    workers = default_workers() if cpu_workers is None else cpu_workers
    n, n_l, c, real = size.n_small, size.n_large, size.n_cells, size.real_bytes
    groups = min(workers, max(n_l, 1))
    nearest = -(-n // NEAREST_CHUNK)
    # float32 positions are compensated pairs (the *_lo handles; float64 keeps zeros).
    compensated = real == 4
    # pos_s, pos_s_lo, vel_s, force_ss, force_ls (n, 2) reals; nearest_s (n,); ids_s,
    # perm, zkeys, cell_of, sorted_idx (n,) 4-byte ints, and for "blocks" rank_in_cell and
    # scattered_idx.
    disc_ints = 5 if grid_rows else 7
    per_disc = n * (5 * 2 * real + real + disc_ints * 4) + nearest * (real + 4)
    # pos_s_next, vel_s_next, ids_s_next; pos_s_lo_next when compensated
    double_buffers = n * ((3 if compensated else 2) * 2 * real + 4)
    local_buffers = (groups if groups > 1 else 0) * n * 2 * real  # ls_local
    # The counts (cell_count for "blocks", a row per chunk of discs for "chunks"),
    # cell_start; scan_sum has one entry per scanned range or block, a number the device
    # chooses (kernels.opencl.chunk_plan, n_scan_blocks) and never over c.
    per_cell = 4 * c * (grid_rows or 1) + 4 * (c + 1) + 4 * c
    # pos_L, pos_L_lo, vel_L, force_LL, force_LS_L (n_l, 2); rad_L, mass_L (n_l,), in
    # float64 when compensated; deepest_ls (groups,) float64, deepest_ll one real per
    # large disc (at least one).
    body = 8 if compensated else real
    large_discs = n_l * (5 * 2 * real + 2 * body) + 8 * groups + real * max(n_l, 1)
    arrays = SIMULATION_ARRAYS - (2 if grid_rows else 0) + compensated
    alignment = arrays * HOST_ALIGNMENT
    simulation = per_disc + double_buffers + local_buffers + per_cell + large_discs + alignment
    # The arrays once more before the store copies them; the sort's float64 copies of
    # positions and velocities, keys, order and gathered copies (per disc).
    simulation_build = simulation + n * (112 + 2 * real)
    scene = 32 * n + 40 * n_l
    file = PARSE_BYTES_PER_BYTE * size.text_bytes + PARSE_BYTES_PER_TOKEN_BYTE * size.longest_token
    lattice = 0
    if size.lattice_sites:
        chunk = min(size.lattice_sites, LATTICE_CHUNK)
        # Temporaries of 1-16 bytes per site of a chunk (measured peak ~60); kept sites,
        # their concatenation, the velocities and their temporaries per disc.
        lattice = 96 * chunk + 80 * n
    placement = 128 * n_l
    # Positions relative to the origin, finiteness masks, the grid (cell of each disc,
    # sorted indices; cell_start and its running copy per cell).
    checks = 96 * n + 8 * (c + 1) + 64 * n_l
    load = file + scene + lattice + placement + checks + LOAD_OVERHEAD
    run = scene + simulation + simulation_build
    return {
        "per_disc": per_disc,
        "double_buffers": double_buffers,
        "local_buffers": local_buffers,
        "per_cell": per_cell,
        "large_discs": large_discs,
        "alignment": alignment,
        "simulation": simulation,
        "simulation_build": simulation_build,
        "scene": scene,
        "file": file,
        "lattice": lattice,
        "placement": placement,
        "checks": checks,
        "load": load,
        "run": run,
        "total": max(load, run),
    }


def longest_token(raw: bytes) -> int:
    """Length of the longest run of number-like characters in ``raw`` if it is 256 or more,
    else 0; a scan that allocates one match at a time."""
    return max((m.end() - m.start() for m in _LONG_TOKEN.finditer(raw)), default=0)


def parse_size(text: str, name: str = MEMORY_ENV) -> int:
    """Bytes from ``"2147483648"``, ``"2G"``, ``"500M"``, ``"1.5GiB"`` (K, M, G, T are
    powers of 1024); an :class:`~sim_tasks.errors.OptionError` naming ``name`` and the
    value otherwise."""

    match = _SIZE.match(text)
    if match is None:
        raise OptionError(f"{name} must be bytes or a size like 2G or 500M, got {text!r}")
    value = int(float(match.group(1)) * _UNITS[match.group(2).lower()])
    if value <= 0:
        raise OptionError(f"{name} must be more than 0 bytes, got {text!r}")
    return value


def available_memory() -> tuple[int | None, str]:
    """``(bytes, where from)``: MemAvailable from /proc/meminfo, else the free physical
    pages by ``os.sysconf``; ``(None, ...)`` when neither is known."""
    try:
        for line in MEMINFO.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024, "available (MemAvailable)"
    except (OSError, ValueError, IndexError):
        pass
    try:
        pages = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        if pages > 0:
            return pages, "available (free physical memory)"
    except (OSError, ValueError, AttributeError):
        pass
    return None, "available (unknown)"


def memory_limit(memory_limit_bytes: int | None = None) -> tuple[int | None, str]:
    """``(bytes, what it is)``: the least of the memory available, ``memory_limit_bytes``
    and ``HETSIM_MAX_MEMORY`` (the keyword replaces the variable). ``None`` bytes: no
    limit is known."""

    limit, source = available_memory()
    user, user_source = None, ""
    if memory_limit_bytes is not None:
        if (
            isinstance(memory_limit_bytes, bool)
            or not isinstance(memory_limit_bytes, int)
            or memory_limit_bytes <= 0
        ):
            raise OptionError(
                f"memory_limit_bytes must be a positive integer, got {memory_limit_bytes!r}"
            )
        user, user_source = memory_limit_bytes, "allowed by the memory limit given (--max-memory)"
    elif os.environ.get(MEMORY_ENV, "").strip():
        text = os.environ[MEMORY_ENV]
        user, user_source = parse_size(text), f"allowed by {MEMORY_ENV}={text.strip()}"
    if user is not None and (limit is None or user <= limit):
        return user, user_source
    return limit, source


def human(nbytes: int) -> str:
    """``7.45 GiB``: bytes in binary units, three significant figures (``~10^400 B`` past
    what a float holds)."""
    if nbytes >= 1 << 1000:
        return f"~10^{int(nbytes.bit_length() * 0.30103)} B"  # str() stops at 4300 digits
    value = float(nbytes)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if value < 1024 or unit == "PiB":
            return f"{value:.3g} {unit}" if unit != "B" else f"{int(value)} B"
        value /= 1024
    raise AssertionError("unreachable")


def exact(nbytes: int) -> str:
    """``34,706,143,376 bytes``, or :func:`human` past 10^24 bytes."""
    return f"{nbytes:,} bytes" if nbytes < 10**24 else human(nbytes)
