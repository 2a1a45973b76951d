"""An independent Cartesian reference propagator (two-body + J2 + thrust + mass flow).

Written from scratch for the tests: it imports nothing from ``orbit_env.dynamics`` or the
stage map, and uses no element set at all. Units are the adimensional ones of
:class:`orbit_env.ReferenceQuantities` (``mu = 1``):

* state ``y = (r, v, m)`` (7,), inertial Cartesian position and velocity, mass;
* gravity: ``-r / r^3`` plus the gradient of the J2 potential
  ``Phi_J2 = (J2 R^2 / 2 r^3) (3 z^2 / r^2 - 1)`` (``j2c = J2 R^2``, ``R = R_E / L_ref``):
  ``a_J2 = -(3/2) j2c / r^5 [x (1 - 5 z^2/r^2), y (1 - 5 z^2/r^2), z (3 - 5 z^2/r^2)]``;
* thrust: a force ``u`` (units of ``u_ref``) constant in the local TNH frame
  (``t = v/|v|``, ``h = r x v / |r x v|``, ``n = h x t``) or RTN frame
  (``r_hat = r/|r|``, ``h``, ``theta_hat = h x r_hat``), rebuilt from ``r, v`` at each
  evaluation, divided by the mass;
* ``dm/dt = -c |u|``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

RTOL = 1e-13
ATOL = 1e-15


def local_basis(r: np.ndarray, v: np.ndarray, frame: str) -> np.ndarray:
    """Rows are the unit vectors of the local frame (``t, n, h`` or ``r, theta, h``)."""
    hvec = np.cross(r, v)
    hhat = hvec / np.linalg.norm(hvec)
    if frame == "tnh":
        t = v / np.linalg.norm(v)
        return np.array([t, np.cross(hhat, t), hhat])
    if frame == "rtn":
        rhat = r / np.linalg.norm(r)
        return np.array([rhat, np.cross(hhat, rhat), hhat])
    raise ValueError(frame)


def j2_acceleration(r: np.ndarray, j2c: float) -> np.ndarray:
    """Cartesian J2 acceleration (``mu = 1``), ``j2c = J2 (R_E / L_ref)^2``."""
    x, y, z = r
    rn2 = x * x + y * y + z * z
    rn = np.sqrt(rn2)
    q = 5.0 * z * z / rn2
    return -1.5 * j2c / rn**5 * np.array([x * (1.0 - q), y * (1.0 - q), z * (3.0 - q)])


def j2_potential(r: np.ndarray, j2c: float) -> np.ndarray:
    """The J2 part of the potential energy per unit mass, ``(j2c / 2 r^3)(3 z^2/r^2 - 1)``.

    ``r`` may be ``(..., 3)``.
    """
    r = np.asarray(r, dtype=float)
    rn2 = np.sum(r * r, axis=-1)
    rn = np.sqrt(rn2)
    return 0.5 * j2c / rn**3 * (3.0 * r[..., 2] ** 2 / rn2 - 1.0)


def perturbing_acceleration(r, v, m, u, frame, j2c):
    """Everything but the two-body term: ``u / m`` in the local frame plus J2."""
    a = local_basis(r, v, frame).T @ (np.asarray(u, dtype=float) / m)
    if j2c != 0.0:
        a = a + j2_acceleration(r, j2c)
    return a


def cartesian_rhs(t, y, u, frame, j2c, c):
    r = y[0:3]
    v = y[3:6]
    m = y[6]
    rn = np.sqrt(r @ r)
    acc = -r / rn**3 + perturbing_acceleration(r, v, m, u, frame, j2c)
    out = np.empty(7)
    out[0:3] = v
    out[3:6] = acc
    out[6] = -c * np.sqrt(np.dot(u, u))
    return out


def propagate_cartesian(y0, controls, dt, frame="tnh", j2c=0.0, c=0.0, rtol=RTOL, atol=ATOL):
    """Piecewise-constant thrust, integrated stage by stage with DOP853.

    Args:
        y0: ``(r, v, m)`` (7,).
        controls: ``(N, 3)`` thrusts (units of ``u_ref``), one per stage, in ``frame``.
        dt: Stage duration (adimensional).

    Returns:
        ``(N+1, 7)`` Cartesian states at the stage boundaries.
    """
    controls = np.atleast_2d(np.asarray(controls, dtype=float))
    out = np.empty((controls.shape[0] + 1, 7))
    out[0] = y0
    for k, u in enumerate(controls):
        sol = solve_ivp(
            cartesian_rhs, (0.0, dt), out[k], method="DOP853", rtol=rtol, atol=atol,
            args=(u, frame, j2c, c),
        )
        assert sol.success, sol.message
        out[k + 1] = sol.y[:, -1]
    return out


def propagate_elements(x0, controls, dt, elements, frame="tnh", j2c=0.0, c=0.0, rtol=RTOL, atol=ATOL):
    """The same stage-by-stage DOP853 integration, of ``orbit_env.dynamics.state_derivative``.

    This is *not* the RK4 stage map: it isolates the equations from the discretisation.
    """
    from orbit_env.dynamics import state_derivative

    def f(t, x, u):
        return state_derivative(x, u, elements, frame, j2c, c)

    controls = np.atleast_2d(np.asarray(controls, dtype=float))
    out = np.empty((controls.shape[0] + 1, 7))
    out[0] = x0
    for k, u in enumerate(controls):
        sol = solve_ivp(f, (0.0, dt), out[k], method="DOP853", rtol=rtol, atol=atol, args=(u,))
        assert sol.success, sol.message
        out[k + 1] = sol.y[:, -1]
    return out


def energy(rv: np.ndarray, j2c: float = 0.0) -> np.ndarray:
    """Specific mechanical energy ``v^2/2 - 1/r + Phi_J2``, ``rv (..., 6)``."""
    rv = np.asarray(rv, dtype=float)
    r = rv[..., 0:3]
    v = rv[..., 3:6]
    e = 0.5 * np.sum(v * v, axis=-1) - 1.0 / np.sqrt(np.sum(r * r, axis=-1))
    if j2c != 0.0:
        e = e + j2_potential(r, j2c)
    return e


def angular_momentum(rv: np.ndarray) -> np.ndarray:
    """``r x v``, ``rv (..., 6)`` -> ``(..., 3)``."""
    rv = np.asarray(rv, dtype=float)
    return np.cross(rv[..., 0:3], rv[..., 3:6])


def kepler_to_rv(a, e, i, raan, argp, nu, mu=1.0):
    """Keplerian elements -> ``(r, v)`` (6,) via the perifocal frame (independent of orbit_env).

    ``r = R3(-raan) R1(-i) R3(-argp) r_pf`` with ``r_pf = p / (1 + e cos nu) (cos nu, sin nu, 0)``
    and ``v_pf = sqrt(mu / p) (-sin nu, e + cos nu, 0)``.
    """
    p = a * (1.0 - e * e)
    r_pf = p / (1.0 + e * np.cos(nu)) * np.array([np.cos(nu), np.sin(nu), 0.0])
    v_pf = np.sqrt(mu / p) * np.array([-np.sin(nu), e + np.cos(nu), 0.0])

    def r3(x):
        c, s = np.cos(x), np.sin(x)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def r1(x):
        c, s = np.cos(x), np.sin(x)
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])

    rot = r3(raan) @ r1(i) @ r3(argp)
    return np.concatenate([rot @ r_pf, rot @ v_pf])


# ------------------------------------------------------------------------------ the shadow
def sunlit_reference(r: np.ndarray, sun: np.ndarray, model: str, w: float, r_earth: float,
                     r_sun: float) -> float:
    """The sunlit fraction at position ``r`` with the Sun at ``sun`` (same units), written from
    Montenbruck & Gill sec. 3.4.2 without orbit_env: ``model`` ``"cylindrical"`` or
    ``"conical"``, ``w`` the smoothing half-width [rad] (0: exact)."""
    rn = np.linalg.norm(r)
    b = np.arcsin(r_earth / rn)
    if model == "cylindrical":
        e = sun / np.linalg.norm(sun)
        c = np.arccos(np.clip(-(r @ e) / rn, -1.0, 1.0))
        if w == 0.0:
            return float(c >= b)
        return float(0.5 + 0.5 * np.tanh((c - b) / w))
    d = sun - r
    dn = np.linalg.norm(d)
    a = np.arcsin(r_sun / dn)
    c = np.arccos(np.clip(-(r @ d) / (rn * dn), -1.0, 1.0))
    if w > 0.0:
        wz = w / a
        z = (c - b) / a

        def lc(x):
            return np.logaddexp(x, -x) - np.log(2.0)

        c = b + a * 0.5 * wz * (lc((z + 1.0) / wz) - lc((z - 1.0) / wz))
    if c >= a + b:
        return 1.0
    if c <= b - a:
        return 0.0
    # The lens where the discs overlap, by the law of cosines in the triangle of the two centres
    # and a crossing point of the rims (half-angles alpha at the Sun's centre, beta at the Earth's),
    # each angle from a half-angle formula that stays accurate for slivers.
    s = 0.5 * (a + b + c)
    alpha = 2.0 * np.arctan2(np.sqrt(max((s - a) * (s - c), 0.0)), np.sqrt(max(s * (s - b), 0.0)))
    beta = 2.0 * np.arctan2(np.sqrt(max((s - b) * (s - c), 0.0)), np.sqrt(max(s * (s - a), 0.0)))

    def seg(t):  # t - sin t cos t, by its series for small t
        return t - 0.5 * np.sin(2 * t) if t > 0.1 else sum(
            (-1) ** n * 2 ** (2 * n + 2) * t ** (2 * n + 3) / math.factorial(2 * n + 3) for n in range(8))

    if alpha <= 0.5 * np.pi:
        return float(1.0 - (a * a * seg(alpha) + b * b * seg(beta)) / (np.pi * a * a))
    return float(max(a * a * seg(np.pi - alpha) - b * b * seg(beta), 0.0) / (np.pi * a * a))


def propagate_cartesian_lit(y0, controls, dt, suns, model, w, r_earth, r_sun, frame="tnh", j2c=0.0, c=0.0,
                            rtol=RTOL, atol=ATOL):
    """:func:`propagate_cartesian` with the thrust scaled by :func:`sunlit_reference`, the Sun at
    ``suns[k]`` during stage ``k``."""
    controls = np.atleast_2d(np.asarray(controls, dtype=float))
    out = np.empty((controls.shape[0] + 1, 7))
    out[0] = y0

    def f(t, y, u, sun):
        nu = sunlit_reference(y[:3], sun, model, w, r_earth, r_sun)
        return cartesian_rhs(t, y, nu * u, frame, j2c, c)

    for k, u in enumerate(controls):
        sol = solve_ivp(f, (0.0, dt), out[k], method="DOP853", rtol=rtol, atol=atol, args=(u, suns[k]))
        assert sol.success, sol.message
        out[k + 1] = sol.y[:, -1]
    return out
