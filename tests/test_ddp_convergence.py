"""Convergence aids of the DDP solver: the adaptive terminal penalty, the second-order
correction, the Gauss-Newton return, derivative reuse after a rejected iteration, and the
bounded problem decided from its bound-relaxed optimum (continuation on the bound, the
saturation certificate)."""

from __future__ import annotations

import math
import pathlib
import sys

import numpy as np
import pytest

from orbit_env import Scenario, propagate

import ddp_baseline
from ddp_baseline.api import SLOW, _bounded_start, _into_bound, initial_state, target_state
from ddp_baseline.model import Problem
from ddp_baseline.saturation import violation_gradient, violation_stationarity
from ddp_baseline.solver import DDPOptions, LinearModel, OrbitModel, penalty_cap, solve_problem
from ddp_baseline.sweeps import FORWARD_NOT_FINITE

_ROOT = str(pathlib.Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:  # benchmarks/ is not an installed package
    sys.path.append(_ROOT)
import benchmarks.ddp_suite as suite  # noqa: E402


def _check_replay(res):
    traj = propagate(res.scenario, res.thrust_N, elements=res.elements)
    np.testing.assert_array_equal(traj.states, res.states)
    assert traj.cost_N2s == res.cost_N2s


def _suite_case(index: int) -> Scenario:
    return Scenario.from_dict(suite.draw_case(0, index)["scenario"])


# ------------------------------------------------------------------- the adaptive penalty
def test_penalty_cap_keeps_the_penalty_a_fraction_of_the_multipliers():
    opts = DDPOptions(penalty_ratio=0.1, penalty_max=1e12)
    b, psi = np.array([3.0, -20.0]), np.array([1e-4, -2e-5])
    assert penalty_cap(opts, b, psi) == pytest.approx(0.1 * 20.0 / 1e-4)
    assert penalty_cap(opts, np.zeros(2), psi) == 0.0  # no multipliers yet: no penalty
    assert penalty_cap(DDPOptions(penalty_ratio=0.0), b, psi) == 0.0  # disabled
    assert penalty_cap(opts, b, np.zeros(2)) == 1e12  # feasible: only penalty_max caps it


def test_penalty_and_correction_restore_fast_convergence():
    """An unbounded 14-revolution suite transfer whose plain iteration needs mu = 1 at every
    slow-stage iteration (Quu + 0.1 * 2w is indefinite on some stage) and converges linearly;
    the adaptive penalty convexifies the sweep along the constraint normals without changing
    the Newton step, so the same optimum is reached in a fraction of the iterations."""
    s = _suite_case(734)
    assert s.u_max_N is None
    # the slow stage alone: solved to the final tolerances
    fast = ddp_baseline.solve(s, "mee", rendezvous=False)
    plain = ddp_baseline.solve(s, "mee", rendezvous=False, penalty_ratio=0.0, second_order_correction=0,
                               fallback=False)
    assert fast.converged and plain.converged, (fast.status, plain.status)
    assert fast.cost_N2s == pytest.approx(plain.cost_N2s, rel=1e-8)
    assert fast.iterations <= 8 and plain.iterations >= 40, (fast.iterations, plain.iterations)
    _check_replay(fast)


def test_intermediate_stages_stop_at_the_looser_tolerances():
    """Before a rendezvous the slow stage only starts the next sub-problem: it stops at
    ``continuation_tol`` / ``continuation_tol_cost``; the final sub-problem meets the final
    tolerances, at the same optimum as with tight intermediate ones."""
    s = _suite_case(734)
    loose = ddp_baseline.solve(s, "mee")
    tight = ddp_baseline.solve(s, "mee", continuation_tol=1e-9, continuation_tol_cost=1e-9)
    assert loose.converged and tight.converged, (loose.status, tight.status)
    assert loose.constraint_violation <= 1e-9
    assert loose.cost_N2s == pytest.approx(tight.cost_N2s, rel=1e-8)
    n_slow = lambda r: sum(h.phase == "slow" for h in r.history)  # noqa: E731
    assert n_slow(loose) < n_slow(tight)


def test_second_order_correction_accepts_full_steps():
    """An unbounded 21-revolution suite transfer (slow stage) whose full steps the L1 merit
    rejects near the solution (the violation grows quadratically along the curved
    constraints: the Maratos effect); the correction re-aims the multiplier feed-forward at
    the step's terminal residual."""
    s = _suite_case(386)
    assert s.u_max_N is None
    with_soc = ddp_baseline.solve(s, "mee", rendezvous=False)
    without = ddp_baseline.solve(s, "mee", rendezvous=False, second_order_correction=0, max_iterations=60,
                                 fallback=False)
    assert with_soc.converged and with_soc.iterations <= 20, (with_soc.status, with_soc.iterations)
    assert not without.converged and "max_iterations" in without.status
    _check_replay(with_soc)


# ------------------------------------------------------------------- rejected iterations
class _NeverAccepted(LinearModel):
    """An LQ model whose forward pass always fails, counting derivative evaluations."""

    def __init__(self):
        A = np.eye(7)
        B = np.zeros((7, 3))
        B[0, 0] = B[1, 1] = B[2, 2] = 0.1
        target = np.zeros(7)
        target[:3] = (1.0, -0.5, 0.3)
        super().__init__(A, B, np.zeros(7), target, (0, 1, 2), 10)
        self.n_derivatives = 0

    def derivatives(self, states, controls, second):
        self.n_derivatives += 1
        return super().derivatives(states, controls, second)

    def forward(self, xbar, ubar, alpha, beta, gamma, db, eps):
        return FORWARD_NOT_FINITE, xbar.copy(), ubar.copy()


def test_rejected_iterations_reuse_derivatives_and_raise_mu_faster():
    model = _NeverAccepted()
    res = solve_problem(model, np.zeros((10, 3)), options=DDPOptions())
    assert res.status == "line_search_failed"
    assert model.n_derivatives == 1  # the trajectory never changed
    # mu_min, then x10^2, x10^3, ...: past mu_max = 1e8 within 6 iterations (16 at x10 each)
    assert res.iterations <= 6


def test_heavily_damped_convergence_is_solved_again():
    """Suite case 943 (44 revolutions, 1.3 N bound): its last bound step converges under a
    Gauss-Newton regularisation of mu ~ 1e4, 0.09 % above the optimum of that problem; with
    ``converged_mu`` the sub-problem is solved again from there with a fresh
    regularisation and ends at the optimum, which a further fresh solve does not improve."""
    s = _suite_case(943)
    damped = ddp_baseline.solve(s, "mee", converged_mu=math.inf)
    res = ddp_baseline.solve(s, "mee")
    assert damped.converged and res.converged and res.revolutions == damped.revolutions
    assert res.cost_N2s < damped.cost_N2s * (1 - 5e-4)
    prob = Problem.from_scenario(s, "mee", res.constrained, np.append(res.target_state, 0.0),
                                 initial_state(s, "mee"))
    force = prob.stage_map.reference.force_N
    again = solve_problem(OrbitModel(prob), res.thrust_N / force, res.multipliers / prob.cost_scale_N2s)
    assert again.converged
    assert again.cost * prob.cost_scale_N2s == pytest.approx(res.cost_N2s, rel=1e-9)
    _check_replay(res)


# --------------------------------------------------------------------- bounded problems
def test_bound_continuation_reaches_the_bounded_optimum():
    """u_max = 1 N lies between the relaxed optimum's RMS (0.75 N) and peak (1.22 N): the
    continuation on the bound from the relaxed optimum reaches the optimum the bounded
    iteration from the nominal reaches."""
    s = Scenario.paper(u_max_N=1.0)
    res = ddp_baseline.solve(s, "mee")
    direct = ddp_baseline.solve(s, "mee", certify_infeasible=False)
    assert res.converged and direct.converged, (res.status, direct.status)
    assert any(r.phase.startswith("bound ") for r in res.history)
    assert res.cost_N2s == pytest.approx(direct.cost_N2s, rel=1e-8)
    assert np.linalg.norm(res.thrust_N, axis=1).max() <= 1.0 * (1 + 1e-12)
    _check_replay(res)


def test_bound_step_starts_closed_loop_near_the_target():
    """A bound-continuation step starts from the last solution flown under the smaller bound
    with its neighbouring-optimal feedback: on the paper case cut from the relaxed optimum's
    1.22 N peak to 1 N, that start misses the target by far less than the relaxed optimum
    scaled into the bound (open loop), and stays within the bound."""
    s = Scenario.paper(u_max_N=1.0)
    relaxed = ddp_baseline.solve(s.replace(u_max_N=None), "mee")
    prob = Problem.from_scenario(s, "mee", relaxed.constrained, np.append(relaxed.target_state, 0.0),
                                 initial_state(s, "mee"))
    u = relaxed.thrust_N / prob.stage_map.reference.force_N
    closed = _bounded_start(prob, relaxed.states, u, relaxed.feedback_neighbouring)
    opened = _bounded_start(prob, relaxed.states, u, None)
    np.testing.assert_array_equal(opened, _into_bound(u, prob.u_max))
    assert np.linalg.norm(closed, axis=1).max() <= prob.u_max * (1 + 1e-12)
    miss = [np.abs(prob.constraint(prob.rollout(c)[-1])).max() for c in (closed, opened)]
    assert miss[0] < 0.1 * miss[1], miss


def test_violation_gradient_matches_finite_differences():
    """The adjoint gradient of |psi|^2 / 2 w.r.t. the controls equals central differences
    (to their accuracy) at a random control, and a thrust at the bound everywhere but
    pointed anywhere is far from stationary for the violation."""
    s = Scenario.paper(n_stages=60, tof_s=6 * 3600.0)
    prob = Problem.from_scenario(s, "mee", SLOW, np.append(target_state(s, "mee"), 0.0),
                                 initial_state(s, "mee"))
    force = prob.stage_map.reference.force_N
    u = (np.array([0.6, 0.0, 0.0]) + 0.2 * np.random.default_rng(0).standard_normal((60, 3))) / force
    grad = violation_gradient(prob, prob.rollout(u), u)

    def half_square(v):
        return 0.5 * float(np.sum(prob.constraint(prob.rollout(v)[-1]) ** 2))

    h = 1e-6 * float(np.abs(u).max())
    for k, i in [(0, 0), (17, 1), (42, 2), (59, 0)]:
        up, um = u.copy(), u.copy()
        up[k, i] += h
        um[k, i] -= h
        assert grad[k, i] == pytest.approx((half_square(up) - half_square(um)) / (2 * h), rel=1e-5)
    on_bound = u / np.linalg.norm(u, axis=1)[:, None] * (1.5 / force)
    measure = violation_stationarity(prob, prob.rollout(on_bound), on_bound)
    assert 0.1 < measure <= 1.0


def test_saturated_bound_is_certified_infeasible():
    """A 10-revolution suite transfer whose relaxed optimum's RMS thrust (1.325 N) is under
    the bound (1.343 N), so the energy argument does not decide; the continuation ends with
    every stage on the bound and the violation stalled."""
    s = _suite_case(371)
    res = ddp_baseline.solve(s, "mee")
    relaxed = ddp_baseline.solve(s.replace(u_max_N=None), "mee")
    assert relaxed.converged
    assert math.sqrt(relaxed.cost_N2s / s.tof_s) < s.u_max_N  # not the energy certificate
    assert res.outcome == "infeasible" and "every stage is within 0.1% of the bound" in res.status, res.status
    assert "is first-order stationary over the thrust balls" in res.status
    assert np.linalg.norm(res.thrust_N, axis=1).max() <= s.u_max_N * (1 + 1e-12)
    assert res.constraint_violation > 1e-4  # it does miss the target
    _check_replay(res)


@pytest.mark.parametrize("bad", [dict(penalty_ratio=-0.1), dict(penalty_max=0.0), dict(bound_step=1.0),
                                 dict(gauss_newton_return=-1.0), dict(second_order_correction=-1),
                                 dict(converged_mu=-1.0), dict(continuation_tol_cost=0.0),
                                 dict(second_order_correction=1.5)])
def test_convergence_options_are_validated(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        DDPOptions(**bad)
