"""The ``orbit-raising simulate`` subcommand: the paper case under its nominal control."""

from __future__ import annotations

import argparse
import json

from .envs.episode import ELEMENT_NAMES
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


def register(subparsers) -> argparse.ArgumentParser:
    """Adds the ``simulate`` subcommand to an argparse ``subparsers`` object (the application's
    command line calls it; the handler returns an exit code)."""
    sim = subparsers.add_parser("simulate", help="propagate the paper case under its nominal control")
    sim.add_argument("--elements", choices=("mee", "kepler"), default="mee",
                     help="state representation integrated (default: mee)")
    sim.add_argument("--n-stages", type=int, default=None, help="override the number of stages (default 600)")
    sim.add_argument("--json", metavar="FILE", help="also write the summary as JSON")
    sim.set_defaults(handler=_simulate)
    return sim
