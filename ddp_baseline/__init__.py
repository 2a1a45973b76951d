"""ddp_baseline: the paper's differential dynamic programming optimiser.

It differentiates and rolls out :class:`orbit_env.StageMap`, the same discrete dynamics the
environment steps, so its controls replay exactly in the environment.

Public API:

* :func:`solve` ``(scenario, elements="mee", rendezvous=True, first_guess="auto", **options)
  -> DDPResult``: the paper's two-stage strategy (slow elements, then the fast angle by
  continuation), with fallback strategies and first guesses (:mod:`ddp_baseline.first_guess`);
  ``DDPResult.outcome`` is an :class:`Outcome` (``"converged"``, ``"infeasible"``,
  ``"failed"``), ``DDPResult.certificate`` the :class:`Certificate` of an infeasible target
  and ``DDPResult.attempts`` every sub-problem solved (:class:`Attempt`); ``DDPResult.status``
  is the same as readable text (an infeasible one starts with :data:`INFEASIBLE_PREFIX`).
* :func:`minimum_time` ``(scenario, elements="mee", rendezvous=False, **options) -> DDPResult``:
  the shortest time of flight within the thrust bound, bracketed between a converged
  transfer and a certified infeasible one (``DDPResult.time_search``, a :class:`TimeSearch`).
* :class:`DDPResult` (``save``/``load`` one ``.npz``; ``load`` validates the file and raises
  :class:`ResultFileError`, a ``ValueError``, for any broken or foreign one), :class:`DDPOptions`,
  :class:`IterationRecord` (what callbacks receive).
* Lower level: :mod:`ddp_baseline.model` (stage-map derivatives, cost, constraints),
  :mod:`ddp_baseline.solver` (:func:`~ddp_baseline.solver.solve_problem` on any
  :class:`~ddp_baseline.solver.StageModel`; the orbit's is :mod:`ddp_baseline.orbit_model`),
  :mod:`ddp_baseline.sweeps` (numba backward/forward kernels).
"""

from .api import INFEASIBLE_PREFIX, DDPResult, minimum_time, solve
from .outcome import Attempt, Certificate, CertificateKind, Outcome, TimeSearch
from .result_file import ResultFileError
from .solver import DDPOptions, IterationRecord

__all__ = ["INFEASIBLE_PREFIX", "Attempt", "Certificate", "CertificateKind", "DDPOptions", "DDPResult",
           "IterationRecord", "Outcome", "ResultFileError", "TimeSearch", "minimum_time", "solve"]
