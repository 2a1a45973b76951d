"""The DDP solver for terminal-constrained problems (paper section 2.2).

The solver only sees a *model*, a :class:`StageModel` (the orbit model,
:class:`ddp_baseline.orbit_model.OrbitModel`, or a test problem) exposing ``rollout``,
``derivatives``, ``forward``, ``cost``, ``constraint`` and ``constraint_jacobian``. One
iteration is a backward sweep (:func:`_backward`), a line search of forward passes
(:func:`_line_search`, which yields a :class:`Candidate` per sweep kind), the step acceptance
(:func:`_choose`) and the regularisation update (:func:`_regularise_after`). Callbacks (progress display, logging) receive an
:class:`IterationRecord` after each iteration and never influence the iterates.

Algorithm (one iteration):

1. Stage-map derivatives along the current trajectory, batched over stages.
2. Backward sweep (:func:`ddp_baseline.sweeps.backward_sweep`), eqs. (9)-(11), from the
   terminal conditions (10) with ``V = b' psi(x_N) + c/2 |psi|^2`` (``c`` =
   ``terminal_penalty``; ``c = 0`` is the paper's form): ``Vx = dpsi/dx' (b + c psi)``,
   ``Vxx = c dpsi/dx' dpsi/dx``, ``Vxb = dpsi/dx'``, ``Vb = psi``, ``Vbb = 0``. If ``Quu + mu I`` is not positive definite at some stage
   the sweep restarts with a larger ``mu``.
3. Multiplier step: at stage 0 (``dx_0 = 0``) the model ``Vb db + 1/2 db' Vbb db`` is made
   stationary, ``db = -Vbb^-1 Vb`` (``Vbb`` is negative definite when the constraints are
   controllable; a tiny Tikhonov term guards rank deficiency).
4. Forward pass on the true dynamics with ``du = eps (alpha + gamma db) + beta dx``
   (feedback law eq. (8)), ``b <- b + eps db``. The step is accepted when the exact-penalty
   merit ``J + sigma |psi|_1`` decreases, ``sigma = max(sigma, merit_factor |b + db|_inf)``
   (non-decreasing). ``eps`` runs over :attr:`DDPOptions.line_search` (1, 1/2, 1/4, ...).
   A trial whose trajectory is not finite or, for a model with an ``unphysical(states)``
   method (the orbit model), not physical (mass used up, pericentre below the Earth's
   surface, not elliptic) is a failed trial; an unconverged status then says how many.

Regularisation schedule (documented in :class:`DDPOptions`): ``mu`` is relative to the
running-cost Hessian ``2 w`` (:func:`cost_curvature`). It starts at ``mu_init``; a non-positive-definite ``Quu`` or a
failed line search sets ``mu <- max(mu_min, mu * mu_increase)``; an accepted step with
``eps = 1`` sets ``mu <- mu * mu_decrease`` (and 0 below ``mu_min``); an accepted step
``eps`` shorter than ``short_step`` raises it by ``max(mu_increase, 1 / eps)`` (at most
:data:`SHORT_STEP_GROWTH`). A backward sweep whose ``Q``
blocks are not finite counts as a failed factorisation (a larger ``mu``, never an
exception); before ``mu``, the adaptive terminal penalty is raised (:func:`penalty_cap`), also
when the line search rejects a full second-order step (the fixed-multiplier Lagrangian is
indefinite where that model was trusted: the penalty convexifies it along the constraint
normals, which ``mu`` does not), and ``mu`` rises by ``mu_increase^(k+1)`` on the ``k``-th
rejected iteration in a row (whose derivatives are reused: the trajectory is unchanged).
Once the full second-order sweep needs ``mu >= gauss_newton_switch_mu`` and its steps crawl
(rejected, short, or regularised ever more: :func:`gauss_newton_switch`) the sub-problem goes
on with Gauss-Newton sweeps only, until ``max |psi|`` has fallen by ``gauss_newton_return``.
``mu > mu_max`` stops the run (status
``"regularisation_limit"`` or ``"line_search_failed"``); :func:`solve_robust` then tries
the fallback strategies.

Convergence: ``max |psi| <= tol_constraint`` *and* either the accepted step changed the cost
by ``<= tol_cost * max(1, |J|)`` or the predicted change of the quadratic model is below
``tol_cost`` (status ``"converged"``). Both are small under heavy damping too: a solve that
converges with its last sweep at ``mu > converged_mu`` is solved again from its result
with a fresh regularisation (:func:`solve_problem`).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Callable, Protocol

import numpy as np

from orbit_env.validation import is_real

from .outcome import Attempt
from .sweeps import BACKWARD_OK, FORWARD_OK, ON_SPHERE_TOL, backward_sweep


#: Regularisation restarts per sub-problem after heavily damped converged steps
#: (:attr:`DDPOptions.converged_mu`).
REGULARISATION_RESTARTS = 2
#: Largest :attr:`DDPOptions.revolution_search`: each count is a continuation of its own, so
#: a wider search costs more solves than any transfer repays.
MAX_REVOLUTION_SEARCH = 100
#: Smallest :attr:`DDPOptions.continuation_step_rad`: a thousandth of a radian already takes
#: 6,283 sub-problems a revolution of the fast angle.
MIN_CONTINUATION_STEP_RAD = 1e-3


@dataclass(frozen=True)
class DDPOptions:
    """Solver options (all tolerances adimensional).

    Attributes:
        variant: ``"local"`` (expansions about the nominal control) or ``"global"``
            (each stage re-expanded about the control ``u* = u_bar + alpha`` that minimises
            the expanded HJB with zero variations; one extra derivative evaluation per stage).
        second_order: Full DDP with ``f_xx, f_xu, f_uu`` (True) or Gauss-Newton (False).
        hessian_step_rad: The full DDP takes those second derivatives of each stage over
            RK4 steps spanning at most this angle at the trajectory's fastest angular rate
            (``h / r^2`` at its lowest pericentre) when that needs fewer steps than the
            scenario's ``n_substeps``; else, or with 0, exactly those of the stage map. The
            trajectory, the first derivatives, and so the optimum and its multipliers are
            always the exact stage map's; the Hessians only shape the Newton step. Those of
            the coarser integration of the same stage differ by its truncation error (for the
            paper's 144 s stage in one step of 0.16 rad, at most 2.5e-5 of each row's scale in
            MEE, 8e-4 in Keplerian elements), which leaves the iterations as they were at a
            fraction of the work: the second-order pass is most of an iteration's time. (The
            global variant's re-expansions in the sweep keep the exact derivatives.)
        max_iterations: Iteration cap per sub-problem.
        tol_constraint: Convergence tolerance on ``max |psi|`` (adimensional elements).
        tol_cost: Convergence tolerance on the relative cost change.
        mu_init, mu_min, mu_max, mu_increase, mu_decrease: Regularisation schedule of ``Quu``
            (relative to the running-cost Hessian ``2 w``).
        line_search: Feed-forward step lengths tried in order, each in ``(0, 1]``.
        merit_factor: ``sigma >= merit_factor * |b|_inf`` in the L1 merit.
        gauss_newton_fallback: When a full second-order step is rejected by the line search,
            try the Gauss-Newton sweep (no ``f_xx, f_xu, f_uu`` terms, whose curvature can make
            the value function indefinite far from the optimum) before raising ``mu``.
        terminal_penalty: ``c`` of the augmented terminal value ``V_N = b' psi + c/2 |psi|^2``
            (adimensional cost per squared adimensional element). It adds ``c dpsi' dpsi`` to
            the terminal ``Vxx``, convexifying the fixed-multiplier Lagrangian along the
            constraint normals (at a feasible point it changes neither the optimum nor the
            multipliers). ``0`` is the paper's plain multiplier form.
        eig_floor: Per-stage eigenvalue floor of ``Quu`` (relative to ``2 w``) applied before
            the global ``mu``; 0 disables it.
        continuation_step_rad: Largest change of the fast-angle target per continuation step,
            at least :data:`MIN_CONTINUATION_STEP_RAD`.
        continuation_tol: Constraint tolerance of intermediate sub-problems (the slow stage
            before a rendezvous, intermediate continuation steps in the fast angle and in the
            thrust bound).
        continuation_tol_cost: Relative cost-change tolerance of the same intermediate
            sub-problems (their optima only start the next one, which optimises on).
        gauss_newton_switch_mu: When the full second-order sweep needs a regularisation
            ``mu >= gauss_newton_switch_mu`` (relative to ``2 w``: the dynamics curvature then
            outweighs the control cost) and its steps crawl, the rest of the sub-problem uses
            Gauss-Newton sweeps only (``inf``: never). Far from the optimum the second-order
            terms make the fixed-multiplier Lagrangian indefinite and the regularised steps
            crawl; the Gauss-Newton model stays convex and reaches the same optimum. After a
            regularised second-order step of useful length (``eps >= short_step``) the switch
            waits for the next full sweep: made there if that sweep needs more regularisation
            still, dropped if it needs less (:func:`gauss_newton_switch`).
        gauss_newton_return: After the Gauss-Newton switch, the full second-order sweep is used
            again (from ``mu_init``) once ``max |psi|`` has fallen to this fraction of its value
            at the switch (0: never).
        second_order_correction: Second-order corrections per iteration: a rejected full step
            is tried again with the multiplier feed-forward that cancels its terminal residual
            (``db + (-Vbb)^-1 psi_trial``), repeated while the residual halves (0: none).
        penalty_ratio: Adaptive terminal penalty: when a sweep fails, or the line search
            rejects the step of the full second-order sweep, ``c`` (added to
            ``terminal_penalty``) climbs by decades from ``|b|_inf`` before ``mu`` is raised,
            up to ``penalty_ratio |b|_inf / |psi|_inf`` (:func:`penalty_cap`); relaxed tenfold
            after each full step (0: off).
        penalty_max: Upper bound of the adaptive penalty (a larger one ill-conditions the sweep).
        bound_step: Largest ratio between successive thrust bounds of the continuation on the
            bound from the bound-relaxed optimum (:func:`ddp_baseline.api.solve`), > 1.
        short_step: An accepted step shorter than this (``eps < short_step``) raises the
            regularisation of its sweep by ``max(mu_increase, 1 / eps)``, at most
            :data:`SHORT_STEP_GROWTH` (the quadratic model was trusted ``1 / eps`` times too
            far); ``0`` disables it.
        converged_mu: A sub-problem that converges with its last sweep regularised by
            ``mu > converged_mu`` (relative to ``2 w``), whose small last change says more
            about the damping than about optimality, is solved again from its result with a
            fresh regularisation (``mu``, the penalty and the Gauss-Newton switch as at the
            start), at most :data:`REGULARISATION_RESTARTS` times; the lower-cost converged
            result is kept (``inf``: off). See :func:`solve_problem`. :func:`ddp_baseline.solve`
            applies it to the last sub-problem of each solve (the intermediate ones only
            start the next).
        fallback: A sub-problem that ends unconverged (any reason but an unusable first
            guess) is solved again from its last accepted iterate and multipliers by the
            next strategy of :func:`fallback_strategies` (the global variant, then
            Gauss-Newton), each with its own ``max_iterations``; see :func:`solve_robust`.
        certify_infeasible: After a failed solve with a thrust bound, :func:`ddp_baseline.solve`
            solves the bound-relaxed problem to tell an unreachable target (status
            ``"infeasible: ..."``) from a solver failure (see its *Statuses*).
        revolution_search: ``0 <= n <= MAX_REVOLUTION_SEARCH``: the rendezvous continuation
            is solved for every revolution count ``k - n, ..., k + n`` of the fast-angle
            target around the nearest one ``k``
            (:func:`ddp_baseline.strategy.nearest_revolution`) whose target lies ahead of
            the initial fast angle (:func:`ddp_baseline.strategy.revolution_counts`), each from
            the same slow-stage solution, and the converged one of least cost is kept (see
            :func:`ddp_baseline.solve`); ``0`` (default): the nearest count only. The nearest
            count is not always the cheapest: a transfer can be cheaper drifting one
            revolution more (or less) than the slow-element optimum does. A count whose
            continuation passes, at an intermediate step, the cost of the cheapest count
            solved before it is abandoned there (the cost only grows on the way out from the
            slow-stage optimum). The nearest count is solved first, then ``k - 1, k + 1,
            k - 2, ...``; a tie keeps the earlier; when none converges the result is the
            nearest count's failure, as without the search.
    """

    variant: str = "local"
    second_order: bool = True
    hessian_step_rad: float = 0.2
    max_iterations: int = 100
    tol_constraint: float = 1e-9
    tol_cost: float = 1e-9
    mu_init: float = 0.0
    mu_min: float = 1e-8
    mu_max: float = 1e8
    mu_increase: float = 10.0
    mu_decrease: float = 0.1
    line_search: tuple[float, ...] = (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.01, 0.003, 0.001)
    merit_factor: float = 2.0
    gauss_newton_fallback: bool = True
    terminal_penalty: float = 0.0
    eig_floor: float = 1e-3
    continuation_step_rad: float = 1.0
    continuation_tol: float = 1e-6
    continuation_tol_cost: float = 1e-4
    gauss_newton_switch_mu: float = 1.0
    gauss_newton_return: float = 0.01
    second_order_correction: int = 3
    penalty_ratio: float = 0.1
    penalty_max: float = 1e12
    bound_step: float = 1.5
    short_step: float = 0.25
    converged_mu: float = 1e-2
    fallback: bool = True
    certify_infeasible: bool = True
    revolution_search: int = 0

    def __post_init__(self) -> None:
        if self.variant not in ("local", "global"):
            raise ValueError(f"variant must be 'local' or 'global', got {self.variant!r}")
        for name in ("second_order", "gauss_newton_fallback", "fallback", "certify_infeasible"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        for name, low, high in (("max_iterations", 1, None), ("second_order_correction", 0, None),
                                ("revolution_search", 0, MAX_REVOLUTION_SEARCH)):
            it = getattr(self, name)
            if isinstance(it, bool) or not isinstance(it, (int, np.integer)) or it < low or (
                    high is not None and it > high):
                allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
                raise ValueError(f"{name} must be an integer {allowed}, got {it!r}")

        def number(name: str, low: float, high: float = math.inf, open_low: bool = True) -> None:
            value = getattr(self, name)
            ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
            ok = ok and math.isfinite(value) and (value > low if open_low else value >= low) and value < high
            if not ok:
                bracket = "(" if open_low else "["
                raise ValueError(f"{name} must be a finite number in {bracket}{low}, {high}), got {value!r}")

        for name in ("tol_constraint", "tol_cost", "mu_min", "continuation_tol", "continuation_tol_cost",
                     "merit_factor"):
            number(name, 0.0)
        number("continuation_step_rad", MIN_CONTINUATION_STEP_RAD, open_low=False)
        if self.gauss_newton_switch_mu != math.inf:
            number("gauss_newton_switch_mu", 0.0)
        if self.converged_mu != math.inf:
            number("converged_mu", 0.0, open_low=False)
        number("penalty_max", 0.0)
        number("bound_step", 1.0)
        for name in ("mu_init", "terminal_penalty", "eig_floor", "penalty_ratio", "gauss_newton_return",
                     "hessian_step_rad"):
            number(name, 0.0, open_low=False)
        number("short_step", 0.0, 1.0, open_low=False)
        number("mu_max", self.mu_min)
        number("mu_increase", 1.0)
        number("mu_decrease", 0.0, 1.0)
        if isinstance(self.line_search, (str, bytes)) or not np.iterable(self.line_search):
            raise ValueError("line_search must be a non-empty sequence of step lengths in (0, 1], "
                             f"got {self.line_search!r}")
        steps = tuple(self.line_search)
        if not steps or not all(is_real(e) and 0.0 < e <= 1.0 for e in steps):
            raise ValueError(f"line_search must be a non-empty sequence of step lengths in (0, 1], got {steps!r}")
        object.__setattr__(self, "line_search", tuple(float(e) for e in steps))

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["line_search"] = list(self.line_search)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "DDPOptions":
        """Options from :meth:`to_dict` output (missing fields take their defaults).

        Raises:
            ValueError: ``data`` is not a mapping, has an unknown key (named) or an invalid value.
        """
        if not isinstance(data, dict):
            raise ValueError(f"DDP options must be a mapping, got {type(data).__name__}")
        unknown = sorted(str(k) for k in data if k not in cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown DDP option(s) {unknown}; valid: {sorted(cls.__dataclass_fields__)}")
        data = dict(data)
        if "line_search" in data:
            if not isinstance(data["line_search"], (list, tuple)):
                raise ValueError(f"line_search must be a list of step lengths, got {data['line_search']!r}")
            data["line_search"] = tuple(data["line_search"])
        return cls(**data)


@dataclass(frozen=True)
class IterationRecord:
    """One solver iteration, as passed to callbacks and kept in the history.

    Attributes:
        phase: Name of the sub-problem (e.g. ``"slow"``, ``"continuation 2/5"``).
        iteration: Iteration number within the phase (1-based).
        cost: Adimensional cost ``J`` after the iteration.
        cost_N2s: The same in N^2 s.
        violation: ``max |psi|`` after the iteration (adimensional).
        step: Accepted ``eps`` (0 if no step was accepted).
        mu: Regularisation used.
        n_active: Stages with the thrust bound active in the backward sweep.
        wall_s: Time since the solve started [s].
        sweep: The (last tried) backward sweep: ``"local"``, ``"global"``, ``"local-gn"``
            (Gauss-Newton fallback) or ``"global-gn"``; ``"-held"`` appended for a sweep
            that held stages on the thrust-bound sphere (:func:`_backward`).
    """

    phase: str
    iteration: int
    cost: float
    cost_N2s: float
    violation: float
    step: float
    mu: float
    n_active: int
    wall_s: float
    sweep: str = "local"


@dataclass
class CoreResult:
    """What :func:`solve_problem` returns (adimensional)."""

    controls: np.ndarray
    states: np.ndarray
    multipliers: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    cost: float
    constraint: np.ndarray
    converged: bool
    status: str
    iterations: int
    history: list[IterationRecord] = field(default_factory=list)
    #: ``Vxb``, ``Vbb`` of each stage's value function ``(N, nx, nc)``, ``(N, nc, nc)``.
    vxb_stage: np.ndarray | None = None
    vbb_stage: np.ndarray | None = None
    #: The sub-problem solves behind it, one per strategy (:func:`solve_robust`).
    attempts: list[Attempt] = field(default_factory=list)
    #: Why it stopped, as a code (``status`` without its suffix; ``""`` where not solved).
    reason: str = ""
    #: Trial steps rejected because they left the physical orbits.
    unphysical_rejected: int = 0


class StageModel(Protocol):
    """What the solver needs of a problem: the stage map, its derivatives batched over all
    stages, the forward pass, the cost and the terminal constraints. The orbit model
    (:class:`ddp_baseline.orbit_model.OrbitModel`) implements it; the tests' linear model does
    too. Adimensional throughout.

    The backward sweep's "global" variant re-expands the stage map along the new trajectory
    inside its compiled kernel: :meth:`global_args` hands it the stage-map parameters it
    needs (a model without a global variant returns ``glob=False`` there).
    """

    #: Weight ``w`` of the cost ``w sum_k l(u_k)``.
    weight: float
    #: ``l(u) = |u|^2`` for ``inf`` (energy), else the smoothed propellant ``sqrt(|u|^2 + s^2) - s``
    #: with ``s = smoothing`` (:mod:`ddp_baseline.sweeps`).
    smoothing: float
    #: The thrust bound on ``|u_k|`` (``inf``: none).
    u_max: float

    def rollout(self, controls: np.ndarray) -> np.ndarray:
        """States ``(N + 1, nx)`` of the controls ``(N, nu)`` from the model's initial state."""
        ...

    def derivatives(self, states: np.ndarray, controls: np.ndarray,
                    second: bool, hessian_step_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """``(fz (N, nx, nx + nu), fzz (N, nx, nx + nu, nx + nu))`` of every stage (``fzz``
        only if ``second``, else any placeholder); ``hessian_step_rad``: that of
        :class:`DDPOptions` (a model whose stage map has no substeps ignores it)."""
        ...

    def forward(self, xbar: np.ndarray, ubar: np.ndarray, alpha: np.ndarray, beta: np.ndarray,
                gamma: np.ndarray, db: np.ndarray, eps: float) -> tuple[int, np.ndarray, np.ndarray]:
        """The closed-loop forward pass ``u_k = ubar_k + eps alpha_k + beta_k dx_k + eps
        gamma_k db`` (projected onto the bound): ``(code, states, controls)``, ``code``
        :data:`~ddp_baseline.sweeps.FORWARD_OK` when it completed."""
        ...

    def cost(self, controls: np.ndarray) -> float:
        ...

    def constraint(self, x_final: np.ndarray) -> np.ndarray:
        """The terminal constraint values ``psi (nc,)``."""
        ...

    def constraint_jacobian(self) -> np.ndarray:
        """``dpsi / dx_N`` ``(nc, nx)`` (constant)."""
        ...

    def global_args(self, glob: bool, states: np.ndarray) -> tuple:
        """The backward sweep's arguments of the "global" variant (see the class doc)."""
        ...


def cost_curvature(model: StageModel) -> float:
    """The running cost's curvature that the regularisation ``mu`` is relative to: ``2 w`` for
    the energy, ``w / sqrt(u_max^2 + s^2)`` (the curvature across the thrust direction at the
    bound, the smallest but the radial one) for the smoothed propellant, ``w / s`` without a
    bound."""
    if model.smoothing == math.inf:
        return 2.0 * model.weight
    return model.weight / math.hypot(model.u_max, model.smoothing) if math.isfinite(model.u_max) \
        else model.weight / model.smoothing


def _finite(*arrays) -> bool:
    return all(np.all(np.isfinite(a)) for a in arrays)


def _sweep_sequence(options: DDPOptions, gauss_newton: bool = False,
                    bounded: bool = False) -> tuple[tuple[bool, bool, bool], ...]:
    """The backward sweeps tried in one iteration, in order, as ``(global, second_order,
    hold)``.

    The configured sweep first; if the line search rejects its step, the simpler sweeps
    follow (global -> local; full second order -> Gauss-Newton when
    ``gauss_newton_fallback``) before the regularisation is raised. ``gauss_newton``: the
    Gauss-Newton sweeps only (after the switch of ``gauss_newton_switch_mu``). ``bounded``
    (a finite thrust bound): each local sweep is followed by the same sweep holding on the
    bound sphere the stages that its multiplier step pushes out (:func:`_backward`).
    """
    second = options.second_order and not gauss_newton
    seq = []
    if options.variant == "global":
        seq.append((True, second, False))
    kinds = [second] + ([False] if second and options.gauss_newton_fallback else [])
    for kind in kinds:
        seq.append((False, kind, False))
        if bounded:
            seq.append((False, kind, True))
    return tuple(seq)


def _sweep_name(glob: bool, second: bool, hold: bool = False) -> str:
    return ("global" if glob else "local") + ("" if second else "-gn") + ("-held" if hold else "")


def penalty_cap(options: DDPOptions, b: np.ndarray, psi: np.ndarray) -> float:
    """The largest adaptive terminal penalty allowed at multipliers ``b`` and constraint
    values ``psi``: ``penalty_ratio |b|_inf / |psi|_inf`` (capped at ``penalty_max``), so
    the penalty's share ``c psi`` of the terminal costate stays below ``penalty_ratio``
    times the multipliers' (0 when ``penalty_ratio`` is 0 or ``b`` is 0)."""
    b_inf = float(np.max(np.abs(b), initial=0.0))
    psi_inf = float(np.max(np.abs(psi), initial=0.0))
    if options.penalty_ratio == 0.0 or b_inf == 0.0:
        return 0.0
    if options.penalty_ratio * b_inf >= options.penalty_max * psi_inf:
        return options.penalty_max
    return options.penalty_ratio * b_inf / psi_inf


def _raised_penalty(options: DDPOptions, b: np.ndarray, psi: np.ndarray, penalty: float) -> float:
    """The adaptive terminal penalty one step up: a decade more, from ``|b|_inf``, at most
    :func:`penalty_cap` (too large a penalty ill-conditions the sweep)."""
    return min(penalty_cap(options, b, psi),
               max(float(np.max(np.abs(b), initial=0.0)), options.mu_increase * penalty))


def _backward(model: StageModel, fz, fzz, options, us, xs, b, jac_psi, psi, mu, penalty, hess_scale, glob, second,
              alpha, beta, gamma, value0, vxb_stage, vbb_stage, pinned=None, db_hold=None):
    """Backward sweep with the regularisation schedule, then the multiplier step.

    A sweep that fails (``Quu`` not positive definite, or ``Q`` not finite) is first retried
    with the adaptive terminal penalty raised by decades (from ``|b|_inf``) up to its cap
    (:func:`penalty_cap`), then with a larger ``mu``. Also returns ``-Vbb`` (for the
    second-order correction).

    A *held* sweep (``pinned``, ``(N,)`` bool, the :func:`pinned_stages` of the plain sweep
    just run, and ``db_hold`` its multiplier step) holds those stages on the bound sphere;
    while its own multiplier step pushes more stages out, it is repeated with them held too
    (at most :data:`PIN_SWEEPS` held sweeps).

    Returns ``(mu, penalty, n_active, dV, Vb, db, -Vbb)`` or ``None`` when ``mu`` exceeds
    ``mu_max``.
    """
    nc = psi.shape[0]
    cap = penalty_cap(options, b, psi)
    penalty = min(penalty, cap)
    held = pinned is not None
    if not held:
        pinned, db_hold = np.zeros(len(us), dtype=np.bool_), np.zeros(nc)
    passes = 0
    while True:
        c = options.terminal_penalty + penalty
        code, _, n_active = backward_sweep(
            fz, fzz, second, us, model.weight, model.smoothing, model.u_max, pinned, db_hold,
            jac_psi.T @ (b + c * psi), c * (jac_psi.T @ jac_psi), np.ascontiguousarray(jac_psi.T),
            psi, mu * hess_scale, options.eig_floor * hess_scale,
            alpha, beta, gamma, value0, vxb_stage, vbb_stage, *model.global_args(glob, xs),
        )
        if code == BACKWARD_OK and _finite(alpha, beta, gamma, value0):
            dV = value0[0] + value0[1]
            Vb = value0[2:2 + nc].copy()
            Vbb = value0[2 + nc:].reshape(nc, nc)
            negVbb = -0.5 * (Vbb + Vbb.T)
            db = _multiplier_step(negVbb, Vb)
            passes += 1
            more = pinned_stages(us, alpha, gamma, db, model.u_max) & ~pinned if held else None
            if not held or passes >= PIN_SWEEPS or not more.any():
                return mu, penalty, n_active, dV, Vb, db, negVbb
            # the new multiplier step pushes more stages out: hold them too
            pinned = pinned | more
            db_hold = db
            continue
        if penalty < cap:
            penalty = _raised_penalty(options, b, psi, penalty)
            continue
        mu = max(options.mu_min, mu * options.mu_increase)
        if mu > options.mu_max:
            return None


#: The most an accepted short step raises ``mu`` by (:attr:`DDPOptions.short_step`).
SHORT_STEP_GROWTH = 1e3

#: At most this many held sweeps per iteration (:func:`_backward`).
PIN_SWEEPS = 4


def pinned_stages(us: np.ndarray, alpha: np.ndarray, gamma: np.ndarray, db: np.ndarray,
                  u_max: float) -> np.ndarray:
    """``(N,)`` bool: the stages whose nominal control ``us (N, nu)`` is on the bound sphere
    ``|u| = u_max`` (within :data:`~ddp_baseline.sweeps.ON_SPHERE_TOL`) and whose full step
    ``alpha + gamma db`` (feed-forward ``(N, nu)`` plus the multiplier step, gains ``(N, nu,
    nc)``) leaves the ball. The feed-forward decides a stage's activity in the sweep, but the
    multiplier step is known only after it: these stages are held on the sphere in a held
    sweep, so the step's predicted effect on the constraints is not clipped away."""
    if not math.isfinite(u_max):
        return np.zeros(len(us), dtype=np.bool_)
    on = np.linalg.norm(us, axis=1) >= u_max * (1.0 - ON_SPHERE_TOL)
    step = us + alpha + np.einsum("kij,j->ki", gamma, db)
    return on & (np.linalg.norm(step, axis=1) > u_max)


def _multiplier_step(negVbb: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """``(-Vbb)^-1 residual`` (least squares if ``-Vbb`` is rank deficient; 0 if not finite):
    the multiplier step that cancels a predicted terminal ``residual``."""
    try:
        chol = np.linalg.cholesky(negVbb)
        db = np.linalg.solve(chol.T, np.linalg.solve(chol, residual))
    except np.linalg.LinAlgError:  # rank-deficient: least-squares multiplier step
        db = np.linalg.lstsq(negVbb, residual, rcond=1e-13)[0]
    return db if _finite(db) else np.zeros(len(residual))


def solve_problem(
    model: StageModel,
    controls: np.ndarray,
    multipliers: np.ndarray | None = None,
    options: DDPOptions = DDPOptions(),
    callback: Callable[[IterationRecord], None] | None = None,
    phase: str = "",
    cost_scale: float = 1.0,
    t_start: float | None = None,
    tol_constraint: float | None = None,
    tol_cost: float | None = None,
) -> CoreResult:
    """Solves one terminal-constrained problem by DDP from ``controls``.

    Args:
        model: The model (see module doc).
        controls: Initial controls ``(N, nu)``.
        multipliers: Initial multipliers ``(nc,)`` (zeros if ``None``).
        options: :class:`DDPOptions`.
        callback: Called with an :class:`IterationRecord` after each iteration.
        phase: Label for the records.
        cost_scale: ``cost_N2s = J * cost_scale`` (for the records).
        t_start: Reference time for ``wall_s``.
        tol_constraint: Overrides ``options.tol_constraint``.
        tol_cost: Overrides ``options.tol_cost``.

    Returns:
        A :class:`CoreResult`; never raises on numerical failure (the last accepted iterate
        is returned with a status). A solve that converges with its last sweep regularised
        by ``mu > options.converged_mu`` is solved again from its result with a fresh
        regularisation (up to :data:`REGULARISATION_RESTARTS` times): the lower-cost
        converged result is returned, iterations and records covering all of them.
    """
    t0 = time.perf_counter() if t_start is None else t_start
    args = (options, callback, phase, cost_scale, t0, tol_constraint, tol_cost)
    res, final_mu = _solve_once(model, controls, multipliers, *args)
    iterations, history = res.iterations, res.history
    for _ in range(REGULARISATION_RESTARTS):
        if not (res.converged and final_mu > options.converged_mu):
            break
        # a small change under heavy damping says little about optimality: the damping may
        # have kept the iteration from the remaining (long) steps
        again, final_mu = _solve_once(model, res.controls, res.multipliers, *args)
        iterations += again.iterations
        history = history + again.history
        if not (again.converged and again.cost <= res.cost):
            break
        res = again
    res.iterations, res.history = iterations, history
    return res


@dataclass
class Candidate:
    """A trial step that one sweep kind found acceptable: what the iteration may take.

    Attributes:
        eps: The feed-forward step length taken (1: the full step).
        xs, us: Its trajectory ``(N + 1, nx)`` and controls ``(N, nu)``.
        J, psi: Its cost and terminal constraint values.
        db: The sweep's multiplier step (``b`` moves by ``eps * db`` when it is taken).
        second, glob, hold: The sweep kind: second order (else Gauss-Newton), the global
            variant, a held sweep.
        n_active: Stages on the thrust bound in the sweep.
        mu: The regularisation the sweep ran with.
        gains: ``(alpha, beta, gamma, Vxb, Vbb)`` of the sweep, copies.
    """

    eps: float
    xs: np.ndarray
    us: np.ndarray
    J: float
    psi: np.ndarray
    db: np.ndarray
    second: bool
    glob: bool
    hold: bool
    n_active: int
    mu: float
    gains: tuple[np.ndarray, ...]

    def merit(self, sigma: float) -> float:
        return _merit(self.J, self.psi, sigma)


def _merit(J: float, psi: np.ndarray, sigma: float) -> float:
    """The line search's exact-penalty merit ``J + sigma sum |psi|``."""
    return J + sigma * float(np.sum(np.abs(psi)))


def _line_search(model: StageModel, xs, us, alpha, beta, gamma, db, negVbb, options: DDPOptions, merit0: float,
                 sigma: float, unphysical) -> tuple[tuple | None, int]:
    """The forward passes of one sweep's step: the first trial of ``options.line_search``
    whose merit is below ``merit0``, as ``(eps, xs, us, J, psi)`` (``None``: none is), and the
    number of trials rejected for leaving the physical orbits (never accepted, whatever their
    merit). A rejected full step is tried again with the second-order correction (against the
    Maratos effect): the multiplier feed-forward that cancels its terminal residual, repeated
    while the residual halves, at most ``options.second_order_correction`` times."""
    trials = [(eps, db) for eps in options.line_search]
    n_corrections, residual = 0, math.inf
    rejected = 0
    while trials:
        eps, db_t = trials.pop(0)
        code, xs_t, us_t = model.forward(xs, us, alpha, beta, gamma, db_t, eps)
        if code != FORWARD_OK or not _finite(xs_t, us_t):
            continue
        if unphysical is not None and unphysical(xs_t) is not None:
            rejected += 1
            continue
        J_t = model.cost(us_t)
        psi_t = model.constraint(xs_t[-1])
        accept = _merit(J_t, psi_t, sigma) < merit0
        if (not accept and eps == 1.0 and n_corrections < options.second_order_correction
                and (db_t is db or np.sum(np.abs(psi_t)) < 0.5 * residual)):
            n_corrections += 1
            residual = float(np.sum(np.abs(psi_t)))
            trials.insert(0, (1.0, db_t + _multiplier_step(negVbb, psi_t)))
        if accept:
            return (eps, xs_t, us_t, J_t, psi_t), rejected
    return None, rejected


def _choose(candidates: list[Candidate], J: float, psi: np.ndarray, sigma: float) -> Candidate | None:
    """Step acceptance: the candidate of least merit, if it improves on the current iterate's."""
    if not candidates:
        return None
    best = min(candidates, key=lambda c: c.merit(sigma))
    return best if best.merit(sigma) < _merit(J, psi, sigma) else None


def _regularise_after(mu: dict[bool, float], penalty: float, tried: list[bool], candidates: list[Candidate],
                      chosen: Candidate | None, options: DDPOptions, b: np.ndarray, psi: np.ndarray,
                      rejected: int) -> float:
    """The regularisation after an iteration, per sweep kind tried (``mu`` updated in place);
    returns the adaptive terminal penalty. A full step taken relaxes its kind's ``mu`` (and the
    penalty); a kind whose every step was rejected gets more, faster with each rejected
    iteration in a row (``rejected``), or first a larger penalty where the second-order model
    went wrong; a short step taken damps its kind by ``1 / eps``."""
    raise_penalty = False
    for kind in set(tried):
        got = [c for c in candidates if c.second == kind]
        if chosen is not None and chosen.second == kind and chosen.eps == 1.0:
            mu[kind] = mu[kind] * options.mu_decrease
            if mu[kind] < options.mu_min:
                mu[kind] = 0.0
            penalty *= options.mu_decrease  # relaxed like mu: no more than needed
        elif not got:  # this sweep's step was rejected: more regularisation, faster each time
            if kind and penalty < penalty_cap(options, b, psi):
                # the second-order model went wrong where the fixed-multiplier Lagrangian
                # is indefinite (large multipliers, many stages on the bound): the penalty
                # convexifies it along the constraint normals first, which mu does not
                raise_penalty = True
                continue
            growth = options.mu_increase ** (1 + (rejected if chosen is None else 0))
            mu[kind] = max(options.mu_min, mu[kind] * growth)
        elif chosen is not None and chosen.second == kind and chosen.eps < options.short_step:
            # a short step: the quadratic model is trusted 1 / eps times too far, damp it
            # as much (a flat mu_increase took ~10 iterations of 1 % steps from mu_min)
            growth = max(options.mu_increase, min(SHORT_STEP_GROWTH, 1.0 / chosen.eps))
            mu[kind] = max(options.mu_min, mu[kind] * growth)
    if raise_penalty:  # as after a failed sweep (_backward)
        penalty = _raised_penalty(options, b, psi, penalty)
    return penalty


#: :func:`gauss_newton_switch` outcomes.
SWITCH, DEFER, STAY = "switch", "defer", "stay"


def gauss_newton_switch(options: DDPOptions, mu_full: float, chosen: Candidate | None) -> str:
    """The Gauss-Newton switch after an iteration, given the full second-order regularisation
    ``mu_full`` (as the iteration leaves it) and the step ``chosen`` (``None``: none taken).

    :data:`STAY` below ``options.gauss_newton_switch_mu`` (or without the second order);
    at or above it :data:`SWITCH` when the second-order steps crawl (the iteration took no
    step, a Gauss-Newton one, or one shorter than ``options.short_step``), else
    :data:`DEFER`: a regularised second-order step of useful length, and the next full sweep
    says whether its damping still climbs (then the switch is made there, before that
    sweep's step: the path is the one of a switch made now) or not (the second order goes
    on: the switch would trade its quadratic convergence for Gauss-Newton's linear one).
    """
    if not options.second_order or mu_full < options.gauss_newton_switch_mu:
        return STAY
    if chosen is None or not chosen.second or chosen.eps < options.short_step:
        return SWITCH
    return DEFER


def deciding_options(options: DDPOptions, deferred_mu: float) -> DDPOptions:
    """The options of a sweep that decides a deferred Gauss-Newton switch: no more damping
    than the step that deferred it had (``mu_max = deferred_mu``), and at least the smallest
    schedule the options allow (that step may have had ``mu`` at or below ``mu_min``, even 0,
    and ``mu_max`` must exceed ``mu_min``)."""
    return replace(options, mu_max=max(deferred_mu, math.nextafter(options.mu_min, math.inf)))


def _solve_once(model: StageModel, controls: np.ndarray, multipliers: np.ndarray | None, options: DDPOptions,
                callback, phase: str, cost_scale: float, t0: float, tol_constraint: float | None,
                tol_cost: float | None) -> tuple[CoreResult, float]:
    """One solve of :func:`solve_problem` (its arguments; ``t0`` the reference time), without
    the restarts: the result and the regularisation ``mu`` of the sweep that ended it
    converged (0 otherwise)."""
    tol_c = options.tol_constraint if tol_constraint is None else tol_constraint
    tol_j = options.tol_cost if tol_cost is None else tol_cost
    us = np.array(controls, dtype=float)
    n, nu = us.shape
    xs = model.rollout(us)
    jac_psi = model.constraint_jacobian()
    nc, nx = jac_psi.shape
    b = np.zeros(nc) if multipliers is None else np.array(multipliers, dtype=float)
    alpha = np.zeros((n, nu))
    beta = np.zeros((n, nu, nx))
    gamma = np.zeros((n, nu, nc))
    value0 = np.empty(2 + nc + nc * nc)
    vxb_stage = np.zeros((n, nx, nc))
    vbb_stage = np.zeros((n, nc, nc))
    history: list[IterationRecord] = []
    if not _finite(xs):
        return CoreResult(us, xs, b, alpha, beta, gamma, math.nan, np.full(nc, math.nan), False,
                          "initial_guess_not_finite", 0, history), 0.0
    J = model.cost(us)
    psi = model.constraint(xs[-1])
    hess_scale = cost_curvature(model)
    # one regularisation per sweep kind: full second order (True) and Gauss-Newton (False)
    mu = {True: options.mu_init, False: 0.0}
    penalty = 0.0  # the adaptive terminal penalty (see penalty_cap)
    sigma = max(1e-12, options.merit_factor * float(np.max(np.abs(b), initial=0.0)))
    status = "max_iterations"
    converged = False
    it = 0
    bounded = math.isfinite(model.u_max)
    sweeps = _sweep_sequence(options, bounded=bounded)
    switched_at = None  # max|psi| when the Gauss-Newton switch was made
    cached = None  # (fz, fzz, with second order) of the current trajectory
    deferred = None  # max|psi| of a deferred Gauss-Newton switch (gauss_newton_switch)
    deferred_mu = 0.0  # the regularisation of the step that deferred it
    rejected = 0
    final_mu = 0.0  # the regularisation of the sweep that ended the solve converged
    unphysical = getattr(model, "unphysical", None)  # models without a physical domain: None
    n_unphysical = 0
    gains = (alpha.copy(), beta.copy(), gamma.copy(), vxb_stage.copy(), vbb_stage.copy())
    for it in range(1, options.max_iterations + 1):
        # the second-order derivatives only for a sweep kind not given up (mu > mu_max)
        need_second = any(second and mu[second] <= options.mu_max for _, second, _ in sweeps)
        if cached is None or (need_second and not cached[2]):
            # after a rejected iteration the trajectory is unchanged: so are its derivatives
            fz, fzz = model.derivatives(xs, us, need_second, options.hessian_step_rad)
            cached = (fz, fzz, need_second)
        fz, fzz = cached[0], cached[1]
        if not _finite(fz) or (need_second and not _finite(fzz)):
            status = "derivatives_not_finite"
            break
        candidates = []
        tried = []
        stop = False
        checked = False
        plain_db = None  # the multiplier step of the plain sweep just run (gains in alpha, gamma)
        order = list(sweeps)
        while order:
            glob, second, hold = order.pop(0)
            if mu[second] > options.mu_max:
                continue  # this sweep kind has been given up in this problem
            pinned = None
            if hold:
                # the plain sweep of this kind just ran: hold what its multiplier step pushes out
                if plain_db is None:
                    continue
                pinned = pinned_stages(us, alpha, gamma, plain_db, model.u_max)
                if not pinned.any():
                    continue  # nothing to hold: the held sweep would repeat the plain one
            deciding = deferred is not None and second and not hold
            # a sweep deciding a deferred switch need not try more damping than the step
            # that deferred it had: needing more is the answer
            swept = _backward(model, fz, fzz, deciding_options(options, deferred_mu) if deciding else options, us,
                              xs, b, jac_psi, psi, mu[second], penalty, hess_scale, glob, second, alpha, beta,
                              gamma, value0, vxb_stage, vbb_stage, pinned, plain_db if hold else None)
            plain_db = None
            if deciding:
                if swept is None:
                    # the deferred switch: this sweep needs more damping still, so no step of
                    # it is taken and the iteration goes on with Gauss-Newton from the same
                    # state as a switch made at the last iteration's end
                    sweeps = _sweep_sequence(options, gauss_newton=True, bounded=bounded)
                    switched_at, deferred = deferred, None
                    order = list(sweeps)
                    continue
                deferred = None  # the damping no longer climbs: no switch
            if swept is None:
                mu[second] = math.inf
                continue
            mu[second], penalty, n_active, dV, Vb, db, negVbb = swept
            if not hold and not glob:
                plain_db = db
            tried.append(second)
            if not checked:
                checked = True
                viol = float(np.max(np.abs(psi), initial=0.0))
                predicted = abs(dV) + abs(float(Vb @ db))
                if viol <= tol_c and predicted <= tol_j * max(1.0, abs(J)):
                    converged, status, stop = True, "converged", True
                    final_mu = mu[second]
                    # this sweep is about the solution itself: its gains are the ones to keep
                    gains = (alpha.copy(), beta.copy(), gamma.copy(), vxb_stage.copy(), vbb_stage.copy())
                    it -= 1
                    break
            sigma = max(sigma, options.merit_factor * float(np.max(np.abs(b + db), initial=0.0)))
            trial, rejected_here = _line_search(model, xs, us, alpha, beta, gamma, db, negVbb, options,
                                                _merit(J, psi, sigma), sigma, unphysical)
            n_unphysical += rejected_here
            if trial is not None:
                eps, xs_t, us_t, J_t, psi_t = trial
                candidates.append(Candidate(eps, xs_t, us_t, J_t, psi_t, db, second, glob, hold, n_active,
                                            mu[second], (alpha.copy(), beta.copy(), gamma.copy(),
                                                         vxb_stage.copy(), vbb_stage.copy())))
            if candidates and candidates[-1].eps == 1.0 and candidates[-1].second == second:
                break  # a full step: take it
        if stop:
            break
        if not tried:
            status = "regularisation_limit"
            break
        chosen = _choose(candidates, J, psi, sigma)
        penalty = _regularise_after(mu, penalty, tried, candidates, chosen, options, b, psi, rejected)
        deferred = None
        switch = STAY if switched_at is not None else gauss_newton_switch(options, mu[True], chosen)
        if switch == SWITCH:
            sweeps = _sweep_sequence(options, gauss_newton=True, bounded=bounded)
            switched_at = float(np.max(np.abs(psi), initial=0.0))
        elif switch == DEFER:
            deferred, deferred_mu = float(np.max(np.abs(psi), initial=0.0)), chosen.mu
        rejected = 0 if chosen is not None else rejected + 1  # iterations in a row without a step
        accepted = 0.0
        if chosen is not None:
            cached = None
            accepted = chosen.eps
            dJ = chosen.J - J
            xs, us, J, psi = chosen.xs, chosen.us, chosen.J, chosen.psi
            b = b + accepted * chosen.db
            gains = chosen.gains
            glob, second, hold, n_active = chosen.glob, chosen.second, chosen.hold, chosen.n_active
        rec = IterationRecord(phase, it, J, J * cost_scale, float(np.max(np.abs(psi), initial=0.0)),
                              accepted, mu[second], int(n_active), time.perf_counter() - t0,
                              _sweep_name(glob, second, hold))
        history.append(rec)
        if callback is not None:
            callback(rec)
        if switched_at is not None and rec.violation <= options.gauss_newton_return * switched_at:
            # near enough to the solution for the full second-order sweep again (Gauss-Newton
            # converges only linearly there)
            sweeps = _sweep_sequence(options, bounded=bounded)
            mu[True] = options.mu_init
            switched_at = None
        if accepted > 0.0:
            if rec.violation <= tol_c and abs(dJ) <= tol_j * max(1.0, abs(J)):
                converged, status = True, "converged"
                final_mu = chosen.mu
                break
        elif all(mu[kind] > options.mu_max for _, kind, _ in sweeps):
            status = "line_search_failed"
            break
    alpha, beta, gamma, vxb_stage, vbb_stage = gains
    reason = status
    if not converged and n_unphysical:
        status += f" ({n_unphysical} non-physical trial steps rejected)"
    return CoreResult(us, xs, b, alpha, beta, gamma, J, psi, converged,
                      status, it, history, vxb_stage, vbb_stage, reason=reason,
                      unphysical_rejected=n_unphysical), final_mu


def fallback_strategies(options: DDPOptions) -> list[tuple[str, DDPOptions]]:
    """The strategies :func:`solve_robust` tries in order, as ``(label, options)``.

    The configured options first (label ``""``); with ``options.fallback`` then the global
    variant (full second order) and local Gauss-Newton, each left out where it is the
    configured strategy.
    """
    out = [("", options)]
    if not options.fallback:
        return out
    for label, changes in (("global", dict(variant="global", second_order=True)),
                           ("gauss-newton", dict(variant="local", second_order=False))):
        candidate = replace(options, **changes)
        if all(candidate != o for _, o in out):
            out.append((label, candidate))
    return out


def solve_robust(model: StageModel, controls: np.ndarray, multipliers: np.ndarray | None = None,
                 options: DDPOptions = DDPOptions(), phase: str = "", t_start: float | None = None,
                 **kwargs: Any) -> CoreResult:
    """:func:`solve_problem` with the fallback strategies of :func:`fallback_strategies`.

    ``kwargs`` (``callback``, ``cost_scale``, ``tol_constraint``, ``tol_cost``) go to
    :func:`solve_problem`.

    Each strategy starts from the last accepted iterate (controls and multipliers) of the
    one before and has its own ``max_iterations``; its records carry the phase label
    ``"<phase> [<strategy>]"``. Returns the first converged result, else the last one, whose
    status names every strategy tried (``"max_iterations; global: line_search_failed"``).
    The iteration count and history cover all attempts.
    """
    t0 = time.perf_counter() if t_start is None else t_start
    history: list[IterationRecord] = []
    iterations = 0
    statuses = []
    attempts: list[Attempt] = []
    res = None
    u, b = controls, multipliers
    for label, opts in fallback_strategies(options):
        name = f"{phase} [{label}]" if label else phase
        res = solve_problem(model, u, b, opts, phase=name, t_start=t0, **kwargs)
        history += res.history
        iterations += res.iterations
        statuses.append(f"{label}: {res.status}" if label else res.status)
        attempts.append(Attempt(phase, label, "", res.reason or res.status, res.iterations,
                                unphysical_rejected=res.unphysical_rejected))
        if res.converged or res.status == "initial_guess_not_finite":
            break
        u, b = res.controls, res.multipliers
    res.history = history
    res.iterations = iterations
    res.attempts = attempts
    if not res.converged:
        res.status = "; ".join(statuses)
    return res
