"""Minimum-propellant transfers: a smoothing continuation from the energy optimum.

The propellant ``sum_k |T_k| dt / (Isp g0)`` is not differentiable where the thrust is zero,
and its optimum is bang-bang: each stage's thrust on the bound or zero, but for a stage or
two at each switch (the thrust is constant over a stage, so a switch between stage
boundaries shows as an intermediate thrust). The DDP solves instead the smoothed problems
``min w sum_k l_s(u_k)``, ``l_s(u) = sqrt(|u|^2 + s^2) - s`` (:meth:`Problem.propellant`;
``l_s`` is ``|u|`` less at most ``s``), for the decreasing smoothings ``s_j = u_max *
SMOOTHING_START * SMOOTHING_FACTOR^j`` down to ``u_max * SMOOTHING_END``, each warm-started by
the optimum before it (controls and multipliers), the first by the energy optimum (for ``s >>
|u|``, ``l_s`` is ``|u|^2 / 2 s``, the energy's cost). The last optimum is the answer.

Its distance to the non-smooth optimum is bounded: ``l_s <= |u|`` everywhere, so the
smoothed problem's optimum ``J_s*`` is no more than the propellant optimum ``P*``, and the
answer's propellant ``P`` exceeds ``P*`` by at most ``P - J_s* = sum_k (|u_k| - l_s(u_k))``
(:attr:`DDPResult.propellant_bound_kg`; a bound as far as both optima are the global ones of
their problems, which for these non-convex problems the solver cannot prove).

The stage model of the smoothed cost in the backward sweep: :mod:`ddp_baseline.sweeps`
(module doc and ``_propellant_model``).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from orbit_env.constants import G0_M_S2

from .model import Problem
from .result import DDPResult, make_result
from .solver import IterationRecord
from .subproblem import run_subproblem

#: The first smoothing, relative to the thrust bound.
SMOOTHING_START = 1.0
#: The ratio of successive smoothings (measured on the paper case: 0.3 converges every step;
#: each step's optimum starts the next close enough for Newton's steps).
SMOOTHING_FACTOR = 0.3
#: The last smoothing, relative to the thrust bound: the answer's propellant is then within
#: ``N s`` of the smoothed optimum's (2e-6 of the paper case's).
SMOOTHING_END = 1e-6
#: A stage counts as burning when its thrust is above this fraction of the bound (arcs).
BURN_FRACTION = 0.5


def smoothings(u_max: float) -> list[float]:
    """The smoothings of the continuation (units of ``u_max``), largest first."""
    out = []
    s = SMOOTHING_START
    while s > SMOOTHING_END * (1.0 + 1e-9):
        out.append(s * u_max)
        s *= SMOOTHING_FACTOR
    out.append(SMOOTHING_END * u_max)
    return out


def thrust_arcs(thrust_N: np.ndarray, u_max_N: float) -> tuple[int, int]:
    """``(burn arcs, coast arcs)``: runs of stages whose thrust ``(N, 3)`` [N] is above / at
    most :data:`BURN_FRACTION` of the bound ``u_max_N`` [N]."""
    burning = np.linalg.norm(thrust_N, axis=1) > BURN_FRACTION * u_max_N
    if len(burning) == 0:
        return 0, 0
    starts = np.flatnonzero(np.diff(burning.astype(np.int8))) + 1
    kinds = np.concatenate([burning[:1], burning[starts]])
    return int(np.count_nonzero(kinds)), int(np.count_nonzero(~kinds))


def minimum_propellant(energy: DDPResult, user_callback, t0: float) -> DDPResult:
    """The minimum-propellant transfer by the smoothing continuation (module doc) from the
    converged energy optimum ``energy`` of the same scenario, in its own frame.

    An energy solve that did not converge is returned as it is (``cost="propellant"``, its
    status prefixed with ``"energy optimum: "`` unless infeasible, no energy optimum's
    propellant). A continuation step that
    does not converge ends the solve unconverged with the last converged step's optimum (a
    transfer that meets the constraints), the status saying at which smoothing it stopped.
    """
    scenario = energy.scenario
    if not energy.converged:
        status = energy.status if energy.certificate is not None else f"energy optimum: {energy.status}"
        return replace(energy, cost="propellant", status=status)
    problem = Problem.from_scenario(scenario, energy.elements, energy.constrained,
                                    np.append(energy.target_state, 0.0), energy.states[0])
    force = problem.stage_map.reference.force_N
    u = energy.thrust_N / force
    # the energy's multipliers as the first smoothed problem's: there l_s ~ |u|^2 / 2 s
    b = energy.multipliers / problem.cost_scale_N2s
    opts = energy.options
    history: list[IterationRecord] = list(energy.history)
    attempts = list(energy.attempts)
    iterations = energy.iterations
    last = None
    status = "converged"
    steps = smoothings(problem.u_max)
    for j, s in enumerate(steps):
        prob = problem.propellant(s)
        if j == 0:
            b = b * prob.weight / (2.0 * s * problem.weight)
        phase = f"propellant {j + 1}/{len(steps)}"
        res = run_subproblem(prob, u, b, opts, phase, True, user_callback, t0, prob.impulse_scale_Ns)
        history += res.history
        attempts += res.attempts
        iterations += res.iterations
        if not res.converged:
            status = f"{phase} (smoothing {s * force:.3g} N): {res.status}"
            break
        last = (prob, res)
        u, b = res.controls, res.multipliers
    if last is None:  # not even the first step: the energy optimum is what there is
        return replace(energy, cost="propellant", converged=False, status=status, history=history,
                       attempts=attempts, iterations=iterations, energy_propellant_kg=energy.propellant_kg,
                       wall_s=time.perf_counter() - t0)
    prob, res = last
    result = make_result(scenario, energy.elements, energy.rendezvous, opts, prob, res, status == "converged",
                         status, iterations, energy.revolutions, history, t0, attempts=attempts,
                         revolution_costs=energy.revolution_costs)
    smoothed = prob.cost(result.thrust_N / force) * prob.impulse_scale_Ns  # J_s [N s]
    isp_g0 = scenario.isp_s * G0_M_S2
    return replace(result, cost="propellant", energy_propellant_kg=energy.propellant_kg,
                   smoothing_N=prob.smoothing * force,
                   propellant_bound_kg=max(0.0, result.impulse_Ns - smoothed) / isp_g0)
