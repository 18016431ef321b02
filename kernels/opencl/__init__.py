"""OpenCL C kernels for the small discs, and the function that builds them.

Sources (concatenated in this order): common.cl (REAL types, cell coordinate,
pair and wall forces), grid.cl (uniform grid by counting sort: fill_int,
count_cells, scan_chunks, scan_chunk_sums, scan_add_offsets, scatter,
order_cells; the call sequence is documented at the top of grid.cl) and
small.cl (collide_small, integrate_small, nearest_chunks).

Host-side conventions: REAL2 buffers are contiguous (n, 2) numpy arrays of
float32 (real="float") or float64 (real="double"); int buffers are int32.
collide_small and integrate_small take a position's low part (pos_lo, REAL2) beside
it, used when built compensated and ignored otherwise (pass any REAL2 buffer of
the same size, e.g. zeros); their *_lo scalars likewise (:func:`wall_lows` computes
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

DEFAULT_SCAN_CHUNK = 256
"""Cells scanned serially per work item by scan_chunks (a sane default)."""

_SOURCE_NAMES = ("common.cl", "grid.cl", "small.cl")
_REAL_TYPES = {"float": ("float", "float2"), "double": ("double", "double2")}


def source_files():
    """Paths of the .cl sources, in the order build_program concatenates them."""
    here = Path(__file__).resolve().parent
    return [here / name for name in _SOURCE_NAMES]


def program_source():
    """The concatenated OpenCL C source (str)."""
    return "\n".join(path.read_text() for path in source_files())


def build_options(real="float", shear=False, compensated=False):
    """Compiler options (list of str) for build_program's settings.

    Never any fast-math option (-cl-fast-relaxed-math, -cl-unsafe-math-optimizations,
    -cl-finite-math-only): the compensated position's TwoSum relies on IEEE rounding
    and on the compiler not re-associating it.
    """
    if real not in _REAL_TYPES:
        raise ValueError(f"real must be 'float' or 'double', got {real!r}")
    if compensated and real != "float":
        raise ValueError(f"compensated positions are for real='float' only, got real={real!r}")
    scalar, vector = _REAL_TYPES[real]
    options = [f"-DREAL={scalar}", f"-DREAL2={vector}"]
    if real == "double":
        options.append("-DREAL_IS_DOUBLE")
    if shear:
        options.append("-DWITH_SHEAR")
    if compensated:
        options.append("-DCOMPENSATED")
    return options


def n_scan_chunks(n_cells, chunk=DEFAULT_SCAN_CHUNK):
    """Number of chunks (work items of scan_chunks, length of chunk_sum)."""
    return -(-int(n_cells) // int(chunk))


def build_program(ctx, real="float", shear=False, compensated=False):
    """Build the hetsim kernels for context ctx; returns a pyopencl.Program.

    real: "float" or "double" (REAL/REAL2 = float/float2 or double/double2;
    double needs cl_khr_fp64 on every device of ctx). shear: compile the viscous
    shear term (defines WITH_SHEAR). compensated (float only): positions are float
    pairs pos + pos_lo (defines COMPENSATED; see common.cl). No caching here: the
    caller keeps it.
    """
    options = build_options(real, shear, compensated)
    if real == "double":
        lacking = [d.name for d in ctx.devices if "cl_khr_fp64" not in d.extensions]
        if lacking:
            raise ValueError(f"real='double' needs cl_khr_fp64, missing on: {lacking}")
    return cl.Program(ctx, program_source()).build(options=options)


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
