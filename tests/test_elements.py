"""Element conversions, local frames and angle helpers.

The Cartesian side is checked against the independent perifocal-frame conversion of
``cartesian_reference.kepler_to_rv`` as well as by round trips.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cartesian_reference import kepler_to_rv, local_basis
from orbit_env.elements import (
    TWO_PI,
    KeplerianElements,
    angle_difference,
    angle_index,
    cartesian_to_kepler,
    cartesian_to_mee,
    kepler_to_cartesian,
    kepler_to_mee,
    mee_to_cartesian,
    mee_to_kepler,
    rtn_to_tnh,
    tnh_to_rtn,
    unwrap_to_reference,
    wrap_angle,
)

SETTINGS = settings(max_examples=200, deadline=None)

# Wide element ranges, away from the singularities of the Keplerian set (e ~ 0, i ~ 0, pi).
semi_major = st.floats(0.2, 20.0)
ecc = st.floats(1e-3, 0.95)
inc = st.floats(1e-2, math.pi - 1e-2)
angle = st.floats(0.0, TWO_PI, exclude_max=True)
wide_angle = st.floats(-6.0 * math.pi, 6.0 * math.pi)
mu = st.sampled_from([1.0, 398600.4418])


def _ang_err(x, y):
    return np.abs(np.angle(np.exp(1j * (np.asarray(x) - np.asarray(y)))))


def _assert_rv_close(rv, ref, rtol=2e-13):
    rv, ref = np.asarray(rv), np.asarray(ref)
    assert np.linalg.norm(rv[:3] - ref[:3]) <= rtol * np.linalg.norm(ref[:3])
    assert np.linalg.norm(rv[3:] - ref[3:]) <= rtol * np.linalg.norm(ref[3:])


@SETTINGS
@given(semi_major, ecc, inc, angle, angle, wide_angle)
def test_kepler_mee_round_trip(a, e, i, raan, argp, nu):
    kep = np.array([a, e, i, raan, argp, nu])
    back = mee_to_kepler(kepler_to_mee(kep))
    np.testing.assert_allclose(back[:3], kep[:3], rtol=1e-13, atol=0)
    # raan and argp come back wrapped; nu keeps the winding of L = raan + argp + nu
    # (measured over 2e5 random cases: 3e-15 relative, 2e-15 rad)
    assert _ang_err(back[3], raan) < 1e-13 and _ang_err(back[4], argp) < 1e-13
    assert abs(back[3] + back[4] + back[5] - (raan + argp + nu)) < 1e-13 * (1 + abs(nu))


@SETTINGS
@given(semi_major, ecc, inc, angle, angle, wide_angle, mu)
def test_kepler_to_cartesian_matches_perifocal_rotation(a, e, i, raan, argp, nu, mu):
    rv = kepler_to_cartesian(np.array([a, e, i, raan, argp, nu]), mu)
    _assert_rv_close(rv, kepler_to_rv(a, e, i, raan, argp, nu, mu))


@SETTINGS
@given(semi_major, ecc, inc, angle, angle, wide_angle, mu)
def test_kepler_cartesian_round_trip(a, e, i, raan, argp, nu, mu):
    kep = np.array([a, e, i, raan, argp, nu])
    back = cartesian_to_kepler(kepler_to_cartesian(kep, mu), mu)
    # measured over 2e5 random cases: a 4.6e-14 relative, e 2.6e-15, i and raan 2.7e-15 rad,
    # e * (argp or nu error) 3.8e-15 (both are defined through the eccentricity vector)
    assert back[0] == pytest.approx(a, rel=5e-13)
    assert back[1] == pytest.approx(e, rel=0, abs=3e-14)
    assert back[2] == pytest.approx(i, rel=0, abs=3e-14)
    assert _ang_err(back[3], raan) < 3e-14
    assert _ang_err(back[4], argp) < 5e-14 / e
    assert _ang_err(back[5], nu) < 5e-14 / e
    assert 0.0 <= back[3] < TWO_PI and 0.0 <= back[4] < TWO_PI and 0.0 <= back[5] < TWO_PI


@SETTINGS
@given(
    st.floats(0.2, 20.0), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.0, 3.0),
    st.floats(-3.0, 3.0), wide_angle, mu,
)
def test_mee_cartesian_round_trip(p, f, g, h, k, L, mu):
    """Including near-circular and near-equatorial orbits, where MEE are regular."""
    mee = np.array([p, f, g, h, k, L])
    rv = mee_to_cartesian(mee, mu)
    back = cartesian_to_mee(rv, mu)
    # measured over 2e5 random cases: <= 1.6e-13 relative (+1e-15 absolute), L 4.5e-15 rad
    np.testing.assert_allclose(back[:5], mee[:5], rtol=2e-12, atol=2e-14)
    assert _ang_err(back[5], L) < 5e-14
    _assert_rv_close(mee_to_cartesian(back, mu), rv, rtol=1e-12)


@pytest.mark.parametrize("i", [0.0, 0.7])
@pytest.mark.parametrize("e", [0.0, 0.2])
@pytest.mark.parametrize("L", [0.0, 1.3, 4.0, 20.0])
def test_circular_and_equatorial_through_mee(e, i, L):
    """e = 0 and i = 0 exactly: MEE <-> Cartesian still round-trips, against the perifocal form."""
    raan, argp = (0.4, 1.1)
    kep = np.array([1.3, e, i, raan, argp, L - raan - argp])
    mee = kepler_to_mee(kep)
    if e == 0.0:
        assert mee[1] == 0.0 and mee[2] == 0.0
    if i == 0.0:
        assert mee[3] == 0.0 and mee[4] == 0.0
    rv = mee_to_cartesian(mee)
    _assert_rv_close(rv, kepler_to_rv(*kep))
    if i == 0.0:
        assert rv[2] == 0.0 and rv[5] == 0.0
    back = cartesian_to_mee(rv)
    np.testing.assert_allclose(back[:5], mee[:5], rtol=1e-12, atol=1e-14)
    assert _ang_err(back[5], L) < 1e-12
    kep_back = cartesian_to_kepler(rv)
    assert kep_back[0] == pytest.approx(1.3, rel=1e-13)
    assert kep_back[1] == pytest.approx(e, abs=1e-14)
    assert kep_back[2] == pytest.approx(i, abs=1e-14)
    if i == 0.0:
        assert kep_back[3] == 0.0  # the node put on the x axis, by convention
    # mee_to_kepler uses the same conventions
    kep_mee = mee_to_kepler(mee)
    if e == 0.0:
        assert kep_mee[1] == 0.0
    assert _ang_err(kep_mee[3] + kep_mee[4] + kep_mee[5], L) < 1e-14


@pytest.mark.parametrize("i", [1e-9, math.pi - 1e-7])
def test_near_equatorial_inclination_keeps_its_digits(i):
    """cartesian -> elements must not lose the inclination's digits near 0 and pi."""
    mee = kepler_to_mee(np.array([1.1, 0.05, i, 0.3, 0.2, 1.0]))
    back = cartesian_to_mee(mee_to_cartesian(mee))
    np.testing.assert_allclose(back[3:5], mee[3:5], rtol=1e-9)
    assert cartesian_to_kepler(mee_to_cartesian(mee))[2] == pytest.approx(i, rel=1e-9)


def test_conversions_keep_leading_shape_and_reject_bad_shapes():
    rng = np.random.default_rng(0)
    kep = np.column_stack([rng.uniform(1, 2, 12), rng.uniform(0.01, 0.5, 12), rng.uniform(0.1, 3, 12),
                           rng.uniform(0, 6, (12, 3))]).reshape(3, 4, 6)
    mee = kepler_to_mee(kep)
    assert mee.shape == (3, 4, 6)
    np.testing.assert_array_equal(mee[1, 2], kepler_to_mee(kep[1, 2]))
    assert mee_to_cartesian(mee).shape == (3, 4, 6)
    with pytest.raises(ValueError, match="last axis of length 6"):
        kepler_to_mee(np.zeros(5))
    with pytest.raises(ValueError, match="last axis of length 3"):
        tnh_to_rtn(np.zeros(4), mee[0, 0])
    with pytest.raises(ValueError, match="leading shape"):
        tnh_to_rtn(np.zeros((2, 3)), mee[0, :3])
    with pytest.raises(ValueError, match="elements"):
        tnh_to_rtn(np.zeros(3), mee[0, 0], elements="cartesian")


# ---------------------------------------------------------------------------------------
# Local frames
# ---------------------------------------------------------------------------------------

vec = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0))


@SETTINGS
@given(semi_major, ecc, inc, angle, angle, wide_angle, vec, st.sampled_from(["mee", "kepler"]))
def test_tnh_rtn_agree_with_cartesian_bases(a, e, i, raan, argp, nu, u, elements):
    kep = np.array([a, e, i, raan, argp, nu])
    state = kepler_to_mee(kep) if elements == "mee" else kep
    rv = kepler_to_rv(*kep)
    b_tnh = local_basis(rv[:3], rv[3:], "tnh")
    b_rtn = local_basis(rv[:3], rv[3:], "rtn")
    u = np.asarray(u)
    # the same inertial vector, in the two frames built from r and v
    expected_rtn = b_rtn @ (b_tnh.T @ u)
    # measured: 4.3e-14 for |u| <= 3.5
    np.testing.assert_allclose(tnh_to_rtn(u, state, elements), expected_rtn, rtol=0, atol=3e-13)
    expected_tnh = b_tnh @ (b_rtn.T @ u)
    np.testing.assert_allclose(rtn_to_tnh(u, state, elements), expected_tnh, rtol=0, atol=3e-13)
    # round trip, and the rotation preserves the norm (orthogonality)
    np.testing.assert_allclose(rtn_to_tnh(tnh_to_rtn(u, state, elements), state, elements), u,
                               rtol=0, atol=1e-14)
    assert np.linalg.norm(tnh_to_rtn(u, state, elements)) == pytest.approx(np.linalg.norm(u), rel=1e-14,
                                                                           abs=1e-15)


def test_tnh_rtn_batch_and_known_values():
    # at pericentre (nu = 0) the frames coincide up to the naming t = theta, n = -r
    kep = np.array([[1.0, 0.3, 0.5, 0.1, 0.2, 0.0], [1.0, 0.3, 0.5, 0.1, 0.2, math.pi / 2]])
    u = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    out = tnh_to_rtn(u, kep, "kepler")
    np.testing.assert_allclose(out[0], [0.0, 1.0, 0.0], atol=1e-15)
    # at nu = 90 deg, tan(gamma) = e: t = sin(g) r + cos(g) theta
    g = math.atan(0.3)
    np.testing.assert_allclose(out[1], [math.sin(g), math.cos(g), 0.0], atol=1e-15)
    np.testing.assert_allclose(tnh_to_rtn(u, kepler_to_mee(kep), "mee"), out, atol=1e-15)


# ---------------------------------------------------------------------------------------
# Angle helpers
# ---------------------------------------------------------------------------------------


@SETTINGS
@given(st.floats(-1e4, 1e4))
def test_wrap_angle(x):
    y = wrap_angle(x)
    assert 0.0 <= y < TWO_PI
    n = (x - y) / TWO_PI
    assert abs(n - round(n)) < 1e-9
    assert _ang_err(x, y) < 1e-12 * max(1.0, abs(x))


def test_wrap_angle_edges():
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(TWO_PI) == 0.0
    assert wrap_angle(-1e-20) == 0.0  # rounds to 2 pi, folded back into [0, 2 pi)
    assert wrap_angle(-5e-324) == 0.0  # subnormal: x / 2 pi underflows to -0, floor gives 0
    assert math.isnan(wrap_angle(math.nan))
    assert wrap_angle(-0.5) == pytest.approx(TWO_PI - 0.5, abs=1e-15)
    assert wrap_angle(7.0) == pytest.approx(7.0 - TWO_PI, abs=1e-15)


@SETTINGS
@given(st.floats(-100.0, 100.0), st.floats(-100.0, 100.0))
def test_angle_difference(x, y):
    d = angle_difference(x, y)
    assert -math.pi < d <= math.pi
    assert _ang_err(y + d, x) < 1e-12
    # the shortest rotation: no other representative is smaller
    assert abs(d) <= _ang_err(x, y) + 1e-12


def test_angle_difference_known():
    assert angle_difference(math.pi, 0.0) == pytest.approx(math.pi)
    assert angle_difference(0.0, math.pi) == pytest.approx(math.pi)  # (-pi, pi]
    assert angle_difference(0.1, TWO_PI - 0.1) == pytest.approx(0.2)
    assert angle_difference(TWO_PI - 0.1, 0.1) == pytest.approx(-0.2)


def test_angle_index():
    x = np.array([-0.1, 0.0, 0.5, TWO_PI - 1e-9, TWO_PI + 0.1, -7.0, 20.0])
    idx = angle_index(x)
    assert idx.dtype == np.int64
    np.testing.assert_array_equal(idx, [-1, 0, 0, 0, 1, -2, 3])
    wrapped = np.array([wrap_angle(v) for v in x])
    np.testing.assert_allclose(wrapped + TWO_PI * idx, x, rtol=0, atol=1e-14)
    assert angle_index(3.0).shape == ()


@SETTINGS
@given(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0))
def test_unwrap_to_reference(x, ref):
    out = unwrap_to_reference(x, ref)
    n = (out - x) / TWO_PI
    assert abs(n - round(n)) < 1e-9
    assert abs(out - ref) <= math.pi + 1e-12


def test_unwrap_to_reference_arrays():
    ref = np.array([10.0, -3.0, 0.0])
    x = np.array([wrap_angle(10.2), wrap_angle(-3.1), TWO_PI - 0.05])
    np.testing.assert_allclose(unwrap_to_reference(x, ref), [10.2, -3.1, -0.05], atol=1e-13)


def test_keplerian_elements_validation():
    k = KeplerianElements(7000.0, 0.01, 87.4, 40.0, 40.0, 0.0)
    np.testing.assert_array_equal(k.as_array(), [7000.0, 0.01, 87.4, 40.0, 40.0, 0.0])
    np.testing.assert_allclose(k.as_radians(7000.0), [1.0, 0.01, math.radians(87.4), math.radians(40),
                                                      math.radians(40), 0.0])
    assert KeplerianElements.from_array(k.as_array()) == k
    assert k.perigee_altitude_km == pytest.approx(7000.0 * 0.99 - 6378.137)
    for field, bad in [("a_km", -1.0), ("e", 1.0), ("e", -0.1), ("i_deg", 181.0), ("nu_deg", math.nan),
                       ("raan_deg", "x")]:
        values = dict(zip(KeplerianElements.FIELDS, k.as_array()))
        values[field] = bad
        with pytest.raises(ValueError, match=field):
            KeplerianElements(**values)
