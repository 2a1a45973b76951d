"""Robustness of the DDP solver: failed trials, fallback strategies, first guesses, statuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orbit_env import KeplerianElements, Scenario, propagate

import ddp_baseline
from ddp_baseline.solver import (
    DEFER, STAY, SWITCH, Candidate, DDPOptions, fallback_strategies, gauss_newton_switch, solve_problem, solve_robust,
)
from ddp_baseline.sweeps import BACKWARD_NOT_PD, FORWARD_NOT_FINITE, backward_sweep

from helpers import LinearModel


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
    code, stage, _ = backward_sweep(fz, fzz, True, us, 1.0, math.inf, math.inf, np.zeros(20, bool), np.zeros(nc), jac.T @ np.ones(nc),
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


def _step(eps: float, second: bool) -> Candidate:
    return Candidate(eps, np.zeros((2, 7)), np.zeros((1, 3)), 0.0, np.zeros(5), np.zeros(5), second, False, False,
                     0, 1.0, ())


def test_gauss_newton_switch_waits_while_the_second_order_steps_go_through():
    opts = DDPOptions()
    level, short = opts.gauss_newton_switch_mu, opts.short_step
    # below the switch level: never, whatever the iteration took
    assert gauss_newton_switch(opts, 0.5 * level, None) == STAY
    # at the level: at once when the iteration took no step, a Gauss-Newton one or a short one
    assert gauss_newton_switch(opts, level, None) == SWITCH
    assert gauss_newton_switch(opts, level, _step(1.0, second=False)) == SWITCH
    assert gauss_newton_switch(opts, 10.0 * level, _step(0.5 * short, second=True)) == SWITCH
    # a regularised second-order step of useful length: the next sweep decides
    assert gauss_newton_switch(opts, level, _step(1.0, second=True)) == DEFER
    assert gauss_newton_switch(opts, 10.0 * level, _step(short, second=True)) == DEFER
    # nothing to switch from without the second order, or with the switch off
    assert gauss_newton_switch(DDPOptions(second_order=False), 10.0 * level, None) == STAY
    assert gauss_newton_switch(DDPOptions(gauss_newton_switch_mu=math.inf), 1e30, None) == STAY


@pytest.mark.parametrize("bad", [dict(gauss_newton_switch_mu=0.0), dict(gauss_newton_switch_mu=-1.0),
                                 dict(short_step=1.5), dict(short_step=-0.1), dict(fallback=1)])
def test_new_options_are_validated(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        DDPOptions(**bad)


# ----------------------------------------------------------------------------- first guesses
from ddp_baseline.first_guess import (  # noqa: E402
    circular_velocity_change_km_s,
    first_guesses,
    guess_miss_km,
    tangential_thrust_N,
)


def _raise(days: float, km_per_day: float = 300.0, i_deg: float = 51.6, plane_deg: float = 0.0) -> Scenario:
    """A raise from 500 km at ``i_deg`` by ``km_per_day``, 600 stages a day, 0.6 N nominal, the
    1.5 N bound; the inclination and the node (from where the tangential guess drifts under
    J2) changed by ``plane_deg``."""
    from orbit_env.constants import R_EARTH_KM

    start = KeplerianElements(a_km=R_EARTH_KM + 500.0, e=0.01, i_deg=i_deg, raan_deg=0.0, argp_deg=0.0,
                              nu_deg=0.0)
    end = KeplerianElements(a_km=R_EARTH_KM + 500.0 + km_per_day * days, e=0.01, i_deg=i_deg + plane_deg,
                            raan_deg=0.0, argp_deg=0.0, nu_deg=0.0)
    base = Scenario.paper(tof_s=86400.0 * days, n_stages=int(600 * days), initial=start, target=end)
    # aim the node where the tangential guess drifts under J2
    raan = propagate(base, tangential_thrust_N(base)).kepler[-1, 3]
    return base.replace(target=KeplerianElements(**{**end.__dict__, "raan_deg": float(raan) + plane_deg}))


def test_tangential_guess_is_sized_by_the_rocket_equation():
    s = Scenario.paper()
    dv = circular_velocity_change_km_s(s)
    assert dv == pytest.approx(math.sqrt(398600.4418 / s.initial.a_km) - math.sqrt(398600.4418 / s.target.a_km))
    guess = tangential_thrust_N(s)
    assert guess.shape == (600, 3) and np.all(guess[:, 1:] == 0.0) and np.all(guess[:, 0] == guess[0, 0])
    # flown for the time of flight, the rocket equation gives back dv
    c = s.isp_s * 9.80665
    m_end = s.m0_kg - guess[0, 0] * s.tof_s / c
    assert c * math.log(s.m0_kg / m_end) == pytest.approx(dv * 1e3, rel=1e-12)
    lower = s.replace(initial=s.target, target=s.initial, nominal_thrust_N=(0.0, 0.0, 0.0))
    assert np.all(tangential_thrust_N(lower)[:, 0] == -guess[0, 0])
    assert np.all(tangential_thrust_N(s.replace(u_max_N=0.2, nominal_thrust_N=(0.1, 0.0, 0.0)))[:, 0] == 0.2)
    assert np.all(tangential_thrust_N(s.replace(target=s.initial)) == 0.0)
    # the guess lands near the target semi-major axis (750 km raise: within 10 km)
    assert guess_miss_km(s, guess) < 10.0


def test_auto_keeps_a_good_nominal_and_replaces_a_poor_one():
    assert [name for name, _ in first_guesses(Scenario.paper(), "auto")] == ["nominal", "tangential"]
    short = _raise(1.0)  # 0.6 N raises ~750 km a day: it misses a 300 km raise by more than 300 km
    assert guess_miss_km(short, first_guesses(short, "nominal")[0][1]) > 300.0
    assert [name for name, _ in first_guesses(short, "auto")] == ["tangential", "nominal"]
    assert [name for name, _ in first_guesses(short, "tangential")] == ["tangential"]
    with pytest.raises(ValueError, match="first_guess"):
        first_guesses(short, "lyapunov")
    with pytest.raises(ValueError, match="first_guess"):
        ddp_baseline.solve(short, first_guess="zero")


def test_paper_case_is_unchanged_by_the_auto_guess(paper):
    scenario, res = paper
    nominal = ddp_baseline.solve(scenario, first_guess="nominal")
    np.testing.assert_array_equal(nominal.thrust_N, res.thrust_N)
    assert nominal.iterations == res.iterations


def test_poor_nominal_and_built_guess_reach_the_same_optimum():
    s = _raise(1.0)
    auto = ddp_baseline.solve(s)
    nominal = ddp_baseline.solve(s, first_guess="nominal")
    assert auto.status == "converged" and nominal.status == "converged", (auto.status, nominal.status)
    assert auto.cost_N2s == pytest.approx(nominal.cost_N2s, rel=1e-7)
    assert auto.iterations < 40
    _check_replay(auto)


@pytest.mark.parametrize(("days", "i_deg", "plane_deg"), [
    (2.0, 51.6, 0.5), (10.0, 98.0, 0.5), (10.0, 0.5, 0.0),
    pytest.param(20.0, 51.6, 0.5, marks=pytest.mark.slow),  # 12,000 stages: 39 iterations, 52 s
])
def test_long_raises_converge_from_the_default_guess(days, i_deg, plane_deg):
    """Raises of 600 to 6,000 km at 300 km a day (about 30 to 200 revolutions), inclined or nearly
    equatorial, with a small plane change, converge from the scenario's default nominal
    (``first_guess="auto"``, which builds the tangential guess: the 0.6 N nominal would raise
    750 km a day, and escapes over 20 days) and replay."""
    s = _raise(days, i_deg=i_deg, plane_deg=plane_deg)
    res = ddp_baseline.solve(s)
    assert res.converged, res.status
    assert res.attempts[0].first_guess == "tangential"
    assert res.constraint_violation <= 1e-9
    _check_replay(res)


# ---------------------------------------------------------------------- infeasible vs failed
def _hard_target(u_max_N: float) -> Scenario:
    """The paper case with the target node and pericentre turned (RAAN 45, argp 90, i 88.5 deg)."""
    s = Scenario.paper(u_max_N=u_max_N)
    t = s.target
    return s.replace(target=KeplerianElements(a_km=t.a_km, e=t.e, i_deg=88.5, raan_deg=45.0, argp_deg=90.0,
                                              nu_deg=t.nu_deg))


def test_unreachable_target_is_certified_infeasible():
    """1.5 N cannot reach the hard target in 24 h: the bound-relaxed optimum's cost exceeds
    what any thrust within the bound can spend, u_max^2 tof."""
    res = ddp_baseline.solve(_hard_target(1.5), "mee")
    assert not res.converged and res.status.startswith("infeasible: "), res.status
    relaxed = ddp_baseline.solve(_hard_target(1.5).replace(u_max_N=None), "mee")
    assert relaxed.converged
    assert relaxed.cost_N2s > 1.5 ** 2 * 86400.0  # the certificate, checked independently
    assert f"{relaxed.cost_N2s:.6g} N^2 s" in res.status
    # the returned iterate is a usable bounded trajectory
    assert np.linalg.norm(res.thrust_N, axis=1).max() <= 1.5 * (1 + 1e-12)
    _check_replay(res)


def test_relaxed_optimum_within_the_bound_is_the_bounded_solution(paper):
    """Where the bounded iteration failed but the relaxed optimum lies inside the bound, that
    optimum is the bounded problem's and is returned, converged."""
    from ddp_baseline.bounds import check_bound

    scenario, bounded = paper
    failed = ddp_baseline.solve(scenario, "mee", max_iterations=1, fallback=False, certify_infeasible=False)
    assert not failed.converged
    relaxed = ddp_baseline.solve(scenario.replace(u_max_N=None), "mee")
    res = check_bound(failed, relaxed, "mee", True, "auto", {}, 0.0)
    assert res.status == "converged" and res.scenario == scenario
    assert res.cost_N2s == pytest.approx(bounded.cost_N2s, rel=1e-9)
    assert res.iterations == failed.iterations + relaxed.iterations
    _check_replay(res)


def test_outcome_is_read_from_the_structure_not_the_text(paper):
    """``outcome`` comes from ``converged`` and the certificate: rewording the status (the
    text for people) changes nothing, and the attempts account for every iteration."""
    import dataclasses

    from ddp_baseline import Certificate, CertificateKind, Outcome

    _, res = paper
    assert res.outcome is Outcome.CONVERGED and res.outcome == "converged" and f"{res.outcome}" == "converged"
    assert res.certificate is None
    assert [a.phase for a in res.attempts] == ["slow", "rendezvous 1/1"]
    # the bound-relaxed problem is solved first; its optimum is within the 1.5 N bound
    assert all(a.converged and a.first_guess == "nominal" and not a.bounded for a in res.attempts)
    assert sum(a.iterations for a in res.attempts) == res.iterations
    failed = dataclasses.replace(res, converged=False, status="infeasible: a status that says so")
    assert failed.outcome is Outcome.FAILED  # the text alone certifies nothing
    certified = dataclasses.replace(failed, status="slow: reworded", certificate=Certificate(CertificateKind.ENERGY, 1.0))
    assert certified.outcome is Outcome.INFEASIBLE
    assert ddp_baseline.INFEASIBLE_PREFIX == "infeasible: "


# ------------------------------------------------------------------------ many revolutions
def _leo_raise(revs: float, stages_per_rev: int = 50) -> Scenario:
    """The many-revolution raise of ``benchmarks/ddp_scale.py``."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "ddp_scale.py"
    spec = importlib.util.spec_from_file_location("ddp_scale", path)
    scale = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scale)
    return scale.leo_raise(revs, stages_per_rev)


@pytest.mark.slow
def test_hundred_revolution_raise_converges_from_the_default_guess():
    """100 revolutions at 50 stages a revolution (5000 stages) with J2: converged from the
    default first guess, replaying exactly; its rendezvous revolution count is 100."""
    s = _leo_raise(100)
    res = ddp_baseline.solve(s)
    assert res.status == "converged", res.status
    assert res.revolutions == 100 and res.iterations < 30
    _check_replay(res)


def test_one_heavily_damped_second_order_step_does_not_hand_the_raise_to_gauss_newton():
    """1,000 revolutions at 10 stages a revolution: the second-order sweep needs ``mu = 10``
    on one iteration and less from the next on. The Gauss-Newton switch waits for that next
    sweep and is dropped, so the solve keeps the second order's fast convergence (made at
    once, the switch hands it to Gauss-Newton steps of 1-10 % for some twenty iterations:
    33 in all). Converged in the slow stage and the rendezvous, replaying exactly."""
    res = ddp_baseline.solve(_leo_raise(1000, 10))
    assert res.status == "converged", res.status
    assert res.iterations < 20
    _check_replay(res)


def test_an_overflowing_bounded_stage_step_is_a_failed_sweep_not_an_exception():
    """A running cost so small that a stage's unconstrained step overflows (here 1e-300 with
    no regularisation) is reported as a sweep to regularise more, also with a thrust bound
    (the ball step and the projection on the sphere would otherwise divide by zero)."""
    model = LinearModel(np.eye(7), np.vstack([np.eye(3), np.zeros((4, 3))]), np.zeros(7), np.ones(7),
                        (0, 1, 2), 20)
    us = np.full((20, 3), 0.5)
    xs = model.rollout(us)
    fz, fzz = model.derivatives(xs, us, True)
    jac = model.constraint_jacobian()
    nc = jac.shape[0]
    out = (np.zeros((20, 3)), np.zeros((20, 3, 7)), np.zeros((20, 3, nc)), np.empty(2 + nc + nc * nc),
           np.zeros((20, 7, nc)), np.zeros((20, nc, nc)))
    code, stage, _ = backward_sweep(fz, fzz, True, us, 1e-300, math.inf, 1.0, np.zeros(20, bool), np.zeros(nc), jac.T @ np.full(nc, 1e10),
                                    np.zeros((7, 7)), np.ascontiguousarray(jac.T), np.ones(nc), 0.0,
                                    0.0, *out, *model.global_args(False, xs))
    assert code == BACKWARD_NOT_PD and stage == 19
