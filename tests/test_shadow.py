"""The Sun, the Earth's shadow and the thrust it takes away: each against a source that does
not share the code under test (published solar coordinates, closed-form eclipse geometry, an
independent Cartesian integration, finite differences)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from orbit_env import Scenario, StageMap, propagate
from orbit_env.constants import R_EARTH_KM
from orbit_env.dynamics import ELEMENT_CODES
from orbit_env.elements import kepler_to_cartesian, mee_to_cartesian
from orbit_env.propagate import initial_state
from orbit_env.shadow import (LIGHT_SIZE, SHADOW_CODES, light_params, stage_light, sunlit_fraction,
                              sunlit_fraction_of_state)
from orbit_env.sun import AU_KM, R_SUN_KM, parse_epoch_utc, sun_of_date, sun_position_km

from cartesian_reference import propagate_cartesian_lit, sunlit_reference
from helpers import assert_equal_to_round_off

EPOCH = "2024-03-20T03:06:00Z"

# ------------------------------------------------------------------------------------ the Sun
#: USNO Astronomical Applications Department, "Earth's Seasons and Apsides", 2024 (UTC, to the
#: minute): the apparent ecliptic longitude of date is 0, 90, 180, 270 deg at the equinoxes and
#: solstices; the Earth-Sun distance at perihelion and aphelion.
SEASONS_2024 = [("2024-03-20T03:06Z", 0.0), ("2024-06-20T20:51Z", 90.0), ("2024-09-22T12:44Z", 180.0),
                ("2024-12-21T09:20Z", 270.0)]
APSIDES_2024_AU = [("2024-01-03T00:39Z", 0.983307), ("2024-07-05T05:06Z", 1.016725)]


@pytest.mark.parametrize("when, longitude_deg", SEASONS_2024)
def test_sun_longitude_at_the_published_equinoxes_and_solstices(when, longitude_deg):
    lam, _, dec, _ = sun_of_date(parse_epoch_utc(when))
    assert abs((lam - longitude_deg + 180.0) % 360.0 - 180.0) < 0.01
    assert dec == pytest.approx(23.44 * math.sin(math.radians(longitude_deg)), abs=0.01)


@pytest.mark.parametrize("when, distance_au", APSIDES_2024_AU)
def test_sun_distance_at_the_published_apsides(when, distance_au):
    assert sun_of_date(parse_epoch_utc(when))[3] == pytest.approx(distance_au, abs=1e-4)


def test_sun_against_meeus_example():
    """Meeus, *Astronomical Algorithms* (2nd ed.), example 25.a: 1992 October 13.0 TD, apparent
    right ascension 13h13m31.4s, declination -7 deg 47' 06", distance 0.99766 AU."""
    _, ra, dec, dist = sun_of_date(parse_epoch_utc("1992-10-13T00:00:00Z"))
    assert ra == pytest.approx((13 + 13 / 60 + 31.4 / 3600) * 15.0, abs=0.01)
    assert dec == pytest.approx(-(7 + 47 / 60 + 6 / 3600), abs=0.01)
    assert dist == pytest.approx(0.99766, abs=1e-4)


def test_the_j2000_position_carries_the_precession():
    """In EME2000 the Sun is at the equinox of J2000, not of date: at the 2024 March equinox its
    J2000 ecliptic longitude is the 24.2 years of general precession (50.29"/yr) behind 0."""
    x, y, z = sun_position_km(parse_epoch_utc(SEASONS_2024[0][0]))
    eps = math.radians(23.439291)
    lam = math.degrees(math.atan2(y * math.cos(eps) + z * math.sin(eps), x))
    assert lam == pytest.approx(-24.21 * 50.29 / 3600.0, abs=0.01)
    assert abs(-y * math.sin(eps) + z * math.cos(eps)) < 1e-9 * AU_KM  # in the ecliptic
    assert math.hypot(x, y, z) / AU_KM == pytest.approx(sun_of_date(parse_epoch_utc(SEASONS_2024[0][0]))[3])


@pytest.mark.parametrize("bad", ["yesterday", "2024-13-01T00:00Z", 20240320, "1900-01-01T00:00Z"])
def test_bad_epochs_are_refused_by_name(bad):
    with pytest.raises(ValueError, match="epoch_utc"):
        Scenario.paper(epoch_utc=bad)


def test_scenario_light_fields_are_validated():
    with pytest.raises(ValueError, match=r"shadow must be one of \('none', 'cylindrical', 'conical'\)"):
        Scenario.paper(epoch_utc=EPOCH, shadow="penumbra")
    with pytest.raises(ValueError, match="shadow 'conical' needs epoch_utc"):
        Scenario.paper(shadow="conical")
    with pytest.raises(ValueError, match=r"shadow_smoothing_deg must be 0 \(the exact switch\) or in \[1e-06, 30\]"):
        Scenario.paper(epoch_utc=EPOCH, shadow="conical", shadow_smoothing_deg=-1.0)
    s = Scenario.paper(epoch_utc=EPOCH, shadow="conical", shadow_smoothing_deg=2)
    assert Scenario.from_dict(s.to_dict()) == s
    assert set(Scenario.paper().to_dict()) == set(s.to_dict()) - {"epoch_utc", "shadow", "shadow_smoothing_deg"}


def test_defaults_are_bit_for_bit_the_shadowless_dynamics():
    plain = propagate(Scenario.paper())
    dated = propagate(Scenario.paper(epoch_utc=EPOCH))  # a date alone changes nothing
    np.testing.assert_array_equal(plain.states, dated.states)
    assert not StageMap.from_scenario(Scenario.paper()).has_shadow
    assert np.all(stage_light(Scenario.paper()) == 0.0)


# ------------------------------------------------------------------------- eclipse geometry
def _light(model, sun, w_rad=0.0, r_earth=R_EARTH_KM, r_sun=R_SUN_KM):
    return np.array([SHADOW_CODES[model], w_rad, r_earth, r_sun, *sun], dtype=float)


def _circle(r_km, u):
    return r_km * math.cos(u), r_km * math.sin(u), 0.0


def _boundary(f, lo, hi):
    """The angle in ``[lo, hi]`` where the boolean ``f`` changes, by bisection to 1e-13 rad."""
    flo = f(lo)
    assert f(hi) != flo
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if f(mid) == flo:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-13:
            break
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("altitude_km", [500.0, 2000.0, 20000.0])
@pytest.mark.parametrize("beta_deg", [0.0, 25.0, 55.0])
def test_cylindrical_eclipse_of_a_circular_orbit_matches_the_closed_form(altitude_km, beta_deg):
    """Shadow of a circular orbit of radius r with the Sun at beta to its plane: the arc about
    the anti-Sun direction with half-angle ``acos(sqrt(r^2 - R_E^2) / (r cos beta))`` (none
    where that cosine exceeds 1)."""
    r = R_EARTH_KM + altitude_km
    beta = math.radians(beta_deg)
    sun = AU_KM * np.array([math.cos(beta), 0.0, math.sin(beta)])
    light = _light("cylindrical", sun)

    def dark(u):
        return sunlit_fraction(*_circle(r, u), light) == 0.0

    cos_half = math.sqrt(r * r - R_EARTH_KM**2) / (r * math.cos(beta))
    if cos_half >= 1.0:
        assert not any(dark(u) for u in np.linspace(0.0, 2 * math.pi, 3601))
        return
    half = math.acos(cos_half)
    entry = _boundary(dark, math.pi / 2, math.pi)
    exit_ = _boundary(dark, math.pi, 1.5 * math.pi)
    assert entry == pytest.approx(math.pi - half, abs=1e-10)
    assert exit_ == pytest.approx(math.pi + half, abs=1e-10)
    period_s = 2 * math.pi * math.sqrt(r**3 / 398600.4418)
    if altitude_km == 500.0 and beta_deg == 0.0:  # about 35-40 % of a revolution in the shadow
        assert 0.35 < (exit_ - entry) / (2 * math.pi) < 0.40 and (exit_ - entry) / (2 * math.pi) * period_s > 2000.0


@pytest.mark.parametrize("altitude_km", [500.0, 1200.0, 36000.0])
def test_conical_penumbra_matches_the_tangent_cones(altitude_km):
    """With the Sun in the orbit plane, the penumbra is entered through the internal tangent cone
    of the Sun and the Earth (vertex ``R_E D / (R_S + R_E)`` sunward of the Earth, half-angle
    ``asin((R_S + R_E) / D)``) and the umbra through the external one (vertex ``R_E D / (R_S -
    R_E)`` behind it, half-angle ``asin((R_S - R_E) / D)``)."""
    r = R_EARTH_KM + altitude_km
    D = AU_KM
    light = _light("conical", np.array([D, 0.0, 0.0]))
    xp, ap = R_EARTH_KM * D / (R_SUN_KM + R_EARTH_KM), math.asin((R_SUN_KM + R_EARTH_KM) / D)
    xu, au = R_EARTH_KM * D / (R_SUN_KM - R_EARTH_KM), math.asin((R_SUN_KM - R_EARTH_KM) / D)

    def in_penumbra_cone(u):
        x, y, _ = _circle(r, u)
        return math.atan2(abs(y), xp - x) - ap

    def in_umbra_cone(u):
        x, y, _ = _circle(r, u)
        return math.atan2(abs(y), x + xu) - au

    u_pen = brentq(in_penumbra_cone, math.pi / 2, math.pi, xtol=1e-14)
    u_umb = brentq(in_umbra_cone, math.pi / 2, math.pi, xtol=1e-14)
    pen = _boundary(lambda u: sunlit_fraction(*_circle(r, u), light) < 1.0, math.pi / 2, math.pi)
    umb = _boundary(lambda u: sunlit_fraction(*_circle(r, u), light) > 0.0, math.pi / 2, math.pi)
    assert pen == pytest.approx(u_pen, abs=1e-9)
    assert umb == pytest.approx(u_umb, abs=1e-9)
    period_s = 2 * math.pi * math.sqrt(r**3 / 398600.4418)
    penumbra_s = (umb - pen) / (2 * math.pi) * period_s
    assert 0.0 < penumbra_s < (12.0 if altitude_km < 2000 else 200.0)
    mid = 0.5 * (pen + umb)
    assert 0.0 < sunlit_fraction(*_circle(r, mid), light) < 1.0


def test_the_code_and_the_reference_shadow_agree_everywhere():
    rng = np.random.default_rng(5)
    sun = AU_KM * np.array([0.3, -0.9, 0.3]) / math.sqrt(0.99)
    for model in ("cylindrical", "conical"):
        for w_deg in (0.0, 0.5, 3.0):
            light = _light(model, sun, math.radians(w_deg))
            for _ in range(400):
                r = (R_EARTH_KM + rng.uniform(300, 3000)) * rng.normal(size=3)
                r *= (R_EARTH_KM + rng.uniform(300, 3000)) / np.linalg.norm(r)
                ours = sunlit_fraction(*r, light)
                ref = sunlit_reference(r, sun, model, math.radians(w_deg), R_EARTH_KM, R_SUN_KM)
                assert ours == pytest.approx(ref, abs=1e-11), (model, w_deg)


@pytest.mark.parametrize("model", ["cylindrical", "conical"])
def test_the_smoothed_switch_tends_to_the_exact_model(model):
    r = R_EARTH_KM + 500.0
    light = _light(model, np.array([AU_KM, 0.0, 0.0]))
    us = np.linspace(0.0, 2 * math.pi, 20001)
    exact = np.array([sunlit_fraction(*_circle(r, u), light) for u in us])
    errors = []
    for w_deg in (2.0, 0.2, 0.02):
        smooth = _light(model, np.array([AU_KM, 0.0, 0.0]), math.radians(w_deg))
        errors.append(np.mean(np.abs([sunlit_fraction(*_circle(r, u), smooth) for u in us] - exact)))
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 2e-4


# ---------------------------------------------------------------------------- the transfer
def _shadowed(model="conical", w_deg=2.0, **kw):
    return Scenario.paper(epoch_utc=EPOCH, shadow=model, shadow_smoothing_deg=w_deg, **kw)


def test_the_shadow_takes_thrust_and_propellant_away():
    plain = propagate(Scenario.paper())
    for model in ("cylindrical", "conical"):
        lit = propagate(_shadowed(model))
        used_plain = plain.mass_kg[0] - plain.mass_kg[-1]
        used_lit = lit.mass_kg[0] - lit.mass_kg[-1]
        fraction = 1.0 - used_lit / used_plain  # the eclipse fraction of the nominal thrust
        assert 0.2 < fraction < 0.45, (model, fraction)
        assert lit.kepler[-1, 0] < plain.kepler[-1, 0] - 100.0  # less raising


@pytest.mark.parametrize("elements", ["kepler", "mee"])
@pytest.mark.parametrize("model", ["cylindrical", "conical"])
def test_transfer_with_shadow_matches_an_independent_cartesian_integration(elements, model):
    """Eight hours of the paper transfer (about five revolutions, ten shadow crossings) at the
    2024 March equinox: the element equations with the smoothed shadow, integrated tightly,
    against the independent Cartesian integration of :mod:`cartesian_reference` with the same
    Sun (per stage) and shadow, to 1e-10 in position and velocity; and the RK4 stage map the
    env and the optimiser use, which resolves the 2 deg switch with 4 steps a stage to 5e-7 and
    converges (8 steps: 2e-9)."""
    from cartesian_reference import propagate_elements

    sc = _shadowed(model, 2.0, tof_s=8 * 3600.0, n_stages=200)
    ref = sc.reference
    dt = sc.stage_duration_s / ref.time_s
    light = stage_light(sc)
    controls = np.tile(np.asarray(sc.nominal_thrust_N) / ref.force_N, (sc.n_stages, 1))
    x0 = initial_state(sc, elements)
    to_rv = kepler_to_cartesian if elements == "kepler" else mee_to_cartesian
    y0 = np.append(to_rv(x0[:6]), x0[6])
    cart = propagate_cartesian_lit(y0, controls, dt, light[:, 4:7], model, light[0, 1], light[0, 2], light[0, 3],
                                   "tnh", ref.j2_coefficient, ref.mass_flow)
    states = _propagate_elements_lit(x0, controls, dt, elements, ref, light)
    rv = to_rv(states[:, :6])
    dr = np.max(np.linalg.norm(rv[:, :3] - cart[:, :3], axis=1) / np.linalg.norm(cart[:, :3], axis=1))
    dv = np.max(np.linalg.norm(rv[:, 3:] - cart[:, 3:6], axis=1) / np.linalg.norm(cart[:, 3:6], axis=1))
    assert dr < 1e-10 and dv < 1e-10, (dr, dv)
    assert np.max(np.abs(states[:, 6] - cart[:, 6])) < 1e-12
    drk = []
    for n_substeps in (4, 8):
        rk4 = to_rv(propagate(sc.replace(n_substeps=n_substeps), elements=elements).states[:, :6])
        drk.append(np.max(np.linalg.norm(rk4[:, :3] - cart[:, :3], axis=1) / np.linalg.norm(cart[:, :3], axis=1)))
    # measured: 2.6e-7 (2 m) with 4 RK4 steps a stage, 3e-10 (2 mm) with 8
    assert drk[0] < 5e-7 and drk[1] < 2e-9 and drk[1] < drk[0] / 50, drk
    # the shadow acted: without it the same integration ends elsewhere
    assert np.linalg.norm(propagate_elements(x0, controls, dt, elements, "tnh", ref.j2_coefficient, ref.mass_flow)[-1, :6]
                          - states[-1, :6]) > 1e-4


def _propagate_elements_lit(x0, controls, dt, elements, ref, light):
    from scipy.integrate import solve_ivp

    from orbit_env.dynamics import state_derivative

    out = np.empty((len(controls) + 1, 7))
    out[0] = x0
    for k, u in enumerate(controls):
        sol = solve_ivp(lambda t, x: state_derivative(x, u, elements, "tnh", ref.j2_coefficient, ref.mass_flow,
                                                      light[k]),
                        (0.0, dt), out[k], method="DOP853", rtol=1e-13, atol=1e-15)
        out[k + 1] = sol.y[:, -1]
    return out


# ----------------------------------------------------------------------------- derivatives
def _penumbra_points(elements, model, n=4):
    """States of the nominal shadowed transfer inside the smoothed switch, with their stages."""
    sc = _shadowed(model, 3.0)
    states = propagate(sc, elements=elements).states
    light = stage_light(sc)
    code = ELEMENT_CODES[elements]
    nus = np.array([sunlit_fraction_of_state(states[k], code, light[k]) for k in range(sc.n_stages)])
    stages = np.flatnonzero((nus > 0.05) & (nus < 0.95))
    assert len(stages) >= n
    pick = stages[np.linspace(0, len(stages) - 1, n).astype(int)]
    return sc, states[pick], pick, light


@pytest.mark.parametrize("elements", ["kepler", "mee"])
@pytest.mark.parametrize("model", ["cylindrical", "conical"])
def test_sunlit_fraction_derivatives_vs_fd(elements, model):
    from ddp_baseline.model import sunlit_derivatives

    _, xs, stages, light = _penumbra_points(elements, model)
    code = ELEMENT_CODES[elements]

    def derivs(x, row):
        gx, Hx = np.empty(7), np.empty((7, 7))
        nu = sunlit_derivatives(x, code, row, gx, Hx, np.empty(3), np.empty((3, 6)), np.empty((3, 6, 6)),
                                np.empty(3), np.empty((3, 3)), np.empty(1))
        return nu, gx, Hx

    for x, k in zip(xs, stages):
        nu, gx, Hx = derivs(x, light[k])
        assert nu == sunlit_fraction_of_state(x, code, light[k])
        steps = 1e-6 * np.maximum(np.abs(x), 1e-2)
        steps[5] = 1e-6
        gfd, Hfd = np.zeros(7), np.zeros((7, 7))
        for j in range(6):
            xp, xm = x.copy(), x.copy()
            xp[j] += steps[j]
            xm[j] -= steps[j]
            gfd[j] = (sunlit_fraction_of_state(xp, code, light[k]) - sunlit_fraction_of_state(xm, code, light[k])) / (
                2 * steps[j])
            Hfd[:, j] = (derivs(xp, light[k])[1] - derivs(xm, light[k])[1]) / (2 * steps[j])
        assert np.max(np.abs(gfd - gx)) < 1e-6 * np.abs(gx).max(), (gfd, gx)
        assert np.max(np.abs(Hfd - Hx)) < 1e-5 * np.abs(Hx).max()
        assert gx[6] == 0.0 and np.all(Hx[6] == 0.0)


@pytest.mark.parametrize("elements", ["kepler", "mee"])
@pytest.mark.parametrize("model", ["cylindrical", "conical"])
def test_generated_values_in_the_shadow_give_the_derivatives_to_round_off(elements, model):
    """Across a shadow edge too, ``exact_x_next=False`` (the generated RHS, its thrust scaled by
    the sunlit fraction) gives the exact next states and derivatives to round-off."""
    from ddp_baseline.model import stage_derivatives

    sc, xs, stages, _ = _penumbra_points(elements, model, n=2)
    sm = StageMap.from_scenario(sc, elements)
    us = np.tile(np.asarray(sc.nominal_thrust_N) / sc.reference.force_N, (len(xs), 1))
    exact = stage_derivatives(sm, xs, us, stages=stages)
    fast = stage_derivatives(sm, xs, us, stages=stages, exact_x_next=False)
    assert_equal_to_round_off(fast, exact)


@pytest.mark.parametrize("elements", ["kepler", "mee"])
@pytest.mark.parametrize("model", ["cylindrical", "conical"])
def test_stage_map_derivatives_in_the_shadow_vs_fd(elements, model):
    """The exact first and second derivatives of the discrete map across a shadow edge."""
    from ddp_baseline.model import NX, NZ, stage_derivatives

    sc, xs, stages, _ = _penumbra_points(elements, model, n=2)
    sm = StageMap.from_scenario(sc, elements)
    us = np.tile(np.asarray(sc.nominal_thrust_N) / sc.reference.force_N, (len(xs), 1))
    us[1] = [0.3 * us[0, 0], 0.2 * us[0, 0], -0.1 * us[0, 0]]
    d = stage_derivatives(sm, xs, us, stages=stages)
    for b, k in enumerate(stages):
        np.testing.assert_array_equal(d.x_next[b], sm.step(xs[b], us[b], stage=k))
        z = np.r_[xs[b], us[b]]
        steps = 1e-4 * np.maximum(np.abs(z), 1e-2)
        steps[5] = 1e-4
        steps[7:] = 1e-4 * np.abs(z[7:]).max()
        Gfd, Hfd = np.empty((NX, NZ)), np.empty((NX, NZ, NZ))

        def at(j, m):
            zz = z.copy()
            zz[j] += m * steps[j]
            return sm.step(zz[:7], zz[7:], stage=k), stage_derivatives(sm, zz[None, :7], zz[None, 7:], stages=[k]).fz[0]

        for j in range(NZ):
            # fourth-order central differences: the switch makes the map's third derivatives
            # large, which the second-order stencil would show at these steps
            (x2, f2), (x1, f1), (xm1, fm1), (xm2, fm2) = (at(j, m) for m in (2, 1, -1, -2))
            Gfd[:, j] = (-x2 + 8 * x1 - 8 * xm1 + xm2) / (12 * steps[j])
            Hfd[:, :, j] = (-f2 + 8 * f1 - 8 * fm1 + fm2) / (12 * steps[j])
        # tolerance: 1e-6 of each column's scale, plus the differences' own round-off (the mass,
        # about 1, differenced over thrust steps of 6e-8 carries 2e-9)
        eps = np.finfo(float).eps
        floor = 10 * eps * np.maximum(np.abs(d.x_next[b]), 1.0)[:, None] / steps[None, :]
        col = np.abs(d.fz[b]).max(axis=0) + 1e-300
        assert np.all(np.abs(Gfd - d.fz[b]) < 1e-6 * col + floor)
        scale_h = np.abs(d.fzz[b]).max(axis=(1, 2), keepdims=True) + 1e-300
        floor_h = 10 * eps * np.abs(d.fz[b]).max(axis=1)[:, None, None] / steps[None, None, :]
        assert np.all(np.abs(Hfd - d.fzz[b]) < 1e-5 * scale_h + floor_h)
        # the shadow is in them: the mass row now depends on the state
        assert np.abs(d.fz[b, 6, :6]).max() > 0.0


def test_light_params_place_the_sun_at_each_stage_mid_time():
    sc = _shadowed()
    params = light_params(sc)
    rows = stage_light(sc)
    assert rows.shape == (sc.n_stages, LIGHT_SIZE)
    for k in (0, 299, 599):
        t_days = parse_epoch_utc(EPOCH) + (k + 0.5) * sc.stage_duration_s / 86_400.0
        sun = np.array(sun_position_km(t_days)) / sc.reference.length_km
        np.testing.assert_allclose(rows[k, 4:7], sun, rtol=1e-12)
    assert params[0] == SHADOW_CODES["conical"] and params[1] == pytest.approx(math.radians(2.0))


def test_the_eclipse_preset_draws_dates_over_a_year_and_flies_in_the_env():
    import gymnasium as gym

    import orbit_env
    from orbit_env import ScenarioSampler

    sampler = ScenarioSampler.preset("eclipse")
    draws = [sampler.sample(np.random.default_rng([7, j])) for j in range(12)]
    days = [parse_epoch_utc(s.epoch_utc) for s in draws]
    start, end = parse_epoch_utc("2025-01-01T00:00:00Z"), parse_epoch_utc("2026-01-01T00:00:00Z")
    assert all(start <= d <= end for d in days) and max(days) - min(days) > 100
    assert all(s.shadow == "conical" and s.shadow_smoothing_deg == 2.0 for s in draws)
    assert draws[3] == sampler.sample(np.random.default_rng([7, 3]))  # reproducible
    with pytest.raises(ValueError, match="epoch_range_utc must have start <= end"):
        ScenarioSampler.preset("eclipse", epoch_range_utc=("2026-01-01T00:00Z", "2025-01-01T00:00Z"))
    env = gym.make(orbit_env.ENV_ID, sampler=sampler, observation="standard-light")
    lowest = []
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        assert obs.shape == (19,) and 0.0 <= obs[16] <= 1.0 and 0.0 < obs[17] <= 1.0 and 0.0 < obs[18] <= 1.0
        seen = []
        for _ in range(80):  # 3.2 h, two revolutions
            obs, _, _, _, info = env.step(np.array([0.5, 0.0, 0.0], dtype=np.float32))
            seen.append(info["sunlit_fraction"])
        assert 0.0 <= min(seen) and max(seen) <= 1.0
        lowest.append(min(seen))
    # the Sun's angle to the orbit differs between draws: some fly through the umbra, some
    # only graze the shadow or miss it
    assert min(lowest) < 0.01 and max(lowest) - min(lowest) > 0.1, lowest


def test_the_light_observation_points_at_the_next_shadow():
    """Flying on, the shadow is entered about where the observation said it would be."""
    import gymnasium as gym

    import orbit_env

    sc = _shadowed("cylindrical", 0.5)
    env = gym.make(orbit_env.ENV_ID, scenario=sc, observation="standard-light")
    obs, _ = env.reset(seed=0)
    zero = np.zeros(3, dtype=np.float32)  # coast: the osculating orbit is the orbit flown (J2 aside)
    period_stages = 2 * math.pi * math.sqrt(sc.initial.a_km**3 / 398600.4418) / sc.stage_duration_s
    lit = obs[16] >= 0.5
    predicted = (obs[17] if lit else obs[18]) * period_stages  # stages to the next change
    for k in range(1, 80):
        obs, _, _, _, info = env.step(zero)
        if (obs[16] >= 0.5) != lit:
            break
    assert abs(k - predicted) < 1.5, (k, predicted)
    plain = gym.make(orbit_env.ENV_ID, observation="standard-light")
    obs, _ = plain.reset(seed=0)
    assert np.all(obs[16:] == 1.0)


@pytest.mark.slow
def test_the_ddp_optimum_in_the_shadow_matches_a_direct_transcription():
    """CasADi + IPOPT on the same discrete problem (the shadowed stage map, from the nominal
    control) finds the DDP's cost (the optional ``benchmark`` extra)."""
    pytest.importorskip("casadi")
    pytest.importorskip("sympy")
    from ddp_baseline import solve
    from ddp_baseline.direct import solve_direct
    from ddp_baseline.model import Problem

    sc = _shadowed("conical", 2.0)
    res = solve(sc)
    assert res.converged, res.status
    pb = Problem.from_scenario(sc, "mee", (0, 1, 2, 3, 4, 5), np.append(res.target_state, 0.0),
                               initial_state(sc, "mee"))
    u0 = np.tile(np.asarray(sc.nominal_thrust_N) / pb.stage_map.reference.force_N, (sc.n_stages, 1))
    d = solve_direct(pb, u0, max_iter=500)
    assert d.status == "Solve_Succeeded", d.status
    assert d.cost * pb.cost_scale_N2s == pytest.approx(res.cost_N2s, rel=1e-6)


def test_the_guidance_law_plans_for_the_thrust_the_shadow_leaves():
    """With a shadow the law's Gramian weights each point of the orbit by nu^2 (less authority
    than without), and the law commands (next to) nothing in the umbra; without one its actions on the
    light layout are the plain layout's bit for bit."""
    import gymnasium as gym

    import orbit_env
    from orbit_env.envs import guidance as G
    from training.baselines.linear_guidance import law_actions

    plain_env = gym.make(orbit_env.ENV_ID, observation="guidance")
    light_env = gym.make(orbit_env.ENV_ID, observation="guidance-light")
    a, _ = plain_env.reset(seed=0)
    b, _ = light_env.reset(seed=0)
    np.testing.assert_array_equal(law_actions(a), law_actions(b))
    sc = _shadowed("conical", 2.0)
    x = initial_state(sc, "mee")
    args = (*x[:6], x[6], sc.u_max_N / sc.reference.force_N, sc.reference.j2_coefficient,
            sc.target.a_km / sc.reference.length_km, sc.n_stages * StageMap.from_scenario(sc).dt,
            sc.n_stages * StageMap.from_scenario(sc).dt)
    M, W, Mlit, Wlit = (np.empty((5, 5)) for _ in range(4))
    assert G.guidance_gramian(*args, M, W, np.zeros(LIGHT_SIZE)) == 1.0
    nu2 = G.guidance_gramian(*args, Mlit, Wlit, stage_light(sc)[0])
    assert 0.5 < nu2 < 0.9  # about a third of the orbit dark
    np.testing.assert_array_equal(M, Mlit)  # the authority without the light: unchanged
    assert np.all(np.linalg.eigvalsh(W - Wlit) > -1e-12 * np.abs(W).max()) and np.trace(Wlit) < np.trace(W)
    env = gym.make(orbit_env.ENV_ID, scenario=sc, observation="guidance-light")
    obs, _ = env.reset(seed=0)
    dark = []
    for _ in range(60):
        action = law_actions(obs)
        if obs[G.GUIDANCE_SIZE] < 1e-6:  # in the umbra
            dark.append(np.abs(action).max())
        obs, *_ = env.step(np.clip(action, -1, 1).astype(np.float32))
    assert dark and max(dark) < 1e-5 * G.LAW_BOUND
