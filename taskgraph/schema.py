"""The fields of the files hetsim reads (scenes, replay machines), declared as data, and
one reader that checks a parsed table against them.

A file's fields are a tuple of :class:`Field`: a name, a kind (:class:`Number`,
:class:`Integer`, :class:`Boolean`, :class:`Text`, :class:`Choice`, :class:`Pair`,
:class:`Items`, :class:`Entries`, a nested :class:`Table`, or a kind of the caller's own
with ``expected`` and ``read``), a default, a unit and a line of doc.
:class:`Reader` reads a table of them and raises the error class it is given with one
line naming the file, the field, what was expected and the value::

    scene 'paper': box.width must be a positive number, got -1
    machine file 'box.toml': unknown field 'cpu_wokers' (expected one of [...])

Nothing here knows about particles or replays; ``sim_tasks.model.scene`` and
``taskgraph.replay.machine`` declare their own fields.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol


class _Missing:
    """The default of a field that must be given."""

    def __repr__(self) -> str:
        return "REQUIRED"


class _Omit:
    """The default of a field that is left out of the result when it is not given."""

    def __repr__(self) -> str:
        return "OMIT"


REQUIRED: Any = _Missing()
OMIT: Any = _Omit()


def show(value: Any) -> str:
    """``repr(value)``, but an integer past 30 digits by its size (Python refuses to
    print more than 4300 digits)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        return f"{'-' if value < 0 else ''}~10^{int(abs(value).bit_length() * 0.30103)}"
    return repr(value)


class Kind(Protocol):
    """What a field's value must be: ``expected`` in words, and ``read`` that returns
    the value converted (a float for a number) or raises through ``reader.fail``."""

    @property
    def expected(self) -> str: ...

    def read(self, reader: Reader, label: str, value: Any) -> Any: ...


@dataclass(frozen=True)
class Number:
    """A finite int or float (not a bool), read as a float, in a range: ``low``/``high``
    bound it (None: unbounded), ``*_open`` excludes the bound itself; ``why``: the
    reason for the range, shown after it."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    why: str = ""

    @property
    def expected(self) -> str:
        return f"{self._range} ({self.why})" if self.why else self._range

    @property
    def _range(self) -> str:
        if self.high is None:
            if self.low is None:
                return "a number"
            if self.low == 0:
                return "a positive number" if self.low_open else "a non-negative number"
            return f"a number {'>' if self.low_open else '>='} {self.low:g}"
        if self.low is None:
            return f"a number {'<' if self.high_open else '<='} {self.high:g}"
        left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
        return f"in {left}{self.low:g}, {self.high:g}{right}"

    def read(self, reader: Reader, label: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise reader.fail(label, "a number", value)
        try:
            x = float(value)
        except OverflowError:  # an integer past float64's range
            raise reader.fail(label, "finite", value) from None
        if not math.isfinite(x):
            raise reader.fail(label, "finite", value)
        if self.low is not None and (x <= self.low if self.low_open else x < self.low):
            raise reader.fail(label, self.expected, value)
        if self.high is not None and (x >= self.high if self.high_open else x > self.high):
            raise reader.fail(label, self.expected, value)
        return x


@dataclass(frozen=True)
class Integer:
    """An int (not a bool) of at least ``low``."""

    low: int = 0

    @property
    def expected(self) -> str:
        if self.low in (0, 1):
            return "a positive integer" if self.low == 1 else "a non-negative integer"
        return f"an integer >= {self.low}"

    def read(self, reader: Reader, label: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < self.low:
            raise reader.fail(label, self.expected, value)
        return value


@dataclass(frozen=True)
class Boolean:
    """``true`` or ``false``."""

    expected: str = "true or false"

    def read(self, reader: Reader, label: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise reader.fail(label, self.expected, value)
        return value


@dataclass(frozen=True)
class Text:
    """A string; ``nonempty``: of at least one character. ``what``: how the error
    names it (default: a string)."""

    nonempty: bool = False
    what: str = ""

    @property
    def expected(self) -> str:
        return self.what or ("a non-empty string" if self.nonempty else "a string")

    def read(self, reader: Reader, label: str, value: Any) -> str:
        if not isinstance(value, str) or (self.nonempty and not value):
            raise reader.fail(label, self.expected, value)
        return value


@dataclass(frozen=True)
class Choice:
    """One of a few strings."""

    values: tuple[str, ...]

    @property
    def expected(self) -> str:
        return " or ".join(repr(v) for v in self.values)

    def read(self, reader: Reader, label: str, value: Any) -> str:
        if value not in self.values:
            raise reader.fail(label, self.expected, value)
        return value


@dataclass(frozen=True)
class Pair:
    """A list of two numbers ``[x, y]``, read as a list of two floats."""

    expected: str = "a pair [x, y]"

    def read(self, reader: Reader, label: str, value: Any) -> list[float]:
        if not isinstance(value, list) or len(value) != 2:
            raise reader.fail(label, self.expected, value)
        return [Number().read(reader, f"{label}[{i}]", v) for i, v in enumerate(value)]


@dataclass(frozen=True)
class Entries:
    """A table of any names, each value of ``kind``: a dict ``{str(name): value}``;
    an entry's error names it as ``label['name']``."""

    kind: Kind
    what: str = "name"

    @property
    def expected(self) -> str:
        return f"a table of {self.what} -> {self.kind.expected}"

    def read(self, reader: Reader, label: str, value: Any) -> dict[str, Any]:
        if not isinstance(value, Mapping):
            raise reader.fail(label, self.expected, value)
        return {str(k): self.kind.read(reader, f"{label}[{k!r}]", v) for k, v in value.items()}


@dataclass(frozen=True)
class Items:
    """A list, each item of ``kind``: a list of the items read; an item's error names it
    as ``label[i]``. ``what``: how the error names the list."""

    kind: Kind
    what: str = ""

    @property
    def expected(self) -> str:
        return self.what or f"a list of {self.kind.expected}"

    def read(self, reader: Reader, label: str, value: Any) -> list[Any]:
        if not isinstance(value, list):
            raise reader.fail(label, self.expected, value)
        return [self.kind.read(reader, f"{label}[{i}]", v) for i, v in enumerate(value)]


@dataclass(frozen=True)
class Field:
    """One field of a file: ``default`` REQUIRED (must be given), OMIT (left out of the
    result when absent) or a value (used as is when absent); ``nullable``: None (JSON
    ``null``) is accepted and kept."""

    name: str
    kind: Kind
    default: Any = REQUIRED
    unit: str = ""
    doc: str = ""
    nullable: bool = False


@dataclass(frozen=True)
class Table:
    """A table with the named fields, read into a dict in the fields' order."""

    fields: tuple[Field, ...]

    @property
    def expected(self) -> str:
        return "a table with " + ", ".join(f.name for f in self.fields)

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.fields]

    def __getitem__(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    def read(self, reader: Reader, label: str, value: Any) -> dict[str, Any]:
        reader.no_unknown(self, value, label)
        out: dict[str, Any] = {}
        for f in self.fields:
            if f.name in value:
                out[f.name] = reader.field(f, value[f.name], label)
            elif f.default is REQUIRED:
                name = f"{label}.{f.name}" if label else f.name
                raise reader.error(f"{reader.where}: missing field {name} ({f.kind.expected})")
            elif f.default is not OMIT:
                out[f.name] = f.default
        return out


class Reader:
    """Reads tables of :class:`Field` for the file or object ``where`` (``"scene
    'paper'"``), raising ``error`` (a ``HetsimError`` subclass) on the first bad field."""

    def __init__(self, where: str, error: type[Exception]):
        self.where = where
        self.error = error

    def fail(self, label: str, expected: str, value: Any) -> Exception:
        """The error for field ``label`` that is not ``expected``."""
        return self.error(f"{self.where}: {label} must be {expected}, got {show(value)}")

    def no_unknown(self, table: Table, value: Any, label: str) -> None:
        """Refuse a value that is not a table, or one with a field ``table`` lacks."""
        if not isinstance(value, Mapping):
            raise self.error(f"{self.where}: [{label}] must be a table, got {show(value)}")
        unknown = sorted(set(value) - set(table.names), key=str)
        if unknown:
            name = f"{label}.{unknown[0]}" if label else str(unknown[0])
            raise self.error(
                f"{self.where}: unknown field {name!r} (expected one of {sorted(table.names)})"
            )

    def field(self, f: Field, value: Any, prefix: str = "") -> Any:
        """``value`` read as field ``f`` of the table ``prefix`` ("" at the top)."""
        if value is None and f.nullable:
            return None
        return f.kind.read(self, f"{prefix}.{f.name}" if prefix else f.name, value)

    def get(self, table: Table, data: Mapping[str, Any], name: str, prefix: str = "") -> Any:
        """Field ``name`` of ``table`` read from ``data`` (its default when absent)."""
        f = table[name]
        if name in data:
            return self.field(f, data[name], prefix)
        if f.default is REQUIRED or f.default is OMIT:
            label = f"{prefix}.{name}" if prefix else name
            raise self.error(f"{self.where}: missing field {label} ({f.kind.expected})")
        return f.default

    def table(self, table: Table, value: Any, label: str = "") -> dict[str, Any]:
        """Every field of ``table`` read from ``value``: unknown names refused, absent
        fields given their defaults (OMIT ones left out)."""
        return table.read(self, label, value)
