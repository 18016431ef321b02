"""What results may differ by on each kind of OpenCL device (tests/devices.py runs tests
on each device found).

Tolerances by device kind (``ulp_factor``): PoCL compiles with LLVM for the host CPU,
which rounds float32 ``sqrt`` and division correctly and (here) does not contract
``a * b + c`` into an FMA. OpenCL lets a GPU compiler contract (``FP_CONTRACT`` is on by
default) and allows up to 3 ulp for single-precision ``sqrt`` and 2.5 ulp for
division (OpenCL C 1.2, section 7.4), so float32 bounds that count ulps of round-off
are 3 times wider on a GPU. float64 operations are correctly rounded on both, but FMA
contraction still moves the last bit: float64 bounds get the same factor.
"""

from __future__ import annotations

import pytest


def kind(device) -> str:
    """``gpu`` or ``cpu``: which tolerance row of the module docstring applies."""
    return "gpu" if device.is_gpu else "cpu"


def ulp_factor(device) -> float:
    """How many times wider a round-off bound is on ``device`` (module docstring)."""
    return 3.0 if kind(device) == "gpu" else 1.0


def need_fp64(device) -> None:
    """Skip the calling test where ``device`` has no float64 (``cl_khr_fp64``)."""
    if not device.fp64:
        pytest.skip(f"{device.name} has no cl_khr_fp64: float64 kernels cannot build")
