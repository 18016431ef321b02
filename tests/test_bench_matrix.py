"""``hetsim bench --matrix``: configurations read and expanded, each run reported with
the machine it ran on, and figures named by host."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest
from test_bench_results import HEADER_KEYS

from sim_tasks.app.cli import main
from sim_tasks.bench.matrix import load_matrix
from sim_tasks.bench.results import BenchFileError, load_results
from sim_tasks.errors import OptionError

GRAPHS = Path(__file__).with_name("benchgraphs.py")


def test_lists_expand_into_named_configurations(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(
        '[[config]]\nscene = "pile"\nmode = ["shared", "copy"]\ncpu_workers = [1, 2]\n'
        "[[config]]\nn = 300\n"
        f'[[config]]\ngraph = "{GRAPHS}:build"\nname = "mine"\n'
    )
    names = [c["name"] for c in load_matrix(path)]
    assert names == [
        "pile,mode=shared,cpu_workers=1",
        "pile,mode=shared,cpu_workers=2",
        "pile,mode=copy,cpu_workers=1",
        "pile,mode=copy,cpu_workers=2",
        "n300",
        "mine",
    ]


def test_bad_matrix_files_are_one_line(tmp_path):
    bad_key = tmp_path / "k.json"
    bad_key.write_text(json.dumps([{"scene": "pile", "colour": "red"}]))
    with pytest.raises(OptionError, match=r"configuration 0: unknown key\(s\) \['colour'\]"):
        load_matrix(bad_key)
    not_list = tmp_path / "l.json"
    not_list.write_text('{"scene": "pile"}')
    with pytest.raises(BenchFileError, match="expected a list of configurations"):
        load_matrix(not_list)
    with pytest.raises(BenchFileError, match="cannot be read"):
        load_matrix(tmp_path / "absent.toml")


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_matrix_in_process_reports_machine_and_failures(tmp_path, capsys):
    path = tmp_path / "m.json"
    path.write_text(
        json.dumps(
            [
                {"n": 300, "steps": 6},
                {"graph": f"{GRAPHS}:build", "reference": f"{GRAPHS}:reference"},
                {"scene": "no-such-scene", "steps": 3},
            ]
        )
    )
    out = tmp_path / "r.json"
    assert main(["bench", "--matrix", str(path), "--quick", "--quiet", "--json", str(out)]) == 1
    results = load_results(out)
    assert list(results)[: len(HEADER_KEYS) + 2] == [*HEADER_KEYS, "ran_on", "matrix"]
    assert results["config"] == {"file": str(path), "quick": True}
    rows = {r["name"]: r for r in results["matrix"]}
    host = socket.gethostname()
    assert rows["n300"]["ok"] and rows["n300"]["particles"]["small"] == 300
    assert rows["build"]["ok"] and rows["build"]["machine"]["host"] == host
    assert not rows["no-such-scene"]["ok"] and "no-such-scene" in rows["no-such-scene"]["error"]
    assert f"matrix.{host}.n300.step_ms" in results["figures"]
    assert f"matrix.{host}.build.step_per_reference" in results["figures"]
    text = capsys.readouterr().out
    assert f"on {host} (" in text and "FAILED" in text
