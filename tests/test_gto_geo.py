"""GTO to GEO, and the linear-guidance first guess that reaches it.

The standard spacecraft of the low-thrust literature (1,500 kg, Isp 2,000 s, 1 N bound), GTO
250 x 35,786 km at 7 deg to GEO, with J2, as an orbit transfer (no rendezvous). The
constant first guesses miss it by far (the 0.6 N nominal ends at about twice GEO's
semi-major axis); the guidance law flies to GEO by itself and the optimiser converges from
its thrust.
"""

from __future__ import annotations

import numpy as np
import pytest

import ddp_baseline
from ddp_baseline.first_guess import guidance_thrust_N
from orbit_env import Scenario, propagate
from orbit_env.constants import R_EARTH_KM
from orbit_env.scenario import KeplerianElements


def gto_geo(days: float = 55.0, stages_per_day: int = 100) -> Scenario:
    rp, ra = R_EARTH_KM + 250.0, R_EARTH_KM + 35_786.0
    gto = KeplerianElements(a_km=0.5 * (rp + ra), e=(ra - rp) / (ra + rp), i_deg=7.0, raan_deg=0.0,
                            argp_deg=0.0, nu_deg=0.0)
    geo = KeplerianElements(a_km=ra, e=0.0, i_deg=0.0, raan_deg=0.0, argp_deg=0.0, nu_deg=0.0)
    return Scenario.paper(m0_kg=1500.0, isp_s=2000.0, u_max_N=1.0, tof_s=days * 86400.0,
                          n_stages=int(days * stages_per_day), j2=True, initial=gto, target=geo,
                          nominal_thrust_N=(0.6, 0.0, 0.0))


def test_the_guidance_guess_reaches_the_paper_optimum():
    sc = Scenario.paper()
    default = ddp_baseline.solve(sc)
    guided = ddp_baseline.solve(sc, first_guess="guidance")
    assert guided.converged and guided.attempts[0].first_guess == "guidance"
    # two solves from different guesses, each stopped by the solver's own tolerances (1e-9)
    assert guided.cost_N2s == pytest.approx(default.cost_N2s, rel=1e-8)


def test_the_guidance_guess_is_the_laws_flight_within_the_bound():
    sc = Scenario.paper()
    thrust = guidance_thrust_N(sc)
    assert thrust.shape == (sc.n_stages, 3)
    assert np.all(np.linalg.norm(thrust, axis=1) <= sc.u_max_N * (1 + 1e-12))
    # it lands near the target's semi-major axis (the law steers the slow elements there)
    final = propagate(sc, thrust).kepler[-1]
    assert abs(final[0] - sc.target.a_km) < 10.0


def test_the_guidance_guess_needs_a_bound():
    with pytest.raises(ValueError, match="u_max_N"):
        ddp_baseline.solve(Scenario.paper(u_max_N=None), first_guess="guidance")
    with pytest.raises(ValueError, match="first_guess must be one of"):
        ddp_baseline.solve(Scenario.paper(), first_guess="law")


@pytest.mark.slow
def test_gto_to_geo_converges_from_the_guidance_guess_and_replays_in_the_env():
    """About a minute: 5,500 stages, J2, the 1 N bound."""
    import gymnasium as gym

    import orbit_env

    sc = gto_geo()
    result = ddp_baseline.solve(sc, "mee", rendezvous=False, first_guess="guidance")
    assert result.converged, result.status
    final = result.kepler[-1]
    assert abs(final[0] - sc.target.a_km) < 1.0 and final[1] <= 1e-4 and final[2] <= 0.01
    assert np.max(np.linalg.norm(result.thrust_N, axis=1)) <= sc.u_max_N * (1 + 1e-12)
    env = gym.make(orbit_env.ENV_ID, scenario=sc, rendezvous=False)
    env.reset(seed=0)
    for k, thrust in enumerate(result.thrust_N):
        _, _, terminated, _, info = env.step(thrust / sc.u_max_N)
        assert terminated == (k == sc.n_stages - 1)
    np.testing.assert_allclose(env.unwrapped.state, result.states[-1], rtol=1e-13, atol=1e-15)
    assert info["cost_N2s"] == pytest.approx(result.cost_N2s, rel=1e-12)
