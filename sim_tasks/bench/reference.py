"""The reference that hetsim's step times are divided by: the hand-written numba step
(:class:`kernels.numba_dem.NumbaDEM`) on the same discs, timed in the same run."""

from __future__ import annotations

import time


class Reference:
    """The hand-written numba step (:class:`kernels.numba_dem.NumbaDEM`) on a scene's small
    discs alone (large discs left out), in the memory order and precision hetsim starts
    with (Z-order when the scene sorts), so both sides read the same data the same way."""

    def __init__(self, scene):
        import numpy as np

        from kernels import zorder
        from kernels.grid_cpu import cell_side
        from kernels.numba_dem import NumbaDEM
        from sim_tasks.model.contact import time_step

        real = np.float32 if scene.precision == "float32" else np.float64
        pos = (scene.small_pos - np.asarray(scene.box_origin)).astype(real)
        vel = scene.small_vel.astype(real)
        if scene.sort.enabled and scene.n_small:
            keys = np.zeros(scene.n_small, np.uint32)
            inv_cell = 1.0 / cell_side(scene.small_radius)
            zorder.morton_keys(pos, 0, scene.n_small, inv_cell, keys)
            order = np.argsort(keys, kind="stable")
            pos, vel = pos[order], vel[order]
        m = scene.material
        self.n = scene.n_small
        self.dem = NumbaDEM(
            pos,
            vel,
            scene.small_radius,
            scene.small_mass,
            m.stiffness,
            m.damping_ratio,
            m.shear,
            time_step(scene),
            scene.gravity,
            scene.box_size,
        )
        self.dem.step()  # compiles (or loads from numba's cache) and warms up

    def sample(self, steps: int) -> list[float]:
        """Wall time of each of ``steps`` steps, in ms (the first step of the block is run
        but left out: it pays for waking numba's threads)."""
        self.dem.step()
        out = []
        for _ in range(steps):
            t0 = time.perf_counter_ns()
            self.dem.step()
            out.append((time.perf_counter_ns() - t0) * 1e-6)
        return out
