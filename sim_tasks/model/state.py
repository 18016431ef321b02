"""A simulation's data: its initial arrays, its state in scene order, and checkpoints.

The handles' shapes and dtypes are declared once, in ``StepGraph.handles``
(``sim_tasks.model.stepgraph``); this module fills them: from the scene for the state
(positions, velocities, slot order, large-disc radii and masses, and their copies in the
run's precision for the large-disc kernels), else with each handle's fill value.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from kernels import zorder
from kernels.opencl import split_real
from taskgraph import DataStore, GraphError

from ..errors import CheckpointError
from .stepgraph import StepGraph

#: The handles that carry a simulation from one step to the next: a checkpoint.
STATE_HANDLES = ("pos_s", "pos_s_lo", "vel_s", "ids_s", "pos_L", "pos_L_lo", "vel_L")


def initial_data(steps: StepGraph) -> DataStore:
    """The data store at step 0 for ``steps``' scene: every handle of ``steps.handles``.

    The small discs start in Z-order when the scene sorts (the incremental sort then only
    has to keep it so); positions are relative to the box origin, in the run's precision,
    with their low parts (see :func:`split_positions`).

    Raises:
        GraphError: a scene array disagrees with its handle's declared shape or dtype.
    """
    s, real = steps.scene, steps.real
    origin = np.asarray(s.box_origin)
    pos_s = s.small_pos - origin
    vel_s = s.small_vel.copy()
    ids = np.arange(s.n_small, dtype=np.int32)
    if s.sort.enabled and s.n_small:
        keys = np.zeros(s.n_small, np.uint32)
        zorder.morton_keys(pos_s.astype(real), 0, s.n_small, 1.0 / steps.cell, keys)
        order = np.argsort(keys, kind="stable")
        pos_s, vel_s, ids = pos_s[order], vel_s[order], ids[order]
    pos_s, pos_s_lo = split_positions(steps, pos_s)
    pos_L, pos_L_lo = split_positions(steps, s.large_pos - origin)
    specs = steps.handles
    from_scene = {
        "pos_s": pos_s,
        "pos_s_lo": pos_s_lo,
        "vel_s": vel_s.astype(real),
        "ids_s": ids,
        "perm": np.arange(s.n_small, dtype=np.int32),
        "pos_L": pos_L,
        "pos_L_lo": pos_L_lo,
        "vel_L": s.large_vel.astype(real),
        "rad_L": s.large_radii.astype(specs["rad_L"].dtype),
        "mass_L": s.large_masses.astype(specs["mass_L"].dtype),
    }
    if "rad_L_real" in specs:
        # The large-disc kernels' copies (compensated: float64 radii and masses kept on
        # the CPU): the radius as a float pair, the mass rounded.
        from_scene["rad_L_real"], from_scene["rad_L_lo"] = split_real(s.large_radii, real)
        from_scene["mass_L_real"] = s.large_masses.astype(real)
    arrays = {}
    for name, spec in specs.items():
        array = from_scene.get(name)
        if array is None:
            array = (
                np.zeros(spec.shape, spec.dtype)
                if spec.fill == 0
                else np.full(spec.shape, spec.fill, spec.dtype)
            )
        elif array.shape != spec.shape or array.dtype != spec.dtype:
            raise GraphError(
                f"handle {name!r}: the scene gives {array.dtype}{list(array.shape)}, the step "
                f"graph declares {spec.dtype}{list(spec.shape)}"
            )
        arrays[name] = array
    return DataStore(arrays)


def split_positions(steps: StepGraph, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float64 positions (n, 2) in m as the stored pair ``(pos, pos_lo)``: the value in
    the run's precision and, when compensated, what it misses of ``pos`` (else zeros)."""
    hi = pos.astype(steps.real)
    if not steps.compensated:
        return hi, np.zeros_like(hi)
    return hi, (pos - hi).astype(steps.real)


def scene_state(data: DataStore, steps: StepGraph) -> dict[str, np.ndarray]:
    """Positions and velocities in float64, absolute, in the scene's disc order:
    ``small_pos``, ``small_vel`` (n, 2) in m and m/s, ``large_pos``, ``large_vel``
    (n_large, 2). Positions are value plus low part (``pos_s + pos_s_lo``), summed in
    float64."""
    scene = steps.scene
    read, origin = data.read, np.asarray(scene.box_origin)
    small_pos = np.empty((scene.n_small, 2))
    small_vel = np.empty((scene.n_small, 2))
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


def fingerprint(steps: StepGraph) -> dict[str, Any]:
    """What a checkpoint must agree on to continue a simulation bit for bit."""
    s = steps.scene
    return {
        "scene": s.name,
        "n_small": s.n_small,
        "n_large": s.n_large,
        "dt": steps.dt,
        "precision": s.precision,
        "compensated": steps.compensated,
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


def save_checkpoint(data: DataStore, step: int, stamp: dict[str, Any], path: str | Path) -> Path:
    """Write the state handles after ``step`` steps and the fingerprint ``stamp`` to
    ``path`` (``.npz``), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Any: numpy's stub would read an array named allow_pickle as that flag.
    arrays: dict[str, Any] = {name: data.read(name) for name in STATE_HANDLES}
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(
            fh,
            step=np.int64(step),
            fingerprint=json.dumps(stamp, sort_keys=True),
            **arrays,
        )
    os.replace(tmp, path)
    return path


def load_checkpoint(data: DataStore, stamp: dict[str, Any], path: str | Path) -> int:
    """Write the state handles of the checkpoint at ``path`` into ``data``, if its
    fingerprint is ``stamp``; returns its step.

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
        raise CheckpointError(f"{where} is not a hetsim checkpoint: its fingerprint is not a table")
    mine = json.loads(json.dumps(stamp, sort_keys=True))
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
        want, got = data[name], arrays[name]
        if got.shape != want.shape or got.dtype != want.dtype:
            raise CheckpointError(
                f"{where}: {name} is {got.dtype}{list(got.shape)}, this scene needs "
                f"{want.dtype}{list(want.shape)}"
            )
    for name in STATE_HANDLES:
        data.write(name, arrays[name])
    return int(step_array)
