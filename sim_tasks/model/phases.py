"""The phases of the step with a second implementation, for a ``taskgraph.Placement``.

:data:`PLACEABLE_PHASES` names them with the side the seed runs each on;
``StepGraph(placeable=...)`` (``sim_tasks.model.stepgraph``) declares them ``any`` with
both versions: the small discs' GPU kernels beside ``kernels.small_cpu``'s numba
functions (:func:`small_cpu_version` wraps one as a task), the large discs' numba
functions beside large.cl's kernels (:func:`large_body`: which buffers those take for
the radii and masses). Both versions of a phase declare the same reads and writes.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from typing import Any

from kernels import small_cpu
from taskgraph import GraphError, In, Unused
from taskgraph.task import HandleArg

#: The phases with a second implementation, declared ``any`` when placement is asked
#: for, and the side the seed puts each on, in graph order: the small discs' on the GPU
#: (numba versions in ``kernels.small_cpu``), the large discs' on the CPU (OpenCL
#: versions in ``kernels/opencl/large.cl``).
PLACEABLE_PHASES = {
    "build_grid": "gpu",
    "collide_ll": "cpu",
    "collide_ss": "gpu",
    "integrate_small": "gpu",
    "integrate_large": "cpu",
}
#: The small-disc phases of :data:`PLACEABLE_PHASES` (all but the large discs').
SMALL_PHASES = ("build_grid", "collide_ss", "integrate_small")


def placeable_phases(placeable: bool | Collection[str]) -> frozenset[str]:
    """The phases ``StepGraph(placeable=...)`` declares ``any``: all of
    :data:`PLACEABLE_PHASES` for True, none for False, else the names given; raises
    ``GraphError`` naming one that has no second implementation."""
    if isinstance(placeable, bool):
        return frozenset(PLACEABLE_PHASES) if placeable else frozenset()
    if isinstance(placeable, str):
        placeable = [placeable]
    names = frozenset(placeable)
    for name in sorted(names):
        if name not in PLACEABLE_PHASES:
            raise GraphError(
                f"phase {name!r} has no second implementation (placeable phases: "
                f"{', '.join(PLACEABLE_PHASES)})"
            )
    return names


def large_body(compensated: bool) -> tuple[In, In | Unused, In]:
    """The large-disc kernels' radius, radius low part and mass arguments: the
    device-side copies when compensated, else the CPU's own arrays (already in the
    run's precision; the low part then ignored)."""
    if compensated:
        return In("rad_L_real"), In("rad_L_lo"), In("mass_L_real")
    return In("rad_L"), Unused("rad_L"), In("mass_L")


def small_cpu_version(steps: Any, name: str, calls: Sequence[Any]) -> Any:
    """The numba implementation (``kernels.small_cpu``) of GPU task ``name``, taking
    the kernel's own arguments (handles as host arrays), or None when it has none."""
    if name == "build_grid":
        inv_cell = steps.real.type(1.0 / steps.cell)
        w, h = int(steps.grid_w), int(steps.grid_h)
        # The GPU version's scratch: the "chunks" build's histogram rows, else the cell
        # counts (build_grid zeroes them first and leaves them zero).
        counts = "chunk_count" if "chunk_count" in steps.handles else "cell_count"

        def grid(ctx):
            small_cpu.build_grid(
                ctx["pos_s"], inv_cell, w, h, ctx["cell_of"], ctx[counts],
                ctx["cell_start"], ctx["sorted_idx"],
            )  # fmt: skip

        return grid
    if name not in ("collide_ss", "integrate_small"):
        return None
    (call,) = calls
    n, compensated = steps.scene.n_small, steps.compensated
    # The numba functions take the kernel's arguments without the disc count (a
    # range [lo, hi) instead) and with the COMPENSATED switch before the outputs.
    count_at, outputs = (3, 2) if name == "collide_ss" else (6, 5)
    args = list(call.args)
    del args[count_at]
    args.insert(len(args) - outputs, compensated)
    fn = small_cpu.collide_small if name == "collide_ss" else small_cpu.integrate_small

    def phase(ctx):
        fn(0, n, *[ctx[a.handle] if isinstance(a, HandleArg) else a for a in args])

    return phase
