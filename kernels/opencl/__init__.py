"""OpenCL C kernels for the small discs, and the function that builds them.

Sources (concatenated in this order): common.cl (REAL types, cell coordinate,
pair and wall forces), grid.cl (uniform grid by counting sort: fill_int,
count_cells, scan_chunks, scan_chunk_sums, scan_add_offsets, scatter,
order_cells; the call sequence is documented at the top of grid.cl) and
small.cl (collide_small, integrate_small, nearest_chunks).

Host-side conventions: REAL2 buffers are contiguous (n, 2) numpy arrays of
float32 (real="float") or float64 (real="double"); int buffers are int32.
Scalar arguments must be passed as numpy scalars of the kernel's type
(numpy.int32 for int, numpy.float32 / numpy.float64 for REAL), or fixed once
with Kernel.set_scalar_arg_dtypes. Every kernel takes its size explicitly and
ignores work items past it, so any global size >= that size works.

Building is all this module does: it keeps no state, so the caller caches the
Program (and its Kernel objects) per context.
"""

from pathlib import Path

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


def build_options(real="float", shear=False):
    """Compiler options (list of str) for build_program's real and shear settings."""
    if real not in _REAL_TYPES:
        raise ValueError(f"real must be 'float' or 'double', got {real!r}")
    scalar, vector = _REAL_TYPES[real]
    options = [f"-DREAL={scalar}", f"-DREAL2={vector}"]
    if real == "double":
        options.append("-DREAL_IS_DOUBLE")
    if shear:
        options.append("-DWITH_SHEAR")
    return options


def n_scan_chunks(n_cells, chunk=DEFAULT_SCAN_CHUNK):
    """Number of chunks (work items of scan_chunks, length of chunk_sum)."""
    return -(-int(n_cells) // int(chunk))


def build_program(ctx, real="float", shear=False):
    """Build the hetsim kernels for context ctx; returns a pyopencl.Program.

    real: "float" or "double" (REAL/REAL2 = float/float2 or double/double2;
    double needs cl_khr_fp64 on every device of ctx). shear: compile the viscous
    shear term (defines WITH_SHEAR). No caching here: the caller keeps it.
    """
    options = build_options(real, shear)
    if real == "double":
        lacking = [d.name for d in ctx.devices if "cl_khr_fp64" not in d.extensions]
        if lacking:
            raise ValueError(f"real='double' needs cl_khr_fp64, missing on: {lacking}")
    return cl.Program(ctx, program_source()).build(options=options)
