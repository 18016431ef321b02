"""A user graph for ``hetsim bench --graph`` tests, with a regression one can plant.

Each step sleeps :data:`STEP_SLEEP_S` in one CPU task (times
``$HETSIM_TEST_GRAPH_SLOWDOWN``, default 1) and sums an array in another; the reference
sleeps the same base time. Sleeping makes the step's length a property of the code,
not of how busy the machine is: under load a sleep overshoots by a few ms at most."""

from __future__ import annotations

import os
import time

import numpy as np

from taskgraph import DataStore, TaskGraph

STEP_SLEEP_S = 0.004
SLOWDOWN_ENV = "HETSIM_TEST_GRAPH_SLOWDOWN"


def build(device):
    slowdown = float(os.environ.get(SLOWDOWN_ENV, "1"))
    g = TaskGraph("sleepy")

    def wait(ctx):
        time.sleep(STEP_SLEEP_S * slowdown)
        ctx["ticks"][0] += 1

    def total(ctx):
        ctx["sum"][0] = ctx["values"].sum()

    g.add_task("wait", wait, "cpu", writes=["ticks"])
    g.add_task("total", total, "cpu", reads=["values"], writes=["sum"])
    data = DataStore(
        {
            "ticks": np.zeros(1, np.int64),
            "values": np.arange(1000, dtype=np.float64),
            "sum": np.zeros(1, np.float64),
        }
    )
    return g, data


def reference(device):
    return lambda: time.sleep(STEP_SLEEP_S)


def not_a_graph(device):
    return 42
