"""Scenario definition, validation, reference quantities, and propagate's input checks."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from orbit_env import (
    G0_M_S2,
    J2,
    MU_KM3_S2,
    R_EARTH_KM,
    KeplerianElements,
    ReferenceQuantities,
    Scenario,
    initial_state,
    propagate,
    target_state,
)
from orbit_env.elements import kepler_to_mee


def test_paper_scenario_values():
    """Tables 1-2 of Nugnes & Colombo, and the values fixed by the project where they are silent."""
    s = Scenario.paper()
    assert s.m0_kg == 150.0
    assert s.isp_s == 1500.0
    assert s.tof_s == 86400.0
    assert s.j2 is True
    assert s.initial.a_km == pytest.approx(R_EARTH_KM + 450.0, abs=1e-12)
    assert s.initial.i_deg == 87.4
    assert (s.initial.e, s.initial.raan_deg, s.initial.argp_deg, s.initial.nu_deg) == (0.01, 40.0, 40.0, 0.0)
    assert s.target.a_km == pytest.approx(R_EARTH_KM + 1200.0, abs=1e-12)
    assert (s.target.e, s.target.i_deg, s.target.raan_deg, s.target.argp_deg, s.target.nu_deg) == (
        0.05, 87.9, 40.0, 40.0, 120.0)
    assert s.nominal_thrust_N == (0.6, 0.0, 0.0)
    assert s.n_stages == 600
    assert s.u_max_N == 1.5
    assert s.mass_divisor == 1.0
    assert s.n_substeps == 4
    assert s.stage_duration_s == 144.0
    assert R_EARTH_KM == 6378.137 and MU_KM3_S2 == 398600.4418 and J2 == 1.08262668e-3 and G0_M_S2 == 9.80665


def test_paper_overrides_and_replace_revalidate():
    assert Scenario.paper(n_stages=1200).stage_duration_s == 72.0
    assert Scenario.paper().replace(j2=False).j2 is False
    with pytest.raises(ValueError, match="n_stages"):
        Scenario.paper().replace(n_stages=0)


def _orbit(**changes):
    base = dict(a_km=7000.0, e=0.01, i_deg=50.0, raan_deg=10.0, argp_deg=20.0, nu_deg=30.0)
    base.update(changes)
    return base


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"m0_kg": 0.0}, "m0_kg must be > 0"),
        ({"m0_kg": -1.0}, "m0_kg must be > 0"),
        ({"m0_kg": math.nan}, "m0_kg must be finite"),
        ({"isp_s": 0.0}, "isp_s must be > 0"),
        ({"isp_s": math.nan}, "isp_s must be finite"),
        ({"tof_s": -5.0}, "tof_s must be > 0"),
        ({"tof_s": math.inf}, "tof_s must be finite"),
        ({"n_stages": 0}, "n_stages must be an integer >= 1"),
        ({"n_stages": -3}, "n_stages must be an integer >= 1"),
        ({"n_stages": 2.5}, "n_stages must be an integer"),
        ({"n_stages": math.nan}, "n_stages must be an integer"),
        ({"n_substeps": 0}, "n_substeps must be an integer >= 1"),
        ({"mass_divisor": 0.0}, "mass_divisor must be > 0"),
        ({"mass_divisor": math.nan}, "mass_divisor must be finite"),
        ({"u_max_N": 0.0}, "u_max_N must be > 0"),
        ({"u_max_N": math.nan}, "u_max_N must be finite"),
        ({"u_max_N": 0.5}, r"\|nominal_thrust_N\| = 0.6 N must be <= u_max_N"),
        ({"nominal_thrust_N": (0.6, math.nan, 0.0)}, "nominal_thrust_N must be finite"),
        ({"nominal_thrust_N": (0.6, 0.0)}, "nominal_thrust_N must hold 3 values"),
        ({"j2": 1}, "j2 must be a bool"),
        ({"initial": "LEO"}, "initial must be an orbit_env.KeplerianElements"),
    ],
)
def test_invalid_scenario_fields_raise(changes, match):
    with pytest.raises(ValueError, match=match):
        Scenario.paper(**changes)


@pytest.mark.parametrize("which", ["initial", "target"])
def test_orbits_inside_the_earth_are_refused(which):
    with pytest.raises(ValueError, match=rf"{which}\.a_km must be > R_E"):
        Scenario.paper(**{which: KeplerianElements(**_orbit(a_km=R_EARTH_KM))})
    with pytest.raises(ValueError, match=rf"{which}\.a_km must be > R_E"):
        Scenario.paper(**{which: KeplerianElements(**_orbit(a_km=6000.0))})
    # a above R_E but the pericentre below it
    with pytest.raises(ValueError, match=rf"{which}: the pericentre radius"):
        Scenario.paper(**{which: KeplerianElements(**_orbit(a_km=7000.0, e=0.1))})


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("e", 1.0, r"\be must be in \[0, 1\)"),
        ("e", -0.01, r"\be must be in \[0, 1\)"),
        ("e", math.nan, r"\be must be finite"),
        ("a_km", math.nan, "a_km must be finite"),
        ("a_km", 0.0, "a_km must be > 0"),
        ("i_deg", math.nan, "i_deg must be finite"),
        ("i_deg", -1.0, r"i_deg must be in \[0, 180\]"),
        ("raan_deg", math.nan, "raan_deg must be finite"),
        ("argp_deg", math.inf, "argp_deg must be finite"),
        ("nu_deg", math.nan, "nu_deg must be finite"),
    ],
)
def test_invalid_orbit_fields_raise(field, value, match):
    with pytest.raises(ValueError, match=match):
        KeplerianElements(**_orbit(**{field: value}))


@pytest.mark.parametrize("divisor", [1.0, 2.5])
@pytest.mark.parametrize("j2", [True, False])
def test_reference_quantities(divisor, j2):
    s = Scenario.paper(mass_divisor=divisor, j2=j2)
    ref = s.reference
    assert isinstance(ref, ReferenceQuantities)
    L = R_EARTH_KM + 1200.0  # the larger of the two semi-major axes (the target's)
    assert ref.length_km == pytest.approx(L, rel=1e-15)
    assert ref.time_s == pytest.approx(math.sqrt(L**3 / MU_KM3_S2), rel=1e-14)
    assert ref.speed_km_s == pytest.approx(math.sqrt(MU_KM3_S2 / L), rel=1e-14)
    assert ref.speed_km_s * ref.time_s == pytest.approx(L, rel=1e-14)
    assert ref.mass_kg == pytest.approx(150.0 / divisor, rel=1e-15)
    # u_ref = m_ref mu / L^2 [kg km / s^2] = 1e3 m_ref mu / L^2 [N]
    assert ref.force_N == pytest.approx(1e3 * 150.0 / divisor * MU_KM3_S2 / L**2, rel=1e-14)
    # dm/dt = -|T| / (Isp g0) in units of m_ref / t_ref and u_ref: c = u_ref t_ref / (m_ref Isp g0)
    assert ref.mass_flow == pytest.approx(ref.force_N * ref.time_s / (ref.mass_kg * 1500.0 * 9.80665), rel=1e-14)
    assert ref.radius_earth == pytest.approx(R_EARTH_KM / L, rel=1e-15)
    assert ref.j2_coefficient == (pytest.approx(J2 * (R_EARTH_KM / L) ** 2, rel=1e-14) if j2 else 0.0)
    # the initial adimensional state: a / L, mass m0 / m_ref = divisor
    x0 = initial_state(s, "kepler")
    assert x0[0] == pytest.approx((R_EARTH_KM + 450.0) / L, rel=1e-15)
    assert x0[6] == pytest.approx(divisor, rel=1e-15)
    np.testing.assert_allclose(initial_state(s, "mee")[:6], kepler_to_mee(x0[:6]), rtol=1e-15)
    np.testing.assert_allclose(target_state(s, "kepler"),
                               [1.0, 0.05, math.radians(87.9), math.radians(40), math.radians(40),
                                math.radians(120)], rtol=1e-15)


def test_reference_length_is_the_larger_semi_major_axis():
    s = Scenario.paper(initial=KeplerianElements(**_orbit(a_km=9000.0)))
    assert s.reference.length_km == 9000.0


def test_to_dict_from_dict_round_trip():
    for s in (Scenario.paper(), Scenario.paper(u_max_N=None, j2=False, mass_divisor=3.0, n_substeps=2)):
        d = s.to_dict()
        back = Scenario.from_dict(json.loads(json.dumps(d)))
        assert back == s
        assert back.to_dict() == d
    d = Scenario.paper().to_dict()
    d["isp_s"] = -1.0
    with pytest.raises(ValueError, match="isp_s"):
        Scenario.from_dict(d)


# ---------------------------------------------------------------------------------------
# propagate's input validation
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short():
    return Scenario.paper(n_stages=10, tof_s=1440.0)


def test_propagate_rejects_wrong_shape(short):
    with pytest.raises(ValueError, match=r"thrust_N must have shape \(n_stages, 3\) = \(10, 3\), got \(9, 3\)"):
        propagate(short, np.zeros((9, 3)))
    with pytest.raises(ValueError, match=r"got \(10, 2\)"):
        propagate(short, np.zeros((10, 2)))
    with pytest.raises(ValueError, match=r"got \(3,\)"):
        propagate(short, np.zeros(3))


def test_propagate_rejects_non_finite_thrust(short):
    thrust = np.zeros((10, 3))
    thrust[4, 1] = math.nan
    with pytest.raises(ValueError, match="thrust_N must be finite; stage 4"):
        propagate(short, thrust)
    thrust[4, 1] = math.inf
    with pytest.raises(ValueError, match="thrust_N must be finite; stage 4"):
        propagate(short, thrust)


def test_propagate_rejects_thrust_over_u_max(short):
    thrust = np.zeros((10, 3))
    thrust[7] = [1.0, 1.0, 1.0]  # |u| = 1.732 > 1.5
    with pytest.raises(ValueError, match=r"\|u\| must be <= u_max_N = 1.5 N; stage 7 has 1.73205 N"):
        propagate(short, thrust)
    thrust[7] = [1.5, 0.0, 0.0]  # on the bound is allowed
    assert propagate(short, thrust).kepler.shape == (11, 6)
    # unbounded scenarios take any finite thrust
    thrust[7] = [10.0, 0.0, 0.0]
    propagate(short.replace(u_max_N=None), thrust)


def test_propagate_refuses_kepler_on_singular_orbits(short):
    circular = short.replace(initial=KeplerianElements(**_orbit(e=0.0)))
    with pytest.raises(ValueError, match=r"initial\.e = 0\.0 is \(near\) 0.*use elements='mee'"):
        propagate(circular, elements="kepler")
    equatorial = short.replace(target=KeplerianElements(**_orbit(a_km=7500.0, i_deg=0.0)))
    with pytest.raises(ValueError, match=r"target\.i_deg = 0\.0 is \(near\) equatorial"):
        propagate(equatorial, elements="kepler")
    # the MEE form is regular there
    traj = propagate(circular, elements="mee")
    assert np.all(np.isfinite(traj.states))


def test_propagate_rejects_unknown_frame_and_elements(short):
    with pytest.raises(ValueError, match="frame must be one of"):
        propagate(short, frame="xyz")
    with pytest.raises(ValueError, match="elements must be one of"):
        propagate(short, elements="cartesian")
    with pytest.raises(ValueError, match="frame='tnh'"):
        propagate(short, None, frame="rtn")
