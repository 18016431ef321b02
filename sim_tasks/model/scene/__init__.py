"""Scenes: what is simulated, read from TOML and validated.

By concept: :mod:`~sim_tasks.model.scene.types` (the :class:`Scene` and its option
groups), :mod:`~sim_tasks.model.scene.fields` (every field of a scene file, declared
once), :mod:`~sim_tasks.model.scene.reader` (presets, files, :func:`load_scene`),
:mod:`~sim_tasks.model.scene.layout` (where the discs go),
:mod:`~sim_tasks.model.scene.memory` (the memory a scene needs) and
:mod:`~sim_tasks.model.scene.checks` (the initial state). The names below are the
public ones; import them from here.
"""

from __future__ import annotations

from ...errors import SceneError
from .checks import validate_state
from .fields import MAX_DISC_PACKING, MAX_LATTICE_PACKING
from .memory import MAX_CELLS, check_memory, scene_memory_bytes
from .reader import SCENE_DIR, load_scene, preset_names, scene_from_dict
from .types import ACCURACY_METRICS, CheckOptions, Material, Scene, SortOptions, TimeOptions

__all__ = [
    "ACCURACY_METRICS",
    "MAX_CELLS",
    "MAX_DISC_PACKING",
    "MAX_LATTICE_PACKING",
    "SCENE_DIR",
    "CheckOptions",
    "Material",
    "Scene",
    "SceneError",
    "SortOptions",
    "TimeOptions",
    "check_memory",
    "load_scene",
    "preset_names",
    "scene_from_dict",
    "scene_memory_bytes",
    "validate_state",
]
