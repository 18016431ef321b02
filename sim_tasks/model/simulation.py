"""The coupled simulation as a task graph: small discs on OpenCL, large discs on CPU workers.

The step follows the seed's Figure 3 (Figure 2 is the same graph with one worker):

1. the GPU builds the small discs' grid (cell ids, count, scan, scatter, in-cell sort)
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
   steps (double buffering, ``SMALL_STATE_SWAPS``): no copy kernel.

Only the phases a scene needs are built: no large discs, no large-disc tasks; sorting
off, no sort tasks; no shear, no shear term compiled.

In float32 every position is a compensated pair: ``pos_s`` + ``pos_s_lo`` (and
``pos_L`` + ``pos_L_lo``), the float32 value and the rounding error it carries, so a
step far under an ulp of the coordinate (6e-8 m at 0.6 m) is kept, not lost. Grid cells
and sort keys come from the value alone; contacts, walls and the integration use both.
In float64 the low parts stay zero and no kernel reads them.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from kernels import guard as guard_k
from kernels import large as large_k
from kernels import opencl as cl_kernels
from kernels import zorder
from kernels.contact import damping_ratio_from_restitution
from kernels.grid_cpu import grid_dims
from taskgraph import (
    AfterStep,
    DataStore,
    GraphError,
    Observer,
    SerialExecutor,
    TaskFailed,
    TaskGraph,
    ThreadedExecutor,
    default_cpu_workers,
    gpu_only_handles,
    open_device,
    part,
    part_range,
    policy_for,
    resolve_mode,
)
from taskgraph.memory import MODES

from ..errors import CheckpointError
from .contact import time_step
from .guard import ENERGY_CHECK_EVERY, GuardError, check_energy, energy_budget
from .scene import Scene, SceneError

#: The handles that carry a simulation from one step to the next: a checkpoint.
STATE_HANDLES = ("pos_s", "pos_s_lo", "vel_s", "ids_s", "pos_L", "pos_L_lo", "vel_L")

#: Memory modes (``taskgraph.memory.MODES``; ``policy_for`` gives each its policy):
#: ``shared`` is the seed's APU mode by the best mechanism the device has (fine-grained
#: SVM, else mapped buffers), only where the device has zero-copy memory; ``mapped``
#: forces mapped buffers (which copy on a discrete GPU); ``copy`` copies explicitly.
NEAREST_CHUNK = 1024  # discs per work-group of the guard's nearest-distance reduction


class Simulation:
    """A scene, its data on a device, and its step graph.

    Args:
        scene: what to simulate.
        cpu_workers: CPU worker threads (and large-disc groups and merge slices).
        device: a ``taskgraph.Device``; opened automatically when the scene has small discs.
        mode: memory mode (:data:`MODES`): ``shared`` (zero-copy memory, as on an APU:
            fine-grained SVM where the device offers it, else buffers mapped for CPU
            access; refused on a device without host-unified memory), ``mapped``
            (buffers mapped for CPU access: zero-copy where the memory is unified, a
            copy per map on a discrete GPU) or ``copy`` (device buffers and explicit
            copies: a discrete GPU). None: ``shared`` where the device has zero-copy
            memory, else ``copy`` (:attr:`mode_reason` says which and why).
        compensate: in float32, carry each position's rounding error (the ``*_lo``
            handles; see the module docstring). ``False`` gives the plain float32 path
            of before, kept to measure what the compensation costs. No effect in
            float64.

    Attributes:
        data: the ``DataStore``: small discs ``pos_s``, ``vel_s`` (n, 2) in m and m/s
            relative to the box origin, ``ids_s`` (n,) the scene index of each slot; large
            discs ``pos_L``, ``vel_L`` (n_large, 2), ``rad_L``, ``mass_L``; the positions'
            low parts ``pos_s_lo``, ``pos_L_lo`` (same shapes, m; zero unless
            ``compensated``); grid and force buffers.
        compensated: whether positions are compensated pairs (float32 and
            ``compensate``).
        graph: the step's ``TaskGraph``.
        mode: the memory mode it runs in; mode_reason: why (one line).
        dt: time step in s.
        steps_done: completed steps.
    """

    def __init__(
        self,
        scene: Scene,
        cpu_workers: int | None = None,
        device: Any = None,
        mode: str | None = None,
        compensate: bool = True,
    ):
        if mode is not None and mode not in MODES:
            raise GraphError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        workers = default_cpu_workers() if cpu_workers is None else cpu_workers
        if not isinstance(workers, int) or workers < 1:
            raise GraphError(f"cpu_workers must be a positive integer, got {cpu_workers!r}")
        self.scene = scene
        self.cpu_workers = workers
        self.real = np.dtype(np.float32 if scene.precision == "float32" else np.float64)
        self.compensated = bool(compensate) and self.real == np.float32
        self.dt = time_step(scene)
        self.zeta = damping_ratio_from_restitution(scene.material.restitution)
        if device is None and scene.n_small:
            device = open_device()
        self.device = device
        if device is not None and self.real == np.float64 and not device.fp64:
            raise SceneError(
                f"precision = 'float64' needs cl_khr_fp64, which {device.name} lacks: "
                "use float32, or another device ('hetsim devices' lists them)"
            )
        self.mode, self.mode_reason = resolve_mode(mode, device)
        # The scan's and the guard reduction's shape (kernels.opencl.shape_for): serial
        # chunks on a CPU device, work-groups in local memory on a GPU.
        self.shape = cl_kernels.shape_for(device.cl_device) if device is not None else "chunks"
        self.group = cl_kernels.group_size([device.cl_device]) if device is not None else 1
        self.compute_units = device.cl_device.max_compute_units if device is not None else 1
        self.steps_done = 0
        self._scratch_dirty = False  # a failed run may leave the grid's counts non-zero
        # A hair over the diameter: touching discs on a cell border stay neighbours
        # despite rounding of the cell coordinate.
        self.cell = 2.0 * scene.small_radius * (1.0 + 1e-3)
        self.grid_w, self.grid_h = grid_dims(*scene.box_size, self.cell)
        self.n_cells = self.grid_w * self.grid_h
        if self.shape == "chunks":
            self.scan_parts, self.scan_chunk = cl_kernels.chunk_plan(
                self.n_cells, self.compute_units
            )
        else:
            self.scan_parts = cl_kernels.n_scan_blocks(self.n_cells, self.group)
        self.groups = min(workers, max(scene.n_large, 1))
        self.slices = workers
        self.data = self._initial_data()
        # What the guard's energy check allows, from the initial state (sim_tasks.model.guard).
        self.energy_budget = energy_budget(scene) if scene.checks.guard else None
        # Kernel arguments are bound at the first launch, so the graph can be built
        # first: the handles only its GPU tasks use then stay on the device, unmapped.
        self.graph = build_step_graph(self)
        if device is not None:
            self.data.attach(
                policy_for(self.mode, device), device_only=gpu_only_handles(self.graph)
            )

    # -- data ----------------------------------------------------------------------
    def _initial_data(self) -> DataStore:
        s, real = self.scene, self.real
        origin = np.asarray(s.box_origin)
        pos_s = s.small_pos - origin
        vel_s = s.small_vel.copy()
        ids = np.arange(s.n_small, dtype=np.int32)
        if s.sort.enabled and s.n_small:
            # Start in Z-order; the incremental sort then only has to keep it so.
            keys = np.zeros(s.n_small, np.uint32)
            zorder.morton_keys(pos_s.astype(real), 0, s.n_small, 1.0 / self.cell, keys)
            order = np.argsort(keys, kind="stable")
            pos_s, vel_s, ids = pos_s[order], vel_s[order], ids[order]
        n, n_l = s.n_small, s.n_large
        pos_s, pos_s_lo = self._split(pos_s)
        pos_L, pos_L_lo = self._split(s.large_pos - origin)
        # Radii and masses live on the CPU only: float64 when compensating, since a
        # float32 radius alone is off by 1.9e-10 m at 4 mm, 0.2% of a stiff resting
        # overlap.
        body = np.float64 if self.compensated else real
        arrays = {
            "pos_s": pos_s,
            "pos_s_lo": pos_s_lo,
            "vel_s": vel_s.astype(real),
            "ids_s": ids,
            "pos_s_next": np.zeros((n, 2), real),
            "vel_s_next": np.zeros((n, 2), real),
            "ids_s_next": np.zeros(n, np.int32),
            "perm": np.arange(n, dtype=np.int32),
            "zkeys": np.zeros(n, np.uint32),
            "cell_of": np.zeros(n, np.int32),
            "rank_in_cell": np.zeros(n, np.int32),
            "cell_count": np.zeros(self.n_cells, np.int32),
            "cell_start": np.zeros(self.n_cells + 1, np.int32),
            "scan_sum": np.zeros(self.scan_parts, np.int32),  # per scanned chunk or block
            "scattered_idx": np.zeros(n, np.int32),
            "sorted_idx": np.zeros(n, np.int32),
            "force_ss": np.zeros((n, 2), real),
            # 3 radii: "no neighbour closer", what the collision kernel writes for none.
            "nearest_s": np.full(n, 3.0 * s.small_radius, real),
            "nearest_min": np.full(-(-n // NEAREST_CHUNK), 3.0 * s.small_radius, real),
            "nearest_disc": np.zeros(-(-n // NEAREST_CHUNK), np.int32),
            "force_ls": np.zeros((n, 2), real),
            # One group writes the merged force directly; several need local buffers.
            "ls_local": np.zeros((self.groups if self.groups > 1 else 0, n, 2), real),
            "pos_L": pos_L,
            "pos_L_lo": pos_L_lo,
            "vel_L": s.large_vel.astype(real),
            "rad_L": s.large_radii.astype(body),
            "mass_L": s.large_masses.astype(body),
            "force_LL": np.zeros((n_l, 2), real),
            "force_LS_L": np.zeros((n_l, 2), real),
            "deepest_ls": np.zeros(self.groups, np.float64),
            "deepest_ll": np.zeros(1, np.float64),
        }
        if self.compensated:
            arrays["pos_s_lo_next"] = np.zeros((n, 2), real)
        return DataStore(arrays)

    def _split(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Float64 positions (n, 2) as the stored pair ``(pos, pos_lo)``: the value in the
        run's precision and, when compensated, what it misses of ``pos`` (else zeros)."""
        hi = pos.astype(self.real)
        if not self.compensated:
            return hi, np.zeros_like(hi)
        return hi, (pos - hi).astype(self.real)

    def state(self) -> dict[str, np.ndarray]:
        """Positions and velocities in float64, absolute, in the scene's disc order:
        ``small_pos``, ``small_vel`` (n, 2), ``large_pos``, ``large_vel`` (n_large, 2).
        Positions are value plus low part (``pos_s + pos_s_lo``), summed in float64."""
        read, origin = self.data.read, np.asarray(self.scene.box_origin)
        small_pos = np.empty((self.scene.n_small, 2))
        small_vel = np.empty((self.scene.n_small, 2))
        ids = read("ids_s")
        small_pos[ids] = read("pos_s").astype(np.float64) + read("pos_s_lo")
        small_vel[ids] = read("vel_s")
        large_pos = read("pos_L").astype(np.float64) + read("pos_L_lo")
        return {
            "small_pos": small_pos + origin,
            "small_vel": small_vel,
            "large_pos": large_pos + origin,
            "large_vel": read("vel_L").astype(np.float64),
        }

    # -- checkpoints ---------------------------------------------------------------
    def fingerprint(self) -> dict[str, Any]:
        """What a checkpoint must agree on to continue this simulation bit for bit."""
        s = self.scene
        return {
            "scene": s.name,
            "n_small": s.n_small,
            "n_large": s.n_large,
            "dt": self.dt,
            "precision": s.precision,
            "compensated": self.compensated,
            "box": [*s.box_size, *s.box_origin],
            "gravity": list(s.gravity),
            "material": [
                s.material.stiffness,
                s.material.restitution,
                s.material.density,
                s.material.shear,
            ],
            "small_radius": s.small_radius,
            "large_radii": hashlib.sha256(s.large_radii.tobytes()).hexdigest(),
            "sort": [s.sort.enabled, s.sort.phases_per_step, s.sort.block],
        }

    def save_checkpoint(self, path: str | Path) -> Path:
        """Write the state after ``steps_done`` steps to ``path`` (``.npz``), atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        # Any: numpy's stub would read an array named allow_pickle as that flag.
        arrays: dict[str, Any] = {name: self.data.read(name) for name in STATE_HANDLES}
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                step=np.int64(self.steps_done),
                fingerprint=json.dumps(self.fingerprint(), sort_keys=True),
                **arrays,
            )
        os.replace(tmp, path)
        return path

    def load_checkpoint(self, path: str | Path) -> int:
        """Continue from a checkpoint written by :meth:`save_checkpoint`; returns its step.

        Raises:
            CheckpointError: the file is missing, unreadable or damaged, was written for
                another configuration (the differing fields are named), or holds a step
                or arrays this simulation cannot take (the array, its shape and dtype,
                and the expected ones are named).
        """
        where = f"checkpoint {str(path)!r}"
        try:
            with np.load(path) as z:
                stored = json.loads(str(z["fingerprint"]))
                arrays = {name: z[name] for name in STATE_HANDLES}
                step_array = z["step"]
        except FileNotFoundError:
            raise CheckpointError(f"{where} does not exist") from None
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            reason = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            raise CheckpointError(f"{where} is not a hetsim checkpoint: {reason}") from None
        if not isinstance(stored, dict):
            raise CheckpointError(
                f"{where} is not a hetsim checkpoint: its fingerprint is not a table"
            )
        mine = json.loads(json.dumps(self.fingerprint(), sort_keys=True))
        differ = sorted(k for k in set(mine) | set(stored) if mine.get(k) != stored.get(k))
        if differ:
            detail = "; ".join(
                f"{k}: checkpoint {stored.get(k)!r}, run {mine.get(k)!r}" for k in differ
            )
            raise CheckpointError(f"{where} belongs to another configuration ({detail})")
        if step_array.shape != () or step_array.dtype.kind not in "iu" or int(step_array) < 0:
            raise CheckpointError(
                f"{where}: step must be a non-negative integer, got {step_array.tolist()!r}"
            )
        for name in STATE_HANDLES:
            want, got = self.data[name], arrays[name]
            if got.shape != want.shape or got.dtype != want.dtype:
                raise CheckpointError(
                    f"{where}: {name} is {got.dtype}{list(got.shape)}, this scene needs "
                    f"{want.dtype}{list(want.shape)}"
                )
        for name in STATE_HANDLES:
            self.data.write(name, arrays[name])
        self.steps_done = int(step_array)
        return self.steps_done

    # -- running -------------------------------------------------------------------
    def run(
        self,
        steps: int,
        observer: Observer | Sequence[Observer] | None = None,
        serial: bool = False,
        stop: threading.Event | None = None,
    ) -> None:
        """Advance ``steps`` steps on the threaded executor (or the serial one).

        ``observer`` is one observer or a sequence of them (recording, progress,
        checkpointing: ``taskgraph.AfterStep(fn)`` makes one of a ``fn(step)``); their
        ``on_step_end`` runs after each step, in order, once :attr:`steps_done` counts
        that step, and an exception from it stops the run there. Setting ``stop`` (from a
        signal handler, say) ends the run after the step in flight; :attr:`steps_done`
        then says how far it got."""
        meta = {
            "scene": self.scene.name,
            "mode": self.mode,
            "cpu_workers": self.cpu_workers,
            "dt": self.dt,
            "particles": {"small": self.scene.n_small, "large": self.scene.n_large},
        }
        if self._scratch_dirty and self.scene.n_small:
            self.data.write("cell_count", 0)

        def count(step: int) -> None:
            self.steps_done = step + 1

        given = (
            [] if observer is None else [observer] if isinstance(observer, Observer) else observer
        )
        observers = [AfterStep(count), *given]
        executor: SerialExecutor | ThreadedExecutor
        if serial:
            executor = SerialExecutor(self.device, observers)
        else:
            executor = ThreadedExecutor(self.cpu_workers, self.device, observers)
        try:
            self._scratch_dirty = True  # until the run has ended well
            executor.run(
                self.graph,
                self.data,
                steps,
                meta=meta,
                first_step=self.steps_done,
                stop=stop,
            )
            self._scratch_dirty = False
            if steps:
                self.check()
        except TaskFailed as exc:
            if isinstance(exc.__cause__, GuardError):
                self._name_disc(exc.__cause__)
            raise
        except GuardError as exc:
            self._name_disc(exc)
            raise

    def check(self) -> None:
        """Run the guard on the current state (after ``steps_done`` steps), from the
        calling thread; raises :class:`GuardError`. Does nothing with the guard off."""
        if not self.scene.checks.guard:
            return
        try:
            arrays = {n: self.data.read(n) for n in _guard_reads(self.scene)}
            guard_check(self, arrays, self.steps_done - 1, energy=True)
        except GuardError as exc:
            self._name_disc(exc)
            raise

    def _name_disc(self, error: GuardError) -> None:
        """Put the scene index of the failing disc in the guard's message."""
        if error.disc is not None:
            return
        if error.body == "small" and error.slot >= 0:
            error.name_disc(int(self.data.read("ids_s")[error.slot]))
        elif error.body == "large" and error.slot >= 0:
            error.name_disc(error.slot)


def build_step_graph(sim: Simulation) -> TaskGraph:
    """The step's tasks for ``sim``'s scene (see the module docstring)."""
    s = sim.scene
    g = TaskGraph(f"step:{s.name}")
    n, n_l = s.n_small, s.n_large
    workers = sim.cpu_workers
    if s.checks.guard:
        _add_guard(sim, g)
    if n:
        _add_grid(sim, g)
        if s.sort.enabled and s.sort.phases_per_step > 0:
            _add_zsort(sim, g, workers)
    if n_l and n:
        _add_large_small(sim, g)
    if n_l >= 2:
        _add_large_large(sim, g)
    if n:
        _add_small_small(sim, g)
    if n_l and n and sim.groups > 1:
        _add_merge(sim, g)
    if n:
        _add_integrate_small(sim, g)
    if n_l:
        _add_integrate_large(sim, g)
    return g


# -- GPU tasks ---------------------------------------------------------------------------
#: The small discs' state is double-buffered: the integration writes the ``_next``
#: handles and the executor swaps them in between steps, so no copy kernel runs.
#: The positions' low parts swap too when compensated (:data:`LOW_PART_SWAP`).
SMALL_STATE_SWAPS = (("pos_s", "pos_s_next"), ("vel_s", "vel_s_next"), ("ids_s", "ids_s_next"))
LOW_PART_SWAP = ("pos_s_lo", "pos_s_lo_next")
_SWAPPED = {h for pair in (*SMALL_STATE_SWAPS, LOW_PART_SWAP) for h in pair}


def _program(sim: Simulation):
    real = "float" if sim.real == np.float32 else "double"
    shear = sim.scene.material.shear > 0
    comp = sim.compensated
    return sim.device.program(
        ("hetsim", real, shear, comp),
        lambda ctx: cl_kernels.build_program(ctx, real=real, shear=shear, compensated=comp),
    )


def _radius_lo(sim: Simulation):
    """What the small radius in the run's precision misses (0 unless compensated)."""
    if not sim.compensated:
        return sim.real.type(0.0)
    return cl_kernels.wall_lows(sim.scene.small_radius, *sim.scene.box_size)[0]


def _low_parts(sim: Simulation, *handles: str) -> list[str]:
    """``handles`` where the positions' low parts are in play, else none."""
    return list(handles) if sim.compensated else []


class _Launch:
    """One kernel of a GPU task, its arguments set at its first launch.

    ``args`` are numpy scalars or handle names (``str``), which become the handles'
    buffers. Double-buffered handles change buffers between steps, so those arguments are
    re-pointed at the current buffer before a launch, when it changed.

    An element-wise kernel covers ``items`` work items in groups of the kernel's
    preferred size (``kernels.opencl.local_size``; it ignores the items past its size);
    a work-group kernel runs ``groups`` groups of ``sim.group`` items; a "chunks" kernel
    (``local`` given) ``items`` items in groups of ``local``.
    """

    def __init__(
        self,
        sim: Simulation,
        name: str,
        items: int,
        *args: Any,
        groups: int | None = None,
        local: int | None = None,
    ):
        import pyopencl as cl

        self.name, self.args = name, args
        self.kernel = cl.Kernel(_program(sim), name)
        if groups is not None:
            local = sim.group
            self.size, self.local = (max(groups, 1) * local,), (local,)
        else:
            if local is None:
                local = cl_kernels.local_size(self.kernel, sim.device.cl_device)
            self.size, self.local = (max(local, -(-items // local) * local),), (local,)
        self.swapped: list[tuple[int, str, Any]] | None = None  # bound at the first launch

    def _bind(self, ctx) -> None:
        buffers = [ctx.buffer(a) if isinstance(a, str) else a for a in self.args]
        self.kernel.set_args(*buffers)
        self.swapped = [
            (i, a, buffers[i])
            for i, a in enumerate(self.args)
            if isinstance(a, str) and a in _SWAPPED
        ]

    def enqueue(self, ctx) -> tuple[str, Any]:
        import pyopencl as cl

        if self.swapped is None:
            self._bind(ctx)
        assert self.swapped is not None  # _bind sets it
        for k, (index, handle, bound) in enumerate(self.swapped):
            current = ctx.buffer(handle)
            if current is not bound:
                self.kernel.set_arg(index, current)
                self.swapped[k] = (index, handle, current)
        return self.name, cl.enqueue_nd_range_kernel(ctx.queue, self.kernel, self.size, self.local)


def _enqueue_all(launches: list[_Launch]):
    """A GPU task's function: enqueue ``launches`` in order; their ``(name, event)``s."""
    return lambda ctx: [launch.enqueue(ctx) for launch in launches]


def _add_grid(sim: Simulation, g: TaskGraph) -> None:
    n, r, i32 = sim.scene.n_small, sim.real.type, np.int32
    cells, w, h = i32(sim.n_cells), i32(sim.grid_w), i32(sim.grid_h)
    parts = sim.scan_parts
    if sim.shape == "chunks":
        local = cl_kernels.chunk_local_size(parts, sim.compute_units)
        chunk = i32(sim.scan_chunk)
        scan = [
            _Launch(
                sim, "scan_chunks", parts, "cell_count", cells, chunk, "cell_start", "scan_sum",
                local=local,
            ),
            _Launch(
                sim, "add_chunk_offsets", parts, "cell_start", cells, chunk, "scan_sum",
                local=local,
            ),
        ]  # fmt: skip
    else:
        scan = [
            _Launch(
                sim, "scan_blocks", 0, "cell_count", cells, "cell_start", "scan_sum", groups=parts
            ),
            _Launch(sim, "add_block_offsets", 0, "cell_start", cells, "scan_sum", groups=parts),
        ]
    # cell_count is zero at every step's start: it starts so, and order_cells zeroes each
    # count after the scan has read it (Simulation.run zeroes it again after a failed run).
    launches = [
        _Launch(
            sim,
            "count_cells",
            n,
            "pos_s",
            i32(n),
            r(1.0 / sim.cell),
            w,
            h,
            "cell_of",
            "rank_in_cell",
            "cell_count",
        ),
        *scan,
        _Launch(
            sim,
            "scatter",
            n,
            "cell_of",
            "rank_in_cell",
            "cell_start",
            i32(n),
            "scattered_idx",
        ),
        _Launch(
            sim,
            "order_cells",
            n,
            "cell_of",
            "cell_start",
            "scattered_idx",
            i32(n),
            "sorted_idx",
            "cell_count",
        ),
    ]
    g.add_task(
        "build_grid",
        _enqueue_all(launches),
        "gpu",
        reads=["pos_s"],
        writes=[
            "cell_of",
            "rank_in_cell",
            "cell_count",
            "cell_start",
            "scan_sum",
            "scattered_idx",
            "sorted_idx",
        ],
        cost_hint=5e-4,
    )


def _add_small_small(sim: Simulation, g: TaskGraph) -> None:
    s, r, n = sim.scene, sim.real.type, sim.scene.n_small
    m = s.small_mass
    c_ss = 2.0 * sim.zeta * np.sqrt(s.material.stiffness * m / 2.0)
    collide = _Launch(
        sim,
        "collide_small",
        n,
        "pos_s",
        "pos_s_lo",
        "vel_s",
        np.int32(n),
        "cell_start",
        "sorted_idx",
        r(1.0 / sim.cell),
        np.int32(sim.grid_w),
        np.int32(sim.grid_h),
        r(s.small_radius),
        _radius_lo(sim),
        r(s.material.stiffness),
        r(c_ss),
        r(s.material.shear),
        "force_ss",
        "nearest_s",
    )
    g.add_task(
        "collide_ss",
        _enqueue_all([collide]),
        "gpu",
        reads=["pos_s", *_low_parts(sim, "pos_s_lo"), "vel_s", "cell_start", "sorted_idx"],
        writes=["force_ss", "nearest_s"],
        cost_hint=2e-3,
    )
    if s.checks.guard:
        # The guard reads per-chunk minima of the nearest-neighbour distances, a task of
        # their own: the guard then holds a few values, never an array collide_ss writes,
        # so the big kernel never waits for it. Each minimum's disc is stored as its scene
        # index, read before the integration re-sorts the slots.
        n_chunks = len(sim.data["nearest_min"])
        args: tuple[Any, ...] = ("nearest_s", "ids_s", np.int32(n), np.int32(NEAREST_CHUNK))
        args += ("nearest_min", "nearest_disc")
        if sim.shape == "chunks":
            local = cl_kernels.chunk_local_size(n_chunks, sim.compute_units)
            chunks = _Launch(sim, "nearest_chunks", n_chunks, *args, local=local)
        else:
            chunks = _Launch(sim, "nearest_blocks", 0, *args, groups=n_chunks)
        g.add_task(
            "nearest_chunks",
            _enqueue_all([chunks]),
            "gpu",
            reads=["nearest_s", "ids_s"],
            writes=["nearest_min", "nearest_disc"],
            cost_hint=2e-5,
        )


def _add_integrate_small(sim: Simulation, g: TaskGraph) -> None:
    s, r, n = sim.scene, sim.real.type, sim.scene.n_small
    m = s.small_mass
    c_wall = 2.0 * sim.zeta * np.sqrt(s.material.stiffness * m)
    if sim.compensated:
        lows = cl_kernels.wall_lows(s.small_radius, *s.box_size)
    else:
        lows = (r(0.0),) * 3
    integrate = _Launch(
        sim,
        "integrate_small",
        n,
        "pos_s",
        "pos_s_lo",
        "vel_s",
        "force_ss",
        "force_ls",
        "perm",
        np.int32(n),
        r(m),
        r(sim.dt),
        r(s.gravity[0]),
        r(s.gravity[1]),
        r(s.box_size[0]),
        r(s.box_size[1]),
        r(s.small_radius),
        *lows,
        r(s.material.stiffness),
        r(c_wall),
        "pos_s_next",
        # ignored by the plain kernel, which has no pos_s_lo_next
        "pos_s_lo_next" if sim.compensated else "pos_s_lo",
        "vel_s_next",
        "ids_s",
        "ids_s_next",
    )
    g.add_task(
        "integrate_small",
        _enqueue_all([integrate]),
        "gpu",
        reads=["pos_s", *_low_parts(sim, "pos_s_lo"), "vel_s", "force_ss", "force_ls", "perm"]
        + ["ids_s"],
        writes=["pos_s_next", *_low_parts(sim, "pos_s_lo_next"), "vel_s_next", "ids_s_next"],
        cost_hint=3e-4,
    )
    for a, b in SMALL_STATE_SWAPS + ((LOW_PART_SWAP,) if sim.compensated else ()):
        g.swap_after_step(a, b)


# -- CPU tasks ---------------------------------------------------------------------------
def _add_zsort(sim: Simulation, g: TaskGraph, workers: int) -> None:
    s, d = sim.scene, sim.data
    n, block, phases = s.n_small, s.sort.block, s.sort.phases_per_step
    inv_cell = 1.0 / sim.cell
    parts = min(workers, n)

    for w in range(parts):
        lo, hi = part_range(n, w, parts)

        def keys(ctx, lo=lo, hi=hi):
            zorder.morton_keys(ctx["pos_s"], lo, hi, inv_cell, ctx["zkeys"])
            zorder.identity(ctx["perm"], lo, hi)

        g.add_task(
            f"zsort_keys[{w}]",
            keys,
            "cpu",
            reads=["pos_s"],
            writes=[part("zkeys", w, parts), part("perm", w, parts)],
            cost_hint=1e-4,
        )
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
    del d


def _add_large_small(sim: Simulation, g: TaskGraph) -> None:
    s = sim.scene
    k, kt, zeta = s.material.stiffness, s.material.shear, sim.zeta
    inv_cell, ms, rs = 1.0 / sim.cell, s.small_mass, s.small_radius
    groups = sim.groups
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
                sim.grid_w,
                sim.grid_h,
                k,
                zeta,
                kt,
                out,
                ctx["force_LS_L"],
            )

        g.add_task(
            f"collide_ls[{grp}]",
            collide,
            "cpu",
            reads=[
                "pos_L",
                *_low_parts(sim, "pos_L_lo"),
                "vel_L",
                "rad_L",
                "mass_L",
                "pos_s",
                *_low_parts(sim, "pos_s_lo"),
                "vel_s",
                "cell_start",
                "sorted_idx",
            ],
            writes=[local, part("force_LS_L", grp, groups), part("deepest_ls", grp, groups)],
            cost_hint=1e-3,
        )


def _add_large_large(sim: Simulation, g: TaskGraph) -> None:
    s = sim.scene
    k, kt, zeta = s.material.stiffness, s.material.shear, sim.zeta

    def collide(ctx):
        ctx["deepest_ll"][0] = large_k.collide_large_large(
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

    g.add_task(
        "collide_ll",
        collide,
        "cpu",
        reads=["pos_L", *_low_parts(sim, "pos_L_lo"), "vel_L", "rad_L", "mass_L"],
        writes=["force_LL", "deepest_ll"],
        cost_hint=2e-4,
    )


def _add_merge(sim: Simulation, g: TaskGraph) -> None:
    n, slices = sim.scene.n_small, sim.slices
    for sl in range(slices):
        lo, hi = part_range(n, sl, slices)

        def merge(ctx, lo=lo, hi=hi):
            large_k.merge_local_forces(ctx["ls_local"], lo, hi, ctx["force_ls"])

        g.add_task(
            f"merge[{sl}]",
            merge,
            "cpu",
            reads=["ls_local"],
            writes=[part("force_ls", sl, slices)],
            cost_hint=2e-4,
        )


def _add_integrate_large(sim: Simulation, g: TaskGraph) -> None:
    s = sim.scene
    k, zeta, dt = s.material.stiffness, sim.zeta, sim.dt
    (gx, gy), (bw, bh) = s.gravity, s.box_size
    has_ll = s.n_large >= 2
    has_ls = s.n_small > 0
    compensate = sim.compensated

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

    reads = ["pos_L", *_low_parts(sim, "pos_L_lo"), "vel_L", "mass_L", "rad_L"]
    reads += ["force_LL"] if has_ll else []
    reads += ["force_LS_L"] if has_ls else []
    writes = ["pos_L", *_low_parts(sim, "pos_L_lo"), "vel_L"]
    g.add_task("integrate_large", integrate, "cpu", reads=reads, writes=writes, cost_hint=5e-5)


def guard_check(sim: Simulation, arrays, step: int, energy: bool = False) -> None:
    """Check the state after ``step`` (``sim_tasks.model.guard``); raise :class:`GuardError`.

    ``arrays`` maps handle names to host arrays: a task context, or ``DataStore.read``
    through a dict after a run. The energy is checked every ``ENERGY_CHECK_EVERY`` steps,
    or with ``energy``.
    """
    s = sim.scene
    r = s.small_radius
    limit = s.checks.max_overlap
    (bw, bh) = s.box_size

    def check(body, pos, vel, radii):
        code, i, depth = guard_k.first_bad_disc(pos, vel, radii, r, bw, bh, limit * r)
        if code == guard_k.OK:
            return
        if code == guard_k.OUTSIDE_BOX:
            raise GuardError(step, body, int(i), "wall depth", depth / r, limit)
        kind = "position" if code == guard_k.POSITION_NOT_FINITE else "velocity"
        raise GuardError(step, body, int(i), kind, (pos if kind == "position" else vel)[i].tolist())

    if s.n_small:
        check("small", arrays["pos_s"], arrays["vel_s"], _NO_RADII)
        chunk, nearest = guard_k.closest_pair(arrays["nearest_min"])
        if 2.0 * r - nearest > limit * r:
            # nearest_disc holds scene indices: the slots it was measured in are re-sorted
            # by the integration that followed.
            disc = int(arrays["nearest_disc"][chunk])
            depth = (2 * r - nearest) / r
            raise GuardError(step, "small", -1, "overlap", depth, limit, disc=disc)
    if s.n_large:
        check("large", arrays["pos_L"], arrays["vel_L"], arrays["rad_L"])
        deepest = max(float(arrays["deepest_ls"].max()), float(arrays["deepest_ll"][0]))
        if deepest > limit * r:
            raise GuardError(step, "large", -1, "overlap", deepest / r, limit)
    if energy or (step + 1) % ENERGY_CHECK_EVERY == 0:
        assert sim.energy_budget is not None  # set whenever scene.checks.guard is
        check_energy(s, sim.energy_budget, arrays, step)


_NO_RADII = np.zeros(0)


def _guard_reads(scene: Scene) -> list[str]:
    reads = []
    if scene.n_small:
        reads += ["pos_s", "vel_s", "nearest_min", "nearest_disc"]
    if scene.n_large:
        reads += ["pos_L", "vel_L", "rad_L", "deepest_ls", "deepest_ll"]
    return reads


def _add_guard(sim: Simulation, g: TaskGraph) -> None:
    """The guard, first in the step: it checks the state the previous step left (its
    positions, velocities and the contact depths its collisions measured) on a worker
    while the device builds the grid, so it costs the step next to nothing. The last
    step's state is checked by ``Simulation.run`` after the run."""
    g.add_task(
        "guard",
        lambda ctx: guard_check(sim, ctx, ctx.step - 1),
        "cpu",
        reads=_guard_reads(sim.scene),
        cost_hint=5e-5,
    )
