"""The terminal score: errors that are defined and continuous at every target orbit.

The Keplerian angles are undefined where the orbit is circular (``argp`` and ``nu``: only
their sum, the argument of latitude ``u = argp + nu``, is) or equatorial (``raan``: only the
longitude of pericentre ``raan + argp`` and the true longitude ``raan + argp + nu`` are).
Comparing them there scores an arbitrary number: a transfer that lands on a circular target
to a metre can "miss" its ``argp`` by 180 deg. The score compares, for each tolerance of
:data:`orbit_env.envs.DEFAULT_SUCCESS_TOLERANCE`, a quantity that is defined everywhere:

| score | tolerance key | quantity (``|.|`` of the wrapped difference, achieved minus target) |
|---|---|---|
| ``a_km`` | ``a_km`` | ``|a - a_t|`` |
| ``e`` | ``e`` | ``|e - e_t|`` |
| ``i_deg`` | ``i_deg`` | ``|i - i_t|`` |
| ``node_deg`` | ``raan_deg`` | ``w_i |d raan|`` |
| ``periapsis_deg`` | ``argp_deg`` | ``w_e (w_i |d argp| + (1 - w_i) |d varpi|)`` |
| ``phase_deg`` | ``nu_deg`` | ``w_e |d nu| + (1 - w_e) (w_i |d u| + (1 - w_i) |d l|)`` |

with ``varpi = raan + s argp`` the longitude of pericentre, ``u = argp + nu`` the argument
of latitude, ``l = raan + s (argp + nu)`` the true longitude (``s = +1`` for a prograde
target, ``-1`` for a retrograde one: the angles that stay defined at ``i = 180 deg``), and
the weights

* ``w_e = clip(min(e, e_t) / E_DEFINED, 0, 1)``: 1 where both orbits have a pericentre
  (``e >= E_DEFINED``), falling to 0 at a circular orbit;
* ``w_i = clip(min(sin i, sin i_t) / sin(I_DEFINED_DEG), 0, 1)``: 1 where both orbits are
  at least ``I_DEFINED_DEG`` from the equator (either way), falling to 0 at an equatorial one.

Each weight multiplies an angle only where that angle is defined (a weight is 0 wherever
one of its angles is not), so every score is a continuous function of the achieved and the
target elements. Where both weights are 1 the scores *are* the Keplerian ``|error|``:
with the default tolerances every target with ``e_t >= E_DEFINED + tol_e`` and an
inclination at least ``I_DEFINED_DEG + tol_i`` from the equator is judged exactly as by
the Keplerian elements (an orbit within ``tol_e`` and ``tol_i`` of it has weights 1; one
outside fails on ``e`` or ``i`` either way). The paper preset (``e_t >= 0.01``, ``i_t`` in
81.5-98.5 deg) lies wholly in that region.
"""

from __future__ import annotations

import math

import numpy as np

from .propagate import terminal_error, wrap_deg

#: Eccentricity below which the pericentre angle is faded out of the score.
E_DEFINED = 0.005
#: Distance from the equator [deg] below which the node is faded out of the score.
I_DEFINED_DEG = 5.0
#: Names/units of the score errors, in the order of the Keplerian elements they replace.
SCORE_NAMES = ("a_km", "e", "i_deg", "node_deg", "periapsis_deg", "phase_deg")


def _wrapped_abs(x: np.ndarray) -> np.ndarray:
    """``|x|`` of an angle difference [deg] wrapped as :func:`orbit_env.propagate.terminal_error` wraps."""
    return np.abs(wrap_deg(x))


def angle_weights(elements_phys: np.ndarray, target_phys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The weights ``(w_e, w_i)`` (shape ``elements[..., 0]``) of the module docstring."""
    el = np.asarray(elements_phys, dtype=float)
    tg = np.broadcast_to(np.asarray(target_phys, dtype=float), el.shape)
    w_e = np.clip(np.minimum(el[..., 1], tg[..., 1]) / E_DEFINED, 0.0, 1.0)
    sin_i = np.minimum(np.sin(np.radians(el[..., 2])), np.sin(np.radians(tg[..., 2])))
    w_i = np.clip(sin_i / math.sin(math.radians(I_DEFINED_DEG)), 0.0, 1.0)
    return w_e, w_i


def score_error(elements_phys: np.ndarray, target_phys: np.ndarray,
                kepler_error: np.ndarray | None = None) -> np.ndarray:
    """The score errors ``(..., 6)`` (:data:`SCORE_NAMES`, all ``>= 0``) of the achieved
    osculating elements against the target.

    Args:
        elements_phys: Achieved ``(a_km, e, i_deg, raan_deg, argp_deg, nu_deg)`` ``(..., 6)``.
        target_phys: Target elements, same layout, broadcastable.
        kepler_error: ``terminal_error(elements_phys, target_phys)`` if the caller has it.
    """
    el = np.asarray(elements_phys, dtype=float)
    tg = np.broadcast_to(np.asarray(target_phys, dtype=float), el.shape)
    w_e, w_i = angle_weights(el, tg)
    s = np.where(np.cos(np.radians(tg[..., 2])) >= 0.0, 1.0, -1.0)
    # the Keplerian error itself, so that with both weights 1 the scores are its |.| bit for bit
    d = terminal_error(el, tg) if kepler_error is None else np.asarray(kepler_error, dtype=float)
    d_raan, d_argp, d_nu = d[..., 3], d[..., 4], d[..., 5]
    out = np.empty(el.shape)
    out[..., :3] = np.abs(d[..., :3])
    out[..., 3] = w_i * _wrapped_abs(d_raan)
    out[..., 4] = w_e * (w_i * _wrapped_abs(d_argp) + (1.0 - w_i) * _wrapped_abs(d_raan + s * d_argp))
    polar_phase = w_i * _wrapped_abs(d_argp + d_nu) + (1.0 - w_i) * _wrapped_abs(d_raan + s * (d_argp + d_nu))
    out[..., 5] = w_e * _wrapped_abs(d_nu) + (1.0 - w_e) * polar_phase
    return out
