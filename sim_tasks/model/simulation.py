"""The coupled simulation: the step graph bound to a device, its data, and its runs.

:class:`Simulation` takes the device-free step graph (``sim_tasks.model.stepgraph``: the
tasks of the seed's Figure 3, their handles, each GPU task's kernel declarations), opens
the OpenCL device when the scene has small discs, builds the kernels and binds them to
the GPU tasks (:func:`bind_kernels`), fills the data store
(``sim_tasks.model.state``) and attaches it to the device under the memory mode's policy.

In float32 every position is a compensated pair: ``pos_s`` + ``pos_s_lo`` (and
``pos_L`` + ``pos_L_lo``), the float32 value and the rounding error it carries, so a
step far under an ulp of the coordinate (6e-8 m at 0.6 m) is kept, not lost. Grid cells
and sort keys come from the value alone; contacts, walls and the integration use both.
In float64 the low parts stay zero and no kernel reads them.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from kernels import opencl as cl_kernels
from taskgraph import (
    Affinity,
    AfterStep,
    DataStore,
    GraphError,
    Observer,
    Placement,
    SerialExecutor,
    TaskFailed,
    TaskGraph,
    ThreadedExecutor,
    gpu_only_handles,
    open_device,
    policy_for,
    resolve_mode,
)
from taskgraph.memory import MODES
from taskgraph.task import HandleArg

from . import state
from .guard import GuardError, check_state, guard_reads
from .phases import PLACEABLE_PHASES
from .scene import Scene, SceneError
from .state import STATE_HANDLES
from .stepgraph import (
    LOW_PART_SWAP,
    NEAREST_CHUNK,
    SMALL_STATE_SWAPS,
    DeviceLayout,
    KernelCall,
    StepGraph,
    checked_workers,
)

__all__ = [
    "MODES",
    "NEAREST_CHUNK",
    "STATE_HANDLES",
    "Simulation",
    "bind_kernels",
]

# Memory modes (MODES, from taskgraph.memory; policy_for gives each its policy): shared
# is the seed's APU mode by the best mechanism the device has (fine-grained SVM, else
# mapped buffers), only where the device has zero-copy memory; mapped forces mapped
# buffers (which copy on a discrete GPU); copy copies explicitly.

#: Handles that change buffers between steps: kernel arguments re-pointed when they do.
_SWAPPED = {h for pair in (*SMALL_STATE_SWAPS, LOW_PART_SWAP) for h in pair}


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
        step_graph: the device-free :class:`~sim_tasks.model.stepgraph.StepGraph`.
        graph: the step's ``TaskGraph``, its GPU tasks bound to the device.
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
        placement: Placement | str | None = None,
    ):
        if mode is not None and mode not in MODES:
            raise GraphError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        workers = checked_workers(cpu_workers)
        # A placement may put the large-disc phases on the device: one is opened for it.
        if device is None and (scene.n_small or placement is not None):
            device = open_device()
        self.device = device
        if device is not None and scene.precision == "float64" and not device.fp64:
            raise SceneError(
                f"precision = 'float64' needs cl_khr_fp64, which {device.name} lacks: "
                "use float32, or another device ('hetsim devices' lists them)"
            )
        self.mode, self.mode_reason = resolve_mode(mode, device)
        steps = StepGraph(
            scene, workers, compensate, DeviceLayout.of(device), _placeable(placement)
        )
        self.step_graph = steps
        if placement == "hand":
            placement = steps.hand_placement()
        if placement is not None and not isinstance(placement, Placement):
            raise GraphError(
                f"placement must be a taskgraph.Placement or 'hand', got {placement!r}"
            )
        #: The frozen placement of the ``any`` tasks (None: the seed's pinned graph).
        self.placement: Placement | None = placement
        #: ``(step, placement)`` each time the run was re-placed (:meth:`replace_at_boundary`).
        self.placements: list[tuple[int, dict[str, str]]] = []
        self.scene, self.cpu_workers = scene, workers
        self.real, self.compensated = steps.real, steps.compensated
        self.dt, self.zeta = steps.dt, steps.zeta
        # The grid build's and the guard reduction's shape (kernels.opencl.shape_for):
        # serial chunks on a CPU device, atomics and work-groups on a GPU.
        self.layout = steps.layout
        self.cell, self.grid_w, self.grid_h = steps.cell, steps.grid_w, steps.grid_h
        self.n_cells, self.scan_parts = steps.n_cells, steps.scan_parts
        self.grid_rows = steps.grid_rows
        self.groups, self.slices = steps.groups, steps.slices
        self.steps_done = 0
        # A failed run may leave the "blocks" grid's cell counts non-zero (the "chunks"
        # build zeroes its own rows).
        self._scratch_dirty = False
        self.data = self._initial_data()
        # What the guard's energy check allows, from the initial state (sim_tasks.model.guard).
        self.energy_budget = steps.energy_budget
        # Kernel arguments are bound at the first launch, so the graph can be built
        # first: the handles only its GPU tasks use then stay on the device, unmapped.
        #: The step graph with the GPU tasks bound, ``any`` tasks unpinned.
        self.bound_graph = bind_kernels(steps, device) if device is not None else steps.graph
        self.graph = self.bound_graph if placement is None else placement.apply(self.bound_graph)
        if placement is not None:
            self.placements.append((0, placement.as_dict()))
        if device is not None:
            self.data.attach(
                policy_for(self.mode, device), device_only=gpu_only_handles(self.bound_graph)
            )

    def replace_at_boundary(self, placement: Placement) -> None:
        """Re-place the ``any`` tasks from the next step on (between runs: a step
        boundary), recorded in :attr:`placements`. Only a simulation built with a
        placement has ``any`` tasks to re-place; the memory policy plans the new graph's
        transfers at the next run, and the handles stay host-visible."""
        if self.placement is None:
            raise GraphError("this simulation was built without placement: no task to re-place")
        self.graph = placement.apply(self.bound_graph)
        self.placement = placement
        self.placements.append((self.steps_done, placement.as_dict()))

    @property
    def shape(self) -> str:
        """The grid build's shape, ``chunks`` or ``blocks`` (:attr:`layout`)."""
        return self.layout.shape

    # -- data ----------------------------------------------------------------------
    def _initial_data(self) -> DataStore:
        return state.initial_data(self.step_graph)

    def state(self) -> dict[str, np.ndarray]:
        """Positions and velocities in float64, absolute, in the scene's disc order
        (``sim_tasks.model.state.scene_state``): ``small_pos``, ``small_vel`` (n, 2) in m
        and m/s, ``large_pos``, ``large_vel`` (n_large, 2)."""
        return state.scene_state(self.data, self.step_graph)

    # -- checkpoints ---------------------------------------------------------------
    def fingerprint(self) -> dict[str, Any]:
        """What a checkpoint must agree on to continue this simulation bit for bit."""
        return state.fingerprint(self.step_graph)

    def save_checkpoint(self, path: str | Path) -> Path:
        """Write the state after ``steps_done`` steps to ``path`` (``.npz``), atomically."""
        return state.save_checkpoint(self.data, self.steps_done, self.fingerprint(), path)

    def load_checkpoint(self, path: str | Path) -> int:
        """Continue from a checkpoint written by :meth:`save_checkpoint`; returns its step.

        Raises:
            CheckpointError: see ``sim_tasks.model.state.load_checkpoint``.
        """
        self.steps_done = state.load_checkpoint(self.data, self.fingerprint(), path)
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
        # The model's facts of the run record; the executor adds its own (workers, lanes,
        # memory, device, graph), so that each fact is written by one layer.
        meta = {
            "scene": self.scene.name,
            "mode": self.mode,
            "dt": self.dt,
            "precision": self.scene.precision,
            "particles": {"small": self.scene.n_small, "large": self.scene.n_large},
            # the graph's one device fact, so that a replay rebuilds this graph
            "grid_layout": self.layout.as_dict(),
        }
        if self.placement is not None:
            meta["placement"] = self.placement.as_dict()
        if self._scratch_dirty and "cell_count" in self.data:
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
            arrays = {n: self.data.read(n) for n in guard_reads(self.scene)}
            check_state(self.scene, self.energy_budget, arrays, self.steps_done - 1, energy=True)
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


# -- binding -------------------------------------------------------------------------------
def bind_kernels(steps: StepGraph, device: Any) -> TaskGraph:
    """``steps.graph`` with its GPU tasks bound to ``device``: each task's kernels built
    (once per device and variant) and launched in declaration order. The CPU tasks, the
    order, the reads, writes and swaps are the step graph's."""
    bound = TaskGraph(steps.graph.name)
    for task in steps.graph:
        if task.affinity.value == "gpu":
            launches = [_Launch(steps, device, call) for call in steps.kernels[task.name]]
            task = replace(task, fn=_enqueue_all(launches), meta=dict(task.meta))
        elif task.affinity.value == "any":
            launches = [_Launch(steps, device, call) for call in steps.kernels[task.name]]
            impls = {**task.impls, Affinity.GPU: _enqueue_all(launches)}
            task = replace(task, impls=impls, meta=dict(task.meta))
        bound.add(task)
    for a, b in steps.graph.swaps:
        bound.swap_after_step(a, b)
    return bound


def _placeable(placement: Any) -> bool | frozenset[str]:
    """The phases a run with ``placement`` declares ``any``: all for ``"hand"``, the
    placeable ones a ``Placement`` names (a file written before a phase was placeable
    keeps that phase pinned, and repeats its run), none for None."""
    if placement is None:
        return False
    if isinstance(placement, Placement):
        return frozenset(placement.as_dict()) & frozenset(PLACEABLE_PHASES)
    return True


def _program(steps: StepGraph, device: Any, program: str = "small"):
    """The built program ``program`` (``small``: the small discs' kernels, ``large``:
    large.cl's) for the run's precision, shear and compensation, cached on ``device``."""
    real = "float" if steps.real == np.float32 else "double"
    shear = steps.scene.material.shear > 0
    comp = steps.compensated
    build = cl_kernels.build_large_program if program == "large" else cl_kernels.build_program
    name = "hetsim-large" if program == "large" else "hetsim"
    return device.program(
        (name, real, shear, comp),
        lambda ctx: build(ctx, real=real, shear=shear, compensated=comp),
    )


class _Launch:
    """One kernel of a GPU task (a :class:`KernelCall`), its arguments set at its first
    launch.

    The declared buffers (``taskgraph.In``, ``Out``...) become the handles' buffers;
    scalars pass as they are. Double-buffered handles change buffers between steps, so
    those arguments are re-pointed at the current buffer before a launch, when it changed.

    An element-wise kernel covers ``items`` work items in groups of the kernel's
    preferred size (``kernels.opencl.local_size``; it ignores the items past its size);
    a work-group kernel runs ``groups`` groups of ``layout.group`` items; a "chunks"
    kernel (``local`` given) ``items`` items in groups of ``local``.
    """

    def __init__(self, steps: StepGraph, device: Any, call: KernelCall):
        import pyopencl as cl

        self.name = call.kernel
        self.args = tuple(a.handle if isinstance(a, HandleArg) else a for a in call.args)
        self.kernel = cl.Kernel(_program(steps, device, call.program), call.kernel)
        local = call.local
        if call.groups is not None:
            local = steps.layout.group
            self.size, self.local = (max(call.groups, 1) * local,), (local,)
        else:
            if local is None:
                local = cl_kernels.local_size(self.kernel, device.cl_device)
            self.size, self.local = (max(local, -(-call.items // local) * local),), (local,)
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
