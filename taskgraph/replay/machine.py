"""The machine a replay runs on: workers, speeds, host cores, the link, read from a
preset or a machine file with errors that name the field."""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..errors import MachineError
from ..schema import OMIT, Boolean, Entries, Field, Integer, Number, Reader, Table, Text
from ..task import task_family

#: Task kinds the replay distinguishes: CPU work, a kernel launch, and the memory plan's
#: synchronisation tasks.
TASK_KINDS = ("cpu", "kernel", "map", "unmap", "h2d", "d2h")
SYNC_KINDS = ("map", "unmap", "h2d", "d2h")
#: The memory mechanisms a replay plans, named as the policies name themselves in a
#: timeline's ``run.memory``: ``mapped`` maps buffers around CPU use
#: (``MappedPolicy``), ``svm`` is zero-copy memory without maps (``SVMPolicy``), ``copy``
#: copies between host and device (``CopyPolicy``), ``host`` has no device memory.
MEMORY_MODES = ("mapped", "svm", "copy", "host")
ZERO_COPY_MODES = ("mapped", "svm")
#: Names that older timelines recorded in ``run.memory``: the mapped policy was
#: called ``shared`` before ``shared`` came to mean the best zero-copy memory.
OLD_MEMORY_NAMES = {"shared": "mapped"}


def recorded_memory(name: str) -> str:
    """The mechanism (:data:`MEMORY_MODES`) that a timeline's ``run.memory`` names,
    older timelines' names (:data:`OLD_MEMORY_NAMES`) read as they meant."""
    return OLD_MEMORY_NAMES.get(name, name)


def replay_memory(mode: str, recorded: str) -> str:
    """The mechanism a replay in memory mode ``mode`` plans, for a recording whose
    ``run.memory`` is ``recorded``: a mechanism (:data:`MEMORY_MODES`) stays itself;
    ``shared``, the best zero-copy memory, is the zero-copy mechanism the recording used
    (``svm`` or ``mapped``), else ``mapped``, which every zero-copy device offers.
    Anything else is returned as given, for the caller to refuse."""
    if mode == "shared":
        used = recorded_memory(recorded)
        return used if used in ZERO_COPY_MODES else "mapped"
    return mode


@dataclass(frozen=True)
class Link:
    """A host/device link: a copy of ``n`` bytes lasts ``latency_us * 1e-6 + n /
    (bandwidth_gb_s * 1e9)`` seconds."""

    bandwidth_gb_s: float  #: GB/s (10^9 bytes per second)
    latency_us: float = 0.0  #: µs per copy command

    def transfer_s(self, nbytes: int) -> float:
        """Seconds to move ``nbytes`` bytes."""
        return self.latency_us * 1e-6 + nbytes / (self.bandwidth_gb_s * 1e9)


@dataclass(frozen=True)
class Machine:
    """The machine a graph is replayed on.

    Speed factors are relative to the machine the costs were recorded on: 2.0 runs twice
    as fast, 0.5 takes twice as long.

    Attributes:
        name: a short name (shown in reports).
        cpu_workers: CPU worker threads; None: as many as the recording had.
        host_cores: host cores that the workers, the control thread and (when
            ``device_host_threads`` > 0) the device share; None: every thread has a core.
        device_host_threads: host cores a device command occupies while it runs (PoCL's
            CPU device: its thread cap); 0 for a device with its own processors.
        cpu_speed: speed of host work: CPU tasks, dispatches, scheduling overheads.
        gpu_speed: speed of the device's kernels.
        task_speed: per task name or family (the name without ``[i]``), a speed factor
            that replaces ``cpu_speed`` (CPU tasks) or ``gpu_speed`` (GPU kernels).
        zero_copy: the device works on host memory in place, so the zero-copy modes are possible
            (an APU, or PoCL's CPU device); False for a discrete GPU.
        link: the copy link (copy mode); None: as fitted from the recording.
        map_us: device time of one map or unmap command in µs; None: as recorded.
        python_gil: model the interpreter lock the threads share (hetsim on CPython)
            explicitly: the control thread holds it except while it blocks, a worker
            except while it blocks or runs a nogil kernel, so a worker whose kernel ends
            while the control thread dispatches waits for it. Off by default: fitted
            overheads already contain the lock's typical waits, so turning it on counts
            them twice (docs/replay.md gives how far that predicts off).
        description: what the machine is, in words.
        source: where the figures come from.
    """

    name: str = "custom"
    cpu_workers: int | None = None
    host_cores: int | None = None
    device_host_threads: int = 0
    cpu_speed: float = 1.0
    gpu_speed: float = 1.0
    task_speed: Mapping[str, float] = field(default_factory=dict)
    zero_copy: bool = True
    link: Link | None = None
    map_us: float | None = None
    python_gil: bool = False
    description: str = ""
    source: str = ""

    def speed(self, task: str, affinity: str) -> float:
        """The speed factor of ``task``'s work (``affinity`` "cpu" or "gpu")."""
        for key in (task, task_family(task)):
            if key in self.task_speed:
                return float(self.task_speed[key])
        return self.cpu_speed if affinity == "cpu" else self.gpu_speed

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON-serialisable) that :meth:`from_dict` reads back."""
        out = asdict(self)
        out["task_speed"] = dict(self.task_speed)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "machine") -> Machine:
        """A machine from plain data (a parsed JSON or TOML file) checked against
        :data:`MACHINE_FIELDS`; unknown fields and bad values raise :class:`MachineError`
        naming ``where``, the field and the value."""
        if not isinstance(data, Mapping):
            raise MachineError(f"{where}: expected a table of fields, got {data!r}")
        values = Reader(where, MachineError).table(MACHINE_FIELDS, data)
        if values.get("link") is not None:
            values["link"] = Link(**values["link"])
        return cls(**values)

    @classmethod
    def load(cls, path: str | Path) -> Machine:
        """A machine from a ``.json`` or ``.toml`` file."""
        path = Path(path)
        where = f"machine file {str(path)!r}"
        if not path.exists():
            raise MachineError(f"{where} does not exist")
        if path.suffix not in (".json", ".toml"):
            raise MachineError(f"{where}: expected a .json or .toml file")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise MachineError(f"{where} cannot be read: {exc}") from None
        if path.suffix == ".json":
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                raise MachineError(f"{where}: not valid JSON ({exc})") from None
        else:
            if sys.version_info >= (3, 11):
                import tomllib
            else:  # Python 3.10
                import tomli as tomllib
            try:
                data = tomllib.loads(text)
            except tomllib.TOMLDecodeError as exc:
                raise MachineError(f"{where}: not valid TOML ({exc})") from None
        return cls.from_dict(data, where=where)


_POSITIVE = Number(low=0, low_open=True)
_NON_NEGATIVE = Number(low=0)

#: Every field of a machine file, as :meth:`Machine.from_dict` reads it (absent fields
#: keep :class:`Machine`'s defaults).
MACHINE_FIELDS = Table(
    (
        Field("name", Text(), default=OMIT, doc="a short name, shown in reports"),
        Field("cpu_workers", Integer(1), default=OMIT, nullable=True, doc="CPU worker threads"),
        Field("host_cores", Integer(1), default=OMIT, nullable=True, doc="host cores shared"),
        Field("device_host_threads", Integer(0), default=OMIT, doc="host cores a command takes"),
        Field("cpu_speed", _POSITIVE, default=OMIT, doc="speed of host work"),
        Field("gpu_speed", _POSITIVE, default=OMIT, doc="speed of the device's kernels"),
        Field("task_speed", Entries(_POSITIVE, "task name"), default=OMIT, doc="per task"),
        Field("zero_copy", Boolean(), default=OMIT, doc="the device works on host memory"),
        Field(
            "link",
            Table(
                (
                    Field("bandwidth_gb_s", _POSITIVE, unit="GB/s", doc="copy bandwidth"),
                    Field("latency_us", _NON_NEGATIVE, default=0.0, unit="µs", doc="per copy"),
                )
            ),
            default=OMIT,
            nullable=True,
            doc="the copy link",
        ),
        Field("map_us", _NON_NEGATIVE, default=OMIT, nullable=True, unit="µs", doc="per map"),
        Field("python_gil", Boolean(), default=OMIT, doc="model the interpreter lock"),
        Field("description", Text(), default=OMIT, doc="what the machine is, in words"),
        Field("source", Text(), default=OMIT, doc="where the figures come from"),
    )
)
