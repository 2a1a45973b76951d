"""The command line's front doors: what each command refuses before its work (with one line
and exit status 2, no traceback), what it reports when interrupted, and the flags and
warnings of ``evaluate``. Every test stops the command before any solve or episode."""

from __future__ import annotations

import argparse
import json
import os
import math
import sys
import types
from typing import Callable

import pytest

from orbit_env import Scenario
from training import ddp_suite as suite
from training.cli import build_parser, main
from training.evaluation import evaluate as ev
from training.evaluation import loaders
from training.jobs.files import check_distinct_outputs, check_own_folder, write_json_atomic
from training.references import sets as references
from orbit_env.sampler import PRESET_NAMES
from training.references.scenarios import preset_mismatch, scenario_set
from training.references.sets import ReferenceSet


class _Stop(Exception):
    """Raised by a stand-in for a command's work: the command got past its checks."""


def _work(calls: list) -> Callable[..., None]:
    """A stand-in for a command's work that records its call and stops the command."""
    def stand_in(*args, **kwargs):
        calls.append(kwargs)
        raise _Stop
    return stand_in


def _refused(capsys, argv: list[str], *needles: str) -> str:
    """Runs ``argv``; asserts exit status 2 and one line on stderr naming the command and
    holding every needle; returns the line."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"orbit-raising {argv[0]}: error: "), err[0]
    for needle in needles:
        assert needle in err[0], (needle, err[0])
    return err[0]


def _stubbed(monkeypatch, module, names: tuple[str, ...]) -> list:
    """``module``'s ``names`` replaced by :func:`_work`; returns the list of their calls."""
    calls: list = []
    for name in names:
        monkeypatch.setattr(module, name, _work(calls))
    return calls


@pytest.fixture
def no_episodes(monkeypatch) -> list:
    """``evaluate``'s scoring replaced by :func:`_work` (its calls listed)."""
    return _stubbed(monkeypatch, ev, ("evaluate", "compare"))


@pytest.fixture
def no_torch(monkeypatch) -> None:
    """A stand-in for torch, whose threads ``evaluate`` sets for a policy that is no baseline
    (spares the test torch's import)."""
    monkeypatch.setitem(sys.modules, "torch", types.SimpleNamespace(set_num_threads=lambda n: None))


@pytest.fixture
def no_cases(monkeypatch) -> list:
    """``ddp-suite``'s case solve replaced by :func:`_work` (its calls listed)."""
    return _stubbed(monkeypatch, suite, ("run_case", "_warm_up"))


def _failed_case(seed, index, revolutions, budget, solver=suite.SOLVER, family=suite.RANDOM, propellant=False):
    """A stand-in for :func:`training.ddp_suite.run_case`: the case's record, failed unsolved."""
    case = suite.draw_case(seed, index, revolutions, family)
    return suite._record(case, seed, budget_s=None, status="error: not solved by this test", outcome="failed",
                         failure="error", wall_s=0.0)


# ------------------------------------------------------------------ two outputs, one path
def test_evaluate_refuses_one_path_for_two_outputs_before_any_work(tmp_path, capsys, no_episodes):
    same = tmp_path / "same.out"
    base = ["evaluate", "--model", "linear-guidance", "--cache", str(tmp_path / "cache")]
    _refused(capsys, base + ["--json", str(same), "--markdown", str(same)], "--json and --markdown both name")
    assert not same.exists()
    (tmp_path / "sub").mkdir()
    same.write_text("kept")
    _refused(capsys, base + ["--json", str(same), "--markdown", str(tmp_path / "sub" / ".." / "same.out")],
             "--json and --markdown")
    _refused(capsys, base + ["--json", str(same), "--plots", str(same)], "--json and --plots")
    assert same.read_text() == "kept" and not no_episodes


# --------------------------------------------------------------- a folder of another program
def test_ddp_suite_refuses_a_folder_of_another_program(tmp_path, capsys, no_cases):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "results.json").write_text('{"mine": 1}')
    (foreign / "results.md").write_text("# not a suite\n")
    _refused(capsys, ["ddp-suite", "--n", "1", "--out", str(foreign), "--quiet"],
             f"--out {str(foreign)!r} is not a ddp-suite folder", "results.json")
    assert sorted(p.name for p in foreign.iterdir()) == ["results.json", "results.md"]
    assert (foreign / "results.json").read_text() == '{"mine": 1}'
    refs = tmp_path / "refs"
    ReferenceSet(refs)  # a reference set's folder: index.json and results/
    _refused(capsys, ["ddp-suite", "--n", "1", "--out", str(refs), "--quiet"], "is not a ddp-suite folder",
             "index.json")
    assert not (refs / suite.SUITE_FILE).exists() and not no_cases


def test_references_refuses_a_ddp_suite_folder(tmp_path, capsys, monkeypatch):
    calls: list = []
    monkeypatch.setattr(references, "generate_references", _work(calls))
    monkeypatch.setattr("training.references.scenarios.scenario_set", _work(calls))
    out = tmp_path / "suite"
    suite.open_suite(out, suite._suite_params(0, suite.REVOLUTIONS, suite.BUDGET))
    _refused(capsys, ["references", "--out", str(out), "--backend", "serial", "--quiet"],
             f"--out {str(out)!r} is not a reference set", "suite.json")
    assert not (out / references.INDEX_NAME).exists() and not calls


def test_a_commands_own_folder_still_resumes(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(suite, "run_case", _failed_case)
    out = tmp_path / "suite"
    assert main(["ddp-suite", "--n", "1", "--out", str(out), "--quiet"]) == 1  # the case failed
    assert main(["ddp-suite", "--n", "2", "--out", str(out), "--quiet"]) == 1  # resumed: suite.json there
    assert json.loads((out / suite.RESULTS_FILE).read_text())["suite"]["finished"] == 2
    refs = tmp_path / "refs"
    ReferenceSet(refs)
    monkeypatch.setattr("training.references.scenarios.scenario_set", lambda *a, **k: [Scenario.paper()])
    monkeypatch.setattr(references, "generate_references", lambda scenarios, root, **k: ReferenceSet(root))
    assert main(["references", "--out", str(refs), "--backend", "serial", "--quiet"]) == 0
    capsys.readouterr()


# -------------------------------------------------------------------- interrupt's folder
def test_interrupted_references_name_the_folder_of_their_preset(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    drawn: list = []

    def interrupted_solve(scenarios, root, **kwargs):
        drawn.append((list(scenarios), root))
        raise KeyboardInterrupt

    monkeypatch.setattr(references, "generate_references", interrupted_solve)
    argv = ["references", "--scenarios", "random", "--preset", "eclipse", "--n", "8", "--seed", "5",
            "--backend", "serial", "--quiet"]
    assert main(argv) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "interrupted (Ctrl-C)" in err[0], err
    folder = os.path.join("outputs", "references", "random-eclipse-train-seed5")
    assert f"in {folder};" in err[0] and "random-train-seed5" not in err[0]
    (scenarios, root), = drawn
    assert str(root) == folder and (tmp_path / folder).is_dir()  # the folder the run really used
    assert scenarios == scenario_set("random", 8, 5, "train", "eclipse")


# ------------------------------------------------------------ unusable outputs: one line
def test_ddp_suite_refuses_a_file_where_its_folder_goes(tmp_path, capsys, no_cases):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for out in (afile, afile / "sub"):
        _refused(capsys, ["ddp-suite", "--n", "1", "--out", str(out), "--quiet"],
                 f"--out {str(out)!r}: {str(afile)!r} is a file, not a folder")
    assert afile.read_text() == "x" and not no_cases


def test_ddp_suite_names_a_parameters_file_that_is_a_folder(tmp_path, capsys, no_cases):
    out = tmp_path / "suite"
    (out / suite.SUITE_FILE).mkdir(parents=True)
    _refused(capsys, ["ddp-suite", "--n", "1", "--out", str(out), "--quiet"],
             f"{out / suite.SUITE_FILE} (the suite's parameters) is unreadable")
    _refused(capsys, ["ddp-suite", "--report", "--out", str(out)], str(out / suite.SUITE_FILE))
    assert not no_cases


def test_ddp_suite_report_names_an_undecodable_parameters_file(tmp_path, capsys):
    out = tmp_path / "suite"
    out.mkdir()
    meta = out / suite.SUITE_FILE
    for content in (b"\xff\xfe\x00\x81binary", b"[1, 2]"):
        meta.write_bytes(content)
        _refused(capsys, ["ddp-suite", "--report", "--out", str(out)], f"{meta} (the suite's parameters) is unreadable")
    assert not (out / suite.RESULTS_FILE).exists()


def test_paper_refuses_a_file_as_its_folder_before_solving(tmp_path, capsys, monkeypatch):
    import ddp_baseline.cli

    calls: list = []
    monkeypatch.setattr(ddp_baseline.cli, "timed_solve_with_warm_up", _work(calls))
    afile = tmp_path / "afile"
    afile.write_text("x")
    _refused(capsys, ["paper", "--out", str(afile), "--no-plots", "--quiet"],
             f"--out {str(afile)!r}: {str(afile)!r} is a file, not a folder")
    (tmp_path / "out" / "summary.json").mkdir(parents=True)
    _refused(capsys, ["paper", "--out", str(tmp_path / "out"), "--no-plots", "--quiet"], "summary.json' is a folder")
    assert afile.read_text() == "x" and not calls


def test_simulate_refuses_an_unwritable_json_before_propagating(tmp_path, capsys, monkeypatch):
    import orbit_env.cli

    calls: list = []
    monkeypatch.setattr(orbit_env.cli, "propagate", _work(calls))
    folder = tmp_path / "adir"
    folder.mkdir()
    _refused(capsys, ["simulate", "--json", str(folder)], f"--json {str(folder)!r} is a folder; give a file name")
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "no-such-folder" / "x.json")
    _refused(capsys, ["simulate", "--json", str(dangling)], "--json", "cannot be written")
    assert not calls


# ---------------------------------------------------- outputs really opened before the work
def test_evaluate_opens_its_json_before_the_episodes(tmp_path, capsys, no_episodes, no_torch):
    # a link to a missing folder: the folder it is in is writable, the file cannot be opened
    dangling = tmp_path / "e.json"
    dangling.symlink_to(tmp_path / "no-such-folder" / "e.json")
    base = ["evaluate", "--model", "linear-guidance", "--cache", str(tmp_path / "cache")]
    _refused(capsys, base + ["--json", str(dangling)], f"--json {str(dangling)!r}: the file cannot be written")
    _refused(capsys, base + ["--json", str(tmp_path / "ok.json"), "--markdown", str(dangling)], "--markdown")
    assert not no_episodes and not (tmp_path / "ok.json").exists()  # the check leaves no file behind
    existing = tmp_path / "old.json"
    existing.write_text("old")
    with pytest.raises(_Stop):  # past the checks: to the episodes
        main(base + ["--json", str(existing)])
    assert existing.read_text() == "old"  # opened for appending, left as it was


# ----------------------------------------------------------------------- smaller: evaluate
def _evaluate_help() -> str:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return next(a.help for a in sub.choices["evaluate"]._actions if "--model" in a.option_strings)


def test_evaluate_model_help_lists_the_registered_models(monkeypatch):
    text = _evaluate_help()
    assert "'linear-guidance'" in text and all(name in text for name in ev.BASELINES)
    monkeypatch.setattr(loaders, "_LOADERS", list(loaders.registered_loaders()))
    loaders.register_loader(loaders.PolicyLoader("front-door-test", lambda spec: False, lambda spec: None,
                                                 lambda: "'a-loader-of-this-test'"))
    assert "'a-loader-of-this-test'" in _evaluate_help()  # derived from the registry


def test_evaluate_batch_episodes_reaches_the_scorer(tmp_path, capsys, no_episodes, no_torch):
    base = ["evaluate", "--model", "linear-guidance", "--json", str(tmp_path / "e.json"),
            "--cache", str(tmp_path / "cache")]
    _refused(capsys, base + ["--batch-episodes", "0"], "batch-episodes must be an integer >= 1")
    assert not no_episodes
    with pytest.raises(_Stop):
        main(base + ["--batch-episodes", "4", "--episodes", "2"])
    assert no_episodes[0]["batch_episodes"] == 4


class _DeclaredPolicy:
    """A policy that declares the presets it was trained for."""

    name = "declares-paper"
    presets = ["paper"]
    env_kwargs: dict = {}


def test_evaluate_warns_on_stderr_of_a_preset_the_model_does_not_declare(tmp_path, capsys, monkeypatch,
                                                                           no_episodes, no_torch):
    monkeypatch.setattr(ev, "resolve_policy", lambda spec: _DeclaredPolicy())
    base = ["evaluate", "--model", "declares-paper", "--json", str(tmp_path / "e.json"),
            "--cache", str(tmp_path / "cache"), "--quiet"]
    with pytest.raises(_Stop):
        main(base + ["--preset", "wide-leo"])
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["orbit-raising evaluate: warning: model 'declares-paper' declares presets ['paper']; "
                   "scored on preset 'wide-leo', which it was not trained for"]
    with pytest.raises(_Stop):
        main(base + ["--preset", "paper"])
    assert capsys.readouterr().err == ""


def test_evaluate_warns_of_an_undeclared_preset_and_refuses_a_wrong_label(monkeypatch):
    calls: list = []
    monkeypatch.setattr(ev, "reference_fn_for", _work(calls))
    drawn = scenario_set("random", 1, 0, "test", "wide-leo")
    with pytest.warns(UserWarning, match="declares presets \\['paper'\\]; scored on preset 'wide-leo'"):
        with pytest.raises(_Stop):
            ev.evaluate(_DeclaredPolicy(), drawn, preset="wide-leo")
    assert len(calls) == 1  # the label is right: on to the references
    with pytest.raises(ValueError, match="preset 'eclipse' does not describe the scenarios: scenario 0 is no draw"):
        ev.evaluate("nominal", [Scenario.paper()], preset="eclipse")
    with pytest.raises(ValueError, match="preset 'many-rev' does not describe the scenarios: .*n_stages"):
        ev.evaluate("nominal", [Scenario.paper()], preset="many-rev")
    assert len(calls) == 1  # refused before any reference or episode


# ----------------------------------------------------------------------- smaller: ddp-suite
def test_long_raise_suite_resumes_over_a_revolution_range_it_does_not_use(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(suite, "run_case", _failed_case)
    out = tmp_path / "long"
    argv = ["ddp-suite", "--family", "long-raise", "--n", "1", "--out", str(out), "--quiet"]
    assert main(argv) == 1
    assert main(argv + ["--max-revolutions", "50", "--n", "2"]) == 1  # resumed, not refused
    assert json.loads((out / suite.SUITE_FILE).read_text())["revolutions"] == list(suite.REVOLUTIONS)
    assert json.loads((out / suite.RESULTS_FILE).read_text())["suite"]["finished"] == 2
    random_out = tmp_path / "random"
    suite.open_suite(random_out, suite._suite_params(0, suite.REVOLUTIONS, suite.BUDGET))
    _refused(capsys, ["ddp-suite", "--n", "1", "--out", str(random_out), "--max-revolutions", "50", "--quiet"],
             "holds a suite with parameters")  # the random family draws from the range


# ------------------------------------------------------------------ the helpers themselves
def test_distinct_outputs_compare_resolved_paths_and_skip_unset_ones(tmp_path):
    (tmp_path / "d").mkdir()
    check_distinct_outputs({"--json": tmp_path / "a", "--markdown": None, "--plots": tmp_path / "b"})
    with pytest.raises(ValueError, match="--json and --plots both name"):
        check_distinct_outputs({"--json": tmp_path / "a", "--markdown": None, "--plots": tmp_path / "d" / ".." / "a"})


def test_own_folder_allows_new_empty_and_own_folders_only(tmp_path):
    mine = lambda p: (p / "marker").exists()  # noqa: E731
    folder = tmp_path / "f"
    assert check_own_folder(folder, "--out", "a test folder", mine) == folder  # missing
    (folder / "results").mkdir(parents=True)
    (folder / ".lock").write_text("")
    check_own_folder(folder, "--out", "a test folder", mine, ignore=(".lock", "results"))  # only its own
    (folder / "results" / "x").write_text("")  # an ignored folder that holds something counts
    with pytest.raises(ValueError, match=r"--out .* is not a test folder and is not empty \(it holds results\)"):
        check_own_folder(folder, "--out", "a test folder", mine, ignore=(".lock", "results"))
    (folder / "marker").write_text("")
    check_own_folder(folder, "--out", "a test folder", mine)


def test_atomic_json_keeps_the_old_file_when_a_write_fails(tmp_path):
    path = tmp_path / "o.json"
    write_json_atomic(path, {"a": [1, 2]}, indent=2)
    assert path.read_text() == json.dumps({"a": [1, 2]}, indent=2) + "\n"
    with pytest.raises(ValueError):
        write_json_atomic(path, {"a": math.nan})  # strict JSON: no NaN
    assert json.loads(path.read_text()) == {"a": [1, 2]} and os.listdir(tmp_path) == ["o.json"]


def test_headline_gap_is_the_gap_of_what_the_reference_minimises():
    summary = {"mean_gap": 0.25, "mean_propellant_gap": 0.01}
    assert ev.headline_gaps(summary, "energy") == {"cost": "energy", "mean_gap": 0.25, "mean_energy_gap": 0.25}
    assert ev.headline_gaps(summary, "propellant") == {"cost": "propellant", "mean_gap": 0.01,
                                                       "mean_energy_gap": 0.25}


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_every_draw_of_a_preset_matches_its_label(preset):
    drawn = scenario_set("random", 3, 1, "test", preset)
    assert [preset_mismatch(s, preset) for s in drawn] == [None] * 3
    assert ev.check_preset_label(preset, drawn) == preset
    others = [p for p in PRESET_NAMES if p != preset and any(preset_mismatch(s, p) for s in drawn)]
    assert others  # the label says something: some other preset's label is refused
