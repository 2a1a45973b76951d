"""The half-turned frame: the same orbits and dynamics, and retrograde transfers solved there."""

from __future__ import annotations

import numpy as np
import pytest

from cartesian_reference import kepler_to_rv, propagate_cartesian
from ddp_baseline import DDPResult, solve
from ddp_baseline.api import HALF_TURN_DEG, retrograde
from orbit_env import KeplerianElements, Scenario
from orbit_env.constants import R_EARTH_KM
from orbit_env.elements import half_turn_kepler
from orbit_env.propagate import propagate

#: (x, y, z) -> (x, -y, -z): half a revolution about the x axis.
TURN = np.diag([1.0, -1.0, -1.0])


def _retrograde_scenario(**changes) -> Scenario:
    """A 12-revolution raise at i = 179.1 -> 179.97 deg (h, k about 4000 at the target)."""
    sc = Scenario(
        m0_kg=500.0, isp_s=2500.0, tof_s=70000.0, n_stages=600, u_max_N=None, j2=True,
        initial=KeplerianElements(R_EARTH_KM + 550.0, 0.0, 179.1, 310.3, 245.4, 135.3),
        target=KeplerianElements(R_EARTH_KM + 620.0, 0.0, 179.97, 316.0, 294.0, 201.8),
        nominal_thrust_N=(0.3, 0.0, 0.0))
    return sc.replace(**changes) if changes else sc


@pytest.mark.parametrize("orbit", [(7000.0, 0.1, 37.0, 300.0, 20.0, 250.0), (7100.0, 0.0, 0.0, 0.0, 0.0, 5.0),
                                   (6900.0, 0.02, 179.0, 10.0, 350.0, 180.0), (7300.0, 0.3, 90.0, 181.0, 90.0, 0.0)])
def test_half_turned_elements_are_the_turned_orbit(orbit):
    kep = np.array(orbit)
    turned = half_turn_kepler(kep, degrees=True)
    rv = kepler_to_rv(kep[0], kep[1], *np.radians(kep[2:]), mu=398600.4418)
    rv_t = kepler_to_rv(turned[0], turned[1], *np.radians(turned[2:]), mu=398600.4418)
    assert np.allclose(rv_t[:3], TURN @ rv[:3], rtol=0.0, atol=1e-9 * np.linalg.norm(rv[:3]))
    assert np.allclose(rv_t[3:], TURN @ rv[3:], rtol=0.0, atol=1e-9 * np.linalg.norm(rv[3:]))
    assert 0.0 <= turned[2] <= 180.0 and turned[2] == pytest.approx(180.0 - kep[2])
    back = KeplerianElements.from_array(kep).half_turned().half_turned().as_array()
    assert np.allclose(np.mod(back - kep + 180.0, 360.0) - 180.0, 0.0, atol=1e-12)


def test_the_dynamics_are_the_same_in_the_half_turned_frame():
    """The independent Cartesian propagation (two-body + J2 + TNH thrust + mass flow) of the
    turned initial state is the turned propagation, and the environment's MEE propagation of
    the half-turned scenario lands on it."""
    sc = _retrograde_scenario(initial=KeplerianElements(R_EARTH_KM + 550.0, 0.05, 150.0, 40.0, 30.0, 10.0),
                              n_stages=30, tof_s=30 * 144.0)
    ref = sc.reference
    rng = np.random.default_rng(3)
    thrust = rng.uniform(-0.3, 0.3, size=(sc.n_stages, 3))
    u = thrust / ref.force_N
    dt = sc.stage_duration_s / ref.time_s
    y0 = np.append(kepler_to_rv(*sc.initial.as_radians(ref.length_km)), 1.0)
    turned = sc.half_turned()
    y0_t = np.append(kepler_to_rv(*turned.initial.as_radians(ref.length_km)), 1.0)
    assert np.allclose(y0_t[:3], TURN @ y0[:3], atol=1e-14) and np.allclose(y0_t[3:6], TURN @ y0[3:6], atol=1e-14)
    cart = propagate_cartesian(y0, u, dt, "tnh", ref.j2_coefficient, ref.mass_flow)
    cart_t = propagate_cartesian(y0_t, u, dt, "tnh", ref.j2_coefficient, ref.mass_flow)
    assert np.max(np.abs(cart_t[:, :3] - cart[:, :3] @ TURN)) < 1e-11
    assert np.max(np.abs(cart_t[:, 3:6] - cart[:, 3:6] @ TURN)) < 1e-11
    assert np.max(np.abs(cart_t[:, 6] - cart[:, 6])) < 1e-14
    # the environment in each frame agrees with the Cartesian truth of that frame
    for scenario, truth in ((sc, cart), (turned, cart_t)):
        traj = propagate(scenario, thrust)
        kep = traj.kepler[-1]
        rv = kepler_to_rv(kep[0] / ref.length_km, kep[1], *np.radians(kep[2:]))
        assert np.linalg.norm(rv[:3] - truth[-1, :3]) < 1e-9  # measured 2.1e-10 in both (RK4, 36 s steps)


def test_retrograde_is_decided_by_the_mean_inclination():
    sc = _retrograde_scenario()
    assert retrograde(sc) and not retrograde(sc.half_turned())

    def pair(i0, i1):
        return sc.replace(initial=KeplerianElements(7000.0, 0.0, i0, 0.0, 0.0, 0.0),
                          target=KeplerianElements(7100.0, 0.0, i1, 0.0, 0.0, 0.0))

    assert retrograde(pair(HALF_TURN_DEG - 1.0, HALF_TURN_DEG + 1.5))
    assert not retrograde(pair(HALF_TURN_DEG - 1.0, HALF_TURN_DEG + 1.0))  # mean on the threshold
    assert not retrograde(pair(100.0, 160.0))


@pytest.fixture(scope="module")
def turned_result() -> DDPResult:
    return solve(_retrograde_scenario())


def test_a_near_retrograde_transfer_is_solved_in_the_half_turned_frame(turned_result):
    res, sc = turned_result, _retrograde_scenario()
    assert res.converged and res.half_turned and res.scenario == sc
    assert res.frame_scenario == sc.half_turned()
    # the states replay in their frame bit for bit, to the same cost
    replay = propagate(res.frame_scenario, res.thrust_N)
    assert np.array_equal(replay.states, res.states) and replay.cost_N2s == res.cost_N2s
    # Keplerian elements and the terminal error are the scenario's own
    assert res.kepler[0, 2] == pytest.approx(sc.initial.i_deg, abs=1e-9)
    assert res.kepler[0, 3] == pytest.approx(sc.initial.raan_deg, abs=1e-9)
    assert res.kepler[-1, 2] == pytest.approx(sc.target.i_deg, abs=1e-6)
    err = res.terminal_error
    # a circular target: argp and nu apart are conventions, their sum is the orbit's
    assert abs(err[0]) < 1e-3 and np.all(np.abs(err[2:4]) < 1e-5) and abs(err[4] + err[5]) < 1e-5
    # the same control flown in the scenario's own frame reaches the same orbit
    own = propagate(sc, res.thrust_N)
    assert np.allclose(own.kepler[-1, :3], res.kepler[-1, :3], rtol=1e-9, atol=1e-7)


def test_the_half_turned_result_survives_a_file_round_trip(turned_result, tmp_path):
    back = DDPResult.load(turned_result.save(tmp_path / "r.npz"))
    assert back.half_turned and back.frame_scenario == turned_result.frame_scenario
    assert np.array_equal(back.states, turned_result.states)


def test_both_frames_give_the_same_optimum_where_both_are_well_conditioned():
    sc = _retrograde_scenario(initial=KeplerianElements(R_EARTH_KM + 550.0, 0.0, 140.0, 310.3, 245.4, 135.3),
                              target=KeplerianElements(R_EARTH_KM + 620.0, 0.0, 140.2, 316.0, 294.0, 201.8))
    turned, own = solve(sc, half_turn=True), solve(sc)
    assert turned.half_turned and not own.half_turned
    assert turned.converged and own.converged
    assert turned.cost_N2s == pytest.approx(own.cost_N2s, rel=1e-6)
    assert np.max(np.abs(turned.thrust_N - own.thrust_N)) < 1e-3 * np.max(np.abs(own.thrust_N))


def test_half_turn_must_be_a_bool_or_none():
    with pytest.raises(ValueError, match="half_turn"):
        solve(Scenario.paper(), half_turn="yes")


def test_closed_loop_policies_refuse_a_half_turned_result(turned_result):
    from training.experts.ddp_policy import DDPPolicy
    from training.experts.bank import ExpertBank

    bounded = DDPResult(**{**vars(turned_result), "scenario": turned_result.scenario.replace(u_max_N=5.0)})
    with pytest.raises(ValueError, match="half-turned"):
        DDPPolicy(bounded)
    assert DDPPolicy(bounded, mode="open_loop").mode == "open_loop"
    with pytest.raises(ValueError, match="own frame"):
        ExpertBank.from_results([bounded])
