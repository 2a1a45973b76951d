"""Seeded DDP benchmark suite: many random transfers, converged / infeasible / failed counts.

Usage::

    orbit-raising ddp-suite --n 1000 --seed 0 --workers 2 --out outputs/ddp-suite
    orbit-raising ddp-suite --n 50 --max-revolutions 12      # a quick slice
    orbit-raising ddp-suite --report --out outputs/ddp-suite  # a run's state so far
    orbit-raising ddp-suite --out outputs/ddp-suite --compare outputs/other  # case by case
    PYTHONPATH=/path/to/other/checkout python -m training.ddp_suite ...  # another checkout's solver

(``python benchmarks/ddp_suite.py`` is the same command from a source checkout.) The suite
needs only ``orbit_env``, ``ddp_baseline.solve`` and :mod:`training.jobs`, so it runs on any
checkout of the project that has them.

Every case is solved by ``ddp_baseline.solve(scenario)`` (modified equinoctial elements,
rendezvous, the solver's default options and first guess; ``--solver module:function``
names another function called the same way). A
case's outcome is the result's structured :attr:`DDPResult.outcome`: ``"converged"``;
``"infeasible"`` (the solver certifies that the thrust bound cannot reach the target; the
record's ``certificate`` is :attr:`DDPResult.certificate`'s kind); everything else is
*failed*, with ``failure`` the reason of the last attempt and the status kept for people (a
``ValueError`` of the solver, e.g. a first guess it refuses, is a failure ``"error"`` with
status ``"error: ..."``; a solve that runs past its time budget, ``max(--min-budget-s,
--budget-per-rev-s * R)`` seconds of CPU time of its process for ``R`` revolutions (default
``max(5 s, 0.2 s * R)``: the project's speed aim of 60 s for 300 revolutions, and ten times
the paper case's aim of 0.5 s; CPU time, so that a busy shared machine does not cut solves
short), is stopped with status ``"time_budget"`` and the iterations it completed). Each converged control is replayed through ``orbit_env.propagate``
(on ``DDPResult.frame_scenario``, the frame its states are in) and the replay's cost and
largest state difference are recorded.

The distribution
----------------
Case ``j`` of seed ``s`` is drawn from ``np.random.default_rng([SUITE_CODE, s, j])``, so it
does not depend on ``--n``, the workers or the order of solving; all draws independent:

* revolutions ``R`` in ``[10, 300]`` (``--min/--max-revolutions``), ``1 / R`` uniform (a
  density proportional to ``1 / R^2``): every factor of ten in ``R`` holds the same expected
  total of stages, so the long transfers do not take the whole run (median about 19
  revolutions, mean about 35, 7 % above 100, 1.7 % above 200). The time of flight is ``R``
  periods of the orbit of the mean semi-major axis;
* stages per revolution: an integer uniform in ``[40, 60]``; ``n_stages = round(R * that)``;
* initial altitude (over the equatorial radius) uniform in ``[300, 1000]`` km; raise of the
  semi-major axis uniform in ``[5, 25]`` km per revolution;
* initial eccentricity: 0 (circular) with probability 0.2, else uniform in ``[0.001,
  e_max]`` with ``e_max = min(0.05, 1 - (R_E + 200 km) / a)`` (pericentre at least 200 km
  up); target eccentricity likewise, independently;
* initial inclination: 0 (equatorial) with probability 0.1, else uniform in ``[0, 180)``
  deg; the target is equatorial too with probability 0.5 if the initial orbit is, else the
  target inclination is ``|i0 + di|`` with ``di`` uniform in ``[-1, 1]`` deg (reflected
  below 180 deg);
* initial RAAN, argument of pericentre and true anomaly, target argument of pericentre and
  true anomaly: uniform in ``[0, 360)`` deg; target RAAN: where the nominal control takes
  the node (J2 drift included) plus a uniform ``[-0.5, 0.5]`` deg;
* spacecraft: mass uniform in ``[100, 1000]`` kg, specific impulse uniform in ``[1000,
  3000]`` s, J2 on, 4 RK4 steps per stage;
* thrust: ``T = m0 dv / tof`` with ``dv`` Edelbaum's circle-to-circle velocity change for
  the semi-major-axis raise and the inclination change; the nominal (first-guess) thrust is
  ``T`` tangential; bounded with probability 0.5, then ``u_max_N = T * r`` with ``r``
  log-uniform in ``[1.2, 4]`` (tight bounds may be infeasible), else unbounded
  (``u_max_N = None``).

The mean case has about 1,750 stages.

``--family long-raise`` draws instead the raises of 2-20 days at 300 km a day of
:mod:`training.long_raise_cases` (the revolution range is then not used), summarised by
bound, plane change, inclination and duration.

Minimum propellant (``--propellant``)
-------------------------------------
Every bounded case whose energy optimum converged is solved again with
``solve(scenario, cost="propellant")`` (the smoothing continuation from the energy optimum,
:mod:`ddp_baseline.propellant`), under its own CPU-time budget ``max(60 s, 2 s x R)`` (ten
times the energy's per revolution: the continuation solves twelve problems). The record's
``propellant_*`` fields hold its outcome, propellant, the energy optimum's propellant, the
saving, the thrust arcs and the time; unbounded cases (whose minimum-propellant thrust is
impulsive) and failed energy solves leave them unset. The summary adds a table of them.

Outputs (in ``--out``)
----------------------
* ``suite.json``: the suite's parameters (seed, revolution range, budget, version; the
  solver, the family and ``propellant`` where they are not the defaults). A folder holds
  one suite: resuming with other parameters is refused.
* ``cases.jsonl``: one JSON line per finished case, appended (and flushed) as each case
  finishes, so an interrupted or failed run keeps what it finished; running the same
  command again solves only the missing cases (a torn last line is dropped). ``--n``
  may grow between runs. Each line carries a ``checksum`` of its content; a record whose
  checksum or whose case (the draw of its seed and index) does not match is solved again,
  with a warning naming the cases.
* ``results.json``: the summary and every case (sorted by index), rewritten at the end.
* ``results.md``: the summary as markdown tables, for ``benchmarks/RESULTS.md`` (with the
  solver's folder and git commit when the report was written).

``--workers 1`` (the default) solves in this process; more are spawned processes with one
numba thread each. Each process warms its kernels on the paper case first, so no case's time
includes compilation. Wall and CPU times are recorded per case; on a shared machine the
wall times depend on the load: compare within one run.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import os
import pathlib
import platform
import sys
import time
from collections import Counter
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from training.jobs.files import check_output_dir, check_output_file, check_own_folder, exclusive_lock
from training.long_raise_cases import FAMILY as LONG_RAISE, LONG_RAISE_GROUPS, draw_long_raise

logger = logging.getLogger(__name__)

#: Lowest pericentre altitude [km] of a drawn orbit.
PERIGEE_MIN_KM = 200.0
#: Version of the case draw and record layout (a folder of another version is refused; 2:
#: the records carry the structured ``certificate`` and ``failure``).
SUITE_VERSION = 2
#: First entropy word of every case's generator (keeps these streams apart from others).
SUITE_CODE = 0xDD95
#: Default revolution range of the distribution.
REVOLUTIONS = (10.0, 300.0)
#: The outcome classes, in table order.
OUTCOMES = ("converged", "infeasible", "failed")
#: The solve function of the cases (``--solver``).
SOLVER = "ddp_baseline:solve"
#: Default ``(min_s, per_rev_s)`` time budget of a case (:func:`case_budget_s`).
BUDGET = (5.0, 0.2)
#: ``(min_s, per_rev_s)`` time budget of a case's minimum-propellant solve (``--propellant``).
PROPELLANT_BUDGET = (60.0, 2.0)
#: The case families (``--family``): the random transfers of the module doc, the long raises.
RANDOM = "random"
FAMILIES = (RANDOM, LONG_RAISE)
#: Status of a solve stopped by the per-case time budget.
TIME_BUDGET = "time_budget"
#: Replay: largest state difference (adimensional) still counted as the same trajectory.
REPLAY_TOL = 1e-9
PERCENTILES = (50, 90, 99, 100)

SUITE_FILE = "suite.json"
CASES_FILE = "cases.jsonl"
RESULTS_FILE = "results.json"
TABLE_FILE = "results.md"
LOCK_FILE = ".lock"


# ------------------------------------------------------------------------------ the draw
def _check_revolutions(revolutions: Sequence[float]) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in revolutions)
    except (TypeError, ValueError):
        raise ValueError(f"revolutions must be a (min, max) pair, got {revolutions!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 1.0 <= lo <= hi <= 10_000.0):
        raise ValueError(f"revolutions = {revolutions!r} must satisfy 1 <= min <= max <= 10000")
    return lo, hi


def _check_count(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_family(family: Any) -> str:
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {list(FAMILIES)}, got {family!r}")
    return str(family)


def draw_case(seed: int, index: int, revolutions: Sequence[float] = REVOLUTIONS,
              family: str = RANDOM) -> dict[str, Any]:
    """Case ``index`` of suite ``seed``: its draw parameters and ``scenario`` (a dict of
    :meth:`orbit_env.Scenario.to_dict`). See the module docstring for the distribution;
    ``family``: one of :data:`FAMILIES` (the long raises do not use ``revolutions``)."""
    from orbit_env import KeplerianElements, Scenario, propagate
    from orbit_env.constants import MU_KM3_S2, R_EARTH_KM

    seed = _check_count("seed", seed, 0)
    index = _check_count("index", index, 0)
    r_lo, r_hi = _check_revolutions(revolutions)
    if _check_family(family) == LONG_RAISE:
        return draw_long_raise(seed, index)
    rng = np.random.default_rng([SUITE_CODE, seed, index])
    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731

    revs = 1.0 / u(1.0 / r_hi, 1.0 / r_lo)
    stages_per_rev = int(rng.integers(40, 61))
    a0 = R_EARTH_KM + u(300.0, 1000.0)
    a1 = a0 + revs * u(5.0, 25.0)
    e_max = lambda a: min(0.05, 1.0 - (R_EARTH_KM + PERIGEE_MIN_KM) / a)  # noqa: E731
    circular0 = bool(rng.random() < 0.2)
    e0 = 0.0 if circular0 else u(0.001, e_max(a0))
    circular1 = bool(rng.random() < 0.2)
    e1 = 0.0 if circular1 else u(0.001, e_max(a1))
    equatorial0 = bool(rng.random() < 0.1)
    i0 = 0.0 if equatorial0 else u(0.0, 180.0)
    equatorial1 = equatorial0 and bool(rng.random() < 0.5)
    di = u(-1.0, 1.0)
    i1 = 0.0 if equatorial1 else abs(i0 + di)
    if i1 >= 180.0:
        i1 = 360.0 - i1
    angles0 = [u(0.0, 360.0) for _ in range(3)]
    angles1 = [u(0.0, 360.0) for _ in range(2)]
    d_raan = u(-0.5, 0.5)
    m0 = u(100.0, 1000.0)
    isp = u(1000.0, 3000.0)
    bounded = bool(rng.random() < 0.5)
    bound_ratio = math.exp(u(math.log(1.2), math.log(4.0)))

    a_mean = 0.5 * (a0 + a1)
    tof = revs * 2.0 * math.pi * math.sqrt(a_mean**3 / MU_KM3_S2)
    v0, v1 = math.sqrt(MU_KM3_S2 / a0), math.sqrt(MU_KM3_S2 / a1)
    dv_km_s = math.sqrt(v0**2 + v1**2 - 2.0 * v0 * v1 * math.cos(0.5 * math.pi * math.radians(i1 - i0)))
    thrust = m0 * dv_km_s * 1.0e3 / tof
    u_max = thrust * bound_ratio if bounded else None
    initial = KeplerianElements(a_km=a0, e=e0, i_deg=i0, raan_deg=angles0[0], argp_deg=angles0[1],
                                nu_deg=angles0[2])
    base = Scenario(m0_kg=m0, isp_s=isp, tof_s=tof, n_stages=max(1, round(revs * stages_per_rev)),
                    u_max_N=u_max, j2=True, initial=initial, target=initial,
                    nominal_thrust_N=(thrust, 0.0, 0.0))
    raan_nominal = float(propagate(base).kepler[-1, 3])
    target = KeplerianElements(a_km=a1, e=e1, i_deg=i1, raan_deg=float(np.mod(raan_nominal + d_raan, 360.0)),
                               argp_deg=angles1[0], nu_deg=angles1[1])
    scenario = base.replace(target=target)
    return {
        "index": index,
        "revolutions": revs,
        "stages_per_rev": stages_per_rev,
        "n_stages": scenario.n_stages,
        "bounded": bounded,
        "u_max_N": u_max,
        "nominal_thrust_N": thrust,
        "equatorial_initial": equatorial0,
        "equatorial_target": equatorial1,
        "circular_initial": circular0,
        "circular_target": circular1,
        "scenario": scenario.to_dict(),
    }


def _failure_of(result: Any) -> str:
    """Why a failed solve failed: the reason of its last attempt (``"line_search_failed"``,
    ``"max_iterations"``, ...)."""
    return result.attempts[-1].reason if result.attempts else "no_attempt"


# ------------------------------------------------------------------------------ one case
class _OverBudget(Exception):
    """Raised by the iteration callback when a solve runs past the case's time budget."""


_WARM = False


def _warm_up() -> None:
    # The first solve of a process compiles or loads the numba kernels: not a case's time.
    global _WARM
    if not _WARM:
        from ddp_baseline import solve
        from orbit_env import Scenario

        solve(Scenario.paper())
        _WARM = True


def _record(case: dict[str, Any], seed: int, **fields: Any) -> dict[str, Any]:
    """A case's record, its results unset except ``fields``."""
    empty = dict.fromkeys(("budget_s", "status", "outcome", "certificate", "failure", "iterations", "iteration_0",
                           "wall_s", "cpu_s", "cost_N2s",
                           "constraint_violation", "replay_completed", "replay_cost_N2s",
                           "replay_max_abs_dx", "error") + PROPELLANT_FIELDS)
    return {**case, "version": SUITE_VERSION, "seed": seed, **empty, **fields}


#: The record fields of the minimum-propellant solve (``--propellant``; unset otherwise).
PROPELLANT_FIELDS = ("propellant_outcome", "propellant_status", "propellant_kg", "energy_propellant_kg",
                     "propellant_saving", "propellant_bound_kg", "burn_arcs", "coast_arcs", "propellant_iterations",
                     "propellant_wall_s", "propellant_cpu_s")


def case_budget_s(revolutions: float, budget: Sequence[float] | None) -> float | None:
    """The CPU-time budget [s] of a case of ``revolutions``: ``max(min_s, per_rev_s * revolutions)``
    for ``budget = (min_s, per_rev_s)``; ``None`` (no budget) for ``budget=None``."""
    return None if budget is None else max(float(budget[0]), float(budget[1]) * revolutions)


def solver_function(solver: str) -> Callable[..., Any]:
    """The solve function named ``"module:function"`` (default :data:`SOLVER`); it is called
    like :func:`ddp_baseline.solve` and must return a ``DDPResult``.

    Raises:
        ValueError: not of the form ``module:function``, or not importable (named).
    """
    import importlib

    module, _, name = str(solver).partition(":")
    try:
        fn = getattr(importlib.import_module(module), name) if module and name else None
    except (ImportError, AttributeError):
        fn = None
    if not callable(fn):
        raise ValueError(f"solver must name an importable function as 'module:function', got {solver!r}")
    return fn


def _budgeted_solve(solve: Callable[..., Any], scenario: Any, budget_s: float | None,
                    **kwargs: Any) -> tuple[Any, str | None, int, float, float]:
    """``solve(scenario, elements="mee", callback=..., **kwargs)`` stopped past ``budget_s``
    seconds of CPU time: ``(result or None, why it is None, iterations done, wall_s, cpu_s)``;
    why: :data:`TIME_BUDGET` or the solver's ``"ValueError: ..."`` (:func:`_stop_status`)."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    done = [0]

    def budget(_record: Any) -> None:
        done[0] += 1
        if budget_s is not None and time.process_time() - cpu0 > budget_s:
            raise _OverBudget

    result, stop = None, None
    try:
        result = solve(scenario, elements="mee", callback=budget, **kwargs)
    except _OverBudget:
        stop = TIME_BUDGET
    except ValueError as exc:
        stop = f"ValueError: {exc}"
    return result, stop, done[0], time.perf_counter() - t0, time.process_time() - cpu0


def _stop_status(stop: str) -> str:
    """The record's status of a solve that :func:`_budgeted_solve` stopped: ``time_budget`` or
    ``"error: <the ValueError's message>"``."""
    return stop if stop == TIME_BUDGET else f"error: {stop.partition(': ')[2]}"


def solve_case(seed: int, index: int, revolutions: Sequence[float] = REVOLUTIONS,
               budget: Sequence[float] | None = None, solver: str = SOLVER, family: str = RANDOM,
               propellant: bool = False) -> tuple[dict[str, Any], Any]:
    """Draws and solves one case: ``(record, DDPResult or None)`` (``None`` when the solve
    raised or ran out of time). The record is what ``cases.jsonl`` holds; ``budget`` as for
    :func:`case_budget_s`, ``solver`` as for :func:`solver_function`, ``family`` as for
    :func:`draw_case`; ``propellant``: also solve a bounded case's minimum-propellant
    transfer (module doc)."""
    from orbit_env import Scenario, propagate

    solve = solver_function(solver)

    _warm_up()
    case = draw_case(seed, index, revolutions, family)
    scenario = Scenario.from_dict(case["scenario"])
    budget_s = case_budget_s(case["revolutions"], budget)
    record = _record(case, seed, budget_s=budget_s)
    result, stop, done, wall_s, cpu_s = _budgeted_solve(solve, scenario, budget_s)
    if stop == TIME_BUDGET:
        record.update(status=TIME_BUDGET, iterations=done)
    elif stop is not None:
        record.update(status=_stop_status(stop), error=stop)
    record.update(wall_s=wall_s, cpu_s=cpu_s)
    if result is not None:
        record.update(status=result.status, iterations=int(result.iterations),
                      iteration_0=bool(result.iterations == 0), cost_N2s=float(result.cost_N2s),
                      constraint_violation=float(result.constraint_violation),
                      outcome=str(result.outcome),
                      certificate=None if result.certificate is None else str(result.certificate.kind),
                      failure=None if result.converged or result.certificate is not None else _failure_of(result))
        if result.converged:
            replay = propagate(result.frame_scenario, result.thrust_N, elements="mee")
            record.update(replay_completed=bool(replay.completed), replay_cost_N2s=float(replay.cost_N2s))
            if replay.completed:
                record["replay_max_abs_dx"] = float(np.max(np.abs(replay.states - result.states)))
    else:  # out of budget, or refused by the solver
        record.update(outcome="failed", failure=TIME_BUDGET if record["status"] == TIME_BUDGET else "error")
    if propellant and case["bounded"] and result is not None and result.converged:
        record.update(_propellant_fields(solve, scenario, case["revolutions"], budget))
    return record, result


def _propellant_fields(solve: Callable[..., Any], scenario: Any, revolutions: float,
                       budget: Sequence[float] | None) -> dict[str, Any]:
    """The ``propellant_*`` fields of a bounded case whose energy optimum converged."""
    budget_s = None if budget is None else case_budget_s(revolutions, PROPELLANT_BUDGET)
    result, stop, done, wall_s, cpu_s = _budgeted_solve(solve, scenario, budget_s, cost="propellant")
    fields: dict[str, Any] = {"propellant_wall_s": wall_s, "propellant_cpu_s": cpu_s}
    if result is None:
        return {**fields, "propellant_outcome": "failed", "propellant_iterations": done,
                "propellant_status": _stop_status(stop)}
    fields.update(propellant_outcome=str(result.outcome), propellant_status=result.status,
                  propellant_iterations=int(result.iterations),
                  energy_propellant_kg=None if result.energy_propellant_kg is None
                  else float(result.energy_propellant_kg))
    if result.converged:
        burns, coasts = result.thrust_arcs
        p, e = float(result.propellant_kg), fields["energy_propellant_kg"]
        fields.update(propellant_kg=p, propellant_bound_kg=float(result.propellant_bound_kg), burn_arcs=int(burns),
                      coast_arcs=int(coasts), propellant_saving=None if not e else (e - p) / e)
    return fields


def run_case(seed: int, index: int, revolutions: Sequence[float], budget: Sequence[float] | None,
             solver: str = SOLVER, family: str = RANDOM, propellant: bool = False) -> dict[str, Any]:
    """The worker's task: :func:`solve_case`'s record."""
    return solve_case(seed, index, revolutions, budget, solver, family, propellant)[0]


# ------------------------------------------------------------------------------ the folder
def _check_budget(budget: Sequence[float] | None) -> list[float] | None:
    if budget is None:
        return None
    try:
        lo, per_rev = (float(v) for v in budget)
    except (TypeError, ValueError):
        raise ValueError(f"budget must be None or a (min_s, per_rev_s) pair, got {budget!r}") from None
    if not (math.isfinite(lo) and math.isfinite(per_rev) and lo > 0.0 and per_rev >= 0.0):
        raise ValueError(f"budget = {budget!r} must have min_s > 0 and per_rev_s >= 0 (finite)")
    return [lo, per_rev]


def _suite_params(seed: int, revolutions: Sequence[float], budget: Sequence[float] | None,
                  solver: str = SOLVER, family: str = RANDOM, propellant: bool = False) -> dict[str, Any]:
    solver_function(solver)  # validates
    params = {"version": SUITE_VERSION, "seed": seed, "revolutions": list(_check_revolutions(revolutions)),
              "budget": _check_budget(budget)}
    # only what differs from the defaults, so that folders of the default suite keep their parameters
    if solver != SOLVER:
        params["solver"] = solver
    if _check_family(family) != RANDOM:
        params["family"] = family
    if not isinstance(propellant, bool):
        raise ValueError(f"propellant must be a bool, got {propellant!r}")
    if propellant:
        params["propellant"] = True
    return params


def checksum(rec: dict[str, Any]) -> str:
    """16 hex digits of the SHA-256 of a record's canonical JSON, its ``checksum`` left out."""
    body = {k: v for k, v in rec.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def _sealed(rec: dict[str, Any]) -> dict[str, Any]:
    return {**rec, "checksum": checksum(rec)}


def _read_cases(path: pathlib.Path, params: dict[str, Any]) -> dict[int, dict[str, Any]]:
    """The valid records of ``cases.jsonl`` by index (torn, foreign or duplicate lines dropped).

    A record whose ``checksum`` does not match its content (an edited number), or whose case
    is not the draw of its seed and index (an edited orbit), is dropped too, so that it is
    solved again; how many were is logged as a warning.
    """
    records: dict[int, dict[str, Any]] = {}
    if not path.exists():
        return records
    tampered = []
    for line in path.read_text(errors="replace").splitlines():  # undecodable: a torn line
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if not (isinstance(rec, dict) and rec.get("version") == SUITE_VERSION and rec.get("seed") == params["seed"]
                and isinstance(rec.get("index"), int) and rec.get("outcome") in OUTCOMES):
            continue
        if rec["index"] in records:
            continue
        drawn = (draw_case(params["seed"], rec["index"], params["revolutions"], params.get("family", RANDOM))
                 if rec["index"] >= 0 else None)
        if (rec.get("checksum") != checksum(rec) or drawn is None
                or any(json.dumps(rec.get(k), sort_keys=True) != json.dumps(drawn[k], sort_keys=True) for k in drawn)):
            tampered.append(rec["index"])
            continue
        records[rec["index"]] = {k: v for k, v in rec.items() if k != "checksum"}
    if tampered:
        logger.warning("%s: %d finished case record(s) do not match their checksum or their draw and are "
                       "solved again: cases %s", path, len(tampered), sorted(tampered))
    return records


def _compared(params: dict[str, Any]) -> dict[str, Any]:
    """The parameters that must agree to resume a suite: all but the revolution range of a
    family that does not use it (the long raises)."""
    if params.get("family", RANDOM) == LONG_RAISE:
        return {k: v for k, v in params.items() if k != "revolutions"}
    return params


def check_folder(out: str | os.PathLike, what: str = "out") -> pathlib.Path:
    """``out`` as a suite folder a run can write, checked before any case is solved: a
    folder (created now) that is new, empty or a suite's (it holds ``suite.json``), not one of
    another program or command, with ``cases.jsonl``, ``results.json`` and ``results.md``
    writable.

    Raises:
        ValueError: ``out`` (or a folder above it) is a file, cannot be written, or holds
            files and no ``suite.json``; or an output file cannot be written (``what`` named).
    """
    out = pathlib.Path(out)
    check_own_folder(out, what, "a ddp-suite folder", lambda p: (p / SUITE_FILE).exists(),
                     ignore=(LOCK_FILE, SUITE_FILE + ".tmp"))
    check_output_dir(out, what)
    for name in (CASES_FILE, RESULTS_FILE, TABLE_FILE):
        check_output_file(out / name, what)
    return out


def open_suite(out: pathlib.Path, params: dict[str, Any]) -> dict[int, dict[str, Any]]:
    """Creates or reopens a suite folder; returns the finished records by index. A folder
    of the long raises resumes whatever revolution range it is given (:func:`_compared`):
    ``params`` then takes the stored range.

    Raises:
        ValueError: the folder holds a suite with other parameters (named).
    """
    out.mkdir(parents=True, exist_ok=True)
    meta = out / SUITE_FILE
    if meta.exists():
        try:
            stored = read_params(out)
        except ValueError as exc:
            raise ValueError(f"{exc}; if this folder was started with the parameters given now, delete it "
                             f"and run again (finished cases are kept); otherwise use another --out") from None
        if _compared(stored) != _compared(params):
            raise ValueError(f"{out} holds a suite with parameters {stored}, not {params}; "
                             "use another --out, or the same seed, revolution range and budget")
        params.update(revolutions=stored["revolutions"])  # the same, or unused by the family
    else:  # written whole or not at all
        tmp_meta = out / (SUITE_FILE + ".tmp")
        tmp_meta.write_text(json.dumps(params, indent=2) + "\n")
        os.replace(tmp_meta, meta)
    records = _read_cases(out / CASES_FILE, params)
    # Rewrite without torn or foreign lines, so appends start on a clean line.
    tmp = out / (CASES_FILE + ".tmp")
    tmp.write_text("".join(json.dumps(_sealed(r)) + "\n" for _, r in sorted(records.items())))
    os.replace(tmp, out / CASES_FILE)
    return records


def run_suite(n: int, seed: int, out: str | os.PathLike, workers: int = 1,
              revolutions: Sequence[float] = REVOLUTIONS, budget: Sequence[float] | None = BUDGET,
              progress: Callable[[dict[str, Any], int, int], None] | None = None,
              solver: str = SOLVER, family: str = RANDOM, propellant: bool = False) -> dict[str, Any]:
    """Solves cases ``0..n-1`` of suite ``seed`` not yet in ``out``; writes the outputs.

    Args:
        n: Number of cases, >= 1.
        seed: Suite seed, >= 0.
        out: The suite folder (see the module docstring).
        workers: Worker processes, >= 1 (1: in this process).
        revolutions: ``(min, max)`` of the revolution count (``1 / R`` uniform).
        budget: ``(min_s, per_rev_s)`` of :func:`case_budget_s`, or ``None`` (no budget).
        progress: Called ``progress(record, done, n)`` after each case is recorded.
        solver: The solve function, ``"module:function"`` (:func:`solver_function`).
        family: The case family (:data:`FAMILIES`).
        propellant: Also solve the bounded cases' minimum-propellant transfers.

    Returns:
        :func:`summarize` of the ``n`` cases. An exception (or ``KeyboardInterrupt``) leaves
        every case finished so far in ``cases.jsonl``.

    Raises:
        ValueError: a bad argument (named), a folder of another suite, or a folder another
            run is using.
    """
    n = _check_count("n", n, 1)
    seed = _check_count("seed", seed, 0)
    workers = _check_count("workers", workers, 1)
    params = _suite_params(seed, revolutions, budget, solver, family, propellant)
    out = check_folder(out)
    busy = (f"another run is using {out} (it holds {out / LOCK_FILE}); wait for it, "
            "or read its progress with --report")
    with exclusive_lock(out / LOCK_FILE, busy):
        return _run_locked(n, seed, out, workers, params, progress, solver)


def _run_locked(n, seed, out, workers, params, progress, solver) -> dict[str, Any]:
    from training.jobs.parallel import Task, run_tasks

    records = open_suite(out, params)
    todo = [j for j in range(n) if j not in records]
    family, propellant = params.get("family", RANDOM), params.get("propellant", False)
    tasks = [Task(str(j), (seed, j, tuple(params["revolutions"]), params["budget"], solver, family, propellant))
             for j in todo]
    backend = "serial" if workers == 1 else "process"
    with open(out / CASES_FILE, "a") as fh:
        for outcome in run_tasks(run_case, tasks, backend=backend, workers=workers):
            rec = outcome.value
            if outcome.error is not None:  # the worker died or the task raised
                case = draw_case(seed, int(outcome.key), params["revolutions"], family)
                rec = _record(case, seed, budget_s=case_budget_s(case["revolutions"], params["budget"]),
                              status=f"error: {outcome.error}", outcome="failed", wall_s=outcome.wall_s,
                              error=outcome.error)
            fh.write(json.dumps(_sealed(rec)) + "\n")
            fh.flush()
            records[rec["index"]] = rec
            if progress is not None:
                progress(rec, sum(j in records for j in range(n)), n)
    return _write_outputs(out, params, [records[j] for j in range(n)], n, workers)


def _write_outputs(out: pathlib.Path, params: dict[str, Any], cases: list[dict[str, Any]], n: int,
                   workers: int | None, run: dict[str, Any] | None = None) -> dict[str, Any]:
    """Writes the folder's summaries; ``run``: the ``workers``, ``machine``, ``solver_source``
    and ``date_utc`` of the run that solved the cases (default: this process, now)."""
    summary = summarize(cases)
    meta = {**params, "n": n, "finished": len(cases), "workers": workers, "machine": machine_description(),
            "solver_source": solver_source(params.get("solver", SOLVER)),
            "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    if run:
        meta.update({k: run[k] for k in RUN_FIELDS if k in run})
    (out / RESULTS_FILE).write_text(json.dumps({"suite": meta, "summary": summary, "cases": cases}, indent=1) + "\n")
    (out / TABLE_FILE).write_text(markdown(summary, meta))
    return summary


def report(out: str | os.PathLike, n: int | None = None) -> dict[str, Any]:
    """Writes ``results.json`` and ``results.md`` of the cases finished so far (of indices
    below ``n``, default all) without solving anything; the folder's ``cases.jsonl`` is only
    read, so this is safe while a run is still appending to it. A finished run's
    description (solver source, machine, workers, date) is kept from its ``results.json``
    when that covers every case reported, so a later report does not credit the code of
    the time of reporting.

    Raises:
        ValueError: ``out`` holds no suite, or no finished case.
    """
    out = pathlib.Path(out)
    records = _folder_cases(out)
    params = read_params(out)
    limit = max(records, default=-1) + 1 if n is None else _check_count("n", n, 1)
    cases = [records[j] for j in sorted(records) if j < limit]
    if not cases:
        raise ValueError(f"{out} holds no finished case")
    run = None
    try:
        earlier = json.loads((out / RESULTS_FILE).read_text())["suite"]
        if earlier.get("finished", 0) >= len(cases):
            run = earlier
    except (OSError, ValueError, KeyError, TypeError):
        pass  # no finished run's description: this process describes itself
    return _write_outputs(out, params, cases, limit, None if run is None else run.get("workers"), run)


#: What :func:`report` keeps of a finished run's description.
RUN_FIELDS = ("workers", "machine", "solver_source", "date_utc")


def solver_source(solver: str) -> str:
    """Where the solver's code comes from: its module's folder and git commit (``+`` if the
    work tree has changes), as far as they can be found."""
    import importlib
    import subprocess

    try:
        folder = pathlib.Path(importlib.import_module(solver.partition(":")[0]).__file__).resolve().parent
        git = ["git", "-C", str(folder)]
        commit = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                timeout=10).stdout.strip()
        dirty = subprocess.run(git + ["status", "--porcelain", "--", "."], capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except Exception:  # noqa: BLE001 - only a description
        return "unknown"
    return f"{folder}" + (f" at {commit}{'+' if dirty else ''}" if commit else "")


def machine_description() -> str:
    import numba

    return (f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} CPUs, "
            f"Python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}").replace("  ", " ")


# ------------------------------------------------------------------------------ the summary
def _percentiles(values: Iterable[float], qs: Sequence[int] = PERCENTILES) -> dict[str, float | None]:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    return {f"p{q}": (float(np.percentile(v, q)) if v.size else None) for q in qs}


def _group(cases: Sequence[dict[str, Any]]) -> dict[str, Any]:
    counts = {k: sum(c["outcome"] == k for c in cases) for k in OUTCOMES}
    conv = [c for c in cases if c["outcome"] == "converged"]
    return {
        "n": len(cases),
        **counts,
        "iteration_0": sum(bool(c.get("iteration_0")) for c in cases),
        "iterations": _percentiles(c["iterations"] for c in cases),
        "wall_s": _percentiles(c["wall_s"] for c in cases),
        "iterations_converged": _percentiles(c["iterations"] for c in conv),
        "wall_s_converged": _percentiles(c["wall_s"] for c in conv),
        "cpu_s": _percentiles(c.get("cpu_s") for c in cases),
    }


REVOLUTION_BINS = ((0.0, 30.0), (30.0, 100.0), (100.0, math.inf))


def _propellant_group(cases: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The minimum-propellant solves among ``cases`` (those attempted): counts, the saving
    against the energy optimum [%], the burn arcs and the CPU time."""
    tried = [c for c in cases if c.get("propellant_outcome") is not None]
    conv = [c for c in tried if c["propellant_outcome"] == "converged"]
    return {"n": len(tried), **{k: sum(c["propellant_outcome"] == k for c in tried) for k in OUTCOMES},
            "saving_percent": _percentiles((None if c["propellant_saving"] is None else 100.0 * c["propellant_saving"]
                                            for c in conv), (0, 50, 100)),
            "burn_arcs": _percentiles((c["burn_arcs"] for c in conv), (0, 50, 100)),
            "cpu_s": _percentiles(c["propellant_cpu_s"] for c in tried)}


def summarize(cases: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts and percentiles, overall and by group (those of the cases' family); replay
    check of the converged cases; the minimum-propellant solves by group, where any."""
    groups: dict[str, Sequence[dict[str, Any]]] = {"all": cases}
    if any(c.get("family") == LONG_RAISE for c in cases):
        groups.update({name: [c for c in cases if keep(c)] for name, keep in LONG_RAISE_GROUPS.items()})
    else:
        groups.update({
            "bounded": [c for c in cases if c["bounded"]],
            "unbounded": [c for c in cases if not c["bounded"]],
            "equatorial initial": [c for c in cases if c["equatorial_initial"]],
            "circular initial": [c for c in cases if c["circular_initial"]],
        })
        for lo, hi in REVOLUTION_BINS:
            name = f"{lo:g}-{hi:g} rev" if math.isfinite(hi) else f">= {lo:g} rev"
            groups[name] = [c for c in cases if lo <= c["revolutions"] < hi]
    failures = Counter(c["failure"] for c in cases if c["outcome"] == "failed")
    certificates = Counter(c["certificate"] for c in cases if c["outcome"] == "infeasible")
    conv = [c for c in cases if c["outcome"] == "converged"]
    replay_bad = [c["index"] for c in conv if not (
        c.get("replay_completed") and c.get("replay_max_abs_dx") is not None
        and c["replay_max_abs_dx"] <= REPLAY_TOL
        and math.isclose(c["replay_cost_N2s"], c["cost_N2s"], rel_tol=1e-9))]
    return {"groups": {k: _group(v) for k, v in groups.items()},
            "failures": dict(failures.most_common()),
            "infeasible_certificates": dict(certificates.most_common()),
            "replay_mismatch": replay_bad,
            "propellant": {k: _propellant_group(v) for k, v in groups.items()}}


def _budget_text(budget: Sequence[float] | None) -> str:
    return "none" if budget is None else f"max({budget[0]:g} s, {budget[1]:g} s x revolutions) of CPU time"


def _fmt(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    """The summary as markdown (what ``results.md`` holds)."""
    done = "" if meta["finished"] == meta["n"] else f" ({meta['finished']} finished of the first {meta['n']})"
    workers = "" if meta["workers"] is None else f", {meta['workers']} worker(s)"
    drawn = ("the long raises (2-20 days at 300 km a day)" if meta.get("family") == LONG_RAISE else
             f"revolutions {meta['revolutions'][0]:g}-{meta['revolutions'][1]:g} (1/R uniform)")
    if meta.get("propellant"):
        drawn += ", with the bounded cases' minimum-propellant solves"
    lines = [f"DDP suite: {meta['finished']} cases{done}, seed {meta['seed']}, {drawn}, per-case budget "
             f"{_budget_text(meta['budget'])}{workers}; solver {meta.get('solver', SOLVER)} "
             f"({meta.get('solver_source', '?')}); {meta['machine']}; {meta['date_utc']} UTC.",
             "",
             "| group | cases | converged | infeasible | failed | ended at iteration 0 | iterations p50 / p90 / max "
             "| wall time p50 / p90 / p99 / max [s] | CPU time p50 / p90 / max [s] "
             "| converged: wall time p50 / p90 / max [s] |",
             "|---|---:|---:|---:|---:|---:|---|---|---|---|"]
    for name, g in summary["groups"].items():
        if not g["n"]:
            continue
        it, w, wc, cpu = g["iterations"], g["wall_s"], g["wall_s_converged"], g["cpu_s"]
        pct = 100.0 * g["converged"] / g["n"]
        lines.append(
            f"| {name} | {g['n']} | {g['converged']} ({pct:.1f} %) | {g['infeasible']} | {g['failed']} "
            f"| {g['iteration_0']} | {_fmt(it['p50'], 0)} / {_fmt(it['p90'], 0)} / {_fmt(it['p100'], 0)} "
            f"| {_fmt(w['p50'])} / {_fmt(w['p90'])} / {_fmt(w['p99'])} / {_fmt(w['p100'])} "
            f"| {_fmt(cpu['p50'])} / {_fmt(cpu['p90'])} / {_fmt(cpu['p100'])} "
            f"| {_fmt(wc['p50'])} / {_fmt(wc['p90'])} / {_fmt(wc['p100'])} |")
    lines += ["", "| failure | cases |", "|---|---:|"]
    lines += [f"| {k} | {v} |" for k, v in summary["failures"].items()] or ["| (none) | 0 |"]
    lines += ["", "| infeasible: certificate | cases |", "|---|---:|"]
    lines += ([f"| {k} | {v} |" for k, v in summary.get("infeasible_certificates", {}).items()]
              or ["| (none) | 0 |"])
    lines += _propellant_markdown(summary.get("propellant", {}))
    bad = summary["replay_mismatch"]
    lines += ["", f"Replay through `orbit_env.propagate`: "
              f"{'every converged control reproduces its cost and states' if not bad else f'mismatch in cases {bad}'}."]
    return "\n".join(lines) + "\n"


def _propellant_markdown(groups: dict[str, Any]) -> list[str]:
    """The minimum-propellant table (no lines when no case was solved for it)."""
    if not groups.get("all", {}).get("n"):
        return []
    lines = ["", "Minimum propellant (bounded cases whose energy optimum converged; saving: of the energy "
             "optimum's propellant):", "",
             "| group | solved | converged | infeasible | failed | saving min / p50 / max [%] "
             "| burn arcs min / p50 / max | CPU time p50 / p90 / max [s] |",
             "|---|---:|---:|---:|---:|---|---|---|"]
    for name, g in groups.items():
        if not g["n"]:
            continue
        sv, arcs, cpu = g["saving_percent"], g["burn_arcs"], g["cpu_s"]
        lines.append(f"| {name} | {g['n']} | {g['converged']} | {g['infeasible']} | {g['failed']} "
                     f"| {_fmt(sv['p0'], 2)} / {_fmt(sv['p50'], 2)} / {_fmt(sv['p100'], 2)} "
                     f"| {_fmt(arcs['p0'], 0)} / {_fmt(arcs['p50'], 0)} / {_fmt(arcs['p100'], 0)} "
                     f"| {_fmt(cpu['p50'])} / {_fmt(cpu['p90'])} / {_fmt(cpu['p100'])} |")
    return lines


def read_params(out: pathlib.Path) -> dict[str, Any]:
    """The suite parameters that ``out/suite.json`` holds.

    Raises:
        ValueError: the file is missing, not a file, not UTF-8 JSON, or not a JSON object
            with the suite's ``seed`` and ``revolutions`` (the file named).
    """
    meta = out / SUITE_FILE
    try:
        params = json.loads(meta.read_text())
    except (OSError, ValueError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ValueError(f"{meta} (the suite's parameters) is unreadable: {why}") from None
    if not (isinstance(params, dict) and isinstance(params.get("seed"), int)
            and isinstance(params.get("revolutions"), list)):
        raise ValueError(f"{meta} (the suite's parameters) is unreadable: not a JSON object with the "
                         "suite's seed and revolutions")
    return params


def _folder_cases(out: pathlib.Path) -> dict[int, dict[str, Any]]:
    if not (out / SUITE_FILE).exists():
        raise ValueError(f"{out} holds no readable suite (no {SUITE_FILE})")
    return _read_cases(out / CASES_FILE, read_params(out))


def compare(out_a: str | os.PathLike, out_b: str | os.PathLike) -> str:
    """Markdown comparison of two folders of the same suite (e.g. two solvers) on the cases
    finished in both: the outcome in one against the outcome in the other, and percentiles.

    Raises:
        ValueError: a folder holds no suite, the two hold different cases, or they share no
            finished case.
    """
    a, b = _folder_cases(pathlib.Path(out_a)), _folder_cases(pathlib.Path(out_b))
    common = sorted(set(a) & set(b))
    if not common:
        raise ValueError(f"{out_a} and {out_b} share no finished case")
    if any(a[j]["scenario"] != b[j]["scenario"] for j in common):
        raise ValueError(f"{out_a} and {out_b} hold different cases (another seed or revolution range)")
    lines = [f"Same {len(common)} cases (finished in both): rows {out_a}, columns {out_b}.", "",
             "| | " + " | ".join(OUTCOMES) + " | total |", "|---|" + "---:|" * (len(OUTCOMES) + 1)]
    for oa in OUTCOMES:
        row = [sum(a[j]["outcome"] == oa and b[j]["outcome"] == ob for j in common) for ob in OUTCOMES]
        lines.append(f"| {oa} | " + " | ".join(map(str, row)) + f" | {sum(row)} |")
    col = [sum(b[j]["outcome"] == ob for j in common) for ob in OUTCOMES]
    lines.append("| total | " + " | ".join(map(str, col)) + f" | {len(common)} |")
    lines += ["", "| folder | iteration 0 | iterations p50 / p90 / max | CPU time p50 / p90 / max [s] |",
              "|---|---:|---|---|"]
    for name, recs in ((out_a, a), (out_b, b)):
        g = _group([recs[j] for j in common])
        it, cpu = g["iterations"], g["cpu_s"]
        lines.append(f"| {name} | {g['iteration_0']} | {_fmt(it['p50'], 0)} / {_fmt(it['p90'], 0)} / "
                     f"{_fmt(it['p100'], 0)} | {_fmt(cpu['p50'])} / {_fmt(cpu['p90'])} / {_fmt(cpu['p100'])} |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ the CLI
def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--n", type=int, default=1000, help="number of cases, >= 1 (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="suite seed, >= 0 (default 0)")
    p.add_argument("--out", default="outputs/ddp-suite", help="suite folder (default outputs/ddp-suite)")
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes, >= 1 (default 1; each uses one numba thread)")
    p.add_argument("--min-revolutions", type=float, default=REVOLUTIONS[0],
                   help=f"smallest revolution count (default {REVOLUTIONS[0]:g})")
    p.add_argument("--max-revolutions", type=float, default=REVOLUTIONS[1],
                   help=f"largest revolution count (default {REVOLUTIONS[1]:g})")
    p.add_argument("--min-budget-s", type=float, default=BUDGET[0],
                   help=f"CPU-time budget of a case: at least this [s] (default {BUDGET[0]:g})")
    p.add_argument("--budget-per-rev-s", type=float, default=BUDGET[1],
                   help=f"CPU-time budget of a case: this [s] per revolution, if more (default {BUDGET[1]:g})")
    p.add_argument("--no-budget", action="store_true", help="no time budget: every solve runs to its end")
    p.add_argument("--family", default=RANDOM, choices=FAMILIES,
                   help=f"the cases: {RANDOM} (the module's distribution, default) or {LONG_RAISE} (raises of "
                   "2-20 days at 300 km a day; the revolution range is not used)")
    p.add_argument("--propellant", action="store_true",
                   help="also solve each bounded case's minimum-propellant transfer (cost='propellant')")
    p.add_argument("--solver", default=SOLVER,
                   help=f"solve function as module:function, called like ddp_baseline.solve (default {SOLVER})")
    p.add_argument("--quiet", action="store_true", help="no line per case")
    p.add_argument("--compare", metavar="FOLDER", default=None,
                   help="solve nothing: compare --out with another folder of the same suite, case by case")
    p.add_argument("--report", action="store_true",
                   help="solve nothing: write results.json/.md of the cases of --out finished so far "
                   "(safe while a run is going)")
    p.set_defaults(handler=run_cli, interrupted=_interrupted)
    return p


def register(subparsers) -> argparse.ArgumentParser:
    """Adds the ``ddp-suite`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "ddp-suite", help="seeded DDP benchmark over a wide random set of transfers (resumable)",
        description="Solves a seeded random set of transfers by DDP and records converged / "
        "infeasible / failed counts and iteration and time percentiles. Finished cases are kept; "
        "running the command again resumes.")
    return add_arguments(p)


def _interrupted(args: argparse.Namespace) -> str:
    return f"the finished cases are kept in {args.out}/{CASES_FILE}; run the same command again to resume"


def _print_case(rec: dict[str, Any], done: int, n: int) -> None:
    its = "-" if rec["iterations"] is None else rec["iterations"]
    print(f"[{done:5d}/{n}] case {rec['index']:5d}  {rec['revolutions']:6.1f} rev  {rec['n_stages']:6d} stages  "
          f"{'bounded  ' if rec['bounded'] else 'unbounded'}  {rec['outcome']:>10}  it {its!s:>4}  "
          f"{rec['wall_s']:7.2f} s  {rec['status'][:80]}" + _propellant_text(rec), flush=True)


def _propellant_text(rec: dict[str, Any]) -> str:
    if rec.get("propellant_outcome") is None:
        return ""
    saving = rec.get("propellant_saving")
    saved = "" if saving is None else f", {100.0 * saving:.2f} % saved"
    return (f"  | propellant: {rec['propellant_outcome']}{saved}, {rec['propellant_cpu_s']:.1f} s"
            + ("" if rec["propellant_outcome"] == "converged" else f" ({str(rec['propellant_status'])[:60]})"))


def run_cli(args: argparse.Namespace) -> int:
    """Handler of ``ddp-suite``: 0 when every case converged or was certified infeasible, else 1."""
    out = pathlib.Path(args.out)
    if args.compare:
        print(compare(out, args.compare))
        return 0
    if args.report:
        summary = report(out)
        print((out / TABLE_FILE).read_text())
        return 0 if summary["groups"]["all"]["failed"] == 0 else 1
    check_folder(out, "--out")  # named as the user gave it, before the cases are drawn
    summary = run_suite(args.n, args.seed, args.out, workers=args.workers,
                        revolutions=(args.min_revolutions, args.max_revolutions),
                        budget=None if args.no_budget else (args.min_budget_s, args.budget_per_rev_s),
                        progress=None if args.quiet else _print_case, solver=args.solver,
                        family=args.family, propellant=args.propellant)
    print((out / TABLE_FILE).read_text())
    print(f"wrote {out / RESULTS_FILE} and {out / TABLE_FILE}")
    return 0 if summary["groups"]["all"]["failed"] == 0 else 1


def main(argv: Sequence[str] | None = None) -> int:
    from training.jobs.interrupt import Terminated, exit_status, sigterm_raises

    parser = add_arguments(argparse.ArgumentParser(prog="ddp_suite", description=__doc__.split("\n\n")[0]))
    args = parser.parse_args(argv)
    try:
        with sigterm_raises():
            return run_cli(args)
    except ValueError as exc:
        print(f"ddp_suite: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated) as exc:
        print(f"ddp_suite: interrupted; {_interrupted(args)}", file=sys.stderr)
        return exit_status(exc)


if __name__ == "__main__":
    sys.exit(main())
