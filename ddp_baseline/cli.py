"""The ``orbit-raising paper`` subcommand: solve the paper case by DDP and draw Figs. 4-7.

The application's command line calls :func:`register` with its subparsers; the handler
receives the parsed :class:`argparse.Namespace` and returns an exit code.

Timing: the first solve in a process compiles the numba kernels (about a minute on a fresh
install) or loads them from numba's disk cache (seconds). The command therefore solves the
problem twice (:func:`timed_solve`): a warm-up solve, then the identical solve it reports.
``solve_s`` is the second solve's wall time; ``compile_s`` is what the first took more (the
one-off compilation or cache loading). Both are in the printed summary and ``summary.json``.
With ``--cost propellant`` the warm-up is the energy optimum (the continuation's start, which
compiles every kernel the propellant solve runs): it is drawn against the propellant optimum.
With ``--cost time`` the warm-up is the fixed-time solve at the paper's 24 h, then
:func:`ddp_baseline.minimum_time` searches the shortest time of flight (``solve_s`` is the
whole search; ``compile_s`` what the warm-up took more than the search's identical first
solve).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from typing import Any, Callable

from orbit_env.scenario import Scenario

from .api import TERMINAL_ERROR_NAMES, DDPResult, minimum_time, solve
from .solver import IterationRecord


def timed_solve(scenario: Scenario, callback: Callable[[IterationRecord], None] | None = None,
                **kwargs: Any) -> tuple[DDPResult, float]:
    """Solves ``scenario`` twice: a warm-up, then the reported solve.

    Args:
        scenario, callback, kwargs: As for :func:`ddp_baseline.solve`; ``callback`` is
            called by the reported solve only.

    Returns:
        ``(result, compile_s)``: the second solve's result (its ``wall_s`` is the solve
        time without compilation) and the one-off overhead [s] of the first solve, i.e.
        its wall time minus the second's (numba compilation or cache loading; 0 if the
        kernels were already warm and the difference is timing noise).
    """
    result, compile_s, _ = timed_solve_with_warm_up(scenario, callback, **kwargs)
    return result, compile_s


def timed_solve_with_warm_up(scenario: Scenario, callback: Callable[[IterationRecord], None] | None = None,
                             **kwargs: Any) -> tuple[DDPResult, float, DDPResult]:
    """:func:`timed_solve`, also returning the warm-up solve's result. For ``cost="propellant"``
    the warm-up solves the energy optimum; the one-off overhead is then its wall time minus
    the reported solve's time to its first propellant iteration (its own energy optimum)."""
    propellant = kwargs.get("cost", "energy") == "propellant"
    warm_up = solve(scenario, **({**kwargs, "cost": "energy"} if propellant else kwargs))
    result = solve(scenario, callback=callback, **kwargs)
    if propellant:
        starts = [r.wall_s for r in result.history if r.phase.startswith("propellant")]
        repeated = min(starts) if starts else result.wall_s
    else:
        repeated = result.wall_s
    return result, max(warm_up.wall_s - repeated, 0.0), warm_up


def register(subparsers) -> argparse.ArgumentParser:
    """Adds the ``paper`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "paper",
        help="solve the paper case (Nugnes & Colombo) by DDP and write Figs. 4-7",
        description="Solves Scenario.paper() by DDP (slow-element stage, then rendezvous by "
        "continuation) and writes the figures, the result file and a summary.",
    )
    p.add_argument("--out", default="outputs/paper", help="output folder (default outputs/paper)")
    p.add_argument("--elements", choices=("mee", "kepler"), default="mee",
                   help="state representation of the solver (default mee)")
    p.add_argument("--variant", choices=("local", "global"), default="local",
                   help="DDP variant (default local)")
    p.add_argument("--no-rendezvous", action="store_true",
                   help="stop after the slow-element stage (true anomaly free)")
    p.add_argument("--gauss-newton", action="store_true",
                   help="drop the second-order dynamics terms (iLQR-like)")
    p.add_argument("--cost", choices=("energy", "propellant", "time"), default="energy",
                   help="minimise the paper's energy sum|u|^2 dt (default); the propellant, by a "
                   "smoothing continuation from the energy optimum (also draws the two thrust profiles); "
                   "or the time of flight within the 1.5 N bound (a bracketing search of fixed-time "
                   "solves, the shorter end certified infeasible; the energy optimum at that time)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no per-iteration progress")
    p.set_defaults(handler=run_paper)
    return p


def _progress(rec: IterationRecord) -> None:
    unit = "N s  " if rec.phase.startswith("propellant") else "N^2 s"
    print(f"  [{rec.phase:>16}] it {rec.iteration:3d}  cost {rec.cost_N2s:14.6f} {unit}  "
          f"|psi| {rec.violation:9.2e}  step {rec.step:6.4f}  mu {rec.mu:7.1e}  "
          f"active {rec.n_active:4d}  {rec.wall_s:6.2f} s", flush=True)


def format_summary(result: DDPResult, compile_s: float | None = None) -> str:
    """A human-readable summary of a result (and of the compilation time, if given [s])."""
    s = result.summary()
    lines = [
        "DDP solution of the paper case (Nugnes & Colombo, Tables 1-2)"
        + ("" if result.cost == "energy" else ", minimum propellant")
        + ("" if result.time_search is None else ", minimum time"),
        f"  elements            : {s['elements']}   variant: {result.options.variant}",
        f"  rendezvous          : {s['rendezvous']}   revolutions k: {s['revolutions']}",
        f"  status              : {s['status']}",
        f"  iterations          : {s['iterations']}",
        f"  solve time          : {s['wall_s']:.2f} s",
        *([] if compile_s is None else
          [f"  one-off compilation : {compile_s:.2f} s (numba compiling, or loading its disk cache, "
           "in the first solve; not in the solve time)"]),
        *([] if result.time_search is None else _time_lines(result)),
        f"  minimised           : {s['cost'] if result.time_search is None else 'time, then energy at that time'}",
        f"  cost sum|u|^2 dt    : {s['cost_N2s']:.6f} N^2 s",
        f"  final mass          : {s['final_mass_kg']:.6f} kg",
        f"  propellant          : {s['propellant_kg']:.6f} kg",
        *([] if result.cost == "energy" or result.energy_propellant_kg is None else
          [f"  energy optimum's    : {result.energy_propellant_kg:.6f} kg (the propellant optimum saves "
           f"{100 * (1 - result.propellant_kg / result.energy_propellant_kg):.2f} %)",
           f"  thrust arcs         : {s['burn_arcs']} burns, {s['coast_arcs']} coasts",
           *([] if result.propellant_bound_kg is None else
             [f"  smoothing's bound   : {result.propellant_bound_kg:.2e} kg over the non-smooth optimum"])]),
        f"  max |thrust|        : {s['max_thrust_N']:.6f} N",
        f"  max |psi| (adim.)   : {s['constraint_violation']:.3e}",
        "  terminal errors (final - target):",
    ]
    for name in TERMINAL_ERROR_NAMES:
        lines.append(f"    {name:>9}: {s['terminal_error'][name]: .3e}")
    return "\n".join(lines)


def _time_lines(result: DDPResult) -> list[str]:
    search = result.time_search
    certified = (f"certified infeasible ({search.certificate.kind.value})" if search.certified
                 else "not certified: the solve there failed without a certificate")
    return [f"  minimum time        : {search.feasible_tof_s:.1f} s ({search.feasible_tof_s / 3600:.4f} h, "
            f"{len(search.solves)} fixed-time solves)",
            f"  shorter time        : {search.infeasible_tof_s:.1f} s, {certified}; the minimum lies within "
            f"{search.gap_s:.1f} s ({100 * search.rel_gap:.3f} %) below"]


def timed_minimum_time(scenario: Scenario, progress: Callable[[float, DDPResult], None] | None = None,
                       **kwargs: Any) -> tuple[DDPResult, float]:
    """A warm-up fixed-time solve of ``scenario``, then :func:`ddp_baseline.minimum_time` from
    its ``tof_s``: ``(result, compile_s)`` as :func:`timed_solve`, ``compile_s`` against the
    search's first (identical) solve."""
    warm_up = solve(scenario, **kwargs)
    first: list[float] = []

    def record(tof_s: float, result: DDPResult) -> None:
        first.append(result.wall_s)
        if progress is not None:
            progress(tof_s, result)

    result = minimum_time(scenario, progress=record, **kwargs)
    return result, max(warm_up.wall_s - first[0], 0.0)


def _time_progress(tof_s: float, result: DDPResult) -> None:
    kind = "" if result.certificate is None else f" ({result.certificate.kind.value} certificate)"
    print(f"  tof {tof_s:10.1f} s ({tof_s / 3600:7.4f} h): {result.outcome.value}{kind}, "
          f"{result.iterations} iterations, {result.wall_s:6.2f} s", flush=True)


def run_paper(args: argparse.Namespace) -> int:
    """Handler of ``orbit-raising paper``."""
    out = pathlib.Path(getattr(args, "out", "outputs/paper"))
    out.mkdir(parents=True, exist_ok=True)
    scenario = Scenario.paper()
    print(f"Solving Scenario.paper() by DDP ({scenario.n_stages} stages, "
          f"elements={args.elements}, variant={getattr(args, 'variant', 'local')})", flush=True)
    print("Warm-up solve (compiles the numba kernels on first use; timed separately)", flush=True)
    cost = getattr(args, "cost", "energy")
    quiet = getattr(args, "quiet", False)
    options = dict(elements=args.elements, rendezvous=not getattr(args, "no_rendezvous", False),
                   variant=getattr(args, "variant", "local"), second_order=not getattr(args, "gauss_newton", False))
    warm_up = None
    if cost == "time":
        print("Minimum time: fixed-time solves from 24 h, bracketing then bisecting", flush=True)
        result, compile_s = timed_minimum_time(scenario, progress=None if quiet else _time_progress, **options)
    else:
        result, compile_s, warm_up = timed_solve_with_warm_up(
            scenario, callback=None if quiet else _progress, cost=cost, **options)
    text = format_summary(result, compile_s)
    print(text)
    result_path = result.save(out / "result.npz")
    (out / "summary.txt").write_text(text + "\n")
    summary = {**result.summary(), "solve_s": result.wall_s, "compile_s": compile_s}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    written = [result_path, out / "summary.txt", out / "summary.json"]
    if not getattr(args, "no_plots", False):
        from .plots import paper_figures

        written += paper_figures(result, out)
        if cost == "propellant" and warm_up.converged:
            from .plots import figure_propellant

            written.append(figure_propellant(warm_up, result, out / "propellant_vs_energy.png"))
    print("wrote:\n" + "\n".join(f"  {p}" for p in written))
    return 0 if result.converged else 1


def main(argv=None) -> int:  # pragma: no cover - this package's subcommand on its own
    parser = argparse.ArgumentParser(prog="ddp_baseline")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
