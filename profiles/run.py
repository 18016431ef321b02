"""The typed description of a recorded run: what ran, where, on what.

Three layers state facts about a run when it starts: the executor (lanes and their
roles, the graph's tasks and edges, the memory plan, the device, its clock), the
simulation (scene, mode, particles, time step) and whoever records it (precision, say).
They arrive as ``taskgraph.RunInfo.meta``, a plain mapping; :meth:`RunDescription.from_meta`
is the one place that turns it into typed fields, for a recorder at a run's start and for
timeline files of versions 1 and 2 (which stored the mapping itself).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

#: Keys of ``RunInfo.meta`` that became fields under another name: ``graph`` is the
#: graph's description (:attr:`RunDescription.structure`; the timeline keeps the graph's
#: name), ``dt`` is :attr:`RunDescription.dt_s` (the simulation's ``dt``; version 1 and 2
#: files also had a ``dt_s`` with the same value).
_RENAMED = {"graph": "structure", "dt": "dt_s"}
#: Keys a recorder adds at a run's end, not part of its description.
OUTCOME_KEYS = ("error",)


@dataclass(frozen=True)
class Particles:
    """Disc counts of the simulated scene."""

    small: int
    large: int


@dataclass(frozen=True)
class InsertedTask:
    """A task the memory plan added (a map, unmap or copy of ``handle``, run before
    ``before``)."""

    name: str
    kind: str
    handle: str
    before: str


@dataclass(frozen=True)
class RunDescription:
    """What a run was, stated once when it started.

    Attributes:
        scene: the scene's name (simulation runs), else None.
        mode: the memory mode asked for (``"shared"``, ``"copy"``, ...), else None.
        memory: the buffer policy that ran (``host`` without one).
        zero_copy: whether that policy shares memory with the device (None: no policy).
        device: the OpenCL device's name, else None.
        device_memory: the device's memory facts (``taskgraph.Device.facts()``).
        cpu_workers: CPU worker threads of the executor.
        lane_roles: each lane's role (``control``, ``worker``, ``queue``), by lane name.
        particles: disc counts (simulation runs).
        dt_s: the simulation's time step in s.
        precision: the scene's floating-point precision (``"float32"``, ...).
        tasks: each task of the graph that ran with its affinity (``cpu``/``gpu``).
        edges: the scheduling dependencies ``(before, after)`` of that graph (None: not
            recorded).
        structure: the graph's description before the memory plan (its tasks, their
            handles, the handles' sizes: ``taskgraph.scheduler.describe_graph``), for a replay.
        inserted: the tasks the memory plan added.
        clock: the device clock's calibration at the run's start
            (``taskgraph.ClockCalibration.as_dict()``).
        predicted: whether a replay predicted the run rather than a machine running it.
        machine: the replay's machine description (predicted runs).
        replay: what the replay took from the recording (predicted runs).
        placement: the side of each ``any`` task (``taskgraph.Placement.as_dict()``;
            None: the graph had none).
        release, wait_first: how the threaded executor handed GPU results to CPU tasks
            (``taskgraph.ThreadedExecutor``; None: another executor).
        grid_layout: the device's shape of the simulation's grid build (``shape``,
            ``group``, ``compute_units``: ``sim_tasks.model.layout.DeviceLayout``), so that
            a replay rebuilds the same graph (None: not recorded).
        extra: any other fact given at the run's start, by name.
    """

    scene: str | None = None
    mode: str | None = None
    memory: str = "host"
    zero_copy: bool | None = None
    device: str | None = None
    device_memory: dict[str, Any] | None = None
    cpu_workers: int | None = None
    lane_roles: dict[str, str] = field(default_factory=dict)
    particles: Particles | None = None
    dt_s: float | None = None
    precision: str | None = None
    tasks: dict[str, str] = field(default_factory=dict)
    edges: tuple[tuple[str, str], ...] | None = None
    structure: dict[str, Any] | None = None
    inserted: tuple[InsertedTask, ...] = ()
    clock: dict[str, Any] | None = None
    predicted: bool = False
    machine: dict[str, Any] | None = None
    replay: dict[str, Any] | None = None
    placement: dict[str, str] | None = None
    release: str | None = None
    wait_first: bool | None = None
    grid_layout: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def handles(self) -> Mapping[str, Any]:
        """The recorded handles' ``[nbytes, rows]`` by name (empty when not recorded)."""
        return (self.structure or {}).get("handles", {})

    @property
    def inserted_kinds(self) -> dict[str, str]:
        """The memory plan's tasks with their kinds, by name."""
        return {t.name: t.kind for t in self.inserted}

    # -- reading ------------------------------------------------------------------------
    @classmethod
    def from_meta(cls, meta: Mapping[str, Any]) -> RunDescription:
        """The description of a ``RunInfo.meta`` mapping (or a version 1 or 2 timeline's
        ``meta``). Keys with no field go to :attr:`extra`; the outcome keys
        (:data:`OUTCOME_KEYS`) and a clock block that is a drift correction rather than
        a calibration are left out.

        Raises:
            ValueError: a field's value has the wrong type (the field is named).
        """
        known = {f.name for f in fields(cls)} - {"extra"}
        values: dict[str, Any] = {}
        extra: dict[str, Any] = {}
        for key, value in meta.items():
            name = _RENAMED.get(key, key)
            if key in OUTCOME_KEYS or key == "dt_s" and "dt" in meta:
                continue
            if name == "clock" and isinstance(value, Mapping) and "drift_ns" in value:
                value = value.get("start")  # a recorder's drift block holds the calibration
            if name in known:
                values[name] = value
            else:
                extra[key] = value
        return cls._typed(values, extra)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunDescription:
        """The inverse of :meth:`to_dict`.

        Raises:
            ValueError: an unknown field, or a field's value of the wrong type.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"run description has unknown field(s) {', '.join(unknown)}")
        values = {k: v for k, v in data.items() if k != "extra"}
        return cls._typed(values, dict(data.get("extra") or {}))

    @classmethod
    def _typed(cls, values: dict[str, Any], extra: dict[str, Any]) -> RunDescription:
        def check(name: str, *types: type) -> None:
            value = values.get(name)
            if value is None:
                return
            if not isinstance(value, types) or isinstance(value, bool) and bool not in types:
                raise ValueError(f"run description: {name} is {value!r}")

        for name in ("scene", "mode", "memory", "device", "precision", "release"):
            check(name, str)
        check("zero_copy", bool)
        check("wait_first", bool)
        check("predicted", bool)
        check("cpu_workers", int)
        check("dt_s", int, float)
        mappings: tuple[str, ...] = ("device_memory", "structure", "clock", "machine")
        mappings += ("replay", "placement", "grid_layout")
        for name in mappings:
            check(name, Mapping)
        out: dict[str, Any] = dict(values)
        for name in mappings:
            if out.get(name) is not None:
                out[name] = dict(out[name])
        if out.get("dt_s") is not None:
            out["dt_s"] = float(out["dt_s"])
        particles = out.get("particles")
        if particles is not None:
            try:
                out["particles"] = Particles(int(particles["small"]), int(particles["large"]))
            except (TypeError, KeyError, ValueError):
                raise ValueError(f"run description: particles is {particles!r}") from None
        try:
            out["lane_roles"] = {
                str(k): str(v) for k, v in dict(out.get("lane_roles") or {}).items()
            }
            out["tasks"] = {str(k): str(v) for k, v in dict(out.get("tasks") or {}).items()}
            if out.get("edges") is not None:
                out["edges"] = tuple((str(u), str(v)) for u, v in out["edges"])
            out["inserted"] = tuple(
                InsertedTask(*map(str, row)) for row in out.get("inserted") or ()
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"run description: {exc}") from None
        out["predicted"] = bool(out.get("predicted", False))
        if "memory" in out and out["memory"] is None:
            del out["memory"]
        return cls(**out, extra=extra)

    # -- writing ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: every field by its name, mappings as objects, tuples as arrays."""

        def plain(value: Any) -> Any:
            if isinstance(value, Mapping):
                return {k: plain(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [plain(v) for v in value]
            return value

        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Particles):
                value = {"small": value.small, "large": value.large}
            elif f.name == "inserted":
                value = [[t.name, t.kind, t.handle, t.before] for t in value]
            out[f.name] = plain(value)
        return out
