"""The ``orbit-raising`` command line."""

from __future__ import annotations

import argparse
import importlib.util
import json
import pathlib
import sys
from typing import Sequence

import numpy as np

from .envs.episode import ELEMENT_NAMES
from .interrupt import Terminated, exit_status, sigterm_raises
from .propagate import propagate, terminal_error
from .scenario import Scenario


def _simulate(args: argparse.Namespace) -> int:
    scenario = Scenario.paper()
    if args.n_stages is not None:
        scenario = scenario.replace(n_stages=args.n_stages)
    trajectory = propagate(scenario, elements=args.elements)
    final = trajectory.kepler[-1]
    target = scenario.target.as_array()
    err = terminal_error(final, target)
    print("Paper case (Nugnes & Colombo, Tables 1-2), nominal control "
          f"{list(scenario.nominal_thrust_N)} N (TNH), {scenario.n_stages} stages, "
          f"elements={args.elements}")
    print(f"{'element':>10} {'initial':>12} {'final':>12} {'target':>12} {'error':>12}")
    for name, a, b, c, d in zip(ELEMENT_NAMES, scenario.initial.as_array(), final, target, err):
        print(f"{name:>10} {a:12.6f} {b:12.6f} {c:12.6f} {d:12.6f}")
    if not trajectory.completed:
        print(f"stopped after {trajectory.end_stage} stages: {trajectory.end_reason}")
    print(f"final mass: {trajectory.mass_kg[-1]:.6f} kg (from {scenario.m0_kg:g} kg)")
    print(f"cost: {trajectory.cost_N2s:.6f} N^2 s (sum |u|^2 dt, paper eq. 1)")
    if args.json:
        summary = {
            "scenario": scenario.to_dict(),
            "elements": args.elements,
            "final_kepler": dict(zip(ELEMENT_NAMES, final.tolist())),
            "terminal_error": dict(zip(ELEMENT_NAMES, err.tolist())),
            "final_mass_kg": float(trajectory.mass_kg[-1]),
            "cost_N2s": trajectory.cost_N2s,
            "end_reason": trajectory.end_reason,
            "end_stage": trajectory.end_stage,
        }
        with open(args.json, "w") as fh:
            json.dump(summary, fh, indent=2)
        print(f"summary written to {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="orbit-raising",
        description="Low-thrust orbit raising: dynamics, Gymnasium environment and DDP optimiser.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="propagate the paper case under its nominal control")
    sim.add_argument("--elements", choices=("mee", "kepler"), default="mee",
                     help="state representation integrated (default: mee)")
    sim.add_argument("--n-stages", type=int, default=None, help="override the number of stages (default 600)")
    sim.add_argument("--json", metavar="FILE", help="also write the summary as JSON")
    sim.set_defaults(handler=_simulate)
    # Subcommands of the other packages register themselves when they are installed.
    for module in ("ddp_baseline.cli", "training.cli"):
        if importlib.util.find_spec(module.split(".")[0]) and importlib.util.find_spec(module):
            importlib.import_module(module).register(sub)
    _register_benchmarks(sub)
    return parser


def _register_benchmarks(sub) -> None:
    """``ddp-suite`` (``benchmarks/ddp_suite.py``), in a source checkout: ``benchmarks/`` is
    not part of the installed packages. Its root goes on ``sys.path`` (which spawned worker
    processes inherit) so the suite imports as ``benchmarks.ddp_suite`` everywhere."""
    root = pathlib.Path(__file__).resolve().parents[1]
    if not (root / "benchmarks" / "ddp_suite.py").is_file() or not importlib.util.find_spec("ddp_baseline"):
        return
    if str(root) not in sys.path:
        sys.path.append(str(root))
    importlib.import_module("benchmarks.ddp_suite").register(sub)


def main(argv: Sequence[str] | None = None) -> int:
    """Runs one subcommand; returns its exit status (2: bad input; 130 after ``Ctrl-C``,
    143 after ``SIGTERM``, with one line saying what was kept and how to resume)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with sigterm_raises():
            return int(args.handler(args) or 0)
    except ValueError as exc:  # bad user input: say what and exit non-zero, no traceback
        print(f"orbit-raising {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated) as exc:
        how = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted (Ctrl-C)"
        hint = getattr(args, "interrupted", None)
        kept = hint(args) if hint is not None else "nothing was kept; run the command again"
        print(f"orbit-raising {args.command}: {how}; {kept}", file=sys.stderr)
        return exit_status(exc)


if __name__ == "__main__":  # pragma: no cover
    np.set_printoptions(precision=6)
    sys.exit(main())
