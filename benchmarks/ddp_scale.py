"""DDP on many-revolution LEO raises: time, iterations and memory against the revolution count.

Usage::

    python benchmarks/ddp_scale.py                      # 100, 300 and 1000 revolutions
    python benchmarks/ddp_scale.py --revs 300 --stages-per-rev 40 --first-guess nominal
    python benchmarks/ddp_scale.py --hessian-step-rad 0   # the exact stage-map Hessians
    python benchmarks/ddp_scale.py --revs 1000 --stages-per-rev 25 --substeps 8   # another discretisation
    PYTHONPATH=/path/to/other/checkout python benchmarks/ddp_scale.py   # another checkout's solver

Each transfer raises a 500 km, e = 0.01, i = 51.6 deg orbit by ``--raise-km`` (default
1000 km) with J2, the time of flight being ``revs`` periods of the mean orbit and the stages
``--stages-per-rev`` per revolution (default 50). The target node is aimed where the
tangential first guess (:mod:`ddp_baseline.first_guess`) drifts under J2; the target
argument of pericentre and true anomaly are 0. The scenario's nominal thrust is the paper's
0.6 N (a poor guess here; ``--first-guess auto`` replaces it). Prints a markdown table:
status, iterations, cost, wall and CPU time of the whole solve (numba warmed up first), the
time per iteration and per stage-iteration, and the peak resident memory of the process.
``--hessian-step-rad`` sets :attr:`ddp_baseline.DDPOptions.hessian_step_rad` (default: the
solver's own; a solver without the option runs with its exact Hessians).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import resource
import time

import numpy as np

import ddp_baseline
from ddp_baseline.first_guess import tangential_thrust_N
from orbit_env import KeplerianElements, Scenario, propagate
from orbit_env.constants import MU_KM3_S2, R_EARTH_KM


def leo_raise(revs: float, stages_per_rev: int = 50, raise_km: float = 1000.0) -> Scenario:
    """The many-revolution raise of the module doc."""
    a0, af = R_EARTH_KM + 500.0, R_EARTH_KM + 500.0 + raise_km
    mean = 0.5 * (a0 + af)
    tof = revs * 2.0 * math.pi * math.sqrt(mean ** 3 / MU_KM3_S2)

    def orbit(a_km: float, raan_deg: float = 0.0) -> KeplerianElements:
        return KeplerianElements(a_km=a_km, e=0.01, i_deg=51.6, raan_deg=raan_deg, argp_deg=0.0, nu_deg=0.0)

    s = Scenario.paper(tof_s=tof, n_stages=int(round(stages_per_rev * revs)), initial=orbit(a0), target=orbit(af))
    raan = float(propagate(s, tangential_thrust_N(s)).kepler[-1, 3])
    return s.replace(target=orbit(af, raan))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--revs", type=float, nargs="+", default=[100, 300, 1000])
    ap.add_argument("--stages-per-rev", type=int, default=50)
    ap.add_argument("--raise-km", type=float, default=1000.0)
    ap.add_argument("--first-guess", default="auto", choices=ddp_baseline.api.FIRST_GUESSES)
    ap.add_argument("--hessian-step-rad", type=float, default=None,
                    help="DDPOptions.hessian_step_rad (default: the solver's)")
    ap.add_argument("--substeps", type=int, default=None,
                    help="Scenario.n_substeps, RK4 steps a stage (default: the scenario's, 4)")
    args = ap.parse_args()
    options = {} if args.hessian_step_rad is None else {"hessian_step_rad": args.hessian_step_rad}
    hessian = getattr(ddp_baseline.DDPOptions(**options), "hessian_step_rad", "exact (no option)")
    ddp_baseline.solve(Scenario.paper(n_stages=60), max_iterations=2)  # numba warm-up
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; solver "
          f"{os.path.dirname(ddp_baseline.__file__)}, hessian_step_rad {hessian}, RK4 steps a stage "
          f"{Scenario.paper().n_substeps if args.substeps is None else args.substeps}")
    print("| revs | stages | first guess | status | iterations | cost [N^2 s] | max abs(u) [N] "
          "| wall [s] | CPU [s] | wall / iteration [s] | wall / (stage iteration) [us] | peak RSS [MB] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for revs in args.revs:
        s = leo_raise(revs, args.stages_per_rev, args.raise_km)
        if args.substeps is not None:  # the target stays aimed with the scenario's own steps
            s = s.replace(n_substeps=args.substeps)
        c0, t0 = time.process_time(), time.perf_counter()
        res = ddp_baseline.solve(s, "mee", first_guess=args.first_guess, **options)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        peak = float(np.max(np.linalg.norm(res.thrust_N, axis=1)))
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        per_it = wall / max(res.iterations, 1)
        print(f"| {revs:g} | {s.n_stages} | {args.first_guess} | {res.outcome} | {res.iterations} | "
              f"{res.cost_N2s:.7f} | {peak:.3f} | {wall:.1f} | {cpu:.1f} | {per_it:.2f} | "
              f"{1e6 * per_it / s.n_stages:.0f} | {rss:.0f} |", flush=True)


if __name__ == "__main__":
    main()
