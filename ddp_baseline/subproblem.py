"""One sub-problem solved for the strategy: to its final or intermediate tolerances, never
raising on numerical failure, with the user's callback guarded so that what it raises is
told apart from the solver's own errors."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import numpy as np

from .model import Problem
from .orbit_model import OrbitModel
from .outcome import Attempt
from .solver import CoreResult, DDPOptions, IterationRecord, solve_robust

def run_subproblem(prob: Problem, u: np.ndarray, b: np.ndarray | None, opts: DDPOptions, phase: str, final: bool,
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
    except CallbackError as err:  # the user's bug, not a numerical failure: theirs to see
        raise err.original
    except (ArithmeticError, np.linalg.LinAlgError) as exc:  # defensive: never leak
        res = unsolved(prob, u, b, f"numerical_error: {exc}")
        res.attempts = [Attempt(phase, "", "", "numerical_error", 0)]
        return res


def unsolved(prob: Problem, u: np.ndarray, b: np.ndarray | None, status: str,
              xs: np.ndarray | None = None) -> CoreResult:
    """An unconverged :class:`CoreResult` of controls ``u`` (their rollout ``xs``) without
    gains."""
    xs = prob.rollout(u) if xs is None else xs
    n, nc = len(u), len(prob.idx)
    return CoreResult(u, xs, np.zeros(nc) if b is None else b, np.zeros((n, 3)), np.zeros((n, 3, 7)),
                      np.zeros((n, 3, nc)), prob.cost(u), prob.constraint(xs[-1]), False, status, 0, [])


class CallbackError(Exception):
    """Carries an exception raised by the user's callback past the solver's own handlers."""

    def __init__(self, original: BaseException) -> None:
        super().__init__(str(original))
        self.original = original


class GuardedCallback:
    """Wraps a user callback so that what it raises is told apart from solver errors."""

    def __init__(self, callback: Callable[[IterationRecord], None]) -> None:
        self.callback = callback

    def __call__(self, record: IterationRecord) -> None:
        try:
            self.callback(record)
        except Exception as exc:
            raise CallbackError(exc) from exc


def finite(res: CoreResult) -> bool:
    return bool(np.all(np.isfinite(res.states)) and np.all(np.isfinite(res.controls)))
