"""The seeded DDP benchmark suite: its distribution, bookkeeping, replay and resume.

A slice of 50 cases of 2-4 revolutions is solved once (about a minute on one core); the
pass rate is recorded by the suite, not asserted here.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import ddp_baseline
from orbit_env import Scenario, propagate
from orbit_env.constants import R_EARTH_KM

import training.ddp_suite as suite

SLICE = {"n": 50, "seed": 3, "revolutions": (2.0, 4.0), "budget": None}


@pytest.fixture(scope="module")
def slice_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite")
    summary = suite.run_suite(SLICE["n"], SLICE["seed"], out, workers=1, revolutions=SLICE["revolutions"],
                              budget=SLICE["budget"])
    return out, summary, json.loads((out / suite.RESULTS_FILE).read_text())


def _solution(rec):
    """What must not depend on the run: everything but the times."""
    return {k: v for k, v in rec.items() if k not in ("wall_s", "cpu_s")}


def test_draws_follow_the_documented_distribution():
    cases = [suite.draw_case(0, j) for j in range(300)]
    revs = np.array([c["revolutions"] for c in cases])
    assert revs.min() >= 10.0 and revs.max() <= 300.0
    # 1 / R uniform: median 1 / mean(1/10, 1/300) = 19.4 revolutions
    assert 0.4 < np.mean(revs < 19.35) < 0.6
    assert np.any(revs > 100.0)
    for c in cases:
        s = Scenario.from_dict(c["scenario"])
        assert 40 <= c["stages_per_rev"] <= 60 and s.n_stages == round(c["revolutions"] * c["stages_per_rev"])
        assert 300.0 <= s.initial.a_km - R_EARTH_KM <= 1000.0 and s.target.a_km > s.initial.a_km
        assert s.j2 and 0.0 <= s.initial.i_deg < 180.0 and 0.0 <= s.target.i_deg < 180.0
        assert (s.initial.e == 0.0) == c["circular_initial"] and (s.target.e == 0.0) == c["circular_target"]
        assert (s.initial.i_deg == 0.0) == c["equatorial_initial"]
        assert (s.target.i_deg == 0.0) == c["equatorial_target"]
        assert abs(s.target.i_deg - s.initial.i_deg) <= 1.0 + 1e-12
        assert s.nominal_thrust_N[1:] == (0.0, 0.0) and s.nominal_thrust_N[0] > 0.0
        if c["bounded"]:
            assert 1.2 - 1e-12 <= s.u_max_N / s.nominal_thrust_N[0] <= 4.0 + 1e-12
        else:
            assert s.u_max_N is None
    for key, low, high in (("bounded", 0.4, 0.6), ("circular_initial", 0.1, 0.3), ("equatorial_initial", 0.04, 0.17)):
        assert low < np.mean([c[key] for c in cases]) < high, key
    assert any(c["equatorial_target"] for c in cases)
    incl = [Scenario.from_dict(c["scenario"]).initial.i_deg for c in cases]
    assert max(incl) > 170.0 and np.mean(np.array(incl) > 90.0) > 0.3  # retrograde orbits too


def test_draws_depend_on_seed_and_index_only():
    assert suite.draw_case(5, 7) == suite.draw_case(5, 7)
    assert suite.draw_case(5, 7)["scenario"] != suite.draw_case(6, 7)["scenario"]
    assert suite.draw_case(5, 7)["scenario"] != suite.draw_case(5, 8)["scenario"]


def test_singular_orbits_need_modified_equinoctial_elements():
    case = next(c for c in (suite.draw_case(0, j) for j in range(100)) if c["equatorial_initial"])
    s = Scenario.from_dict(case["scenario"])
    with pytest.raises(ValueError):
        ddp_baseline.solve(s, "kepler")
    assert propagate(s, elements="mee").completed


def _status_class(status: str) -> str:
    """How the readable status reads: the structure and the text must agree."""
    if status == "converged":
        return "converged"
    return "infeasible" if status.startswith(ddp_baseline.INFEASIBLE_PREFIX) else "failed"


def test_records_carry_the_structured_outcome_and_certificate():
    """An energy certificate is recorded as such from the result's structure, the summary
    counts it by kind, and a rewording of the status would not change either."""
    rec, result = suite.solve_case(0, 0, (2.0, 4.0))  # a short case: the record's fields
    assert result is not None and rec["outcome"] == str(result.outcome) == _status_class(rec["status"])
    record_of = {"index": 0, "revolutions": 10.0, "bounded": True, "equatorial_initial": False,
                 "circular_initial": False, "iterations": 3, "iteration_0": False, "wall_s": 1.0, "cpu_s": 1.0}
    energy = ddp_baseline.solve(Scenario.paper(u_max_N=0.05, nominal_thrust_N=(0.05, 0.0, 0.0)), "mee")
    assert energy.certificate.kind == "energy" and str(energy.outcome) == "infeasible", energy.status
    summary = suite.summarize([{**record_of, "outcome": "infeasible", "certificate": "energy", "failure": None,
                                "status": "reworded: anything"},
                               {**record_of, "index": 1, "outcome": "failed", "certificate": None,
                                "failure": "line_search_failed", "status": "infeasible: says the text"}])
    assert summary["infeasible_certificates"] == {"energy": 1}
    assert summary["failures"] == {"line_search_failed": 1}


def test_slice_counts_add_up(slice_run):
    out, summary, results = slice_run
    cases = results["cases"]
    assert [c["index"] for c in cases] == list(range(SLICE["n"]))
    for name, g in summary["groups"].items():
        assert g["converged"] + g["infeasible"] + g["failed"] == g["n"], name
    groups = summary["groups"]
    assert groups["all"]["n"] == SLICE["n"] == groups["bounded"]["n"] + groups["unbounded"]["n"]
    assert sum(summary["failures"].values()) == groups["all"]["failed"]
    for c in cases:
        assert c["outcome"] == _status_class(c["status"])  # the structure and the text agree
        assert (c["certificate"] is not None) == (c["outcome"] == "infeasible")
        assert (c["failure"] is not None) == (c["outcome"] == "failed")
        assert c["wall_s"] > 0.0 and 2.0 <= c["revolutions"] <= 4.0
        if c["error"] is None:
            assert c["iterations"] >= 0 and c["iteration_0"] == (c["iterations"] == 0)
    table = (out / suite.TABLE_FILE).read_text()
    assert f"| all | {SLICE['n']} | {groups['all']['converged']} " in table
    assert len((out / suite.CASES_FILE).read_text().splitlines()) == SLICE["n"]


def test_every_converged_solution_replays_to_its_cost(slice_run):
    _, summary, results = slice_run
    converged = [c for c in results["cases"] if c["outcome"] == "converged"]
    assert converged, "no case of the slice converged: nothing to replay"
    assert summary["replay_mismatch"] == []
    for c in converged:
        assert c["replay_completed"] and c["replay_max_abs_dx"] <= suite.REPLAY_TOL
        assert c["replay_cost_N2s"] == pytest.approx(c["cost_N2s"], rel=1e-9)
    # independently of the suite's own bookkeeping: solve one again and fly it
    c = converged[0]
    rec, res = suite.solve_case(SLICE["seed"], c["index"], SLICE["revolutions"])
    assert _solution(rec) == _solution(c)
    s = Scenario.from_dict(c["scenario"])
    replay = propagate(s, res.thrust_N)
    assert replay.completed and replay.cost_N2s == pytest.approx(c["cost_N2s"], rel=1e-12)
    np.testing.assert_allclose(replay.kepler[-1], res.kepler[-1], rtol=1e-10, atol=1e-8)


def test_interrupted_run_resumes_to_the_same_records(slice_run, tmp_path):
    _, _, results = slice_run
    n = 6

    def stop_after_three(rec, done, total):
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        suite.run_suite(n, SLICE["seed"], tmp_path, revolutions=SLICE["revolutions"], budget=None,
                        progress=stop_after_three)
    kept = (tmp_path / suite.CASES_FILE).read_text().splitlines()
    assert len(kept) == 3
    with open(tmp_path / suite.CASES_FILE, "a") as fh:  # a line torn by a kill
        fh.write('{"index": 4, "outcome": "conv')
    solved = []
    suite.run_suite(n, SLICE["seed"], tmp_path, revolutions=SLICE["revolutions"], budget=None,
                    progress=lambda rec, done, total: solved.append(rec["index"]))
    assert sorted(solved) == [3, 4, 5]  # only the missing cases
    again = json.loads((tmp_path / suite.RESULTS_FILE).read_text())["cases"]
    assert [_solution(c) for c in again] == [_solution(c) for c in results["cases"][:n]]
    with pytest.raises(ValueError, match="parameters"):
        suite.run_suite(n, SLICE["seed"] + 1, tmp_path, revolutions=SLICE["revolutions"], budget=None)


def test_edited_records_are_solved_again_and_reported(slice_run, tmp_path, caplog):
    out, _, results = slice_run
    n = 4
    (tmp_path / suite.SUITE_FILE).write_text((out / suite.SUITE_FILE).read_text())
    lines = [json.loads(line) for line in (out / suite.CASES_FILE).read_text().splitlines()][:n]
    assert all(rec["checksum"] == suite.checksum(rec) for rec in lines)
    lines[0]["cost_N2s"] = -5.0  # an edited number
    lines[1]["iterations"] = -7
    lines[2]["scenario"]["initial"]["a_km"] += 1.0  # an edited orbit, checksum made to match
    lines[2]["checksum"] = suite.checksum(lines[2])
    (tmp_path / suite.CASES_FILE).write_text("".join(json.dumps(r) + "\n" for r in lines))
    solved = []
    with caplog.at_level("WARNING", logger="training.ddp_suite"):
        suite.run_suite(n, SLICE["seed"], tmp_path, revolutions=SLICE["revolutions"], budget=SLICE["budget"],
                        progress=lambda rec, done, total: solved.append(rec["index"]))
    assert sorted(solved) == [0, 1, 2]  # the intact record 3 is kept
    assert "3 finished case record(s) do not match their checksum or their draw" in caplog.text
    again = json.loads((tmp_path / suite.RESULTS_FILE).read_text())["cases"]
    assert [_solution(c) for c in again] == [_solution(c) for c in results["cases"][:n]]


def test_report_of_a_partial_folder(slice_run, tmp_path):
    out, _, results = slice_run
    (tmp_path / suite.SUITE_FILE).write_text((out / suite.SUITE_FILE).read_text())
    lines = (out / suite.CASES_FILE).read_text().splitlines()
    (tmp_path / suite.CASES_FILE).write_text("\n".join(lines[:10]) + "\n")
    summary = suite.report(tmp_path)
    assert summary["groups"]["all"]["n"] == 10
    assert "10 cases" in (tmp_path / suite.TABLE_FILE).read_text()
    with pytest.raises(ValueError, match="no readable suite"):
        suite.report(tmp_path / "nothing")


def test_report_keeps_the_description_of_the_run(slice_run, tmp_path):
    """A report of a finished folder credits the solver that ran it, not the code of the time
    of reporting; a report with more cases than that run's describes itself."""
    out, _, _ = slice_run
    for name in (suite.SUITE_FILE, suite.CASES_FILE):
        (tmp_path / name).write_text((out / name).read_text())
    results = json.loads((out / suite.RESULTS_FILE).read_text())
    results["suite"].update(solver_source="elsewhere at abc1234", date_utc="2000-01-01 00:00", workers=7)
    (tmp_path / suite.RESULTS_FILE).write_text(json.dumps(results))
    suite.report(tmp_path)
    meta = json.loads((tmp_path / suite.RESULTS_FILE).read_text())["suite"]
    assert (meta["solver_source"], meta["date_utc"], meta["workers"]) == ("elsewhere at abc1234", "2000-01-01 00:00", 7)
    assert "elsewhere at abc1234" in (tmp_path / suite.TABLE_FILE).read_text()
    results["suite"]["finished"] = 3  # an earlier, partial report
    (tmp_path / suite.RESULTS_FILE).write_text(json.dumps(results))
    suite.report(tmp_path)
    meta = json.loads((tmp_path / suite.RESULTS_FILE).read_text())["suite"]
    assert meta["solver_source"] == suite.solver_source(suite.SOLVER) and meta["workers"] is None


def test_budget_stops_a_long_solve(tmp_path):
    rec, res = suite.solve_case(0, 1, (10.0, 10.0), budget=(1e-3, 0.0))
    assert res is None and rec["status"] == suite.TIME_BUDGET and rec["outcome"] == "failed"
    assert rec["iterations"] >= 1


@pytest.mark.parametrize("kwargs, match", [
    ({"n": 0}, "n must be"), ({"seed": -1}, "seed must be"), ({"workers": 0}, "workers must be"),
    ({"revolutions": (20.0, 10.0)}, "revolutions"), ({"budget": (0.0, 1.0)}, "budget"),
])
def test_bad_arguments_are_refused(tmp_path, kwargs, match):
    args = {"n": 1, "seed": 0, "out": tmp_path, **kwargs}
    with pytest.raises(ValueError, match=match):
        suite.run_suite(**args)


def test_orbit_raising_ddp_suite_command(slice_run, tmp_path, capsys):
    from training.cli import main

    out, _, _ = slice_run
    assert main(["ddp-suite", "--report", "--out", str(out)]) in (0, 1)
    assert f"| all | {SLICE['n']} |" in capsys.readouterr().out
    assert main(["ddp-suite", "--n", "0", "--out", str(tmp_path)]) == 2
    assert "n must be an integer >= 1" in capsys.readouterr().err


@pytest.mark.slow
def test_worker_processes_give_the_serial_records(slice_run, tmp_path):
    _, _, results = slice_run
    suite.run_suite(4, SLICE["seed"], tmp_path, workers=2, revolutions=SLICE["revolutions"], budget=None)
    cases = json.loads((tmp_path / suite.RESULTS_FILE).read_text())["cases"]
    assert [_solution(c) for c in cases] == [_solution(c) for c in results["cases"][:4]]


def test_another_solver_is_named_and_recorded(tmp_path):
    with pytest.raises(ValueError, match="module:function"):
        suite.solver_function("ddp_baseline.solve")
    with pytest.raises(ValueError, match="module:function"):
        suite.run_suite(1, 0, tmp_path, solver="ddp_baseline:no_such_function")
    rec, _ = suite.solve_case(SLICE["seed"], 0, SLICE["revolutions"], solver="ddp_baseline.api:solve")
    assert rec["outcome"] in suite.OUTCOMES


def test_a_folder_in_use_is_refused(tmp_path):
    from training.jobs.files import exclusive_lock

    with exclusive_lock(tmp_path / suite.LOCK_FILE, "held by this test"):
        with pytest.raises(ValueError, match="another run is using"):
            suite.run_suite(1, 0, tmp_path)


def test_compare_two_folders_case_by_case(slice_run, tmp_path):
    out, _, results = slice_run
    other = tmp_path / "other"
    other.mkdir()
    (other / suite.SUITE_FILE).write_text((out / suite.SUITE_FILE).read_text())
    cases = results["cases"][:20]
    flipped = [{**c, "outcome": "infeasible", "status": "infeasible: test"} if c["outcome"] == "failed" else c
               for c in cases]
    # another run's records, sealed as every run seals them
    (other / suite.CASES_FILE).write_text("".join(json.dumps({**c, "checksum": suite.checksum(c)}) + "\n"
                                                  for c in flipped))
    text = suite.compare(out, other)
    n_failed = sum(c["outcome"] == "failed" for c in cases)
    n_conv = sum(c["outcome"] == "converged" for c in cases)
    assert "Same 20 cases" in text
    assert f"| failed | 0 | {n_failed} | 0 | {n_failed} |" in text
    assert f"| converged | {n_conv} | 0 | 0 | {n_conv} |" in text
    with pytest.raises(ValueError, match="share no finished case"):
        (other / suite.CASES_FILE).write_text("")
        suite.compare(out, other)


def test_a_truncated_parameters_file_is_named_with_what_to_do(tmp_path):
    suite.open_suite(tmp_path, {"seed": 0, "revolutions": [1, 2]})
    assert not (tmp_path / (suite.SUITE_FILE + ".tmp")).exists()  # written whole, then moved
    text = (tmp_path / suite.SUITE_FILE).read_text()
    (tmp_path / suite.SUITE_FILE).write_text(text[: len(text) // 2])  # a torn write
    with pytest.raises(ValueError, match=rf"{suite.SUITE_FILE} \(the suite's parameters\) is unreadable: .*"
                                         r"delete it and run again .*use another --out") as info:
        suite.open_suite(tmp_path, {"seed": 0, "revolutions": [1, 2]})
    assert "None" not in str(info.value)


# ---------------------------------------------------------------------- the long raises
def test_long_raise_draws_follow_their_documented_family():
    from training.long_raise_cases import FAMILY

    cases = [suite.draw_case(0, j, family=FAMILY) for j in range(60)]
    paper = Scenario.paper()
    for c in cases:
        s = Scenario.from_dict(c["scenario"])
        assert c["family"] == FAMILY and 2.0 <= c["days"] <= 20.0
        assert s.tof_s == pytest.approx(86400.0 * c["days"]) and s.n_stages == round(600 * c["days"])
        assert s.initial.a_km - R_EARTH_KM == pytest.approx(500.0)
        assert s.target.a_km - s.initial.a_km == pytest.approx(300.0 * c["days"])
        assert s.initial.e == s.target.e == 0.01 and 0.0 <= s.initial.i_deg <= 98.0
        assert s.nominal_thrust_N == paper.nominal_thrust_N and s.m0_kg == paper.m0_kg and s.j2
        assert s.u_max_N == (1.5 if c["bounded"] else None)
        di = s.target.i_deg - s.initial.i_deg
        assert abs(di) <= 0.5 + 1e-12 and (c["plane_change"] or di == 0.0)
    for key in ("bounded", "plane_change"):
        assert 0.3 < np.mean([c[key] for c in cases]) < 0.7, key
    assert suite.draw_case(0, 3, family=FAMILY) == suite.draw_case(0, 3, family=FAMILY)
    assert suite.draw_case(0, 3, family=FAMILY)["scenario"] != suite.draw_case(0, 3)["scenario"]
    with pytest.raises(ValueError, match="family"):
        suite.draw_case(0, 0, family="lunar")


def test_long_raise_summary_groups_by_bound_plane_inclination_and_days():
    from training.long_raise_cases import FAMILY, LONG_RAISE_GROUPS

    cases = [{**suite.draw_case(1, j, family=FAMILY), "outcome": suite.OUTCOMES[j % 3], "iterations": j,
              "iteration_0": False, "wall_s": 1.0, "cpu_s": 1.0 + j, "certificate": "energy" if j % 3 == 1 else None,
              "failure": "max_iterations" if j % 3 == 2 else None} for j in range(12)]
    summary = suite.summarize(cases)
    groups = summary["groups"]
    assert list(groups) == ["all", *LONG_RAISE_GROUPS]
    for a, b in (("bounded", "unbounded"), ("plane change", "in plane")):
        assert groups[a]["n"] + groups[b]["n"] == 12
    assert sum(groups[g]["n"] for g in ("2-5 days", "5-10 days", "10-20 days")) == 12
    assert sum(groups[g]["n"] for g in ("i < 30 deg", "30-60 deg", ">= 60 deg")) == 12
    assert groups["all"]["cpu_s"]["p100"] == 12.0
    meta = {"finished": 12, "n": 12, "workers": 1, "seed": 1, "revolutions": [10, 300], "budget": None,
            "family": FAMILY, "machine": "m", "date_utc": "d"}
    table = suite.markdown(summary, meta)
    assert "the long raises (2-20 days" in table and "| 10-20 days |" in table
    assert "Minimum propellant" not in table  # none solved for it


# ---------------------------------------------------------------------- minimum propellant
def test_propellant_fields_of_a_bounded_converged_case():
    """The propellant solve of a feasible 3 h raise: converged, no more propellant than the
    energy optimum, arcs counted; the summary's propellant table counts it."""
    base = Scenario.paper(tof_s=3 * 3600.0, n_stages=60)
    k = propagate(base, np.tile((0.6, 0.0, 0.0), (60, 1))).kepler[-1]
    from orbit_env import KeplerianElements

    scenario = base.replace(target=KeplerianElements(*[float(v) for v in k]))
    fields = suite._propellant_fields(ddp_baseline.solve, scenario, 2.0, suite.BUDGET)
    assert set(fields) <= set(suite.PROPELLANT_FIELDS)
    assert fields["propellant_outcome"] == "converged", fields["propellant_status"]
    assert 0.0 < fields["propellant_kg"] <= fields["energy_propellant_kg"]
    assert fields["propellant_saving"] == pytest.approx(1.0 - fields["propellant_kg"] / fields["energy_propellant_kg"])
    assert fields["burn_arcs"] >= 1 and fields["propellant_cpu_s"] > 0.0
    record = {"index": 0, "revolutions": 2.0, "bounded": True, "equatorial_initial": False, "circular_initial": False,
              "outcome": "converged", "iterations": 3, "iteration_0": False, "wall_s": 1.0, "cpu_s": 1.0,
              "certificate": None, "failure": None, "status": "converged", **dict.fromkeys(suite.PROPELLANT_FIELDS),
              **fields}
    summary = suite.summarize([record, {**record, "index": 1, "bounded": False,
                                        **dict.fromkeys(suite.PROPELLANT_FIELDS)}])
    prop = summary["propellant"]
    assert prop["all"]["n"] == prop["all"]["converged"] == 1 and prop["unbounded"]["n"] == 0
    assert prop["all"]["saving_percent"]["p50"] == pytest.approx(100.0 * fields["propellant_saving"])
    meta = {"finished": 2, "n": 2, "workers": 1, "seed": 0, "revolutions": [2, 4], "budget": None,
            "propellant": True, "machine": "m", "date_utc": "d"}
    table = suite.markdown(summary, meta)
    assert "Minimum propellant" in table and "minimum-propellant solves" in table


def test_propellant_suite_is_its_own_folder(tmp_path):
    """``propellant=True`` is a parameter of the folder (a run without it is refused there),
    and leaves the unbounded and unconverged cases' propellant fields unset."""
    suite.run_suite(2, SLICE["seed"], tmp_path, revolutions=SLICE["revolutions"], budget=SLICE["budget"],
                    propellant=True)
    meta = json.loads((tmp_path / suite.SUITE_FILE).read_text())
    assert meta["propellant"] is True
    for c in json.loads((tmp_path / suite.RESULTS_FILE).read_text())["cases"]:
        if not c["bounded"] or c["outcome"] != "converged":
            assert all(c[k] is None for k in suite.PROPELLANT_FIELDS)
    with pytest.raises(ValueError, match="parameters"):
        suite.run_suite(2, SLICE["seed"], tmp_path, revolutions=SLICE["revolutions"], budget=SLICE["budget"])
    with pytest.raises(ValueError, match="propellant must be a bool"):
        suite.run_suite(1, 0, tmp_path / "x", propellant="yes")
