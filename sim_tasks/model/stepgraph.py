"""The step graph from the scene alone: tasks, handles and kernel declarations, no device.

The step follows the seed's Figure 3 (Figure 2 is the same graph with one worker):

1. the GPU builds the small discs' grid (cell ids, counts, scan, scatter: grid.cl)
   while CPU workers compute Z-order keys and advance the block transition sort;
2. first sync: the large-small collision needs the grid;
3. the GPU computes small-small collision while CPU workers compute large-small
   collision (large discs in groups, one local force buffer per group), large-large
   collision, and merge the local buffers by slices of the small-disc range (with one
   worker there is one group, which writes the merged buffer itself);
4. second sync: the small-disc integration needs the merged force;
5. integration on both sides. The small-disc integration writes disc ``perm[q]`` to slot
   ``q``, which applies the sort at the one point where no other task reads the small
   discs' state. It writes the ``_next`` handles, which the executor swaps in between
   steps (double buffering, :data:`SMALL_STATE_SWAPS`): no copy kernel.

Only the phases a scene needs are built: no large discs, no large-disc tasks; sorting
off, no sort tasks; no shear, no shear term compiled.

:class:`StepGraph` builds all of it without OpenCL: the CPU tasks are complete (numba
functions, compiled at their first call), each GPU task is a list of :class:`KernelCall`
declarations whose arguments say their access mode once (``taskgraph.In``, ``Out``...),
its reads and writes derived from them (``taskgraph.kernel_access``). Binding the
kernels to a device is ``sim_tasks.model.simulation``'s step. The device's only say in
the graph is the shape of the grid build and the guard's reduction (:class:`DeviceLayout`):
the grid's kernels and scratch handles (``build_grid``'s writes) and the length of
``scan_sum``. A run records its layout, so that a replay rebuilds the same graph
(:meth:`DeviceLayout.recorded`).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

from kernels import large as large_k
from kernels import opencl as cl_kernels
from kernels import zorder
from kernels.grid_cpu import cell_side, grid_dims
from taskgraph import (
    DataStore,
    GraphError,
    In,
    InOut,
    Out,
    Placement,
    TaskGraph,
    Unused,
    default_cpu_workers,
    kernel_access,
    part,
    part_range,
)
from taskgraph.scheduler import describe_graph

from .contact import time_step
from .guard import check_state, energy_budget, guard_reads
from .layout import DeviceLayout, KernelCall, grid_calls, grid_scratch
from .phases import (
    PLACEABLE_PHASES,
    large_body,
    placeable_phases,
    small_cpu_version,
)
from .scene import Scene

NEAREST_CHUNK = 1024  # discs per work-group of the guard's nearest-distance reduction

#: The small discs' state is double-buffered: the integration writes the ``_next``
#: handles and the executor swaps them in between steps, so no copy kernel runs.
#: The positions' low parts swap too when compensated (:data:`LOW_PART_SWAP`).
SMALL_STATE_SWAPS = (("pos_s", "pos_s_next"), ("vel_s", "vel_s_next"), ("ids_s", "ids_s_next"))
LOW_PART_SWAP = ("pos_s_lo", "pos_s_lo_next")


def checked_workers(cpu_workers: Any) -> int:
    """``cpu_workers``, or the default for None; raises ``GraphError`` unless positive."""
    workers = default_cpu_workers() if cpu_workers is None else cpu_workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise GraphError(f"cpu_workers must be a positive integer, got {cpu_workers!r}")
    return workers


@dataclass(frozen=True)
class HandleSpec:
    """One handle of the data store: its shape, dtype and the value it starts with
    (``fill``, unless the initial state sets it: ``sim_tasks.model.state``)."""

    shape: tuple[int, ...]
    dtype: np.dtype
    fill: float = 0.0

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64)) * self.dtype.itemsize


def _unbound(ctx: Any) -> None:
    raise GraphError("this GPU task is not bound to a device (sim_tasks.model.simulation binds it)")


class StepGraph:
    """The step of ``scene`` as a task graph and its handles, built without a device.

    Args:
        scene: what to simulate.
        cpu_workers: CPU worker threads (and large-disc groups and merge slices); None
            for ``taskgraph.default_cpu_workers()``.
        compensate: in float32, carry each position's rounding error (``*_lo`` handles,
            see ``sim_tasks.model.simulation``). No effect in float64.
        layout: the device's shape of the grid build and the guard's reduction
            (:class:`DeviceLayout`); None: no device.
        placeable: declare the phases that have a second implementation
            (:data:`PLACEABLE_PHASES`) as ``any`` tasks, for a ``taskgraph.Placement`` to
            pin: True for all of them, or a collection of their names (the others stay
            pinned); False (default): the seed's hand placement, pinned as ever.

    Attributes:
        graph: the ``TaskGraph``; its GPU tasks' functions refuse to run until bound.
        kernels: each GPU task's :class:`KernelCall` list, in launch order.
        handles: each handle's :class:`HandleSpec`, in the data store's order.
        real: the run's float dtype; compensated: positions are compensated pairs.
        dt: time step (s); zeta: damping ratio; cell: grid cell side (m); grid_w,
            grid_h, n_cells: the grid; groups: large-disc groups; slices: merge slices.
        energy_budget: what the guard's energy check allows (None, guard off).
    """

    def __init__(
        self,
        scene: Scene,
        cpu_workers: int | None = None,
        compensate: bool = True,
        layout: DeviceLayout | None = None,
        placeable: bool | Collection[str] = False,
    ):
        workers = checked_workers(cpu_workers)
        self.placeable = placeable_phases(placeable)
        self.scene, self.cpu_workers = scene, workers
        self.layout = layout or DeviceLayout()
        self.real = np.dtype(np.float32 if scene.precision == "float32" else np.float64)
        self.compensated = bool(compensate) and self.real == np.float32
        self.dt = time_step(scene)
        self.zeta = scene.material.damping_ratio
        self.cell = cell_side(scene.small_radius)
        self.grid_w, self.grid_h = grid_dims(*scene.box_size, self.cell)
        self.n_cells = self.grid_w * self.grid_h
        self.scan_chunk = 0
        self.grid_rows = 0  # chunks of discs of the "chunks" grid build, one histogram row each
        if self.layout.shape == "chunks":
            self.scan_parts, self.scan_chunk = cl_kernels.chunk_plan(
                self.n_cells, self.layout.compute_units
            )
            self.grid_rows = cl_kernels.grid_rows(
                scene.n_small, self.layout.compute_units, self.n_cells
            )
        else:
            self.scan_parts = cl_kernels.n_scan_blocks(self.n_cells, self.layout.group)
        self.groups = min(workers, max(scene.n_large, 1))
        self.slices = workers
        self.energy_budget = energy_budget(scene) if scene.checks.guard else None
        self.handles = self._handle_specs()
        self.kernels: dict[str, tuple[KernelCall, ...]] = {}
        self.graph = TaskGraph(f"step:{scene.name}")
        self._build()

    def _handle_specs(self) -> dict[str, HandleSpec]:
        s, real, i32, u32 = self.scene, self.real, np.dtype(np.int32), np.dtype(np.uint32)
        n, n_l, groups = s.n_small, s.n_large, self.groups
        # Radii and masses live on the CPU only: float64 when compensating, since a
        # float32 radius alone is off by 1.9e-10 m at 4 mm, 0.2% of a stiff resting
        # overlap.
        body = np.dtype(np.float64) if self.compensated else real
        # The large-disc kernels take them in the run's precision, the radius as a pair
        # (large.cl): device-side copies, only where a large phase may run there.
        device_body = self.compensated and bool(self.placeable & {"collide_ll", "integrate_large"})
        # 3 radii: "no neighbour closer", what the collision kernel writes for none.
        far, chunks = 3.0 * s.small_radius, -(-n // NEAREST_CHUNK)
        shapes: dict[str, tuple[tuple[int, ...], np.dtype]] = {
            "pos_s": ((n, 2), real),
            "pos_s_lo": ((n, 2), real),
            "vel_s": ((n, 2), real),
            "ids_s": ((n,), i32),
            "pos_s_next": ((n, 2), real),
            "vel_s_next": ((n, 2), real),
            "ids_s_next": ((n,), i32),
            "perm": ((n,), i32),
            "zkeys": ((n,), u32),
            "cell_of": ((n,), i32),
            **grid_scratch(self.layout, n, self.n_cells, self.grid_rows),
            "cell_start": ((self.n_cells + 1,), i32),
            "scan_sum": ((self.scan_parts,), i32),  # per scanned range or block
            "sorted_idx": ((n,), i32),
            "force_ss": ((n, 2), real),
            "nearest_s": ((n,), real),
            "nearest_min": ((chunks,), real),
            "nearest_disc": ((chunks,), i32),
            "force_ls": ((n, 2), real),
            # One group writes the merged force directly; several need local buffers.
            "ls_local": ((groups if groups > 1 else 0, n, 2), real),
            "pos_L": ((n_l, 2), real),
            "pos_L_lo": ((n_l, 2), real),
            "vel_L": ((n_l, 2), real),
            "rad_L": ((n_l,), body),
            "mass_L": ((n_l,), body),
            "force_LL": ((n_l, 2), real),
            "force_LS_L": ((n_l, 2), real),
            "deepest_ls": ((groups,), np.dtype(np.float64)),
            # per large disc on the GPU, in element 0 on the CPU: the guard takes the max
            "deepest_ll": ((max(n_l, 1),), real),
        }
        if self.compensated:
            shapes["pos_s_lo_next"] = ((n, 2), real)
        if device_body:
            shapes.update(
                rad_L_real=((n_l,), real), rad_L_lo=((n_l,), real), mass_L_real=((n_l,), real)
            )
        fills = {"nearest_s": far, "nearest_min": far}
        return {k: HandleSpec(shape, dt, fills.get(k, 0.0)) for k, (shape, dt) in shapes.items()}

    def describe(self) -> dict[str, Any]:
        """The graph as ``taskgraph.scheduler.describe_graph`` writes it into a timeline,
        the handles' sizes from their specs."""
        description = describe_graph(self.graph, DataStore())
        description["handles"] = {
            name: [spec.nbytes, spec.shape[0] if spec.shape else 1]
            for name, spec in self.handles.items()
        }
        return description

    # -- the graph ---------------------------------------------------------------------
    def _build(self) -> None:
        s, g = self.scene, self.graph
        n, n_l = s.n_small, s.n_large
        if s.checks.guard:
            g.add_task(
                # First in the step: it checks the state the previous step left (its
                # positions, velocities and the contact depths its collisions measured)
                # on a worker while the device builds the grid, so it costs the step
                # next to nothing. The last step's state is checked after the run.
                "guard",
                lambda ctx: check_state(s, self.energy_budget, ctx, ctx.step - 1),
                "cpu",
                reads=guard_reads(s),
                cost_hint=5e-5,
            )
        if n:
            self._add_grid()
            if s.sort.enabled and s.sort.phases_per_step > 0:
                self._add_zsort()
        if n_l and n:
            self._add_large_small()
        if n_l >= 2:
            self._add_large_large()
        if n:
            self._add_small_small()
        if n_l and n and self.groups > 1:
            self._add_merge()
        if n:
            self._add_integrate_small()
        if n_l:
            self._add_integrate_large()

    def _add_gpu(self, name: str, calls: list[KernelCall], cost_hint: float) -> None:
        reads, writes = kernel_access(c.args for c in calls)
        self.kernels[name] = tuple(calls)
        cpu = small_cpu_version(self, name, calls) if name in self.placeable else None
        if cpu is None:
            self.graph.add_task(name, _unbound, "gpu", reads, writes, cost_hint=cost_hint)
            return
        impls = {"gpu": _unbound, "cpu": cpu}
        self.graph.add_task(name, None, "any", reads, writes, cost_hint=cost_hint, impls=impls)

    def _add_cpu(
        self,
        name: str,
        fn: Any,
        reads: list[str],
        writes: list[str],
        calls: list[KernelCall],
        cost_hint: float,
    ) -> None:
        """CPU task ``name``, or an ``any`` task with ``calls`` as its GPU version when
        ``name`` is placeable: its reads and writes those of both versions (a radius's
        float64 copy and its float32 pair, say), so that both sides declare the same."""
        if name not in self.placeable:
            self.graph.add_task(name, fn, "cpu", reads, writes, cost_hint=cost_hint)
            return
        gpu_reads, gpu_writes = kernel_access(c.args for c in calls)
        self.kernels[name] = tuple(calls)
        reads = list(dict.fromkeys([*reads, *gpu_reads]))
        writes = list(dict.fromkeys([*writes, *gpu_writes]))
        impls = {"gpu": _unbound, "cpu": fn}
        self.graph.add_task(name, None, "any", reads, writes, cost_hint=cost_hint, impls=impls)

    def hand_placement(self) -> Placement:
        """The seed's placement of the ``any`` tasks (each on the side it is pinned to
        without ``placeable``): the default a placed run starts from."""
        return Placement.of({name: PLACEABLE_PHASES[name] for name in self.graph.unplaced()})

    def _low(self, handle: str) -> In | Unused:
        """The positions' low part ``handle``: read when compensated, else ignored."""
        return In(handle) if self.compensated else Unused(handle)

    def _low_parts(self, *handles: str) -> list[str]:
        """``handles`` where the positions' low parts are in play, else none."""
        return list(handles) if self.compensated else []

    # -- GPU tasks -----------------------------------------------------------------------
    def _add_grid(self) -> None:
        calls = grid_calls(
            self.layout, self.scene.n_small, self.real.type(1.0 / self.cell), self.grid_w,
            self.grid_h, self.grid_rows, self.scan_parts, self.scan_chunk,
        )  # fmt: skip
        self._add_gpu("build_grid", calls, 5e-4)

    def _add_small_small(self) -> None:
        s, r, n, i32 = self.scene, self.real.type, self.scene.n_small, np.int32
        c_ss = 2.0 * self.zeta * np.sqrt(s.material.stiffness * s.small_mass / 2.0)
        args: tuple[Any, ...] = (
            In("pos_s"),
            self._low("pos_s_lo"),
            In("vel_s"),
            i32(n),
            In("cell_start"),
        )
        args += (In("sorted_idx"), r(1.0 / self.cell), i32(self.grid_w), i32(self.grid_h))
        args += (r(s.small_radius), self._radius_lo(), r(s.material.stiffness), r(c_ss))
        args += (r(s.material.shear), Out("force_ss"), Out("nearest_s"))
        self._add_gpu("collide_ss", [KernelCall("collide_small", args, n)], 2e-3)
        if s.checks.guard:
            # The guard reads per-chunk minima of the nearest-neighbour distances, a task
            # of their own: the guard then holds a few values, never an array collide_ss
            # writes, so the big kernel never waits for it. Each minimum's disc is stored
            # as its scene index, read before the integration re-sorts the slots.
            n_chunks = self.handles["nearest_min"].shape[0]
            args = (In("nearest_s"), In("ids_s"), i32(n), i32(NEAREST_CHUNK))
            args += (Out("nearest_min"), Out("nearest_disc"))
            if self.layout.shape == "chunks":
                local = cl_kernels.chunk_local_size(n_chunks, self.layout.compute_units)
                call = KernelCall("nearest_chunks", args, n_chunks, local=local)
            else:
                call = KernelCall("nearest_blocks", args, groups=n_chunks)
            self._add_gpu("nearest_chunks", [call], 2e-5)

    def _radius_lo(self) -> Any:
        """What the small radius in the run's precision misses (0 unless compensated)."""
        if not self.compensated:
            return self.real.type(0.0)
        return cl_kernels.wall_lows(self.scene.small_radius, *self.scene.box_size)[0]

    def _add_integrate_small(self) -> None:
        s, r, n = self.scene, self.real.type, self.scene.n_small
        m = s.small_mass
        c_wall = 2.0 * self.zeta * np.sqrt(s.material.stiffness * m)
        if self.compensated:
            lows = cl_kernels.wall_lows(s.small_radius, *s.box_size)
        else:
            lows = (r(0.0),) * 3
        args: tuple[Any, ...] = (In("pos_s"), self._low("pos_s_lo"), In("vel_s"), In("force_ss"))
        args += (In("force_ls"), In("perm"), np.int32(n), r(m), r(self.dt), r(s.gravity[0]))
        args += (r(s.gravity[1]), r(s.box_size[0]), r(s.box_size[1]), r(s.small_radius))
        args += (*lows, r(s.material.stiffness), r(c_wall), Out("pos_s_next"))
        # the plain kernel has no pos_s_lo_next: it gets pos_s_lo, and ignores it
        args += (Out("pos_s_lo_next") if self.compensated else Unused("pos_s_lo"),)
        args += (Out("vel_s_next"), In("ids_s"), Out("ids_s_next"))
        self._add_gpu("integrate_small", [KernelCall("integrate_small", args, n)], 3e-4)
        for a, b in SMALL_STATE_SWAPS + ((LOW_PART_SWAP,) if self.compensated else ()):
            self.graph.swap_after_step(a, b)

    # -- CPU tasks -----------------------------------------------------------------------
    def _add_zsort(self) -> None:
        s, g = self.scene, self.graph
        n, block, phases = s.n_small, s.sort.block, s.sort.phases_per_step
        inv_cell = 1.0 / self.cell
        parts = min(self.cpu_workers, n)
        for w in range(parts):
            lo, hi = part_range(n, w, parts)

            def keys(ctx, lo=lo, hi=hi):
                zorder.morton_keys(ctx["pos_s"], lo, hi, inv_cell, ctx["zkeys"])
                zorder.identity(ctx["perm"], lo, hi)

            writes = [part("zkeys", w, parts), part("perm", w, parts)]
            g.add_task(f"zsort_keys[{w}]", keys, "cpu", ["pos_s"], writes, cost_hint=1e-4)
        previous = [f"zsort_keys[{w}]" for w in range(parts)]
        for p in range(phases):
            current = []
            for w in range(parts):

                def phase(ctx, p=p, w=w):
                    parity = (ctx.step * phases + p) % 2
                    pairs = zorder.n_pairs(n, block, parity)
                    lo, hi = part_range(pairs, w, parts)
                    zorder.block_transition_phase(ctx["zkeys"], ctx["perm"], block, parity, lo, hi)

                name = f"zsort_phase{p}[{w}]"
                # Pairs of neighbouring blocks cross the parts' boundaries, so each phase
                # waits for every part of the phase before it.
                g.add_task(
                    name,
                    phase,
                    "cpu",
                    reads=[part("zkeys", w, parts)],
                    writes=[part("zkeys", w, parts), part("perm", w, parts)],
                    after=previous,
                    cost_hint=1e-4,
                )
                current.append(name)
            previous = current

    def _add_large_small(self) -> None:
        s, groups = self.scene, self.groups
        k, kt, zeta = s.material.stiffness, s.material.shear, self.zeta
        inv_cell, ms, rs = 1.0 / self.cell, s.small_mass, s.small_radius
        grid_w, grid_h = self.grid_w, self.grid_h
        reads = ["pos_L", *self._low_parts("pos_L_lo"), "vel_L", "rad_L", "mass_L", "pos_s"]
        reads += [*self._low_parts("pos_s_lo"), "vel_s", "cell_start", "sorted_idx"]
        for grp in range(groups):
            lo, hi = part_range(s.n_large, grp, groups)
            local = part("ls_local", grp, groups) if groups > 1 else "force_ls"

            def collide(ctx, grp=grp, lo=lo, hi=hi):
                out = ctx["ls_local"][grp] if groups > 1 else ctx["force_ls"]
                ctx["deepest_ls"][grp] = large_k.collide_large_small(
                    lo,
                    hi,
                    ctx["pos_L"],
                    ctx["pos_L_lo"],
                    ctx["vel_L"],
                    ctx["rad_L"],
                    ctx["mass_L"],
                    ctx["pos_s"],
                    ctx["pos_s_lo"],
                    ctx["vel_s"],
                    rs,
                    ms,
                    ctx["cell_start"],
                    ctx["sorted_idx"],
                    inv_cell,
                    grid_w,
                    grid_h,
                    k,
                    zeta,
                    kt,
                    out,
                    ctx["force_LS_L"],
                )

            writes = [local, part("force_LS_L", grp, groups), part("deepest_ls", grp, groups)]
            self.graph.add_task(f"collide_ls[{grp}]", collide, "cpu", reads, writes, cost_hint=1e-3)

    def _add_large_large(self) -> None:
        s, r = self.scene, self.real.type
        k, kt, zeta = s.material.stiffness, s.material.shear, self.zeta

        def collide(ctx):
            deepest = ctx["deepest_ll"]
            # the GPU version writes one value per disc: the rest zero, whoever ran before
            deepest[1:] = 0
            deepest[0] = large_k.collide_large_large(
                ctx["pos_L"],
                ctx["pos_L_lo"],
                ctx["vel_L"],
                ctx["rad_L"],
                ctx["mass_L"],
                k,
                zeta,
                kt,
                ctx["force_LL"],
            )

        reads = ["pos_L", *self._low_parts("pos_L_lo"), "vel_L", "rad_L", "mass_L"]
        writes = ["force_LL", "deepest_ll"]
        rad, rad_lo, mass = large_body(self.compensated)
        args: tuple[Any, ...] = (In("pos_L"), self._low("pos_L_lo"), In("vel_L"), rad, rad_lo, mass)
        args += (np.int32(s.n_large), r(k), r(zeta), r(kt), Out("force_LL"), Out("deepest_ll"))
        calls = [KernelCall("collide_large_large", args, s.n_large, program="large")]
        self._add_cpu("collide_ll", collide, reads, writes, calls, 2e-4)

    def _add_merge(self) -> None:
        n, slices = self.scene.n_small, self.slices
        for sl in range(slices):
            lo, hi = part_range(n, sl, slices)

            def merge(ctx, lo=lo, hi=hi):
                large_k.merge_local_forces(ctx["ls_local"], lo, hi, ctx["force_ls"])

            writes = [part("force_ls", sl, slices)]
            self.graph.add_task(f"merge[{sl}]", merge, "cpu", ["ls_local"], writes, cost_hint=2e-4)

    def _add_integrate_large(self) -> None:
        s = self.scene
        k, zeta, dt = s.material.stiffness, self.zeta, self.dt
        (gx, gy), (bw, bh) = s.gravity, s.box_size
        compensate = self.compensated

        def integrate(ctx):
            large_k.integrate_large(
                ctx["pos_L"],
                ctx["pos_L_lo"],
                ctx["vel_L"],
                ctx["force_LL"],
                ctx["force_LS_L"],
                ctx["mass_L"],
                ctx["rad_L"],
                dt,
                gx,
                gy,
                bw,
                bh,
                k,
                zeta,
                compensate,
            )

        reads = ["pos_L", *self._low_parts("pos_L_lo"), "vel_L", "mass_L", "rad_L"]
        reads += ["force_LL"] if s.n_large >= 2 else []
        reads += ["force_LS_L"] if s.n_small > 0 else []
        writes = ["pos_L", *self._low_parts("pos_L_lo"), "vel_L"]
        r = self.real.type
        rad, rad_lo, mass = large_body(self.compensated)
        (box_w, box_h), (box_w_lo, box_h_lo) = cl_kernels.split_real((bw, bh), self.real)
        if not compensate:
            box_w_lo = box_h_lo = r(0.0)
        low = InOut("pos_L_lo") if compensate else Unused("pos_L_lo")
        # A force no task writes (no large-large pairs, no small discs) stays zero.
        args: tuple[Any, ...] = (InOut("pos_L"), low, InOut("vel_L"), In("force_LL"))
        args += (In("force_LS_L"), mass, rad, rad_lo, np.int32(s.n_large), r(dt), r(gx), r(gy))
        args += (box_w, box_h, box_w_lo, box_h_lo, r(k), r(zeta))
        calls = [KernelCall("integrate_large", args, s.n_large, program="large")]
        self._add_cpu("integrate_large", integrate, reads, writes, calls, 5e-5)
