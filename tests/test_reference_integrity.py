"""Reference sets verify their results: corrupt, missing, replaced or foreign files and
invalid index entries are reported and solved again, never counted as done, never crash."""

from __future__ import annotations

import copy
import json
import pathlib
import shutil

import pytest

from ddp_baseline import DDPResult, solve
from orbit_env.scenario import Scenario
from training.evaluation import evaluate as ev
from training.references.sets import (
    FORMAT,
    FORMAT_V1,
    ReferenceSet,
    format_summary,
    generate_references,
    reference_for,
    scenario_key,
)

CALLS: list[float] = []


def counting_solve(scenario, elements, rendezvous, **options) -> DDPResult:
    CALLS.append(scenario.tof_s)
    return solve(scenario, elements, rendezvous, **options)


def tiny(tof_s: float = 86_400.0) -> Scenario:
    return Scenario.paper().replace(n_stages=60, tof_s=tof_s)


SCENARIOS = [tiny(), tiny(84_000.0)]
KEYS = [scenario_key(s) for s in SCENARIOS]


@pytest.fixture(scope="module")
def solved(tmp_path_factory) -> pathlib.Path:
    root = tmp_path_factory.mktemp("solved") / "set"
    generate_references(SCENARIOS, root, backend="serial", progress=False, solve_fn=counting_solve)
    return root


@pytest.fixture
def root(solved, tmp_path) -> pathlib.Path:
    """A fresh copy of a two-scenario set whose both references converged."""
    CALLS.clear()
    return pathlib.Path(shutil.copytree(solved, tmp_path / "set"))


def _index(root: pathlib.Path) -> dict:
    return json.loads((root / "index.json").read_text())


def _write_index(root: pathlib.Path, index: dict) -> None:
    (root / "index.json").write_text(json.dumps(index))


def _rerun(root: pathlib.Path) -> ReferenceSet:
    return generate_references(SCENARIOS, root, backend="serial", progress=False, solve_fn=counting_solve)


def _result_file(root: pathlib.Path, key: str) -> pathlib.Path:
    return root / "results" / f"{key}.npz"


def test_a_truncated_result_is_reported_skipped_and_solved_again(root):
    path = _result_file(root, KEYS[1])
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    refs = ReferenceSet(root)
    assert KEYS[0] in refs and KEYS[1] not in refs
    assert "bytes" in refs.problems()[KEYS[1]]
    assert [r.scenario for r in refs.converged_results()] == [SCENARIOS[0]]  # no BadZipFile
    assert refs.lookup(SCENARIOS[1]) is None
    refs = _rerun(root)
    assert CALLS == [84_000.0]
    run = refs.last_run
    assert (run.done, run.skipped, run.repaired, run.failed) == (1, 1, 1, 0)
    assert "1 this run, 1 skipped, 1 repaired" in format_summary(refs, SCENARIOS, "mee", True, 1.0)
    assert [r.scenario for r in ReferenceSet(root).converged_results()] == SCENARIOS
    assert ReferenceSet(root).problems() == {}


def test_a_same_size_corruption_and_a_missing_file_are_caught(root):
    path = _result_file(root, KEYS[0])
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    _result_file(root, KEYS[1]).unlink()
    problems = ReferenceSet(root).problems()
    assert "SHA-256" in problems[KEYS[0]] and "missing" in problems[KEYS[1]]
    assert ReferenceSet(root).converged_results() == []
    _rerun(root)
    assert sorted(CALLS) == [84_000.0, 86_400.0]


def test_another_scenarios_result_in_place_is_not_loaded(root):
    shutil.copyfile(_result_file(root, KEYS[0]), _result_file(root, KEYS[1]))
    refs = ReferenceSet(root)
    assert KEYS[1] not in refs
    assert [r.scenario for r in refs.converged_results()] == [SCENARIOS[0]]


@pytest.mark.parametrize("edit, fragment", [
    (lambda e: "a string", "entry is a str"),
    (lambda e: {**e, "file": "../failed.npz"}, "'file' must be"),
    (lambda e: {**e, "file": f"results/{KEYS[0]}.npz"}, "'file' must be"),
    (lambda e: {**e, "scenario": {**e["scenario"], "tof_s": 70_000.0}}, "have key"),
    (lambda e: {**e, "converged": "yes"}, "'converged'"),
    (lambda e: {k: v for k, v in e.items() if k != "sha256"}, "missing field(s) ['sha256']"),
    (lambda e: {**e, "sha256": "0" * 64}, "SHA-256"),
    (lambda e: {**e, "scenario": "paper"}, "'scenario'"),
])
def test_invalid_index_entries_are_reported_and_solved_again(root, edit, fragment):
    index = _index(root)
    index["entries"][KEYS[1]] = edit(index["entries"][KEYS[1]])
    _write_index(root, index)
    refs = ReferenceSet(root)
    assert KEYS[1] not in refs and KEYS[0] in refs
    assert fragment in refs.problems()[KEYS[1]]
    assert [r.scenario for r in refs.converged_results()] == [SCENARIOS[0]]
    refs = _rerun(root)
    assert CALLS == [84_000.0] and refs.last_run.repaired == 1
    assert ReferenceSet(root).problems() == {}


def test_a_format_1_index_is_upgraded_once_with_checksums(root):
    index = _index(root)
    good = copy.deepcopy(index["entries"])
    cut = _result_file(root, KEYS[1])
    cut.write_bytes(cut.read_bytes()[:100])
    index["format"] = FORMAT_V1
    for entry in index["entries"].values():
        del entry["size"], entry["sha256"]
    _write_index(root, index)
    refs = ReferenceSet(root)
    assert KEYS[0] in refs and KEYS[1] not in refs  # the bad file of a format-1 set is caught too
    upgraded = _index(root)
    assert upgraded["format"] == FORMAT
    assert upgraded["entries"][KEYS[0]] == good[KEYS[0]]
    assert upgraded["entries"][KEYS[1]]["sha256"] is None
    _rerun(root)
    assert CALLS == [84_000.0]


def test_the_evaluation_cache_repairs_a_truncated_result(root):
    first = ev.evaluate("ddp-open-loop", SCENARIOS[0], cache_root=str(root))
    path = _result_file(root, KEYS[0])
    path.write_bytes(path.read_bytes()[:200])
    again = ev.evaluate("ddp-open-loop", SCENARIOS[0], cache_root=str(root))  # no BadZipFile
    assert again["episodes"][0]["cost_N2s"] == first["episodes"][0]["cost_N2s"]
    assert KEYS[0] in ReferenceSet(root)
    assert reference_for(SCENARIOS[0], root, solve_fn=counting_solve).scenario == SCENARIOS[0]
    assert CALLS == []  # repaired by the evaluation, then read from the cache
