"""Observers as one channel: the fan-out (Observers), AfterStep and as_observer."""

import pytest

from taskgraph import AfterStep, Observer, Observers, RunInfo, SpanKind
from taskgraph.observer import as_observer


class Log(Observer):
    def __init__(self, name, log, fail_on=None, spans=True):
        self.name, self.log, self.fail_on, self.wants_spans = name, log, fail_on, spans

    def on_run_start(self, run):
        self.log.append((self.name, "start"))

    def on_span(self, lane, step, task, kind, start_ns, end_ns, detail=""):
        self.log.append((self.name, "span", task))

    def on_step_end(self, step, start_ns, end_ns):
        self.log.append((self.name, "step", step))

    def on_run_end(self, error):
        self.log.append((self.name, "end", type(error).__name__ if error else None))
        if self.fail_on == "end":
            raise RuntimeError(self.name)


def test_every_hook_reaches_every_member_in_order():
    log = []
    fan = Observers(Log("a", log), Log("b", log), AfterStep(lambda s: log.append(("fn", s))))
    fan.on_run_start(RunInfo("g", ("lane",), "test"))
    fan.on_span(0, 0, "t", SpanKind.CPU, 0, 1)
    fan.on_step_end(0, 0, 1)
    fan.on_run_end(None)
    assert log == [
        ("a", "start"),
        ("b", "start"),
        ("a", "span", "t"),
        ("b", "span", "t"),
        ("a", "step", 0),
        ("b", "step", 0),
        ("fn", 0),
        ("a", "end", None),
        ("b", "end", None),
    ]


def test_spans_go_only_to_members_that_want_them():
    log = []
    fan = Observers(Log("a", log, spans=False), Log("b", log), AfterStep(lambda s: None))
    assert fan.wants_spans and not Observers(AfterStep(print)).wants_spans
    fan.on_span(0, 0, "t", SpanKind.CPU, 0, 1)
    assert log == [("b", "span", "t")]


def test_the_run_end_reaches_every_member_before_the_first_failure_propagates():
    log = []
    fan = Observers(Log("a", log, fail_on="end"), Log("b", log, fail_on="end"))
    with pytest.raises(RuntimeError, match="a"):
        fan.on_run_end(KeyError("x"))
    assert log == [("a", "end", "KeyError"), ("b", "end", "KeyError")]


def test_as_observer_takes_none_one_or_a_sequence():
    one = Observer()
    assert as_observer(None) is None and as_observer([]) is None
    assert as_observer(one) is one and as_observer([one]) is one
    assert isinstance(as_observer([one, Observer()]), Observers)
    with pytest.raises(TypeError, match="observer must be an Observer"):
        as_observer("recorder")
    with pytest.raises(TypeError, match="Observers takes Observer instances"):
        Observers(one, print)
    with pytest.raises(TypeError, match="AfterStep needs a callable"):
        AfterStep(3)
