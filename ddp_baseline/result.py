"""The result of a solve, :class:`DDPResult`, its file (``save``/``load``: the format is
:mod:`ddp_baseline.result_file`) and how it is made from the solver's sub-problem result."""

from __future__ import annotations

import json
import math
import pathlib
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from orbit_env.elements import KeplerianElements
from orbit_env.propagate import control_cost_N2s, states_to_kepler, terminal_error
from orbit_env.scenario import Scenario

from .feedback import neighbouring_feedback
from .outcome import Attempt, Certificate, Outcome, TimeSearch
from .result_file import OPTIONAL_ARRAYS, REQUIRED_ARRAYS, RESULT_FORMAT, content_checksum, read_result_file
from .solver import DDPOptions, IterationRecord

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
        cost_N2s: ``sum |u_k|^2 dt`` [N^2 s] (also of a propellant optimum).
        multipliers: Lagrange multipliers ``b`` of the constrained elements (adimensional
            elements of ``elements``), in N^2 s per unit element: ``d cost_N2s / d x_f[idx]
            = -multipliers`` at the optimum; for ``cost="propellant"`` those of the smoothed
            impulse ``sum l_s(u_k) dt`` [N s] per unit element.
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
        revolution_costs: With :attr:`DDPOptions.revolution_search` ``> 0``: ``{k: cost_N2s}``
            of every revolution count whose rendezvous was solved from the returned solve's
            slow stage, in the order solved (the nearest count first), ``None`` for a count
            that did not converge or whose continuation was abandoned once an intermediate
            step cost more than the cheapest count before it (its :attr:`attempts` then end
            converged short of ``"rendezvous n/n"``); :attr:`revolutions` is the converged
            count of least cost.
            ``None`` without a search (``revolution_search = 0``, no rendezvous, a failed
            slow stage, results saved before it existed). A bounded result decided from the
            bound-relaxed optimum (continued on the bound from it, or certified infeasible)
            carries the relaxed problem's costs, whose search chose its count.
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
        cost: What was minimised: ``"energy"`` (``sum |u_k|^2 dt``, the paper's) or
            ``"propellant"`` (``sum |u_k| dt / (Isp g0)``, :mod:`ddp_baseline.propellant`).
        energy_propellant_kg: For ``cost="propellant"``: the propellant of the energy optimum
            of the same transfer (the continuation's start) [kg]; else ``None``.
        smoothing_N: For ``cost="propellant"``: the last smoothing ``s`` of the norm [N].
        propellant_bound_kg: For ``cost="propellant"``: how much more propellant than the
            non-smooth optimum the answer can use, ``sum_k (|T_k| - l_s(T_k)) dt / (Isp g0)``
            [kg] (:mod:`ddp_baseline.propellant`).
        time_search: For a result of :func:`ddp_baseline.minimum_time`: the bracket of the
            minimum time and every fixed-time solve (:class:`~ddp_baseline.outcome.TimeSearch`);
            else ``None``.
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
    revolution_costs: dict[int, float | None] | None = None
    cost: str = "energy"
    energy_propellant_kg: float | None = None
    smoothing_N: float | None = None
    propellant_bound_kg: float | None = None
    time_search: TimeSearch | None = None

    @property
    def propellant_kg(self) -> float:
        """The propellant used, ``m_0 - m_N`` [kg]."""
        return float(self.mass_kg[0] - self.mass_kg[-1])

    @property
    def impulse_Ns(self) -> float:
        """The commanded impulse ``sum_k |T_k| dt`` [N s] (the propellant times ``Isp g0``
        outside the Earth's shadow)."""
        return float(np.sum(np.linalg.norm(self.thrust_N, axis=1)) * self.scenario.stage_duration_s)

    @property
    def thrust_arcs(self) -> tuple[int, int]:
        """``(burn arcs, coast arcs)``: runs of stages whose thrust is above / at most half of
        ``u_max_N`` (the largest thrust for an unbounded scenario)."""
        from .propellant import thrust_arcs

        bound = self.scenario.u_max_N
        if bound is None:
            bound = float(np.max(np.linalg.norm(self.thrust_N, axis=1), initial=0.0))
        return thrust_arcs(self.thrust_N, bound)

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
            "cost": self.cost,
            "cost_N2s": self.cost_N2s,
            "final_mass_kg": self.final_mass_kg,
            "propellant_kg": self.propellant_kg,
            **dict(zip(("burn_arcs", "coast_arcs"), self.thrust_arcs)),
            **({} if self.cost == "energy" else
               {"energy_propellant_kg": self.energy_propellant_kg, "smoothing_N": self.smoothing_N,
                "propellant_bound_kg": self.propellant_bound_kg}),
            "constraint_violation": self.constraint_violation,
            "terminal_error": dict(zip(TERMINAL_ERROR_NAMES, self.terminal_error.tolist())),
            "revolutions": self.revolutions,
            **({} if self.revolution_costs is None else  # only after a revolution search
               {"revolution_costs": {str(k): c for k, c in self.revolution_costs.items()}}),
            # per unit element, in the minimised cost's unit
            ("multipliers_N2s" if self.cost == "energy" else "multipliers_Ns"): dict(
                zip([ELEMENT_NAMES[self.elements][i] for i in self.constrained],
                    self.multipliers.tolist())
            ),
            "max_thrust_N": float(np.max(np.linalg.norm(self.thrust_N, axis=1))),
            **({} if self.time_search is None else {"time_search": self.time_search.to_dict()}),
        }

    # -------------------------------------------------------------------------------- I/O
    def save(self, path: str | pathlib.Path) -> pathlib.Path:
        """Writes one ``.npz`` file (arrays + JSON metadata with scenario and options).

        ``path`` gets the suffix ``.npz`` if it has another; the written path is returned.

        Raises:
            ValueError: ``path`` is an existing directory (name a file in it instead).
        """
        path = pathlib.Path(path)
        if path.is_dir():
            raise ValueError(f"DDPResult.save: {str(path)!r} is a directory; give a file name, "
                             f"for example {str(path / 'result.npz')!r}")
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
            "cost": self.cost,
        }
        if self.cost != "energy":  # absent from files of energy optima
            meta.update(energy_propellant_kg=self.energy_propellant_kg, smoothing_N=self.smoothing_N,
                        propellant_bound_kg=self.propellant_bound_kg)
        if self.revolution_costs is not None:  # absent without a revolution search
            meta["revolution_costs"] = [[k, c] for k, c in self.revolution_costs.items()]
        if self.time_search is not None:  # absent but from a minimum-time search
            meta["time_search"] = self.time_search.to_dict()
        arrays = {name: np.asarray(getattr(self, name), dtype=float) for name in REQUIRED_ARRAYS}
        arrays.update({name: np.asarray(getattr(self, name), dtype=float) for name in OPTIONAL_ARRAYS
                       if getattr(self, name) is not None})
        meta["checksum"] = content_checksum(meta, arrays)
        np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)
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


def peak_thrust_N(result: DDPResult) -> float:
    """``max_k |u_k|`` of a solution [N]."""
    return float(np.max(np.linalg.norm(result.thrust_N, axis=1)))


def rms_thrust_N(result: DDPResult) -> float:
    """``sqrt(cost_N2s / tof_s)``: the RMS thrust of a solution [N]."""
    return math.sqrt(result.cost_N2s / result.scenario.tof_s)


def make_result(scenario, elements, rendezvous, opts, problem, res, converged, status,
                 iterations, revolutions, history, t0, certificate: Certificate | None = None,
                 attempts: list[Attempt] | None = None,
                 revolution_costs: dict[int, float | None] | None = None) -> DDPResult:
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
        multipliers=res.multipliers * problem.physical_cost_scale,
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
        revolution_costs=None if revolution_costs is None else dict(revolution_costs),
    )
