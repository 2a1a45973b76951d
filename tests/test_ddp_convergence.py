"""Convergence aids of the DDP solver: the adaptive terminal penalty, the second-order
correction, the Gauss-Newton return, derivative reuse after a rejected iteration, and the
bounded problem decided from its bound-relaxed optimum (continuation on the bound, the
saturation certificate)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from orbit_env import Scenario, propagate

import ddp_baseline
from ddp_baseline.api import SLOW, initial_state, target_state
from ddp_baseline.bounds import _bounded_start, into_bound
from ddp_baseline.model import Problem
from ddp_baseline.saturation import violation_gradient, violation_stationarity
from ddp_baseline.solver import DDPOptions, penalty_cap, solve_problem
from ddp_baseline.sweeps import FORWARD_NOT_FINITE

from helpers import LinearModel

import training.ddp_suite as suite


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

    def derivatives(self, states, controls, second, hessian_step_rad=0.0):
        self.n_derivatives += 1
        return super().derivatives(states, controls, second, hessian_step_rad)

    def forward(self, xbar, ubar, alpha, beta, gamma, db, eps):
        return FORWARD_NOT_FINITE, xbar.copy(), ubar.copy()


def test_rejected_iterations_reuse_derivatives_and_raise_mu_faster():
    model = _NeverAccepted()
    res = solve_problem(model, np.zeros((10, 3)), options=DDPOptions())
    assert res.status == "line_search_failed"
    assert model.n_derivatives == 1  # the trajectory never changed
    # mu_min, then x10^2, x10^3, ...: past mu_max = 1e8 within 6 iterations (16 at x10 each)
    assert res.iterations <= 6


def _lq_model() -> LinearModel:
    """A 10-stage LQ problem (three of seven states steered to a target)."""
    B = np.zeros((7, 3))
    B[0, 0] = B[1, 1] = B[2, 2] = 0.1
    target = np.zeros(7)
    target[:3] = (1.0, -0.5, 0.3)
    return LinearModel(np.eye(7) + 0.01 * np.eye(7, k=1), B, np.zeros(7), target, (0, 1, 2), 10)


@pytest.mark.parametrize("second_cost, kept", [(1.5, 1), (2.5, 0)])
def test_heavily_damped_convergence_is_solved_again(monkeypatch, second_cost, kept):
    """A sub-problem that converges with its last sweep at ``mu > converged_mu`` is solved
    again from its result (controls and multipliers); the lower-cost converged result is
    kept, iterations and records covering both; with ``converged_mu = inf`` it is not."""
    import ddp_baseline.solver as solver_module

    model = _lq_model()
    template = solve_problem(model, np.zeros((10, 3)))
    rec = template.history[0]
    outcomes = [(replace(template, cost=2.0, iterations=7, history=[rec]), 1e4),
                (replace(template, cost=second_cost, iterations=3, history=[rec, rec]), 0.0)]
    starts = []

    def stub(model_, controls, multipliers, options, *args):
        starts.append((controls, multipliers))
        return outcomes[len(starts) - 1]

    monkeypatch.setattr(solver_module, "_solve_once", stub)
    once = solve_problem(model, np.zeros((10, 3)), options=DDPOptions(converged_mu=math.inf))
    assert len(starts) == 1 and once.cost == 2.0
    starts.clear()
    res = solve_problem(model, np.zeros((10, 3)))
    assert len(starts) == 2 and starts[1][0] is outcomes[0][0].controls
    assert starts[1][1] is outcomes[0][0].multipliers
    assert res.cost == (second_cost, 2.0)[1 - kept]
    assert res.iterations == 10 and len(res.history) == 3


# --------------------------------------------------------------------- bounded problems
def _bounded_lq(u_max: float) -> LinearModel:
    B = np.zeros((7, 3))
    B[0, 0] = B[1, 1] = B[2, 2] = 0.1
    B[3, 0] = B[4, 1] = 0.05
    target = np.zeros(7)
    target[:5] = (1.0, -0.5, 0.3, 0.2, 0.1)
    A = np.eye(7) + 0.05 * np.eye(7, k=1) - 0.03 * np.eye(7, k=-2)
    return LinearModel(A, B, np.zeros(7), target, (0, 1, 2, 3, 4), 30, u_max=u_max)


@pytest.mark.parametrize("held", [True, False])
def test_stages_on_the_bound_keep_the_predicted_constraint_step(held):
    """From the bound-relaxed optimum scaled into a bound of 0.7 times its peak, with half its
    multipliers, stages on the sphere have an inward feed-forward while the multiplier step
    pushes them outward. Held on the sphere (a held sweep after the plain one), the forward
    pass delivers the predicted Newton step of the constraints to first order, ``dpsi/deps =
    -psi``; with the plain sweep alone it clips that step away."""
    import ddp_baseline.solver as solver_module

    relaxed = solve_problem(_bounded_lq(math.inf), np.zeros((30, 3)))
    norms = np.linalg.norm(relaxed.controls, axis=1)
    model = _bounded_lq(0.7 * norms.max())
    us = relaxed.controls * np.minimum(1.0, model.u_max / norms)[:, None]
    xs = model.rollout(us)
    psi = model.constraint(xs[-1])
    jac = model.constraint_jacobian()
    fz, fzz = model.derivatives(xs, us, True)
    n, nc = us.shape[0], len(psi)
    gains = (np.zeros((n, 3)), np.zeros((n, 3, 7)), np.zeros((n, 3, nc)), np.empty(2 + nc + nc * nc),
             np.zeros((n, 7, nc)), np.zeros((n, nc, nc)))
    args = (model, fz, fzz, DDPOptions(), us, xs, 0.5 * relaxed.multipliers, jac, psi, 0.0, 0.0,
            2 * model.weight, False, True, *gains)
    db = solver_module._backward(*args)[5]
    if held:
        pinned = solver_module.pinned_stages(us, gains[0], gains[2], db, model.u_max)
        assert pinned.any()
        db = solver_module._backward(*args, pinned, db)[5]
    h = 1e-6
    _, xs_h, _ = model.forward(xs, us, gains[0], gains[1], gains[2], db, h)
    slope = (model.constraint(xs_h[-1]) - psi) / h
    assert np.any(np.linalg.norm(us, axis=1) >= model.u_max * (1 - 1e-12))
    matches = np.allclose(slope, -psi, rtol=1e-4, atol=1e-8 * np.abs(psi).max())
    assert matches == held, (slope, -psi)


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
    np.testing.assert_array_equal(opened, into_bound(u, prob.u_max))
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


#: Relative changes of case 371's bound under which its decision is checked: far below what
#: any certificate may notice, and large enough to change the solver's path as round-off on
#: another processor does (the continuation alone certifies at 1e-13 and fails at 1e-11).
_NUDGES = (1.0, 1.0 + 1e-11, 1.0 - 1e-11)


@pytest.mark.parametrize("order", ["restoration first", "restoration after a failed step"])
def test_saturated_bound_is_certified_infeasible(monkeypatch, order):
    """A 10-revolution suite transfer whose relaxed optimum's RMS thrust (1.325 N) is under
    the bound (1.343 N), so the energy argument does not decide. The violation minimised on
    the spheres of the bound stops at a first-order stationary point before the continuation
    (the RMS is over 0.85 u_max), and also from the iterate of the continuation's first
    failed step when it is put there. The decision holds at the bound moved by 1e-11 either
    way (:data:`_NUDGES`): it does not flip with round-off.

    After a failed step the saturated-stall certificate is left out, so that the restoration
    is what decides: whether the failed step itself stops saturated and stationary (and the
    stall certificate comes first) depends on where a failed line search stops, which flips
    with the last bits (:func:`test_saturated_stall_is_certified_infeasible` tests that
    certificate on a planted step)."""
    import ddp_baseline.bounds as bounds

    if order != "restoration first":
        monkeypatch.setattr(bounds, "RESTORE_FIRST", math.inf)
        monkeypatch.setattr(bounds, "violation_stationarity", lambda *args: math.inf)
    s = _suite_case(371)
    relaxed = ddp_baseline.solve(s.replace(u_max_N=None), "mee")
    assert relaxed.converged
    assert math.sqrt(relaxed.cost_N2s / s.tof_s) < s.u_max_N  # not the energy certificate
    for nudge in _NUDGES:
        res = ddp_baseline.solve(s.replace(u_max_N=s.u_max_N * nudge), "mee")
        assert res.outcome == "infeasible", (nudge, res.status)
        certificate = res.certificate
        assert certificate.kind == "restoration" and certificate.bound_N == res.scenario.u_max_N
        assert certificate.measure <= 0.01 and certificate.violation == pytest.approx(res.constraint_violation)
        assert math.isnan(certificate.solved_down_to_N) == (order == "restoration first")
        assert "the smallest violation found with every stage on the bound" in res.status, (nudge, res.status)
        assert "is first-order stationary over the thrust balls" in res.status
        assert ("continuation" in res.status) == (order != "restoration first"), res.status
        norms = np.linalg.norm(res.thrust_N, axis=1)
        u_max = res.scenario.u_max_N
        assert u_max * (1 - 1e-12) <= norms.min() <= norms.max() <= u_max * (1 + 1e-12)
        assert res.constraint_violation > 1e-4  # it does miss the target
        _check_replay(res)


@pytest.mark.parametrize("planted", ["on the bound", "inside the bound"])
def test_saturated_stall_is_certified_infeasible(monkeypatch, planted):
    """The continuation's own certificate: a failed bound step whose every stage is on the
    bound at a first-order stationary point of the violation ends it as infeasible; a failed
    step with stages inside the bound certifies nothing. Which iterate a failed line search
    stops at is decided by round-off (case 371's continuation alone certifies at its bound,
    and fails at the bound moved by 1e-11), so the failed step is planted: the continuation
    goes to ``u_max_N`` in one step (``bound_step``), and that step returns the minimum
    violation on the spheres (the restoration's control, stationary), or that control
    shrunk by 1 %. The stationarity is computed by the solver as it would be on a real step."""
    import ddp_baseline.bounds as bounds
    from ddp_baseline.saturation import restore_on_sphere

    s = _suite_case(371)
    relaxed = ddp_baseline.solve(s.replace(u_max_N=None), "mee")
    x0, target = initial_state(s, "mee"), np.append(relaxed.target_state, 0.0)
    problem = Problem.from_scenario(s, "mee", relaxed.constrained, target, x0)
    force = problem.stage_map.reference.force_N
    stall, _, measure = restore_on_sphere(problem, into_bound(relaxed.thrust_N, s.u_max_N) / force,
                                          tol_violation=1e-9)
    assert measure <= 0.01  # stationary on the spheres
    if planted == "inside the bound":
        stall = 0.99 * stall
    steps = []

    def failed_step(prob, u, b, opts, phase, final, *args):
        steps.append((phase, final, prob.u_max * force))
        return bounds.unsolved(prob, stall, b, "line_search_failed")

    monkeypatch.setattr(bounds, "RESTORE_FIRST", math.inf)
    monkeypatch.setattr(bounds, "_restore", lambda *args: (None, None))  # no restoration certificate
    monkeypatch.setattr(bounds, "run_subproblem", failed_step)
    peak = float(np.linalg.norm(relaxed.thrust_N, axis=1).max())
    res, account = bounds.decide_bound(s, relaxed, DDPOptions(bound_step=2 * peak / s.u_max_N), None, 0.0)
    assert steps[0][1] and steps[0][2] == pytest.approx(s.u_max_N, rel=1e-15)  # one step, to u_max_N
    if planted == "inside the bound":
        assert res is None and account is not None  # not certified: the continuation failed
        return
    assert account is None and res.outcome == "infeasible", res.status
    assert res.certificate.kind == "saturation" and res.certificate.bound_N == pytest.approx(s.u_max_N, rel=1e-15)
    assert res.certificate.measure == pytest.approx(measure, rel=1e-9)
    assert "every stage is within 0.1% of the bound" in res.status
    assert "is first-order stationary over the thrust balls" in res.status
    assert len(steps) == 1  # certified: the open-loop start is not tried
    norms = np.linalg.norm(res.thrust_N, axis=1)
    assert s.u_max_N * (1 - 1e-3) <= norms.min() <= norms.max() <= s.u_max_N * (1 + 1e-12)
    assert res.constraint_violation > 1e-4
    _check_replay(res)


@pytest.mark.parametrize("bad", [dict(penalty_ratio=-0.1), dict(penalty_max=0.0), dict(bound_step=1.0),
                                 dict(gauss_newton_return=-1.0), dict(second_order_correction=-1),
                                 dict(converged_mu=-1.0), dict(continuation_tol_cost=0.0),
                                 dict(second_order_correction=1.5)])
def test_convergence_options_are_validated(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        DDPOptions(**bad)


def test_restoration_on_the_spheres_reaches_a_planted_reachable_target():
    """A target planted at the end of a control with every stage on the 1 N bound (paper
    case) is reached from a noisy copy of that control: the violation falls from 2e-2 to
    the tolerance, every stage staying on the sphere."""
    from ddp_baseline.result_file import ALL
    from ddp_baseline.saturation import restore_on_sphere

    s = Scenario.paper(u_max_N=1.0)
    prob = Problem.from_scenario(s, "mee", ALL, np.append(target_state(s, "mee"), 0.0), initial_state(s, "mee"))
    k = np.arange(s.n_stages)
    planted = np.stack([np.cos(0.3 * np.sin(k / 40)), 0.2 * np.sin(k / 25), 0.1 * np.cos(k / 60)], axis=1)
    planted *= prob.u_max / np.linalg.norm(planted, axis=1, keepdims=True)
    prob = prob.with_target(prob.rollout(planted)[-1], ALL)
    start = planted + 0.05 * prob.u_max * np.random.default_rng(3).standard_normal(planted.shape)
    before = prob.constraint(prob.rollout(start * prob.u_max / np.linalg.norm(start, axis=1, keepdims=True))[-1])
    u, xs, _ = restore_on_sphere(prob, start, tol_violation=1e-9)
    assert np.abs(before).max() > 1e-2
    assert np.abs(prob.constraint(xs[-1])).max() <= 1e-9
    assert np.allclose(np.linalg.norm(u, axis=1), prob.u_max, rtol=1e-12)
    np.testing.assert_array_equal(xs, prob.rollout(u))


def test_restoration_needs_a_bound():
    from ddp_baseline.saturation import restore_on_sphere

    s = Scenario.paper(u_max_N=None)
    prob = Problem.from_scenario(s, "mee", SLOW, np.append(target_state(s, "mee"), 0.0), initial_state(s, "mee"))
    with pytest.raises(ValueError, match="u_max"):
        restore_on_sphere(prob, np.ones((s.n_stages, 3)))
