"""The RK4 stage map and ``propagate``: conservation, accuracy against a tight adaptive
integration, and agreement of the two element sets along the paper case."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cartesian_reference import angular_momentum, energy, propagate_elements
from orbit_env import Scenario, StageMap, initial_state, propagate
from orbit_env.elements import kepler_to_cartesian, mee_to_cartesian
from orbit_env.propagate import states_to_kepler

ELEMENTS = ["kepler", "mee"]


def _cartesian(states, elements):
    orbit = states[..., :6]
    return kepler_to_cartesian(orbit) if elements == "kepler" else mee_to_cartesian(orbit)


@pytest.fixture(scope="module")
def paper():
    return Scenario.paper()


@pytest.fixture(scope="module")
def adaptive_reference(paper):
    """The paper case (nominal thrust, J2, 600 stages) by DOP853 rtol 1e-12, stage by stage."""
    ref = paper.reference
    controls = np.tile(np.asarray(paper.nominal_thrust_N) / ref.force_N, (paper.n_stages, 1))
    dt = paper.stage_duration_s / ref.time_s
    out = {}
    for el in ELEMENTS:
        states = propagate_elements(initial_state(paper, el), controls, dt, el, "tnh",
                                    ref.j2_coefficient, ref.mass_flow, rtol=1e-12, atol=1e-14)
        out[el] = states_to_kepler(states, el, ref)
        out[el + "_rv_km"] = _cartesian(states, el)[:, :3] * ref.length_km
    return out


# ---------------------------------------------------------------------------------------
# (b) two-body, no thrust: what must not move does not move
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("elements", ELEMENTS)
def test_two_body_propagate_keeps_slow_elements_and_invariants(paper, elements):
    scenario = paper.replace(j2=False)
    traj = propagate(scenario, np.zeros((scenario.n_stages, 3)), elements=elements)
    states = traj.states
    # without a disturbance the slow-element derivatives are exactly zero
    np.testing.assert_array_equal(states[:, :5], np.broadcast_to(states[0, :5], states[:, :5].shape))
    np.testing.assert_array_equal(traj.mass_kg, scenario.m0_kg)
    assert traj.cost_N2s == 0.0
    rv = _cartesian(states, elements)
    e = energy(rv)
    h = angular_momentum(rv)
    assert np.max(np.abs(e - e[0])) / abs(e[0]) < 1e-13
    assert np.max(np.linalg.norm(h - h[0], axis=1)) / np.linalg.norm(h[0]) < 1e-13
    # the fast angle advanced by ~16 revolutions in one day
    assert (states[-1, 5] - states[0, 5]) / (2 * math.pi) == pytest.approx(
        86400.0 / (2 * math.pi * math.sqrt(scenario.initial.a_km**3 / 398600.4418)), rel=0.02)


@pytest.mark.parametrize("elements", ELEMENTS)
def test_two_body_stage_map_step_equals_rollout(paper, elements):
    scenario = paper.replace(j2=False)
    sm = StageMap.from_scenario(scenario, elements)
    x0 = initial_state(scenario, elements)
    controls = np.zeros((5, 3))
    states = sm.rollout(x0, controls)
    x = x0
    for k in range(5):
        x = sm.step(x, controls[k])
        np.testing.assert_array_equal(x, states[k + 1])
        np.testing.assert_array_equal(x[:5], x0[:5])
    # batch stepping gives the same numbers as single stepping
    batch = sm.step(np.tile(x0, (3, 1)), np.zeros(3))
    np.testing.assert_array_equal(batch, np.tile(states[1], (3, 1)))


@pytest.mark.parametrize("elements", ELEMENTS)
def test_j2_stage_map_conserves_energy_and_hz(paper, elements):
    """RK4 (36 s steps) under J2 alone for one day: the J2-inclusive energy and h_z hold to
    the stage map's truncation level: bound 5e-10 relative (measured: energy 4.2e-11
    Keplerian, 3.5e-11 MEE; h_z 2.5e-12, 4.3e-13)."""
    traj = propagate(paper, np.zeros((paper.n_stages, 3)), elements=elements)
    j2c = paper.reference.j2_coefficient
    rv = _cartesian(traj.states, elements)
    e = energy(rv, j2c)
    hz = angular_momentum(rv)[:, 2]
    de = np.max(np.abs(e - e[0])) / abs(e[0])
    dhz = np.max(np.abs(hz - hz[0])) / abs(hz[0])
    assert de < 5e-10, de
    assert dhz < 5e-10, dhz
    # while the two-body energy does vary by O(J2)
    assert np.ptp(energy(rv)) / abs(e[0]) > 1e-4


# ---------------------------------------------------------------------------------------
# (g) stage-map accuracy on the paper case
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("elements", ELEMENTS)
def test_stage_map_matches_adaptive_reference(paper, adaptive_reference, elements):
    """600 stages, n_substeps = 4: |a_RK4 - a_ref| < 1 m at every stage boundary.

    Measured: max |da| = 1.9e-7 km (Keplerian), 1.7e-7 km (MEE); e within 2e-10.
    (n_substeps = 1 already gives 1.1e-4 km: the 1 m requirement is met with a wide margin.)
    """
    assert paper.n_substeps == 4
    traj = propagate(paper, elements=elements)
    ref = adaptive_reference[elements]
    da = np.max(np.abs(traj.kepler[:, 0] - ref[:, 0]))
    assert da < 1e-3, da
    assert np.max(np.abs(traj.kepler[:, 1] - ref[:, 1])) < 2e-9
    # and the position along the orbit (the fast angle), which a does not see: < 10 cm
    # (measured max |dr| = 1.4e-5 km Keplerian, 4.4e-6 km MEE)
    r_km = _cartesian(traj.states, elements)[:, :3] * paper.reference.length_km
    dr = np.max(np.linalg.norm(r_km - adaptive_reference[elements + "_rv_km"], axis=1))
    assert dr < 1e-4, dr
    # the transfer really happened: a grew by hundreds of km
    assert traj.kepler[-1, 0] - traj.kepler[0, 0] > 500.0


def test_adaptive_references_of_both_element_sets_agree(adaptive_reference):
    """Two different equation sets, integrated tightly, give the same transfer."""
    k, m = adaptive_reference["kepler"], adaptive_reference["mee"]
    assert np.max(np.abs(k[:, 0] - m[:, 0])) < 1e-9  # km; measured 2.3e-11
    assert np.max(np.abs(k[:, 1] - m[:, 1])) < 1e-13  # measured 1.3e-14
    ang = np.abs((k[:, 2:] - m[:, 2:] + 180.0) % 360.0 - 180.0)
    assert np.max(ang) < 5e-9  # deg; measured 3.2e-10


# ---------------------------------------------------------------------------------------
# (e) the Keplerian and MEE stage maps along the paper case
# ---------------------------------------------------------------------------------------


def test_kepler_and_mee_propagate_agree_on_paper_case(paper):
    """Both RK4 stage maps (same steps, different coordinates) end at the same orbit.

    They differ only by their own RK4 truncation errors (measured, max over all 601 stage
    boundaries: a 4.9e-8 km, e 1.3e-10, i 6e-12 deg, raan 1.2e-11 deg, argp 2.7e-7 deg,
    nu 2.4e-7 deg). Tolerances (~10x): a 5e-7 km (0.5 mm), e 2e-9, i and raan 1e-10 deg,
    argp and nu 3e-6 deg. Mass: identical to round-off (dm/dt is constant over a stage,
    which RK4 integrates exactly).
    """
    tk = propagate(paper, elements="kepler")
    tm = propagate(paper, elements="mee")
    dk = tk.kepler - tm.kepler
    dk[:, 2:] = (dk[:, 2:] + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(dk[:, 0])) < 5e-7
    assert np.max(np.abs(dk[:, 1])) < 2e-9
    assert np.max(np.abs(dk[:, 2:4])) < 1e-10
    assert np.max(np.abs(dk[:, 4:6])) < 3e-6
    np.testing.assert_allclose(tk.mass_kg, tm.mass_kg, rtol=1e-14, atol=0)
    assert tk.cost_N2s == tm.cost_N2s == pytest.approx(0.36 * 86400.0, rel=1e-14)
    # constant thrust: m(T) = m0 - T tof / (Isp g0); 2400 RK4 additions of round-off
    # (<= 2400 eps ~ 5e-13 relative; measured 1.1e-13)
    assert tk.mass_kg[-1] == pytest.approx(150.0 - 0.6 * 86400.0 / (1500.0 * 9.80665), rel=1e-12)
    np.testing.assert_allclose(tk.t_s, np.arange(601) * 144.0, rtol=0, atol=1e-9)
