"""The minimum-time transfer: the shortest time of flight in which a thrust bound reaches the
target.

:func:`minimum_time` brackets that time between one solved to a converged transfer and a
shorter one at which the bound is certified not to reach the target (the
:class:`~ddp_baseline.outcome.Certificate` of :func:`ddp_baseline.solve`), then halves the
bracket until it is narrow enough. Every time tried is a fixed-time problem of
:func:`ddp_baseline.solve` with the scenario's stage count: the stages lengthen or shorten
with the time of flight. The search relies on what holds for a bounded orbit transfer: a
target reachable in some time is reachable in any longer one.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

from orbit_env.scenario import Scenario
from orbit_env.validation import is_real

from .outcome import TimeSearch
from .result import DDPResult
from .strategy import solve

#: Factor by which the bracketing moves the time of flight until the outcome changes.
BRACKET_FACTOR = 0.8
#: Default relative width of the final bracket: the minimum time to 0.1 %.
DEFAULT_REL_TOL = 1e-3
#: Largest number of fixed-time solves a search may take.
MAX_SOLVES = 200

Solved = tuple[float, DDPResult]


def minimum_time(
    scenario: Scenario,
    elements: str = "mee",
    rendezvous: bool = False,
    cost: str = "energy",
    *,
    rel_tol: float = DEFAULT_REL_TOL,
    max_solves: int = 30,
    progress: Callable[[float, DDPResult], None] | None = None,
    **options: Any,
) -> DDPResult:
    """The transfer of least time of flight within the scenario's thrust bound.

    Args:
        scenario: The transfer; ``u_max_N`` is the bound (required) and ``tof_s`` the first
            guess of the time, from which the search moves by :data:`BRACKET_FACTOR` until
            the outcome changes.
        elements, rendezvous, cost: As in :func:`ddp_baseline.solve`, for every fixed-time
            problem. ``rendezvous=False`` (default): an orbit transfer; with a rendezvous the
            phase of the target enters, and reachability need not grow with the time.
        rel_tol: The search stops once the bracket is at most ``rel_tol`` of its upper end,
            in ``(0, 0.5]``.
        max_solves: The most fixed-time solves, an integer in ``[2, MAX_SOLVES]``; the
            bracket reached by then is returned.
        progress: Called with ``(tof_s, result)`` after every fixed-time solve.
        **options: Fields of :class:`~ddp_baseline.solver.DDPOptions` (``certify_infeasible``
            must stay on: its certificates prove the bracket's lower end).

    Returns:
        The converged transfer at the shortest feasible time found (``scenario.tof_s`` is that
        time), with :attr:`DDPResult.time_search` the bracket and every solve. Its ``wall_s``
        is the whole search's. When no time tried was feasible, the longest one's result
        (not converged) with ``time_search.feasible_tof_s`` ``nan``.

    Raises:
        ValueError: no thrust bound, a bad ``rel_tol`` / ``max_solves`` / option (named), or
            ``certify_infeasible=False``.
    """
    check_time_request(scenario, rel_tol, max_solves, options)
    t0 = time.perf_counter()
    solves: list[Solved] = []

    def at(tof_s: float) -> Solved:
        result = solve(scenario.replace(tof_s=tof_s), elements, rendezvous, cost=cost, **options)
        solves.append((tof_s, result))
        if progress is not None:
            progress(tof_s, result)
        return tof_s, result

    feasible, short = bracket(at, scenario.tof_s, max_solves)
    while feasible is not None and short is not None and len(solves) < max_solves:
        if feasible[0] - short[0] <= rel_tol * feasible[0]:
            break
        tried = at(0.5 * (feasible[0] + short[0]))
        if tried[1].converged:
            feasible = tried
        else:
            short = tried
    return finish(feasible, short, solves, rel_tol, time.perf_counter() - t0)


def check_time_request(scenario: Scenario, rel_tol: Any, max_solves: Any, options: dict[str, Any]) -> None:
    """Refuses a minimum-time request that cannot be answered (see :func:`minimum_time`)."""
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be an orbit_env.Scenario, got {type(scenario).__name__}")
    if scenario.u_max_N is None:
        raise ValueError("minimum_time needs a thrust bound: scenario.u_max_N is None (without one any "
                         "target is reached in any time); set e.g. scenario.replace(u_max_N=1.5)")
    if not (is_real(rel_tol) and 0.0 < rel_tol <= 0.5):
        raise ValueError(f"rel_tol must be a number in (0, 0.5], got {rel_tol!r}")
    if isinstance(max_solves, bool) or not isinstance(max_solves, int) or not 2 <= max_solves <= MAX_SOLVES:
        raise ValueError(f"max_solves must be an integer in [2, {MAX_SOLVES}], got {max_solves!r}")
    if options.get("certify_infeasible", True) is not True:
        raise ValueError("minimum_time needs certify_infeasible=True: the certificates prove that no "
                         "shorter time reaches the target")


def bracket(at: Callable[[float], Solved], guess_s: float, max_solves: int) -> tuple[Solved | None, Solved | None]:
    """``(feasible, short)``: a converged solve and a shorter unconverged one, found by moving
    the time of flight from ``guess_s`` by :data:`BRACKET_FACTOR` (down while converged, up
    while not); either is ``None`` when ``max_solves`` ran out first."""
    first = at(guess_s)
    feasible, short = (first, None) if first[1].converged else (None, first)
    for _ in range(max_solves - 1):
        if feasible is not None and short is not None:
            break
        if short is None:
            tried = at(feasible[0] * BRACKET_FACTOR)
        else:
            tried = at(short[0] / BRACKET_FACTOR)
        if tried[1].converged:
            feasible = tried
        else:
            short = tried
    return feasible, short


def finish(feasible: Solved | None, short: Solved | None, solves: list[Solved], rel_tol: float,
           wall_s: float) -> DDPResult:
    """The search's result: the feasible end's transfer (else the longest time's) with its
    :class:`~ddp_baseline.outcome.TimeSearch`."""
    result = feasible[1] if feasible is not None else max(solves, key=lambda s: s[0])[1]
    result.time_search = TimeSearch(
        feasible_tof_s=math.nan if feasible is None else feasible[0],
        infeasible_tof_s=math.nan if short is None else short[0],
        certificate=None if short is None else short[1].certificate,
        solves=tuple((t, r.outcome) for t, r in solves),
        rel_tol=float(rel_tol),
    )
    result.wall_s = wall_s
    return result
