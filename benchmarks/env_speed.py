"""Environment throughput: single environment, native vector environment, SyncVectorEnv,
the guidance observation, a policy flown on it, and the first run's compilation.

Run by hand on a quiet machine (not a test)::

    python benchmarks/env_speed.py            # ~1 s per cell, idle then loaded phase
    python benchmarks/env_speed.py --quick    # ~0.3 s per cell, a smoke run
    python benchmarks/env_speed.py --phases idle --first-run   # also a fresh `orbit-raising paper`

Peers in the same run: Gymnasium's ``Pendulum-v1`` (a single env), ``SyncVectorEnv`` of the
standard env. "Flying" rows step the guidance env under a policy: the packaged ``ppo_dagger``
(SB3 ``predict`` + ``step``) and the analytic law it was cloned from, one episode at a time
(``run_episode``) and 16 episodes at once with one batched ``predict`` a step
(``run_episodes``, what the scorer does for a policy that predicts batches). ``--first-run``
runs ``orbit-raising paper`` twice in subprocesses with an empty numba cache
(``NUMBA_CACHE_DIR``): the first compiles what the job needs, as on a fresh install; the
difference of the two is the one-off compilation.

The loaded phase repeats every cell with ``--load`` busy-loop processes (default 1, the
other core of a 2-core machine) started by the benchmark itself, to show what the serial
and the threaded kernel do when the machine is shared.

Every cell steps the paper scenario (600 stages, 4 RK4 steps a stage, J2, MEE) with the
nominal constant action (0.6 N tangential of 1.5 N), after a warm-up that compiles the numba
kernels and fills the caches, in a loop timed by the wall clock (whole batches of steps
until the cell's time is spent). Episode ends are included: a single environment is reset
every 600 steps, the vector environments autoreset. The table gives spacecraft-steps per
second and the ratio to the single raw environment.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import subprocess
import sys
import time

import gymnasium as gym
import numba
import numpy as np

import orbit_env
from orbit_env import Scenario
from orbit_env.envs import OrbitRaisingEnv
from orbit_env.stage_map import PARALLEL_BATCH_THRESHOLD

ACTION = np.array([0.6 / 1.5, 0.0, 0.0])


def _timed(step, seconds: float, per_call: int) -> float:
    """Calls ``step`` in chunks until ``seconds`` pass; returns spacecraft-steps per second."""
    calls = 0
    chunk = 1
    start = time.perf_counter()
    while True:
        for _ in range(chunk):
            step()
        calls += chunk
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return calls * per_call / elapsed
        chunk = min(2 * chunk, 1024)


def single_env_rate(env, seconds: float) -> float:
    n_stages = env.unwrapped.scenario.n_stages
    env.reset(seed=0)
    count = [0]

    def step():
        _, _, terminated, truncated, _ = env.step(ACTION)
        count[0] += 1
        if terminated or truncated:
            env.reset()

    for _ in range(min(200, n_stages)):  # warm-up
        step()
    return _timed(step, seconds, 1)


def vector_rate(env, num_envs: int, seconds: float) -> float:
    actions = np.tile(ACTION, (num_envs, 1))
    env.reset(seed=0)
    for _ in range(20):  # warm-up (compiles the serial or the threaded kernel)
        env.step(actions)
    return _timed(lambda: env.step(actions), seconds, num_envs)


def busy_loops(n: int) -> list[subprocess.Popen]:
    """``n`` processes spinning on a core each (the "loaded machine" of the benchmark)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def pendulum_rate(seconds: float) -> float:
    """Steps per second of Gymnasium's ``Pendulum-v1`` (a peer: a light classic-control env)."""
    env = gym.make("Pendulum-v1")
    env.reset(seed=0)
    action = np.array([0.5], dtype=np.float32)

    def step():
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()

    for _ in range(200):
        step()
    return _timed(step, seconds, 1)


def flying_rates(scenario: Scenario, episodes: int = 16) -> list[tuple[str, int, float]]:
    """Rows of a policy flown on the guidance env: steps per second of whole episodes, one at a
    time and ``episodes`` at once (batched ``predict``)."""
    import torch

    from training.baselines.linear_guidance import LinearGuidancePolicy
    from training.evaluation.evaluate import run_episode, run_episodes
    from training.rl.train import load_agent

    torch.set_num_threads(1)
    sampler = orbit_env.ScenarioSampler()
    scenarios = [sampler.sample(np.random.default_rng(k)) for k in range(episodes)]
    rows = []
    for label, policy in (("`ppo_dagger`", load_agent("ppo_dagger")), ("the analytic law", LinearGuidancePolicy())):
        kwargs = dict(policy.env_kwargs)
        envs = [OrbitRaisingEnv(scenario=sc, **kwargs) for sc in scenarios]
        run_episode(envs[0], lambda info: policy, scenarios[0], 0)  # warm-up (compiles, loads)
        t0 = time.perf_counter()
        steps = sum(run_episode(env, lambda info: policy, sc, k)[0]["steps"]
                    for k, (env, sc) in enumerate(zip(envs, scenarios)))
        rows.append((f"flying {label} (predict + step), one episode at a time", 1,
                     steps / (time.perf_counter() - t0)))
        t0 = time.perf_counter()
        results = run_episodes(envs, policy, scenarios, list(range(episodes)))
        steps = sum(outcome["steps"] for outcome, _ in results)
        rows.append((f"flying {label}, {episodes} episodes at once (batched predict)", episodes,
                     steps / (time.perf_counter() - t0)))
    return rows


def first_run_seconds() -> tuple[float, float]:
    """Wall seconds of ``orbit-raising paper`` with an empty numba cache, then with it filled."""
    import tempfile

    times = []
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
        for _ in range(2):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "training.cli", "paper", "--out", out], env=env, check=True,
                           stdout=subprocess.DEVNULL)
            times.append(time.perf_counter() - t0)
    return times[0], times[1]


def measure(counts: list[int], sync_max: int, seconds: float, scenario: Scenario,
            flying: bool = True) -> list[tuple[str, int, float]]:
    """Rows ``(label, spacecraft, spacecraft-steps/s)`` of one phase."""
    rows = [("single env, raw `OrbitRaisingEnv`", 1, single_env_rate(OrbitRaisingEnv(scenario=scenario), seconds)),
            ("single env, `gymnasium.make`", 1,
             single_env_rate(gym.make(orbit_env.ENV_ID, scenario=scenario), seconds)),
            ("single env, raw, guidance observation", 1,
             single_env_rate(OrbitRaisingEnv(scenario=scenario, observation="guidance"), seconds)),
            ("peer: `Pendulum-v1`, `gymnasium.make`", 1, pendulum_rate(seconds))]
    for n in counts:
        for parallel in (False, True):
            if parallel and n < PARALLEL_BATCH_THRESHOLD:
                continue  # below the threshold the threaded option runs the serial kernel
            native = gym.make_vec(orbit_env.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                                  scenario=scenario, parallel=parallel)
            label = "native, threaded kernel (`parallel=True`)" if parallel else "native, serial kernel (default)"
            rows.append((label, n, vector_rate(native, n, seconds)))
            native.close()
        for parallel in (False, True):
            if parallel and n < PARALLEL_BATCH_THRESHOLD:
                continue
            guidance = gym.make_vec(orbit_env.GUIDANCE_ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                                    scenario=scenario, parallel=parallel)
            label = "guidance observation, " + ("threaded kernel" if parallel else "serial kernel")
            rows.append((f"native, {label}", n, vector_rate(guidance, n, seconds)))
            guidance.close()
        if n <= sync_max:
            sync = gym.vector.SyncVectorEnv([lambda: gym.make(orbit_env.ENV_ID, scenario=scenario) for _ in range(n)])
            rows.append(("`SyncVectorEnv` of `gymnasium.make`", n, vector_rate(sync, n, seconds)))
            sync.close()
    if flying:
        rows += flying_rates(scenario)
    return rows


def print_phase(title: str, rows: list[tuple[str, int, float]]) -> None:
    raw = rows[0][2]
    print(f"\n## {title}\n")
    print(f"load average at the end (1, 5, 15 min): {', '.join(f'{v:.2f}' for v in os.getloadavg())}\n")
    print("| environment | spacecraft | spacecraft-steps/s | vs single raw | vs SyncVectorEnv |")
    print("|---|---:|---:|---:|---:|")
    sync = {n: r for label, n, r in rows if label.startswith("`SyncVectorEnv")}
    for label, n, rate in rows:
        vs_sync = f"{rate / sync[n]:.1f}x" if label.startswith("native") and n in sync else ""
        print(f"| {label} | {n} | {rate:,.0f} | {rate / raw:.2f}x | {vs_sync} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short cells (~0.3 s): a smoke run")
    parser.add_argument("--seconds", type=float, default=None, help="time per cell (default 1, quick 0.3)")
    parser.add_argument("--counts", type=int, nargs="+", default=[1, 8, 64, 256, 1024],
                        help="numbers of spacecraft for the vector rows (default 1 8 64 256 1024)")
    parser.add_argument("--sync-max", type=int, default=1024,
                        help="largest count also run through SyncVectorEnv (default 1024; it is slow)")
    parser.add_argument("--load", type=int, default=1,
                        help="busy-loop processes of the loaded phase (default 1: the other core of 2)")
    parser.add_argument("--phases", choices=("both", "idle", "loaded"), default="both")
    parser.add_argument("--no-flying", action="store_true", help="leave out the rows of a policy flown on the env")
    parser.add_argument("--first-run", action="store_true",
                        help="also time `orbit-raising paper` from an empty numba cache (about a minute)")
    args = parser.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (0.3 if args.quick else 1.0)
    scenario = Scenario.paper()
    phases = []
    if args.phases in ("both", "idle"):
        phases.append(("as found (no load added)",
                       measure(args.counts, args.sync_max, seconds, scenario, not args.no_flying)))
    if args.phases in ("both", "loaded"):
        procs = busy_loops(args.load)
        try:
            rows = measure(args.counts, args.sync_max, seconds, scenario, not args.no_flying)
        finally:
            for p in procs:
                p.kill()
                p.wait()
        phases.append((f"loaded: {args.load} busy-loop process(es) started by the benchmark", rows))

    print(f"# Environment throughput ({'quick' if args.quick else 'full'} run)\n")
    print(f"- date: {dt.datetime.now(dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}")
    print(f"- machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, numba {numba.__version__} with {numba.get_num_threads()} threads "
          f"({numba.threading_layer() if _threading_layer_known() else 'threading layer not started'})")
    print(f"- python {sys.version.split()[0]}, numpy {np.__version__}, gymnasium {gym.__version__}")
    print(f"- scenario: paper, {scenario.n_stages} stages x {scenario.n_substeps} RK4 steps, J2, MEE; "
          f"nominal action; {seconds:g} s per cell after warm-up")
    for title, rows in phases:
        print_phase(title, rows)
    if args.first_run:
        cold, warm = first_run_seconds()
        print(f"\n## first `orbit-raising paper` (empty numba cache)\n\n"
              f"{cold:.1f} s with an empty cache, {warm:.1f} s with it filled: "
              f"{cold - warm:.1f} s of one-off compilation")
    return 0


def _threading_layer_known() -> bool:
    try:
        numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet
        return False
    return True


if __name__ == "__main__":
    sys.exit(main())
