"""The public entry point: :func:`solve` a :class:`orbit_env.Scenario` by DDP, and its
:class:`DDPResult`.

The optimiser is laid out by concern; this module gathers what callers use:

* :mod:`ddp_baseline.strategy`: :func:`solve`, the paper's two-stage strategy (slow elements
  first, then the fast angle by continuation), first-guess fallback, the half-turned frame;
* :mod:`ddp_baseline.min_time_search`: :func:`minimum_time`, the shortest time of flight within
  the thrust bound, by bisection between converged and certified infeasible fixed-time solves;
* :mod:`ddp_baseline.bounds`: bounded problems decided from their bound-relaxed optimum,
  the continuation on the bound and the certificates of infeasibility;
* :mod:`ddp_baseline.result`: :class:`DDPResult` and its file;
* :mod:`ddp_baseline.outcome`: the outcome, certificate and attempts as data;
* :mod:`ddp_baseline.feedback`: the neighbouring-optimal feedback gains;
* :mod:`ddp_baseline.subproblem`: one sub-problem solved for the strategy;
* :mod:`ddp_baseline.solver`, :mod:`ddp_baseline.sweeps`, :mod:`ddp_baseline.model`: the DDP
  iteration, its sweeps and the orbit model it differentiates.
"""

from orbit_env.propagate import initial_state, target_state

from .feedback import neighbouring_feedback
from .first_guess import FIRST_GUESSES
from .min_time_search import minimum_time
from .outcome import Attempt, Certificate, CertificateKind, Outcome, TimeSearch
from .result import ELEMENT_NAMES, INFEASIBLE_PREFIX, TERMINAL_ERROR_NAMES, DDPResult
from .result_file import ALL, RESULT_FORMAT, SLOW
from .strategy import HALF_TURN_DEG, continuation_targets, nearest_revolution, retrograde, solve

__all__ = ["ALL", "ELEMENT_NAMES", "FIRST_GUESSES", "HALF_TURN_DEG", "INFEASIBLE_PREFIX", "RESULT_FORMAT", "SLOW",
           "TERMINAL_ERROR_NAMES", "Attempt", "Certificate", "CertificateKind", "DDPResult", "Outcome", "TimeSearch",
           "continuation_targets", "initial_state", "nearest_revolution", "neighbouring_feedback", "retrograde",
           "minimum_time", "solve", "target_state"]
