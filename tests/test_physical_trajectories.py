"""propagate stops at the first non-physical state and says why; solve never returns one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ddp_baseline import solve
from orbit_env import KeplerianElements, Scenario
from orbit_env.constants import R_EARTH_KM
from orbit_env.propagate import END_REASONS, propagate


def assert_physical(traj, min_altitude_km: float = 0.0) -> None:
    """Every returned row finite, with mass > 0 on an elliptic orbit above the altitude,
    checked on the physical outputs (not on the states the stopping rule reads)."""
    a, e = traj.kepler[:, 0], traj.kepler[:, 1]
    assert np.all(np.isfinite(traj.kepler)) and np.all(np.isfinite(traj.mass_kg))
    assert np.all(np.isfinite(traj.states)) and np.all(np.isfinite(traj.thrust_N))
    assert np.all(traj.mass_kg > 0.0)
    assert np.all(a > 0.0) and np.all((e >= 0.0) & (e < 1.0))
    assert np.all(a * (1.0 - e) - R_EARTH_KM >= min_altitude_km)


def assert_consistent(traj, scenario: Scenario) -> None:
    n = traj.end_stage
    assert traj.end_reason in END_REASONS
    assert (traj.end_reason == "completed") == (n == scenario.n_stages) == traj.completed
    assert traj.states.shape == (n + 1, 7) and traj.kepler.shape == (n + 1, 6)
    assert traj.thrust_N.shape == (n, 3) and traj.t_s.shape == (n + 1,)


def test_the_paper_case_completes():
    traj = propagate(Scenario.paper())
    assert traj.end_reason == "completed" and traj.end_stage == 600
    assert_physical(traj)


def test_too_little_mass_stops_on_a_physical_row():
    scenario = Scenario.paper(m0_kg=3.0)  # the 0.6 N nominal would use 3.5 kg in 24 h
    traj = propagate(scenario)
    assert traj.end_reason == "escape" and traj.end_stage < 600
    assert_physical(traj)
    assert_consistent(traj, scenario)


def test_mass_used_up():
    traj = propagate(Scenario.paper(isp_s=1.0))
    assert traj.end_reason == "mass_depleted" and traj.end_stage < 600
    assert_physical(traj)


def test_through_the_earth_is_a_reentry():
    scenario = Scenario.paper()
    traj = propagate(scenario, np.tile([-1.5, 0.0, 0.0], (600, 1)))
    # the perigee crosses the surface during stage 154 (the state at its end is below)
    assert traj.end_reason == "reentry" and traj.end_stage == 154
    assert_physical(traj)
    assert_consistent(traj, scenario)
    higher = propagate(scenario, np.tile([-1.5, 0.0, 0.0], (600, 1)), min_perigee_altitude_km=100.0)
    assert higher.end_reason == "reentry" and higher.end_stage < traj.end_stage
    assert_physical(higher, 100.0)
    with pytest.raises(ValueError, match="min_perigee_altitude_km"):
        propagate(scenario, min_perigee_altitude_km=400.0)  # the initial pericentre is at 382 km
    with pytest.raises(ValueError, match="min_perigee_altitude_km"):
        propagate(scenario, min_perigee_altitude_km="100")


def test_a_huge_unbounded_thrust_escapes_instead_of_giving_nan():
    scenario = Scenario.paper(u_max_N=None)
    traj = propagate(scenario, np.tile([100.0, 0.0, 0.0], (600, 1)))
    assert traj.end_reason == "escape" and traj.end_stage < 600
    assert_physical(traj)


def test_kepler_elements_stop_too():
    traj = propagate(Scenario.paper(), np.tile([-1.5, 0.0, 0.0], (600, 1)), elements="kepler")
    assert traj.end_reason == "reentry" and abs(traj.end_stage - 154) <= 1
    assert_physical(traj)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(m0=st.floats(1.0, 300.0), isp=st.floats(1.0, 4000.0), n=st.integers(1, 40),
       levels=st.lists(st.tuples(st.floats(-200.0, 200.0), st.floats(-200.0, 200.0),
                                 st.floats(-200.0, 200.0)), min_size=1, max_size=4),
       elements=st.sampled_from(["mee", "kepler"]))
def test_propagate_never_returns_a_non_physical_row_without_a_reason(m0, isp, n, levels, elements):
    scenario = Scenario.paper(m0_kg=m0, isp_s=isp, n_stages=n, u_max_N=None)
    thrust = np.array([levels[k % len(levels)] for k in range(n)])
    traj = propagate(scenario, thrust, elements=elements)
    assert_consistent(traj, scenario)
    assert_physical(traj)
    if not traj.completed:  # the stage it stopped at really leads off the physical orbits
        longer = propagate(scenario.replace(n_stages=traj.end_stage + 1, tof_s=scenario.stage_duration_s
                                            * (traj.end_stage + 1)), thrust[:traj.end_stage + 1],
                           elements=elements)
        assert longer.end_reason == traj.end_reason and longer.end_stage == traj.end_stage


# ------------------------------------------------------------------------------------- solve
@pytest.mark.parametrize("change, reason", [({"m0_kg": 3.0}, "escape"), ({"isp_s": 1.0}, "mass_depleted")])
def test_solve_refuses_a_non_physical_first_guess(change, reason):
    with pytest.raises(ValueError, match=f"first guess leaves the physical orbits \\({reason} at stage"):
        solve(Scenario.paper(**change), first_guess="nominal")
    with pytest.raises(ValueError, match=f"first guess leaves the physical orbits \\({reason} at stage"):
        solve(Scenario.paper(**change), initial_thrust_N=np.tile((0.6, 0.0, 0.0), (600, 1)))


def test_solve_rejects_non_physical_iterates_and_says_so():
    # A circular target 5 km above the equatorial radius: the steps towards it overshoot
    # below the surface; they are refused, so the solver cannot reach it.
    low = KeplerianElements(a_km=R_EARTH_KM + 5.0, e=0.0, i_deg=87.9, raan_deg=40.0, argp_deg=40.0,
                            nu_deg=120.0)
    scenario = Scenario.paper(target=low, nominal_thrust_N=(0.0, 0.0, 0.0), n_stages=60)
    result = solve(scenario, max_iterations=50)
    assert not result.converged
    assert "non-physical trial steps rejected" in result.status
    assert np.all(result.mass_kg > 0.0)
    a, e = result.kepler[:, 0], result.kepler[:, 1]
    assert np.all(e < 1.0) and np.all(a * (1.0 - e) > R_EARTH_KM)


def test_user_callback_errors_propagate_out_of_solve():
    class Mine(Exception):
        pass

    def callback(record):
        raise Mine("in the user's code")

    scenario = Scenario.paper(n_stages=30, tof_s=4320.0)
    with pytest.raises(ZeroDivisionError):
        solve(scenario, callback=lambda r: 1 / 0)
    with pytest.raises(Mine, match="user's code"):
        solve(scenario, callback=callback)
    seen = []
    assert solve(scenario, callback=seen.append).iterations == len(seen) > 0
    assert math.isfinite(solve(scenario).cost_N2s)
