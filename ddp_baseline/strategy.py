"""The strategy of :func:`solve` (paper section 3), from the first guesses to the result.

Two-stage strategy of the paper:

1. *Slow stage*: only the five slow elements (``a, e, i, raan, argp`` or ``p, f, g, h, k``)
   are constrained, from the scenario's constant nominal thrust.
2. *Rendezvous*: the fast angle (true anomaly ``nu`` or true longitude ``L``) is added. Its
   required value is the target angle plus ``2 pi k`` with the revolution count ``k`` chosen
   so that it is closest to the fast angle reached by the slow-stage solution (angles are
   unwrapped, so this is exact). A continuation over ``[f_0, f_1, ..., f_req]`` (equal
   steps of at most ``continuation_step_rad``, from the slow-stage value ``f_0``) solves a
   sequence of problems, each warm-started (controls and multipliers) by the previous one;
   intermediate problems are solved to ``continuation_tol``, the last to ``tol_constraint``.
   With :attr:`DDPOptions.revolution_search` ``= n > 0`` the continuation is solved for every
   count ``k - n, ..., k + n`` around that nearest ``k`` (:func:`revolution_counts`), each from
   the same slow-stage solution, and the converged one of least cost is kept
   (:attr:`DDPResult.revolutions`; every count's cost in :attr:`DDPResult.revolution_costs`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from orbit_env.dynamics import element_code
from orbit_env.elements import half_turn_kepler
from orbit_env.propagate import check_kepler_regular, check_thrust, initial_state, target_state, terminal_error
from orbit_env.scenario import Scenario
from orbit_env.validation import check_bool

from .bounds import check_bound, decide_bound, relaxed_attempts
from .first_guess import FIRST_GUESSES, first_guesses, guidance_thrust_N, tangential_thrust_N
from .model import Problem
from .orbit_model import OrbitModel
from .outcome import Attempt
from .propellant import minimum_propellant
from .result import DDPResult, make_result, peak_thrust_N, rms_thrust_N
from .result_file import ALL, COSTS, SLOW
from .solver import CoreResult, DDPOptions, IterationRecord
from .subproblem import GuardedCallback, finite, run_subproblem


def nearest_revolution(fast_final: float, fast_target: float) -> int:
    """``k`` such that ``fast_target + 2 pi k`` is closest to ``fast_final``."""
    return int(round((fast_final - fast_target) / (2.0 * math.pi)))


def continuation_targets(f0: float, f_req: float, max_step: float) -> np.ndarray:
    """``[f_1, ..., f_req]``: equal steps of at most ``max_step`` from ``f0`` (excluded)."""
    n = max(1, int(math.ceil(abs(f_req - f0) / max_step - 1e-12)))
    return f0 + (f_req - f0) * np.arange(1, n + 1) / n


def check_solve_request(scenario: Scenario, elements: str, rendezvous: Any, first_guess: str, cost: str,
                  options: dict[str, Any]) -> tuple[DDPOptions, bool]:
    """``(DDPOptions(**options), rendezvous)`` for a :func:`solve` request, or a ``ValueError``
    naming the argument that cannot be solved (unknown option, first guess, element set or
    cost; not a Scenario; propellant without a bound; a shadow the optimiser refuses)."""
    unknown = set(options) - set(DDPOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown DDP option(s) {sorted(unknown)}; valid: "
                         f"{sorted(DDPOptions.__dataclass_fields__)}")
    opts = DDPOptions(**options)
    if first_guess not in FIRST_GUESSES:
        raise ValueError(f"first_guess must be one of {FIRST_GUESSES}, got {first_guess!r}")
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be an orbit_env.Scenario, got {type(scenario).__name__}")
    element_code(elements)
    rendezvous = check_bool("rendezvous", rendezvous)
    if cost not in COSTS:
        raise ValueError(f"cost must be one of {list(COSTS)}, got {cost!r}")
    if cost == "propellant" and scenario.u_max_N is None:
        raise ValueError("cost='propellant' needs a thrust bound: scenario.u_max_N is None (without one "
                         "the minimum-propellant thrust is impulsive); set e.g. scenario.replace(u_max_N=1.5)")
    check_shadow(scenario)
    return opts, rendezvous


def solve(
    scenario: Scenario,
    elements: str = "mee",
    rendezvous: bool = True,
    callback: Callable[[IterationRecord], None] | None = None,
    initial_thrust_N: np.ndarray | None = None,
    first_guess: str = "auto",
    half_turn: bool | None = None,
    cost: str = "energy",
    **options: Any,
) -> DDPResult:
    """Solves the scenario's minimum-``sum |u|^2 dt`` (or minimum-propellant) transfer by DDP.

    Args:
        scenario: The transfer (physical units); the solver integrates its stage map
            (``n_stages`` stages of ``n_substeps`` RK4 steps), the environment's.
        elements: ``"mee"`` or ``"kepler"`` (refused for singular orbits).
        rendezvous: Also constrain the fast angle (continuation); ``False`` stops after the
            slow-element stage.
        callback: Called with an :class:`IterationRecord` after every iteration; an
            exception it raises propagates out of :func:`solve` unchanged.
        initial_thrust_N: First guess ``(n_stages, 3)`` [N] TNH; ``None``: built as
            ``first_guess`` says.
        first_guess: ``"auto"`` (default), ``"nominal"``, ``"tangential"`` or ``"guidance"``
            (:func:`ddp_baseline.first_guess.first_guesses`): the scenario's constant
            ``nominal_thrust_N``, a tangential thrust sized from the circular-orbit
            velocity change, or the thrust of the linear-guidance law flown through the
            environment (needs ``u_max_N``); ``"auto"`` takes the nominal unless its
            semi-major axis misses the target's by more than the whole change. With ``fallback`` (default) a solve
            that does not converge from the first guess is repeated from the next one
            (``"nominal"`` and ``"auto"``: the other guess; ``initial_thrust_N``: the
            tangential guess); the status then names each attempt
            (``"...; tangential guess: ..."``).
        half_turn: Solve the transfer in the inertial frame turned half a revolution about
            its x axis (:meth:`orbit_env.Scenario.half_turned`): the same dynamics and
            controls, with retrograde orbits made prograde. The modified equinoctial
            elements are singular at ``i = 180 deg`` (``h, k`` grow as ``tan(i / 2)``), so
            near-retrograde transfers are better conditioned there. ``None`` (default): when
            ``elements == "mee"`` and the mean of the initial and target inclinations exceeds
            :data:`HALF_TURN_DEG`. The result is the given scenario's, with
            :attr:`DDPResult.half_turned` set (its states are the half-turned orbit's).
        cost: ``"energy"`` (default): the paper's ``sum |u_k|^2 dt``; ``"propellant"``: the
            propellant ``sum |u_k| dt / (Isp g0)``, by a smoothing continuation from the
            energy optimum (:mod:`ddp_baseline.propellant`; needs ``u_max_N``). The result then
            has :attr:`DDPResult.propellant_kg` against
            :attr:`DDPResult.energy_propellant_kg`, its thrust arcs and the smoothing's bound
            on its distance to the non-smooth optimum; its statuses are those below, or
            ``"energy optimum: <status>"`` when the energy optimum was not found, or
            ``"propellant j/n (smoothing s N): <reason>"`` when a continuation step failed
            (the result is then the last step's converged optimum).
        **options: Fields of :class:`DDPOptions`.

    Returns:
        A :class:`DDPResult` (also when the solver fails: the last accepted iterate, with
        ``converged=False`` and the reason in ``status``). Its trajectory is always physical:
        iterates whose mass is used up, whose pericentre is below the Earth's surface or
        whose orbit is not elliptic are rejected as failed line-search trials, and an
        unconverged status counts them (``"... (n non-physical trial steps rejected)"``).

    Statuses (``DDPResult.status``; :attr:`DDPResult.outcome` gives the class):

    * ``"converged"``: every sub-problem met ``tol_constraint`` (exactly this string).
    * ``"infeasible: <evidence>"`` (:data:`INFEASIBLE_PREFIX`). With a thrust bound (and
      ``certify_infeasible``) the bound-relaxed problem (``u_max_N=None``) is solved first.
      If its optimum costs more than ``u_max_N^2 tof_s``, the most any control within the
      bound can spend, no control within the bound reaches the target (certain as far as
      the relaxed optimum is the global one): the evidence gives that cost, the RMS thrust
      and the relaxed optimum's max ``|u|`` (a bound that does reach the target), then
      ``"bounded solve not needed"`` (or ``"bounded solve: <failure>"`` when the relaxed
      problem was solved after a failed bounded solve). Otherwise a continuation on the
      bound runs from the relaxed optimum (see :func:`decide_bound`); when one of its
      steps ends with every stage on the bound at a first-order stationary point of the
      violation (:func:`~ddp_baseline.saturation.violation_stationarity`), the evidence is
      ``"at a bound of B N every stage is within 0.1% of the bound and max|psi| = V is
      first-order stationary over the thrust balls ..."`` with the smallest bound solved
      (a local certificate). Before the continuation when the relaxed optimum's RMS thrust
      is at least :data:`RESTORE_FIRST` of the bound, else after its first failed step, the
      violation is minimised with every stage on ``u_max_N``
      (:func:`~ddp_baseline.saturation.restore_on_sphere`); when that stops at a first-order
      stationary point the evidence is ``"at u_max_N = B N the smallest violation found with
      every stage on the bound, max|psi| = V, is first-order stationary over the thrust balls
      ..."`` (also local). When the relaxed optimum lies within the bound, it is the
      bounded optimum and is returned as ``"converged"``.
    * Anything else is a failure: ``"<phase>: <reason>"`` with phase ``slow`` or
      ``rendezvous j/n`` and reason ``max_iterations``, ``line_search_failed``,
      ``regularisation_limit``, ``derivatives_not_finite``, ``initial_guess_not_finite`` or
      ``numerical_error: ...``; each fallback strategy adds ``"; <strategy>: <reason>"``
      (``global``, ``gauss-newton``), each further first guess ``"; <name> guess: ..."``,
      a failed continuation on the bound ``"; from the bound-relaxed optimum by continuation
      on the bound: ..."``; suffixes ``" (n non-physical trial steps rejected)"``,
      ``" (rendezvous not attempted)"`` and, with a bound, what the relaxed problem showed.

    Raises:
        ValueError: unknown option or element set, a ``rendezvous`` that is not a bool (a
            ``half_turn`` that is not a bool or None), Keplerian elements on a singular
            orbit, a first guess of the wrong shape / over
            ``u_max`` / giving a non-finite or non-physical trajectory.
    """
    t0 = time.perf_counter()
    opts, rendezvous = check_solve_request(scenario, elements, rendezvous, first_guess, cost, options)
    if first_guess == "guidance" and initial_thrust_N is None:
        # flown once, on the bounded scenario: every sub-solve (half-turned, relaxed, the
        # propellant's energy start) begins from the same thrust
        initial_thrust_N = guidance_thrust_N(scenario)
    if half_turn is None:
        half_turn = elements == "mee" and retrograde(scenario) and scenario.shadow == "none"
    if check_bool("half_turn", half_turn):
        turned = solve(scenario.half_turned(), elements, rendezvous, callback, initial_thrust_N, first_guess,
                       half_turn=False, cost=cost, **options)
        return _in_own_frame(turned, scenario, t0)
    if callback is not None and not callable(callback):
        raise ValueError(f"callback must be callable or None, got {callback!r}")
    if cost == "propellant":
        energy = solve(scenario, elements, rendezvous, callback, initial_thrust_N, first_guess, half_turn=False,
                       **options)
        return minimum_propellant(energy, None if callback is None else GuardedCallback(callback), t0)
    if elements == "kepler":
        check_kepler_regular(scenario)
    x0 = initial_state(scenario, elements)
    target = np.append(target_state(scenario, elements), 0.0)
    problem = Problem.from_scenario(scenario, elements, SLOW, target, x0)
    force = problem.stage_map.reference.force_N
    model = OrbitModel(problem)
    if initial_thrust_N is None:
        guesses = first_guesses(scenario, first_guess)
    else:
        guesses = [("guidance" if first_guess == "guidance" else "given",
                    check_thrust(initial_thrust_N, scenario, "initial_thrust_N"))]
        if opts.fallback:
            guesses.append(("tangential", tangential_thrust_N(scenario)))
    user_callback = None if callback is None else GuardedCallback(callback)
    history: list[IterationRecord] = []
    attempts: list[Attempt] = []
    iterations = 0
    statuses = []
    attempt = relaxed = None
    def solve_relaxed() -> DDPResult:
        guided = first_guess == "guidance"  # the relaxed problem from the same guess (it has no bound to fly by)
        return solve(scenario.replace(u_max_N=None), elements, rendezvous, callback,
                     initial_thrust_N if guided else None, first_guess, half_turn=False,
                     **dict(options, certify_infeasible=False))

    continued = False
    relaxed_first = scenario.u_max_N is not None and opts.certify_infeasible and initial_thrust_N is None
    if relaxed_first:
        # the bound-relaxed problem first: it decides most bounded problems outright (its
        # optimum within the bound, or an RMS thrust over it) and warm-starts the rest
        relaxed = solve_relaxed()
        decided, failure = (decide_bound(scenario, relaxed, opts, user_callback, t0) if relaxed.converged
                            else (None, None))
        if decided is not None:
            return decided
        # undecided: the relaxed solve's work, and the continuation's, are this solve's
        history += relaxed.history
        attempts += relaxed_attempts(relaxed)
        iterations += relaxed.iterations
        continued = failure is not None
        if continued:
            history += failure.history
            attempts += failure.attempts
            iterations += failure.iterations
    unusable = []
    for j, (name, thrust) in enumerate(guesses):
        u_init = thrust / force
        why = model.unphysical(problem.rollout(u_init))
        if why is not None:
            # the guess asked for must be usable; "auto" passes over an unusable one
            if j == 0 and (initial_thrust_N is not None or first_guess != "auto"):
                raise ValueError(
                    f"the first guess leaves the physical orbits ({why}); choose another "
                    "initial_thrust_N, scenario.nominal_thrust_N, or a scenario with more "
                    "propellant (m0_kg, isp_s)")
            unusable.append(f"{name}: {why}")
            continue
        attempt = _solve_from(problem, u_init, target, rendezvous, opts, user_callback, t0)
        history += attempt.history
        attempts += [replace(a, first_guess=name) for a in attempt.attempts]
        iterations += attempt.iterations
        statuses.append(f"{name} guess: {attempt.status}" if statuses or continued else attempt.status)
        if attempt.converged or not opts.fallback:
            break
        if relaxed is None and scenario.u_max_N is not None and opts.certify_infeasible:
            # before another first guess: is the target within the bound's reach at all?
            relaxed = solve_relaxed()
            if relaxed.converged and (rms_thrust_N(relaxed) > scenario.u_max_N
                                      or peak_thrust_N(relaxed) <= scenario.u_max_N):
                break  # infeasible, or the relaxed optimum is the bounded one
    if continued:
        statuses.append(f"from the bound-relaxed optimum by continuation on the bound: {failure.status}")
    if attempt is None:
        raise ValueError(
            f"every first guess leaves the physical orbits ({'; '.join(unusable)}); pass "
            "initial_thrust_N, or a scenario with more propellant (m0_kg, isp_s)")
    status = attempt.status if attempt.converged else "; ".join(statuses)
    result = make_result(scenario, elements, rendezvous, opts, attempt.problem, attempt.res,
                          attempt.converged, status, iterations, attempt.revolutions, history, t0,
                          attempts=attempts, revolution_costs=attempt.revolution_costs)
    if result.revolution_costs is not None and result.converged:
        # the chosen count's cost as the result states it (the search compared J * J_scale)
        result.revolution_costs[result.revolutions] = result.cost_N2s
    if not result.converged and scenario.u_max_N is not None and opts.certify_infeasible:
        if relaxed is None:
            relaxed = solve_relaxed()
        result = check_bound(result, relaxed, elements, rendezvous, first_guess, options, t0,
                              retry=not continued, callback=callback, relaxed_counted=relaxed_first)
    return result


#: :func:`solve` works in the half-turned frame (``half_turn=None``, MEE) when the mean of the
#: initial and target inclinations exceeds this [deg]: there ``tan(i / 2)`` in the MEE's
#: ``h, k`` is over 11 and grows without bound towards 180 deg, where the half-turned orbit's
#: is under 0.09 and goes to 0. Measured on the benchmark suite (``docs/DDP_NOTES.md``,
#: *Retrograde transfers*): below about 170 deg the frame changes a few outcomes either way
#: and the CPU time not at all; within a degree of 180 deg it decides them.
HALF_TURN_DEG = 170.0


#: Narrowest shadow switch the optimiser differentiates [deg]: below it the switch is too steep
#: for the stage map's RK4 steps and its derivatives overflow.
MIN_SHADOW_SMOOTHING_DEG = 0.05


def check_shadow(scenario: Scenario) -> None:
    """Refuses a shadow the optimiser cannot differentiate (the exact switch, or one too steep)."""
    if scenario.shadow != "none" and scenario.shadow_smoothing_deg < MIN_SHADOW_SMOOTHING_DEG:
        raise ValueError(
            f"the optimiser needs a smoothed shadow: shadow_smoothing_deg must be >= "
            f"{MIN_SHADOW_SMOOTHING_DEG} with shadow {scenario.shadow!r}, got {scenario.shadow_smoothing_deg} "
            "(the exact switch has no derivatives; 1-3 deg is a good start, and the env flies the same model)")


def retrograde(scenario: Scenario) -> bool:
    """Whether the mean of the scenario's initial and target inclinations exceeds
    :data:`HALF_TURN_DEG` (:func:`solve` then works in its half-turned frame)."""
    return 0.5 * (scenario.initial.i_deg + scenario.target.i_deg) > HALF_TURN_DEG


def _in_own_frame(turned: DDPResult, scenario: Scenario, t0: float) -> DDPResult:
    """The result ``turned`` of ``scenario.half_turned()`` as the result of ``scenario``:
    the Keplerian elements and terminal error turned back, the states left in the
    half-turned frame (``half_turned``)."""
    kep = half_turn_kepler(turned.kepler, degrees=True)
    return replace(turned, scenario=scenario, kepler=kep, half_turned=True,
                   terminal_error=terminal_error(kep[-1], scenario.target.as_array()),
                   wall_s=time.perf_counter() - t0)


@dataclass
class _GuessRun:
    """One two-stage solve from one first guess."""

    problem: Problem
    res: CoreResult
    converged: bool
    status: str
    iterations: int
    revolutions: int | None
    history: list[IterationRecord]
    attempts: list[Attempt]
    #: ``{k: cost_N2s}`` of every revolution count solved (``None``: did not converge), in
    #: the order solved; ``None`` without a revolution search.
    revolution_costs: dict[int, float | None] | None = None


def revolution_counts(nearest: int, search: int, fast_start: float = -math.inf,
                      fast_target: float = 0.0) -> list[int]:
    """The revolution counts a search of ``search`` solves, in order: the nearest count
    first, then ``nearest - 1, nearest + 1, nearest - 2, ...`` (``search = 0``: ``[nearest]``).

    A count other than the nearest is left out when it is below 1 or its fast-angle target
    ``fast_target + 2 pi k`` is not ahead of the initial fast angle ``fast_start``: the
    spacecraft cannot fly its orbit backwards, and a count of fewer revolutions than the
    transfer's own motion gives is only worth trying while it still flies at least one."""
    out = [nearest]
    for d in range(1, search + 1):
        out += [k for k in (nearest - d, nearest + d) if k >= 1 and fast_target + 2.0 * math.pi * k > fast_start]
    return out


@dataclass
class _Rendezvous:
    """The rendezvous continuation to one revolution count."""

    problem: Problem
    res: CoreResult
    converged: bool
    status: str
    iterations: int
    history: list[IterationRecord]
    attempts: list[Attempt]


def _solve_from(problem: Problem, u_init: np.ndarray, target: np.ndarray, rendezvous: bool,
                opts: DDPOptions, user_callback, t0: float) -> _GuessRun:
    """The paper's two-stage strategy (module doc) from the adimensional first guess ``u_init``.

    With ``opts.revolution_search = n > 0`` the rendezvous continuation is solved for every
    count of :func:`revolution_counts` from the slow-stage solution, and the converged one of
    least cost is returned (an exact tie keeps the count solved first, so the nearest count
    wins ties); when none converges, the nearest count's failure is returned, as without the
    search. A count whose continuation reaches an intermediate optimum costlier than the
    cheapest converged count so far is abandoned there (see :func:`_rendezvous`). The
    iterations, history and attempts are those of every count solved; the phases of the
    counts other than the nearest one are labelled ``"rendezvous j/n (k = K)"``.
    """
    scale = problem.cost_scale_N2s

    def run(prob: Problem, u, b, phase: str, final: bool) -> CoreResult:
        return run_subproblem(prob, u, b, opts, phase, final, user_callback, t0, scale)

    res = run(problem, u_init, None, "slow", not rendezvous)
    if not finite(res):
        raise ValueError(
            f"the first guess gives a non-finite trajectory ({res.status}); "
            "choose another initial_thrust_N or scenario.nominal_thrust_N")
    history: list[IterationRecord] = list(res.history)
    attempts = list(res.attempts)
    iterations = res.iterations
    status = res.status if res.converged else f"slow: {res.status}"
    converged = res.converged
    revolutions = None
    costs = None
    if rendezvous and converged:
        f0 = float(res.states[-1, 5])
        nearest = nearest_revolution(f0, float(target[5]))
        costs = {} if opts.revolution_search else None
        best = None
        counts = revolution_counts(nearest, opts.revolution_search, float(res.states[0, 5]), float(target[5]))
        for k in counts:
            label = "" if k == nearest else f" (k = {k})"
            above = best[1].res.cost if best is not None and best[1].converged else None
            leg = _rendezvous(problem, res, target, k, opts.continuation_step_rad, run, label, above)
            history += leg.history
            attempts += leg.attempts
            iterations += leg.iterations
            if costs is not None:
                costs[k] = float(leg.res.cost * scale) if leg.converged else None
            if best is None or (leg.converged and (not best[1].converged or leg.res.cost < best[1].res.cost)):
                best = (k, leg)
        revolutions, leg = best
        problem, res, converged, status = leg.problem, leg.res, leg.converged, leg.status
    elif rendezvous:
        status = f"slow: {res.status} (rendezvous not attempted)"
    return _GuessRun(problem, res, converged, status, iterations, revolutions, history, attempts, costs)


def _rendezvous(problem: Problem, slow: CoreResult, target: np.ndarray, revolutions: int, max_step: float,
                run, label: str, abandon_above: float | None = None) -> _Rendezvous:
    """The continuation from the slow-stage solution ``slow`` to the fast-angle target of
    ``revolutions`` revolutions (module doc); phases ``"rendezvous j/n<label>"``.

    ``abandon_above``: a cost ``J`` (that of the cheapest count solved); the continuation is
    abandoned (unconverged, status ``"rendezvous j/n (k = K): abandoned: ..."``) once an
    intermediate step's optimum costs more. The optimum's cost grows with the distance
    of the fast-angle target from where the slow-stage optimum (the cheapest of all) ends, and
    the continuation only moves away from it: the rest would cost more still."""
    history: list[IterationRecord] = []
    attempts: list[Attempt] = []
    iterations = 0
    f0 = float(slow.states[-1, 5])
    f_req = float(target[5]) + 2.0 * math.pi * revolutions
    steps = continuation_targets(f0, f_req, max_step)
    b = np.append(slow.multipliers, 0.0)
    last_good = (problem, slow)
    converged, status = True, "converged"
    for j, fj in enumerate(steps, start=1):
        tgt = target.copy()
        tgt[5] = fj
        prob = problem.with_target(tgt, ALL)
        phase = f"rendezvous {j}/{len(steps)}{label}"
        res_j = run(prob, last_good[1].controls, b, phase, j == len(steps))
        history += res_j.history
        attempts += res_j.attempts
        iterations += res_j.iterations
        if not res_j.converged:
            converged = False
            status = f"{phase}: {res_j.status}"
            if finite(res_j):  # the last accepted iterate of the failed step
                last_good = (prob, res_j)
            break
        last_good = (prob, res_j)
        b = res_j.multipliers
        status = res_j.status
        if abandon_above is not None and j < len(steps) and res_j.cost > abandon_above:
            converged = False
            status = f"{phase}: abandoned: costs more than the cheapest revolution count"
            break
    problem, res = last_good
    return _Rendezvous(problem, res, converged, status, iterations, history, attempts)
