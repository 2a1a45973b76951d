"""Compiled step and observation kernels shared by the single and the vector environment.

Both environments hold their spacecraft as a batch: states ``(B, 7)`` and one row of
episode parameters per spacecraft (``(B, N_PARAMS)``, columns named below). One call of
:func:`step_batch` thrusts, integrates one stage with :func:`orbit_env.stage_map.rk4_stage`
(the stage map the optimiser uses), checks the end conditions and writes the observations,
so a step costs a single trip into compiled code whatever the batch size.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..dynamics import ELEMENTS_MEE, FRAME_TNH, STATE_SIZE
from ..elements import angle_difference, kepler_to_mee_scalar, mee_to_kepler_scalar
from ..shadow import (LIGHT_PARAMS, LIGHT_SIZE, light_at, position_mee, sunlit_fraction,
                      sunlit_fraction_of_state)
from ..stage_map import WORK_ROWS, parallel_chunks, rk4_stage_work
from .guidance import GUIDANCE_SIZE, guidance_scratch, observe_guidance_extra

# Columns of the per-spacecraft parameter rows.
P_DT = 0  # stage duration [t_ref]
P_J2C = 1  # J2 (R_E / L_ref)^2, or 0
P_CMASS = 2  # mass-flow coefficient
P_UMAX = 3  # thrust bound [u_ref]
P_LREF_KM = 4  # L_ref [km]
P_A_TARGET = 5  # target semi-major axis [L_ref]
P_TARGET = 6  # 6 columns: target MEE (p, f, g, h, k, L) [L_ref, rad]
P_M0 = 12  # initial mass [m_ref]
P_N_STAGES = 13  # number of stages
P_UREF_N = 14  # u_ref [N]
P_STAGE_S = 15  # stage duration [s]
P_R_MIN = 16  # minimum perigee radius [L_ref]
P_E_MAX = 17  # eccentricity at which the orbit counts as escaping
P_OBS_MODE = 18  # observation layout: OBS_STANDARD or OBS_GUIDANCE
P_RENDEZVOUS = 19  # 1 if the true anomaly is a terminal target, else 0
P_LIGHT = 20  # LIGHT_PARAMS columns: the shadow model and the Sun's epoch (orbit_env.shadow)
N_PARAMS = P_LIGHT + LIGHT_PARAMS
#: Rows of a step's scratch array: the stage integrator's, then the stage's light row.
STEP_WORK_ROWS = WORK_ROWS + 1

OBS_SIZE = 16
#: Entries the ``-light`` layouts append: the sunlit fraction now, and the fractions of a
#: revolution (true longitude along the osculating orbit) to the next shadow entry and exit.
LIGHT_OBS_SIZE = 3
#: Observation layouts (the ``observation`` keyword argument of the environments).
OBS_STANDARD = 0
OBS_GUIDANCE = 1
OBS_STANDARD_LIGHT = 2
OBS_GUIDANCE_LIGHT = 3
OBSERVATIONS = {"standard": OBS_STANDARD, "guidance": OBS_GUIDANCE, "standard-light": OBS_STANDARD_LIGHT,
                "guidance-light": OBS_GUIDANCE_LIGHT}
OBS_SIZES = {"standard": OBS_SIZE, "guidance": GUIDANCE_SIZE, "standard-light": OBS_SIZE + LIGHT_OBS_SIZE,
             "guidance-light": GUIDANCE_SIZE + LIGHT_OBS_SIZE}
#: True-longitude step [rad] of the scan for the next shadow entry and exit (then bisected).
LIGHT_SCAN_STEP = 2.0 * math.pi / 36.0
LIGHT_SCAN_BISECTIONS = 5
#: Scale factors of the observation (documented in the environment's docstring).
ECC_SCALE = 10.0
ERR_SCALE = 10.0

# End-of-episode codes.
RUNNING = 0
FINAL_TIME = 1
REENTRY = 2
ESCAPE = 3
NON_FINITE = 4
SINGULAR = 5
END_REASONS = {
    RUNNING: "running",
    FINAL_TIME: "final_time",
    REENTRY: "reentry",
    ESCAPE: "escape",
    NON_FINITE: "non_finite_state",
    SINGULAR: "singular_elements",
}

#: Largest finite float32: observations beyond it would overflow to inf when returned.
FLOAT32_MAX = float(np.finfo(np.float32).max)

#: Below this eccentricity a Keplerian-element state is singular (argp, nu undefined).
KEPLER_MIN_ECCENTRICITY = 1e-8


@njit(cache=True, error_model="numpy")
def _as_mee(x, elements):
    if elements == ELEMENTS_MEE:
        return x[0], x[1], x[2], x[3], x[4], x[5]
    return kepler_to_mee_scalar(x[0], x[1], x[2], x[3], x[4], x[5])


@njit(cache=True, error_model="numpy")
def observe(x, params, step, elements, obs, light, scratch):
    """Writes the observation of state ``x`` at stage ``step`` into ``obs``.

    ``(16,)`` for the standard layout, ``(GUIDANCE_SIZE,)`` for the guidance layout
    (``params[P_OBS_MODE]``; :mod:`orbit_env.envs.guidance`), 3 more with ``-light``.
    ``light``: scratch ``(LIGHT_SIZE,)``, left holding stage ``step``'s light row;
    ``scratch``: :func:`orbit_env.envs.guidance.guidance_scratch`.
    """
    p, f, g, h, k, L = _as_mee(x, elements)
    a = p / (1.0 - f * f - g * g)
    t = params[P_TARGET:P_TARGET + 6]
    dL = angle_difference(t[5], L)
    obs[0] = a
    obs[1] = ECC_SCALE * f
    obs[2] = ECC_SCALE * g
    obs[3] = h
    obs[4] = k
    obs[5] = math.cos(L)
    obs[6] = math.sin(L)
    obs[7] = ERR_SCALE * (params[P_A_TARGET] - a) / params[P_A_TARGET]
    obs[8] = ERR_SCALE * (t[1] - f)
    obs[9] = ERR_SCALE * (t[2] - g)
    obs[10] = ERR_SCALE * (t[3] - h)
    obs[11] = ERR_SCALE * (t[4] - k)
    obs[12] = math.sin(dL)
    obs[13] = math.cos(dL)
    obs[14] = x[6] / params[P_M0]
    obs[15] = (params[P_N_STAGES] - step) / params[P_N_STAGES]
    mode = params[P_OBS_MODE]
    if mode == OBS_STANDARD:
        return
    light_at(params[P_LIGHT:P_LIGHT + LIGHT_PARAMS], (step + 0.5) * params[P_DT], light)
    if mode == OBS_GUIDANCE or mode == OBS_GUIDANCE_LIGHT:
        observe_guidance_extra(x, elements, params[P_A_TARGET], t, params[P_UMAX], params[P_J2C], params[P_DT],
                               params[P_N_STAGES], step, params[P_RENDEZVOUS] != 0.0, light, obs, scratch)
    if mode == OBS_STANDARD_LIGHT or mode == OBS_GUIDANCE_LIGHT:
        at = OBS_SIZE if mode == OBS_STANDARD_LIGHT else GUIDANCE_SIZE
        observe_light(p, f, g, h, k, L, light, obs, at)


@njit(cache=True, error_model="numpy")
def _lit_at(p, f, g, h, k, L, light):
    rx, ry, rz = position_mee(p, f, g, h, k, L)
    return sunlit_fraction(rx, ry, rz, light) >= 0.5


@njit(cache=True, error_model="numpy")
def _next_change(p, f, g, h, k, L, light, lit_now):
    """Fraction of a revolution of true longitude to the next change of ``lit`` along the
    osculating orbit (the Sun held), 1 if none within a revolution."""
    step = LIGHT_SCAN_STEP
    n = int(round(2.0 * math.pi / step))
    for j in range(1, n + 1):
        if _lit_at(p, f, g, h, k, L + j * step, light) != lit_now:
            lo = (j - 1) * step
            hi = j * step
            for _ in range(LIGHT_SCAN_BISECTIONS):
                mid = 0.5 * (lo + hi)
                if _lit_at(p, f, g, h, k, L + mid, light) != lit_now:
                    hi = mid
                else:
                    lo = mid
            return 0.5 * (lo + hi) / (2.0 * math.pi)
    return 1.0


@njit(cache=True, error_model="numpy")
def observe_light(p, f, g, h, k, L, light, obs, at):
    """The ``-light`` entries at ``obs[at:at + 3]``: the sunlit fraction now and the fractions of
    a revolution to the next shadow entry (``nu`` falls below 0.5) and exit (rises above it).
    Without a shadow: ``1, 1, 1``."""
    rx, ry, rz = position_mee(p, f, g, h, k, L)
    nu = sunlit_fraction(rx, ry, rz, light)
    obs[at] = nu
    if light[0] == 0.0:
        obs[at + 1] = 1.0
        obs[at + 2] = 1.0
        return
    lit = nu >= 0.5
    first = _next_change(p, f, g, h, k, L, light, lit)
    if first >= 1.0:
        obs[at + 1] = 1.0
        obs[at + 2] = 1.0
        return
    second = first + _next_change(p, f, g, h, k, L + 2.0 * math.pi * first, light, not lit)
    entry, exit_ = (first, min(second, 1.0)) if lit else (min(second, 1.0), first)
    obs[at + 1] = entry
    obs[at + 2] = exit_


@njit(cache=True, error_model="numpy")
def kepler_physical(x, params, elements, out):
    """Writes ``(a_km, e, i_deg, raan_deg, argp_deg, nu_deg)`` of state ``x`` into ``out``."""
    if elements == ELEMENTS_MEE:
        a, e, i, raan, argp, nu = mee_to_kepler_scalar(x[0], x[1], x[2], x[3], x[4], x[5])
    else:
        a, e, i, raan, argp, nu = x[0], x[1], x[2], x[3], x[4], x[5]
    two_pi = 2.0 * math.pi
    out[0] = a * params[P_LREF_KM]
    out[1] = e
    out[2] = math.degrees(i)
    out[3] = math.degrees(raan - two_pi * math.floor(raan / two_pi))
    out[4] = math.degrees(argp - two_pi * math.floor(argp / two_pi))
    out[5] = math.degrees(nu - two_pi * math.floor(nu / two_pi))


@njit(cache=True, error_model="numpy")
def _end_code(x, elements, params):
    for j in range(STATE_SIZE):
        if not math.isfinite(x[j]):
            return NON_FINITE
    if elements == ELEMENTS_MEE:
        e = math.sqrt(x[1] * x[1] + x[2] * x[2])
        if x[0] <= 0.0:
            return NON_FINITE
        a = x[0] / (1.0 - e * e) if e < 1.0 else -1.0
    else:
        e = x[1]
        a = x[0]
        if e < KEPLER_MIN_ECCENTRICITY or math.sin(x[2]) <= 0.0:
            return SINGULAR
    if e >= params[P_E_MAX] or a <= 0.0:
        return ESCAPE
    if a * (1.0 - e) < params[P_R_MIN]:
        return REENTRY
    if x[6] <= 0.0:
        return NON_FINITE
    return RUNNING


@njit(cache=True, error_model="numpy")
def _step_one(x, action, params, step, n_sub, elements, x_out, obs_out, thrust_out, elem_out, sunlit_out, work,
              scratch):
    # Thrust: the action in [-1, 1]^3 scaled by u_max, then projected onto |u| <= u_max.
    umax = params[P_UMAX]
    u = work[5, :3]
    # Largest |component| first: a huge (finite) action is divided by it before squaring,
    # so the squares cannot overflow and any finite action gets its direction at u_max.
    big = max(abs(action[0]), abs(action[1]), abs(action[2]))
    if big > 1.0:
        norm = 0.0
        for j in range(3):
            norm += (action[j] / big) ** 2
        norm = math.sqrt(norm)  # |action| / big, >= 1: outside the ball
        for j in range(3):
            u[j] = action[j] / big / norm * umax
        norm = umax
    else:
        norm = 0.0
        for j in range(3):
            u[j] = action[j] * umax
            norm += u[j] * u[j]
        norm = math.sqrt(norm)
        if norm > umax:
            for j in range(3):
                u[j] *= umax / norm
            norm = umax
    for j in range(3):
        thrust_out[j] = u[j] * params[P_UREF_N]
    # The kernels use numba's numpy error model: a blown-up state that meets a zero
    # denominator gives inf / nan (caught by _end_code), never a ZeroDivisionError.
    light = work[WORK_ROWS]
    light_at(params[P_LIGHT:P_LIGHT + LIGHT_PARAMS], (step + 0.5) * params[P_DT], light)
    rk4_stage_work(x, u, params[P_DT], n_sub, elements, FRAME_TNH, params[P_J2C], params[P_CMASS], light, x_out,
                   work)
    # the light of the stage just flown, at its end (what the thrust was scaled by there)
    sunlit_out[0] = sunlit_fraction_of_state(x_out, elements, light)
    code = _end_code(x_out, elements, params)
    if code == RUNNING or code == REENTRY or code == ESCAPE:
        observe(x_out, params, step + 1, elements, obs_out, light, scratch)
        for j in range(obs_out.shape[0]):
            # Finite as float32 too: the environments return the observation in float32.
            if not abs(obs_out[j]) <= FLOAT32_MAX:
                code = NON_FINITE
                break
    if code == NON_FINITE or code == SINGULAR:
        # Keep the last valid state so the observation stays finite and meaningful.
        for j in range(STATE_SIZE):
            x_out[j] = x[j]
        observe(x, params, step, elements, obs_out, light, scratch)
    elif step + 1 >= params[P_N_STAGES] and code == RUNNING:
        code = FINAL_TIME
    kepler_physical(x_out, params, elements, elem_out)
    stage_cost = (norm * params[P_UREF_N]) ** 2 * params[P_STAGE_S]
    return code, stage_cost


@njit(cache=True, error_model="numpy")
def _step_serial(x, actions, params, steps, n_sub, elements, x_out, obs, thrust, elem, sunlit, codes, costs):
    work = np.empty((STEP_WORK_ROWS, STATE_SIZE))
    scratch = guidance_scratch()
    for b in range(x.shape[0]):
        codes[b], costs[b] = _step_one(
            x[b], actions[b], params[b], steps[b], n_sub, elements, x_out[b], obs[b], thrust[b], elem[b],
            sunlit[b:b + 1], work, scratch
        )


@njit(cache=True, error_model="numpy", parallel=True)
def _step_parallel(x, actions, params, steps, n_sub, elements, x_out, obs, thrust, elem, sunlit, codes, costs,
                   n_chunks):
    # One scratch array per chunk of spacecraft, a few chunks per thread.
    n = x.shape[0]
    for c in prange(n_chunks):
        work = np.empty((STEP_WORK_ROWS, STATE_SIZE))
        scratch = guidance_scratch()
        for b in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            codes[b], costs[b] = _step_one(
                x[b], actions[b], params[b], steps[b], n_sub, elements, x_out[b], obs[b], thrust[b], elem[b],
                sunlit[b:b + 1], work, scratch,
            )


def step_batch(x, actions, params, steps, n_sub, elements, out, parallel):
    """Advances every spacecraft of the batch by one stage.

    Args:
        x: States ``(B, 7)``; actions: ``(B, 3)`` float64 in (nominally) ``[-1, 1]``;
        params: ``(B, N_PARAMS)``; steps: stage index ``(B,)`` before the step;
        n_sub: RK4 steps per stage; elements: element-set code; out: a :class:`StepBuffers`;
        parallel: use the multi-threaded kernel.
    """
    args = (x, actions, params, steps, n_sub, elements, out.x, out.obs, out.thrust_N, out.elements_phys,
            out.sunlit, out.codes, out.stage_cost_N2s)
    if parallel:
        _step_parallel(*args, parallel_chunks(x.shape[0]))
    else:
        _step_serial(*args)


@njit(cache=True, error_model="numpy")
def observe_batch(x, params, steps, elements, obs, elem):
    """Observations ``(B, obs_size)`` and physical elements ``(B, 6)`` of a batch of states."""
    light = np.empty(LIGHT_SIZE)
    scratch = guidance_scratch()
    for b in range(x.shape[0]):
        observe(x[b], params[b], steps[b], elements, obs[b], light, scratch)
        kepler_physical(x[b], params[b], elements, elem[b])


class StepBuffers:
    """Preallocated outputs of :func:`step_batch` for a batch of ``n`` spacecraft."""

    def __init__(self, n: int, obs_size: int = OBS_SIZE) -> None:
        self.x = np.empty((n, STATE_SIZE))
        self.obs = np.empty((n, obs_size))
        self.thrust_N = np.empty((n, 3))
        self.elements_phys = np.empty((n, 6))
        self.sunlit = np.ones(n)
        self.codes = np.empty(n, dtype=np.int64)
        self.stage_cost_N2s = np.empty(n)
