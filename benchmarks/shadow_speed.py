"""What the Earth's shadow costs: the env's step (single and batched) and the optimiser's
derivatives and forward pass, with and without the conical shadow, side by side in one run.

    python benchmarks/shadow_speed.py [--seconds 2]

Prints the rates and their ratios (shadow / none; the goal: the env within 1.3x, the DDP's
time per iteration within 1.5x). One thread (``NUMBA_NUM_THREADS=1``) unless set otherwise.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import orbit_env  # noqa: E402
from orbit_env import Scenario, StageMap, propagate  # noqa: E402

SHADOW = {"epoch_utc": "2024-03-20T03:06:00Z", "shadow": "conical", "shadow_smoothing_deg": 2.0}


def _rate(call, seconds: float, per_call: int) -> float:
    call()  # compile / warm
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        call()
        n += 1
    return n * per_call / (time.perf_counter() - t0)


def env_rates(scenario: Scenario, seconds: float, num_envs: int, observation: str) -> tuple[float, float]:
    single = gym.make(orbit_env.ENV_ID, scenario=scenario, observation=observation)
    single.reset(seed=0)
    action = np.array([0.4, 0.0, 0.0], dtype=np.float32)

    def step_single():
        _, _, term, trunc, _ = single.step(action)
        if term or trunc:
            single.reset()

    batch = gym.make_vec(orbit_env.ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                         scenario=scenario, observation=observation)
    batch.reset(seed=0)
    actions = np.tile(action, (num_envs, 1))
    return _rate(step_single, seconds, 1), _rate(lambda: batch.step(actions), seconds, num_envs)


def ddp_rates(scenario: Scenario, seconds: float) -> tuple[float, float]:
    from ddp_baseline.model import stage_derivatives

    sm = StageMap.from_scenario(scenario, "mee")
    traj = propagate(scenario)
    us = traj.thrust_N / scenario.reference.force_N
    xs = traj.states
    derivs = _rate(lambda: stage_derivatives(sm, xs, us, True), seconds, 1)
    rollout = _rate(lambda: sm.rollout(xs[0], us), seconds, 1)
    return derivs, rollout


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--num-envs", type=int, default=1024)
    args = parser.parse_args(argv)
    plain, lit = Scenario.paper(), Scenario.paper(**SHADOW)
    print(f"threads: numba {os.environ['NUMBA_NUM_THREADS']}; {args.seconds} s per figure")
    rows = []
    for observation in ("standard", "standard-light"):
        a = env_rates(plain, args.seconds, args.num_envs, observation)
        b = env_rates(lit, args.seconds, args.num_envs, observation)
        rows.append((f"env single ({observation}) [steps/s]", a[0], b[0]))
        rows.append((f"env batched x{args.num_envs} ({observation}) [spacecraft-steps/s]", a[1], b[1]))
    a, b = ddp_rates(plain, args.seconds), ddp_rates(lit, args.seconds)
    rows.append(("DDP second-order derivatives, 600 stages [calls/s]", a[0], b[0]))
    rows.append(("DDP rollout, 600 stages [calls/s]", a[1], b[1]))
    print(f"{'what':<62} {'no shadow':>12} {'conical':>12} {'time ratio':>10}")
    for name, x, y in rows:
        print(f"{name:<62} {x:12.4g} {y:12.4g} {x / y:10.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
