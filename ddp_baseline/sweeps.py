"""Numba kernels of the DDP solver: the backward sweep (eqs. (9)-(11)) and the forward pass.

Notation. The value function of stage ``k`` is expanded in the state and multiplier
variations, ``V_k(x_bar + dx, b + db) ~ V + Vx dx + Vb db + 1/2 dx' Vxx dx + dx' Vxb db +
1/2 db' Vbb db``. The paper's matrices are ``P = Vxx / 2``, ``Q = Vx``, ``S = Vxb``,
``R = Vbb / 2``, ``Z = Vb`` (eq. (10)), and its ``A .. K`` of eq. (11) are halves/transposes
of the ``Q``-function blocks used here: ``A = Qxx / 2``, ``B = Qux``, ``C = Quu / 2``,
``D = Qu'``, ``E = Qx'``, ``H = Qxb``, ``K = Qub``. With ``Quu`` regularised to
``Quu + mu I`` the control law is ``du = alpha + beta dx + gamma db`` (eq. (8)) with
``alpha = -Quu^-1 Qu``, ``beta = -Quu^-1 Qux``, ``gamma = -Quu^-1 Qub``, and the recursions
(9) are the ``V`` updates below (written in the form that stays exact when ``Quu`` is
regularised).

Running cost ``weight l(u)``: the energy ``l = |u|^2`` (``smoothing = inf``), or the smoothed
propellant ``l = sqrt(|u|^2 + s^2) - s`` (``smoothing = s > 0``), ``|u|`` less at most ``s``.
The smoothed norm is nearly linear away from ``|u| ~ s``, so Newton's step from a coasting
stage (``s << |u|``, little curvature along ``u``) overshoots far through ``u = 0``: where it
would reverse the thrust, the stage's feed-forward minimises the stage model with the *exact*
cost instead, and the gains come from the expansion about that minimiser
(:func:`_propellant_model`).

Control bound ``|u_bar + du| <= u_max``: where the unconstrained step leaves the ball the
feed-forward solves the stage QP on the ball exactly (trust-region form:
``(Quu + 2 lam I) (u_bar + alpha) = Quu u_bar - Qu`` with ``lam >= 0`` found by bisection so
that ``|u_bar + alpha| = u_max``), the gains use ``Quu + 2 lam I`` projected on the tangent
plane of the sphere at ``u_bar + alpha`` (:func:`_project_gains`), and the value update uses
the Lagrangian's ``Quu + 2 lam I``.

A *held* sweep (``pinned`` stages given; the solver tries one after a rejected step) also
holds on the sphere the pinned stages whose nominal control is on it: their feed-forward and
gains are the stage QP's restricted to the tangent plane at ``u_bar`` (with the sphere's
curvature ``2 lam`` from the gradient ``Qu + Qub db_hold``), every stage whose nominal
control is on the sphere gets its gains along the sphere at ``u_bar`` (not at a ball step's
end point), and the restriction is the stage QP's own (``M``-oblique) projection. Without it
the multiplier step pushes such stages outward at every step length of the line search, the
forward pass clips that to first order, and the predicted constraint step is lost.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from orbit_env.stage_map import WORK_ROWS, rk4_stage_work

from .model import stage_derivatives_at

#: Backward-pass return codes.
BACKWARD_OK = 0
BACKWARD_NOT_PD = 1
#: Forward-pass return codes.
FORWARD_OK = 0
FORWARD_NOT_FINITE = 1
FORWARD_INVALID_ORBIT = 2


@njit(cache=True)
def _cholesky(A, L):
    """Cholesky of a small SPD matrix into ``L``; returns False if not positive definite."""
    n = A.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for q in range(j):
                s -= L[i, q] * L[j, q]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def _chol_solve(L, B, X):
    """Solves ``L L' X = B`` (``B`` 2-D) into ``X``."""
    n = L.shape[0]
    m = B.shape[1]
    for c in range(m):
        for i in range(n):
            s = B[i, c]
            for q in range(i):
                s -= L[i, q] * X[q, c]
            X[i, c] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = X[i, c]
            for q in range(i + 1, n):
                s -= L[q, i] * X[q, c]
            X[i, c] = s / L[i, i]


@njit(cache=True)
def _all_finite(a):
    """Whether every entry of ``a`` (any shape) is finite."""
    for v in a.ravel():
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def _regularise(Quu, mu, eig_floor, M, L):
    """``M = clamp(Quu) + mu I``; ``clamp`` raises eigenvalues below ``eig_floor`` to it.

    ``L (nu, nu)`` is a workspace: a Cholesky factor of ``Quu - eig_floor I`` proves every
    eigenvalue above the floor (the common case) without the eigendecomposition.
    """
    nu = Quu.shape[0]
    done = False
    if eig_floor > 0.0:
        for i in range(nu):
            for j in range(nu):
                M[i, j] = Quu[i, j]
            M[i, i] -= eig_floor
        if not _cholesky(M, L):  # an eigenvalue at or below the floor
            w, V = np.linalg.eigh(Quu)
            if w[0] < eig_floor:
                for i in range(nu):
                    if w[i] < eig_floor:
                        w[i] = eig_floor
                for i in range(nu):
                    for j in range(nu):
                        s = 0.0
                        for q in range(nu):
                            s += V[i, q] * w[q] * V[j, q]
                        M[i, j] = s
                done = True
    if not done:
        for i in range(nu):
            for j in range(nu):
                M[i, j] = Quu[i, j]
    for i in range(nu):
        M[i, i] += mu


@njit(cache=True)
def _mm(A, B, C):
    """``C = A B`` by loops (``A``, ``B`` possibly transposed views): for these small blocks a
    BLAS call costs more than its arithmetic."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            acc = 0.0
            for q in range(A.shape[1]):
                acc += A[i, q] * B[q, j]
            C[i, j] = acc


@njit(cache=True)
def _mv(A, x, y):
    """``y = A x`` by loops (see :func:`_mm`)."""
    for i in range(A.shape[0]):
        acc = 0.0
        for q in range(A.shape[1]):
            acc += A[i, q] * x[q]
        y[i] = acc


@njit(cache=True)
def _vv(a, b):
    """``a' b`` by a loop (see :func:`_mm`)."""
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True)
def _q_expansion(fz, fzz, k, second, skip_zero, V, Vxx, Vxb, u, weight,
                 fx, fu, VxxFx, VxxFu, Qx, Qu, Qxx, Qux, Quu, Qxb, Qub):
    """The ``Q``-function blocks of one stage, expanded about the stage map ``fz[k]``, ``fzz[k]``.

    Writes into preallocated outputs (nothing is allocated).

    Args:
        fz: ``(K, nx, nz)`` stage-map Jacobians ``[fx fu]``, ``nz = nx + nu``.
        fzz: ``(K, nx, nz, nz)`` stage-map Hessians (read only if ``second``).
        k: The stage's index in ``fz`` and ``fzz``.
        second: Add the second-order dynamics terms ``sum_r V[r] fzz[k, r]`` (full DDP).
        skip_zero: In those terms, skip the rows ``r`` with ``V[r] == 0`` (the local expansion
            does, the global re-expansion adds every row).
        V: ``(nx,)`` next-stage value gradient at the point the stage map lands on.
        Vxx: ``(nx, nx)`` next-stage value Hessian.
        Vxb: ``(nx, nc)`` next-stage state-multiplier block.
        u: ``(nu,)`` control of the expansion point (running cost ``weight |u|^2``).
        weight: Running-cost weight.
        fx, fu: Workspaces ``(nx, nx)``, ``(nx, nu)``: the blocks of ``fz[k]`` on return.
        VxxFx, VxxFu: Workspaces ``(nx, nx)``, ``(nx, nu)``: ``Vxx fx``, ``Vxx fu`` on return.
        Qx, Qu, Qxx, Qux, Quu, Qxb, Qub: Outputs ``(nx,)``, ``(nu,)``, ``(nx, nx)``,
            ``(nu, nx)``, ``(nu, nu)`` (symmetrised, not regularised), ``(nx, nc)``, ``(nu, nc)``.
    """
    nx = fx.shape[0]
    nu = fu.shape[1]
    for i in range(nx):
        for j in range(nx):
            fx[i, j] = fz[k, i, j]
        for j in range(nu):
            fu[i, j] = fz[k, i, nx + j]
    _mv(fx.T, V, Qx)
    _mv(fu.T, V, Qu)
    for i in range(nu):
        Qu[i] += 2.0 * weight * u[i]
    _mm(Vxx, fx, VxxFx)
    _mm(Vxx, fu, VxxFu)
    _mm(fx.T, VxxFx, Qxx)
    _mm(fu.T, VxxFx, Qux)
    _mm(fu.T, VxxFu, Quu)
    if second:
        for r in range(nx):
            vr = V[r]
            if vr != 0.0 or not skip_zero:
                for i in range(nx):
                    for j in range(nx):
                        Qxx[i, j] += vr * fzz[k, r, i, j]
                for i in range(nu):
                    for j in range(nx):
                        Qux[i, j] += vr * fzz[k, r, nx + i, j]
                    for j in range(nu):
                        Quu[i, j] += vr * fzz[k, r, nx + i, nx + j]
    for i in range(nu):
        Quu[i, i] += 2.0 * weight
    for i in range(nu):
        for j in range(i):
            s = 0.5 * (Quu[i, j] + Quu[j, i])
            Quu[i, j] = s
            Quu[j, i] = s
    _mm(fx.T, Vxb, Qxb)
    _mm(fu.T, Vxb, Qub)


#: Relative width at which the bisection of :func:`_propellant_model` stops.
BISECTION_TOL = 1e-14


@njit(cache=True)
def _shifted_norm(M, g, kappa, S, L, v):
    """``|v|`` of ``v = -(M + kappa I)^-1 g`` (into ``v (nu, 1)``, ``g (nu, 1)``); ``-1`` when
    ``M + kappa I`` is not positive definite (``S, L (nu, nu)``: workspaces)."""
    nu = M.shape[0]
    for i in range(nu):
        for j in range(nu):
            S[i, j] = M[i, j]
        S[i, i] += kappa
    if not _cholesky(S, L):
        return -1.0
    _chol_solve(L, g, v)
    n2 = 0.0
    for i in range(nu):
        v[i, 0] = -v[i, 0]
        n2 += v[i, 0] * v[i, 0]
    return math.sqrt(n2)


@njit(cache=True)
def _smoothed_norm(w, weight, smoothing):
    """``weight (sqrt(|w|^2 + s^2) - s)``, as ``weight |w|^2 / (sqrt(|w|^2 + s^2) + s)`` (no
    cancellation where ``|w| << s``)."""
    w2 = 0.0
    for i in range(w.shape[0]):
        w2 += w[i] * w[i]
    return weight * w2 / (math.sqrt(w2 + smoothing * smoothing) + smoothing)


@njit(cache=True)
def _add_norm_expansion(Qu, Quu, w, weight, smoothing):
    """Adds the gradient ``weight w / r`` and the Hessian ``weight (I - w w' / r^2) / r`` of the
    smoothed norm ``weight (r - s)``, ``r = sqrt(|w|^2 + s^2)``, at ``w (nu,)`` to ``Qu``, ``Quu``."""
    nu = w.shape[0]
    r2 = smoothing * smoothing
    for i in range(nu):
        r2 += w[i] * w[i]
    r = math.sqrt(r2)
    for i in range(nu):
        Qu[i] += weight * w[i] / r
        for j in range(nu):
            Quu[i, j] += weight * ((1.0 if i == j else 0.0) - w[i] * w[j] / r2) / r


@njit(cache=True)
def _propellant_model(Quu, Qu, u, weight, smoothing, u_max, mu, eig_floor, held, M, Mt, L, g, v, w):
    """The stage model of the smoothed propellant cost: adds the cost's part to the dynamics'
    ``Qu (nu,)``, ``Quu (nu, nu)`` of the stage's ``Q`` expansion about the nominal control
    ``u``.

    The model is the cost's expansion about ``u`` (Newton), unless its regularised Newton
    step reverses the thrust (``(u + du)' u < 0``): the norm is nearly linear where ``|u| >>
    s``, so along ``u`` it has little curvature and the step of a falling thrust runs through
    ``u = 0``, to the far side of the ball. There the stage problem ``min_w Qu' (w - u) + 1/2
    (w - u)' (Quu + mu I) (w - u) + weight l(w)``, ``|w| <= u_max``, is solved exactly: its
    stationary points satisfy ``(Quu + mu I + kappa I) w = (Quu + mu I) u - Qu`` with ``kappa =
    weight / sqrt(|w|^2 + s^2)`` between ``weight / R`` (``R = sqrt(u_max^2 + s^2)``) and
    ``weight / s``, found by bisection, and the model is the cost's expansion about that
    minimiser ``w*`` with its gradient set so that the regularised Newton step is ``w* - u``.
    When ``|w(weight / R)| >= u_max`` the minimiser is on the sphere, where ``l`` equals
    ``|w|^2 / (2 R)`` up to a constant, in value and gradient: the model is that quadratic,
    which the sweep's ball step minimises on the sphere. A stage ``held`` on the sphere keeps
    the expansion about ``u``.

    Returns False when the model's Hessian plus ``mu I`` is not positive definite (more
    regularisation). ``M, Mt, L (nu, nu)``, ``g, v (nu, 1)``, ``w (nu,)``: workspaces.
    """
    nu = u.shape[0]
    for i in range(nu):
        for j in range(nu):
            M[i, j] = Quu[i, j]
        M[i, i] += mu
    for i in range(nu):  # the stage model's linear term in w: Qu - (Quu + mu I) u
        acc = Qu[i]
        for j in range(nu):
            acc -= M[i, j] * u[j]
        g[i, 0] = acc
    _add_norm_expansion(Qu, Quu, u, weight, smoothing)
    if held:
        return True
    # the Newton step of the expansion about u: -(Quu_model + mu I)^-1 Qu_model
    _regularise(Quu, mu, eig_floor, Mt, L)
    if not _cholesky(Mt, L):
        return False
    for i in range(nu):
        v[i, 0] = Qu[i]
    _chol_solve(L, v, v)
    turn = 0.0
    for i in range(nu):
        turn += (u[i] - v[i, 0]) * u[i]
    if turn >= 0.0:
        return True
    # a reversing step: the exact stage minimiser instead
    r_max = math.hypot(u_max, smoothing)
    k_low = weight / r_max
    k_high = weight / smoothing
    norm = _shifted_norm(M, g, k_low, Mt, L, v)
    if norm < 0.0:
        return False
    for i in range(nu):  # the dynamics' part again (to round-off)
        for j in range(nu):
            Quu[i, j] = M[i, j]
        Quu[i, i] -= mu
        acc = g[i, 0]
        for j in range(nu):
            acc += M[i, j] * u[j]
        Qu[i] = acc
    if norm >= u_max:
        for i in range(nu):
            Qu[i] += k_low * u[i]
            Quu[i, i] += k_low
        return True
    lo, hi = k_low, k_high  # F(kappa) = kappa - weight / r(w(kappa)): F(lo) < 0 <= F(hi)
    if lo <= 0.0:
        lo = k_high * 1e-300
    while hi - lo > BISECTION_TOL * hi:
        mid = math.sqrt(lo * hi)
        norm = _shifted_norm(M, g, mid, Mt, L, v)
        if norm < 0.0 or mid - weight / math.hypot(norm, smoothing) < 0.0:
            lo = mid
        else:
            hi = mid
    _shifted_norm(M, g, hi, Mt, L, v)
    for i in range(nu):
        w[i] = v[i, 0]
    _add_norm_expansion(Qu, Quu, w, weight, smoothing)
    _regularise(Quu, mu, eig_floor, M, L)
    for i in range(nu):  # the gradient whose regularised Newton step is w* - u
        acc = 0.0
        for j in range(nu):
            acc -= M[i, j] * (w[j] - u[j])
        Qu[i] = acc
    return True


@njit(cache=True)
def _q_workspace(nx, nu, nc):
    """The arrays :func:`_q_expansion` writes, in its argument order: the workspaces ``fx``
    ``(nx, nx)``, ``fu`` ``(nx, nu)``, ``VxxFx`` ``(nx, nx)``, ``VxxFu`` ``(nx, nu)`` and the
    outputs ``Qx`` ``(nx,)``, ``Qu`` ``(nu,)``, ``Qxx`` ``(nx, nx)``, ``Qux`` ``(nu, nx)``,
    ``Quu`` ``(nu, nu)``, ``Qxb`` ``(nx, nc)``, ``Qub`` ``(nu, nc)`` (uninitialised)."""
    return (np.empty((nx, nx)), np.empty((nx, nu)), np.empty((nx, nx)), np.empty((nx, nu)),
            np.empty(nx), np.empty(nu), np.empty((nx, nx)), np.empty((nu, nx)),
            np.empty((nu, nu)), np.empty((nx, nc)), np.empty((nu, nc)))


@njit(cache=True)
def _solve_gains(Quu, Qu, Qux, Qub, mu, eig_floor, M, Lc, rhs, sol):
    """Regularised Newton step of one stage: ``sol = -(clamp(Quu) + mu I)^-1 [Qu Qux Qub]``.

    Args:
        Quu, Qu, Qux, Qub: ``(nu, nu)``, ``(nu,)``, ``(nu, nx)``, ``(nu, nc)`` ``Q`` blocks.
        mu, eig_floor: Regularisation (see :func:`_regularise`).
        M: Output ``(nu, nu)``: the regularised ``Quu``.
        Lc: Output ``(nu, nu)``: its lower Cholesky factor.
        rhs: Output ``(nu, 1 + nx + nc)``: ``-[Qu Qux Qub]``.
        sol: Output ``(nu, 1 + nx + nc)``: ``[alpha beta gamma]`` (unconstrained).

    Returns:
        False (``rhs`` and ``sol`` untouched) if a ``Q`` block is not finite or ``M`` is not
        positive definite, else True.
    """
    nu = Quu.shape[0]
    nx = Qux.shape[1]
    nc = Qub.shape[1]
    if not (_all_finite(Quu) and _all_finite(Qu) and _all_finite(Qux) and _all_finite(Qub)):
        return False
    _regularise(Quu, mu, eig_floor, M, Lc)
    if not _cholesky(M, Lc):
        return False
    for i in range(nu):
        rhs[i, 0] = -Qu[i]
        for j in range(nx):
            rhs[i, 1 + j] = -Qux[i, j]
        for j in range(nc):
            rhs[i, 1 + nx + j] = -Qub[i, j]
    _chol_solve(Lc, rhs, sol)
    return True


@njit(cache=True)
def _shifted_solve(M, lam, g, Mt, Lc, v):
    """Solves ``(M + 2 lam I) v = g``; returns ``|v|^2``.

    ``M`` ``(nu, nu)``; ``g``, ``v`` ``(nu, 1)``; workspaces ``Mt``, ``Lc`` ``(nu, nu)`` hold the
    shifted matrix and its Cholesky factor on return.
    """
    nu = M.shape[0]
    for i in range(nu):
        for j in range(nu):
            Mt[i, j] = M[i, j]
        Mt[i, i] += 2.0 * lam
    _cholesky(Mt, Lc)
    _chol_solve(Lc, g, v)
    vn = 0.0
    for i in range(nu):
        vn += v[i, 0] ** 2
    return vn


#: Relative distance below the bound at which a nominal control counts as on it.
ON_SPHERE_TOL = 1e-9


@njit(cache=True)
def _on_sphere(u, u_max):
    """Whether the nominal control ``u (nu,)`` lies on the bound sphere (within
    :data:`ON_SPHERE_TOL`)."""
    s = 0.0
    for i in range(u.shape[0]):
        s += u[i] * u[i]
    return math.sqrt(s) >= u_max * (1.0 - ON_SPHERE_TOL)


@njit(cache=True)
def _project_gains(sol, w, Lc, z, first, oblique):
    """Restricts the columns ``sol[:, first:]`` of ``sol = -M^-1 rhs`` to the tangent plane
    of the sphere at ``w (nu, 1)``: the stage QP's solution with ``w' du = 0`` added,
    ``sol_c - M^-1 w (w' sol_c) / (w' M^-1 w)`` (``M = Lc Lc'``; workspace ``z (nu, 1)``;
    ``first``: 1 for the gains only, 0 for the feed-forward too). Returns False (``sol``
    untouched) when ``w' M^-1 w`` is not positive and finite.

    ``oblique``: the ``M``-oblique projection, the minimiser of the stage's quadratic model
    on the plane, so the value update and the multiplier step it feeds are the model's own
    (held sweeps); else the Euclidean one, ``M^-1 w`` replaced by ``w`` (plain sweeps, as the
    solver has always projected the ball step's gains).
    """
    nu = w.shape[0]
    if oblique:
        _chol_solve(Lc, w, z)
    else:
        for i in range(nu):
            z[i, 0] = w[i, 0]
    wz = 0.0
    for i in range(nu):
        wz += w[i, 0] * z[i, 0]
    if not (wz > 0.0 and math.isfinite(wz)):
        return False  # M not a usable positive definite matrix
    for c in range(first, sol.shape[1]):
        dot = 0.0
        for i in range(nu):
            dot += w[i, 0] * sol[i, c]
        for i in range(nu):
            sol[i, c] -= z[i, 0] * dot / wz
    return True


@njit(cache=True)
def _ball_multiplier(M, grad, u, u_max, g, v, Mt, Lc):
    """``lam >= 0`` of the stage QP ``min 1/2 du' M du + grad' du`` on the ball ``|u + du| <=
    u_max``: by bisection, ``v = (M + 2 lam I)^-1 (M u - grad)`` with ``|v| = u_max`` (``lam``
    ~ 0 when the unconstrained step stays inside). ``M`` ``(nu, nu)`` regularised ``Quu``;
    ``grad``, ``u`` ``(nu,)``; leaves ``M u - grad`` in ``g``, ``v`` in ``v`` (``(nu, 1)``) and
    the factor of ``M + 2 lam I`` in ``Lc`` (``Mt``, ``Lc`` workspaces ``(nu, nu)``)."""
    nu = M.shape[0]
    for i in range(nu):
        s = -grad[i]
        for j in range(nu):
            s += M[i, j] * u[j]
        g[i, 0] = s
    gn = 0.0
    for i in range(nu):
        gn += g[i, 0] ** 2
    lo = 0.0
    hi = math.sqrt(gn) / (2.0 * u_max) + 1e-300
    for _ in range(200):
        lam = 0.5 * (lo + hi)
        if math.sqrt(_shifted_solve(M, lam, g, Mt, Lc, v)) > u_max:
            lo = lam
        else:
            hi = lam
        if hi - lo <= 1e-15 * hi:
            break
    lam = hi
    _shifted_solve(M, lam, g, Mt, Lc, v)  # leaves the factor of M + 2 lam I in Lc
    return lam


@njit(cache=True)
def _ball_step(M, Qu, u, u_max, rhs, sol, g, v, Mt, Lc):
    """The stage QP on the ball ``|u + du| <= u_max`` (its unconstrained step leaves the ball).

    Finds ``lam`` (:func:`_ball_multiplier`), sets ``sol[:, 0] = v - u`` and the gain columns
    of ``sol`` to ``(M + 2 lam I)^-1 rhs`` (the caller restricts them to the sphere,
    :func:`_project_gains`); ``Lc`` holds the factor of ``M + 2 lam I`` on return.

    Args:
        M: ``(nu, nu)`` regularised ``Quu``.
        Qu: ``(nu,)``.
        u: ``(nu,)`` nominal control of the stage.
        u_max: Control-norm bound.
        rhs: ``(nu, 1 + nx + nc)`` ``-[Qu Qux Qub]`` (see :func:`_solve_gains`).
        sol: Output ``(nu, 1 + nx + nc)``: ``[alpha beta gamma]`` on the ball.
        g, v: Workspaces ``(nu, 1)``: ``M u - Qu`` and ``v`` on return.
        Mt, Lc: Workspaces ``(nu, nu)``.

    Returns:
        ``lam``.
    """
    nu = M.shape[0]
    lam = _ball_multiplier(M, Qu, u, u_max, g, v, Mt, Lc)
    _chol_solve(Lc, rhs, sol)
    for i in range(nu):
        sol[i, 0] = v[i, 0] - u[i]
    return lam


@njit(cache=True)
def _value_update(a, B, G, Qx, Qu, Qxx, Qux, Quu, Qxb, Qub, Vx, Vb, Vxx, Vxb, Vbb, work):
    """The value-function recursion (9) of one stage under ``du = a + B dx + G db``, in place.

    Overwrites ``Vx (nx,)``, ``Vxx (nx, nx)`` and ``Vxb (nx, nc)`` with the stage's own (from
    its ``Q`` blocks, which already hold the next stage's), adds the stage's terms to ``Vb
    (nc,)`` and ``Vbb (nc, nc)``, and returns ``(a' Qu, 1/2 a' Quu a)``. The form is the one
    that stays exact for a regularised ``Quu`` (``Quu a`` is not assumed to be ``-Qu``).
    ``work`` (:func:`_value_workspace`) holds the products, so the sweep allocates nothing
    per stage.
    """
    Qa, QB, QG, vx1, vx2, vx3, vb1, vb2, vb3, xx1, xx2, xx3, xb1, xb2, xb3, bb1, bb2, bb3 = work
    nx = Vx.shape[0]
    nc = Vb.shape[0]
    _mv(Quu, a, Qa)
    _mm(Quu, B, QB)
    _mm(Quu, G, QG)
    dv1 = _vv(a, Qu)
    dv2 = 0.5 * _vv(a, Qa)
    _mv(B.T, Qa, vx1)
    _mv(B.T, Qu, vx2)
    _mv(Qux.T, a, vx3)
    _mv(G.T, Qa, vb1)
    _mv(G.T, Qu, vb2)
    _mv(Qub.T, a, vb3)
    _mm(B.T, QB, xx1)
    _mm(B.T, Qux, xx2)
    _mm(Qux.T, B, xx3)
    _mm(B.T, QG, xb1)
    _mm(B.T, Qub, xb2)
    _mm(Qux.T, G, xb3)
    _mm(G.T, QG, bb1)
    _mm(G.T, Qub, bb2)
    _mm(Qub.T, G, bb3)
    for i in range(nx):
        Vx[i] = Qx[i] + vx1[i] + vx2[i] + vx3[i]
    for i in range(nc):
        Vb[i] = Vb[i] + vb1[i] + vb2[i] + vb3[i]
    for i in range(nx):
        for j in range(nx):
            xx1[i, j] = Qxx[i, j] + xx1[i, j] + xx2[i, j] + xx3[i, j]
    for i in range(nx):
        for j in range(nx):
            Vxx[i, j] = 0.5 * (xx1[i, j] + xx1[j, i])
        for j in range(nc):
            Vxb[i, j] = Qxb[i, j] + xb1[i, j] + xb2[i, j] + xb3[i, j]
    for i in range(nc):
        for j in range(nc):
            bb1[i, j] = Vbb[i, j] + bb1[i, j] + bb2[i, j] + bb3[i, j]
    for i in range(nc):
        for j in range(nc):
            Vbb[i, j] = 0.5 * (bb1[i, j] + bb1[j, i])
    return dv1, dv2


@njit(cache=True)
def _value_workspace(nx, nu, nc):
    """The products :func:`_value_update` writes, in its unpacking order."""
    return (np.empty(nu), np.empty((nu, nx)), np.empty((nu, nc)),
            np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nc), np.empty(nc), np.empty(nc),
            np.empty((nx, nx)), np.empty((nx, nx)), np.empty((nx, nx)),
            np.empty((nx, nc)), np.empty((nx, nc)), np.empty((nx, nc)),
            np.empty((nc, nc)), np.empty((nc, nc)), np.empty((nc, nc)))


@njit(cache=True)
def backward_sweep(fz, fzz, second, ubar, weight, smoothing, u_max, pinned, db_hold, vx_n, vxx_n, vxb_n, psi, mu, eig_floor,
                   alpha, beta, gamma, value0, vxb_stage, vbb_stage,
                   glob, xbar, dt, n_sub, elements, frame, j2c, cmass, light, variant):
    """The backward sweep over all stages (sequential, in numba).

    Args:
        fz: ``(N, nx, nz)`` stage-map Jacobians, ``nz = nx + nu``.
        fzz: ``(N, nx, nz, nz)`` stage-map Hessians (read only if ``second``).
        second: Include the second-order dynamics terms (full DDP) or not (Gauss-Newton).
        ubar: ``(N, nu)`` nominal controls.
        weight, smoothing: The running cost ``weight l(u)`` (module doc): the energy
            ``weight |u|^2`` for ``smoothing = inf``, else the smoothed propellant.
        u_max: Control-norm bound (``inf``: none).
        pinned: ``(N,)`` bool: the stages to hold on the sphere (where their nominal
            control is on it); any set makes this a held sweep (module doc;
            :func:`ddp_baseline.solver.pinned_stages` decides which).
        db_hold: ``(nc,)`` the multiplier step that holds them (from the sweep before): their
            bound multiplier is the ball QP's with the gradient ``Qu + Qub db_hold``.
        vx_n: ``(nx,)`` terminal ``Vx = dpsi/dx' (b + c psi)``.
        vxx_n: ``(nx, nx)`` terminal ``Vxx = c dpsi/dx' dpsi/dx`` (``c`` the augmented-Lagrangian
            penalty; 0 for the paper's plain multiplier form).
        vxb_n: ``(nx, nc)`` terminal ``Vxb = dpsi/dx'``.
        psi: ``(nc,)`` terminal constraint values (terminal ``Vb``).
        mu: Regularisation added to ``Quu`` (all stages).
        eig_floor: If > 0, the eigenvalues of each stage's ``Quu`` are first raised to at least
            this value (per-stage eigenvalue clamping; stages with a positive definite ``Quu``
            above the floor are untouched).
        alpha, beta, gamma: Outputs ``(N, nu)``, ``(N, nu, nx)``, ``(N, nu, nc)``.
        value0: Output ``(2 + nc + nc * nc,)``: ``dV1, dV2`` (expected cost change terms
            ``alpha' Qu`` and ``1/2 alpha' Quu alpha`` summed), ``Vb`` and ``Vbb`` at stage 0.
        vxb_stage, vbb_stage: Outputs ``(N, nx, nc)``, ``(N, nc, nc)``: ``Vxb`` and ``Vbb`` of
            every stage's value function ``V_k`` (what the neighbouring-optimal feedback of
            :func:`ddp_baseline.api.neighbouring_feedback` needs).
        glob: "Global" variant: after the local stage solution ``u* = u_bar + alpha``, the
            stage map is re-expanded about ``(x_bar_k, u*)`` (its derivatives recomputed with
            the orbit stage map given by ``dt .. cmass``), ``V_{k+1}`` is shifted to
            ``F(x_bar_k, u*)``, and the gains and a Newton correction of ``u*`` come from that
            expansion. Stages where the bound is active keep the local expansion.
        xbar: ``(N+1, nx)`` nominal states (used only if ``glob``).
        dt, n_sub, elements, frame, j2c, cmass, light, variant: Orbit stage-map parameters (only
            if ``glob``; ``light``: the stages' light rows ``(N, 7)``; ``variant``: the
            :mod:`ddp_baseline.variants` instance of the stage map, or ``NO_REEXPANSION`` when
            not ``glob``: the sweep then compiles without the stage-map derivatives).

    Returns:
        ``(code, stage, n_active)``: :data:`BACKWARD_OK` or :data:`BACKWARD_NOT_PD` (with the
        failing stage), and the number of stages where the bound is active.
    """
    n = ubar.shape[0]
    nx = fz.shape[1]
    nz = fz.shape[2]
    nu = nz - nx
    nc = psi.shape[0]
    Vx = vx_n.copy()
    Vxx = vxx_n.copy()
    Vxb = vxb_n.copy()
    Vb = psi.copy()
    Vbb = np.zeros((nc, nc))
    # workspaces, allocated once per sweep
    fx, fu, VxxFx, VxxFu, Qx, Qu, Qxx, Qux, Quu, Qxb, Qub = _q_workspace(nx, nu, nc)
    Qu_eff = np.empty(nu)
    Quu_eff = np.empty((nu, nu))
    a = np.empty(nu)
    work = _value_workspace(nx, nu, nc)
    M = np.empty((nu, nu))
    Mt = np.empty((nu, nu))
    Lc = np.zeros((nu, nu))
    rhs = np.empty((nu, 1 + nx + nc))
    sol = np.empty((nu, 1 + nx + nc))
    g = np.empty((nu, 1))
    v = np.empty((nu, 1))
    z = np.empty((nu, 1))
    geff = np.empty(nu)
    holding = False  # a held sweep (some stage pinned): stages on the sphere move along it
    for k in range(n):
        holding = holding or pinned[k]
    dV1 = 0.0
    dV2 = 0.0
    n_active = 0
    ustar = np.empty(nu)
    xn_g = np.empty(nx)
    fz_g = np.empty((1, nx, nz))
    fzz_g = np.empty((1, nx, nz, nz))
    energy = smoothing == math.inf
    for k in range(n - 1, -1, -1):
        # the smoothed propellant: the dynamics' part here, the cost's in _propellant_model
        _q_expansion(fz, fzz, k, second, True, Vx, Vxx, Vxb, ubar[k], weight if energy else 0.0,
                     fx, fu, VxxFx, VxxFu, Qx, Qu, Qxx, Qux, Quu, Qxb, Qub)
        if not energy and not _propellant_model(Quu, Qu, ubar[k], weight, smoothing, u_max, mu, eig_floor,
                                                pinned[k] and _on_sphere(ubar[k], u_max), M, Mt, Lc, g, v, geff):
            return BACKWARD_NOT_PD, k, n_active
        if not _solve_gains(Quu, Qu, Qux, Qub, mu, eig_floor, M, Lc, rhs, sol):
            return BACKWARD_NOT_PD, k, n_active
        unorm = 0.0
        for i in range(nu):
            unorm += (ubar[k, i] + sol[i, 0]) ** 2
        unorm = math.sqrt(unorm)
        if not math.isfinite(unorm):
            return BACKWARD_NOT_PD, k, n_active  # an overflowing step: more regularisation
        active = unorm > u_max
        on_sphere = _on_sphere(ubar[k], u_max)
        lam = 0.0
        if active:
            lam = _ball_step(M, Qu, ubar[k], u_max, rhs, sol, g, v, Mt, Lc)
        held = pinned[k] and on_sphere and not active
        if held:
            # the bound holds this stage only through the multiplier step: its multiplier
            # (the sphere's curvature in the stage model) is the ball QP's with the gradient
            # that step gives, Qu + Qub db; the feed-forward minimises the Lagrangian model
            for i in range(nu):
                s = Qu[i]
                for j in range(nc):
                    s += Qub[i, j] * db_hold[j]
                geff[i] = s
            lam = _ball_multiplier(M, geff, ubar[k], u_max, g, v, Mt, Lc)
            for i in range(nu):
                rhs[i, 0] = -(Qu[i] + 2.0 * lam * ubar[k, i])
            _chol_solve(Lc, rhs, sol)
        if holding and on_sphere:
            # moves along the sphere at the nominal control itself: gains tangent at the end
            # point of a ball step would push outward at every shorter step of the line
            # search, where the forward pass clips them to first order
            for i in range(nu):
                v[i, 0] = ubar[k, i]
        if active or held:
            n_active += 1
            active = True
            # a held stage's feed-forward stays on the sphere too (first column included)
            if not _project_gains(sol, v, Lc, z, 0 if held else 1, holding):
                return BACKWARD_NOT_PD, k, n_active
        dV0 = 0.0
        if glob and not active:
            for i in range(nu):
                ustar[i] = ubar[k, i] + sol[i, 0]
            stage_derivatives_at(variant, xbar[k], ustar, dt, n_sub, elements, frame, j2c, cmass, light[k],
                                 second, xn_g, fz_g[0], fzz_g[0])
            d = xn_g - xbar[k + 1]
            Vxd = Vx + Vxx @ d
            if energy:
                dl = weight * (ustar @ ustar - ubar[k] @ ubar[k])
            else:
                dl = _smoothed_norm(ustar, weight, smoothing) - _smoothed_norm(ubar[k], weight, smoothing)
            dV0 = dl + Vx @ d + 0.5 * (d @ (Vxx @ d))
            Vb = Vb + Vxb.T @ d
            # the re-expansion about (x_bar_k, u*) with V_{k+1} shifted to F(x_bar_k, u*)
            _q_expansion(fz_g, fzz_g, 0, second, False, Vxd, Vxx, Vxb, ustar, weight if energy else 0.0,
                         fx, fu, VxxFx, VxxFu, Qx, Qu, Qxx, Qux, Quu, Qxb, Qub)
            if not energy:
                _add_norm_expansion(Qu, Quu, ustar, weight, smoothing)
            if not _solve_gains(Quu, Qu, Qux, Qub, mu, eig_floor, M, Lc, rhs, sol):
                return BACKWARD_NOT_PD, k, n_active
            for i in range(nu):
                alpha[k, i] = ustar[i] - ubar[k, i] + sol[i, 0]
        else:
            for i in range(nu):
                alpha[k, i] = sol[i, 0]
        # Qu, Quu of the expansion the gains come from (on the ball: the Lagrangian's, + 2 lam)
        for i in range(nu):
            Qu_eff[i] = Qu[i]
            for j in range(nu):
                Quu_eff[i, j] = Quu[i, j]
        if active:
            for i in range(nu):
                Qu_eff[i] += 2.0 * lam * ubar[k, i]
                Quu_eff[i, i] += 2.0 * lam
        for i in range(nu):
            a[i] = sol[i, 0]
            for j in range(nx):
                beta[k, i, j] = sol[i, 1 + j]
            for j in range(nc):
                gamma[k, i, j] = sol[i, 1 + nx + j]
        d1, d2 = _value_update(a, beta[k], gamma[k], Qx, Qu_eff, Qxx, Qux, Quu_eff, Qxb, Qub,
                               Vx, Vb, Vxx, Vxb, Vbb, work)
        dV1 += d1 + dV0
        dV2 += d2
        for i in range(nc):
            for j in range(nx):
                vxb_stage[k, j, i] = Vxb[j, i]
            for j in range(nc):
                vbb_stage[k, j, i] = Vbb[j, i]
    value0[0] = dV1
    value0[1] = dV2
    for i in range(nc):
        value0[2 + i] = Vb[i]
        for j in range(nc):
            value0[2 + nc + i * nc + j] = Vbb[i, j]
    return BACKWARD_OK, -1, n_active


@njit(cache=True)
def _orbit_valid(x, elements):
    if elements == 1:
        return x[0] > 0.0 and x[1] * x[1] + x[2] * x[2] < 1.0 and x[6] > 0.0
    return x[0] > 0.0 and 0.0 < x[1] < 1.0 and 0.0 < x[2] < math.pi and x[6] > 0.0


@njit(cache=True)
def forward_pass(x0, xbar, ubar, alpha, beta, gamma, db, eps, u_max,
                 dt, n_sub, elements, frame, j2c, cmass, light, xs, us):
    """Applies ``u = u_bar + eps alpha + beta dx + eps gamma db`` on the true stage map.

    The state variation ``dx = x - x_bar`` is a plain difference also for the angles (they
    are unwrapped: eq. (12) with the revolution indices implicit). A control leaving the
    bound ball through the feedback term is scaled back onto it (a safeguard; the stage QP
    of the backward sweep keeps the feed-forward feasible). Fills ``xs (N+1, 7)`` and
    ``us (N, 3)``; returns ``(code, stage, n_projected)``.
    """
    n = ubar.shape[0]
    nx = xbar.shape[1]
    nu = ubar.shape[1]
    nc = db.shape[0]
    for i in range(nx):  # element by element: no shape-mismatch error code compiled in
        xs[0, i] = x0[i]
    dx = np.empty(nx)
    work = np.empty((WORK_ROWS, nx))  # the stage integrator's scratch, once per pass
    n_proj = 0
    for k in range(n):
        for i in range(nx):
            dx[i] = xs[k, i] - xbar[k, i]
        s2 = 0.0
        for i in range(nu):
            s = ubar[k, i] + eps * alpha[k, i]
            for j in range(nx):
                s += beta[k, i, j] * dx[j]
            for j in range(nc):
                s += eps * gamma[k, i, j] * db[j]
            us[k, i] = s
            s2 += s * s
        if not math.isfinite(s2):
            return FORWARD_NOT_FINITE, k, n_proj
        if math.sqrt(s2) > u_max:
            n_proj += 1
            f = u_max / math.sqrt(s2)
            for i in range(nu):
                us[k, i] *= f
        rk4_stage_work(xs[k], us[k], dt, n_sub, elements, frame, j2c, cmass, light[k], xs[k + 1], work)
        for i in range(nx):
            if not math.isfinite(xs[k + 1, i]):
                return FORWARD_NOT_FINITE, k, n_proj
        if not _orbit_valid(xs[k + 1], elements):
            return FORWARD_INVALID_ORBIT, k, n_proj
    return FORWARD_OK, -1, n_proj
