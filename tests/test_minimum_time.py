"""The minimum-time search (:func:`ddp_baseline.minimum_time`) against Edelbaum's spiral.

Edelbaum's quasi-circular constant-thrust transfer with the rocket equation gives the time a
bound ``F`` needs between two circles of velocities ``v0``, ``v1`` with a plane change
``di``: ``dv = sqrt(v0^2 - 2 v0 v1 cos(pi di / 2) + v1^2)``, ``t = m0 c / F (1 - exp(-dv / c))``.
It assumes averaged steering with a yaw that is constant in magnitude over each revolution;
the optimiser may put the out-of-plane thrust where it turns the plane most (near the
target's nodes), so with a plane change its minimum time lies a few per cent below.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import ddp_baseline
from ddp_baseline import DDPResult, TimeSearch
from orbit_env import Scenario
from orbit_env.constants import G0_M_S2, MU_KM3_S2, R_EARTH_KM
from orbit_env.scenario import KeplerianElements


def edelbaum_s(sc: Scenario, di_deg: float) -> float:
    v0 = math.sqrt(MU_KM3_S2 / sc.initial.a_km) * 1e3
    v1 = math.sqrt(MU_KM3_S2 / sc.target.a_km) * 1e3
    dv = math.sqrt(v0 ** 2 - 2 * v0 * v1 * math.cos(0.5 * math.pi * math.radians(di_deg)) + v1 ** 2)
    c = sc.isp_s * G0_M_S2
    return sc.m0_kg * c / sc.u_max_N * (1.0 - math.exp(-dv / c))


def circle_raise(di_deg: float, factor: float) -> tuple[Scenario, float]:
    """500 to 1,500 km equatorial, two-body, 1.5 N: ``(scenario at factor x Edelbaum, Edelbaum [s])``."""
    def circle(alt_km: float, i_deg: float) -> KeplerianElements:
        return KeplerianElements(a_km=R_EARTH_KM + alt_km, e=0.0, i_deg=i_deg, raan_deg=0.0, argp_deg=0.0,
                                 nu_deg=0.0)

    sc = Scenario.paper(n_stages=300, j2=False, u_max_N=1.5, nominal_thrust_N=(1.5, 0.0, 0.0),
                        initial=circle(500.0, 0.0), target=circle(1500.0, di_deg))
    te = edelbaum_s(sc, di_deg)
    return sc.replace(tof_s=factor * te), te


def test_edelbaum_times_with_the_project_constants():
    # the figures the documentation quotes
    assert circle_raise(0.0, 1.0)[1] == pytest.approx(49_115.08, abs=0.01)
    assert circle_raise(2.0, 1.0)[1] == pytest.approx(62_828.84, abs=0.01)


@pytest.fixture(scope="module")
def coplanar() -> tuple[DDPResult, float]:
    sc, te = circle_raise(0.0, 1.05)
    return ddp_baseline.minimum_time(sc, rel_tol=1e-3), te


@pytest.fixture(scope="module")
def plane_change() -> tuple[DDPResult, float]:
    sc, te = circle_raise(2.0, 1.05)
    return ddp_baseline.minimum_time(sc, rel_tol=1e-2), te


def test_coplanar_minimum_time_is_edelbaums_within_one_percent(coplanar):
    result, te = coplanar
    search = result.time_search
    assert result.converged
    assert result.scenario.tof_s == search.feasible_tof_s
    assert abs(search.feasible_tof_s / te - 1.0) < 0.01
    assert search.rel_gap <= 1e-3


def test_below_the_minimum_time_the_transfer_is_certified_infeasible(coplanar):
    result, te = coplanar
    search = result.time_search
    assert search.certified and search.infeasible_tof_s < search.feasible_tof_s
    assert search.certificate.kind is not None
    # every solve shorter than the lower end failed, every longer one than the feasible end converged
    for tof_s, outcome in search.solves:
        if tof_s <= search.infeasible_tof_s:
            assert outcome.value == "infeasible"
        if tof_s >= search.feasible_tof_s:
            assert outcome.value == "converged"
    # the lower end itself is certified by the fixed-time solver
    short = ddp_baseline.solve(result.scenario.replace(tof_s=search.infeasible_tof_s), "mee", False)
    assert short.outcome.value == "infeasible" and short.certificate is not None


def test_the_minimum_time_transfer_thrusts_at_the_bound(coplanar):
    result, _ = coplanar
    thrust = np.linalg.norm(result.thrust_N, axis=1)
    # a minimum-time transfer is bang-bang at full thrust (no coasting on a raise)
    assert np.median(thrust) > 0.99 * result.scenario.u_max_N


def test_plane_change_minimum_time_is_edelbaums_within_four_percent_and_below(plane_change):
    result, te = plane_change
    ratio = result.time_search.feasible_tof_s / te
    assert result.converged and result.time_search.certified
    assert 0.96 < ratio < 1.0


def test_the_plane_turns_where_it_turns_most(plane_change):
    """Why the plane change beats Edelbaum: the normal thrust follows ``cos L`` (the rate of
    the inclination from the line of the target's nodes, ``L = 0, pi``) instead of a constant
    yaw of switching sign."""
    result, _ = plane_change
    true_longitude = result.states[:-1, 5]
    normal = result.thrust_N[:, 2]
    cos_l = np.cos(true_longitude)
    assert np.corrcoef(normal, cos_l)[0, 1] > 0.9
    assert np.abs(normal[np.abs(cos_l) > 0.7]).mean() > 2.0 * np.abs(normal[np.abs(cos_l) < 0.3]).mean()


def test_the_search_saves_and_loads_with_its_bracket(coplanar, tmp_path):
    result, _ = coplanar
    path = result.save(tmp_path / "min_time.npz")
    loaded = DDPResult.load(path)
    assert loaded.time_search == result.time_search
    assert loaded.summary()["time_search"] == result.time_search.to_dict()


def test_a_time_search_round_trips_and_refuses_bad_fields(coplanar):
    search = coplanar[0].time_search
    assert TimeSearch.from_dict(search.to_dict()) == search
    data = search.to_dict()
    for field, bad in (("feasible_tof_s", -1.0), ("rel_tol", 2.0), ("solves", [[1.0, "maybe"]])):
        with pytest.raises(ValueError, match=f"time_search.{field}"):
            TimeSearch.from_dict({**data, field: bad})
    with pytest.raises(ValueError, match="time_search must be an object"):
        TimeSearch.from_dict({**data, "extra": 1})


def test_an_exhausted_search_reports_an_open_bracket():
    sc, te = circle_raise(0.0, 3.0)
    result = ddp_baseline.minimum_time(sc, max_solves=2)
    search = result.time_search
    assert result.converged and len(search.solves) == 2
    assert search.feasible_tof_s == pytest.approx(2.4 * te)
    assert math.isnan(search.infeasible_tof_s) and not search.certified and math.isnan(search.gap_s)


def test_no_feasible_time_found_is_said():
    sc, te = circle_raise(0.0, 0.3)
    result = ddp_baseline.minimum_time(sc, max_solves=2)
    search = result.time_search
    assert not result.converged and math.isnan(search.feasible_tof_s)
    assert search.infeasible_tof_s == pytest.approx(0.375 * te)  # the longest tried


@pytest.mark.parametrize("kwargs, match", [
    ({"rel_tol": 0.0}, "rel_tol"), ({"rel_tol": 0.6}, "rel_tol"), ({"rel_tol": float("nan")}, "rel_tol"),
    ({"rel_tol": "0.01"}, "rel_tol"), ({"max_solves": 1}, "max_solves"), ({"max_solves": 201}, "max_solves"),
    ({"max_solves": True}, "max_solves"), ({"max_solves": 2.5}, "max_solves"),
    ({"certify_infeasible": False}, "certify_infeasible"),
])
def test_bad_requests_are_refused_before_any_solve(kwargs, match, monkeypatch):
    monkeypatch.setattr("ddp_baseline.min_time_search.solve", lambda *a, **k: pytest.fail("solved"))
    sc, _ = circle_raise(0.0, 1.0)
    with pytest.raises(ValueError, match=match):
        ddp_baseline.minimum_time(sc, **kwargs)


def test_a_request_without_a_thrust_bound_is_refused():
    sc, _ = circle_raise(0.0, 1.0)
    with pytest.raises(ValueError, match="u_max_N"):
        ddp_baseline.minimum_time(sc.replace(u_max_N=None))
    with pytest.raises(ValueError, match="scenario must be"):
        ddp_baseline.minimum_time({"tof_s": 1.0})


def test_paper_cost_time_writes_the_minimum_time_transfer(tmp_path, capsys):
    from training.cli import main

    assert main(["paper", "--cost", "time", "--no-rendezvous", "--no-plots", "--quiet",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "minimum time" in out and "certified infeasible" in out
    loaded = DDPResult.load(tmp_path / "result.npz")
    search = loaded.time_search
    assert loaded.converged and search.certified and search.rel_gap <= 1e-3
    # the paper raise at 1.5 N takes under the paper's 24 h, and more than the bracket's floor
    assert 0.3 * 86400 < loaded.scenario.tof_s < 86400
    import json
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["time_search"]["feasible_tof_s"] == loaded.scenario.tof_s


@pytest.mark.slow
def test_a_free_final_time_transcription_lands_in_the_bracket():
    """CasADi + IPOPT with the time of flight a variable, on the same stage map (the optional
    ``benchmark`` extra; about 70 s): its minimum time lies within the search's bracket."""
    pytest.importorskip("casadi")
    pytest.importorskip("sympy")
    from ddp_baseline.direct import solve_direct_min_time
    from ddp_baseline.model import Problem
    from orbit_env.propagate import initial_state

    sc = circle_raise(2.0, 1.05)[0]
    start = ddp_baseline.solve(sc, "mee", False)  # the fixed-time energy optimum at 1.05 x Edelbaum
    problem = Problem.from_scenario(sc, "mee", (0, 1, 2, 3, 4), np.append(start.target_state, 0.0),
                                    initial_state(sc, "mee"))
    direct = solve_direct_min_time(problem, start.thrust_N / problem.stage_map.reference.force_N)
    assert direct.status == "Solve_Succeeded", direct.status
    search = ddp_baseline.minimum_time(sc, rel_tol=1e-3).time_search
    assert search.certified
    assert search.infeasible_tof_s * (1 - 1e-6) <= direct.cost <= search.feasible_tof_s * (1 + 1e-6)
