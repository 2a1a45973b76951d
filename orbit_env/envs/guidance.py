"""The guidance observation: the standard 16 entries plus what a feedback law needs.

A feedback law that flies a fixed-time transfer on its own needs things the standard
observation leaves for the policy to infer, at a precision an MLP does not reach:

* **control sensitivities**: how each slow element and the true longitude respond to thrust
  in each TNH direction *now* (the Gauss matrix, scaled to "change over the whole time of
  flight at full thrust"), so the optimal thrust, ``u = B(x)^T lambda`` for a quadratic
  cost with a slowly varying multiplier ``lambda``, is a product the policy can form;
* **errors per time to go**: the error left divided by the time left, which is what the
  required control scales with and stays visible at the end, when the errors are small;
* **predicted phase error**: where the spacecraft's mean longitude will be at the final
  time if the semi-major axis goes linearly to its target (Keplerian mean motion plus the
  J2 secular rates), against the target's mean longitude. The true-longitude target is met
  by shaping the semi-major-axis profile, decades of radians before the end; the current
  phase difference alone says nothing about it;
* **predicted final errors and an analytic law** (below).

Without rendezvous (``rendezvous=False``) the phase is free: entries 39-42 hold a zero
phase error and the law has no phase term.

Layout of the extra entries (after the 16 standard ones, see ``OrbitRaisingEnv``):

| index  | observation |
|--------|-------------|
| 16-33  | ``B~[j, d]``, ``j`` in ``(a, f, g, h, k, L)``, ``d`` in ``(t, n, h)``, row-major: the rate of element ``j`` per unit action component ``d``, at the stage's predicted midpoint, times ``u_max / m`` and the time of flight; ``a`` scaled as observation 7 (``10 / a_target``), ``f, g, h, k`` by 10, ``L`` in rad |
| 34-38  | observations 7-11 divided by ``tau + 1 / n_stages`` (``tau`` = observation 15), clipped to ``+-30`` |
| 39, 40 | ``sin``, ``cos`` of the predicted phase error ``dphi`` (target minus predicted mean longitude at the final time) |
| 41     | ``dphi / pi`` in ``(-1, 1]`` |
| 42     | ``dphi / (pi (tau + 1 / n_stages))``, clipped to ``+-30`` |
| 43-47  | predicted final errors of ``a, f, g, h, k`` (scaled as observations 7-11) if no thrust changed the elements but the J2 secular drift of the node and the pericentre acted over the time to go; for ``a`` the error of the mean semi-major axis (J2 short-period term removed) |
| 48-53  | linear-guidance multipliers ``lambda^`` of ``a, f, g, h, k, L`` (see below); ``L``'s is 0 |

The linear-guidance multipliers are the minimum-energy solution of the transfer linearised
about a linear semi-major-axis profile, with the Gramian of the slow elements replaced by
its orbit-averaged diagonal (the sensitivity rows of ``a, f, g, h, k`` are nearly
orthogonal over a revolution for near-circular orbits): ``lambda^_j = dx_j / (tau
<|B~_j|^2>)`` with ``dx_j`` the predicted final error (43-47) and ``<.>`` the average over
the true longitude. The phase adds to ``a``'s multiplier the minimum-energy correction of
a tangential-thrust double integrator, ``du_t = 6 dphi / (b n' T^2)`` (``b = da/dt`` per
unit action, ``n' = dn/da``, ``T`` the time to go, at least one orbital period here and
two stages for the slow elements). ``B~^T lambda^`` is thus an analytic feedback law; a
policy can learn the correction that makes it optimal. Each multiplier is clipped so that
its own thrust stays within ``u_max``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..dynamics import ELEMENTS_MEE, FRAME_TNH, rhs_mee
from ..elements import angle_difference, kepler_to_mee_scalar

SENSITIVITY = 16  # first index of the 6 x 3 sensitivity block
RATE_ERRORS = 34  # first of the 5 errors per time to go
PHASE = 39  # sin, cos, dphi / pi, dphi / (pi tau)
PREDICTED_ERRORS = 43  # 5 predicted final errors under the free J2 drift
MULTIPLIERS = 48  # 6 linear-guidance multipliers
GUIDANCE_SIZE = 54
N_AVERAGE = 12  # true-longitude samples of the orbit averages
LAW_BOUND = 1.0  # largest thrust of one multiplier's term [u_max]
CLIP = 30.0
ERR_SCALE = 10.0


@njit(cache=True, error_model="numpy")
def mean_longitude(f, g, L):
    """Mean longitude ``raan + argp + M`` [rad] of an ellipse with MEE ``f, g`` at true longitude ``L``."""
    e = math.sqrt(f * f + g * g)
    lon_peri = math.atan2(g, f)
    nu = L - lon_peri
    ecc_anomaly = 2.0 * math.atan2(math.sqrt(1.0 - e) * math.sin(0.5 * nu), math.sqrt(1.0 + e) * math.cos(0.5 * nu))
    return lon_peri + ecc_anomaly - e * math.sin(ecc_anomaly)


@njit(cache=True, error_model="numpy")
def mean_motion_integral(a0, a1, duration):
    """``int n dt`` (``mu = 1``) over ``duration`` while ``a`` goes linearly from ``a0`` to ``a1``."""
    if abs(a1 - a0) < 1e-12 * a0:
        return duration * a0 ** -1.5
    return duration * 2.0 * (a0 ** -0.5 - a1 ** -0.5) / (a1 - a0)


@njit(cache=True, error_model="numpy")
def secular_rates(a, e2, ci, j2c):
    """J2 secular rates of ``raan``, ``argp`` and ``M`` relative to the mean motion."""
    zeta = j2c / (a * (1.0 - e2)) ** 2
    d_raan = -1.5 * zeta * ci
    d_argp = 0.75 * zeta * (5.0 * ci * ci - 1.0)
    d_mean = 0.75 * zeta * math.sqrt(1.0 - e2) * (3.0 * ci * ci - 1.0)
    return d_raan, d_argp, d_mean


@njit(cache=True, error_model="numpy")
def short_period_a(a, hk2, arg_latitude, j2c):
    """First-order J2 short-period part of the osculating semi-major axis (near-circular).

    ``a_osc - a_mean = 1.5 J2 (R_E^2 / a) sin^2(i) cos(2 u)`` (Kozai 1959, ``e -> 0``), with
    ``sin^2 i = 4 (h^2 + k^2) / (1 + h^2 + k^2)^2`` and ``j2c = J2 (R_E / L_ref)^2``.
    """
    sin2_i = 4.0 * hk2 / (1.0 + hk2) ** 2
    return 1.5 * j2c / a * sin2_i * math.cos(2.0 * arg_latitude)


@njit(cache=True, error_model="numpy")
def cos_inclination(h, k):
    hk2 = h * h + k * k
    return (1.0 - hk2) / (1.0 + hk2)


@njit(cache=True, error_model="numpy")
def predicted_phase_error(p, f, g, h, k, L, target, a_target, time_to_go, j2c):
    """Target minus predicted mean longitude at the final time [rad], in ``(-pi, pi]``."""
    e2 = f * f + g * g
    a = p / (1.0 - e2)
    drift = mean_motion_integral(a, a_target, time_to_go)
    # J2 secular rates evaluated on the mid-transfer orbit (the feedback corrects the rest).
    d_raan, d_argp, d_mean = secular_rates(0.5 * (a + a_target), e2, cos_inclination(h, k), j2c)
    predicted = mean_longitude(f, g, L) + drift * (1.0 + d_raan + d_argp + d_mean)
    tf, tg, tL = target[1], target[2], target[5]
    return angle_difference(mean_longitude(tf, tg, tL), predicted)


@njit(cache=True, error_model="numpy")
def sensitivities(p, f, g, h, k, L, m, umax, j2c, out):
    """``d(a, f, g, h, k, L)/dt`` per unit TNH thrust ``umax``, rows of ``out (6, 3)`` (adimensional)."""
    x = np.empty(7)
    x[0], x[1], x[2], x[3], x[4], x[5], x[6] = p, f, g, h, k, L, m
    u = np.zeros(3)
    base = np.empty(7)
    pert = np.empty(7)
    rhs_mee(x, u, FRAME_TNH, j2c, 0.0, base)
    one_minus_e2 = 1.0 - f * f - g * g
    for d in range(3):
        u[:] = 0.0
        u[d] = umax
        rhs_mee(x, u, FRAME_TNH, j2c, 0.0, pert)
        dp = pert[0] - base[0]
        df = pert[1] - base[1]
        dg = pert[2] - base[2]
        # a = p / (1 - f^2 - g^2): chain rule (the rates are exactly affine in the thrust).
        out[0, d] = dp / one_minus_e2 + 2.0 * p * (f * df + g * dg) / one_minus_e2 ** 2
        out[1, d] = df
        out[2, d] = dg
        out[3, d] = pert[3] - base[3]
        out[4, d] = pert[4] - base[4]
        out[5, d] = pert[5] - base[5]


@njit(cache=True, error_model="numpy")
def observe_guidance_extra(x, elements, a_target, target, umax, j2c, dt, n_stages, step, rendezvous, obs):
    """Writes entries ``16..42`` of the guidance observation into ``obs`` (see the module docstring).

    ``obs[:16]`` must hold the standard entries already; ``target`` is the target MEE.
    Without ``rendezvous`` the phase is free: the phase error (39-42) is 0 (its cosine 1)
    and the linear-guidance law has no phase term.
    """
    if elements == ELEMENTS_MEE:
        p, f, g, h, k, L = x[0], x[1], x[2], x[3], x[4], x[5]
    else:
        p, f, g, h, k, L = kepler_to_mee_scalar(x[0], x[1], x[2], x[3], x[4], x[5])
    m = x[6]
    tof = n_stages * dt
    tau_eff = (n_stages - step) / n_stages + 1.0 / n_stages
    # Sensitivities at the stage midpoint: the true longitude advances ~ half a stage.
    w = 1.0 + f * math.cos(L) + g * math.sin(L)
    L_mid = L + 0.5 * dt * w * w / (p * math.sqrt(p))
    sens = np.empty((6, 3))
    sensitivities(p, f, g, h, k, L_mid, m, umax, j2c, sens)
    for d in range(3):
        sens[0, d] *= ERR_SCALE / a_target
        for j in range(1, 5):
            sens[j, d] *= ERR_SCALE
    for j in range(6):
        for d in range(3):
            obs[SENSITIVITY + 3 * j + d] = sens[j, d] * tof
    for j in range(5):
        obs[RATE_ERRORS + j] = min(max(obs[7 + j] / tau_eff, -CLIP), CLIP)
    time_to_go = (n_stages - step) * dt
    dphi = predicted_phase_error(p, f, g, h, k, L, target, a_target, time_to_go, j2c) if rendezvous else 0.0
    obs[PHASE] = math.sin(dphi)
    obs[PHASE + 1] = math.cos(dphi)
    obs[PHASE + 2] = dphi / math.pi
    obs[PHASE + 3] = min(max(dphi / (math.pi * tau_eff), -CLIP), CLIP)
    # Predicted final errors under the free J2 drift of the node and the pericentre.
    e2 = f * f + g * g
    a = p / (1.0 - e2)
    ci = cos_inclination(h, k)
    d_raan, d_argp, _ = secular_rates(0.5 * (a + a_target), e2, ci, j2c)
    turns = mean_motion_integral(a, a_target, time_to_go)
    raan_f = math.atan2(k, h) + d_raan * turns
    peri_f = math.atan2(g, f) + (d_raan + d_argp) * turns
    e = math.sqrt(e2)
    tan_half_i = math.sqrt(h * h + k * k)
    pred = obs[PREDICTED_ERRORS:PREDICTED_ERRORS + 5]
    # a: the error of the mean semi-major axis (first-order J2 short-period term removed
    # from both ends; its ~10 km twice-per-revolution swing would otherwise set the gain).
    tgt_hk2 = target[3] * target[3] + target[4] * target[4]
    a_mean = a - short_period_a(a, h * h + k * k, L - math.atan2(k, h), j2c)
    tgt_a_mean = a_target - short_period_a(a_target, tgt_hk2, target[5] - math.atan2(target[4], target[3]), j2c)
    pred[0] = ERR_SCALE * (tgt_a_mean - a_mean) / a_target
    pred[1] = ERR_SCALE * (target[1] - e * math.cos(peri_f))
    pred[2] = ERR_SCALE * (target[2] - e * math.sin(peri_f))
    pred[3] = ERR_SCALE * (target[3] - tan_half_i * math.cos(raan_f))
    pred[4] = ERR_SCALE * (target[4] - tan_half_i * math.sin(raan_f))
    # Linear-guidance multipliers (module docstring): orbit-averaged squared sensitivities.
    avg = np.zeros(5)
    for q in range(N_AVERAGE):
        sensitivities(p, f, g, h, k, L + 2.0 * math.pi * q / N_AVERAGE, m, umax, j2c, sens)
        for j in range(5):
            scale = ERR_SCALE / a_target if j == 0 else ERR_SCALE
            for d in range(3):
                avg[j] += (sens[j, d] * scale * tof) ** 2 / N_AVERAGE
    # Time to go of the law: at least two stages for the slow elements, at least one
    # revolution for the phase (whose double-integrator gain grows as 1 / T^2).
    T = max(time_to_go, 2.0 * dt)
    lam = obs[MULTIPLIERS:MULTIPLIERS + 6]
    for j in range(5):
        lam[j] = pred[j] / (T / tof * avg[j])
    T = max(time_to_go, 2.0 * math.pi * a ** 1.5)
    # Phase: tangential double-integrator correction, converted to a's multiplier.
    a_mid = 0.5 * (a + a_target)
    b = 2.0 * a_mid ** 1.5 * umax / m
    n_prime = -1.5 * a_mid ** -2.5
    du_t = 6.0 * dphi / (b * n_prime * T * T)
    lam[0] += du_t / math.sqrt(avg[0])
    lam[5] = 0.0
    for j in range(5):
        bound = LAW_BOUND / math.sqrt(avg[j])
        lam[j] = min(max(lam[j], -bound), bound)
