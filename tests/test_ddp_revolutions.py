"""The revolution search (``DDPOptions.revolution_search``): the rendezvous solved for the
revolution counts around the nearest one, the cheapest converged kept; ``0`` is the solve
without it, bit for bit.

The transfer is one a policy flew at 0.787 times the default DDP's cost (a sun-synchronous
raise of 511 km over 24 h), cut to 300 stages (21 a revolution): the slow-element optimum
ends nearest 14 revolutions of the true longitude, and 13 costs 22 % less (the same holds
at the full 600 stages: 48 222 against 62 014 N^2 s with the thrust bound). Each solve
takes a few seconds.
"""

from __future__ import annotations

import json

import math

import numpy as np
import pytest

from ddp_baseline import DDPOptions, DDPResult, ResultFileError, solve
from ddp_baseline.strategy import revolution_counts
from orbit_env.elements import KeplerianElements
from orbit_env.scenario import Scenario


def cheaper_neighbour(**changes) -> Scenario:
    initial = KeplerianElements(a_km=6913.920004, e=0.011749516, i_deg=97.205124, raan_deg=278.079038,
                                argp_deg=125.954717, nu_deg=57.080411)
    target = KeplerianElements(a_km=7425.357995, e=0.039873750, i_deg=97.537973, raan_deg=278.855693,
                               argp_deg=231.434399, nu_deg=264.713014)
    return Scenario.paper().replace(initial=initial, target=target, n_stages=300, **changes)


@pytest.fixture(scope="module")
def default_and_searched() -> tuple[DDPResult, DDPResult]:
    s = cheaper_neighbour()  # with the paper's 1.5 N bound: the search runs in the relaxed solve
    return solve(s), solve(s, revolution_search=1)


def test_the_search_picks_the_cheaper_neighbouring_count(default_and_searched):
    default, searched = default_and_searched
    assert default.converged and searched.converged
    assert default.revolutions == 14 and searched.revolutions == 13
    # 0.78 measured: a margin no round-off comes near
    assert searched.cost_N2s < 0.85 * default.cost_N2s
    assert list(searched.revolution_costs) == [14, 13, 15]  # the nearest count first
    assert searched.revolution_costs[13] < 0.85 * searched.revolution_costs[14]
    # every count's cost is solved, bound-relaxed: the neighbour's attempts are labelled
    relaxed_phases = {a.phase for a in searched.attempts if not a.bounded}
    assert "rendezvous 1/4" in relaxed_phases and "rendezvous 4/4 (k = 13)" in relaxed_phases
    assert any(p.endswith("(k = 15)") for p in relaxed_phases)
    assert default.revolution_costs is None and "revolution_costs" not in default.summary()
    assert searched.summary()["revolution_costs"]["13"] == searched.revolution_costs[13]


def test_the_search_without_a_bound_keeps_the_chosen_count_cost():
    res = solve(cheaper_neighbour(u_max_N=None), revolution_search=1)
    assert res.converged and res.revolutions == 13
    assert res.revolution_costs[13] == res.cost_N2s  # the result's own cost, exactly
    assert res.cost_N2s < 0.85 * res.revolution_costs[14]
    assert res.iterations == sum(a.iterations for a in res.attempts)


def test_revolution_costs_survive_the_result_file(default_and_searched, tmp_path):
    _, searched = default_and_searched
    back = DDPResult.load(searched.save(tmp_path / "r.npz"))
    assert back.revolution_costs == searched.revolution_costs and back.revolutions == 13
    assert back.options.revolution_search == 1
    # a file without the field (every file written before it) reads as no search
    data = dict(np.load(tmp_path / "r.npz"))
    meta = json.loads(str(data["meta"]))
    for bad in ([[14, 1.0]], [[13, -1.0]], [[13, 1.0], [13, 2.0]], {"13": 1.0}, [[13.0, 1.0]]):
        meta["revolution_costs"] = bad
        data["meta"] = np.array(json.dumps(meta))
        np.savez(tmp_path / "bad.npz", **data)
        with pytest.raises(ResultFileError, match="revolution_costs"):
            DDPResult.load(tmp_path / "bad.npz")
    del meta["revolution_costs"], meta["checksum"]  # such files predate the checksum too
    data["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "old.npz", **data)
    assert DDPResult.load(tmp_path / "old.npz").revolution_costs is None


#: The paper case at 60 stages as the solver gave it before the search existed (commit
#: 3a07940): its cost [N^2 s] and iterations (a count another machine's round-off may change
#: by a line-search decision, so it bounds the count rather than pins it).
PAPER_60_COST_N2S = 51472.019461097516
PAPER_60_ITERATIONS = 7


def test_zero_is_the_solve_without_the_search():
    s = Scenario.paper().replace(n_stages=60)
    plain, zero = solve(s), solve(s, revolution_search=0)
    for name in ("thrust_N", "states", "multipliers", "feedback_beta", "feedback_gamma"):
        assert np.array_equal(getattr(plain, name), getattr(zero, name)), name
    assert (zero.status, zero.revolutions, zero.iterations) == ("converged", 14, plain.iterations)
    assert zero.iterations <= PAPER_60_ITERATIONS + 1
    assert zero.attempts == plain.attempts and [r.cost for r in zero.history] == [r.cost for r in plain.history]
    assert zero.revolution_costs is None and zero.summary() == {**plain.summary(), "wall_s": zero.wall_s}
    assert zero.cost_N2s == pytest.approx(PAPER_60_COST_N2S, rel=1e-9)
    assert not any("(k =" in a.phase for a in zero.attempts)


def test_a_count_costlier_on_the_way_is_abandoned():
    """The paper case (60 stages): the neighbours' first continuation step (1 rad of 2 pi)
    already costs 4 % (13) and 7 % (15) more than the nearest count's transfer: abandoned
    there, the nearest count's result returned as without the search."""
    s = Scenario.paper().replace(n_stages=60)
    plain, searched = solve(s), solve(s, revolution_search=1)
    assert searched.revolutions == 14 and np.array_equal(searched.thrust_N, plain.thrust_N)
    assert searched.revolution_costs == {14: plain.cost_N2s, 13: None, 15: None}
    phases = [a.phase for a in searched.attempts if "(k =" in a.phase]
    assert phases == ["rendezvous 1/7 (k = 13)", "rendezvous 1/7 (k = 15)"]
    assert all(a.converged for a in searched.attempts)


def test_revolution_counts_order():
    assert revolution_counts(14, 0) == [14]
    assert revolution_counts(14, 2) == [14, 13, 15, 12, 16]


def test_revolution_counts_fly_forward():
    """A 2-revolution raise searched 4 counts wide: no count below 1 nor behind the start."""
    assert revolution_counts(2, 4, fast_start=0.3, fast_target=1.0) == [2, 1, 3, 4, 5, 6]
    # an unwrapped start far along: counts whose target lies behind it are left out
    start = 0.3 + 2 * math.pi * 10
    assert revolution_counts(11, 2, fast_start=start, fast_target=1.0) == [11, 10, 12, 13]
    assert revolution_counts(0, 1, fast_start=0.3, fast_target=1.0) == [0, 1]  # the nearest always stays


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1", None, 101, 10**9])
def test_revolution_search_is_validated(bad):
    with pytest.raises(ValueError, match=r"revolution_search must be an integer in \[0, 100\]"):
        DDPOptions(revolution_search=bad)
    with pytest.raises(ValueError, match="revolution_search"):
        solve(Scenario.paper().replace(n_stages=60), revolution_search=bad)


def test_revolution_search_round_trips_in_options():
    opts = DDPOptions(revolution_search=2)
    assert DDPOptions.from_dict(opts.to_dict()) == opts
    assert DDPOptions.from_dict({}).revolution_search == 0  # options saved before it existed
