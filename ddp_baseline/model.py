"""The discrete optimal-control model: stage-map derivatives, cost and terminal constraints.

Everything here is adimensional (units of :class:`orbit_env.ReferenceQuantities`, ``mu = 1``)
and independent of the solver.

Stage map
    ``x_{k+1} = F(x_k, u_k)`` is :func:`orbit_env.stage_map.rk4_stage` (``n_substeps`` fixed
    RK4 steps, thrust constant in its frame). :func:`stage_derivatives` returns its *exact*
    first and second derivatives w.r.t. ``z = (x_k, u_k)`` (10 variables): the RK4 recursion
    is differentiated step by step (first- and second-order sensitivities chained through each
    RK stage) using the symbolic RHS derivatives of :mod:`ddp_baseline._generated_rhs`, in
    one numba kernel parallel over stages (the first-order pass calls the Jacobian-only RHS
    functions: the same Jacobians bit for bit, without the Hessian's work). They are the
    derivatives of the very map the environment steps, exact to round-off.

Hessians of a coarser integration
    The second derivatives are most of an iteration's work and only shape the Newton step
    (the optimum is where the exact first derivatives say). With ``hessian_substeps = k``
    fewer than the map's own, :func:`stage_derivatives` takes ``x_next`` and ``fz`` from the
    exact pass and ``fzz`` from ``k`` RK4 steps of the same stage: a second pass costing
    about ``k / n_substeps`` of the exact one's second-order work. The solver picks ``k``
    from :attr:`ddp_baseline.DDPOptions.hessian_step_rad` (:func:`hessian_substeps`).

Mass flow
    ``dm/dt = -c |u|`` is not differentiable at ``u = 0``. For ``|u| > 0`` the exact
    derivatives are used; below ``|u| < U_NORM_FLOOR`` the gradient and the Hessian are taken
    as 0 (the subgradient at 0 that keeps ``Quu`` bounded; the true curvature ``-c (I - u u'/
    |u|^2) / |u|`` diverges there). It only affects stages with numerically zero thrust, e.g.
    a zero first guess.

Cost
    ``J = w sum_k |u_k|^2`` with ``w = dt_s u_ref^2 / J_scale``: the paper's
    ``sum |u_k|^2 dt`` [N^2 s] divided by ``J_scale`` [N^2 s] (:func:`cost_scale_N2s`),
    so that ``J`` is O(1) at the nominal guess. The propellant problem
    (:meth:`Problem.propellant`) has ``J = w sum_k l_s(u_k)``, ``l_s(u) = sqrt(|u|^2 + s^2) -
    s`` (``|u|`` smoothed by ``s``), ``w = dt_s u_ref / I_scale``: the impulse ``sum |u_k| dt``
    [N s] (the propellant times ``Isp g0``) divided by ``I_scale`` [N s]
    (:func:`impulse_scale_Ns`) as ``s -> 0``.

Terminal constraints
    ``psi = x_N[idx] - x_f[idx]`` for the constrained element indices ``idx`` (the five slow
    elements, or all six with the fast angle unwrapped to its revolution count). Angles are
    never wrapped in orbit_env, so the angle index of the paper's eq. (12) is implicit:
    every variation ``x - x_bar`` is a plain difference of unwrapped angles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange
from numba.extending import overload

from orbit_env.dynamics import element_code, frame_code
from orbit_env.shadow import SHADOW_CYLINDRICAL, rhs_in_light, sunlit_fraction_of_state
from orbit_env.scenario import Scenario
from orbit_env.stage_map import NO_LIGHT, StageMap, parallel_chunks

from . import _generated_light as genl
from . import _generated_rhs as gen
from .variants import VARIANT_SPECS, NoReexpansion, derivative_variant, variant_of_codes

NX = 7
NU = 3
NZ = NX + NU
#: Below this adimensional thrust norm the mass-flow derivatives use a surrogate (see module doc).
U_NORM_FLOOR = 1e-14
#: RK4 tableau.
_RK_C = (0.0, 0.5, 0.5, 1.0)
_RK_W = (1.0 / 6.0, 2.0 / 6.0, 2.0 / 6.0, 1.0 / 6.0)


def stage_rhs_derivatives(variant, x, u, elements, j2c, cmass, light, second, F, J, H, scratch):
    """Continuous RHS ``F (7,)``, Jacobian ``J (7, 10)`` and (if ``second``) Hessian ``H (7, 10, 10)``
    w.r.t. ``z = (x, u)`` at one point (adimensional), of the dynamics of ``variant``
    (:mod:`ddp_baseline.variants`): with a shadow, the thrust scaled by the sunlit fraction
    under ``light`` (the stage's light row; ``scratch``: :func:`light_scratch`).

    In compiled code this is an ``overload``: the variant's type selects the generated
    functions, so a problem compiles its own variant alone; ``elements`` is the variant's
    element code. From Python it runs the same compiled code (``scratch`` unused).
    """
    _rhs_derivatives_of(variant, x, u, elements, j2c, cmass, light, second, F, J, H)


@overload(stage_rhs_derivatives, jit_options={"cache": True})
def _stage_rhs_derivatives(variant, x, u, elements, j2c, cmass, light, second, F, J, H, scratch):
    el, fr, shadowed = VARIANT_SPECS[variant.instance_class]
    derivs = getattr(gen, f"derivs_{el}_{fr}")
    jacobian = getattr(gen, f"jacobian_{el}_{fr}")

    @njit(inline="always")  # inlined by numba: no library of its own to link (and re-optimise)
    def rows(x, u, j2c, cmass, second, F, J, H):
        if second:
            derivs(x, u, j2c, F[:6], J[:6], H[:6])
            _mass_row_hessian(u, cmass, F, J, H)
        else:
            jacobian(x, u, j2c, F[:6], J[:6])
            _mass_row_jacobian(u, cmass, F, J)

    if not shadowed:
        def plain(variant, x, u, elements, j2c, cmass, light, second, F, J, H, scratch):
            rows(x, u, j2c, cmass, second, F, J, H)
        return plain

    def in_light(variant, x, u, elements, j2c, cmass, light, second, F, J, H, scratch):
        # F(x, u) = f(x, nu(x) u): f's derivatives at (x, nu u) composed with nu's
        w, Jf, Hf, gx, Hx, P, Px, Pxx, G, Hs, val = scratch
        nu = sunlit_derivatives(x, elements, light, gx, Hx, P, Px, Pxx, G, Hs, val)
        for j in range(NU):
            w[j] = nu * u[j]
        rows(x, w, j2c, cmass, second, F, Jf, Hf)
        _compose_in_light(nu, gx, Hx, u, Jf, Hf, second, J, H)
    return in_light


@njit(cache=True)
def _rhs_derivatives_of(variant, x, u, elements, j2c, cmass, light, second, F, J, H):
    stage_rhs_derivatives(variant, x, u, elements, j2c, cmass, light, second, F, J, H,
                          light_scratch(light[0] != 0.0))


def rhs_derivatives(x, u, elements, frame, j2c, cmass, F, J, H, light=None):
    """Continuous RHS ``F (7,)``, Jacobian ``J (7, 10)`` and Hessian ``H (7, 10, 10)`` w.r.t.
    ``z = (x, u)`` at one point (adimensional; ``elements``, ``frame``: the kernels' codes;
    ``light``: a stage's light row, ``None`` for no shadow): :func:`stage_rhs_derivatives`."""
    _rhs_by_codes(x, u, elements, frame, j2c, cmass, light, True, F, J, H)


def rhs_jacobian(x, u, elements, frame, j2c, cmass, F, J, light=None):
    """Continuous RHS ``F (7,)`` and Jacobian ``J (7, 10)`` alone: the same values as
    :func:`rhs_derivatives` without the Hessian's work."""
    _rhs_by_codes(x, u, elements, frame, j2c, cmass, light, False, F, J, np.empty((NX, 1, 1)))


def _rhs_by_codes(x, u, elements, frame, j2c, cmass, light, second, F, J, H):
    row = NO_LIGHT if light is None else np.ascontiguousarray(light, dtype=float)
    stage_rhs_derivatives(variant_of_codes(elements, frame, row[0] != 0.0), x, u, elements, j2c, cmass, row,
                          second, F, J, H, None)


@njit(cache=True)
def _mass_row_hessian(u, cmass, F, J, H):
    """The mass row ``-c |u|`` of ``F``, ``J`` and ``H``."""
    n = _mass_row_jacobian(u, cmass, F, J)
    H[6, :, :] = 0.0
    if n > U_NORM_FLOOR:
        for i in range(3):
            for j in range(3):
                d = 1.0 if i == j else 0.0
                H[6, 7 + i, 7 + j] = -cmass * (d - u[i] * u[j] / (n * n)) / n


@njit(cache=True)
def _mass_row_jacobian(u, cmass, F, J):
    """The mass row ``-c |u|`` of ``F`` and ``J``; returns ``|u|``."""
    n = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    F[6] = -cmass * n
    J[6, :] = 0.0
    if n > U_NORM_FLOOR:
        for i in range(3):
            J[6, 7 + i] = -cmass * u[i] / n
    return n


@njit(cache=True)
def sunlit_derivatives(x, elements, light, gx, Hx, P, Px, Pxx, G, Hs, val):
    """The sunlit fraction ``nu`` at state ``x`` (orbit_env's value) with its gradient ``gx (7,)``
    and Hessian ``Hx (7, 7)`` w.r.t. the state (mass entries 0), by the chain rule through the
    position: ``P (3,), Px (3, 6), Pxx (3, 6, 6), G (3,), Hs (3, 3), val (1,)`` are scratch.

    Where the switch is saturated (``nu`` exactly 0 or 1) the derivatives are 0.
    """
    gx[:] = 0.0
    Hx[:, :] = 0.0
    nu = sunlit_fraction_of_state(x, elements, light)
    if nu <= 0.0 or nu >= 1.0:
        return nu
    if elements == 1:
        genl.position_mee(x, P, Px, Pxx)
    else:
        genl.position_kepler(x, P, Px, Pxx)
    if light[0] == SHADOW_CYLINDRICAL:
        genl.sunlit_cylindrical(P, light, val, G, Hs)
    else:
        _conical_derivatives(P, light, G, Hs)
    chain_scalar(G, Hs, Px, Pxx, gx[:6], Hx[:6, :6])
    return nu


@njit(cache=True)
def chain_scalar(g, h, Q, QQ, G, H):
    """Gradient ``G (n,)`` and Hessian ``H (n, n)`` of ``phi(q(x))`` from ``phi``'s gradient
    ``g (m,)`` and Hessian ``h (m, m)`` at ``q`` and ``q``'s Jacobian ``Q (m, n)`` and Hessians
    ``QQ (m, n, n)`` at ``x``."""
    m, n = Q.shape
    for i in range(n):
        acc = 0.0
        for a in range(m):
            acc += g[a] * Q[a, i]
        G[i] = acc
        for j in range(i, n):
            acc = 0.0
            for a in range(m):
                acc += g[a] * QQ[a, i, j]
                for b in range(m):
                    acc += h[a, b] * Q[a, i] * Q[b, j]
            H[i, j] = acc
            H[j, i] = acc


@njit(cache=True)
def _conical_derivatives(P, light, G, Hs):
    """Gradient ``G (3,)`` and Hessian ``Hs (3, 3)`` of the smoothed conical fraction w.r.t. the
    position ``P``: the generated fraction of ``q = (a, b, c)`` chained with the generated
    ``q(P)``."""
    q = np.empty(3)
    Q = np.empty((3, 3))
    QQ = np.empty((3, 3, 3))
    genl.conical_geometry(P, light, q, Q, QQ)
    val = np.empty(1)
    g = np.empty(3)
    h = np.empty((3, 3))
    genl.conical_fraction(q, light[1], val, g, h)
    chain_scalar(g, h, Q, QQ, G, Hs)


@njit(cache=True)
def _compose_in_light(nu, gx, Hx, u, Jf, Hf, second, J, H):
    """Derivatives of ``F(x, u) = f(x, nu(x) u)`` from those of ``f`` at ``(x, nu u)`` (``Jf``,
    ``Hf``) and of ``nu`` (``gx``, ``Hx``), all 7 rows."""
    for i in range(NX):
        fu_u = 0.0
        for j in range(NU):
            fu_u += Jf[i, NX + j] * u[j]
        for a in range(NX):
            J[i, a] = Jf[i, a] + fu_u * gx[a]
        for b in range(NU):
            J[i, NX + b] = Jf[i, NX + b] * nu
        if not second:
            continue
        huu_u = np.zeros(NU)
        for b in range(NU):
            for j in range(NU):
                huu_u[b] += Hf[i, NX + j, NX + b] * u[j]
        uhu = 0.0
        for b in range(NU):
            uhu += huu_u[b] * u[b]
        hxu = np.zeros(NX)
        for a in range(NX):
            for j in range(NU):
                hxu[a] += Hf[i, a, NX + j] * u[j]
        for a in range(NX):
            for b in range(NX):
                H[i, a, b] = (Hf[i, a, b] + hxu[a] * gx[b] + hxu[b] * gx[a] + uhu * gx[a] * gx[b]
                              + fu_u * Hx[a, b])
            for b in range(NU):
                v = nu * Hf[i, a, NX + b] + nu * huu_u[b] * gx[a] + Jf[i, NX + b] * gx[a]
                H[i, a, NX + b] = v
                H[i, NX + b, a] = v
        for a in range(NU):
            for b in range(NU):
                H[i, NX + a, NX + b] = nu * nu * Hf[i, NX + a, NX + b]


@njit(cache=True)
def light_scratch(lit):
    """Scratch arrays of the shadow's :func:`stage_rhs_derivatives` (of size 0 when not ``lit``: a stage
    without a shadow allocates nothing it does not use)."""
    n = 1 if lit else 0
    return (np.empty(NU * n), np.zeros((NX * n, NZ)), np.zeros((NX * n, NZ, NZ)), np.zeros(NX * n),
            np.zeros((NX * n, NX)), np.empty(3 * n), np.empty((3 * n, 6)), np.empty((3 * n, 6, 6)),
            np.empty(3 * n), np.empty((3 * n, 3)), np.empty(n))


@njit(cache=True)
def derivative_workspace():
    """Scratch arrays of :func:`stage_derivatives_into`: one set per thread, so that no memory
    is allocated per stage (allocating them took about a tenth of the first-order pass, and
    allocation serialises numba's threads)."""
    return (light_scratch(False), np.empty(NX), np.empty((NX, NZ)), np.empty((NX, NZ, NZ)),
            np.empty(NX), np.empty((NX, NZ)), np.empty((NX, NZ, NZ)),
            np.empty(NX), np.empty((NX, NZ)), np.empty((NX, NZ, NZ)), np.empty((NZ, NZ)),
            np.empty(NX), np.empty((NX, NZ)), np.empty((NX, NZ, NZ)), np.empty((4, NX)),
            np.empty((NX, NZ)), np.empty((NX, NZ, NZ)))


@njit(cache=True)
def _stage_derivatives_one(x, u, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz, variant,
                           exact_values=True):
    """:func:`stage_derivatives_into` with its own scratch space (convenient, not for hot loops)."""
    stage_derivatives_into(x, u, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz, variant,
                           exact_values, derivative_workspace())


@njit(cache=True)
def stage_derivatives_into(x, u, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz, variant,
                           exact_values, work):
    """Exact derivatives of ``n_sub`` RK4 steps from ``(x, u)``: ``xn (7,)``, ``Fz (7, 10)``,
    ``Fzz (7, 10, 10)`` (the latter only if ``second``); ``light``: the stage's light row;
    ``variant``: the problem's :mod:`ddp_baseline.variants` instance (its shadow that of ``light``);
    ``work``: :func:`derivative_workspace`.

    With ``exact_values`` the RK values come from orbit_env's RHS, so ``xn`` is the stage
    map's bit for bit; without, from the generated RHS that comes with the Jacobian (the same
    equations, equal to round-off), which saves an RHS evaluation at every RK point.

    The sensitivities of an RK point ``y`` w.r.t. ``z = (x_k, u_k)`` are ``W = [Y; 0 I]``
    (the control is constant over the stage), so ``W' H W`` is formed from ``Y`` alone; the
    mass row's Hessian lives in the control block and its Jacobian has no state part, so it
    adds ``H_6`` as it is; the symmetric second-order sensitivities are carried as their
    upper triangle (``j <= l``) and mirrored once at the end. In a shadow the sunlit fraction
    depends on the state, so the mass row is then treated like the others.
    """
    h = dt / n_sub
    lit = light[0] != 0.0
    dark, F, J, H, y, Y, YY, kp, Kp, KKp, T, s, S, SS, kst, Sacc, SSacc = work
    # a shadow's scratch starts from zeros at every stage; without one it is empty
    scratch = light_scratch(True) if lit else dark
    uw = scratch[0]
    for i in range(NX):
        s[i] = x[i]
        kp[i] = 0.0
        for j in range(NZ):
            S[i, j] = 1.0 if i == j else 0.0
            Kp[i, j] = 0.0
    if second:
        SS[:, :, :] = 0.0
        KKp[:, :, :] = 0.0
    m = NX - 1  # the mass row
    rows = NX if lit else m  # the rows whose second-order terms are chained in general
    for sub in range(n_sub):
        _copy2(S, Sacc)
        if second:
            _copy3(SS, SSacc)
        for st in range(4):
            # the first RK point is the stage's start: W = I and YY = 0, so the chain rule
            # is the identity (the same numbers, none of the products)
            start = sub == 0 and st == 0
            c = _RK_C[st] * h
            for i in range(NX):
                y[i] = s[i] + c * kp[i]
            for i in range(NX):
                for j in range(NZ):
                    Y[i, j] = S[i, j] + c * Kp[i, j]
            if second:
                for i in range(NX):
                    for j in range(NZ):
                        for l in range(j, NZ):
                            YY[i, j, l] = SS[i, j, l] + c * KKp[i, j, l]
            stage_rhs_derivatives(variant, y, u, elements, j2c, cmass, light, second, F, J, H, scratch)
            if exact_values:
                # the value itself from orbit_env's RHS, so x_next is rk4_stage's bit for bit
                rhs_in_light(y, u, elements, frame, j2c, cmass, light, uw, kp)
            else:
                _copy1(F, kp)
            for i in range(NX):
                kst[st, i] = kp[i]
            if start:
                _copy2(J, Kp)
                if second:
                    for i in range(NX):
                        for j in range(NZ):
                            for l in range(j, NZ):
                                KKp[i, j, l] = H[i, j, l]
            else:
                _chain_first(J, Y, Kp)
            if second and not start:
                for i in range(rows):
                    # T = H_i W, W = [Y; 0 I]
                    for a in range(NZ):
                        for l in range(NZ):
                            acc = 0.0
                            for b in range(NX):
                                acc += H[i, a, b] * Y[b, l]
                            if l >= NX:
                                acc += H[i, a, l]
                            T[a, l] = acc
                    # KK_i = W' T + J_x,i YY (upper triangle)
                    for j in range(NZ):
                        for l in range(j, NZ):
                            acc = 0.0
                            for a in range(NX):
                                acc += Y[a, j] * T[a, l]
                            if j >= NX:
                                acc += T[j, l]
                            for q in range(NX):
                                acc += J[i, q] * YY[q, j, l]
                            KKp[i, j, l] = acc
                if not lit:
                    for j in range(NZ):
                        for l in range(j, NZ):
                            KKp[m, j, l] = H[m, j, l]
            wgt = _RK_W[st] * h
            for i in range(NX):
                for j in range(NZ):
                    Sacc[i, j] += wgt * Kp[i, j]
            if second:
                for i in range(NX):
                    for j in range(NZ):
                        for l in range(j, NZ):
                            SSacc[i, j, l] += wgt * KKp[i, j, l]
        for i in range(NX):
            s[i] += h / 6.0 * (kst[0, i] + 2.0 * kst[1, i] + 2.0 * kst[2, i] + kst[3, i])
        _copy2(Sacc, S)
        if second:
            _copy3(SSacc, SS)
        kp[:] = 0.0
        Kp[:, :] = 0.0
        if second:
            KKp[:, :, :] = 0.0
    for i in range(NX):
        xn[i] = s[i]
    _copy2(S, Fz)
    if second:
        for i in range(NX):
            for j in range(NZ):
                for l in range(j, NZ):
                    Fzz[i, j, l] = SS[i, j, l]
                    Fzz[i, l, j] = SS[i, j, l]


@njit(cache=True)
def _chain_first(J, Y, K):
    """First-order chain rule at an RK point: ``K = J_x Y + J_u [0 I]``."""
    for i in range(NX):
        for j in range(NZ):
            acc = 0.0
            for q in range(NX):
                acc += J[i, q] * Y[q, j]
            if j >= NX:
                acc += J[i, j]
            K[i, j] = acc


@njit(cache=True)
def _copy1(src, dst):
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True)
def _copy2(src, dst):
    # element by element: an array assignment would compile numba's shape-mismatch error
    # formatting into every kernel (seconds of compilation for a message never raised)
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@njit(cache=True)
def _copy3(src, dst):
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            for k in range(src.shape[2]):
                dst[i, j, k] = src[i, j, k]


@njit(cache=True, parallel=True)
def _stage_derivatives_batch(xs, us, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz, variant,
                             exact_values, n_chunks):
    n = us.shape[0]
    for c in prange(n_chunks):
        work = derivative_workspace()
        for k in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            stage_derivatives_into(
                xs[k], us[k], dt, n_sub, elements, frame, j2c, cmass, light[k], second, xn[k], Fz[k], Fzz[k],
                variant, exact_values, work,
            )


def stage_derivatives_at(variant, x, u, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz):
    """:func:`_stage_derivatives_one` of ``variant`` (in compiled code an ``overload``): with
    :data:`~ddp_baseline.variants.NO_REEXPANSION` it is an error, and compiled it links none of
    the derivatives (a backward sweep that never re-expands the stage map passes it)."""
    if isinstance(variant, NoReexpansion):
        raise ValueError("a sweep without re-expansion was asked to re-expand the stage map")
    _stage_derivatives_one(x, u, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz, variant)


@overload(stage_derivatives_at, jit_options={"cache": True})
def _stage_derivatives_at(variant, x, u, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz):
    if variant.instance_class is NoReexpansion:
        def refused(variant, x, u, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz):
            raise ValueError("a sweep without re-expansion was asked to re-expand the stage map")
        return refused

    def derivatives(variant, x, u, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz):
        _stage_derivatives_one(x, u, dt, n_sub, elements, frame, j2c, cmass, light, second, xn, Fz, Fzz, variant)
    return derivatives


@dataclass(frozen=True)
class StageDerivatives:
    """Derivatives of the stage map at every stage of a trajectory (adimensional).

    Attributes:
        x_next: ``F(x_k, u_k)``, ``(N, 7)``.
        fz: ``dF/dz``, ``(N, 7, 10)``, ``z = (x_k, u_k)``: ``fz[..., :7]`` is ``f_x``,
            ``fz[..., 7:]`` is ``f_u``.
        fzz: ``d^2F/dz^2``, ``(N, 7, 10, 10)``, or ``None`` (Gauss-Newton / first order).
    """

    x_next: np.ndarray
    fz: np.ndarray
    fzz: np.ndarray | None


def stage_variant(stage_map: StageMap):
    """The :mod:`ddp_baseline.variants` instance of ``stage_map``'s element set, frame and shadow."""
    return derivative_variant(stage_map.elements, stage_map.frame, stage_map.has_shadow)


def fastest_angular_rate(states: np.ndarray, elements: str) -> float:
    """The largest ``h / r^2`` (the angular rate at the pericentre, adimensional) over the
    osculating orbits of ``states`` ``(N, 7)`` in ``elements`` (``"mee"`` or ``"kepler"``)."""
    x = np.asarray(states, dtype=float)
    if elements == "mee":
        p, e = x[:, 0], np.hypot(x[:, 1], x[:, 2])
    else:
        p, e = x[:, 0] * (1.0 - x[:, 1] ** 2), x[:, 1]
    return float(np.max((1.0 + e) ** 2 / np.abs(p) ** 1.5))


def hessian_substeps(stage_map: StageMap, states: np.ndarray, step_rad: float) -> int:
    """RK4 steps of a stage for its second derivatives: the fewest spanning at most
    ``step_rad`` at the fastest angular rate of ``states`` (:func:`fastest_angular_rate`);
    0 (exact) for ``step_rad = 0`` or when that is not fewer than the map's own
    (:attr:`ddp_baseline.DDPOptions.hessian_step_rad`)."""
    if step_rad <= 0.0:
        return 0
    rate = fastest_angular_rate(states, stage_map.elements)
    if not math.isfinite(rate):
        return 0  # non-finite states: the exact pass reports them
    steps = math.ceil(stage_map.dt * rate / step_rad)
    return max(1, steps) if steps < stage_map.n_substeps else 0


def stage_derivatives(
    stage_map: StageMap, states: np.ndarray, controls: np.ndarray, second_order: bool = True,
    stages: np.ndarray | None = None, hessian_substeps: int = 0, exact_x_next: bool = True,
) -> StageDerivatives:
    """Exact first (and second) derivatives of the stage map of ``stage_map`` at every stage.

    Args:
        stage_map: The discrete dynamics (the environment's).
        states: ``(N, 7)`` or ``(N+1, 7)`` adimensional states; row ``k`` is the stage start.
        controls: ``(N, 3)`` adimensional controls in ``stage_map.frame``.
        second_order: Also compute ``fzz`` (full DDP); ``False`` for Gauss-Newton.
        stages: The stage index of each row (with a shadow the map depends on it); default
            ``0 .. N-1``.
        hessian_substeps: With ``second_order``, take ``fzz`` over this many RK4 steps of
            the stage instead of the map's ``n_substeps`` (0, or not fewer: the exact
            ``fzz``). ``x_next`` and ``fz`` stay exact; ``fzz`` is then that of a coarser
            integration of the same stage, a Hessian approximation (see
            :attr:`ddp_baseline.DDPOptions.hessian_step_rad`).
        exact_x_next: ``x_next`` from orbit_env's RHS, the stage map's bit for bit; ``False``
            integrates the generated RHS that comes with the Jacobian instead (the same
            equations, equal to round-off) and saves an RHS evaluation per RK point: for a
            caller that has the states already (the solver, from its own rollout).

    Returns:
        :class:`StageDerivatives`, batched over the ``N`` stages (numba, parallel).
    """
    us = np.ascontiguousarray(controls, dtype=float)
    n = us.shape[0]
    xs = np.ascontiguousarray(np.asarray(states, dtype=float)[:n])
    light = np.ascontiguousarray(stage_map.light[:n] if stages is None else stage_map.light[np.asarray(stages)])
    coarse = bool(second_order) and 0 < hessian_substeps < stage_map.n_substeps

    def batch(n_sub: int, second: bool, exact: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        xn = np.empty((n, NX))
        fz = np.empty((n, NX, NZ))
        fzz = np.empty((n, NX, NZ, NZ)) if second else np.empty((n, 1, 1, 1))
        _stage_derivatives_batch(
            xs, us, stage_map.dt, n_sub, element_code(stage_map.elements), frame_code(stage_map.frame),
            stage_map.j2_coefficient, stage_map.mass_flow, light, second, xn, fz, fzz, stage_variant(stage_map),
            exact, parallel_chunks(n),
        )
        return xn, fz, fzz

    xn, fz, fzz = batch(stage_map.n_substeps, bool(second_order) and not coarse, bool(exact_x_next))
    if coarse:
        fzz = batch(int(hessian_substeps), True, False)[2]  # its x_next is not returned
    return StageDerivatives(xn, fz, fzz if second_order else None)


# ------------------------------------------------------------------------------------------
# Cost and constraints
# ------------------------------------------------------------------------------------------


def cost_scale_N2s(scenario: Scenario) -> float:
    """``J_scale`` [N^2 s]: ``tof |u_nom|^2``, else ``tof u_max^2``, else ``tof * 1 N^2``."""
    nominal = float(np.dot(scenario.nominal_thrust_N, scenario.nominal_thrust_N))
    if nominal > 0.0:
        return scenario.tof_s * nominal
    if scenario.u_max_N is not None:
        return scenario.tof_s * scenario.u_max_N**2
    return scenario.tof_s


def impulse_scale_Ns(scenario: Scenario) -> float:
    """``I_scale`` [N s]: ``tof |u_nom|``, else ``tof u_max``, else ``tof * 1 N``."""
    nominal = float(np.linalg.norm(scenario.nominal_thrust_N))
    if nominal > 0.0:
        return scenario.tof_s * nominal
    if scenario.u_max_N is not None:
        return scenario.tof_s * scenario.u_max_N
    return scenario.tof_s


@dataclass(frozen=True)
class Problem:
    """One discrete optimal-control problem (adimensional), independent of the solver.

    ``min_u  w sum_k l(u_k)  s.t.  x_{k+1} = F(x_k, u_k),  x_N[idx] = target[idx],
    |u_k| <= u_max``, with ``l(u) = |u|^2`` (energy, ``smoothing = inf``) or the smoothed
    propellant ``sqrt(|u|^2 + s^2) - s`` (``s = smoothing``; :meth:`propellant`).

    Attributes:
        stage_map: The discrete dynamics.
        x0: Initial state ``(7,)``.
        target: Target state ``(7,)`` (entries outside ``idx`` are ignored).
        idx: Constrained state indices, e.g. ``(0, 1, 2, 3, 4)`` or ``(0, ..., 5)``.
        n_stages: ``N``.
        weight: ``w`` (adimensional cost per unit ``|u|^2``).
        u_max: Thrust bound in units of ``u_ref``, or ``inf``.
        cost_scale_N2s: ``J_scale`` [N^2 s]: ``cost_N2s = J * J_scale`` (energy).
        impulse_scale_Ns: ``I_scale`` [N s]: the impulse ``sum |u_k| dt = J * I_scale`` as the
            smoothing goes to 0 (propellant).
        smoothing: ``s`` of the smoothed propellant (units of ``u_ref``), ``inf`` for the energy.
    """

    stage_map: StageMap
    x0: np.ndarray
    target: np.ndarray
    idx: tuple[int, ...]
    n_stages: int
    weight: float
    u_max: float
    cost_scale_N2s: float
    impulse_scale_Ns: float = math.nan
    smoothing: float = math.inf

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, elements: str, idx: tuple[int, ...], target: np.ndarray,
        x0: np.ndarray, frame: str = "tnh",
    ) -> "Problem":
        stage_map = StageMap.from_scenario(scenario, elements, frame)
        ref = stage_map.reference
        scale = cost_scale_N2s(scenario)
        return cls(
            stage_map=stage_map,
            x0=np.asarray(x0, dtype=float),
            target=np.asarray(target, dtype=float),
            idx=tuple(int(i) for i in idx),
            n_stages=scenario.n_stages,
            weight=scenario.stage_duration_s * ref.force_N**2 / scale,
            u_max=(scenario.u_max_N / ref.force_N) if scenario.u_max_N is not None else math.inf,
            cost_scale_N2s=scale,
            impulse_scale_Ns=impulse_scale_Ns(scenario),
        )

    def propellant(self, smoothing: float) -> "Problem":
        """The same transfer minimising the propellant, ``|u|`` smoothed by ``smoothing`` (units
        of ``u_ref``, > 0): ``w = dt_s u_ref / I_scale`` (module doc)."""
        from dataclasses import replace

        if not smoothing > 0.0:
            raise ValueError(f"smoothing must be > 0, got {smoothing}")
        sm = self.stage_map
        return replace(self, weight=sm.dt * sm.reference.time_s * sm.reference.force_N / self.impulse_scale_Ns,
                       smoothing=float(smoothing))

    @property
    def physical_cost_scale(self) -> float:
        """``J`` times this is the physical cost: ``J_scale`` [N^2 s] for the energy, ``I_scale``
        [N s] for the propellant."""
        return self.cost_scale_N2s if self.smoothing == math.inf else self.impulse_scale_Ns

    def with_target(self, target: np.ndarray, idx: tuple[int, ...] | None = None) -> "Problem":
        """A copy with another target (and constrained set)."""
        from dataclasses import replace

        return replace(self, target=np.asarray(target, dtype=float),
                       idx=self.idx if idx is None else tuple(idx))

    def rollout(self, controls: np.ndarray) -> np.ndarray:
        """States ``(N+1, 7)`` under controls ``(N, 3)`` (orbit_env's own rollout)."""
        return self.stage_map.rollout(self.x0, controls)

    def cost(self, controls: np.ndarray) -> float:
        """``J = w sum_k l(u_k)`` (the class doc)."""
        if self.smoothing == math.inf:
            return float(self.weight * np.sum(np.square(controls)))
        squares = np.sum(np.square(controls), axis=1)
        # sqrt(|u|^2 + s^2) - s without cancellation where |u| << s
        return float(self.weight * np.sum(squares / (np.sqrt(squares + self.smoothing**2) + self.smoothing)))

    def constraint(self, x_final: np.ndarray) -> np.ndarray:
        """``psi = x_N[idx] - target[idx]``, ``(nc,)``."""
        i = list(self.idx)
        return np.asarray(x_final, dtype=float)[i] - self.target[i]

    def constraint_jacobian(self) -> np.ndarray:
        """``d psi / d x_N``, ``(nc, 7)`` (a selection matrix)."""
        out = np.zeros((len(self.idx), NX))
        out[np.arange(len(self.idx)), list(self.idx)] = 1.0
        return out
