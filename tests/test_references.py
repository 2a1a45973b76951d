"""Reference sets (training/references/sets.py): format, resumable parallel generation, failures,
atomic writes, the on-the-fly cache, the Ray backend and the CLI.

Scenarios are the paper case cut to 40-60 stages: each solves in well under a second once
numba's on-disk cache is warm. Solve functions used by spawned workers are module level so
that they pickle by reference (the workers import this module from the parent's sys.path).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import sys
import time

import numpy as np
import pytest

from ddp_baseline import DDPOptions, DDPResult, solve
from orbit_env.scenario import Scenario
from training.references import sets as refs_mod
from training.jobs.parallel import RAY_INSTALL_HINT, WORKER_DIED
from training.references.sets import (
    FORMAT,
    ReferenceSet,
    generate_references,
    reference_for,
    register_cli,
    scenario_key,
)

ENTRY_FIELDS = {"key", "scenario", "elements", "rendezvous", "ddp_options", "status", "converged",
                "cost_N2s", "iterations", "wall_s", "file", "error", "size", "sha256"}
CRASH_TOF_S = 80_000.0  # the scenario whose worker is killed
BAD_TOF_S = 82_000.0  # the scenario whose solve raises


def tiny(tof_s: float = 86_400.0, n_stages: int = 60) -> Scenario:
    return Scenario.paper().replace(n_stages=n_stages, tof_s=tof_s)


def not_converging() -> Scenario:
    # 72 min for 750 km: the slow stage's line search fails (status kept, converged False).
    return Scenario.paper().replace(n_stages=30, tof_s=4320.0)


CALLS: list[float] = []  # tof_s of every solve made in this process


def counting_solve(scenario, elements, rendezvous, **options) -> DDPResult:
    CALLS.append(scenario.tof_s)
    return solve(scenario, elements, rendezvous, **options)


def raising_solve(scenario, elements, rendezvous, **options) -> DDPResult:
    if scenario.tof_s == BAD_TOF_S:
        raise RuntimeError("boom in the solver")
    return counting_solve(scenario, elements, rendezvous, **options)


def crashing_solve(scenario, elements, rendezvous, **options) -> DDPResult:
    if scenario.tof_s == CRASH_TOF_S:
        os._exit(1)  # the worker process dies without a word
    return solve(scenario, elements, rendezvous, **options)


PARTNER_TOF_S = 81_000.0  # in flight beside the killed one: must not be blamed


def crash_beside_partner_solve(scenario, elements, rendezvous, **options) -> DDPResult:
    """Kills its worker only while the partner scenario is running in the other worker."""
    marker = pathlib.Path(os.environ["REFERENCES_TEST_DIR"]) / "partner-started"
    if scenario.tof_s == PARTNER_TOF_S and not marker.exists():
        marker.touch()
        time.sleep(20.0)  # first try: still running when the pool breaks (then terminated)
    if scenario.tof_s == CRASH_TOF_S:
        deadline = time.monotonic() + 30.0
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        os._exit(1)
    return solve(scenario, elements, rendezvous, **options)


def interrupting_solve(scenario, elements, rendezvous, **options) -> DDPResult:
    if scenario.tof_s == BAD_TOF_S:
        raise KeyboardInterrupt
    return solve(scenario, elements, rendezvous, **options)


class _HalfSaved(DDPResult):
    """A result whose save is interrupted after writing part of the file."""

    def save(self, path):
        pathlib.Path(path).write_bytes(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt


def half_saving_solve(scenario, elements, rendezvous, **options) -> DDPResult:
    result = solve(scenario, elements, rendezvous, **options)
    if scenario.tof_s == BAD_TOF_S:
        result.__class__ = _HalfSaved
    return result


@pytest.fixture(autouse=True)
def _reset_calls():
    CALLS.clear()


def read_index(root: pathlib.Path) -> dict:
    return json.loads((root / "index.json").read_text())


def temp_files(root: pathlib.Path) -> list[pathlib.Path]:
    return [p for p in root.rglob("*") if ".tmp" in p.name]


def without_times(entries: dict) -> dict:
    # the files record their wall times too, so their checksums differ as well
    return {k: {f: v for f, v in e.items() if f not in ("wall_s", "size", "sha256")}
            for k, e in entries.items()}


# ------------------------------------------------------------------------------------- keys
def test_key_depends_on_every_input_and_on_solver_options():
    s = tiny()
    key = scenario_key(s)
    assert len(key) == 16 and int(key, 16) >= 0
    assert scenario_key(tiny()) == key  # deterministic
    # The complete options are hashed: {} is the explicit defaults; 0 and 0.0 agree.
    assert scenario_key(s, ddp_options={"max_iterations": 100, "mu_init": 0}) == key
    assert scenario_key(s, ddp_options={"mu_init": np.float64(0.0)}) == key
    others = {
        scenario_key(s, ddp_options={"max_iterations": 50}),
        scenario_key(s, ddp_options={"tol_constraint": 1e-8}),
        scenario_key(s, "kepler"),
        scenario_key(s, rendezvous=False),
        scenario_key(tiny(n_stages=61)),
    }
    assert key not in others and len(others) == 5
    with pytest.raises(ValueError, match="unknown DDP option.*'bogus'"):
        scenario_key(s, ddp_options={"bogus": 1})
    with pytest.raises(ValueError, match="elements"):
        scenario_key(s, "cartesian")


# ------------------------------------------------------------------------------- generation
def test_process_generation_writes_results_and_documented_index(tmp_path):
    scenarios = [tiny(), not_converging(), tiny(84_000.0), tiny()]  # a duplicate: solved once
    root = tmp_path / "set"
    refs = generate_references(scenarios, root, workers=2, progress=False)
    index = read_index(root)
    assert index["format"] == FORMAT == ReferenceSet.FORMAT
    keys = list(dict.fromkeys(scenario_key(s) for s in scenarios))
    assert list(index["entries"]) == keys  # the order given, whatever the completion order
    for scenario, key in zip([tiny(), not_converging(), tiny(84_000.0)], keys, strict=True):
        entry = index["entries"][key]
        assert set(entry) == ENTRY_FIELDS
        assert entry["key"] == key and entry["error"] is None
        assert entry["file"] == f"results/{key}.npz"
        data = (root / entry["file"]).read_bytes()
        assert entry["size"] == len(data) and entry["sha256"] == hashlib.sha256(data).hexdigest()
        assert Scenario.from_dict(entry["scenario"]) == scenario
        assert entry["elements"] == "mee" and entry["rendezvous"] is True
        assert entry["ddp_options"]["max_iterations"] == 100
        result = DDPResult.load(root / entry["file"])
        assert result.scenario == scenario
        assert entry["cost_N2s"] == result.cost_N2s and entry["iterations"] == result.iterations
        assert entry["converged"] == result.converged and entry["status"] == result.status
        assert entry["wall_s"] > 0
        assert key in refs
    conv, nonconv = index["entries"][keys[0]], index["entries"][keys[1]]
    assert conv["converged"] and conv["status"] == "converged"
    # Not converged: saved and listed, with the solver's status.
    assert not nonconv["converged"] and nonconv["status"].startswith("slow:")
    assert [r.scenario for r in refs.converged_results()] == [tiny(), tiny(84_000.0)]
    run = refs.last_run
    assert (run.requested, run.skipped, run.done, run.converged, run.failed) == (3, 0, 3, 2, 0)
    assert temp_files(root) == []


def test_rerun_skips_finished_scenarios(tmp_path):
    root = tmp_path / "set"
    first = [tiny(), tiny(84_000.0)]
    generate_references(first, root, backend="serial", progress=False, solve_fn=counting_solve)
    assert len(CALLS) == 2
    mtimes = {p: p.stat().st_mtime_ns for p in (root / "results").iterdir()}
    refs = generate_references(first + [tiny(83_000.0)], root, backend="serial", progress=False,
                               solve_fn=counting_solve)
    assert CALLS[2:] == [83_000.0]  # only the new scenario
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert (refs.last_run.skipped, refs.last_run.done) == (2, 1)
    # A finished entry whose file has gone is not finished any more.
    (root / "results" / f"{scenario_key(tiny())}.npz").unlink()
    generate_references(first, root, backend="serial", progress=False, solve_fn=counting_solve)
    assert CALLS[3:] == [86_400.0]


def test_raising_solve_is_recorded_then_retried(tmp_path, caplog):
    root = tmp_path / "set"
    scenarios = [tiny(), tiny(BAD_TOF_S)]
    bad = scenario_key(tiny(BAD_TOF_S))
    refs = generate_references(scenarios, root, backend="serial", progress=False,
                               solve_fn=raising_solve)
    entry = read_index(root)["entries"][bad]
    assert set(entry) == ENTRY_FIELDS
    assert entry["status"] == "error" and entry["converged"] is False
    assert entry["error"] == "RuntimeError: boom in the solver"
    assert entry["file"] is None and entry["cost_N2s"] is None and entry["iterations"] is None
    assert bad not in refs and scenario_key(tiny()) in refs
    assert (refs.last_run.done, refs.last_run.failed) == (1, 1)
    assert "boom in the solver" in caplog.text
    # The next run retries the error only.
    refs = generate_references(scenarios, root, backend="serial", progress=False,
                               solve_fn=counting_solve)
    assert CALLS == [86_400.0, BAD_TOF_S]
    assert bad in refs and read_index(root)["entries"][bad]["error"] is None


def test_killed_worker_does_not_stop_the_run(tmp_path, monkeypatch):
    monkeypatch.setenv("REFERENCES_TEST_DIR", str(tmp_path))  # inherited by spawned workers
    root = tmp_path / "set"
    scenarios = [tiny(PARTNER_TOF_S), tiny(CRASH_TOF_S), tiny(84_000.0), tiny(83_000.0)]
    t0 = time.monotonic()
    refs = generate_references(scenarios, root, workers=2, backend="process", progress=False,
                               solve_fn=crash_beside_partner_solve)
    assert time.monotonic() - t0 < 15.0  # the partner's first try was cut short, not waited for
    assert (tmp_path / "partner-started").exists()
    entries = read_index(root)["entries"]
    assert len(entries) == 4
    crashed = entries[scenario_key(tiny(CRASH_TOF_S))]
    assert crashed["status"] == "error" and crashed["error"] == WORKER_DIED
    assert crashed["file"] is None and crashed["wall_s"] is None
    # The partner was in flight beside it when the worker died: retried, not blamed.
    for s in (tiny(PARTNER_TOF_S), tiny(84_000.0), tiny(83_000.0)):
        entry = entries[scenario_key(s)]
        assert entry["error"] is None and entry["converged"], entry
    assert (refs.last_run.done, refs.last_run.failed) == (3, 1)
    assert temp_files(root) == []


def test_interrupted_run_leaves_valid_index_and_no_temporary_files(tmp_path):
    root = tmp_path / "set"
    scenarios = [tiny(), tiny(BAD_TOF_S), tiny(84_000.0)]
    with pytest.raises(KeyboardInterrupt):
        generate_references(scenarios, root, backend="serial", progress=False,
                            solve_fn=interrupting_solve)
    entries = read_index(root)["entries"]
    assert list(entries) == [scenario_key(tiny())]  # finished before the interrupt: kept
    assert temp_files(root) == []
    # Interrupted while writing a result file: neither a temporary nor a partial result.
    with pytest.raises(KeyboardInterrupt):
        generate_references(scenarios, root, backend="serial", progress=False,
                            solve_fn=half_saving_solve)
    bad = scenario_key(tiny(BAD_TOF_S))
    assert temp_files(root) == []
    assert not (root / "results" / f"{bad}.npz").exists()
    assert bad not in read_index(root)["entries"]
    # Resuming finishes the rest.
    refs = generate_references(scenarios, root, backend="serial", progress=False,
                               solve_fn=counting_solve)
    assert sorted(CALLS) == [BAD_TOF_S, 84_000.0]
    assert all(scenario_key(s) in refs for s in scenarios)


def test_interrupted_index_write_keeps_previous_index(tmp_path, monkeypatch):
    root = tmp_path / "set"
    generate_references([tiny()], root, backend="serial", progress=False)
    before = (root / "index.json").read_text()
    real_replace = os.replace

    def replace(src, dst):
        if pathlib.Path(dst).name == "index.json":
            raise KeyboardInterrupt  # after the temporary index is written, before the swap
        real_replace(src, dst)

    monkeypatch.setattr(refs_mod.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        generate_references([tiny(84_000.0)], root, backend="serial", progress=False)
    assert (root / "index.json").read_text() == before
    assert temp_files(root) == []


# ----------------------------------------------------------------------------- the set itself
def test_other_format_is_refused(tmp_path):
    (tmp_path / "index.json").write_text(json.dumps({"format": "orbit-raising.references/9",
                                                     "entries": {}}))
    with pytest.raises(ValueError, match=r"orbit-raising\.references/9"):
        ReferenceSet(tmp_path)
    with pytest.raises(FileNotFoundError):
        ReferenceSet(tmp_path / "missing", create=False)
    assert not (tmp_path / "missing").exists()


def test_reference_for_solves_once_then_reads_the_cache(tmp_path):
    root = tmp_path / "cache"
    s = tiny(85_000.0)
    first = reference_for(s, root, solve_fn=counting_solve)
    assert CALLS == [85_000.0] and first.converged
    second = reference_for(s, root, solve_fn=counting_solve)
    assert CALLS == [85_000.0]  # not solved again
    np.testing.assert_array_equal(second.thrust_N, first.thrust_N)
    assert second.cost_N2s == first.cost_N2s
    assert scenario_key(s) in ReferenceSet(root)  # stored for other processes too
    # Other settings are another reference.
    reference_for(s, root, ddp_options={"max_iterations": 60}, solve_fn=counting_solve)
    assert CALLS == [85_000.0, 85_000.0]
    assert len(ReferenceSet(root).entries()) == 2


def test_lookup_sees_entries_written_by_another_writer(tmp_path):
    root = tmp_path / "set"
    reader = ReferenceSet(root)
    assert reader.lookup(tiny()) is None
    reference_for(tiny(), root)  # another ReferenceSet object writes it
    assert reader.lookup(tiny()) is not None
    assert list(ReferenceSet(root).entries()) == [scenario_key(tiny())]


# ---------------------------------------------------------------------------------------- ray
def test_ray_missing_says_how_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ImportError, match=r'pip install "orbit-raising\[ray\]"'):
        generate_references([tiny()], tmp_path, backend="ray", progress=False)
    assert RAY_INSTALL_HINT.endswith('pip install "orbit-raising[ray]"')


def test_ray_backend_gives_the_process_backend_index(tmp_path):
    ray = pytest.importorskip("ray")
    from ray import cloudpickle  # Ray's vendored copy is the one that pickles its tasks

    # Ray workers do not get this test module on their path: ship crashing_solve by value.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    scenarios = [tiny(), tiny(CRASH_TOF_S), tiny(84_000.0)]
    by_process = generate_references(scenarios, tmp_path / "process", workers=2, progress=False,
                                     solve_fn=crashing_solve)
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        by_ray = generate_references(scenarios, tmp_path / "ray", backend="ray", progress=False,
                                     solve_fn=crashing_solve)
        assert ray.is_initialized()  # not ours to shut down
    finally:
        ray.shutdown()
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert without_times(by_ray.entries()) == without_times(by_process.entries())
    assert list(by_ray.entries()) == [scenario_key(s) for s in scenarios]
    assert by_ray.entries()[scenario_key(tiny(CRASH_TOF_S))]["error"] == WORKER_DIED
    assert (by_ray.last_run.done, by_ray.last_run.failed) == (2, 1)
    assert temp_files(tmp_path) == []


# ---------------------------------------------------------------------------------------- CLI
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="orbit-raising")
    register_cli(parser.add_subparsers(dest="command", required=True))
    return parser


def test_cli_runs_and_prints_the_summary(tmp_path, monkeypatch, capsys):
    import training.references.scenarios

    asked = []

    def small_set(kind, n, seed, split, preset, progress):
        assert preset == "paper" and progress is False  # the default preset; --quiet
        asked.append((kind, n, seed, split))
        return [tiny(), not_converging()]

    monkeypatch.setattr(training.references.scenarios, "scenario_set", small_set)
    out = tmp_path / "refs"
    args = _parser().parse_args(["references", "--scenarios", "random", "--n", "2", "--seed", "3",
                                 "--split", "test", "--out", str(out), "--backend", "serial",
                                 "--quiet"])
    assert args.handler(args) == 0
    assert asked == [("random", 2, 3, "test")]
    text = capsys.readouterr().out
    assert "converged     : 1" in text and "not converged : 1" in text and "failed        : 0" in text
    assert str(out / "index.json") in text
    assert len(read_index(out)["entries"]) == 2


@pytest.mark.parametrize("argv, message", [
    (["--n", "0"], "--n must be an integer >= 1"),
    (["--seed", "-1"], "--seed must be an integer >= 0"),
    (["--workers", "0"], "--workers must be an integer >= 1"),
    (["--ray-address", "auto"], "--ray-address needs --backend ray"),
])
def test_cli_bad_input_names_the_field(tmp_path, argv, message):
    args = _parser().parse_args(["references", "--out", str(tmp_path / "x"), *argv])
    with pytest.raises(ValueError, match=message):
        args.handler(args)
    assert not (tmp_path / "x").exists()


def test_cli_refuses_a_file_where_its_folder_goes_before_solving(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out, message in ((blocker, "is a file, not a folder"), (blocker / "set", "is a file, not a folder")):
        args = _parser().parse_args(["references", "--out", str(out), "--n", "1"])
        with pytest.raises(ValueError, match=rf"--out .*{message}"):
            args.handler(args)
    with pytest.raises(ValueError, match="reference set .* is a file, not a folder"):
        ReferenceSet(blocker)
    args = _parser().parse_args(["references", "--out", str(tmp_path / "y"), "--preset", "wide-leo"])
    with pytest.raises(ValueError, match="--preset wide-leo draws random scenarios; it needs --scenarios random"):
        args.handler(args)
    assert blocker.read_text() == "x" and not (tmp_path / "y").exists()


def test_cli_default_out_follows_the_options():
    args = _parser().parse_args(["references"])
    assert (args.scenarios, args.n, args.seed, args.split, args.backend) == ("paper", 16, 0,
                                                                            "train", "process")
    assert refs_mod.default_out("random", "test", 7) == pathlib.Path(
        "outputs/references/random-test-seed7")


def test_options_keyed_only_if_set_leave_default_keys_unchanged():
    from training.references.sets import KEYED_ONLY_IF_SET, REFERENCE_OPTIONS, canonical_ddp_options

    s = Scenario.paper()
    default = canonical_ddp_options()
    # the references' own defaults (the revolution search) differ from the solver's: keyed
    assert set(KEYED_ONLY_IF_SET) & set(default) == set(REFERENCE_OPTIONS)
    assert not set(KEYED_ONLY_IF_SET) & set(canonical_ddp_options(reference=False))
    assert "max_iterations" in default  # every other option is always in the key
    for name in set(KEYED_ONLY_IF_SET) - set(REFERENCE_OPTIONS):
        assert scenario_key(s, ddp_options={name: DDPOptions().to_dict()[name]}) == scenario_key(s)
    assert scenario_key(s, ddp_options={"fallback": False}) != scenario_key(s)
    assert canonical_ddp_options({"fallback": False})["fallback"] is False


#: ``scenario_key(tiny())`` before the revolution search existed (commit 3a07940): the key of
#: every reference solved then, which ``{"revolution_search": 0}`` keeps.
KEY_BEFORE_THE_SEARCH = "70352494c86cae17"


def test_references_search_the_revolutions_by_default_and_old_sets_keep_their_keys(tmp_path):
    from training.references.sets import canonical_ddp_options

    s = tiny()
    assert canonical_ddp_options()["revolution_search"] == 1
    assert "revolution_search" not in canonical_ddp_options({"revolution_search": 0})
    assert scenario_key(s, ddp_options={"revolution_search": 0}) == KEY_BEFORE_THE_SEARCH
    assert scenario_key(s) == scenario_key(s, ddp_options={"revolution_search": 1}) != KEY_BEFORE_THE_SEARCH
    assert scenario_key(s, ddp_options={"revolution_search": 2}) != scenario_key(s)
    # a set solved without the search (as every set before it): valid, found under its old key
    root = tmp_path / "refs"
    generate_references([s], root, backend="serial", progress=False, ddp_options={"revolution_search": 0})
    entry = read_index(root)["entries"][KEY_BEFORE_THE_SEARCH]
    assert "revolution_search" not in entry["ddp_options"]  # as in the entries written before
    old = ReferenceSet(root)
    assert old.problems() == {} and KEY_BEFORE_THE_SEARCH in old
    assert old.lookup(s, ddp_options={"revolution_search": 0}).revolution_costs is None
    assert old.lookup(s) is None  # not a searched reference: solved again, not mistaken for one
    searched = reference_for(s, root, solve_fn=counting_solve)
    assert CALLS == [s.tof_s] and searched.options.revolution_search == 1
    assert len(searched.revolution_costs) == 3 and searched.revolutions in searched.revolution_costs
    assert ReferenceSet(root).problems() == {} and set(ReferenceSet(root).entries()) == {KEY_BEFORE_THE_SEARCH,
                                                                                         scenario_key(s)}


def test_cli_refuses_a_second_run_into_the_same_folder(tmp_path):
    from training.jobs.files import exclusive_lock

    out = tmp_path / "refs"
    out.mkdir()
    args = _parser().parse_args(["references", "--out", str(out), "--n", "1", "--backend", "serial", "--quiet"])
    with exclusive_lock(out / refs_mod.RUN_LOCK_NAME, "held by this test"):
        with pytest.raises(ValueError, match=r"another 'orbit-raising references' run is generating into .*"
                                             r"wait for it to finish.*or use another --out"):
            args.handler(args)
    assert not (out / "index.json").exists()  # nothing solved beside the other run


def test_large_draws_show_progress(monkeypatch, capsys):
    import training.references.scenarios as scenarios

    monkeypatch.setattr(scenarios, "PROGRESS_MIN_DRAWS", 3)
    assert len(scenarios.random_scenarios(2, 0, progress=True)) == 2
    assert "drawing scenarios" not in capsys.readouterr().err  # small sets: no bar
    drawn = scenarios.random_scenarios(3, 0, progress=True)
    assert "drawing scenarios" in capsys.readouterr().err
    assert drawn == scenarios.random_scenarios(3, 0)  # the bar does not change the draws
