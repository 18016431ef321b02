"""OpenCL C kernels for the small discs, and the function that builds them.

Sources (concatenated in this order): common.cl (REAL types, cell coordinate,
pair and wall forces), grid.cl (uniform grid by counting sort, in two shapes:
count_chunks, chunk_totals, chunk_scan, scatter_chunks; or count_cells,
scan_blocks, add_block_offsets, scatter, order_cells, with fill_int to zero the counts
once; the call sequences are documented at the top of grid.cl),
small.cl (collide_small, integrate_small) and reduce.cl (nearest_chunks or
nearest_blocks). A second program, :func:`build_large_program`, holds the large-disc
kernels: common.cl and large.cl (collide_large_large, integrate_large), the OpenCL
implementation of two phases kernels.large runs on CPU workers; :func:`split_real`
gives their float32 radius pairs and box lows.

The grid build and the guard's reduction come in two shapes with the same results
(shape_for picks one per device): "chunks", a serial loop per work item over a
chunk of the data, with a chunk count that follows the device's compute units
(chunk_plan for cells and reductions, grid_rows for the grid's chunks of discs),
for CPU devices, where a work-group barrier or a contended atomic costs more than
the loop it saves; and "blocks", atomics and work-group algorithms in local memory in groups of
exactly GROUP_SIZE work items (a build option chosen per device: group_size),
for GPUs. Element-wise kernels take any local size (local_size gives one from
the kernel's preferred multiple).

Host-side conventions: REAL2 buffers are contiguous (n, 2) numpy arrays of
float32 (real="float") or float64 (real="double"); int buffers are int32.
collide_small and integrate_small take a position's low part (pos_lo, REAL2) beside
it, used when built compensated and ignored otherwise (pass any REAL2 buffer of
the same size, e.g. zeros); their ``*_lo`` scalars likewise (:func:`wall_lows` computes
them: radius_lo for both, right_lo and top_lo for integrate_small).
Scalar arguments must be passed as numpy scalars of the kernel's type
(numpy.int32 for int, numpy.float32 / numpy.float64 for REAL), or fixed once
with Kernel.set_scalar_arg_dtypes. Every kernel takes its size explicitly and
ignores work items past it, so any global size >= that size works.

Building is all this module does: it keeps no state, so the caller caches the
Program (and its Kernel objects) per context.
"""

from pathlib import Path

import numpy as np
import pyopencl as cl

SCAN_ITEMS = 4
"""Cells each work item of scan_blocks sums (grid.cl's SCAN_ITEMS)."""
MAX_GROUP_SIZE = 256
"""The largest GROUP_SIZE chosen: a block of 1,024 cells per scan group."""
CHUNKS_PER_UNIT = 32
"""Chunks of the "chunks" shape per compute unit: 64 on a 2-core CPU device, where
that beat 16 and 544 chunks (docs/gpus.md)."""
GROUPS_PER_UNIT = 8
"""Work-groups per compute unit of a "chunks" launch (its local size follows)."""

_SOURCE_NAMES = ("common.cl", "grid.cl", "small.cl", "reduce.cl")
_LARGE_SOURCE_NAMES = ("common.cl", "large.cl")
_REAL_TYPES = {"float": ("float", "float2"), "double": ("double", "double2")}


def source_files():
    """Paths of the .cl sources, in the order build_program concatenates them."""
    here = Path(__file__).resolve().parent
    return [here / name for name in _SOURCE_NAMES]


def program_source():
    """The concatenated OpenCL C source (str)."""
    return "\n".join(path.read_text() for path in source_files())


def large_source_files():
    """Paths of the large-disc program's .cl sources, in build_large_program's order."""
    here = Path(__file__).resolve().parent
    return [here / name for name in _LARGE_SOURCE_NAMES]


def build_options(real="float", shear=False, group=MAX_GROUP_SIZE, compensated=False):
    """Compiler options (list of str) for build_program's settings.

    Never any fast-math option (-cl-fast-relaxed-math, -cl-unsafe-math-optimizations,
    -cl-finite-math-only): the compensated position's TwoSum relies on IEEE rounding
    and on the compiler not re-associating it.
    """
    if real not in _REAL_TYPES:
        raise ValueError(f"real must be 'float' or 'double', got {real!r}")
    if group < 1 or group & (group - 1):
        raise ValueError(f"group must be a power of two, got {group!r}")
    if compensated and real != "float":
        raise ValueError(f"compensated positions are for real='float' only, got real={real!r}")
    scalar, vector = _REAL_TYPES[real]
    options = [f"-DREAL={scalar}", f"-DREAL2={vector}", f"-DGROUP_SIZE={int(group)}"]
    if real == "double":
        options.append("-DREAL_IS_DOUBLE")
    if shear:
        options.append("-DWITH_SHEAR")
    if compensated:
        options.append("-DCOMPENSATED")
    return options


def group_size(devices):
    """GROUP_SIZE for devices (pyopencl Devices): the largest power of two up to
    MAX_GROUP_SIZE that every device takes in one work-group."""
    most = min(MAX_GROUP_SIZE, *(int(d.max_work_group_size) for d in devices))
    return 1 << (most.bit_length() - 1)


def shape_for(device):
    """ "blocks" for a GPU or accelerator (a pyopencl Device), else "chunks"."""
    if device.type & (cl.device_type.GPU | cl.device_type.ACCELERATOR):
        return "blocks"
    return "chunks"


def chunk_plan(length, compute_units):
    """(chunks, chunk): a "chunks" launch over length items, CHUNKS_PER_UNIT chunks
    per compute unit (fewer when length is small), chunk items each."""
    chunks = max(1, min(int(length), CHUNKS_PER_UNIT * max(1, int(compute_units))))
    chunk = -(-int(length) // chunks)
    return -(-int(length) // chunk), chunk


GRID_ROW_ENTRIES = 1 << 22
"""The most cell counts the "chunks" grid build keeps in all (16 MiB of ints): a box of
many cells gets fewer rows (at least one) rather than a histogram per compute unit."""


def grid_rows(n, compute_units, n_cells):
    """Chunks of discs of the "chunks" grid build (count_chunks, scatter_chunks): one
    per compute unit, at most one per disc and at most GRID_ROW_ENTRIES cells in all, at
    least one. Each is a histogram row of every cell, zeroed and scanned at every build,
    so more rows than units cost more than the balance they buy."""
    by_memory = GRID_ROW_ENTRIES // max(1, int(n_cells))
    return max(1, min(int(n), int(compute_units), by_memory))


def chunk_local_size(chunks, compute_units):
    """Local size of a "chunks" launch of chunks work items: GROUPS_PER_UNIT
    work-groups per compute unit, so that every unit gets work."""
    return max(1, int(chunks) // (GROUPS_PER_UNIT * max(1, int(compute_units))))


def n_scan_blocks(n_cells, group=MAX_GROUP_SIZE):
    """Work-groups of scan_blocks and add_block_offsets (the length of block_sum)."""
    return -(-int(n_cells) // (int(group) * SCAN_ITEMS))


def local_size(kernel, device, target=128):
    """Local size for a 1-D element-wise launch of kernel on device: the largest
    multiple of the kernel's preferred work-group size multiple that is at most
    target and the kernel's own work-group limit (at least that multiple, or the
    limit when the limit is smaller)."""
    info = cl.kernel_work_group_info
    multiple = max(
        1, int(kernel.get_work_group_info(info.PREFERRED_WORK_GROUP_SIZE_MULTIPLE, device))
    )
    most = int(kernel.get_work_group_info(info.WORK_GROUP_SIZE, device))
    if multiple > most:
        return most
    return max(multiple, min(target, most) // multiple * multiple)


def build_program(ctx, real="float", shear=False, compensated=False):
    """Build the hetsim kernels for context ctx; returns a pyopencl.Program.

    real: "float" or "double" (REAL/REAL2 = float/float2 or double/double2;
    double needs cl_khr_fp64 on every device of ctx). shear: compile the viscous
    shear term (defines WITH_SHEAR). GROUP_SIZE is group_size(ctx.devices).
    compensated (float only): positions are float pairs pos + pos_lo (defines
    COMPENSATED; see common.cl). No caching here: the caller keeps it.
    """
    return _build(ctx, program_source(), real, shear, compensated)


def build_large_program(ctx, real="float", shear=False, compensated=False):
    """Build the large-disc kernels (common.cl + large.cl) for context ctx; a
    pyopencl.Program. Settings, checks and options as for build_program; no caching."""
    source = "\n".join(path.read_text() for path in large_source_files())
    return _build(ctx, source, real, shear, compensated)


def _build(ctx, source, real, shear, compensated):
    """``source`` built for ``ctx`` with hetsim's options; double needs cl_khr_fp64 on
    every device of ``ctx``."""
    options = build_options(real, shear, group_size(ctx.devices), compensated)
    if real == "double":
        lacking = [d.name for d in ctx.devices if "cl_khr_fp64" not in d.extensions]
        if lacking:
            raise ValueError(f"real='double' needs cl_khr_fp64, missing on: {lacking}")
    return cl.Program(ctx, source).build(options=options)


def split_real(values, dtype=np.float32):
    """``(hi, lo)`` of float64 values (any shape) in dtype: hi the rounded values, lo what
    they miss, rounded too (zeros for float64). The radius pair (rad, rad_lo) and the box
    lows (box_w_lo, box_h_lo) of large.cl's kernels."""
    exact = np.asarray(values, dtype=np.float64)
    hi = exact.astype(dtype)
    return hi, (exact - hi).astype(dtype)


def wall_lows(radius, box_w, box_h):
    """integrate_small's ``(radius_lo, right_lo, top_lo)`` float32 scalars.

    The kernel holds radius, box_w, box_h (length) as float32 and forms the right and
    top limits of a centre as box_w - radius, box_h - radius in float32; each low part
    is what those float32 values miss of the float64 ones.
    """
    r32, w32, h32 = np.float32(radius), np.float32(box_w), np.float32(box_h)
    radius_lo = np.float32(float(radius) - float(r32))
    right_lo = np.float32((float(box_w) - float(radius)) - float(w32 - r32))
    top_lo = np.float32((float(box_h) - float(radius)) - float(h32 - r32))
    return radius_lo, right_lo, top_lo
