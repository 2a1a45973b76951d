"""Robustness of the DDP solver: failed trials, fallback strategies, first guesses, statuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orbit_env import KeplerianElements, Scenario, propagate

import ddp_baseline
from ddp_baseline.solver import (
    DDPOptions,
    LinearModel,
    fallback_strategies,
    solve_problem,
    solve_robust,
)
from ddp_baseline.sweeps import BACKWARD_NOT_PD, FORWARD_NOT_FINITE, backward_sweep


def _check_replay(res):
    traj = propagate(res.scenario, res.thrust_N, elements=res.elements)
    np.testing.assert_array_equal(traj.states, res.states)
    assert traj.cost_N2s == res.cost_N2s


def _unbounded_draw() -> Scenario:
    """An unbounded-thrust 24 h transfer (300 km raise, e 0.005 -> 0.047, i 35.9 deg) whose
    plain full second-order iteration produced a non-finite backward sweep on iteration 2."""
    return Scenario.paper(
        u_max_N=None,
        initial=KeplerianElements(a_km=6899.5026, e=0.0054469, i_deg=35.881044, raan_deg=208.919659,
                                  argp_deg=107.530608, nu_deg=241.918156),
        target=KeplerianElements(a_km=7239.1634, e=0.0471635, i_deg=35.611264, raan_deg=203.308465,
                                 argp_deg=226.478935, nu_deg=333.775639),
    )


def _lq(n=20):
    A = np.eye(7)
    A[0, 1] = 0.1
    B = np.zeros((7, 3))
    B[0, 0] = B[1, 1] = B[2, 2] = 0.1
    target = np.zeros(7)
    target[:3] = (1.0, -0.5, 0.3)
    return LinearModel(A, B, np.zeros(7), target, (0, 1, 2), n)


def test_non_finite_expansion_is_reported_not_raised():
    """A stage whose Q blocks are not finite makes the sweep return 'not positive definite'
    (so the solver raises the regularisation) instead of raising inside numba."""
    model = _lq()
    us = np.zeros((model.n_stages, 3))
    xs = model.rollout(us)
    fz, fzz = model.derivatives(xs, us, True)
    fz[5, 0, 0] = math.nan
    jac = model.constraint_jacobian()
    nc = jac.shape[0]
    out = (np.zeros((20, 3)), np.zeros((20, 3, 7)), np.zeros((20, 3, nc)), np.empty(2 + nc + nc * nc),
           np.zeros((20, 7, nc)), np.zeros((20, nc, nc)))
    code, stage, _ = backward_sweep(fz, fzz, True, us, 1.0, math.inf, jac.T @ np.ones(nc),
                                    np.zeros((7, 7)), np.ascontiguousarray(jac.T), np.ones(nc), 0.0,
                                    1e-3, *out, *model.global_args(False, xs))
    assert code == BACKWARD_NOT_PD and stage <= 5


class _BrokenForward(LinearModel):
    """Every forward pass fails (a non-finite trajectory)."""

    def forward(self, xbar, ubar, alpha, beta, gamma, db, eps):
        return FORWARD_NOT_FINITE, np.full_like(xbar, np.nan), np.full_like(ubar, np.nan)


def test_fallback_strategies_are_tried_in_order_and_named_in_the_status():
    base = _lq()
    model = _BrokenForward(base.A, base.B, base.x0, base.target, base.idx, base.n_stages)
    res = solve_robust(model, np.zeros((20, 3)), options=DDPOptions(max_iterations=30))
    assert not res.converged
    assert res.status == ("line_search_failed; global: line_search_failed; "
                          "gauss-newton: line_search_failed"), res.status
    phases = {r.phase for r in res.history}
    assert phases == {"", " [global]", " [gauss-newton]"}
    assert res.iterations == len(res.history) > 3
    assert np.all(res.controls == 0.0)  # the last accepted iterate: the first guess
    # without fallback: one strategy only
    alone = solve_robust(model, np.zeros((20, 3)), options=DDPOptions(max_iterations=30, fallback=False))
    assert alone.status == "line_search_failed"
    assert [label for label, _ in fallback_strategies(DDPOptions(variant="global"))] == ["", "gauss-newton"]
    assert [label for label, _ in fallback_strategies(DDPOptions(second_order=False))] == ["", "global"]


def test_solve_robust_equals_solve_problem_when_the_first_strategy_converges():
    model = _lq()
    a = solve_problem(model, np.zeros((20, 3)))
    b = solve_robust(model, np.zeros((20, 3)))
    assert a.converged and b.converged and b.status == "converged"
    np.testing.assert_array_equal(a.controls, b.controls)
    assert a.iterations == b.iterations


@pytest.fixture(scope="module")
def unbounded():
    return ddp_baseline.solve(_unbounded_draw(), "mee")


def test_unbounded_transfer_converges_and_replays(unbounded):
    res = unbounded
    assert res.status == "converged", res.status
    assert res.iterations > 0 and res.constraint_violation <= 1e-9
    # far from the optimum the second-order sweep needed regularisation: Gauss-Newton took over
    assert any(r.sweep.endswith("-gn") for r in res.history)
    _check_replay(res)


def test_unbounded_transfer_is_the_gauss_newton_optimum(unbounded):
    """The switch changes the path, not the optimum: plain Gauss-Newton reaches the same cost."""
    gn = ddp_baseline.solve(_unbounded_draw(), "mee", second_order=False)
    assert gn.converged
    assert unbounded.cost_N2s == pytest.approx(gn.cost_N2s, rel=1e-7)


def test_switch_disabled_still_ends_with_a_status():
    """With the Gauss-Newton switch and the fallbacks off the plain iteration is slow on this
    case, but the non-finite sweep no longer ends the solve: it runs its budget out."""
    res = ddp_baseline.solve(_unbounded_draw(), "mee", rendezvous=False, gauss_newton_switch_mu=math.inf,
                             fallback=False, max_iterations=8)
    assert res.iterations == 8 and "max_iterations" in res.status
    assert np.all(np.isfinite(res.thrust_N))


@pytest.mark.parametrize("bad", [dict(gauss_newton_switch_mu=0.0), dict(gauss_newton_switch_mu=-1.0),
                                 dict(short_step=1.5), dict(short_step=-0.1), dict(fallback=1)])
def test_new_options_are_validated(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        DDPOptions(**bad)
