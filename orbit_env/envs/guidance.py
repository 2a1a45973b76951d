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

How it is computed: the sensitivities are the thrust-dependent part of the Gauss equations
in closed form (:func:`gauss_rates`; the rates per unit thrust, not the difference of two
right-hand sides, so the entries that are structurally zero, ``a`` under normal and
out-of-plane thrust and ``h, k, L`` under in-plane thrust, are exact zeros); the Gramian's
24 samples sit at evenly spaced mean anomalies, whose cosines and sines come by rotation, and
their true longitudes from Kepler's equation solved by a series start and Halley steps that
carry the cosine and sine of the eccentric anomaly (:func:`sample_longitudes`, vectorised
over the samples below ``KEPLER_VECTOR_E``); the step kernels pass one scratch
(:func:`guidance_scratch`) so no array is allocated per step. The values are those of the
definitions to round-off (``tests/test_guidance_observation.py`` pins them against a
recomputation from the definitions).

Measured (``training/RESULTS.md``): on held-out scenarios of ``ScenarioSampler()`` the law
alone flies most transfers within the default tolerances, at a cost within about 1 % of
the DDP optimum.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..dynamics import ELEMENTS_MEE
from ..shadow import position_mee_cs, sunlit_fraction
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
KEPLER_ITERATIONS = 8  # most Halley steps of Kepler's equation (e < 0.95 in every episode)
KEPLER_TOLERANCE = 1e-17  # Kepler's equation is solved when the error bound [rad] is below this
KEPLER_SERIES_STEP = 0.1  # below this [rad] a step's sine and cosine come from their series (to 3e-19)
#: Below this eccentricity the series start (its step below 0.1 rad, its error below e^4 / 3 <
#: 3e-5) and two Halley steps (errors below e / (1 - e)^2 times the cube of the error before:
#: 1e-15, then 1e-46) solve Kepler's equation to round-off; below KEPLER_ONE_STEP_E (start
#: error 6e-8) one step does (3e-24).
KEPLER_VECTOR_E = 0.09
KEPLER_ONE_STEP_E = 0.02
#: Columns of the samples' scratch: N_AVERAGE and N_PARTIAL rounded up to a multiple of 8 doubles
#: (an AVX-512 register; of 4 too), so the vectorised Kepler loop has no scalar remainder.
SAMPLE_LANES = 16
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
def true_longitude_cs(e, c_peri, s_peri, M, cM, sM):
    """``(cos L, sin L)`` of the true longitude at mean anomaly ``M`` (cosine ``cM``, sine ``sM``)
    of an ellipse of eccentricity ``e`` whose longitude of pericentre has cosine ``c_peri`` and
    sine ``s_peri`` (:func:`pericentre_cs`).

    Halley's method on Kepler's equation from a third-order series start, carrying ``cos E`` and
    ``sin E`` along: each step rotates them by the step, by a series once the step is small
    (exact to round-off below ``KEPLER_SERIES_STEP``), so a solve of a near-circular orbit
    needs no sine or cosine beyond ``M``'s (which the caller may rotate from a neighbouring
    sample) instead of two a step.
    """
    # E - M from a third-order start (error ~ e^4), then Halley's method: after a step s the
    # error is below e s^3 / (1 - e)^2 (to leading order); stop once that is below round-off.
    # Carrying E - M, not E, keeps the residual free of the cancellation of two large angles.
    offset, cE, sE = 0.0, cM, sM
    step = -e * sM * (1.0 + e * cM + e * e * (1.5 * cM * cM - 0.5))
    tolerance = KEPLER_TOLERANCE * (1.0 - e) * (1.0 - e)
    for it in range(KEPLER_ITERATIONS + 1):
        offset -= step
        if abs(step) < KEPLER_SERIES_STEP:
            cE, sE = _rotate_small(cE, sE, step)
        else:
            cE, sE = math.cos(M + offset), math.sin(M + offset)
        if it > 0 and e * abs(step) * step * step < tolerance:
            break
        residual = offset - e * sE
        slope = 1.0 - e * cE
        step = residual * slope / (slope * slope - 0.5 * residual * e * sE)
    return _true_from_eccentric(e, math.sqrt(1.0 - e * e), c_peri, s_peri, cE, sE)


@njit(cache=True, error_model="numpy")
def pericentre_cs(f, g):
    """Eccentricity, longitude of pericentre ``atan2(g, f)`` and its cosine and sine (on a
    circular orbit those of the angle ``atan2`` gives, which depends on the signs of zeros)."""
    e = math.sqrt(f * f + g * g)
    lon_peri = math.atan2(g, f)
    if e > 0.0:
        return e, lon_peri, f / e, g / e
    return e, lon_peri, math.cos(lon_peri), math.sin(lon_peri)


@njit(cache=True, error_model="numpy")
def mean_motion_integral(a0, a1, duration):
    """``int n dt`` (``mu = 1``) over ``duration`` while ``a`` goes linearly from ``a0`` to ``a1``."""
    if abs(a1 - a0) < 1e-12 * a0:
        return duration / (a0 * math.sqrt(a0))
    return duration * 2.0 * (1.0 / math.sqrt(a0) - 1.0 / math.sqrt(a1)) / (a1 - a0)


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
    return j2c / a * ((a_over_r3 - 1.0 / (one_minus_e2 * math.sqrt(one_minus_e2))) * (1.0 - 1.5 * sin2_i)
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
def predicted_mean_longitude(a_mean, a_target_mean, e2, ci, lon_now, time_to_go, j2c):
    """Mean longitude [rad] at the final time if the mean ``a`` goes linearly to its target
    (``lon_now``: the mean longitude now, :func:`mean_longitude`).

    Keplerian mean motion of the mean semi-major axis plus the J2 secular rates of the
    node, the pericentre and the mean anomaly, evaluated on the mid-transfer orbit (the
    feedback corrects the rest).
    """
    drift = mean_motion_integral(a_mean, a_target_mean, time_to_go)
    d_raan, d_argp, d_mean = secular_rates(0.5 * (a_mean + a_target_mean), e2, ci, j2c)
    return lon_now + drift * (1.0 + d_raan + d_argp + d_mean)


@njit(cache=True, error_model="numpy")
def gauss_rates(p, f, g, h, k, cL, sL, scales, out):
    """Rates of ``(a, f, g, h, k, L)`` per unit TNH acceleration, row ``j`` times ``scales[j]``,
    into ``out (6, 3)`` (columns ``t, n, h``), at true longitude ``L`` (cosine ``cL``, sine ``sL``).

    The thrust-dependent part of :func:`orbit_env.dynamics.rhs_mee` (the Gauss equations are
    affine in the acceleration: J2 and the Keplerian drift drop out) through the rotation from
    TNH to RTN by the flight-path angle; ``a``'s is the energy equation's ``2 a^2 v``. The
    entries that are exactly 0 (``a`` under normal and out-of-plane thrust, ``h, k, L`` under
    in-plane thrust) are written as 0. ``scales[1:5]`` must be equal (:func:`sensitivity_scales`).
    """
    sqp = math.sqrt(p)
    a = p / (1.0 - f * f - g * g)
    r = _rates(f, g, h, k, cL, sL, sqp, 0.5 * (1.0 + h * h + k * k), 2.0 * a * a / sqp, scales[0], scales[1],
               scales[5])
    out[0, 0], out[0, 1], out[0, 2] = r[0], 0.0, 0.0
    out[1, 0], out[1, 1], out[1, 2] = r[1], r[2], r[3]
    out[2, 0], out[2, 1], out[2, 2] = r[4], r[5], r[6]
    out[3, 0], out[3, 1], out[3, 2] = 0.0, 0.0, r[7]
    out[4, 0], out[4, 1], out[4, 2] = 0.0, 0.0, r[8]
    out[5, 0], out[5, 1], out[5, 2] = 0.0, 0.0, r[9]


@njit(cache=True, error_model="numpy")
def _rates(f, g, h, k, cL, sL, sqp, half_s2, two_a2_sqp, s_a, s_e, s_L):
    """The ten non-zero entries of :func:`gauss_rates`, ``(a_t, f_t, f_n, f_h, g_t, g_n, g_h,
    h_h, k_h, L_h)``, scaled by ``s_a`` (``a``), ``s_e`` (``f, g, h, k``) and ``s_L`` (``L``), from
    the orbit's constants ``sqrt(p)``, ``(1 + h^2 + k^2) / 2`` and ``2 a^2 / sqrt(p)``."""
    w = 1.0 + f * cL + g * sL
    q = sqp / w
    hk = h * sL - k * cL
    vr = f * sL - g * cL
    vn = math.sqrt(vr * vr + w * w)
    inv_vn = 1.0 / vn
    cg = w * inv_vn
    sg = vr * inv_vn
    # RTN partials (radial, transverse) of f, g
    f_r = sqp * sL
    f_th = q * ((w + 1.0) * cL + f)
    g_r = -sqp * cL
    g_th = q * ((w + 1.0) * sL + g)
    # TNH columns: t = sin(gamma) r + cos(gamma) theta, n = sin(gamma) theta - cos(gamma) r
    qh = s_e * q * hk
    qs = s_e * q * half_s2
    return (s_a * two_a2_sqp * vn,  # da/dt = 2 a^2 v a_t, v = vn / sqrt(p)
            s_e * (f_r * sg + f_th * cg), s_e * (f_th * sg - f_r * cg), -qh * g,
            s_e * (g_r * sg + g_th * cg), s_e * (g_th * sg - g_r * cg), qh * f,
            qs * cL, qs * sL, s_L * q * hk)


@njit(cache=True, error_model="numpy")
def _sample_rates(f, g, h, k, orbit, samples, rates):
    """:func:`_rates` of every sample of ``samples`` (``(2, lanes)``: ``cos L``, ``sin L``) into
    ``rates (9, lanes)`` (the slow rows' nine non-zero entries; a loop the compiler vectorises)."""
    for q in range(samples.shape[1]):
        r = _rates(f, g, h, k, samples[0, q], samples[1, q], *orbit)
        for j in range(9):
            rates[j, q] = r[j]


@njit(cache=True, error_model="numpy")
def _accumulate(W, weights, rates, n):
    """``W += sum_q weights[q] B_q B_q^T`` over the first ``n`` samples (lower triangle and
    diagonal) from their :func:`_sample_rates`; the entries that are structurally 0 are skipped."""
    # thirteen scalar sums (kept in registers), in the order of _GRAMIAN_ENTRIES
    w00 = w10 = w11 = w20 = w21 = w22 = w31 = w32 = w33 = w41 = w42 = w43 = w44 = 0.0
    for q in range(n):
        w = weights[q]
        at, ft, fn, fh = rates[0, q], rates[1, q], rates[2, q], rates[3, q]
        gt, gn, gh, hh, kh = rates[4, q], rates[5, q], rates[6, q], rates[7, q], rates[8, q]
        w00 += w * (at * at)
        w10 += w * (ft * at)
        w11 += w * (ft * ft + fn * fn + fh * fh)
        w20 += w * (gt * at)
        w21 += w * (gt * ft + gn * fn + gh * fh)
        w22 += w * (gt * gt + gn * gn + gh * gh)
        w31 += w * (hh * fh)
        w32 += w * (hh * gh)
        w33 += w * (hh * hh)
        w41 += w * (kh * fh)
        w42 += w * (kh * gh)
        w43 += w * (kh * hh)
        w44 += w * (kh * kh)
    sums = (w00, w10, w11, w20, w21, w22, w31, w32, w33, w41, w42, w43, w44)
    for n_entry in range(len(_GRAMIAN_ENTRIES)):
        i, j = _GRAMIAN_ENTRIES[n_entry]
        W[i, j] += sums[n_entry]


#: The lower-triangle entries of the slow elements' Gramian that are not structurally 0 (``a``
#: moves under tangential thrust only, ``h`` and ``k`` under out-of-plane thrust only).
_GRAMIAN_ENTRIES = ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2), (3, 1), (3, 2), (3, 3), (4, 1), (4, 2),
                    (4, 3), (4, 4))


@njit(cache=True, error_model="numpy")
def sensitivity_scales(m, umax, a_target, tof, scales):
    """Row factors of ``B~`` into ``scales (6,)``: full thrust ``umax / m`` over the time of
    flight, ``a`` scaled as observation 7, ``f, g, h, k`` by ``ERR_SCALE``, ``L`` in rad."""
    c = umax / m * tof
    scales[0] = ERR_SCALE / a_target * c
    for j in range(1, 5):
        scales[j] = ERR_SCALE * c
    scales[5] = c


@njit(cache=True, error_model="numpy")
def guidance_scratch():
    """Scratch arrays of the guidance observation: ``sens (6, 3), scales (6,), M (5, 5), A (5, 5),
    rhs (5,), sol (5,), samples (13, SAMPLE_LANES)`` (the step kernels hold one per thread: no
    allocation per step)."""
    return (np.empty((6, 3)), np.empty(6), np.empty((5, 5)), np.empty((5, 5)), np.empty(5), np.empty(5),
            np.empty((13, SAMPLE_LANES)))


@njit(cache=True, error_model="numpy")
def observe_guidance_extra(x, elements, a_target, target, umax, j2c, dt, n_stages, step, rendezvous, light, obs,
                           scratch):
    """Writes entries ``16..53`` of the guidance observation into ``obs`` (see the module docstring).

    ``light``: the stage's light row (:mod:`orbit_env.shadow`; code 0 without a shadow);
    ``scratch``: :func:`guidance_scratch`.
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
    sens, scales = scratch[0], scratch[1]
    sensitivity_scales(m, umax, a_target, tof, scales)
    gauss_rates(p, f, g, h, k, math.cos(L_mid), math.sin(L_mid), scales, sens)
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
    lon_now = mean_longitude(f, g, L)
    tp, tf, tg, th, tk, tL = target[0], target[1], target[2], target[3], target[4], target[5]
    if rendezvous:
        ta_m, tf_m, tg_m = mean_a_fg(tp, tf, tg, th, tk, tL, j2c)
        lon_final = predicted_mean_longitude(a_m, ta_m, e2, ci, lon_now, time_to_go, j2c)
        dphi = angle_difference(mean_longitude(tf, tg, tL), lon_final)
    else:  # final true longitude from the predicted mean longitude, to first order in e
        lon_final = predicted_mean_longitude(a_m, a_target, e2, ci, lon_now, time_to_go, j2c)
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
    _linear_guidance(p, f, g, h, k, lon_now, m, umax, a_target, tof, dt, time_to_go, pred, dphi, light, lam,
                     scratch)


@njit(cache=True, error_model="numpy")
def scaled_sensitivities(p, f, g, h, k, L, m, umax, a_target, tof, sens):
    """``B~`` of ``a, f, g, h, k, L`` (observation scaling) at true longitude ``L``, into ``sens (6, 3)``."""
    scales = np.empty(6)
    sensitivity_scales(m, umax, a_target, tof, scales)
    gauss_rates(p, f, g, h, k, math.cos(L), math.sin(L), scales, sens)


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
def _mirror_lower(W):
    for i in range(5):
        for j in range(i + 1, 5):
            W[i, j] = W[j, i]


@njit(cache=True, error_model="numpy")
def guidance_gramian(p, f, g, h, k, L, m, umax, j2c, a_target, tof, time_to_go, M, W, light):
    """The slow elements' orbit average ``M (5, 5)`` and Gramian ``W (5, 5)`` (written in place);
    returns the orbit average of the squared sunlit fraction (1 without a shadow).

    ``M = <B~ B~^T>``, the time average over a revolution of the current orbit; ``W = int
    nu^2 B~ B~^T dt / tof`` over the time to go on the current orbit (``B~`` the observation's
    scaled sensitivities, ``nu`` the sunlit fraction under ``light``, the stage's light row,
    held: the thrust the shadow leaves): the partial revolution flown first, then whole
    revolutions, each the lit average times a period. All are sampled uniformly in mean
    longitude (``N_AVERAGE``, ``N_PARTIAL`` points). ``j2c`` is unused (J2 does not change
    the authority of the thrust) and kept for the callers' argument list.
    """
    scratch = guidance_scratch()
    sensitivity_scales(m, umax, a_target, tof, scratch[1])
    nu2_mean = _gramian(p, f, g, h, k, mean_longitude(f, g, L), tof, time_to_go, M, W, light, scratch[1],
                        scratch[6])
    _mirror_lower(M)
    _mirror_lower(W)
    return nu2_mean


@njit(cache=True, error_model="numpy")
def _gramian(p, f, g, h, k, lon_now, tof, time_to_go, M, W, light, scales, samples):
    """:func:`guidance_gramian`'s lower triangles (``lon_now``: the mean longitude now;
    ``scales``: :func:`sensitivity_scales`; ``samples``: scratch ``(13, lanes)``: the samples'
    ``cos L, sin L``, their nine rates, their weights)."""
    M[:, :] = 0.0
    W[:, :] = 0.0
    lit = light[0] != 0.0
    nu2_mean = 0.0
    e, lon_peri, c_peri, s_peri = pericentre_cs(f, g)
    a = p / (1.0 - e * e)
    sqp = math.sqrt(p)
    orbit = (sqp, 0.5 * (1.0 + h * h + k * k), 2.0 * a * a / sqp, scales[0], scales[1], scales[5])
    M0 = lon_now - lon_peri
    longitudes, rates, weights = samples[0:2], samples[2:11], samples[11]
    sample_longitudes(e, c_peri, s_peri, M0, 2.0 * math.pi / N_AVERAGE, N_AVERAGE, longitudes)
    _sample_rates(f, g, h, k, orbit, longitudes, rates)
    weights[:] = 1.0 / N_AVERAGE
    _accumulate(M, weights, rates, N_AVERAGE)
    if lit:
        for q in range(N_AVERAGE):
            weights[q] = _sunlit_squared(p, f, g, h, k, longitudes[0, q], longitudes[1, q], light) / N_AVERAGE
            nu2_mean += weights[q]
        _accumulate(W, weights, rates, N_AVERAGE)
    period = 2.0 * math.pi * a * math.sqrt(a)
    revs = time_to_go / period
    full = math.floor(revs)
    whole = full * period / tof
    for i in range(5):
        for j in range(i + 1):
            W[i, j] = (W[i, j] if lit else M[i, j]) * whole
    if revs > full:
        w = (revs - full) * period / tof / N_PARTIAL
        spacing = 2.0 * math.pi * (revs - full) / N_PARTIAL
        sample_longitudes(e, c_peri, s_peri, M0 + 0.5 * spacing, spacing, N_PARTIAL, longitudes)
        _sample_rates(f, g, h, k, orbit, longitudes, rates)
        for q in range(N_PARTIAL):
            weights[q] = w * _sunlit_squared(p, f, g, h, k, longitudes[0, q], longitudes[1, q], light) if lit else w
        _accumulate(W, weights, rates, N_PARTIAL)
    return nu2_mean if lit else 1.0


@njit(cache=True, error_model="numpy")
def sample_longitudes(e, c_peri, s_peri, M_first, spacing, n, out):
    """``cos L``, ``sin L`` of the true longitudes at the ``n`` mean anomalies ``M_first + q
    spacing`` into ``out[0, :n]``, ``out[1, :n]`` (:func:`true_longitude_cs` of each; ``out``:
    ``(2, lanes)``, ``lanes >= n`` a multiple of the SIMD width).

    The cosines and sines of the evenly spaced mean anomalies come by rotation (one sine and
    cosine for all). Below ``KEPLER_VECTOR_E`` Kepler's equation is solved for all samples at
    once by the same series start and a fixed number of Halley steps (one or two: enough there
    for round-off), a loop without branches that the compiler vectorises; above it sample by
    sample.
    """
    cM, sM = math.cos(M_first), math.sin(M_first)
    c_step, s_step = math.cos(spacing), math.sin(spacing)
    lanes = out.shape[1]  # the samples beyond n are solved too (and ignored): no scalar remainder
    for q in range(lanes):
        out[0, q], out[1, q] = cM, sM
        cM, sM = cM * c_step - sM * s_step, sM * c_step + cM * s_step
    if e > KEPLER_VECTOR_E:
        for q in range(n):
            out[0, q], out[1, q] = true_longitude_cs(e, c_peri, s_peri, M_first + spacing * q, out[0, q], out[1, q])
        return
    root = math.sqrt(1.0 - e * e)
    # two loops without inner loops (the compiler vectorises innermost loops only)
    if e <= KEPLER_ONE_STEP_E:
        for q in range(lanes):
            cE, sE, offset = _series_start(e, out[0, q], out[1, q])
            cE, sE, offset = _halley_step(e, cE, sE, offset)
            out[0, q], out[1, q] = _true_from_eccentric(e, root, c_peri, s_peri, cE, sE)
    else:
        for q in range(lanes):
            cE, sE, offset = _series_start(e, out[0, q], out[1, q])
            cE, sE, offset = _halley_step(e, cE, sE, offset)
            cE, sE, offset = _halley_step(e, cE, sE, offset)
            out[0, q], out[1, q] = _true_from_eccentric(e, root, c_peri, s_peri, cE, sE)


@njit(cache=True, error_model="numpy")
def _series_start(e, cM, sM):
    """``(cos E, sin E, E - M)`` of the third-order series start of Kepler's equation."""
    step = -e * sM * (1.0 + e * cM + e * e * (1.5 * cM * cM - 0.5))
    cE, sE = _rotate_small(cM, sM, step)
    return cE, sE, -step


@njit(cache=True, error_model="numpy")
def _halley_step(e, cE, sE, offset):
    """One Halley step of Kepler's equation in ``E - M`` below ``KEPLER_VECTOR_E`` (the step
    below 3e-5 rad: ``sin = step (1 - step^2 / 6)``, ``cos = 1 - step^2 / 2`` to 1e-20)."""
    residual = offset - e * sE
    slope = 1.0 - e * cE
    step = residual * slope / (slope * slope - 0.5 * residual * e * sE)
    d2 = step * step
    s_d = step * (1.0 - d2 * _S3)
    c_d = 1.0 - 0.5 * d2
    return cE * c_d + sE * s_d, sE * c_d - cE * s_d, offset - step


@njit(cache=True, error_model="numpy")
def _true_from_eccentric(e, root, c_peri, s_peri, cE, sE):
    """``(cos L, sin L)`` from the eccentric anomaly's cosine and sine (``root = sqrt(1 - e^2)``)."""
    inv_d = 1.0 / (1.0 - e * cE)
    c_nu = (cE - e) * inv_d
    s_nu = root * sE * inv_d
    return c_nu * c_peri - s_nu * s_peri, s_nu * c_peri + c_nu * s_peri


@njit(cache=True, error_model="numpy")
def _rotate_small(c, s, step):
    """``(cos, sin)`` of the angle ``atan2(s, c) - step`` for ``|step| < KEPLER_SERIES_STEP``
    (the step's sine and cosine from their series)."""
    d2 = step * step  # Taylor coefficients as products: a division per term would dominate the solve
    s_d = step * (1.0 - d2 * (_S3 - d2 * (_S5 - d2 * (_S7 - d2 * _S9))))
    c_d = 1.0 - d2 * (0.5 - d2 * (_C4 - d2 * (_C6 - d2 * _C8)))
    return c * c_d + s * s_d, s * c_d - c * s_d


_S3, _S5, _S7, _S9 = 1.0 / 6.0, 1.0 / 120.0, 1.0 / 5040.0, 1.0 / 362880.0
_C4, _C6, _C8 = 1.0 / 24.0, 1.0 / 720.0, 1.0 / 40320.0


@njit(cache=True, error_model="numpy")
def _sunlit_squared(p, f, g, h, k, cL, sL, light):
    rx, ry, rz = position_mee_cs(p, f, g, h, k, cL, sL)
    nu = sunlit_fraction(rx, ry, rz, light)
    return nu * nu


@njit(cache=True, error_model="numpy")
def linear_guidance(p, f, g, h, k, L, m, umax, j2c, a_target, tof, dt, time_to_go, pred, dphi, light, lam):
    """Multipliers ``lam (6,)`` of the linear-guidance law (module docstring).

    ``pred (5,)``: the predicted final errors of the slow elements; ``dphi``: the predicted
    phase error [rad] (0 without rendezvous); ``light``: the stage's light row (with a shadow
    the law is the minimum-energy one for the thrust the shadow leaves, ``u = nu B~^T lam``:
    its Gramian weights each point by ``nu^2``, its phase term by the orbit's mean ``nu^2``).
    Times are adimensional; ``j2c`` is unused (see :func:`guidance_gramian`).
    """
    scratch = guidance_scratch()
    sensitivity_scales(m, umax, a_target, tof, scratch[1])
    _linear_guidance(p, f, g, h, k, mean_longitude(f, g, L), m, umax, a_target, tof, dt, time_to_go, pred, dphi,
                     light, lam, scratch)


@njit(cache=True, error_model="numpy")
def _linear_guidance(p, f, g, h, k, lon_now, m, umax, a_target, tof, dt, time_to_go, pred, dphi, light, lam,
                     scratch):
    # scratch[1] holds sensitivity_scales(m, umax, a_target, tof) already (the observation's)
    _, scales, M, A, rhs, sol, samples = scratch
    e2 = f * f + g * g
    a = p / (1.0 - e2)
    period = 2.0 * math.pi * a * math.sqrt(a)
    nu2_mean = _gramian(p, f, g, h, k, lon_now, tof, time_to_go, M, A, light, scales, samples)
    for j in range(5):
        A[j, j] += M[j, j] * SOFT_STAGES * dt / tof
        rhs[j] = pred[j]
    solve_spd(A, rhs, sol)
    for j in range(5):
        lam[j] = sol[j]
    T = max(time_to_go - PHASE_MARGIN_REVS * period, PHASE_FLOOR_REVS * period)
    a_mid = 0.5 * (a + a_target)
    sqrt_a_mid = math.sqrt(a_mid)
    b = 2.0 * a_mid * sqrt_a_mid * umax / m
    n_prime = -1.5 / (a_mid * a_mid * sqrt_a_mid)
    du_t = 6.0 * dphi / (b * n_prime * T * T) / max(nu2_mean, MIN_MEAN_SUNLIT_SQUARED)
    lam[0] += du_t / math.sqrt(M[0, 0])
    lam[5] = 0.0
    for j in range(5):
        bound = LAW_BOUND / math.sqrt(M[j, j])
        lam[j] = min(max(lam[j], -bound), bound)
