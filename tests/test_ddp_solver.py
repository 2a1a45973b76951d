"""The DDP solver on problems with a known optimum (linear dynamics, quadratic cost)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddp_baseline.solver import DDPOptions, solve_problem
from ddp_baseline.variants import NO_REEXPANSION

from helpers import LinearModel


def _lq(seed=0, nx=7, nu=3, n=40, idx=(0, 1, 2, 3, 4, 5), weight=0.7):
    rng = np.random.default_rng(seed)
    A = np.eye(nx) + 0.05 * rng.standard_normal((nx, nx))
    B = 0.1 * rng.standard_normal((nx, nu))
    x0 = rng.standard_normal(nx)
    target = rng.standard_normal(nx)
    return A, B, x0, target, idx, n, weight


def _exact(A, B, x0, target, idx, n, weight):
    """Minimum-norm solution of ``min w |U|^2  s.t.  G U = d`` and its multipliers."""
    nu = B.shape[1]
    i = list(idx)
    G = np.zeros((len(idx), n * nu))
    Ak = np.eye(A.shape[0])
    for k in range(n - 1, -1, -1):
        G[:, k * nu:(k + 1) * nu] = (Ak @ B)[i]
        Ak = Ak @ A
    d = target[i] - (np.linalg.matrix_power(A, n) @ x0)[i]
    y = np.linalg.solve(G @ G.T, d)
    U = (G.T @ y).reshape(n, nu)
    # stationarity 2 w U + G' b = 0 -> b = -2 w y ; cost J* = w d' (G G')^-1 d
    return U, -2.0 * weight * y, weight * d @ y


@pytest.mark.parametrize("second_order", [True, False])
def test_lq_converges_in_one_iteration(second_order):
    args = _lq()
    model = LinearModel(*args)
    res = solve_problem(model, np.zeros((args[5], 3)), options=DDPOptions(second_order=second_order))
    U, b, J = _exact(*args)
    assert res.converged and res.status == "converged"
    assert res.iterations == 1
    assert len(res.history) == 1 and res.history[0].step == 1.0
    np.testing.assert_allclose(res.controls, U, rtol=0, atol=1e-8 * np.abs(U).max())
    np.testing.assert_allclose(res.multipliers, b, rtol=1e-7)
    assert res.cost == pytest.approx(J, rel=1e-9)
    assert np.max(np.abs(res.constraint)) < 1e-9


def test_lq_partial_constraints_and_warm_start():
    """Fewer constraints than states; a converged start stays put (zero iterations)."""
    args = _lq(seed=4, idx=(1, 3, 6))
    model = LinearModel(*args)
    res = solve_problem(model, np.ones((args[5], 3)))
    U, b, _ = _exact(*args)
    assert res.converged and res.iterations == 1
    np.testing.assert_allclose(res.controls, U, atol=1e-8 * np.abs(U).max())
    again = solve_problem(model, res.controls, res.multipliers)
    assert again.converged and again.iterations == 0


def test_lq_multipliers_are_cost_sensitivities():
    """d J* / d target[idx] = -b (envelope theorem), checked by re-solving."""
    A, B, x0, target, idx, n, w = _lq(seed=2)
    res = solve_problem(LinearModel(A, B, x0, target, idx, n, w), np.zeros((n, 3)))
    h = 1e-4
    for j, i in enumerate(idx):
        tp = target.copy()
        tp[i] += h
        tm = target.copy()
        tm[i] -= h
        Jp = solve_problem(LinearModel(A, B, x0, tp, idx, n, w), res.controls).cost
        Jm = solve_problem(LinearModel(A, B, x0, tm, idx, n, w), res.controls).cost
        assert (Jp - Jm) / (2 * h) == pytest.approx(-res.multipliers[j], rel=1e-6, abs=1e-8)


def test_lq_control_bound_is_respected_and_kkt():
    """With |u| <= u_max active on some stages: feasible iterates and a KKT point."""
    A, B, x0, target, idx, n, w = _lq(seed=1, idx=(0, 1, 2))
    U, _, _ = _exact(A, B, x0, target, idx, n, w)
    u_max = 0.8 * np.linalg.norm(U, axis=1).max()
    model = LinearModel(A, B, x0, target, idx, n, w, u_max=u_max)
    res = solve_problem(model, np.zeros((n, 3)), options=DDPOptions(max_iterations=200))
    assert res.converged, res.status
    norms = np.linalg.norm(res.controls, axis=1)
    assert norms.max() <= u_max * (1 + 1e-12)
    active = norms > u_max * (1 - 1e-9)
    assert active.any()
    # KKT: 2 w u_k + B_k' lam_k = -2 nu_k u_k with nu_k >= 0, nu_k = 0 off the bound;
    # lam_k = (A^(n-1-k))' C' b the costate of the terminal constraint.
    C = np.zeros((len(idx), A.shape[0]))
    C[np.arange(len(idx)), list(idx)] = 1.0
    lam = C.T @ res.multipliers
    for k in range(n - 1, -1, -1):
        g = 2 * w * res.controls[k] + B.T @ lam
        if active[k]:
            # g must be anti-parallel to u_k (outward normal multiplier >= 0)
            u = res.controls[k] / norms[k]
            assert g @ u <= 1e-7 * np.abs(g).max() + 1e-12
            assert np.linalg.norm(g - (g @ u) * u) <= 1e-5 * np.linalg.norm(g) + 1e-10
        else:
            assert np.linalg.norm(g) <= 1e-6 * (2 * w * u_max)
        lam = A.T @ lam


def test_options_validation_and_roundtrip():
    with pytest.raises(ValueError):
        DDPOptions(variant="foo")
    with pytest.raises(ValueError):
        DDPOptions(max_iterations=0)
    o = DDPOptions(variant="global", line_search=(1.0, 0.3))
    assert DDPOptions.from_dict(o.to_dict()) == o


def test_non_finite_initial_guess_returns_status():
    args = _lq()
    res = solve_problem(LinearModel(*args), np.full((args[5], 3), math.nan))
    assert not res.converged and res.status == "initial_guess_not_finite"


@pytest.mark.parametrize("opts", [dict(terminal_penalty=10.0), dict(eig_floor=0.0),
                                  dict(eig_floor=0.5), dict(gauss_newton_fallback=False)])
def test_lq_options_keep_the_exact_one_step_solution(opts):
    """The augmented terminal penalty and the regularisation options leave the LQ optimum
    (and the one-iteration convergence) unchanged."""
    args = _lq(seed=3)
    res = solve_problem(LinearModel(*args), np.zeros((args[5], 3)), options=DDPOptions(**opts))
    U, b, _ = _exact(*args)
    assert res.converged and res.iterations == 1
    np.testing.assert_allclose(res.controls, U, atol=1e-8 * np.abs(U).max())
    np.testing.assert_allclose(res.multipliers, b, rtol=1e-6)


def _paper_backward(fz, fzz, ubar, weight, S_n, psi, Vx_n):
    """The paper's eqs. (9)-(11) literally: P, Q, S, R, Z and A .. K (reference for the test)."""
    n, nx, nz = fz.shape
    nu = nz - nx
    P = np.zeros((nx, nx))
    Q = Vx_n.copy()
    S = S_n.copy()
    R = np.zeros((psi.size, psi.size))
    Z = psi.copy()
    out = []
    for k in range(n - 1, -1, -1):
        fx, fu = fz[k, :, :nx], fz[k, :, nx:]
        Qfxx = np.einsum("r,rij->ij", Q, fzz[k, :, :nx, :nx])
        Qfxu = np.einsum("r,rij->ij", Q, fzz[k, :, :nx, nx:])
        Qfuu = np.einsum("r,rij->ij", Q, fzz[k, :, nx:, nx:])
        Juu = 2 * weight * np.eye(nu)
        Ju = 2 * weight * ubar[k]
        A = 0.5 * (2 * fx.T @ P @ fx + Qfxx)
        B = (2 * fx.T @ P @ fu + Qfxu).T
        C = 0.5 * (Juu + 2 * fu.T @ P @ fu + Qfuu)
        D = Ju + Q @ fu
        E = Q @ fx
        H = fx.T @ S
        K = fu.T @ S
        Ci = np.linalg.inv(C)
        out.append((-0.5 * Ci @ D, -0.5 * Ci @ B, -0.5 * Ci @ K))
        P = A - 0.25 * B.T @ Ci @ B
        Q = -0.5 * D @ Ci @ B + E
        S = H - 0.5 * B.T @ Ci @ K
        R = R - 0.25 * K.T @ Ci @ K
        Z = Z - 0.5 * D @ Ci @ K
    return out[::-1], R, Z


def test_backward_sweep_is_the_papers_recursion():
    """With no regularisation the sweep reproduces eqs. (9)-(11) (P = Vxx/2, Q = Vx,
    S = Vxb, R = Vbb/2, Z = Vb; control law (8))."""
    from ddp_baseline.sweeps import backward_sweep

    rng = np.random.default_rng(7)
    n, nx, nu, nc = 5, 7, 3, 4
    fz = np.concatenate([np.eye(nx) + 0.1 * rng.standard_normal((n, nx, nx)),
                         0.3 * rng.standard_normal((n, nx, nu))], axis=2)
    fzz = 0.05 * rng.standard_normal((n, nx, nx + nu, nx + nu))
    fzz = 0.5 * (fzz + np.swapaxes(fzz, 2, 3))
    ubar = rng.standard_normal((n, nu))
    weight = 5.0
    S_n = rng.standard_normal((nx, nc))
    psi = rng.standard_normal(nc)
    b = rng.standard_normal(nc)
    Vx_n = S_n @ b
    alpha, beta, gamma = np.zeros((n, nu)), np.zeros((n, nu, nx)), np.zeros((n, nu, nc))
    value0 = np.empty(2 + nc + nc * nc)
    vxb_stage, vbb_stage = np.zeros((n, nx, nc)), np.zeros((n, nc, nc))
    code, _, _ = backward_sweep(fz, fzz, True, ubar, weight, math.inf, math.inf, np.zeros(n, bool), np.zeros(nc), Vx_n, np.zeros((nx, nx)),
                                S_n, psi, 0.0, 0.0, alpha, beta, gamma, value0, vxb_stage, vbb_stage,
                                False, np.zeros((n + 1, nx)), 1.0, 1, 0, 0, 0.0, 0.0, np.zeros((1, 7)),
                                NO_REEXPANSION)
    assert code == 0
    laws, R, Z = _paper_backward(fz, fzz, ubar, weight, S_n, psi, Vx_n)
    for k, (a, B, G) in enumerate(laws):
        np.testing.assert_allclose(alpha[k], a, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(beta[k], B, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(gamma[k], G, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(value0[2:2 + nc], Z, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(value0[2 + nc:].reshape(nc, nc), 2 * R, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(vbb_stage[0], 2 * R, rtol=1e-10, atol=1e-12)  # V_0's Vbb


def test_eigenvalue_floor_clamps_only_what_is_below_it():
    """The per-stage floor: a Quu whose eigenvalues all exceed it is only shifted by mu (the
    Cholesky test, no eigendecomposition), one with eigenvalues below it has exactly those
    raised to the floor."""
    from ddp_baseline.sweeps import _regularise

    rng = np.random.default_rng(3)
    floor, mu = 0.5, 0.25
    for w in ([2.0, 3.0, 4.0], [0.6, 1.0, 9.0], [-1.0, 0.2, 5.0], [0.49, 0.51, 1.0], [-3.0, -2.0, -1.0]):
        V = np.linalg.qr(rng.standard_normal((3, 3)))[0]
        Quu = V @ np.diag(w) @ V.T
        Quu = 0.5 * (Quu + Quu.T)
        M, L = np.empty((3, 3)), np.empty((3, 3))
        _regularise(Quu, mu, floor, M, L)
        if min(w) > floor:
            np.testing.assert_array_equal(M, Quu + mu * np.eye(3))
        else:
            expected = V @ np.diag(np.maximum(w, floor)) @ V.T + mu * np.eye(3)
            np.testing.assert_allclose(M, expected, rtol=0, atol=1e-12)
            assert np.linalg.eigvalsh(M).min() == pytest.approx(floor + mu, abs=1e-12)
    M, L = np.empty((3, 3)), np.empty((3, 3))
    Quu = np.diag([-1.0, 2.0, 3.0])
    _regularise(Quu, mu, 0.0, M, L)  # no floor: the indefinite matrix is only shifted
    np.testing.assert_array_equal(M, Quu + mu * np.eye(3))


@pytest.mark.parametrize(
    "bad",
    [
        {"tol_constraint": 0.0},
        {"tol_cost": -1.0},
        {"mu_decrease": 1.5},
        {"mu_increase": 1.0},
        {"mu_max": 1e-9},
        {"line_search": ()},
        {"line_search": (1.0, 2.0)},
        {"max_iterations": 0},
        {"hessian_step_rad": -0.1},
        {"hessian_step_rad": float("inf")},
        {"second_order": "yes"},
        {"continuation_step_rad": float("nan")},
        {"terminal_penalty": -1.0},
    ],
)
def test_bad_options_name_the_field(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        DDPOptions(**bad)


@pytest.mark.parametrize("deferred_mu", [0.0, 1e-9, 1e-8])
def test_a_deferred_switch_at_the_smallest_damping_still_gets_valid_options(deferred_mu):
    """The step that deferred a Gauss-Newton switch may have had ``mu <= mu_min`` (even 0):
    the deciding sweep's options stay valid (a 28.5 deg GTO-GEO raise gets there)."""
    from ddp_baseline.solver import DDPOptions, deciding_options

    options = DDPOptions()
    decided = deciding_options(options, deferred_mu)
    assert options.mu_min < decided.mu_max <= max(deferred_mu, 2 * options.mu_min)


def test_a_deferred_switch_caps_the_damping_at_the_deferring_step():
    from ddp_baseline.solver import DDPOptions, deciding_options

    assert deciding_options(DDPOptions(), 1.0).mu_max == 1.0
