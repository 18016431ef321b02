"""The results document's header (``sim_tasks.bench.results.results_header``), which the
suite, the user-graph bench and the matrix all start their documents with."""

from __future__ import annotations

import datetime as dt
import json

import pytest

from sim_tasks.bench.environment import git_info, package_versions
from sim_tasks.bench.results import FORMAT, VERSION, load_results, results_header, save_results

pytestmark = pytest.mark.timeout(60)

HEADER_KEYS = [
    "format",
    "version",
    "suite",
    "config",
    "sections_run",
    "created_utc",
    "git",
    "versions",
]


def test_the_header_names_format_suite_commit_and_environment():
    config = {"steps": 3}
    sections = ("paper", "overhead")
    before = dt.datetime.now(dt.timezone.utc).replace(microsecond=0)
    header = results_header("tiny", config, sections)
    after = dt.datetime.now(dt.timezone.utc)
    assert list(header) == HEADER_KEYS
    assert header["format"] == FORMAT and header["version"] == VERSION
    assert header["suite"] == "tiny" and header["sections_run"] == ["paper", "overhead"]
    assert header["config"] == config and header["config"] is not config
    assert before <= dt.datetime.fromisoformat(header["created_utc"]) <= after
    assert header["created_utc"].endswith("+00:00") and "." not in header["created_utc"]
    assert header["git"] == git_info() and header["versions"] == package_versions()


def test_a_document_from_the_header_saves_and_loads(tmp_path):
    document = {**results_header("matrix", {"file": "m.toml"}, ["matrix"]), "figures": {}}
    path = save_results(document, tmp_path / "r.json")
    assert load_results(path) == json.loads(json.dumps(document))
