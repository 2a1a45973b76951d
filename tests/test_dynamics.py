"""The continuous dynamics, proven against an independent Cartesian propagation.

Every element-set integration here uses scipy's DOP853 on ``state_derivative`` at the same
tight tolerance as the Cartesian reference (``rtol 1e-13, atol 1e-15``), never the RK4 stage
map, so what is compared is the *equations*: any wrong term, factor or sign in the Gauss
equations, the J2 acceleration, the frame rotation or the mass flow shows up as an O(thrust)
or O(J2) discrepancy (>= 1e-6 here), far above the ~1e-12 integration floor.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cartesian_reference import (
    angular_momentum,
    energy,
    j2_acceleration,
    kepler_to_rv,
    local_basis,
    propagate_cartesian,
    propagate_elements,
)
from orbit_env import J2, MU_KM3_S2, R_EARTH_KM, KeplerianElements, Scenario, initial_state
from orbit_env.dynamics import state_derivative
from orbit_env.elements import kepler_to_cartesian, kepler_to_mee, mee_to_cartesian, mee_to_kepler

#: Bound on |dr|/|r| and |dv|/|v| after three revolutions (measured: <= 3.3e-12, the DOP853
#: floor at rtol 1e-13 of the two integrations together; a margin of 3 for other platforms).
CARTESIAN_RTOL = 1e-11

# An inclined, eccentric test orbit (adimensional, mu = 1): a, e, i, raan, argp, nu.
GENERIC_KEPLER = np.array([1.0, 0.08, math.radians(50.0), math.radians(30.0), math.radians(60.0),
                           math.radians(10.0)])
GENERIC_J2C = J2 * (R_EARTH_KM / 7000.0) ** 2  # the J2 coefficient of a 7000 km orbit
GENERIC_C = 0.05  # mass-flow coefficient: m drops by ~0.5 % over the test

# Unit thrust directions per stage (three stages). The components are (t, n, h) in TNH,
# (r, theta, h) in RTN; "piecewise" changes direction from stage to stage.
DIRECTIONS = {
    "t_or_r": [(1.0, 0.0, 0.0)] * 3,
    "n_or_theta": [(0.0, 1.0, 0.0)] * 3,
    "h": [(0.0, 0.0, 1.0)] * 3,
    "mixed": [(0.6, -0.48, 0.64)] * 3,
    "piecewise": [(0.6, -0.48, 0.64), (0.0, 0.8, -0.6), (-1.0, 0.0, 0.0)],
}


def _to_cartesian(states: np.ndarray, elements: str) -> np.ndarray:
    orbit = states[:, :6]
    return kepler_to_cartesian(orbit) if elements == "kepler" else mee_to_cartesian(orbit)


def _relative_errors(rv: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    dr = np.linalg.norm(rv[:, :3] - ref[:, :3], axis=1) / np.linalg.norm(ref[:, :3], axis=1)
    dv = np.linalg.norm(rv[:, 3:6] - ref[:, 3:6], axis=1) / np.linalg.norm(ref[:, 3:6], axis=1)
    return float(dr.max()), float(dv.max())


def _three_stage_controls(directions, magnitude):
    u = np.asarray(directions, dtype=float)
    return magnitude * u / np.linalg.norm(u, axis=1, keepdims=True)


def _compare(kep0, controls, dt, frame, j2c, c, elements):
    y0 = np.append(kepler_to_rv(*kep0), 1.0)
    ref = propagate_cartesian(y0, controls, dt, frame, j2c, c)
    orbit0 = kep0 if elements == "kepler" else kepler_to_mee(kep0)
    states = propagate_elements(np.append(orbit0, 1.0), controls, dt, elements, frame, j2c, c)
    dr, dv = _relative_errors(_to_cartesian(states, elements), ref)
    dm = float(np.max(np.abs(states[:, 6] - ref[:, 6])))
    return dr, dv, dm, ref


@pytest.mark.parametrize("elements", ["kepler", "mee"])
@pytest.mark.parametrize("j2", [False, True], ids=["noJ2", "J2"])
@pytest.mark.parametrize("direction", list(DIRECTIONS), ids=list(DIRECTIONS))
@pytest.mark.parametrize("frame", ["tnh", "rtn"])
def test_elements_match_cartesian_generic_orbit(frame, direction, j2, elements):
    """e = 0.08, i = 50 deg, accel 5e-3 (mu = 1 units), three revolutions in three stages."""
    controls = _three_stage_controls(DIRECTIONS[direction], 5e-3)
    j2c = GENERIC_J2C if j2 else 0.0
    dr, dv, dm, ref = _compare(GENERIC_KEPLER, controls, 2.0 * math.pi, frame, j2c, GENERIC_C, elements)
    assert dr < CARTESIAN_RTOL and dv < CARTESIAN_RTOL, (dr, dv)
    assert dm < 1e-14
    assert ref[-1, 6] == pytest.approx(1.0 - GENERIC_C * 5e-3 * 6.0 * math.pi, rel=1e-14)


@pytest.mark.parametrize("elements", ["kepler", "mee"])
@pytest.mark.parametrize("direction", ["t_or_r", "n_or_theta", "piecewise"])
@pytest.mark.parametrize("frame", ["tnh", "rtn"])
def test_elements_match_cartesian_paper_orbit(frame, direction, elements):
    """The paper's initial orbit and reference quantities (J2 on), accel 1e-3, 3 revolutions.

    (1e-3 rather than more: at e = 0.01 a larger in-plane thrust would drive the Keplerian
    eccentricity through 0, where that form is singular.)
    """
    scenario = Scenario.paper()
    ref_q = scenario.reference
    kep0 = initial_state(scenario, "kepler")[:6]
    period = 2.0 * math.pi * kep0[0] ** 1.5
    controls = _three_stage_controls(DIRECTIONS[direction], 1e-3)
    dr, dv, dm, _ = _compare(kep0, controls, period, frame, ref_q.j2_coefficient, ref_q.mass_flow, elements)
    assert dr < CARTESIAN_RTOL and dv < CARTESIAN_RTOL, (dr, dv)
    assert dm < 1e-14


def test_comparison_is_sensitive_to_the_thrust():
    """Control for the test above: a thrust error of 1e-4 of the thrust is seen (>> 1e-11)."""
    controls = _three_stage_controls(DIRECTIONS["piecewise"], 5e-3)
    y0 = np.append(kepler_to_rv(*GENERIC_KEPLER), 1.0)
    ref = propagate_cartesian(y0, controls, 2.0 * math.pi, "tnh", GENERIC_J2C, GENERIC_C)
    states = propagate_elements(np.append(kepler_to_mee(GENERIC_KEPLER), 1.0), controls * (1 + 1e-4),
                                2.0 * math.pi, "mee", "tnh", GENERIC_J2C, GENERIC_C)
    dr, _ = _relative_errors(_to_cartesian(states, "mee"), ref)
    assert dr > 1e-8


# ---------------------------------------------------------------------------------------
# Conservation laws (DOP853 on the element RHS, tight tolerance)
# ---------------------------------------------------------------------------------------


def _dense(elements, j2c, t_end, n_samples, u=(0.0, 0.0, 0.0), rtol=1e-13, x0=None):
    if x0 is None:
        kep = GENERIC_KEPLER
        x0 = np.append(kep if elements == "kepler" else kepler_to_mee(kep), 1.0)
    u = np.asarray(u, dtype=float)
    sol = solve_ivp(lambda t, x: state_derivative(x, u, elements, "tnh", j2c, 0.0), (0.0, t_end), x0,
                    method="DOP853", rtol=rtol, atol=1e-15, t_eval=np.linspace(0.0, t_end, n_samples))
    assert sol.success
    return sol.t, sol.y.T


@pytest.mark.parametrize("elements", ["kepler", "mee"])
def test_two_body_conserves_energy_and_angular_momentum(elements):
    _, states = _dense(elements, 0.0, 10.0 * math.pi, 200)
    # the five slow elements do not move at all: their derivatives are exactly 0
    np.testing.assert_array_equal(states[:, :5], np.broadcast_to(states[0, :5], states[:, :5].shape))
    rv = _to_cartesian(states, elements)
    e = energy(rv)
    h = angular_momentum(rv)
    assert np.max(np.abs(e - e[0])) / abs(e[0]) < 1e-13
    assert np.max(np.linalg.norm(h - h[0], axis=1)) / np.linalg.norm(h[0]) < 1e-13
    # and the fast angle follows Kepler's equation: the mean anomaly grows at n = a^-1.5
    kep = states[:, :6] if elements == "kepler" else mee_to_kepler(states[:, :6])
    a, ecc, nu = kep[:, 0], kep[:, 1], kep[:, 5]
    big_e = 2.0 * np.arctan(np.sqrt((1 - ecc) / (1 + ecc)) * np.tan(nu / 2.0))
    mean_anomaly = big_e - ecc * np.sin(big_e)
    t = np.linspace(0.0, 10.0 * math.pi, 200)
    expected = mean_anomaly[0] + t * a[0] ** -1.5
    diff = np.angle(np.exp(1j * (mean_anomaly - expected)))
    # DOP853 at rtol 1e-13 on an angle that grows to 10 pi: the phase error is bounded
    # relative to the phase advanced (measured 1.1e-11 rad at 31.4 rad, i.e. 3.4e-13 relative)
    assert np.max(np.abs(diff)) < 1e-12 * t[-1] * a[0] ** -1.5


@pytest.mark.parametrize("elements", ["kepler", "mee"])
def test_j2_conserves_energy_and_polar_angular_momentum(elements):
    """Under J2 alone the potential is time-invariant and axisymmetric about z."""
    _, states = _dense(elements, GENERIC_J2C, 10.0 * math.pi, 200)
    rv = _to_cartesian(states, elements)
    e = energy(rv, GENERIC_J2C)
    hz = angular_momentum(rv)[:, 2]
    # measured: energy 4e-15, h_z 2e-15 (relative) over five revolutions
    assert np.max(np.abs(e - e[0])) / abs(e[0]) < 1e-13
    assert np.max(np.abs(hz - hz[0])) / abs(hz[0]) < 1e-13
    # control: the Keplerian energy and |h| are not conserved (the J2 term is really there)
    e_kepler = energy(rv)
    hn = np.linalg.norm(angular_momentum(rv), axis=1)
    assert np.ptp(e_kepler) / abs(e_kepler[0]) > 1e-5
    assert np.ptp(hn) / hn[0] > 1e-5


# ---------------------------------------------------------------------------------------
# J2 secular rates
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("elements", ["kepler", "mee"])
@pytest.mark.parametrize("i_deg", [50.0, 120.0])
def test_j2_secular_rates(elements, i_deg):
    """Mean RAAN and argp drift over 2 days match first-order theory to 1e-2 (relative).

    Orbit: a = 8000 km, e = 0.08. First-order theory neglects O(J2) relative corrections
    (mean vs osculating n, p, i; J2^2 terms): J2 (R/p)^2 ~ 7e-4 here, and the short-period
    terms averaged by the line fit over ~27 revolutions leave a few 1e-4. Measured (both
    element sets alike): i = 50 deg, RAAN 1.2e-3, argp 5e-5; i = 120 deg, RAAN 7.2e-4,
    argp 3.0e-3 (5 cos^2 i - 1 = 0.25 there, so the argp rate is small and its relative
    error larger). A 1e-2 tolerance is 10x the expected error and 50x below any wrong
    factor (a factor 3/2 vs 3/4, cos i vs cos^2 i, a missing (1-e^2)^-2, ...).
    """
    a_km, ecc, inc = 8000.0, 0.08, math.radians(i_deg)
    j2c = J2 * (R_EARTH_KM / a_km) ** 2
    kep0 = np.array([1.0, ecc, inc, math.radians(40.0), math.radians(40.0), 0.0])
    x0 = np.append(kep0 if elements == "kepler" else kepler_to_mee(kep0), 1.0)
    t_ref = math.sqrt(a_km**3 / MU_KM3_S2)
    t_end = 2.0 * 86400.0 / t_ref
    t, states = _dense(elements, j2c, t_end, 4000, x0=x0, rtol=1e-12)
    kep = states[:, :6] if elements == "kepler" else mee_to_kepler(states[:, :6])
    raan = np.unwrap(kep[:, 3])
    argp = np.unwrap(kep[:, 4])
    raan_rate = np.polyfit(t, raan, 1)[0]
    argp_rate = np.polyfit(t, argp, 1)[0]
    n = 1.0  # a = 1, mu = 1
    p = 1.0 - ecc**2
    raan_theory = -1.5 * n * j2c / p**2 * math.cos(inc)
    argp_theory = 0.75 * n * j2c / p**2 * (5.0 * math.cos(inc) ** 2 - 1.0)
    err_raan = abs(raan_rate / raan_theory - 1.0)
    err_argp = abs(argp_rate / argp_theory - 1.0)
    assert err_raan < 1e-2, (err_raan, raan_rate, raan_theory)
    assert err_argp < 1e-2, (err_argp, argp_rate, argp_theory)


# ---------------------------------------------------------------------------------------
# Tangential thrust: da/dt against the dimensional Gauss form and the energy rate
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("elements", ["kepler", "mee"])
@pytest.mark.parametrize("j2", [False, True], ids=["noJ2", "J2"])
@pytest.mark.parametrize("nu_deg", [0.0, 37.0, 135.0, 250.0])
def test_semi_major_axis_rate(elements, j2, nu_deg):
    """In km and N: da/dt = 2 a^2 v u_t / (mu m) (Gauss), = mu/(2 E^2) dE/dt (energy rate)."""
    scenario = Scenario.paper(initial=KeplerianElements(7000.0, 0.07, 52.0, 40.0, 40.0, nu_deg), j2=j2)
    ref = scenario.reference
    kep0 = initial_state(scenario, "kepler")[:6]
    mass_kg = 120.0
    ut_N = 0.6
    u = np.array([ut_N, 0.0, 0.0]) / ref.force_N
    m = mass_kg / ref.mass_kg
    orbit = kep0 if elements == "kepler" else kepler_to_mee(kep0)
    dx = state_derivative(np.append(orbit, m), u, elements, "tnh", ref.j2_coefficient, ref.mass_flow)
    if elements == "kepler":
        dadt = dx[0]
    else:
        p, f, g = orbit[:3]
        e2 = f * f + g * g
        dadt = dx[0] / (1 - e2) + p * (2 * f * dx[1] + 2 * g * dx[2]) / (1 - e2) ** 2
    dadt_km_s = dadt * ref.length_km / ref.time_s

    # dimensional Cartesian side, km and s
    rv = kepler_to_rv(7000.0, 0.07, math.radians(52.0), math.radians(40.0), math.radians(40.0),
                      math.radians(nu_deg), mu=MU_KM3_S2)
    r, v = rv[:3], rv[3:]
    a_km = 1.0 / (2.0 / np.linalg.norm(r) - v @ v / MU_KM3_S2)
    assert a_km == pytest.approx(7000.0, rel=1e-13)
    accel_km_s2 = local_basis(r, v, "tnh").T @ np.array([ut_N, 0.0, 0.0]) / mass_kg / 1e3
    if j2:
        # J2 acceleration in km/s^2: the adimensional formula scaled by mu / L^2
        accel_km_s2 = accel_km_s2 + j2_acceleration(r / ref.length_km, ref.j2_coefficient) * (
            MU_KM3_S2 / ref.length_km**2)
    vn = np.linalg.norm(v)
    # Gauss, dimensional: only the tangential component of the disturbance changes a
    at = accel_km_s2 @ (v / vn)
    gauss = 2.0 * a_km**2 * vn * at / MU_KM3_S2
    # energy rate: E = v^2/2 - mu/r, dE/dt = v . a_d, a = -mu / (2E)
    e_kep = 0.5 * vn**2 - MU_KM3_S2 / np.linalg.norm(r)
    energy_rate = MU_KM3_S2 / (2.0 * e_kep**2) * (v @ accel_km_s2)
    assert dadt_km_s == pytest.approx(gauss, rel=1e-12, abs=1e-18)
    assert dadt_km_s == pytest.approx(energy_rate, rel=1e-12, abs=1e-18)
    if not j2:
        # order of magnitude: 0.6 N on 120 kg at 7000 km raises a by ~ 2 a^2 v T/(mu m) ~ 1.8 m/s
        assert gauss == pytest.approx(2.0 * 7000.0**2 * vn * ut_N / 120.0 / 1e3 / MU_KM3_S2, rel=1e-12)
    # the mass flow: dm/dt = -T / (Isp g0) [kg/s]
    dmdt_kg_s = dx[6] * ref.mass_kg / ref.time_s
    assert dmdt_kg_s == pytest.approx(-ut_N / (scenario.isp_s * 9.80665), rel=1e-13)


@pytest.mark.parametrize("elements", ["kepler", "mee"])
def test_paper_case_full_day_matches_cartesian(elements):
    """The whole paper transfer (nominal 0.6 N tangential, J2, 600 stages, ~16 revolutions,
    a raised by ~680 km): |dr|/|r| and |dv|/|v| < 1e-11 at every stage boundary
    (measured 1.6e-12 with both integrations at rtol 1e-13)."""
    scenario = Scenario.paper()
    ref_q = scenario.reference
    controls = np.tile(np.asarray(scenario.nominal_thrust_N) / ref_q.force_N, (scenario.n_stages, 1))
    dt = scenario.stage_duration_s / ref_q.time_s
    y0 = np.append(kepler_to_rv(*initial_state(scenario, "kepler")[:6]), 1.0)
    cart = propagate_cartesian(y0, controls, dt, "tnh", ref_q.j2_coefficient, ref_q.mass_flow)
    states = propagate_elements(initial_state(scenario, elements), controls, dt, elements, "tnh",
                                ref_q.j2_coefficient, ref_q.mass_flow)
    dr, dv = _relative_errors(_to_cartesian(states, elements), cart)
    assert dr < CARTESIAN_RTOL and dv < CARTESIAN_RTOL, (dr, dv)
    assert np.max(np.abs(states[:, 6] - cart[:, 6])) < 1e-14
    a_end_km = 1.0 / (2.0 / np.linalg.norm(cart[-1, :3]) - cart[-1, 3:6] @ cart[-1, 3:6]) * ref_q.length_km
    assert a_end_km - scenario.initial.a_km > 500.0
