"""``hetsim bench --graph``: a user's graph measured, written as the suite's JSON, and
gated by ``--baseline``.

No test here asserts a time. The planted regression multiplies a sleeping task's time
by 10 against a gate of x4 (``--gate-factor 4``): the sleep sets the step's length,
so the planted step is at least 10x the sleep and the unchanged one's lower quartile
stays within a few ms of the sleep however loaded the machine is; neither can land on
the other side of x4."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_bench_results import HEADER_KEYS

from sim_tasks.app.cli import main
from sim_tasks.bench.results import load_results
from sim_tasks.bench.usergraph import GraphBenchConfig, bench_graph, load_callable
from sim_tasks.errors import OptionError

GRAPHS = Path(__file__).with_name("benchgraphs.py")
BUILD = f"{GRAPHS}:build"
REFERENCE = f"{GRAPHS}:reference"


def bench(*extra: str) -> int:
    return main(["bench", "--graph", BUILD, "--reference", REFERENCE, "--quick", "--quiet", *extra])


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_planted_regression_is_caught_and_unchanged_graph_passes(tmp_path, monkeypatch, capsys):
    base = tmp_path / "base.json"
    assert bench("--gate-factor", "4", "--json", str(base)) == 0
    results = load_results(base)
    figs = results["figures"]
    assert figs["graph.sleepy.step_ms"]["kind"] == "time"
    assert figs["graph.sleepy.step_per_reference"]["gate"]["factor"] == 4
    assert figs["graph.sleepy.launches.kernels_per_step"]["value"] == 0
    assert {"graph.sleepy.task.wait_ms", "graph.sleepy.task.total_ms"} <= set(figs)
    assert results["graph"]["steps_measured"] == 3 * 15
    capsys.readouterr()

    monkeypatch.setenv("HETSIM_TEST_GRAPH_SLOWDOWN", "10")
    assert bench("--gate-factor", "4", "--baseline", str(base)) == 1
    table = capsys.readouterr().out
    regressed = [line for line in table.splitlines() if "REGRESSED" in line]
    assert any("graph.sleepy.step_ms" in line for line in regressed)
    assert any("graph.sleepy.task.wait_ms" in line for line in regressed)

    monkeypatch.delenv("HETSIM_TEST_GRAPH_SLOWDOWN")
    assert bench("--gate-factor", "4", "--baseline", str(base)) == 0
    assert "REGRESSED" not in capsys.readouterr().out


@pytest.mark.timeout(60)
def test_saved_results_gate_like_the_suite(tmp_path):
    """A fabricated slower result against a real one: --results and --baseline exit 1."""
    build = load_callable(BUILD)
    config = GraphBenchConfig(warmup_steps=1, block_steps=3, blocks=1, reference_steps=3)
    results = bench_graph(build, load_callable(REFERENCE, "--reference"), config, spec=BUILD)
    assert list(results)[: len(HEADER_KEYS)] == HEADER_KEYS  # results_header's
    assert results["suite"] == config.name and results["sections_run"] == ["graph"]
    base = tmp_path / "base.json"
    base.write_text(json.dumps(results))
    slower = json.loads(json.dumps(results))
    slower["figures"]["graph.sleepy.step_ms"]["value"] *= 10
    new = tmp_path / "new.json"
    new.write_text(json.dumps(slower))
    assert main(["bench", "--baseline", str(base), "--results", str(new)]) == 1
    assert main(["bench", "--baseline", str(base), "--results", str(base)]) == 0


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("no_colon", "expected MODULE:FUNCTION"),
        ("no.such.module:build", "cannot import 'no.such.module'"),
        (f"{GRAPHS}:absent", "has no callable 'absent'"),
        ("missing.py:build", "no file 'missing.py'"),
    ],
)
def test_bad_graph_spec_is_one_line(spec, words):
    with pytest.raises(OptionError, match=words):
        load_callable(spec)


@pytest.mark.timeout(60)
def test_build_must_return_graph_and_store(capsys):
    code = main(["bench", "--graph", f"{GRAPHS}:not_a_graph", "--quick", "--quiet"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "must return (TaskGraph, DataStore), got int" in err[0]


@pytest.mark.timeout(120)
def test_example_graph_benches_with_its_reference(device):
    example = Path(__file__).parents[1] / "examples" / "custom_graph.py"
    config = GraphBenchConfig(warmup_steps=1, block_steps=3, blocks=2, reference_steps=3)
    results = bench_graph(
        load_callable(f"{example}:build"),
        load_callable(f"{example}:reference", "--reference"),
        config,
        device=device,
    )
    figs = results["figures"]
    assert figs["graph.custom_graph.launches.kernels_per_step"]["value"] == 2
    assert figs["graph.custom_graph.step_per_reference"]["value"] > 0
    assert results["graph"]["steps_measured"] == 6
    json.dumps(results, allow_nan=False)
