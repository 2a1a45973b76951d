"""Public entry point: :func:`solve` a :class:`orbit_env.Scenario` by DDP (paper section 3).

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
"""

from __future__ import annotations

import json
import math
import pathlib
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from orbit_env.dynamics import element_code
from orbit_env.elements import KeplerianElements, half_turn_kepler
from orbit_env.validation import check_bool
from orbit_env.propagate import (
    check_kepler_regular,
    check_thrust,
    control_cost_N2s,
    initial_state,
    states_to_kepler,
    target_state,
    terminal_error,
)
from orbit_env.scenario import Scenario

from .model import Problem
from .outcome import Attempt, Certificate, CertificateKind, Outcome
from .result_file import ALL, RESULT_FORMAT, SLOW, read_result_file
from .first_guess import FIRST_GUESSES, first_guesses, tangential_thrust_N
from .solver import CoreResult, DDPOptions, IterationRecord, OrbitModel, solve_robust
from .saturation import (SATURATION_TOL, STATIONARITY_TOL, restore_on_sphere, saturated,
                         violation_stationarity)
from .sweeps import FORWARD_OK

ELEMENT_NAMES = {
    "kepler": ("a", "e", "i", "raan", "argp", "nu"),
    "mee": ("p", "f", "g", "h", "k", "L"),
}
#: Status prefix of a target certified unreachable within the thrust bound.
INFEASIBLE_PREFIX = "infeasible: "
#: Names/units of :attr:`DDPResult.terminal_error`.
TERMINAL_ERROR_NAMES = KeplerianElements.FIELDS


@dataclass
class DDPResult:
    """A DDP solution of a scenario.

    Attributes:
        scenario: The problem solved.
        elements: State representation used by the solver, ``"mee"`` or ``"kepler"``.
        rendezvous: Whether the fast angle was constrained (False: slow-element stage only).
        options: The :class:`DDPOptions` used.
        thrust_N: Optimal thrust per stage ``(n_stages, 3)`` [N], TNH frame.
        t_s: Stage boundary times ``(n_stages + 1,)`` [s].
        kepler: Osculating Keplerian elements ``(n_stages + 1, 6)`` (``a_km, e, i_deg,
            raan_deg, argp_deg, nu_deg``, angles in [0, 360)) as in orbit_env.propagate.
        mass_kg: Mass ``(n_stages + 1,)`` [kg].
        states: Adimensional states ``(n_stages + 1, 7)`` in ``elements``, of the orbit in
            the frame of :attr:`frame_scenario` (the scenario's own unless ``half_turned``).
        cost_N2s: ``sum |u_k|^2 dt`` [N^2 s].
        multipliers: Lagrange multipliers ``b`` of the constrained elements (adimensional
            elements of ``elements``), in N^2 s per unit element: ``d cost_N2s / d x_f[idx]
            = -multipliers`` at the optimum.
        constrained: Indices of the constrained elements (``0..4`` or ``0..5``).
        target_state: The (unwrapped) adimensional target ``(6,)`` of the last problem solved.
        feedback_beta: State-feedback gains ``(n_stages, 3, 7)`` (adimensional) of the last
            backward sweep.
        feedback_gamma: Multiplier-feedback gains ``(n_stages, 3, n_constrained)``.
        feedback_neighbouring: Neighbouring-optimal state-feedback gains ``(n_stages, 3, 7)``
            (adimensional): ``beta`` plus the multiplier re-solved at each stage so the
            linearised terminal constraints hold (:func:`neighbouring_feedback`); ``None``
            for results saved before it existed.
        value_vxb, value_vbb: ``Vxb`` ``(n_stages, 7, n_constrained)`` and ``Vbb``
            ``(n_stages, n_constrained, n_constrained)`` of every stage's value function
            (adimensional), from which :func:`neighbouring_feedback` computes the gains.
        terminal_error: Final minus target Keplerian elements ``(6,)``, physical
            (:data:`TERMINAL_ERROR_NAMES`; angle differences in (-180, 180] deg). The true
            anomaly entry is meaningful only when ``rendezvous``.
        constraint_violation: ``max |psi|`` (adimensional) of the last problem.
        converged: Whether every sub-problem converged.
        status: Why it stopped, for people: ``"converged"``, ``"infeasible: <evidence>"`` or
            the failing phase and reason (vocabulary: :func:`solve`, *Statuses*). Programs
            read :attr:`outcome`, :attr:`certificate` and :attr:`attempts`, the same facts as
            data.
        iterations: Total DDP iterations over all phases.
        revolutions: Revolution count ``k`` of the fast-angle target (rendezvous only).
        history: Per-iteration :class:`IterationRecord` s.
        wall_s: Wall time of :func:`solve` [s].
        half_turned: Whether the solver worked in the half-turned inertial frame
            (:meth:`orbit_env.Scenario.half_turned`, chosen for retrograde transfers: see
            :func:`solve`): ``states``, ``target_state``, ``multipliers`` and the gains then
            belong to :attr:`frame_scenario`, the half-turned scenario, and replay there
            (``propagate(result.frame_scenario, result.thrust_N)``); ``thrust_N``, the cost,
            ``kepler`` and ``terminal_error`` are frame-independent or in the scenario's own
            frame either way.
        certificate: The evidence that the bound cannot reach the target
            (:class:`~ddp_baseline.outcome.Certificate`), ``None`` unless infeasible.
        attempts: Every sub-problem solved, in order, with its strategy, first guess and
            reason (:class:`~ddp_baseline.outcome.Attempt`; the bound-relaxed problem's
            with ``bounded=False``).
    """

    scenario: Scenario
    elements: str
    rendezvous: bool
    options: DDPOptions
    thrust_N: np.ndarray
    t_s: np.ndarray
    kepler: np.ndarray
    mass_kg: np.ndarray
    states: np.ndarray
    cost_N2s: float
    multipliers: np.ndarray
    constrained: tuple[int, ...]
    target_state: np.ndarray
    feedback_beta: np.ndarray
    feedback_gamma: np.ndarray
    terminal_error: np.ndarray
    constraint_violation: float
    converged: bool
    status: str
    iterations: int
    revolutions: int | None = None
    history: list[IterationRecord] = field(default_factory=list)
    wall_s: float = 0.0
    feedback_neighbouring: np.ndarray | None = None
    value_vxb: np.ndarray | None = None
    value_vbb: np.ndarray | None = None
    half_turned: bool = False
    certificate: Certificate | None = None
    attempts: list[Attempt] = field(default_factory=list)

    @property
    def frame_scenario(self) -> Scenario:
        """The scenario whose inertial frame ``states`` are in: :attr:`scenario`, or its
        :meth:`~orbit_env.Scenario.half_turned` copy when :attr:`half_turned`."""
        return self.scenario.half_turned() if self.half_turned else self.scenario

    @property
    def final_mass_kg(self) -> float:
        return float(self.mass_kg[-1])

    @property
    def outcome(self) -> Outcome:
        """:class:`~ddp_baseline.outcome.Outcome` (a ``str`` enum): ``CONVERGED`` when
        :attr:`converged`, ``INFEASIBLE`` when there is a :attr:`certificate`, else
        ``FAILED``."""
        if self.converged:
            return Outcome.CONVERGED
        return Outcome.FAILED if self.certificate is None else Outcome.INFEASIBLE

    def summary(self) -> dict[str, Any]:
        """A JSON-serialisable summary."""
        return {
            "elements": self.elements,
            "half_turned": self.half_turned,
            "rendezvous": self.rendezvous,
            "converged": self.converged,
            "outcome": self.outcome.value,
            "status": self.status,
            "certificate": None if self.certificate is None else self.certificate.to_dict(),
            "iterations": self.iterations,
            "wall_s": self.wall_s,
            "cost_N2s": self.cost_N2s,
            "final_mass_kg": self.final_mass_kg,
            "constraint_violation": self.constraint_violation,
            "terminal_error": dict(zip(TERMINAL_ERROR_NAMES, self.terminal_error.tolist())),
            "revolutions": self.revolutions,
            "multipliers_N2s": dict(
                zip([ELEMENT_NAMES[self.elements][i] for i in self.constrained],
                    self.multipliers.tolist())
            ),
            "max_thrust_N": float(np.max(np.linalg.norm(self.thrust_N, axis=1))),
        }

    # -------------------------------------------------------------------------------- I/O
    def save(self, path: str | pathlib.Path) -> pathlib.Path:
        """Writes one ``.npz`` file (arrays + JSON metadata with scenario and options)."""
        path = pathlib.Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "format": RESULT_FORMAT,
            "scenario": self.scenario.to_dict(),
            "options": self.options.to_dict(),
            "elements": self.elements,
            "half_turned": self.half_turned,
            "rendezvous": self.rendezvous,
            "cost_N2s": self.cost_N2s,
            "constrained": list(self.constrained),
            "constraint_violation": self.constraint_violation,
            "converged": self.converged,
            "status": self.status,
            "iterations": self.iterations,
            "revolutions": self.revolutions,
            "wall_s": self.wall_s,
            "history": [vars(r) for r in self.history],
            "certificate": None if self.certificate is None else self.certificate.to_dict(),
            "attempts": [a.to_dict() for a in self.attempts],
        }
        np.savez_compressed(
            path, meta=np.array(json.dumps(meta)), thrust_N=self.thrust_N, t_s=self.t_s,
            kepler=self.kepler, mass_kg=self.mass_kg, states=self.states,
            multipliers=self.multipliers, target_state=self.target_state,
            feedback_beta=self.feedback_beta, feedback_gamma=self.feedback_gamma,
            terminal_error=self.terminal_error,
            **{name: getattr(self, name) for name in ("feedback_neighbouring", "value_vxb", "value_vbb")
               if getattr(self, name) is not None},
        )
        return path

    @classmethod
    def load(cls, path: str | pathlib.Path) -> "DDPResult":
        """Reads a file written by :meth:`save`, validated (:mod:`ddp_baseline.result_file`).

        Raises:
            ResultFileError: (a ``ValueError``) the file is missing, unreadable, of another
                format or version, or inconsistent (shapes against the stored scenario,
                non-finite values, thrust over ``u_max_N``, metadata of the wrong type); the
                message names the file and the problem.
        """
        return cls(**read_result_file(path))


def neighbouring_feedback(beta: np.ndarray, gamma: np.ndarray, vxb_stage: np.ndarray,
                          vbb_stage: np.ndarray, authority: float = 1e-2) -> np.ndarray:
    """Neighbouring-optimal feedback gains ``(N, nu, nx)`` from one backward sweep.

    The DDP law ``du_k = beta_k dx_k + gamma_k db`` keeps the multipliers ``b`` of the
    nominal solution. A spacecraft knocked off the nominal path (missed thrust, dispersion)
    also needs new multipliers to still meet the terminal constraints: at stage ``k`` the
    quadratic value ``V_k(dx, db)`` is stationary in ``db`` at ``db = -Vbb_k^-1 (Vb_k + Vxb_k'
    dx)`` (``Vb_k = psi = 0`` at a converged solution), which gives ``du_k = (beta_k -
    gamma_k Vbb_k^-1 Vxb_k') dx_k``, the classical neighbouring-extremal guidance law.

    ``-Vbb_k`` is (half the inverse control weight times) the controllability Gramian of the
    constraints over the stages left, so it shrinks to rank 0 at the end. Its directions with
    a singular value below ``authority`` times the smallest singular value of ``-Vbb_0`` (the
    whole transfer's weakest direction) are left out of the inverse: a constraint direction
    that has lost 99 % (default) of its steering authority is no longer corrected, instead
    of being chased with gains that turn float32 observation noise into full thrust over the
    last stages (measured: 9 of 100 random scenarios missed the target with a 1e-9
    relative cut-off, none with this one).
    """
    if not (math.isfinite(authority) and authority >= 0.0):
        raise ValueError(f"authority must be >= 0, got {authority!r}")
    out = np.array(beta, dtype=float, copy=True)
    sym = 0.5 * (vbb_stage + np.swapaxes(vbb_stage, 1, 2))
    u, sv, vt = np.linalg.svd(sym)  # batched over the stages
    floor = authority * float(sv[0].min())
    for k in range(beta.shape[0]):
        keep = sv[k] > floor
        if not np.any(keep):
            continue
        pinv = (vt[k, keep].T / sv[k, keep]) @ u[k][:, keep].T
        out[k] -= gamma[k] @ (pinv @ vxb_stage[k].T)
    return out


def nearest_revolution(fast_final: float, fast_target: float) -> int:
    """``k`` such that ``fast_target + 2 pi k`` is closest to ``fast_final``."""
    return int(round((fast_final - fast_target) / (2.0 * math.pi)))


def continuation_targets(f0: float, f_req: float, max_step: float) -> np.ndarray:
    """``[f_1, ..., f_req]``: equal steps of at most ``max_step`` from ``f0`` (excluded)."""
    n = max(1, int(math.ceil(abs(f_req - f0) / max_step - 1e-12)))
    return f0 + (f_req - f0) * np.arange(1, n + 1) / n


def solve(
    scenario: Scenario,
    elements: str = "mee",
    rendezvous: bool = True,
    callback: Callable[[IterationRecord], None] | None = None,
    initial_thrust_N: np.ndarray | None = None,
    first_guess: str = "auto",
    half_turn: bool | None = None,
    **options: Any,
) -> DDPResult:
    """Solves the scenario's minimum-``sum |u|^2 dt`` transfer by DDP.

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
        first_guess: ``"auto"`` (default), ``"nominal"`` or ``"tangential"``
            (:func:`ddp_baseline.first_guess.first_guesses`): the scenario's constant
            ``nominal_thrust_N``, or a tangential thrust sized from the circular-orbit
            velocity change; ``"auto"`` takes the nominal unless its semi-major axis misses
            the target's by more than the whole change. With ``fallback`` (default) a solve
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
      bound runs from the relaxed optimum (see :func:`_decide_bound`); when one of its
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
    if half_turn is None:
        half_turn = elements == "mee" and retrograde(scenario)
    if check_bool("half_turn", half_turn):
        turned = solve(scenario.half_turned(), elements, rendezvous, callback, initial_thrust_N, first_guess,
                       half_turn=False, **options)
        return _in_own_frame(turned, scenario, t0)
    if callback is not None and not callable(callback):
        raise ValueError(f"callback must be callable or None, got {callback!r}")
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
        guesses = [("given", check_thrust(initial_thrust_N, scenario, "initial_thrust_N"))]
        if opts.fallback:
            guesses.append(("tangential", tangential_thrust_N(scenario)))
    user_callback = None if callback is None else _GuardedCallback(callback)
    history: list[IterationRecord] = []
    attempts: list[Attempt] = []
    iterations = 0
    statuses = []
    attempt = relaxed = None
    def solve_relaxed() -> DDPResult:
        return solve(scenario.replace(u_max_N=None), elements, rendezvous, callback, None, first_guess,
                     half_turn=False, **dict(options, certify_infeasible=False))

    continued = False
    relaxed_first = scenario.u_max_N is not None and opts.certify_infeasible and initial_thrust_N is None
    if relaxed_first:
        # the bound-relaxed problem first: it decides most bounded problems outright (its
        # optimum within the bound, or an RMS thrust over it) and warm-starts the rest
        relaxed = solve_relaxed()
        decided, failure = (_decide_bound(scenario, relaxed, opts, user_callback, t0) if relaxed.converged
                            else (None, None))
        if decided is not None:
            return decided
        # undecided: the relaxed solve's work, and the continuation's, are this solve's
        history += relaxed.history
        attempts += _relaxed_attempts(relaxed)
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
            if relaxed.converged and (_rms_thrust_N(relaxed) > scenario.u_max_N
                                      or _peak_thrust_N(relaxed) <= scenario.u_max_N):
                break  # infeasible, or the relaxed optimum is the bounded one
    if continued:
        statuses.append(f"from the bound-relaxed optimum by continuation on the bound: {failure.status}")
    if attempt is None:
        raise ValueError(
            f"every first guess leaves the physical orbits ({'; '.join(unusable)}); pass "
            "initial_thrust_N, or a scenario with more propellant (m0_kg, isp_s)")
    status = attempt.status if attempt.converged else "; ".join(statuses)
    result = _make_result(scenario, elements, rendezvous, opts, attempt.problem, attempt.res,
                          attempt.converged, status, iterations, attempt.revolutions, history, t0,
                          attempts=attempts)
    if not result.converged and scenario.u_max_N is not None and opts.certify_infeasible:
        if relaxed is None:
            relaxed = solve_relaxed()
        result = _check_bound(result, relaxed, elements, rendezvous, first_guess, options, t0,
                              retry=not continued, callback=callback, relaxed_counted=relaxed_first)
    return result


#: :func:`solve` works in the half-turned frame (``half_turn=None``, MEE) when the mean of the
#: initial and target inclinations exceeds this [deg]: there ``tan(i / 2)`` in the MEE's
#: ``h, k`` is over 11 and grows without bound towards 180 deg, where the half-turned orbit's
#: is under 0.09 and goes to 0. Measured on the benchmark suite (``docs/DDP_NOTES.md``,
#: *Retrograde transfers*): below about 170 deg the frame changes a few outcomes either way
#: and the CPU time not at all; within a degree of 180 deg it decides them.
HALF_TURN_DEG = 170.0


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


def _peak_thrust_N(result: DDPResult) -> float:
    """``max_k |u_k|`` of a solution [N]."""
    return float(np.max(np.linalg.norm(result.thrust_N, axis=1)))


def _rms_thrust_N(result: DDPResult) -> float:
    """``sqrt(cost_N2s / tof_s)``: the RMS thrust of a solution [N]."""
    return math.sqrt(result.cost_N2s / result.scenario.tof_s)


def _into_bound(thrust: np.ndarray, u_max: float) -> np.ndarray:
    """``thrust (N, 3)`` with every stage longer than ``u_max`` scaled back onto it."""
    norms = np.linalg.norm(thrust, axis=1, keepdims=True)
    return thrust * np.minimum(1.0, u_max / np.maximum(norms, 1e-300))


def _relaxed_attempts(relaxed: DDPResult) -> list[Attempt]:
    """The attempts of the bound-relaxed solve ``relaxed``, marked as such."""
    return [replace(a, bounded=False) for a in relaxed.attempts]


def _energy_certificate(relaxed: DDPResult, u_max: float) -> Certificate:
    """The energy argument's certificate from a bound-relaxed optimum whose RMS thrust exceeds
    ``u_max`` [N]."""
    return Certificate(CertificateKind.ENERGY, u_max, _peak_thrust_N(relaxed), _rms_thrust_N(relaxed),
                       relaxed_cost_N2s=relaxed.cost_N2s)


def _infeasible_status(relaxed: DDPResult, u_max: float, tof_s: float) -> str:
    """The ``"infeasible: ..."`` evidence of a bound-relaxed optimum whose RMS thrust exceeds
    ``u_max`` [N]."""
    return (f"{INFEASIBLE_PREFIX}the bound-relaxed optimum costs {relaxed.cost_N2s:.6g} N^2 s > "
            f"u_max_N^2 tof_s = {u_max ** 2 * tof_s:.6g} N^2 s (RMS thrust {_rms_thrust_N(relaxed):.4g} N "
            f"> u_max_N = {u_max:.4g} N; it reaches the target with max |u| = "
            f"{_peak_thrust_N(relaxed):.4g} N)")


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
        start = _into_bound(controls, prob.u_max)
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


def _decide_bound(scenario: Scenario, relaxed: DDPResult, opts: DDPOptions, user_callback,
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
    peak, rms = _peak_thrust_N(relaxed), _rms_thrust_N(relaxed)
    records, done = relaxed.history, _relaxed_attempts(relaxed)
    if peak <= u_max:  # the relaxed optimum is within the bound: it is the bounded optimum
        return replace(relaxed, scenario=scenario, options=opts, attempts=_relaxed_attempts(relaxed),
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
        u = _into_bound(relaxed.thrust_N, u_max) / force
        xs = problem.rollout(u)
        if OrbitModel(problem).unphysical(xs) is not None:
            return None, None
        res = _unsolved(problem, u, b, "", xs)
        status = f"{_infeasible_status(relaxed, u_max, scenario.tof_s)}; bounded solve not needed"
        return _make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem, res, False,
                            status, relaxed.iterations, relaxed.revolutions, records, t0,
                            certificate=_energy_certificate(relaxed, u_max), attempts=done), None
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
        spheres, evidence = _restore(problem, _into_bound(relaxed.thrust_N, u_max) / force, opts)
        if evidence is not None:
            status = (f"{INFEASIBLE_PREFIX}{evidence}, near the bound-relaxed optimum (max |u| = "
                      f"{peak:.4g} N, RMS {rms:.4g} N) scaled into the bound")
            return _make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem, evidence.res,
                                False, status, relaxed.iterations, relaxed.revolutions, records, t0,
                                certificate=evidence.certificate(peak, rms), attempts=done), None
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
            res = _run(prob, start, b, quick, label, final, user_callback, t0, scale)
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
                    return _make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, prob, res,
                                        True, "converged", relaxed.iterations + iterations,
                                        relaxed.revolutions, records + history, t0, attempts=done + attempts), None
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
                res.controls = _into_bound(res.controls * force, u_max) / force
                res.states = problem.rollout(res.controls)
                if OrbitModel(problem).unphysical(res.states) is None:
                    return _make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem, res,
                                        False, status, relaxed.iterations + iterations,
                                        relaxed.revolutions, records + history, t0,
                                        certificate=certificate, attempts=done + attempts), None
            if not restored:
                # the first failed step: is the target within u_max_N's reach at all?
                restored = True
                spheres, evidence = _restore(problem, res.controls, opts)
                if evidence is not None:
                    status = (f"{INFEASIBLE_PREFIX}{evidence}; the continuation from the bound-relaxed "
                              f"optimum (max |u| = {peak:.4g} N, RMS {rms:.4g} N) solved "
                              f"down to a bound of {solved:.4g} N ({phase}: {res.status})")
                    return _make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem,
                                        evidence.res, False, status, relaxed.iterations + iterations,
                                        relaxed.revolutions, records + history, t0,
                                        certificate=evidence.certificate(peak, rms, solved),
                                        attempts=done + attempts), None
            if final and spheres is not None and not tried_spheres:
                # the last step failed from the last solution: once more from the control
                # on the spheres that reaches the target
                tried_spheres = True
                res = _run(problem, spheres, b, quick, f"{phase} from the spheres", True, user_callback,
                           t0, scale)
                history += res.history
                attempts += res.attempts
                iterations += res.iterations
                if res.converged:
                    return _make_result(scenario, relaxed.elements, relaxed.rendezvous, opts, problem, res,
                                        True, "converged", relaxed.iterations + iterations,
                                        relaxed.revolutions, records + history, t0, attempts=done + attempts), None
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
        return None, _Evidence(problem.u_max * force, violation, measure, _unsolved(problem, u, None, "", xs))
    return None, None


def _check_bound(result: DDPResult, relaxed: DDPResult, elements: str, rendezvous: bool,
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
                         attempts=result.attempts + _relaxed_attempts(relaxed))
    if not relaxed.converged:
        result.status += f" (bound-relaxed problem not solved either: {relaxed.status})"
        result.wall_s = time.perf_counter() - t0
        return result
    peak = _peak_thrust_N(relaxed)
    rms = _rms_thrust_N(relaxed)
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
    start = _into_bound(relaxed.thrust_N, u_max)
    evidence = (f"bound-relaxed optimum: max |u| = {peak:.4g} N, RMS {rms:.4g} N; reachable "
                f"with u_max_N >= {peak:.4g} N")
    if not retry:
        result.status += f" ({evidence})"
        result.wall_s = time.perf_counter() - t0
        return result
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


def _run(prob: Problem, u: np.ndarray, b: np.ndarray | None, opts: DDPOptions, phase: str, final: bool,
         user_callback, t0: float, scale: float) -> CoreResult:
    """One sub-problem by :func:`solve_robust`, to the final tolerances or (``final=False``)
    those of an intermediate one, which is not solved again after a heavily damped
    convergence (``converged_mu``: its optimum only starts the next sub-problem); never
    raises on numerical failure."""
    tol = opts.tol_constraint if final else max(opts.continuation_tol, opts.tol_constraint)
    tol_cost = opts.tol_cost if final else max(opts.continuation_tol_cost, opts.tol_cost)
    if not final:
        opts = replace(opts, converged_mu=math.inf)
    try:
        return solve_robust(OrbitModel(prob), u, b, opts, phase, t0, callback=user_callback,
                            cost_scale=scale, tol_constraint=tol, tol_cost=tol_cost)
    except _CallbackError as err:  # the user's bug, not a numerical failure: theirs to see
        raise err.original
    except (ArithmeticError, np.linalg.LinAlgError) as exc:  # defensive: never leak
        res = _unsolved(prob, u, b, f"numerical_error: {exc}")
        res.attempts = [Attempt(phase, "", "", "numerical_error", 0)]
        return res


def _unsolved(prob: Problem, u: np.ndarray, b: np.ndarray | None, status: str,
              xs: np.ndarray | None = None) -> CoreResult:
    """An unconverged :class:`CoreResult` of controls ``u`` (their rollout ``xs``) without
    gains."""
    xs = prob.rollout(u) if xs is None else xs
    n, nc = len(u), len(prob.idx)
    return CoreResult(u, xs, np.zeros(nc) if b is None else b, np.zeros((n, 3)), np.zeros((n, 3, 7)),
                      np.zeros((n, 3, nc)), prob.cost(u), prob.constraint(xs[-1]), False, status, 0, [])


def _solve_from(problem: Problem, u_init: np.ndarray, target: np.ndarray, rendezvous: bool,
                opts: DDPOptions, user_callback, t0: float) -> _GuessRun:
    """The paper's two-stage strategy (module doc) from the adimensional first guess ``u_init``."""
    scale = problem.cost_scale_N2s
    history: list[IterationRecord] = []

    def run(prob: Problem, u, b, phase: str, final: bool) -> CoreResult:
        return _run(prob, u, b, opts, phase, final, user_callback, t0, scale)

    res = run(problem, u_init, None, "slow", not rendezvous)
    if not _finite(res):
        raise ValueError(
            f"the first guess gives a non-finite trajectory ({res.status}); "
            "choose another initial_thrust_N or scenario.nominal_thrust_N")
    history += res.history
    attempts = list(res.attempts)
    iterations = res.iterations
    status = res.status if res.converged else f"slow: {res.status}"
    converged = res.converged
    revolutions = None
    if rendezvous and converged:
        f0 = float(res.states[-1, 5])
        revolutions = nearest_revolution(f0, float(target[5]))
        f_req = float(target[5]) + 2.0 * math.pi * revolutions
        steps = continuation_targets(f0, f_req, opts.continuation_step_rad)
        b = np.append(res.multipliers, 0.0)
        last_good = (problem, res)
        for j, fj in enumerate(steps, start=1):
            tgt = target.copy()
            tgt[5] = fj
            prob = problem.with_target(tgt, ALL)
            res_j = run(prob, last_good[1].controls, b, f"rendezvous {j}/{len(steps)}", j == len(steps))
            history += res_j.history
            attempts += res_j.attempts
            iterations += res_j.iterations
            if not res_j.converged:
                converged = False
                status = f"rendezvous {j}/{len(steps)}: {res_j.status}"
                if _finite(res_j):  # the last accepted iterate of the failed step
                    last_good = (prob, res_j)
                break
            last_good = (prob, res_j)
            b = res_j.multipliers
        problem, res = last_good
    elif rendezvous:
        status = f"slow: {res.status} (rendezvous not attempted)"
    return _GuessRun(problem, res, converged, status, iterations, revolutions, history, attempts)


class _CallbackError(Exception):
    """Carries an exception raised by the user's callback past the solver's own handlers."""

    def __init__(self, original: BaseException) -> None:
        super().__init__(str(original))
        self.original = original


class _GuardedCallback:
    """Wraps a user callback so that what it raises is told apart from solver errors."""

    def __init__(self, callback: Callable[[IterationRecord], None]) -> None:
        self.callback = callback

    def __call__(self, record: IterationRecord) -> None:
        try:
            self.callback(record)
        except Exception as exc:
            raise _CallbackError(exc) from exc


def _finite(res: CoreResult) -> bool:
    return bool(np.all(np.isfinite(res.states)) and np.all(np.isfinite(res.controls)))


def _make_result(scenario, elements, rendezvous, opts, problem, res, converged, status,
                 iterations, revolutions, history, t0, certificate: Certificate | None = None,
                 attempts: list[Attempt] | None = None) -> DDPResult:
    ref = problem.stage_map.reference
    thrust = res.controls * ref.force_N
    replayed = thrust / ref.force_N
    if not np.array_equal(replayed, res.controls):
        # u * F / F is not always u: roll out what propagate() will, so the result replays
        # bit for bit (the states then differ from the solver's by round-off)
        res.controls, res.states = replayed, problem.rollout(replayed)
    kep = states_to_kepler(res.states, elements, ref)
    psi = problem.constraint(res.states[-1])
    return DDPResult(
        scenario=scenario,
        elements=elements,
        rendezvous=rendezvous,
        options=opts,
        thrust_N=thrust,
        t_s=np.arange(scenario.n_stages + 1) * scenario.stage_duration_s,
        kepler=kep,
        mass_kg=res.states[:, 6] * ref.mass_kg,
        states=res.states,
        cost_N2s=control_cost_N2s(thrust, scenario.stage_duration_s),
        multipliers=res.multipliers * problem.cost_scale_N2s,
        constrained=problem.idx,
        target_state=problem.target[:6].copy(),
        feedback_beta=res.beta,
        feedback_gamma=res.gamma,
        feedback_neighbouring=(None if res.vxb_stage is None else
                               neighbouring_feedback(res.beta, res.gamma, res.vxb_stage, res.vbb_stage)),
        value_vxb=res.vxb_stage,
        value_vbb=res.vbb_stage,
        terminal_error=terminal_error(kep[-1], scenario.target.as_array()),
        constraint_violation=float(np.max(np.abs(psi), initial=0.0)),
        converged=converged,
        status=status,
        iterations=iterations,
        revolutions=revolutions,
        history=history,
        wall_s=time.perf_counter() - t0,
        certificate=certificate,
        attempts=list(res.attempts if attempts is None else attempts),
    )
