"""Orbital element sets and the conversions between them.

Three state representations are used in the project:

* **Keplerian** ``(a, e, i, raan, argp, nu)``: semi-major axis, eccentricity, inclination,
  right ascension of the ascending node, argument of pericentre, true anomaly.
  Singular at ``e = 0`` (``argp``, ``nu`` undefined) and ``i = 0`` (``raan`` undefined).
* **Modified equinoctial** ``(p, f, g, h, k, L)`` (Walker, Ireland & Owens 1985):
  ``p = a (1 - e^2)``, ``(f, g) = e (cos, sin)(raan + argp)``,
  ``(h, k) = tan(i / 2) (cos, sin)(raan)``, ``L = raan + argp + nu``. Non-singular for
  every elliptic orbit that is not exactly retrograde equatorial (``i = 180 deg``).
* **Cartesian** ``(r, v)`` in the inertial frame.

The functions here take arrays whose *last* axis holds the six elements (any leading
shape), angles in radians, and a gravitational parameter ``mu`` in the length/time units
of the inputs (``mu = 1`` for the adimensional states of the dynamics). The scalar kernels
(``*_scalar``) are compiled with numba so the dynamics and the environments call the very
same code.

Angles are *not* wrapped by the conversions into element sets, except where a
``wrap`` argument says so: the dynamics integrate ``nu`` (or ``L``) as a continuous,
unwrapped quantity so revolutions are counted exactly (see :func:`angle_index`).

Local frames for the thrust:

* **TNH** (tangential, normal, out-of-plane): ``t`` along the velocity, ``h`` along the
  angular momentum, ``n = h x t`` (in the orbital plane, pointing towards the inside of the
  orbit). This is the frame of the paper's eq. (1).
* **RTN** (radial, transversal, out-of-plane): ``r`` along the position, ``h`` along the
  angular momentum, ``theta = h x r``. This is the frame of the paper's eq. (4).

The two differ by a rotation about ``h`` through the flight-path angle ``gamma``
(``tan gamma = e sin nu / (1 + e cos nu)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .validation import finite_float

TWO_PI = 2.0 * math.pi
#: The angles of :class:`KeplerianElements` stored modulo 360 deg.
ANGLE_FIELDS = ("raan_deg", "argp_deg", "nu_deg")


@dataclass(frozen=True)
class KeplerianElements:
    """Osculating Keplerian elements in physical units.

    Attributes:
        a_km: Semi-major axis [km].
        e: Eccentricity [-], in ``[0, 1)``.
        i_deg: Inclination [deg], in ``[0, 180]``.
        raan_deg: Right ascension of the ascending node [deg].
        argp_deg: Argument of pericentre [deg].
        nu_deg: True anomaly [deg].

    The three angles accept any finite value and are stored reduced modulo 360 deg with
    ``math.fmod`` (exact in floating point; the sign is kept, so a value in ``(-360, 360)``
    is stored unchanged): ``raan_deg = 1e300`` is the orbit of ``math.fmod(1e300, 360)``,
    and gives the same trajectory.
    """

    a_km: float
    e: float
    i_deg: float
    raan_deg: float
    argp_deg: float
    nu_deg: float

    FIELDS = ("a_km", "e", "i_deg", "raan_deg", "argp_deg", "nu_deg")

    def __post_init__(self) -> None:
        for name in self.FIELDS:
            object.__setattr__(self, name, finite_float(name, getattr(self, name)))
        for name in ANGLE_FIELDS:
            # Reduced before use: radians(1e300) + a stage's advance is 1e300 again, so an
            # unreduced huge angle would never move along the orbit.
            object.__setattr__(self, name, math.fmod(getattr(self, name), 360.0))
        if not self.a_km > 0.0:
            raise ValueError(f"a_km must be > 0 (elliptic orbit), got {self.a_km}")
        if not 0.0 <= self.e < 1.0:
            raise ValueError(f"e must be in [0, 1) (elliptic orbit), got {self.e}")
        if not 0.0 <= self.i_deg <= 180.0:
            raise ValueError(f"i_deg must be in [0, 180], got {self.i_deg}")

    def as_array(self) -> np.ndarray:
        """The elements as a float array ``(6,)`` in the order of :attr:`FIELDS`."""
        return np.array([getattr(self, n) for n in self.FIELDS], dtype=float)

    def as_radians(self, length_unit_km: float = 1.0) -> np.ndarray:
        """``(a / length_unit_km, e, i, raan, argp, nu)`` with angles in radians, shape ``(6,)``."""
        return np.array(
            [
                self.a_km / length_unit_km,
                self.e,
                math.radians(self.i_deg),
                math.radians(self.raan_deg),
                math.radians(self.argp_deg),
                math.radians(self.nu_deg),
            ]
        )

    @classmethod
    def from_array(cls, values: np.ndarray) -> "KeplerianElements":
        """Builds the elements from ``(a_km, e, i_deg, raan_deg, argp_deg, nu_deg)``."""
        values = np.asarray(values, dtype=float).reshape(6)
        return cls(*(float(v) for v in values))

    def half_turned(self) -> "KeplerianElements":
        """The same orbit in the inertial frame turned half a revolution about its x axis,
        ``(x, y, z) -> (x, -y, -z)`` (:func:`half_turn_kepler`): ``i -> 180 - i``,
        ``raan -> 180 - raan``, ``argp -> argp + 180`` (mod 360); ``a``, ``e``, ``nu``
        unchanged. Its own inverse. A retrograde orbit becomes a prograde one, where the
        modified equinoctial elements are well conditioned."""
        return KeplerianElements.from_array(half_turn_kepler(self.as_array(), degrees=True))

    @property
    def perigee_altitude_km(self) -> float:
        """Altitude of the pericentre above the equatorial radius [km]."""
        from .constants import R_EARTH_KM

        return self.a_km * (1.0 - self.e) - R_EARTH_KM


def half_turn_kepler(kepler: np.ndarray, degrees: bool = False) -> np.ndarray:
    """Keplerian elements ``(..., 6)`` of the same orbits in the inertial frame turned half a
    revolution about its x axis, ``(x, y, z) -> (x, -y, -z)``.

    The turn maps the ascending node to the descending one, so ``i -> pi - i``,
    ``raan -> pi - raan`` and ``argp -> argp + pi`` (the angles wrapped into ``[0, 2 pi)``);
    ``a``, ``e`` and ``nu`` are unchanged. It is its own inverse. Being a proper rotation
    that keeps the polar axis (up to sign), it leaves the two-body and J2 accelerations and
    the local thrust frames (TNH, RTN) unchanged: a transfer and its half-turned copy are
    the same problem, with the same controls. ``degrees``: angles in degrees (else radians).
    """
    out = np.array(kepler, dtype=float, copy=True)
    half = 180.0 if degrees else math.pi
    out[..., 2] = half - out[..., 2]
    out[..., 3] = np.mod(half - out[..., 3], 2.0 * half)
    out[..., 4] = np.mod(out[..., 4] + half, 2.0 * half)
    return out


# ----------------------------------------------------------------------------------------
# Angles
# ----------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def wrap_angle(x: float) -> float:
    """Wraps an angle [rad] into ``[0, 2 pi)``."""
    y = x - TWO_PI * math.floor(x / TWO_PI)
    if y >= TWO_PI or y < 0.0:  # a tiny negative x rounds up to 2 pi (or, subnormal, stays < 0)
        y = 0.0
    return y


@njit(cache=True, error_model="numpy")
def angle_difference(x: float, y: float) -> float:
    """``x - y`` [rad] reduced to ``(-pi, pi]``: the shortest signed rotation from y to x."""
    d = wrap_angle(x - y)
    if d > math.pi:
        d -= TWO_PI
    return d


def angle_index(x: np.ndarray) -> np.ndarray:
    """The revolution index of the paper's eq. (12): ``floor(x / 2 pi)``.

    The paper stores, for every angle, whether it left ``[0, 2 pi)`` (index +1 above,
    -1 below, 0 inside) so that variations of angular states are taken between
    *unwrapped* values: ``dx = (x + 2 pi i_opt) - (x_nom + 2 pi i_nom)``. Our integrators
    never wrap, so ``x = wrap(x) + 2 pi angle_index(x)`` holds exactly and the variation is
    a plain difference; this function gives the index for callers that store wrapped angles.
    """
    return np.floor(np.asarray(x, dtype=float) / TWO_PI).astype(np.int64)


def unwrap_to_reference(x: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Adds the multiple of ``2 pi`` to ``x`` that brings it closest to ``reference``.

    This is eq. (12) in closed form: for angles that may have been wrapped differently on
    two trajectories, ``unwrap_to_reference(x, x_nom) - x_nom`` is the angular variation.
    """
    x = np.asarray(x, dtype=float)
    reference = np.asarray(reference, dtype=float)
    return reference + np.vectorize(angle_difference)(x, reference)


# ----------------------------------------------------------------------------------------
# Scalar kernels (numba): these are the single implementation of every conversion
# ----------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def kepler_to_mee_scalar(a, e, i, raan, argp, nu):
    """Keplerian -> modified equinoctial. ``L`` keeps the winding of ``raan + argp + nu``."""
    p = a * (1.0 - e * e)
    lon_peri = raan + argp
    t = math.tan(0.5 * i)
    return (
        p,
        e * math.cos(lon_peri),
        e * math.sin(lon_peri),
        t * math.cos(raan),
        t * math.sin(raan),
        lon_peri + nu,
    )


@njit(cache=True, error_model="numpy")
def mee_to_kepler_scalar(p, f, g, h, k, L):
    """Modified equinoctial -> Keplerian.

    ``raan`` and ``argp`` are returned in ``[0, 2 pi)``; ``nu = L - (raan + argp)`` keeps the
    winding of ``L``, so an unwrapped true longitude gives an unwrapped true anomaly.
    For ``e = 0`` the pericentre is put at the node (``argp = 0``); for ``i = 0`` the node
    is put on the x axis (``raan = 0``).
    """
    e2 = f * f + g * g
    e = math.sqrt(e2)
    a = p / (1.0 - e2)
    tan_half_i = math.sqrt(h * h + k * k)
    i = 2.0 * math.atan(tan_half_i)
    raan = wrap_angle(math.atan2(k, h)) if tan_half_i > 0.0 else 0.0
    lon_peri = math.atan2(g, f) if e > 0.0 else raan
    argp = wrap_angle(lon_peri - raan)
    # nu = L - lon_peri, measured from the same (wrapped) longitude of pericentre
    nu = L - (raan + argp)
    return a, e, i, raan, argp, nu


@njit(cache=True, error_model="numpy")
def mee_to_cartesian_scalar(p, f, g, h, k, L, mu):
    """Modified equinoctial -> inertial position and velocity (two 3-tuples)."""
    cL = math.cos(L)
    sL = math.sin(L)
    s2 = 1.0 + h * h + k * k
    alpha2 = h * h - k * k
    w = 1.0 + f * cL + g * sL
    r = p / w
    sq = math.sqrt(mu / p)
    rx = r / s2 * (cL + alpha2 * cL + 2.0 * h * k * sL)
    ry = r / s2 * (sL - alpha2 * sL + 2.0 * h * k * cL)
    rz = 2.0 * r / s2 * (h * sL - k * cL)
    vx = -sq / s2 * (sL + alpha2 * sL - 2.0 * h * k * cL + g - 2.0 * f * h * k + alpha2 * g)
    vy = -sq / s2 * (-cL + alpha2 * cL + 2.0 * h * k * sL - f + 2.0 * g * h * k + alpha2 * f)
    vz = 2.0 * sq / s2 * (h * cL + k * sL + f * h + g * k)
    return (rx, ry, rz), (vx, vy, vz)


@njit(cache=True, error_model="numpy")
def cartesian_to_kepler_scalar(rx, ry, rz, vx, vy, vz, mu):
    """Inertial position/velocity -> Keplerian elements, angles in ``[0, 2 pi)``.

    Uses the eccentricity and node vectors; for ``e = 0`` the pericentre is put at the node
    and for ``i = 0`` the node on the x axis, consistently with :func:`mee_to_kepler_scalar`.
    """
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    v2 = vx * vx + vy * vy + vz * vz
    hx = ry * vz - rz * vy
    hy = rz * vx - rx * vz
    hz = rx * vy - ry * vx
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    rv = rx * vx + ry * vy + rz * vz
    ex = ((v2 - mu / r) * rx - rv * vx) / mu
    ey = ((v2 - mu / r) * ry - rv * vy) / mu
    ez = ((v2 - mu / r) * rz - rv * vz) / mu
    e = math.sqrt(ex * ex + ey * ey + ez * ez)
    a = 1.0 / (2.0 / r - v2 / mu)
    # atan2, not acos(hz / hn): acos loses half the digits near i = 0 and i = pi
    i = math.atan2(math.sqrt(hx * hx + hy * hy), hz)
    # node vector n = z x h
    nx = -hy
    ny = hx
    nn = math.sqrt(nx * nx + ny * ny)
    if nn > 0.0:
        raan = wrap_angle(math.atan2(ny, nx))
        ux, uy = nx / nn, ny / nn  # unit vector towards the node
    else:
        raan = 0.0
        ux, uy = 1.0, 0.0
    # w = h_hat x u completes the in-plane basis (u, w)
    wx = (hy * 0.0 - hz * uy) / hn
    wy = (hz * ux - hx * 0.0) / hn
    wz = (hx * uy - hy * ux) / hn
    if e > 0.0:
        argp = wrap_angle(math.atan2(ex * wx + ey * wy + ez * wz, ex * ux + ey * uy))
    else:
        argp = 0.0
    # argument of latitude of the position, then nu = u - argp
    arg_lat = math.atan2(rx * wx + ry * wy + rz * wz, rx * ux + ry * uy)
    nu = wrap_angle(arg_lat - argp)
    return a, e, i, raan, argp, nu


@njit(cache=True, error_model="numpy")
def flight_path_angle_mee(p, f, g, L):
    """``(cos gamma, sin gamma)`` of the flight-path angle from modified equinoctial elements.

    From the RTN velocity components ``v_r = sqrt(mu/p) (f sin L - g cos L)`` and
    ``v_theta = sqrt(mu/p) (1 + f cos L + g sin L)``; ``mu`` cancels.
    """
    cL = math.cos(L)
    sL = math.sin(L)
    vr = f * sL - g * cL
    vt = 1.0 + f * cL + g * sL
    vn = math.sqrt(vr * vr + vt * vt)
    return vt / vn, vr / vn


@njit(cache=True, error_model="numpy")
def flight_path_angle_kepler(e, nu):
    """``(cos gamma, sin gamma)`` of the flight-path angle from ``e`` and the true anomaly."""
    c = 1.0 + e * math.cos(nu)
    s = e * math.sin(nu)
    n = math.sqrt(c * c + s * s)
    return c / n, s / n


@njit(cache=True, error_model="numpy")
def tnh_to_rtn_scalar(ut, un, uh, cos_gamma, sin_gamma):
    """TNH components -> RTN components (rotation about ``h`` through the flight-path angle).

    ``t = sin(gamma) r_hat + cos(gamma) theta_hat`` and ``n = h x t =
    sin(gamma) theta_hat - cos(gamma) r_hat``.
    """
    ur = sin_gamma * ut - cos_gamma * un
    uth = cos_gamma * ut + sin_gamma * un
    return ur, uth, uh


@njit(cache=True, error_model="numpy")
def rtn_to_tnh_scalar(ur, uth, uh, cos_gamma, sin_gamma):
    """RTN components -> TNH components (inverse of :func:`tnh_to_rtn_scalar`)."""
    ut = sin_gamma * ur + cos_gamma * uth
    un = -cos_gamma * ur + sin_gamma * uth
    return ut, un, uh


# ----------------------------------------------------------------------------------------
# Array kernels and the public, vectorised API
# ----------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _kepler_to_mee_rows(x):
    out = np.empty_like(x)
    for j in range(x.shape[0]):
        out[j, 0], out[j, 1], out[j, 2], out[j, 3], out[j, 4], out[j, 5] = kepler_to_mee_scalar(
            x[j, 0], x[j, 1], x[j, 2], x[j, 3], x[j, 4], x[j, 5]
        )
    return out


@njit(cache=True, error_model="numpy")
def _mee_to_kepler_rows(x):
    out = np.empty_like(x)
    for j in range(x.shape[0]):
        out[j, 0], out[j, 1], out[j, 2], out[j, 3], out[j, 4], out[j, 5] = mee_to_kepler_scalar(
            x[j, 0], x[j, 1], x[j, 2], x[j, 3], x[j, 4], x[j, 5]
        )
    return out


@njit(cache=True, error_model="numpy")
def _mee_to_cartesian_rows(x, mu):
    out = np.empty_like(x)
    for j in range(x.shape[0]):
        r, v = mee_to_cartesian_scalar(x[j, 0], x[j, 1], x[j, 2], x[j, 3], x[j, 4], x[j, 5], mu)
        out[j, 0], out[j, 1], out[j, 2] = r
        out[j, 3], out[j, 4], out[j, 5] = v
    return out


@njit(cache=True, error_model="numpy")
def _cartesian_to_kepler_rows(x, mu):
    out = np.empty_like(x)
    for j in range(x.shape[0]):
        out[j, 0], out[j, 1], out[j, 2], out[j, 3], out[j, 4], out[j, 5] = (
            cartesian_to_kepler_scalar(x[j, 0], x[j, 1], x[j, 2], x[j, 3], x[j, 4], x[j, 5], mu)
        )
    return out


@njit(cache=True, error_model="numpy")
def _frame_rows(u, state, state_is_mee, to_rtn):
    out = np.empty_like(u)
    for j in range(u.shape[0]):
        if state_is_mee:
            cg, sg = flight_path_angle_mee(state[j, 0], state[j, 1], state[j, 2], state[j, 5])
        else:
            cg, sg = flight_path_angle_kepler(state[j, 1], state[j, 5])
        if to_rtn:
            out[j, 0], out[j, 1], out[j, 2] = tnh_to_rtn_scalar(u[j, 0], u[j, 1], u[j, 2], cg, sg)
        else:
            out[j, 0], out[j, 1], out[j, 2] = rtn_to_tnh_scalar(u[j, 0], u[j, 1], u[j, 2], cg, sg)
    return out


def _rows(x: np.ndarray, width: int, name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[-1] != width:
        raise ValueError(f"{name} must have a last axis of length {width}, got shape {x.shape}")
    return np.ascontiguousarray(x.reshape(-1, width)), x.shape


def kepler_to_mee(kepler: np.ndarray) -> np.ndarray:
    """Keplerian ``(..., 6)`` [any length unit, rad] -> modified equinoctial ``(..., 6)``."""
    rows, shape = _rows(kepler, 6, "kepler")
    return _kepler_to_mee_rows(rows).reshape(shape)


def mee_to_kepler(mee: np.ndarray) -> np.ndarray:
    """Modified equinoctial ``(..., 6)`` -> Keplerian ``(..., 6)`` (``raan``, ``argp`` wrapped)."""
    rows, shape = _rows(mee, 6, "mee")
    return _mee_to_kepler_rows(rows).reshape(shape)


def mee_to_cartesian(mee: np.ndarray, mu: float = 1.0) -> np.ndarray:
    """Modified equinoctial ``(..., 6)`` -> ``(..., 6)`` = position then velocity."""
    rows, shape = _rows(mee, 6, "mee")
    return _mee_to_cartesian_rows(rows, float(mu)).reshape(shape)


def kepler_to_cartesian(kepler: np.ndarray, mu: float = 1.0) -> np.ndarray:
    """Keplerian ``(..., 6)`` -> ``(..., 6)`` = position then velocity."""
    return mee_to_cartesian(kepler_to_mee(kepler), mu)


def cartesian_to_kepler(rv: np.ndarray, mu: float = 1.0) -> np.ndarray:
    """Position and velocity ``(..., 6)`` -> Keplerian ``(..., 6)``, angles in ``[0, 2 pi)``."""
    rows, shape = _rows(rv, 6, "rv")
    return _cartesian_to_kepler_rows(rows, float(mu)).reshape(shape)


def cartesian_to_mee(rv: np.ndarray, mu: float = 1.0) -> np.ndarray:
    """Position and velocity ``(..., 6)`` -> modified equinoctial ``(..., 6)``."""
    return kepler_to_mee(cartesian_to_kepler(rv, mu))


def _convert_frame(u, state, elements: str, to_rtn: bool) -> np.ndarray:
    if elements not in ("mee", "kepler"):
        raise ValueError(f"elements must be 'mee' or 'kepler', got {elements!r}")
    u_rows, shape = _rows(u, 3, "u")
    s_rows, s_shape = _rows(state, 6, "state")
    if s_shape[:-1] != shape[:-1]:
        raise ValueError(f"u {shape} and state {s_shape} must share their leading shape")
    return _frame_rows(u_rows, s_rows, elements == "mee", to_rtn).reshape(shape)


def tnh_to_rtn(u_tnh: np.ndarray, state: np.ndarray, elements: str = "mee") -> np.ndarray:
    """Rotates vectors ``(..., 3)`` from the TNH to the RTN frame of the orbit ``state (..., 6)``."""
    return _convert_frame(u_tnh, state, elements, True)


def rtn_to_tnh(u_rtn: np.ndarray, state: np.ndarray, elements: str = "mee") -> np.ndarray:
    """Rotates vectors ``(..., 3)`` from the RTN to the TNH frame of the orbit ``state (..., 6)``."""
    return _convert_frame(u_rtn, state, elements, False)
