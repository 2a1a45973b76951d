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
  time if the mean semi-major axis goes linearly to its target (Keplerian mean motion plus
  the J2 secular rates), against the target's mean longitude. The true-longitude target is met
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
| 43-47  | predicted final errors of the mean ``a, f, g, h, k`` (scaled as observations 7-11; first-order J2 short-period terms of ``a, f, g`` removed, at the final true longitude: the target's with rendezvous, else the predicted one) if no thrust changed the elements but the J2 secular drift of the node and the pericentre acted over the time to go |
| 48-53  | linear-guidance multipliers ``lambda^`` of ``a, f, g, h, k, L`` (see below); ``L``'s is 0 |

The linear-guidance multipliers ``lambda^`` are the minimum-energy solution of the
transfer linearised about the current orbit, in mean elements (the first-order J2
short-period terms of ``a`` and of the eccentricity vector removed from both ends: their
10 km and 1e-3 twice- and once-per-revolution swings would otherwise set the law's gains at
the end). For the slow elements ``lambda^ = (W + R)^-1 dx``: ``dx`` the predicted final
errors (43-47), ``W = int B~ B~^T dt / tof`` the Gramian over the time to go on the current
orbit (whole revolutions with the orbit average plus the partial arc flown first;
:func:`guidance_gramian`), and ``R`` the orbit-averaged diagonal over ``SOFT_STAGES`` stages,
which bounds the gains in the last stages, where a short arc cannot move every element.
The phase adds to ``a``'s multiplier the minimum-energy correction of a tangential-thrust
double integrator, ``du_t = 6 dphi / (b n' T^2)`` (``b = da/dt`` per unit action, ``n' =
dn/da``), planned to end ``PHASE_MARGIN_REVS`` revolutions before the final time (and over
at least ``PHASE_FLOOR_REVS``), which leaves the last revolution to ``a``. ``B~^T lambda^``
is thus an analytic feedback law; a policy can learn the correction that makes it optimal.
Each multiplier is clipped so that its own thrust stays within ``LAW_BOUND u_max``.

In the Earth's shadow (``Scenario.shadow``) the law plans for the thrust the shadow leaves:
the Gramian weighs each point of the orbit by the squared sunlit fraction (the stage's Sun
held over the time to go) and the phase term by its orbit mean, so the minimum-energy thrust
is ``nu B~^T lambda^``; ``nu`` now is entry 54 of ``observation="guidance-light"``.

Measured (``training/RESULTS.md``): on held-out scenarios of ``ScenarioSampler()`` the law
alone flies most transfers within the default tolerances, at a cost within about 1 % of
the DDP optimum.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..dynamics import ELEMENTS_MEE, FRAME_TNH, rhs_mee
from ..shadow import position_mee, sunlit_fraction
from ..elements import angle_difference, kepler_to_mee_scalar

SENSITIVITY = 16  # first index of the 6 x 3 sensitivity block
RATE_ERRORS = 34  # first of the 5 errors per time to go
PHASE = 39  # sin, cos, dphi / pi, dphi / (pi tau)
PREDICTED_ERRORS = 43  # 5 predicted final errors under the free J2 drift
MULTIPLIERS = 48  # 6 linear-guidance multipliers
GUIDANCE_SIZE = 54
N_AVERAGE = 12  # mean-longitude samples of the orbit averages
N_PARTIAL = 12  # mean-longitude samples of the partial revolution
SOFT_STAGES = 0.25  # stages of orbit-averaged authority regularising the Gramian
PHASE_FLOOR_REVS = 2.0  # least time to go of the phase correction [revolutions]
PHASE_MARGIN_REVS = 1.0  # the phase correction plans to end this long before the final time
LAW_BOUND = 3.0  # largest thrust of one multiplier's term [u_max]
MIN_MEAN_SUNLIT_SQUARED = 0.1  # floor of the orbit's mean nu^2 that scales the phase term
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
def true_longitude(f, g, lon):
    """True longitude [rad] at mean longitude ``lon`` of an ellipse with MEE ``f, g`` (Kepler's equation)."""
    e = math.sqrt(f * f + g * g)
    lon_peri = math.atan2(g, f)
    M = lon - lon_peri
    E = M + e * math.sin(M)
    for _ in range(6):  # Newton; e < 0.95 in every episode
        E -= (E - e * math.sin(E) - M) / (1.0 - e * math.cos(E))
    return lon_peri + 2.0 * math.atan2(math.sqrt(1.0 + e) * math.sin(0.5 * E), math.sqrt(1.0 - e) * math.cos(0.5 * E))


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
def short_period_a(a, e, cos_nu, sin2_i, arg_latitude, j2c):
    """First-order J2 short-period part of the osculating semi-major axis.

    ``a_osc - a_mean = (J2 R_E^2 / a) [((a/r)^3 - (1 - e^2)^(-3/2)) (1 - 3/2 sin^2 i)
    + 3/2 sin^2 i (a/r)^3 cos 2u]`` (Kozai 1959), with ``r = a (1 - e^2) / (1 + e cos nu)``,
    ``u`` the argument of latitude and ``j2c = J2 (R_E / L_ref)^2``.
    """
    one_minus_e2 = 1.0 - e * e
    a_over_r3 = ((1.0 + e * cos_nu) / one_minus_e2) ** 3
    return j2c / a * ((a_over_r3 - one_minus_e2 ** -1.5) * (1.0 - 1.5 * sin2_i)
                      + 1.5 * sin2_i * a_over_r3 * math.cos(2.0 * arg_latitude))


@njit(cache=True, error_model="numpy")
def short_period_fg(a, h, k, arg_latitude, j2c):
    """First-order J2 short-period part ``(df, dg)`` of the osculating MEE ``f, g`` (``e -> 0``).

    In the node frame, ``q1 = e cos(argp)``, ``q2 = e sin(argp)`` oscillate by
    ``q1 - q1_mean = K [(1 - 5/4 sin^2 i) cos u + 7/12 sin^2 i cos 3u]`` and
    ``q2 - q2_mean = K [(1 - 7/4 sin^2 i) sin u + 7/12 sin^2 i sin 3u]``, ``K = 3/2 J2
    (R_E / a)^2`` (the Gauss equations of a circular orbit under J2, integrated over the
    argument of latitude ``u``); ``f + i g = (q1 + i q2) exp(i raan)``. Terms of order
    ``e J2`` are neglected (checked against a coast in the tests).
    """
    sin2_i = sin2_inclination(h, k)
    K = 1.5 * j2c / (a * a)
    u = arg_latitude
    q1 = K * ((1.0 - 1.25 * sin2_i) * math.cos(u) + 7.0 / 12.0 * sin2_i * math.cos(3.0 * u))
    q2 = K * ((1.0 - 1.75 * sin2_i) * math.sin(u) + 7.0 / 12.0 * sin2_i * math.sin(3.0 * u))
    raan = math.atan2(k, h)
    c, s = math.cos(raan), math.sin(raan)
    return q1 * c - q2 * s, q1 * s + q2 * c


@njit(cache=True, error_model="numpy")
def mean_a_fg(p, f, g, h, k, L, j2c):
    """Mean ``(a, f, g)``: the osculating ones less their first-order J2 short-period parts."""
    e2 = f * f + g * g
    a = p / (1.0 - e2)
    sin2_i = sin2_inclination(h, k)
    e = math.sqrt(e2)
    cos_nu = math.cos(L - math.atan2(g, f)) if e > 0.0 else 1.0
    u = L - math.atan2(k, h)
    df, dg = short_period_fg(a, h, k, u, j2c)
    return a - short_period_a(a, e, cos_nu, sin2_i, u, j2c), f - df, g - dg


@njit(cache=True, error_model="numpy")
def cos_inclination(h, k):
    hk2 = h * h + k * k
    return (1.0 - hk2) / (1.0 + hk2)


@njit(cache=True, error_model="numpy")
def sin2_inclination(h, k):
    hk2 = h * h + k * k
    return 4.0 * hk2 / (1.0 + hk2) ** 2


@njit(cache=True, error_model="numpy")
def predicted_mean_longitude(a_mean, a_target_mean, e2, ci, f, g, L, time_to_go, j2c):
    """Mean longitude [rad] at the final time if the mean ``a`` goes linearly to its target.

    Keplerian mean motion of the mean semi-major axis plus the J2 secular rates of the
    node, the pericentre and the mean anomaly, evaluated on the mid-transfer orbit (the
    feedback corrects the rest).
    """
    drift = mean_motion_integral(a_mean, a_target_mean, time_to_go)
    d_raan, d_argp, d_mean = secular_rates(0.5 * (a_mean + a_target_mean), e2, ci, j2c)
    return mean_longitude(f, g, L) + drift * (1.0 + d_raan + d_argp + d_mean)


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
def observe_guidance_extra(x, elements, a_target, target, umax, j2c, dt, n_stages, step, rendezvous, light, obs):
    """Writes entries ``16..53`` of the guidance observation into ``obs`` (see the module docstring).

    ``light``: the stage's light row (:mod:`orbit_env.shadow`; code 0 without a shadow).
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
    _scaled_sensitivities(p, f, g, h, k, L_mid, m, umax, j2c, a_target, tof, sens)
    for j in range(6):
        for d in range(3):
            obs[SENSITIVITY + 3 * j + d] = sens[j, d]
    for j in range(5):
        obs[RATE_ERRORS + j] = min(max(obs[7 + j] / tau_eff, -CLIP), CLIP)
    time_to_go = (n_stages - step) * dt
    e2 = f * f + g * g
    ci = cos_inclination(h, k)
    # Mean elements (first-order J2 short-period terms removed from both ends: the ~10 km
    # twice-per-revolution swing of a and the ~1e-3 swing of the eccentricity vector would
    # otherwise set the law's gains at the end). The target's short-period terms are those
    # at the final true longitude: the target's with rendezvous, else the predicted one.
    a_m, f_m, g_m = mean_a_fg(p, f, g, h, k, L, j2c)
    tp, tf, tg, th, tk, tL = target[0], target[1], target[2], target[3], target[4], target[5]
    if rendezvous:
        ta_m, tf_m, tg_m = mean_a_fg(tp, tf, tg, th, tk, tL, j2c)
        lon_final = predicted_mean_longitude(a_m, ta_m, e2, ci, f, g, L, time_to_go, j2c)
        dphi = angle_difference(mean_longitude(tf, tg, tL), lon_final)
    else:  # final true longitude from the predicted mean longitude, to first order in e
        lon_final = predicted_mean_longitude(a_m, a_target, e2, ci, f, g, L, time_to_go, j2c)
        L_final = lon_final + 2.0 * (tf * math.sin(lon_final) - tg * math.cos(lon_final))
        ta_m, tf_m, tg_m = mean_a_fg(tp, tf, tg, th, tk, L_final, j2c)
        dphi = 0.0
    obs[PHASE] = math.sin(dphi)
    obs[PHASE + 1] = math.cos(dphi)
    obs[PHASE + 2] = dphi / math.pi
    obs[PHASE + 3] = min(max(dphi / (math.pi * tau_eff), -CLIP), CLIP)
    # Predicted final errors under the free J2 drift of the node and the pericentre.
    d_raan, d_argp, _ = secular_rates(0.5 * (a_m + ta_m), e2, ci, j2c)
    turns = mean_motion_integral(a_m, ta_m, time_to_go)
    raan_f = math.atan2(k, h) + d_raan * turns
    peri_f = math.atan2(g_m, f_m) + (d_raan + d_argp) * turns
    e_m = math.sqrt(f_m * f_m + g_m * g_m)
    tan_half_i = math.sqrt(h * h + k * k)
    pred = obs[PREDICTED_ERRORS:PREDICTED_ERRORS + 5]
    pred[0] = ERR_SCALE * (ta_m - a_m) / a_target
    pred[1] = ERR_SCALE * (tf_m - e_m * math.cos(peri_f))
    pred[2] = ERR_SCALE * (tg_m - e_m * math.sin(peri_f))
    pred[3] = ERR_SCALE * (th - tan_half_i * math.cos(raan_f))
    pred[4] = ERR_SCALE * (tk - tan_half_i * math.sin(raan_f))
    lam = obs[MULTIPLIERS:MULTIPLIERS + 6]
    linear_guidance(p, f, g, h, k, L, m, umax, j2c, a_target, tof, dt, time_to_go, pred, dphi, light, lam)


@njit(cache=True, error_model="numpy")
def _scaled_sensitivities(p, f, g, h, k, L, m, umax, j2c, a_target, tof, sens):
    """``B~`` of ``a, f, g, h, k, L`` (observation scaling) at true longitude ``L``, into ``sens (6, 3)``."""
    sensitivities(p, f, g, h, k, L, m, umax, j2c, sens)
    for d in range(3):
        sens[0, d] *= ERR_SCALE / a_target * tof
        for j in range(1, 5):
            sens[j, d] *= ERR_SCALE * tof
        sens[5, d] *= tof


@njit(cache=True, error_model="numpy")
def solve_spd(A, b, out):
    """``out = A^-1 b`` for a small symmetric positive-definite ``A`` (Cholesky, in place)."""
    n = b.shape[0]
    for j in range(n):
        for i in range(j):
            A[j, j] -= A[j, i] * A[j, i]
        A[j, j] = math.sqrt(A[j, j])
        for r in range(j + 1, n):
            for i in range(j):
                A[r, j] -= A[r, i] * A[j, i]
            A[r, j] /= A[j, j]
    for r in range(n):
        v = b[r]
        for i in range(r):
            v -= A[r, i] * out[i]
        out[r] = v / A[r, r]
    for r in range(n - 1, -1, -1):
        v = out[r]
        for i in range(r + 1, n):
            v -= A[i, r] * out[i]
        out[r] = v / A[r, r]


@njit(cache=True, error_model="numpy")
def _add_outer(W, weight, u, v):
    n = u.shape[0]
    for i in range(n):
        for j in range(n):
            W[i, j] += weight * u[i] * v[j]


@njit(cache=True, error_model="numpy")
def guidance_gramian(p, f, g, h, k, L, m, umax, j2c, a_target, tof, time_to_go, M, W, light):
    """The slow elements' orbit average ``M (5, 5)`` and Gramian ``W (5, 5)`` (written in place);
    returns the orbit average of the squared sunlit fraction (1 without a shadow).

    ``M = <B~ B~^T>``, the time average over a revolution of the current orbit; ``W = int
    nu^2 B~ B~^T dt / tof`` over the time to go on the current orbit (``B~`` the observation's
    scaled sensitivities, ``nu`` the sunlit fraction under ``light``, the stage's light row,
    held: the thrust the shadow leaves): the partial revolution flown first, then whole
    revolutions, each the lit average times a period. All are sampled uniformly in mean
    longitude (``N_AVERAGE``, ``N_PARTIAL`` points).
    """
    sens = np.empty((6, 3))
    M[:, :] = 0.0
    lit = light[0] != 0.0
    Mw = np.zeros((5, 5)) if lit else M
    nu2_mean = 0.0
    lon0 = mean_longitude(f, g, L)
    for q in range(N_AVERAGE):
        Lq = true_longitude(f, g, lon0 + 2.0 * math.pi * q / N_AVERAGE)
        _scaled_sensitivities(p, f, g, h, k, Lq, m, umax, j2c, a_target, tof, sens)
        for d in range(3):
            _add_outer(M, 1.0 / N_AVERAGE, sens[:5, d], sens[:5, d])
        if lit:
            nu2 = _sunlit_squared(p, f, g, h, k, Lq, light)
            nu2_mean += nu2 / N_AVERAGE
            for d in range(3):
                _add_outer(Mw, nu2 / N_AVERAGE, sens[:5, d], sens[:5, d])
    period = 2.0 * math.pi * (p / (1.0 - f * f - g * g)) ** 1.5
    revs = time_to_go / period
    full = math.floor(revs)
    W[:, :] = Mw * (full * period / tof)
    if revs > full:
        w = (revs - full) * period / tof / N_PARTIAL
        for q in range(N_PARTIAL):
            Lq = true_longitude(f, g, lon0 + 2.0 * math.pi * (revs - full) * (q + 0.5) / N_PARTIAL)
            _scaled_sensitivities(p, f, g, h, k, Lq, m, umax, j2c, a_target, tof, sens)
            wq = w * _sunlit_squared(p, f, g, h, k, Lq, light) if lit else w
            for d in range(3):
                _add_outer(W, wq, sens[:5, d], sens[:5, d])
    return nu2_mean if lit else 1.0


@njit(cache=True, error_model="numpy")
def _sunlit_squared(p, f, g, h, k, L, light):
    rx, ry, rz = position_mee(p, f, g, h, k, L)
    nu = sunlit_fraction(rx, ry, rz, light)
    return nu * nu


@njit(cache=True, error_model="numpy")
def linear_guidance(p, f, g, h, k, L, m, umax, j2c, a_target, tof, dt, time_to_go, pred, dphi, light, lam):
    """Multipliers ``lam (6,)`` of the linear-guidance law (module docstring).

    ``pred (5,)``: the predicted final errors of the slow elements; ``dphi``: the predicted
    phase error [rad] (0 without rendezvous); ``light``: the stage's light row (with a shadow
    the law is the minimum-energy one for the thrust the shadow leaves, ``u = nu B~^T lam``:
    its Gramian weights each point by ``nu^2``, its phase term by the orbit's mean ``nu^2``).
    Times are adimensional.
    """
    e2 = f * f + g * g
    a = p / (1.0 - e2)
    period = 2.0 * math.pi * a ** 1.5
    M = np.empty((5, 5))
    A = np.empty((5, 5))
    nu2_mean = guidance_gramian(p, f, g, h, k, L, m, umax, j2c, a_target, tof, time_to_go, M, A, light)
    for j in range(5):
        A[j, j] += M[j, j] * SOFT_STAGES * dt / tof
    sol = np.empty(5)
    solve_spd(A, pred.copy(), sol)
    for j in range(5):
        lam[j] = sol[j]
    T = max(time_to_go - PHASE_MARGIN_REVS * period, PHASE_FLOOR_REVS * period)
    a_mid = 0.5 * (a + a_target)
    b = 2.0 * a_mid ** 1.5 * umax / m
    n_prime = -1.5 * a_mid ** -2.5
    du_t = 6.0 * dphi / (b * n_prime * T * T) / max(nu2_mean, MIN_MEAN_SUNLIT_SQUARED)
    lam[0] += du_t / math.sqrt(M[0, 0])
    lam[5] = 0.0
    for j in range(5):
        bound = LAW_BOUND / math.sqrt(M[j, j])
        lam[j] = min(max(lam[j], -bound), bound)
