"""Adimensional Gauss planetary equations with thrust, J2 and mass flow (numba kernels).

Derivation (why these are not the paper's printed eqs. (3)-(4)): with the reference
quantities of eq. (2) (``mu = 1`` in those units) and the disturbing acceleration
``d = u / m + a_J2``, the adimensional equations are *exactly* the dimensional Gauss
equations (Battin 1999, eq. (1) of the paper for Keplerian elements in TNH; Walker et al.
1985 for modified equinoctial elements in RTN) with ``mu = 1``. We therefore code the
dimensional forms in terms of ``r``, ``v``, ``h`` and ``p`` rather than transcribing the
expanded adimensional forms, which contain typos, among them:

* eq. (3), ``dm/dt``: the factor is ``sqrt(mu / L_ref) / (Isp g0)``, not ``mu / L_ref``;
* eq. (3), ``df/dt``: the square root's denominator is ``1 + 2 e cos f + e^2``;
* eq. (4), ``dp/dt``: ``2 p sqrt(p) / w`` (``w = 1 + f cos L + g sin L``), not
  ``2 sqrt(p^3 / w)``.

Every formulation is proven against an independent Cartesian integration in the tests.

State layouts (adimensional, angles in rad, never wrapped):

* Keplerian: ``x = (a, e, i, raan, argp, nu, m)``.
* Modified equinoctial: ``x = (p, f, g, h, k, L, m)``.

The control ``u`` is the *thrust force* in units of ``u_ref``, expressed in the TNH or RTN
frame (:mod:`orbit_env.elements`). J2 acts through its acceleration in the same local
frame; the mass flow depends on the thrust alone: ``dm/dt = -c |u|``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .elements import (
    flight_path_angle_kepler,
    flight_path_angle_mee,
    rtn_to_tnh_scalar,
    tnh_to_rtn_scalar,
)

#: State-representation codes used by the compiled kernels.
ELEMENTS_KEPLER = 0
ELEMENTS_MEE = 1
#: Thrust-frame codes used by the compiled kernels.
FRAME_TNH = 0
FRAME_RTN = 1

ELEMENT_CODES = {"kepler": ELEMENTS_KEPLER, "mee": ELEMENTS_MEE}
FRAME_CODES = {"tnh": FRAME_TNH, "rtn": FRAME_RTN}

STATE_SIZE = 7
CONTROL_SIZE = 3


def element_code(elements: str) -> int:
    """Maps ``"kepler"``/``"mee"`` to its kernel code, with a clear error otherwise."""
    try:
        return ELEMENT_CODES[elements]
    except (KeyError, TypeError):
        raise ValueError(f"elements must be one of {sorted(ELEMENT_CODES)}, got {elements!r}") from None


def frame_code(frame: str) -> int:
    """Maps ``"tnh"``/``"rtn"`` to its kernel code, with a clear error otherwise."""
    try:
        return FRAME_CODES[frame]
    except (KeyError, TypeError):
        raise ValueError(f"frame must be one of {sorted(FRAME_CODES)}, got {frame!r}") from None


@njit(cache=True, error_model="numpy")
def j2_acceleration_rtn(r, sin_i, cos_i, sin_theta, cos_theta, j2c):
    """J2 acceleration in RTN (``mu = 1``), ``j2c = J2 (R_E / L_ref)^2``.

    From the gradient of ``U = -(mu J2 R^2 / 2 r^3) (3 sin^2(phi) - 1)`` with
    ``sin(phi) = sin(i) sin(theta)`` (``theta`` the argument of latitude).
    """
    k = j2c / (r * r * r * r)
    ar = -1.5 * k * (1.0 - 3.0 * sin_i * sin_i * sin_theta * sin_theta)
    ath = -3.0 * k * sin_i * sin_i * sin_theta * cos_theta
    ah = -3.0 * k * sin_i * cos_i * sin_theta
    return ar, ath, ah


@njit(cache=True, error_model="numpy")
def rhs_kepler(x, u, frame, j2c, cmass, out):
    """Gauss equations in Keplerian elements (TNH accelerations), ``mu = 1``, into ``out``."""
    a = x[0]
    e = x[1]
    inc = x[2]
    argp = x[4]
    nu = x[5]
    m = x[6]
    cnu = math.cos(nu)
    snu = math.sin(nu)
    p = a * (1.0 - e * e)
    r = p / (1.0 + e * cnu)
    hmom = math.sqrt(p)
    v = math.sqrt(2.0 / r - 1.0 / a)
    theta = argp + nu
    sth = math.sin(theta)
    cth = math.cos(theta)
    si = math.sin(inc)
    ci = math.cos(inc)
    cg, sg = flight_path_angle_kepler(e, nu)
    if frame == FRAME_TNH:
        at, an, ah = u[0] / m, u[1] / m, u[2] / m
    else:
        at, an, ah = rtn_to_tnh_scalar(u[0] / m, u[1] / m, u[2] / m, cg, sg)
    if j2c != 0.0:
        jr, jth, jh = j2_acceleration_rtn(r, si, ci, sth, cth, j2c)
        jt, jn, jh = rtn_to_tnh_scalar(jr, jth, jh, cg, sg)
        at += jt
        an += jn
        ah += jh
    r_over_a = r / a
    in_plane = 2.0 * snu * at + (2.0 * e + r_over_a * cnu) * an
    out[0] = 2.0 * a * a * v * at
    out[1] = (2.0 * (e + cnu) * at - r_over_a * snu * an) / v
    out[2] = r * cth * ah / hmom
    out[3] = r * sth * ah / (hmom * si)
    out[4] = in_plane / (e * v) - r * sth * ci * ah / (hmom * si)
    out[5] = hmom / (r * r) - in_plane / (e * v)
    out[6] = -cmass * math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])


@njit(cache=True, error_model="numpy")
def rhs_mee(x, u, frame, j2c, cmass, out):
    """Gauss equations in modified equinoctial elements (RTN accelerations), ``mu = 1``."""
    p = x[0]
    f = x[1]
    g = x[2]
    h = x[3]
    k = x[4]
    L = x[5]
    m = x[6]
    cL = math.cos(L)
    sL = math.sin(L)
    w = 1.0 + f * cL + g * sL
    s2 = 1.0 + h * h + k * k
    sqp = math.sqrt(p)
    if frame == FRAME_RTN:
        ar, ath, ah = u[0] / m, u[1] / m, u[2] / m
    else:
        cg, sg = flight_path_angle_mee(p, f, g, L)
        ar, ath, ah = tnh_to_rtn_scalar(u[0] / m, u[1] / m, u[2] / m, cg, sg)
    hk = h * sL - k * cL
    if j2c != 0.0:
        r = p / w
        # sin(i) sin(theta), sin(i) cos(theta), cos(i) from the equinoctial elements
        si_sth = 2.0 * hk / s2
        si_cth = 2.0 * (h * cL + k * sL) / s2
        ci = (1.0 - h * h - k * k) / s2
        kk = j2c / (r * r * r * r)
        ar += -1.5 * kk * (1.0 - 3.0 * si_sth * si_sth)
        ath += -3.0 * kk * si_sth * si_cth
        ah += -3.0 * kk * ci * si_sth
    out[0] = 2.0 * p * sqp * ath / w
    out[1] = sqp * (ar * sL + ((w + 1.0) * cL + f) * ath / w - hk * g * ah / w)
    out[2] = sqp * (-ar * cL + ((w + 1.0) * sL + g) * ath / w + hk * f * ah / w)
    out[3] = sqp * s2 * cL * ah / (2.0 * w)
    out[4] = sqp * s2 * sL * ah / (2.0 * w)
    out[5] = w * w / (p * sqp) + sqp * hk * ah / w
    out[6] = -cmass * math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])


@njit(cache=True, error_model="numpy")
def rhs(x, u, elements, frame, j2c, cmass, out):
    """Dispatches to :func:`rhs_kepler` or :func:`rhs_mee` by ``elements`` code."""
    if elements == ELEMENTS_MEE:
        rhs_mee(x, u, frame, j2c, cmass, out)
    else:
        rhs_kepler(x, u, frame, j2c, cmass, out)


def state_derivative(
    x: np.ndarray, u: np.ndarray, elements: str = "mee", frame: str = "tnh",
    j2_coefficient: float = 0.0, mass_flow: float = 0.0, light: np.ndarray | None = None,
) -> np.ndarray:
    """Python entry to the continuous dynamics: ``dx/dt`` for one state ``(7,)``, control ``(3,)``.

    Arguments are adimensional (see :class:`orbit_env.ReferenceQuantities`); ``light`` is a
    stage's light row (:mod:`orbit_env.shadow`): the thrust is scaled by the sunlit fraction.
    """
    out = np.empty(STATE_SIZE)
    x = np.ascontiguousarray(x, dtype=float)
    u = np.ascontiguousarray(u, dtype=float)
    if light is None:
        rhs(x, u, element_code(elements), frame_code(frame), float(j2_coefficient), float(mass_flow), out)
        return out
    from .shadow import rhs_in_light

    rhs_in_light(x, u, element_code(elements), frame_code(frame), float(j2_coefficient), float(mass_flow),
                 np.ascontiguousarray(light, dtype=float), np.empty(3), out)
    return out
