"""The Earth's shadow: the sunlit fraction of the solar disc seen by the spacecraft.

Electric propulsion runs on solar power, so the thrust a spacecraft applies is the commanded
thrust times its **sunlit fraction** ``nu`` in ``[0, 1]`` (the mass flow follows it).

Geometry (Montenbruck & Gill, *Satellite Orbits*, sec. 3.4.2), with ``s`` the spacecraft's
geocentric position and ``d = r_sun - s`` the direction to the Sun from it:

* ``b = asin(R_E / |s|)``: the Earth's apparent radius; ``a = asin(R_sun / |d|)``: the Sun's;
* ``c``: the angle between the Earth's centre (``-s``) and the Sun's (``d``), as seen from the
  spacecraft. ``delta = c - b`` is the angular margin of the Sun's centre above the Earth's limb.

Models (``Scenario.shadow``):

* ``"cylindrical"``: umbra only, parallel rays (``d`` taken along ``r_sun``): ``nu = 0`` where
  ``delta < 0``, else 1. Smoothed: ``nu = (1 + tanh(delta / w)) / 2``.
* ``"conical"``: umbra and penumbra: ``nu = 1 - A / (pi a^2)`` with ``A`` the area of the
  solar disc covered by the Earth's (two circles of radii ``a`` and ``b`` at distance ``c``):
  ``nu = 1`` for ``c >= a + b``, 0 for ``c <= b - a``. Smoothed: the same formula at
  ``c_w = b + a z_w``, where ``z = (c - b) / a`` is softly clamped into ``(-1, 1)``,
  ``z_w = (w_z / 2) [log cosh((z + 1) / w_z) - log cosh((z - 1) / w_z)]``, ``w_z = w / a``.

``w`` is ``Scenario.shadow_smoothing_deg`` (in radians here): the half-width of the switch in
the angle ``c``, which turns at about the orbital rate (360 deg a revolution), so ``w = 2 deg``
spreads each shadow edge over about 1 % of a revolution. ``w = 0`` is the exact model; as
``w -> 0`` each smoothed model tends to its exact one. The optimiser needs ``w > 0`` (the exact
switch has no derivatives); the environment and :func:`orbit_env.propagate` use whichever
``w`` the scenario holds, so a control replays to the same trajectory in all of them.

The Sun is taken once per stage, at the stage's mid-time (:func:`light_at`): it moves
0.0017 deg in the paper's 144 s stage, a tenth of the solar coordinates' own accuracy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .constants import R_EARTH_KM
from .dynamics import ELEMENTS_MEE, rhs
from .sun import R_SUN_KM, parse_epoch_utc, sun_position_km

SHADOW_NONE = 0
SHADOW_CYLINDRICAL = 1
SHADOW_CONICAL = 2
SHADOW_CODES = {"none": SHADOW_NONE, "cylindrical": SHADOW_CYLINDRICAL, "conical": SHADOW_CONICAL}

#: A stage's light row: ``[code, w (rad), R_E, R_sun, sx, sy, sz]``, lengths in ``L_ref``,
#: ``(sx, sy, sz)`` the Sun's geocentric position at the stage's mid-time.
LIGHT_SIZE = 7
L_CODE, L_WIDTH, L_RE, L_RSUN, L_SUN = 0, 1, 2, 3, 4
#: A scenario's light parameters: ``[code, w (rad), R_E, R_sun (L_ref), epoch (days from
#: J2000), t_ref (days), L_ref (km)]``.
LIGHT_PARAMS = 7
LP_EPOCH, LP_TREF_DAYS, LP_LREF_KM = 4, 5, 6
#: Beyond this many ``w_z`` outside the penumbra the smoothed conical switch is 0 or 1 to
#: within 1e-12 and is returned as such (its derivatives underflow there).
SATURATION_WIDTHS = 14.0
#: Narrowest smoothed switch [deg] besides the exact one (0): a millionth of a degree is
#: already the exact switch to the stage map's resolution, and far narrower widths (subnormal
#: ones) overflow the conical switch's ``log cosh`` to NaN.
MIN_SMOOTHING_DEG = 1e-6


@njit(cache=True, error_model="numpy")
def position_mee(p, f, g, h, k, L):
    """Geocentric position ``(x, y, z)`` [L_ref] of modified equinoctial elements."""
    return position_mee_cs(p, f, g, h, k, math.cos(L), math.sin(L))


@njit(cache=True, error_model="numpy")
def position_mee_cs(p, f, g, h, k, cL, sL):
    """:func:`position_mee` from the cosine and sine of the true longitude."""
    r = p / (1.0 + f * cL + g * sL)
    s2 = 1.0 + h * h + k * k
    al2 = h * h - k * k
    return (r / s2 * (cL + al2 * cL + 2.0 * h * k * sL),
            r / s2 * (sL - al2 * sL + 2.0 * h * k * cL),
            2.0 * r / s2 * (h * sL - k * cL))


@njit(cache=True, error_model="numpy")
def position_of_state(x, elements):
    """Geocentric position ``(x, y, z)`` [L_ref] of a Keplerian or modified equinoctial state."""
    if elements == ELEMENTS_MEE:
        return position_mee(x[0], x[1], x[2], x[3], x[4], x[5])
    a, e, inc, raan, argp, nu = x[0], x[1], x[2], x[3], x[4], x[5]
    r = a * (1.0 - e * e) / (1.0 + e * math.cos(nu))
    th = argp + nu
    cO, sO, ct, st, ci = math.cos(raan), math.sin(raan), math.cos(th), math.sin(th), math.cos(inc)
    return (r * (cO * ct - sO * st * ci), r * (sO * ct + cO * st * ci), r * st * math.sin(inc))


@njit(cache=True, error_model="numpy")
def _clip1(v):
    return min(1.0, max(-1.0, v))


@njit(cache=True, error_model="numpy")
def segment_shape(theta):
    """``theta - sin(theta) cos(theta)``: a circular segment of half-angle ``theta`` per unit
    radius squared (a series below 0.05 rad, where the difference would cancel)."""
    if theta < 0.05:
        t2 = theta * theta
        return theta * t2 * (2.0 / 3.0 - t2 * (2.0 / 15.0 - t2 * (4.0 / 315.0 - t2 * (2.0 / 2835.0))))
    return theta - math.sin(theta) * math.cos(theta)


@njit(cache=True, error_model="numpy")
def disc_fraction(a, b, c):
    """Visible fraction of a disc of apparent radius ``a`` whose centre is ``c`` from that of
    an occulting disc of radius ``b`` (Montenbruck & Gill eq. 3.87, ``A = a^2 acos(x/a) +
    b^2 acos((c-x)/b) - c y``), written as two circular segments whose half-angles come from
    the gaps ``a + b - c`` and ``c - (b - a)`` directly, so that it keeps its accuracy where
    the discs barely overlap or barely uncover (the textbook form loses ``1e-4`` there)."""
    if c >= a + b:
        return 1.0
    if c <= b - a:
        return 0.0
    if c <= a - b:  # the occulting disc inside the bright one (annular)
        return 1.0 - (b * b) / (a * a)
    x = (c * c + a * a - b * b) / (2.0 * c)  # from the bright disc's centre to the chord
    # a^2 - x^2 = (a - x)(a + x), a - x = (a + b - c)(b + c - a) / 2c: no cancellation
    y = math.sqrt(max((a + b - c) * (b + c - a) / (2.0 * c) * (a + x), 0.0))
    theta_b = math.atan2(y, c - x)  # the occulting disc's segment
    if x >= 0.0:  # less than half the bright disc covered
        covered = a * a * segment_shape(math.atan2(y, x)) + b * b * segment_shape(theta_b)
        return 1.0 - covered / (math.pi * a * a)
    visible = a * a * segment_shape(math.atan2(y, -x)) - b * b * segment_shape(theta_b)
    return max(visible, 0.0) / (math.pi * a * a)


@njit(cache=True, error_model="numpy")
def log_cosh(u):
    """``log(cosh(u))`` without overflow."""
    v = abs(u)
    return v + math.log1p(math.exp(-2.0 * v)) - math.log(2.0)


@njit(cache=True, error_model="numpy")
def sunlit_fraction(rx, ry, rz, light):
    """Sunlit fraction ``nu`` in ``[0, 1]`` at geocentric position ``(rx, ry, rz)`` [L_ref]
    under one stage's ``light`` row (:data:`LIGHT_SIZE`)."""
    code = light[L_CODE]
    if code == SHADOW_NONE:
        return 1.0
    w = light[L_WIDTH]
    sx, sy, sz = light[L_SUN], light[L_SUN + 1], light[L_SUN + 2]
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    b = math.asin(min(light[L_RE] / r, 1.0))
    if code == SHADOW_CYLINDRICAL:
        ds = math.sqrt(sx * sx + sy * sy + sz * sz)
        c = math.acos(_clip1(-(rx * sx + ry * sy + rz * sz) / (r * ds)))
        delta = c - b
        if w == 0.0:
            return 1.0 if delta >= 0.0 else 0.0
        return 0.5 * (1.0 + math.tanh(delta / w))
    dx, dy, dz = sx - rx, sy - ry, sz - rz
    dd = math.sqrt(dx * dx + dy * dy + dz * dz)
    a = math.asin(min(light[L_RSUN] / dd, 1.0))
    c = math.acos(_clip1(-(rx * dx + ry * dy + rz * dz) / (r * dd)))
    if w == 0.0:
        return disc_fraction(a, b, c)
    wz = w / a
    z = (c - b) / a
    if z >= 1.0 + SATURATION_WIDTHS * wz:
        return 1.0
    if z <= -1.0 - SATURATION_WIDTHS * wz:
        return 0.0
    zw = 0.5 * wz * (log_cosh((z + 1.0) / wz) - log_cosh((z - 1.0) / wz))
    return disc_fraction(a, b, b + a * zw)


@njit(cache=True, error_model="numpy")
def sunlit_fraction_of_state(x, elements, light):
    """:func:`sunlit_fraction` at the position of state ``x``."""
    if light[L_CODE] == SHADOW_NONE:
        return 1.0
    rx, ry, rz = position_of_state(x, elements)
    return sunlit_fraction(rx, ry, rz, light)


@njit(cache=True, error_model="numpy")
def rhs_in_light(x, u, elements, frame, j2c, cmass, light, uw, out):
    """:func:`orbit_env.dynamics.rhs` with the thrust ``u`` scaled by the sunlit fraction at ``x``
    (``uw``: scratch ``(3,)``); without a shadow it is ``rhs`` itself, bit for bit."""
    if light[L_CODE] == SHADOW_NONE:
        rhs(x, u, elements, frame, j2c, cmass, out)
        return
    nu = sunlit_fraction_of_state(x, elements, light)
    for j in range(3):
        uw[j] = nu * u[j]
    rhs(x, uw, elements, frame, j2c, cmass, out)


@njit(cache=True, error_model="numpy")
def light_at(params, t, out):
    """Writes the light row at adimensional time ``t`` from the start (``params``: a scenario's
    :data:`LIGHT_PARAMS`) into ``out`` (:data:`LIGHT_SIZE`)."""
    out[L_CODE] = params[L_CODE]
    out[L_WIDTH] = params[L_WIDTH]
    out[L_RE] = params[L_RE]
    out[L_RSUN] = params[L_RSUN]
    if params[L_CODE] == SHADOW_NONE:
        out[L_SUN] = 0.0
        out[L_SUN + 1] = 0.0
        out[L_SUN + 2] = 0.0
        return
    sx, sy, sz = sun_position_km(params[LP_EPOCH] + t * params[LP_TREF_DAYS])
    out[L_SUN] = sx / params[LP_LREF_KM]
    out[L_SUN + 1] = sy / params[LP_LREF_KM]
    out[L_SUN + 2] = sz / params[LP_LREF_KM]


def light_params(scenario) -> np.ndarray:
    """The :data:`LIGHT_PARAMS` of a :class:`~orbit_env.Scenario` (zeros without a shadow)."""
    out = np.zeros(LIGHT_PARAMS)
    code = SHADOW_CODES[scenario.shadow]
    if code == SHADOW_NONE:
        return out
    ref = scenario.reference
    out[L_CODE] = code
    out[L_WIDTH] = math.radians(scenario.shadow_smoothing_deg)
    out[L_RE] = R_EARTH_KM / ref.length_km
    out[L_RSUN] = R_SUN_KM / ref.length_km
    out[LP_EPOCH] = parse_epoch_utc(scenario.epoch_utc)
    out[LP_TREF_DAYS] = ref.time_s / 86_400.0
    out[LP_LREF_KM] = ref.length_km
    return out


def stage_light(scenario) -> np.ndarray:
    """The light rows ``(n_stages, LIGHT_SIZE)`` of a scenario's stages (the Sun at each
    stage's mid-time)."""
    params = light_params(scenario)
    dt = scenario.stage_duration_s / scenario.reference.time_s
    rows = np.zeros((scenario.n_stages, LIGHT_SIZE))
    for k in range(scenario.n_stages):
        light_at(params, (k + 0.5) * dt, rows[k])
    return rows
