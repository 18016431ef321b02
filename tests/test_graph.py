import pytest

from taskgraph import EXPLICIT, RAW, WAR, WAW, GraphError, TaskGraph


def noop(ctx):
    pass


def graph_of(*specs):
    g = TaskGraph("g")
    for name, reads, writes, *rest in specs:
        g.add_task(name, noop, "cpu", reads=reads, writes=writes, after=rest[0] if rest else ())
    return g


def test_read_after_write():
    g = graph_of(("w", [], ["x"]), ("r", ["x"], []))
    assert g.edges() == {("w", "r"): {RAW}}


def test_write_after_read():
    g = graph_of(("r", ["x"], []), ("w", [], ["x"]))
    assert g.edges() == {("r", "w"): {WAR}}


def test_write_after_write():
    g = graph_of(("a", [], ["x"]), ("b", [], ["x"]))
    assert g.edges() == {("a", "b"): {WAW}}


def test_reads_alone_do_not_order_tasks():
    g = graph_of(("a", ["x"], []), ("b", ["x"], []))
    assert g.edges() == {}


def test_disjoint_parts_run_independently_and_whole_waits_for_all():
    g = graph_of(
        ("p0", [], ["f[0/2]"]),
        ("p1", [], ["f[1/2]"]),
        ("sum", ["f"], ["s"]),
    )
    assert g.edges() == {("p0", "sum"): {RAW}, ("p1", "sum"): {RAW}}


def test_several_hazards_on_one_edge():
    g = graph_of(("a", ["x"], ["y"]), ("b", ["y"], ["x"]))
    assert g.edges() == {("a", "b"): {RAW, WAR}}


def test_explicit_predecessors_are_added():
    g = graph_of(("a", [], ["x"]), ("b", [], ["y"], ["a"]))
    assert g.edges() == {("a", "b"): {EXPLICIT}}


def test_cycle_is_reported_with_its_tasks():
    g = graph_of(("a", [], ["x"], ["b"]), ("b", ["x"], []))
    with pytest.raises(GraphError, match=r"cycle: (a -> b -> a|b -> a -> b)"):
        g.validate()


def test_missing_input_is_named():
    g = graph_of(("a", ["x"], ["y"]))
    with pytest.raises(GraphError, match=r"task 'a' reads handle 'x'.*no task writes it"):
        g.validate()
    g.validate(initial=["x"])


def test_read_of_a_handle_only_later_tasks_write_needs_an_initial_value():
    g = graph_of(("a", ["x"], []), ("b", [], ["x"]))
    with pytest.raises(GraphError, match=r"only later tasks write it: b"):
        g.validate()
    g.validate(initial={"x"})


def test_part_read_needs_covering_writer():
    g = graph_of(("a", [], ["f[0/2]"]), ("b", ["f[1/2]"], []))
    with pytest.raises(GraphError, match=r"'f\[1/2\]'"):
        g.validate()


def test_handles_outside_the_store_are_named_with_what_it_holds():
    g = graph_of(("a", ["x"], ["y"]), ("b", ["y"], ["out[0/2]"]))
    g.validate(initial=["x"])  # without a store, written handles need not exist
    with pytest.raises(
        GraphError,
        match=r"^task 'a' writes handle 'y', which the data store does not hold "
        r"\(it holds x\)$",
    ):
        g.validate(initial=["x"], held=["x"])
    with pytest.raises(GraphError, match=r"task 'b' writes handle 'out\[0/2\]'"):
        g.validate(initial=["x"], held=["x", "y"])
    g.validate(initial=["x"], held=["x", "y", "out"])
    many = [f"h{i:02d}" for i in range(20)]
    with pytest.raises(
        GraphError,
        match=r"reads handle 'x'.*\(it holds h00, h01, .*h07, \.\.\. "
        r"\(20 in all\)\)",
    ):
        g.validate(held=many)
    with pytest.raises(GraphError, match=r"\(it holds no handles\)"):
        g.validate(held=[])


def test_duplicate_name():
    g = graph_of(("a", [], ["x"]))
    with pytest.raises(GraphError, match="duplicate task name 'a'"):
        g.add_task("a", noop, "cpu")


def test_unknown_predecessor():
    g = graph_of(("a", [], ["x"], ["ghost"]))
    with pytest.raises(GraphError, match="after 'ghost', which is not a task"):
        g.validate()


def test_unknown_affinity_through_graph():
    with pytest.raises(GraphError, match="unknown affinity"):
        TaskGraph().add_task("a", noop, "tpu")


def test_priorities_are_longest_remaining_paths():
    g = graph_of(("a", [], ["x"]), ("b", ["x"], ["y"]), ("c", ["x"], ["z"]), ("d", ["y", "z"], []))
    d = {"a": 1.0, "b": 5.0, "c": 2.0, "d": 1.0}
    assert g.priorities(d) == {"a": 7.0, "b": 6.0, "c": 3.0, "d": 1.0}
    assert g.critical_path(d) == ["a", "b", "d"]


def test_scheduling_dag_drops_implied_edges_only():
    g = graph_of(("a", [], ["x"]), ("b", ["x"], ["y"]), ("c", ["x", "y"], []))
    assert set(g.dag.edges()) == {("a", "b"), ("a", "c"), ("b", "c")}
    assert set(g.scheduling_dag().edges()) == {("a", "b"), ("b", "c")}


def test_swaps_are_whole_distinct_handles_used_once():
    g = TaskGraph("g")
    g.swap_after_step("a", "b")
    assert g.swaps == [("a", "b")]
    with pytest.raises(GraphError, match="'a' already swaps"):
        g.swap_after_step("c", "a")
    with pytest.raises(GraphError, match="cannot swap with itself"):
        g.swap_after_step("c", "c")
    with pytest.raises(GraphError, match="two whole handle names, got 'x\\[0/2\\]'"):
        g.swap_after_step("x[0/2]", "y")
