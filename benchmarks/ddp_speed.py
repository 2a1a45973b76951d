"""DDP speed benchmark: the paper case and the scaling of one iteration with n_stages.

Usage::

    python benchmarks/ddp_speed.py             # paper case + scaling, markdown tables
    python benchmarks/ddp_speed.py --direct    # also CasADi + IPOPT on the same problem
                                               # (pip install orbit-raising[benchmark])
    python benchmarks/ddp_speed.py --stages 300 600 1200

Timings are after a warm-up solve (numba compilation excluded), best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

import ddp_baseline
from ddp_baseline.model import Problem
from ddp_baseline.orbit_model import OrbitModel
from ddp_baseline.sweeps import backward_sweep
from orbit_env import Scenario, propagate
from orbit_env.propagate import initial_state, target_state


def _best(fn, repeat):
    best, out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def paper_table(repeat: int, variants=("local", "global")) -> tuple[str, dict]:
    sc = Scenario.paper()
    rows = ["| elements | variant | problem | converged | iterations | cost [N^2 s] | final mass [kg] "
            "| max abs(psi) | replay abs dx | wall [s] |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    results = {}
    for el in ("mee", "kepler"):
        for variant in variants:
            for rdv in (False, True):
                wall, res = _best(lambda: ddp_baseline.solve(sc, el, rendezvous=rdv, variant=variant),
                                  repeat)
                replay = propagate(res.frame_scenario, res.thrust_N, elements=el)
                dx = float(np.max(np.abs(replay.states - res.states)))
                results[(el, variant, rdv)] = res
                rows.append(
                    f"| {el} | {variant} | {'rendezvous' if rdv else 'slow (5 el.)'} | "
                    f"{res.converged} | {res.iterations} | {res.cost_N2s:.6f} | "
                    f"{res.final_mass_kg:.6f} | {res.constraint_violation:.1e} | {dx:.1e} | "
                    f"{wall:.3f} |")
    return "\n".join(rows), results


def direct_table(results: dict) -> str:
    from ddp_baseline.direct import solve_direct

    sc = Scenario.paper()
    rows = ["| elements | problem | IPOPT status | IPOPT iter. | IPOPT cost [N^2 s] | DDP cost [N^2 s] "
            "| rel. diff | IPOPT wall [s] | DDP wall [s] | speed-up |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for el in ("mee",):
        for rdv in (False, True):
            res = results[(el, "local", rdv)]
            x0 = initial_state(sc, el)
            target = np.append(res.target_state, 0.0)
            idx = (0, 1, 2, 3, 4, 5) if rdv else (0, 1, 2, 3, 4)
            pb = Problem.from_scenario(sc, el, idx, target, x0)
            u0 = np.tile(np.asarray(sc.nominal_thrust_N) / pb.stage_map.reference.force_N,
                         (sc.n_stages, 1))
            d = solve_direct(pb, u0)
            cost = d.cost * pb.cost_scale_N2s
            rows.append(
                f"| {el} | {'rendezvous' if rdv else 'slow (5 el.)'} | {d.status} | {d.iterations} | "
                f"{cost:.6f} | {res.cost_N2s:.6f} | {abs(cost - res.cost_N2s) / res.cost_N2s:.1e} | "
                f"{d.wall_s:.2f} | {res.wall_s:.3f} | {d.wall_s / res.wall_s:.0f}x |")
    return "\n".join(rows)


def scaling_table(stages, repeat: int) -> str:
    rows = ["| n_stages | derivatives [ms] | backward sweep [ms] | forward pass [ms] | one iteration [ms] "
            "| per stage [us] | first-order derivatives [ms] |", "|---|---|---|---|---|---|---|"]
    for n in stages:
        sc = Scenario.paper(n_stages=int(n))
        el = "mee"
        x0 = initial_state(sc, el)
        pb = Problem.from_scenario(sc, el, (0, 1, 2, 3, 4), np.append(target_state(sc, el), 0.0), x0)
        model = OrbitModel(pb)
        u = np.tile(np.asarray(sc.nominal_thrust_N) / pb.stage_map.reference.force_N, (n, 1))
        xs = model.rollout(u)
        nc = 5
        alpha = np.zeros((n, 3))
        beta = np.zeros((n, 3, 7))
        gamma = np.zeros((n, 3, nc))
        value0 = np.empty(2 + nc + nc * nc)
        vxb_stage, vbb_stage = np.zeros((n, 7, nc)), np.zeros((n, nc, nc))
        psi = pb.constraint(xs[-1])
        jac = pb.constraint_jacobian()
        b = np.ones(nc)
        t_d, (fz, fzz) = _best(lambda: model.derivatives(xs, u, True), repeat)
        t_d1, _ = _best(lambda: model.derivatives(xs, u, False), repeat)  # a Gauss-Newton iteration's
        t_b, _ = _best(lambda: backward_sweep(
            fz, fzz, True, u, pb.weight, pb.smoothing, pb.u_max, np.zeros(n, bool), np.zeros(nc), jac.T @ b, np.zeros((7, 7)),
            np.ascontiguousarray(jac.T), psi, 0.0, 0.0,
            alpha, beta, gamma, value0, vxb_stage, vbb_stage, *model.global_args(False, xs)), repeat)
        t_f, _ = _best(lambda: model.forward(xs, u, alpha, beta, gamma, np.zeros(nc), 1.0), repeat)
        total = t_d + t_b + t_f
        rows.append(f"| {n} | {1e3 * t_d:.1f} | {1e3 * t_b:.1f} | {1e3 * t_f:.1f} | {1e3 * total:.1f} "
                    f"| {1e6 * total / n:.1f} | {1e3 * t_d1:.1f} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--direct", action="store_true", help="also run CasADi + IPOPT")
    parser.add_argument("--stages", type=int, nargs="*", default=[300, 600, 1200, 2400, 5000, 10000])
    args = parser.parse_args(argv)
    print(f"# DDP benchmark\n\nmachine: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, numba threads {os.environ.get('NUMBA_NUM_THREADS', 'default')}\n")
    ddp_baseline.solve(Scenario.paper(), "mee", variant="global")  # warm-up: JIT compilation
    ddp_baseline.solve(Scenario.paper(), "kepler", variant="global")
    print("## Paper case (Scenario.paper(), 600 stages, local and global variants)\n")
    table, results = paper_table(args.repeat)
    print(table + "\n", flush=True)
    if args.direct:
        print("## Independent direct transcription (CasADi + IPOPT, multiple shooting, same RK4 "
              "stage map)\n")
        print(direct_table(results) + "\n", flush=True)
    if args.stages:
        print("## One DDP iteration vs n_stages (MEE, full second order, 24 h transfer; the last "
              "column: the first-order derivatives of a Gauss-Newton iteration)\n")
        print(scaling_table(args.stages, args.repeat) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
