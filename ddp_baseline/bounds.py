"""Bounded problems decided from their bound-relaxed optimum: the energy argument, the
continuation on the bound (each step from the last solution flown closed loop under the new
bound), and the certificates of infeasibility (the energy argument, a saturated stationary
step, the violation minimised on the spheres of the bound). See :func:`decide_bound` and
:func:`check_bound`; :func:`ddp_baseline.solve` calls them."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from orbit_env.propagate import initial_state
from orbit_env.scenario import Scenario

from .feedback import neighbouring_feedback
from .model import Problem
from .orbit_model import OrbitModel
from .outcome import Attempt, Certificate, CertificateKind
from .result import INFEASIBLE_PREFIX, DDPResult, make_result, peak_thrust_N, rms_thrust_N
from .saturation import (SATURATION_TOL, STATIONARITY_TOL, restore_on_sphere, saturated,
                         violation_stationarity)
from .solver import CoreResult, DDPOptions, IterationRecord
from .subproblem import run_subproblem, unsolved
from .sweeps import FORWARD_OK

def into_bound(thrust: np.ndarray, u_max: float) -> np.ndarray:
    """``thrust (N, 3)`` with every stage longer than ``u_max`` scaled back onto it."""
    norms = np.linalg.norm(thrust, axis=1, keepdims=True)
    return thrust * np.minimum(1.0, u_max / np.maximum(norms, 1e-300))


def relaxed_attempts(relaxed: DDPResult) -> list[Attempt]:
    """The attempts of the bound-relaxed solve ``relaxed``, marked as such."""
    return [replace(a, bounded=False) for a in relaxed.attempts]


def _energy_certificate(relaxed: DDPResult, u_max: float) -> Certificate:
    """The energy argument's certificate from a bound-relaxed optimum whose RMS thrust exceeds
    ``u_max`` [N]."""
    return Certificate(CertificateKind.ENERGY, u_max, peak_thrust_N(relaxed), rms_thrust_N(relaxed),
                       relaxed_cost_N2s=relaxed.cost_N2s)


def _infeasible_status(relaxed: DDPResult, u_max: float, tof_s: float) -> str:
    """The ``"infeasible: ..."`` evidence of a bound-relaxed optimum whose RMS thrust exceeds
    ``u_max`` [N]."""
    return (f"{INFEASIBLE_PREFIX}the bound-relaxed optimum costs {relaxed.cost_N2s:.6g} N^2 s > "
            f"u_max_N^2 tof_s = {u_max ** 2 * tof_s:.6g} N^2 s (RMS thrust {rms_thrust_N(relaxed):.4g} N "
            f"> u_max_N = {u_max:.4g} N; it reaches the target with max |u| = "
            f"{peak_thrust_N(relaxed):.4g} N)")


#: The bound continuation gives up when a step would shrink the bound by less than this ratio.
MIN_BOUND_RATIO = 1.05


def _bounded_start(prob: Problem, states: np.ndarray, controls: np.ndarray,
                   gains: np.ndarray | None) -> np.ndarray | None:
    """The start of a bound-continuation step: the last solution ``(states, controls)``
    flown under the smaller bound ``prob.u_max`` with its neighbouring-optimal feedback
    ``gains`` (``None``: open loop), each control scaled into the bound. The feedback makes
    the unsaturated stages take up the thrust the bound cuts, so the start stays near the
    target instead of drifting over the remaining revolutions; ``None`` when the start leaves
    the physical orbits."""
    model = OrbitModel(prob)
    if gains is None:
        start = into_bound(controls, prob.u_max)
        xs, ok = prob.rollout(start), True
    else:
        n, nc = controls.shape[0], len(prob.idx)
        code, xs, start = model.forward(states, controls, np.zeros_like(controls), gains,
                                        np.zeros((n, 3, nc)), np.zeros(nc), 0.0)
        ok = code == FORWARD_OK
    return start if ok and model.unphysical(xs) is None else None


@dataclass
class _Account:
    """What an unsuccessful bound continuation did: its status, iterations, records and
    attempts."""

    status: str
    iterations: int
    history: list[IterationRecord]
    attempts: list[Attempt]


def decide_bound(scenario: Scenario, relaxed: DDPResult, opts: DDPOptions, user_callback,
                  t0: float) -> tuple[DDPResult | None, _Account | None]:
    """The bounded problem of ``scenario`` decided from ``relaxed``, its converged
    bound-relaxed optimum: ``(result, None)`` when decided (the relaxed optimum within the
    bound: converged; an RMS thrust over the bound: infeasible; the continuation on the
    bound converged, or ended saturated at a stationary point of the violation:
    infeasible), else ``(None, account)`` of the failed
    continuation, or ``(None, None)`` when the energy certificate holds but the relaxed
    optimum scaled into the bound leaves the physical orbits (:func:`solve` then runs the
    bounded solves and applies the certificate to their result).

    The continuation solves the full problem (all constrained elements, the relaxed
    optimum's revolution count) for decreasing bounds from the relaxed optimum's peak
    thrust: each is the last bound solved divided by a ratio of at most ``bound_step``,
    solved from that solution scaled into it, with its multipliers (intermediate bounds to
    ``continuation_tol``, no fallback strategies). A failed step is retried with the square
    root of its ratio, down to :data:`MIN_BOUND_RATIO`; a solved one lets the ratio grow
    back (squared). Each step starts from the last solution flown closed loop under the new
    bound (:func:`_bounded_start`), and after a failure from it scaled into the bound open
    loop. A failed step whose every stage is on its bound at a first-order stationary point
    of the violation (:func:`~ddp_baseline.saturation.violation_stationarity`) ends it as
    infeasible (a larger bound does not reach the target near this control, so neither
    does ``u_max_N``). The violation minimised with every stage on ``u_max_N``
    (:func:`_restore`: before the continuation from the relaxed optimum scaled into the
    bound when its RMS thrust is at least :data:`RESTORE_FIRST` of the bound, else once from
    the first failed step's iterate) ends it as infeasible when it stops stationary; when
    it reaches the target instead, that control starts the last step once more after it
    fails.
    """
    u_max = float(scenario.u_max_N)
    peak, rms = peak_thrust_N(relaxed), rms_thrust_N(relaxed)
    records, done = relaxed.history, relaxed_attempts(relaxed)
    if peak <= u_max:  # the relaxed optimum is within the bound: it is the bounded optimum
        return replace(relaxed, scenario=scenario, options=opts, attempts=relaxed_attempts(relaxed),
                       wall_s=time.perf_counter() - t0), None
    x0 = initial_state(scenario, relaxed.elements)
    target = np.append(relaxed.target_state, 0.0)
    problem = Problem.from_scenario(scenario, relaxed.elements, relaxed.constrained, target, x0)
    force = problem.stage_map.reference.force_N
    scale = problem.cost_scale_N2s
    u = relaxed.thrust_N / force
    b = relaxed.multipliers / scale
    xs_last, gains = relaxed.states, relaxed.feedback_neighbouring
    if rms > u_max:
        # certain without a bounded solve; the control returned is the relaxed optimum
        # scaled into the bound (it misses the target)
        u = into_bound(relaxed.thrust_N, u_max) / force
        xs = problem.rollout(u)
        if OrbitModel(problem).unphysical(xs) is not None:
            return None, None
        res = unsolved(problem, u, b, "", xs)
        status = f"{_infeasible_status(relaxed, u_max, scenario.tof_s)}; bounded solve not needed"
        return make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem, res, False,
                            status, relaxed.iterations, relaxed.revolutions, records, t0,
                            certificate=_energy_certificate(relaxed, u_max), attempts=done,
                            revolution_costs=relaxed.revolution_costs), None
    history: list[IterationRecord] = []
    attempts: list[Attempt] = []
    iterations = 0
    steps = 0
    ratio = opts.bound_step
    solved = peak  # the smallest bound solved so far (the relaxed optimum's peak)
    quick = replace(opts, fallback=False)  # a failed step is retried shorter, not harder
    restored = rms >= RESTORE_FIRST * u_max
    spheres = None  # a control with every stage on the bound that reaches the target
    if restored:
        # near the energy bound: the target may well be out of reach; the violation minimised
        # on the spheres says so before any bounded solve
        spheres, evidence = _restore(problem, into_bound(relaxed.thrust_N, u_max) / force, opts)
        if evidence is not None:
            status = (f"{INFEASIBLE_PREFIX}{evidence}, near the bound-relaxed optimum (max |u| = "
                      f"{peak:.4g} N, RMS {rms:.4g} N) scaled into the bound")
            return make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem, evidence.res,
                                False, status, relaxed.iterations, relaxed.revolutions, records, t0,
                                certificate=evidence.certificate(peak, rms), attempts=done,
                                revolution_costs=relaxed.revolution_costs), None
    tried_spheres = False
    while True:
        bound = solved / ratio
        if bound <= u_max * (1.0 + 1e-9):
            bound = u_max
        steps += 1
        phase = f"bound {steps} ({bound:.4g} N)"
        prob = replace(problem, u_max=bound / force)
        final = bound == u_max
        res, kkt = None, math.inf
        # from the closed-loop start, then (failed, not certified) from the open-loop one
        starts = [(gains, phase), (None, f"{phase} open loop")] if gains is not None else [(None, phase)]
        for start_gains, label in starts:
            start = _bounded_start(prob, xs_last, u, start_gains)
            if start is None:
                continue
            res = run_subproblem(prob, start, b, quick, label, final, user_callback, t0, scale)
            history += res.history
            attempts += res.attempts
            iterations += res.iterations
            kkt = (violation_stationarity(prob, res.states, res.controls)
                   if not res.converged and saturated(res.controls, prob.u_max) else math.inf)
            if res.converged or kkt <= STATIONARITY_TOL:
                break  # solved, or certified: the other start would not tell more
        if res is not None:
            if res.converged:
                if final:
                    return make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, prob, res,
                                        True, "converged", relaxed.iterations + iterations,
                                        relaxed.revolutions, records + history, t0, attempts=done + attempts,
                                        revolution_costs=relaxed.revolution_costs), None
                u, b, xs_last, solved = res.controls, res.multipliers, res.states, bound
                gains = (None if res.vxb_stage is None else
                         neighbouring_feedback(res.beta, res.gamma, res.vxb_stage, res.vbb_stage))
                ratio = min(opts.bound_step, ratio * ratio)
                continue
            if kkt <= STATIONARITY_TOL:
                # every stage at the bound, and no feasible first-order move reduces the
                # violation: outside the reach of this bound near this control, hence of the
                # smaller u_max too
                status = (f"{INFEASIBLE_PREFIX}at a bound of {bound:.4g} N every stage is within "
                          f"{SATURATION_TOL:.1%} of the bound and max|psi| = "
                          f"{float(np.max(np.abs(res.constraint))):.3g} is first-order stationary over "
                          f"the thrust balls (measure {kkt:.1e} <= {STATIONARITY_TOL:g}; {res.status}): "
                          f"the target is outside that bound's reach near this control; the continuation "
                          f"from the bound-relaxed optimum (max |u| = {peak:.4g} N, RMS "
                          f"{rms:.4g} N) solved down to a bound of {solved:.4g} N")
                certificate = Certificate(CertificateKind.SATURATION, bound, peak, rms,
                                          violation=float(np.max(np.abs(res.constraint))), measure=kkt,
                                          solved_down_to_N=solved)
                res.controls = into_bound(res.controls * force, u_max) / force
                res.states = problem.rollout(res.controls)
                if OrbitModel(problem).unphysical(res.states) is None:
                    return make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem, res,
                                        False, status, relaxed.iterations + iterations,
                                        relaxed.revolutions, records + history, t0,
                                        certificate=certificate, attempts=done + attempts,
                                        revolution_costs=relaxed.revolution_costs), None
            if not restored:
                # the first failed step: is the target within u_max_N's reach at all?
                restored = True
                spheres, evidence = _restore(problem, res.controls, opts)
                if evidence is not None:
                    status = (f"{INFEASIBLE_PREFIX}{evidence}; the continuation from the bound-relaxed "
                              f"optimum (max |u| = {peak:.4g} N, RMS {rms:.4g} N) solved "
                              f"down to a bound of {solved:.4g} N ({phase}: {res.status})")
                    return make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem,
                                        evidence.res, False, status, relaxed.iterations + iterations,
                                        relaxed.revolutions, records + history, t0,
                                        certificate=evidence.certificate(peak, rms, solved),
                                        attempts=done + attempts, revolution_costs=relaxed.revolution_costs), None
            if final and spheres is not None and not tried_spheres:
                # the last step failed from the last solution: once more from the control
                # on the spheres that reaches the target
                tried_spheres = True
                res = run_subproblem(problem, spheres, b, quick, f"{phase} from the spheres", True, user_callback,
                           t0, scale)
                history += res.history
                attempts += res.attempts
                iterations += res.iterations
                if res.converged:
                    return make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem, res,
                                        True, "converged", relaxed.iterations + iterations,
                                        relaxed.revolutions, records + history, t0, attempts=done + attempts,
                                        revolution_costs=relaxed.revolution_costs), None
        # a failed step: a shorter one from the last bound solved (the square root of the
        # ratio tried, which may be below the nominal one at the last step to u_max)
        tried = solved / bound
        ratio = math.sqrt(tried)
        if tried < MIN_BOUND_RATIO:
            why = "the start leaves the physical orbits" if res is None else res.status
            return None, _Account(f"{phase}: {why} (solved down to a bound of {solved:.4g} N)",
                                  iterations, history, attempts)


#: The violation on the spheres is minimised before the continuation on the bound when the
#: bound-relaxed optimum's RMS thrust is at least this fraction of ``u_max_N`` (else after
#: its first failed step).
RESTORE_FIRST = 0.85


@dataclass
class _Evidence:
    """A stationary smallest violation on the spheres of ``u_max_N`` (:func:`_restore`)."""

    u_max: float
    violation: float
    measure: float
    res: CoreResult

    def certificate(self, peak: float, rms: float, solved: float = math.nan) -> Certificate:
        """The restoration's :class:`~ddp_baseline.outcome.Certificate` (``peak``, ``rms``: the
        bound-relaxed optimum's thrust [N]; ``solved``: the smallest bound the continuation
        solved, if it ran)."""
        return Certificate(CertificateKind.RESTORATION, self.u_max, peak, rms, violation=self.violation,
                           measure=self.measure, solved_down_to_N=solved)

    def __str__(self) -> str:
        return (f"at u_max_N = {self.u_max:.4g} N the smallest violation found with every stage on the "
                f"bound, max|psi| = {self.violation:.3g}, is first-order stationary over the thrust balls "
                f"(measure {self.measure:.1e} <= {STATIONARITY_TOL:g}): the target is outside the "
                f"bound's reach near this control")


def _restore(problem: Problem, controls: np.ndarray, opts: DDPOptions) -> tuple[np.ndarray | None,
                                                                                 _Evidence | None]:
    """The violation of ``problem`` minimised with every stage on its bound
    (:func:`~ddp_baseline.saturation.restore_on_sphere`) from ``controls`` (adimensional):
    ``(control, None)`` when it reaches the target (``tol_constraint``), ``(None, evidence)``
    when it stops at a first-order stationary violation (the target is out of reach), else
    ``(None, None)``; trajectories off the physical orbits give ``(None, None)``."""
    u, xs, measure = restore_on_sphere(problem, controls, tol_violation=opts.tol_constraint)
    if OrbitModel(problem).unphysical(xs) is not None:
        return None, None
    violation = float(np.max(np.abs(problem.constraint(xs[-1]))))
    if violation <= opts.tol_constraint:
        return u, None
    if measure <= STATIONARITY_TOL:
        force = problem.stage_map.reference.force_N
        return None, _Evidence(problem.u_max * force, violation, measure, unsolved(problem, u, None, "", xs))
    return None, None


def check_bound(result: DDPResult, relaxed: DDPResult, elements: str, rendezvous: bool,
                 first_guess: str, options: dict[str, Any], t0: float, retry: bool = True,
                 callback: Callable[[IterationRecord], None] | None = None,
                 relaxed_counted: bool = False) -> DDPResult:
    """After a failed bounded solve ``result``: tell an unreachable target from a solver
    failure with ``relaxed``, the solve of the bound-relaxed problem (see :func:`solve`,
    *Statuses*); ``retry``: when the energy argument does not decide, solve the bounded
    problem once more from the relaxed optimum scaled into the bound (``callback`` sees its
    iterations). The relaxed solve's iterations and records join the result's unless
    ``relaxed_counted`` (they are already in it)."""
    scenario = result.scenario
    u_max = float(scenario.u_max_N)
    if not relaxed_counted:  # the relaxed solve is part of this solve's work
        result = replace(result, iterations=result.iterations + relaxed.iterations,
                         history=result.history + relaxed.history,
                         attempts=result.attempts + relaxed_attempts(relaxed))
    if not relaxed.converged:
        result.status += f" (bound-relaxed problem not solved either: {relaxed.status})"
        result.wall_s = time.perf_counter() - t0
        return result
    peak = peak_thrust_N(relaxed)
    rms = rms_thrust_N(relaxed)
    if peak <= u_max:  # the relaxed optimum is within the bound: it is the bounded optimum
        return replace(relaxed, scenario=scenario, iterations=result.iterations, history=result.history,
                       attempts=result.attempts, wall_s=time.perf_counter() - t0)
    if rms > u_max:
        # every control within the bound costs at most u_max^2 tof < the relaxed minimum
        result.status = f"{_infeasible_status(relaxed, u_max, scenario.tof_s)}; bounded solve: {result.status}"
        result.certificate = _energy_certificate(relaxed, u_max)
        result.wall_s = time.perf_counter() - t0
        return result
    # undecided by the energy argument: the bounded problem again, from the relaxed optimum
    # scaled into the bound
    start = into_bound(relaxed.thrust_N, u_max)
    evidence = (f"bound-relaxed optimum: max |u| = {peak:.4g} N, RMS {rms:.4g} N; reachable "
                f"with u_max_N >= {peak:.4g} N")
    if not retry:
        result.status += f" ({evidence})"
        result.wall_s = time.perf_counter() - t0
        return result
    from .strategy import solve  # the strategy calls this module; this call goes back through it

    try:
        again = solve(scenario, elements, rendezvous, callback, start, first_guess, half_turn=False,
                      **dict(options, certify_infeasible=False, fallback=False))
    except ValueError as exc:  # the scaled optimum leaves the physical orbits
        result.status += f" ({evidence}; scaled into the bound it is unusable: {exc})"
        result.wall_s = time.perf_counter() - t0
        return result
    again.iterations += result.iterations
    again.history = result.history + again.history
    again.attempts = result.attempts + again.attempts
    again.wall_s = time.perf_counter() - t0
    if not again.converged:
        again.status = (f"{result.status}; from the bound-relaxed optimum scaled into the bound: "
                        f"{again.status} ({evidence})")
    return again
