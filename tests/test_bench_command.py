"""The ``hetsim bench`` command (``sim_tasks.bench.command``): its parser, and the exit
codes on files and options it cannot use (no suite runs here)."""

import argparse
import json

import pytest

from sim_tasks.app.cli import add_bench_parser
from sim_tasks.app.cli import main as hetsim
from sim_tasks.bench.results import FORMAT

pytestmark = pytest.mark.timeout(60)


def run_cli(argv, capsys):
    code = hetsim(["bench", "--quiet", *argv])
    out = capsys.readouterr()
    return code, out.out + out.err


@pytest.fixture()
def saved(tmp_path):
    """A results document with one gated figure, as ``hetsim bench --json`` writes it."""
    path = tmp_path / "base.json"
    figure = {"value": 1.0, "unit": "1", "kind": "ratio", "better": "lower"}
    figure["gate"] = {"factor": 1.35, "abs": None}
    path.write_text(json.dumps({"format": FORMAT, "figures": {"paper.x.ratio": figure}}))
    return path


def test_cli_parser_plugs_into_subparsers():
    parser = argparse.ArgumentParser(prog="hetsim")
    sub = parser.add_subparsers(dest="command", required=True)
    add_bench_parser(sub)
    args = parser.parse_args(["bench", "--quick", "--json", "x.json", "--baseline", "o.json"])
    assert args.command == "bench" and args.quick and args.json == "x.json"
    assert args.baseline == "o.json" and args.results is None and args.only is None


def test_a_document_against_itself_passes_and_a_planted_regression_fails(saved, tmp_path, capsys):
    code, out = run_cli(["--results", str(saved), "--baseline", str(saved)], capsys)
    assert code == 0 and "no regression" in out
    data = json.loads(saved.read_text())
    data["figures"]["paper.x.ratio"]["value"] = 1.6
    worse = tmp_path / "worse.json"
    worse.write_text(json.dumps(data))
    code, out = run_cli(["--results", str(worse), "--baseline", str(saved)], capsys)
    assert code == 1 and "REGRESSED: paper.x.ratio" in out


def test_bad_files_and_options_exit_2(saved, tmp_path, capsys):
    code, out = run_cli(["--results", str(saved)], capsys)
    assert code == 2 and "--results needs --baseline" in out
    other = tmp_path / "other.json"
    other.write_text('{"a": 1}')
    code, out = run_cli(["--results", str(saved), "--baseline", str(other)], capsys)
    assert code == 2 and "not a hetsim bench result" in out
    missing = tmp_path / "missing.json"
    code, out = run_cli(["--results", str(saved), "--baseline", str(missing)], capsys)
    assert code == 2 and "does not exist" in out
    code, out = run_cli(["--only", "paper,nonsense"], capsys)
    assert code == 2 and "unknown section(s) nonsense" in out
