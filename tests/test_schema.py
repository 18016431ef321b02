"""taskgraph.schema: the declared fields and the one reader of scene and machine files."""

import pytest

from sim_tasks.model.scene import fields as scene_fields
from sim_tasks.studies import prediction
from taskgraph.errors import HetsimError
from taskgraph.replay import Machine
from taskgraph.replay.machine import MACHINE_FIELDS
from taskgraph.schema import (
    OMIT,
    Boolean,
    Choice,
    Entries,
    Field,
    Integer,
    Items,
    Number,
    Pair,
    Reader,
    Table,
    Text,
)


class Bad(HetsimError, ValueError):
    pass


SPEC = Table(
    (
        Field("size", Number(low=0, low_open=True), unit="m", doc="a length"),
        Field("share", Number(0, 1, low_open=True), default=0.5),
        Field("count", Integer(1), default=OMIT),
        Field("on", Boolean(), default=True),
        Field("label", Text(nonempty=True), default="x"),
        Field("mode", Choice(("a", "b")), default="a"),
        Field("at", Pair(), default=[0.0, 0.0]),
        Field("sizes", Items(Number(low=0)), default=OMIT),
        Field("speeds", Entries(Number(low=0, low_open=True)), default=OMIT),
        Field("inner", Table((Field("k", Number()),)), default=OMIT, nullable=True),
    )
)


def read(data):
    return Reader("file 'f.toml'", Bad).table(SPEC, data)


def test_defaults_fill_absent_fields_and_omit_leaves_them_out():
    assert read({"size": 2}) == {
        "size": 2.0,
        "share": 0.5,
        "on": True,
        "label": "x",
        "mode": "a",
        "at": [0.0, 0.0],
    }
    out = read({"size": 1, "count": 3, "sizes": [0, 1.5], "speeds": {"a": 2}, "inner": None})
    assert out["count"] == 3 and out["sizes"] == [0.0, 1.5] and out["speeds"] == {"a": 2.0}
    assert out["inner"] is None and isinstance(out["size"], float)


@pytest.mark.parametrize(
    "data, message",
    [
        ({}, r"missing field size \(a positive number\)"),
        ({"size": 0}, "size must be a positive number, got 0"),
        ({"size": True}, "size must be a number, got True"),
        ({"size": float("inf")}, "size must be finite, got inf"),
        ({"size": 10**400}, r"size must be finite, got ~10\^400"),
        ({"size": 1, "share": 0}, r"share must be in \(0, 1\], got 0"),
        ({"size": 1, "count": 0}, "count must be a positive integer, got 0"),
        ({"size": 1, "count": 2.0}, "count must be a positive integer, got 2.0"),
        ({"size": 1, "on": 1}, "on must be true or false, got 1"),
        ({"size": 1, "label": ""}, "label must be a non-empty string, got ''"),
        ({"size": 1, "mode": "c"}, "mode must be 'a' or 'b', got 'c'"),
        ({"size": 1, "at": [1.0]}, r"at must be a pair \[x, y\], got \[1.0\]"),
        ({"size": 1, "at": [1.0, "y"]}, r"at\[1\] must be a number, got 'y'"),
        ({"size": 1, "sizes": [1, -1]}, r"sizes\[1\] must be a non-negative number, got -1"),
        ({"size": 1, "speeds": {"a": 0}}, r"speeds\['a'\] must be a positive number, got 0"),
        ({"size": 1, "speeds": 3}, "speeds must be a table of name -> a positive number"),
        ({"size": 1, "inner": {"j": 1}}, r"unknown field 'inner.j' \(expected one of \['k'\]\)"),
        ({"size": 1, "inner": 2}, r"\[inner\] must be a table, got 2"),
        ({"size": 1, "sise": 1}, "unknown field 'sise'"),
    ],
)
def test_errors_name_the_file_the_field_the_expectation_and_the_value(data, message):
    with pytest.raises(Bad, match=f"^file 'f.toml': {message}"):
        read(data)


def test_a_range_can_say_why():
    spec = Number(0, 0.5, why="more overlaps")
    assert spec.expected == "in [0, 0.5] (more overlaps)"
    with pytest.raises(Bad, match=r"j must be in \[0, 0.5\] \(more overlaps\), got 0.7"):
        Reader("w", Bad).field(Field("j", spec), 0.7)


def test_the_machine_table_declares_every_machine_field_with_a_doc():
    assert MACHINE_FIELDS.names == list(Machine().to_dict())
    assert all(f.doc for f in MACHINE_FIELDS.fields)


def test_the_scene_tables_take_the_option_defaults():
    from sim_tasks.model.scene import CheckOptions, SortOptions, TimeOptions

    for table, options in (
        (scene_fields.TIME, TimeOptions()),
        (scene_fields.CHECKS, CheckOptions()),
        (scene_fields.SORT, SortOptions()),
    ):
        values = Reader("w", Bad).table(table, {})
        values.pop("dt", None)
        assert type(options)(**values) == options


def test_every_machine_preset_is_a_file_named_by_its_stem():
    files = sorted(p.stem for p in prediction.MACHINE_DIR.glob("*.toml"))
    assert files and list(prediction.presets()) == ["this-machine", *files]
    for stem in files:
        machine = Machine.load(prediction.MACHINE_DIR / f"{stem}.toml")
        assert machine.name == stem and prediction.load_machine(stem) == machine
        assert Machine.from_dict(machine.to_dict()) == machine
