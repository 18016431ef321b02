"""Placement: multi-implementation tasks, the placement value, the search, the copy plan."""

import json

import numpy as np
import pytest

from taskgraph import (
    DataStore,
    FixedCosts,
    GraphError,
    Machine,
    Placement,
    SerialExecutor,
    Task,
    TaskGraph,
)
from taskgraph.observer import SpanKind
from taskgraph.placement import (
    CostRecorder,
    PlacedCosts,
    calibrate,
    choose,
    crossing_transfers,
    heft,
    predict_step,
)
from taskgraph.replay import Link
from taskgraph.samples import prediction_spread, robust_cost
from taskgraph.task import Affinity
from taskgraph.transfers import plan_copies

pytestmark = pytest.mark.timeout(120)


def noop(ctx):
    return None


def two_sided_graph():
    g = TaskGraph("g")
    g.add_task("a", None, "any", reads=["x"], writes=["y"], impls={"gpu": noop, "cpu": noop})
    g.add_task("b", None, "any", reads=["y"], writes=["z"], impls={"gpu": noop, "cpu": noop})
    g.add_task("c", noop, "cpu", reads=["z"], writes=["x"])
    return g


# -- validation ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"fn": None, "affinity": "any", "impls": {"gpu": noop}}, "needs a 'cpu' implementation"),
        ({"fn": None, "affinity": "any", "impls": {"cpu": noop}}, "needs a 'gpu' implementation"),
        ({"fn": noop, "affinity": "any", "impls": {"gpu": noop, "cpu": noop}}, "not fn"),
        ({"fn": None, "affinity": "gpu", "impls": {"cpu": noop}}, "no implementation for its"),
        ({"fn": None, "affinity": "cpu", "impls": {"cpu": 3}}, "must be callable"),
        ({"fn": None, "affinity": "cpu", "impls": {"any": noop}}, "impls keys are"),
        ({"fn": noop, "affinity": "cpu", "impls": {"cpu": print}}, "different functions"),
    ],
)
def test_multi_implementation_tasks_are_validated_naming_the_task(kwargs, message):
    with pytest.raises(GraphError, match=message) as info:
        Task("phase", **kwargs)
    assert "'phase'" in str(info.value)


def test_a_pinned_task_behaves_as_before_and_impls_can_give_its_function():
    t = Task("p", None, "cpu", impls={"cpu": noop})
    assert t.fn is noop and t.sides == (t.affinity,)
    assert Task("q", noop, "gpu").implementation("gpu") is noop
    with pytest.raises(GraphError, match="runs on 'gpu' only"):
        Task("q", noop, "gpu").implementation("cpu")


def test_an_unplaced_graph_is_refused_by_the_executor_naming_the_task():
    g = two_sided_graph()
    data = DataStore({k: np.zeros(2) for k in "xyz"})
    with pytest.raises(GraphError, match="task 'a' has affinity 'any'"):
        SerialExecutor().run(g, data, 1)


# -- the placement value --------------------------------------------------------------------
def test_placement_applies_pins_and_round_trips_through_json(tmp_path):
    g = two_sided_graph()
    p = Placement.of({"a": "cpu", "b": "cpu"})
    pinned = p.apply(g)
    assert [t.affinity.value for t in pinned] == ["cpu", "cpu", "cpu"]
    assert pinned["a"].meta["placed"] == "cpu" and pinned.unplaced() == []
    data = DataStore({k: np.zeros(2) for k in "xyz"})
    assert SerialExecutor().run(pinned, data, 2) == 2
    path = p.save(tmp_path / "p.json", chosen_by="test")
    assert Placement.load(path) == p and hash(Placement.load(path)) == hash(p)
    assert json.loads(path.read_text())["placement"] == {"a": "cpu", "b": "cpu"}


@pytest.mark.parametrize(
    "sides, message",
    [
        ({"a": "cpu"}, "no side for task 'b'"),
        ({"a": "cpu", "b": "gpu", "c": "cpu"}, "pinned to 'cpu'"),
        ({"a": "cpu", "b": "gpu", "nope": "cpu"}, "lacks"),
    ],
)
def test_a_placement_that_does_not_fit_the_graph_is_refused(sides, message):
    with pytest.raises(GraphError, match=message):
        Placement.of(sides).apply(two_sided_graph())


def test_bad_placement_files_give_one_line_errors(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"placement": {"a": "fpga"}}))
    with pytest.raises(GraphError, match="side 'fpga'"):
        Placement.load(bad)
    bad.write_text("{")
    with pytest.raises(GraphError, match="not JSON"):
        Placement.load(bad)
    with pytest.raises(GraphError, match="placement file"):
        Placement.load(tmp_path / "missing.json")


# -- the copy plan follows the placement -------------------------------------------------------
def test_the_copy_plan_follows_the_placement():
    g = two_sided_graph()

    def copies(p):
        plan = plan_copies(p.apply(g), {"x", "y", "z"}, lambda kind, base, lo, hi: noop)
        return sorted((s.kind, s.handle) for s in plan.inserted)

    # a on the GPU: x goes up (c wrote it on the host), y comes down for b on the CPU.
    assert copies(Placement.of({"a": "gpu", "b": "cpu"})) == [("d2h", "y"), ("h2d", "x")]
    # b on the GPU too: y stays, z comes down for c.
    assert copies(Placement.of({"a": "gpu", "b": "gpu"})) == [("d2h", "z"), ("h2d", "x")]
    assert copies(Placement.of({"a": "cpu", "b": "cpu"})) == []


# -- the search -------------------------------------------------------------------------------
def known_best_costs():
    """a is 10x cheaper on the GPU, b 10x cheaper on the CPU (the example's construction)."""
    return FixedCosts(cpu={"a": 10e-3, "b": 1e-3, "c": 1e-3}, device={"a": 1e-3, "b": 10e-3})


def test_the_placer_finds_the_known_best_placement_by_replay():
    g, costs = two_sided_graph(), known_best_costs()
    sizes = {k: [8_000_000, 1_000_000] for k in "xyz"}
    machine = Machine("ideal", cpu_workers=2)
    choice = choose(g, lambda p: predict_step(g, p, costs, machine, "svm", sizes, 2))
    assert choice.chosen.placement == Placement.of({"a": "gpu", "b": "cpu"})
    assert choice.chosen.predicted_s < choice.start.predicted_s
    assert "moves b" in choice.reason


def test_heft_places_by_earliest_finish_and_counts_the_link():
    g = two_sided_graph()
    table = {("a", "gpu"): 1e-3, ("a", "cpu"): 10e-3, ("b", "gpu"): 10e-3, ("b", "cpu"): 1e-3}

    def cost(task, side):
        return table.get((task, side), 1e-3)

    sizes = {k: [8_000_000, 1_000_000] for k in "xyz"}
    free = crossing_transfers(g, sizes, None)
    assert heft(g, cost, free, 2)[0] == Placement.of({"a": "gpu", "b": "cpu"})
    # Over a slow link moving y down (8 MB, 16 ms) costs more than b's saving on the CPU.
    slow = crossing_transfers(g, sizes, Link(bandwidth_gb_s=0.5))
    assert heft(g, cost, slow, 2)[0] == Placement.of({"a": "gpu", "b": "gpu"})


def test_copy_mode_prediction_counts_the_placements_transfers():
    g, costs = two_sided_graph(), known_best_costs()
    sizes = {k: [80_000_000, 10_000_000] for k in "xyz"}
    slow = Machine("slow link", cpu_workers=2, zero_copy=False, link=Link(bandwidth_gb_s=1.0))
    best = Placement.of({"a": "gpu", "b": "cpu"})
    all_cpu = Placement.uniform(g, "cpu")
    # 80 MB each way at 1 GB/s: the GPU's saving on a is lost to the copies.
    assert predict_step(g, best, costs, slow, "copy", sizes, 2) > predict_step(
        g, all_cpu, costs, slow, "copy", sizes, 2
    )
    assert predict_step(g, best, costs, slow, "svm", sizes, 2) < predict_step(
        g, all_cpu, costs, slow, "svm", sizes, 2
    )


def test_the_search_keeps_the_start_within_the_margin():
    g = two_sided_graph()
    same = FixedCosts(cpu={"a": 1e-3, "b": 1e-3, "c": 1e-3}, device={"a": 1e-3, "b": 1e-3})
    machine = Machine("ideal", cpu_workers=2)
    start = Placement.of({"a": "cpu", "b": "gpu"})
    choice = choose(
        g, lambda p: predict_step(g, p, same, machine, "svm", {}, 2), start=start, margin=0.5
    )
    assert choice.chosen.placement == start and "no placement predicted" in choice.reason


# -- calibration against disturbed steps -------------------------------------------------------
CLEAN_US = [100.0, 103.0, 98.0, 101.0, 99.0, 102.0, 97.0, 100.5]


#: Synthetic compute (CPU) or device (GPU) seconds per (task, side); a is faster on the
#: GPU, b on the CPU.
SIDE_S = {("a", "gpu"): 1e-3, ("a", "cpu"): 8e-3, ("b", "gpu"): 8e-3, ("b", "cpu"): 1e-3}


def synthetic_run(disturbed: dict[str, set[int]]):
    """A calibration ``run``: each task's spans from :data:`SIDE_S` (c: 1 ms on the CPU)
    with a small deterministic jitter; the steps of ``disturbed[side of a]`` are extra
    steps in which every span takes 30 times as long (another process had the cores), the
    others those of an undisturbed run."""

    def run(pinned, steps, observer):
        side_of_a = Affinity(pinned["a"].affinity).value
        extra = disturbed.get(side_of_a, set())
        for step in range(steps):
            slow = 30.0 if step in extra else 1.0
            clean_step = step - sum(1 for s in extra if s < step)
            t = step * 100_000_000
            for name in ("a", "b", "c"):
                side = Affinity(pinned[name].affinity).value
                jitter = 1.0 + 0.01 * ((3 * clean_step + len(name)) % 5)
                ns = int(SIDE_S.get((name, side), 1e-3) * jitter * slow * 1e9)
                if side == "cpu":
                    observer.on_span(0, step, name, SpanKind.CPU, t, t + ns)
                else:
                    observer.on_span(1, step, name, SpanKind.DISPATCH, t, t + 10_000)
                    t += 10_000
                    observer.on_span(2, step, name, SpanKind.GPU_KERNEL, t, t + ns, "k")
                t += ns
        return None

    return run


def test_disturbed_calibration_steps_move_neither_the_costs_nor_the_choice():
    g = two_sided_graph()
    clean = calibrate(g, synthetic_run({}), steps=7)
    # two disturbed steps more on each side (step 0 is warm-up)
    noisy = calibrate(g, synthetic_run({"gpu": {2, 5}, "cpu": {3, 7}}), steps=9)
    assert noisy == clean
    assert clean.cost("b", "cpu") == pytest.approx(1.025e-3)  # median of 6 jittered steps
    sizes = {k: [8_000_000, 1_000_000] for k in "xyz"}
    machine = Machine("ideal", cpu_workers=2)

    def chosen(costs):
        model = costs.fixed()
        return choose(g, lambda p: predict_step(g, p, model, machine, "svm", sizes, 2)).chosen

    assert (
        chosen(noisy).placement == chosen(clean).placement == Placement.of({"a": "gpu", "b": "cpu"})
    )


def test_the_cost_recorder_drops_a_disturbed_step_per_task():
    rec = CostRecorder()
    for step, us in enumerate([5000.0, *CLEAN_US[:4], 2500.0, *CLEAN_US[4:]]):
        rec.on_span(0, step, "t", SpanKind.CPU, 0, int(us * 1e3))
    assert rec.costs(skip=1).cpu["t"] == pytest.approx(robust_cost(CLEAN_US) * 1e-6)


def test_the_confirm_guard_keeps_the_start_when_the_gain_is_within_the_spread():
    g = two_sided_graph()
    start = Placement.of({"a": "gpu", "b": "gpu"})
    best = Placement.of({"a": "gpu", "b": "cpu"})
    predicted = {start: 10e-3, best: 9e-3}

    def predict(p):
        return predicted.get(p, 20e-3)

    def draws(spread_s):
        return lambda p: [predict(p) + spread_s * k / 4 for k in range(5)]

    wide = choose(g, predict, start=start, confirm=draws(3e-3))
    assert prediction_spread(draws(3e-3)(start)) == pytest.approx(1.5e-3)
    assert wide.chosen.placement == start and wide.spread_s == pytest.approx(1.5e-3)
    assert "within the predictions' spread between calibration samples" in wide.reason
    narrow = choose(g, predict, start=start, confirm=draws(0.4e-3))
    assert narrow.chosen.placement == best and narrow.spread_s == pytest.approx(0.2e-3)
    assert "more than the spread" in narrow.reason
    assert choose(g, predict, start=start).spread_s is None


def test_placed_costs_replay_under_the_base_models_slowdown_curve():
    curve = {"none/0": 1.0, "none/1": 2.0}
    base = FixedCosts(cpu={"t": 1e-3}, cpu_slowdown=curve, slowdown_fitted_on=(2, 0))
    side = FixedCosts(cpu={"t": 5e-4})
    placed = PlacedCosts(base, {("t", "cpu"): side})
    assert placed.cpu_slowdown == curve and placed.slowdown_fitted_on == (2, 0)
    assert placed.work_s("t", "cpu", 0) == 5e-4  # the side's own figure
    # a base model without a curve: none, and the replay shares the cores
    bare = PlacedCosts(FixedCosts(), {})
    assert bare.cpu_slowdown == {} and bare.slowdown_fitted_on is None
