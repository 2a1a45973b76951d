"""Training throughput: environment stacks and SB3 vectorisation, side by side in one run.

Run by hand (``python benchmarks/train_speed.py``); results go in ``benchmarks/RESULTS.md``.
Measures (steps per second, random actions unless stated):

* the bare env, the residual stack (``ResidualDDPWrapper``, DDP closed loop per step);
* SB3 ``DummyVecEnv`` and ``SubprocVecEnv`` of the scratch env for several ``n_envs``;
* the native vector env (``gymnasium.make_vec``) for reference;
* PPO ``learn`` (collection + updates) with the packaged ``ppo_scratch`` hyperparameters.
"""

from __future__ import annotations

import argparse
import functools
import platform
import time

import gymnasium as gym
import numpy as np

import orbit_env
from orbit_env.envs import OrbitRaisingEnv
from orbit_env.sampler import ScenarioSampler
from orbit_env.scenario import Scenario


def steps_per_s_single(env: gym.Env, steps: int) -> float:
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, done, _, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        if done:
            env.reset()
    return steps / (time.perf_counter() - t0)


def steps_per_s_vec(venv, steps: int) -> float:
    n = venv.num_envs
    rng = np.random.default_rng(0)
    venv.reset()
    t0 = time.perf_counter()
    for _ in range(steps // n):
        venv.step(rng.uniform(-1, 1, (n, 3)).astype(np.float32))
    rate = (steps // n) * n / (time.perf_counter() - t0)
    venv.close()
    return rate


def scratch_env() -> gym.Env:
    return OrbitRaisingEnv(sampler=ScenarioSampler())


def main() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    import ddp_baseline
    from training.wrappers import ResidualDDPWrapper

    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=24000)
    args = parser.parse_args()
    rows = []
    print(f"machine: {platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores")
    rows.append(("bare env (paper case)", steps_per_s_single(OrbitRaisingEnv(), args.steps)))
    rows.append(("bare env + sampler (scratch)", steps_per_s_single(scratch_env(), args.steps)))
    ref = ddp_baseline.solve(Scenario.paper())
    rows.append(("residual stack (DDP closed loop)",
                 steps_per_s_single(ResidualDDPWrapper(OrbitRaisingEnv(), [ref]), args.steps)))
    for n in (1, 2, 4):
        rows.append((f"DummyVecEnv x{n}", steps_per_s_vec(DummyVecEnv([scratch_env] * n), args.steps)))
    for n in (2, 4):
        rows.append((f"SubprocVecEnv x{n}", steps_per_s_vec(SubprocVecEnv([scratch_env] * n), args.steps)))
    native = gym.make_vec(orbit_env.ENV_ID, num_envs=4, vectorization_mode="vector_entry_point")
    native.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(args.steps // 4):
        native.step(np.random.default_rng(0).uniform(-1, 1, (4, 3)))
    rows.append(("native vector env x4 (no SB3)", (args.steps // 4) * 4 / (time.perf_counter() - t0)))
    for vec, n in (("dummy", 4), ("subproc", 4)):
        cls = DummyVecEnv if vec == "dummy" else SubprocVecEnv
        venv = cls([functools.partial(scratch_env)] * n)
        model = PPO("MlpPolicy", venv, n_steps=600, batch_size=600, n_epochs=10, seed=0, device="cpu")
        t0 = time.perf_counter()
        model.learn(4 * 2400)
        rows.append((f"PPO learn, {vec} x{n} (10 epochs/update)", 4 * 2400 / (time.perf_counter() - t0)))
        venv.close()
    print(f"{'configuration':45s} {'steps/s':>10s}")
    for name, rate in rows:
        print(f"{name:45s} {rate:10.0f}")


if __name__ == "__main__":
    main()
