"""The paper case in the Earth's shadow: the DDP optimum at a few dates against the
shadow-free optimum, each replayed in the environment.

    python benchmarks/ddp_eclipse.py [--shadow conical] [--smoothing-deg 2] [--out DIR]

For each start date: the outcome (converged, or infeasible at the bound with its certificate),
iterations, wall time, cost [N^2 s], propellant [kg],
the eclipse fraction along the optimum (share of the stages ending with a sunlit fraction
below 0.5) and the mean sunlit fraction, and whether the control flown in the environment
reproduces the DDP's final state and cost. ``--out`` saves each result (``.npz``) and the
thrust-profile figure with the shadow arcs marked.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import orbit_env  # noqa: E402
from orbit_env import Scenario  # noqa: E402
from orbit_env.dynamics import ELEMENT_CODES  # noqa: E402
from orbit_env.shadow import stage_light, sunlit_fraction_of_state  # noqa: E402

#: The equinoxes and solstices of 2024 (USNO): the Sun's angle to the paper's near-polar orbit
#: plane (node 40 deg) goes through its range over the year.
DATES = ("2024-03-20T03:06:00Z", "2024-06-20T20:51:00Z", "2024-09-22T12:44:00Z", "2024-12-21T09:20:00Z")


def stage_sunlit(result) -> np.ndarray:
    """The sunlit fraction at the end of each stage of a DDP result ``(N,)``."""
    light = stage_light(result.scenario)
    code = ELEMENT_CODES[result.elements]
    return np.array([sunlit_fraction_of_state(result.states[k + 1], code, light[k])
                     for k in range(result.scenario.n_stages)])


def replay(result) -> tuple[float, float]:
    """``(|final state difference|, relative cost difference)`` of the control flown in the env."""
    env = gym.make(orbit_env.ENV_ID, scenario=result.scenario, elements=result.elements,
                   rendezvous=result.rendezvous)
    env.reset(seed=0)
    info = {}
    for u in result.thrust_N / result.scenario.u_max_N:
        _, _, term, _, info = env.step(u.astype(np.float64))
        if term:
            break
    dx = float(np.max(np.abs(env.unwrapped.state - result.states[-1])))
    return dx, abs(info["cost_N2s"] - result.cost_N2s) / result.cost_N2s


def main(argv=None) -> int:
    from ddp_baseline import solve

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shadow", default="conical", choices=("cylindrical", "conical"))
    parser.add_argument("--smoothing-deg", type=float, default=2.0)
    parser.add_argument("--dates", nargs="*", default=list(DATES))
    parser.add_argument("--out", type=pathlib.Path)
    args = parser.parse_args(argv)
    rows = []
    cases = [("none", None)] + [(args.shadow, d) for d in args.dates]
    for shadow, date in cases:
        scenario = Scenario.paper() if date is None else Scenario.paper(
            epoch_utc=date, shadow=shadow, shadow_smoothing_deg=args.smoothing_deg)
        t0 = time.perf_counter()
        result = solve(scenario)
        wall = time.perf_counter() - t0
        nu = stage_sunlit(result)
        dx, dcost = replay(result)
        propellant = result.mass_kg[0] - result.mass_kg[-1]
        outcome = str(result.outcome) if result.certificate is None else (
            f"{result.outcome} ({result.certificate.kind}; bound-relaxed peak {result.certificate.relaxed_peak_N:.2f} N)")
        rows.append((date or "(no shadow)", outcome, result.iterations, wall, result.cost_N2s, propellant,
                     float(np.mean(nu < 0.5)), float(np.mean(nu)), dx, dcost))
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            name = "no-shadow" if date is None else date[:10]
            result.save(args.out / f"{name}.npz")
            _figure(result, nu, args.out / f"{name}.png")
    print(f"paper case, {args.shadow} shadow smoothed over {args.smoothing_deg} deg")
    print("| start (UTC) | outcome | iterations | wall s | cost N^2 s | propellant kg | eclipse fraction "
          "| mean sunlit | env replay max dx | env replay cost rel. diff |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.1f} | {r[4]:.1f} | {r[5]:.4f} | {100 * r[6]:.1f} % | {r[7]:.3f} "
              f"| {r[8]:.1e} | {r[9]:.1e} |")
    return 0


def _figure(result, nu, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_h = result.t_s[:-1] / 3600.0 if len(result.t_s) == len(result.thrust_N) + 1 else result.t_s / 3600.0
    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.plot(t_h, np.linalg.norm(result.thrust_N, axis=1), lw=0.8, label="|u| commanded [N]")
    ax.plot(t_h, np.linalg.norm(result.thrust_N, axis=1) * nu, lw=0.8, label="|u| applied [N]")
    dark = nu < 0.5
    ax.fill_between(t_h, 0, 1, where=dark, transform=ax.get_xaxis_transform(), color="0.85", label="shadow")
    ax.set_xlabel("time [h]")
    ax.set_ylabel("thrust [N]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"paper case, {result.scenario.shadow} shadow, start {result.scenario.epoch_utc}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
