"""Training throughput: PPO on the batched env against SB3's DummyVecEnv and SubprocVecEnv.

Run by hand (``python benchmarks/train_speed.py``, a few minutes); results go in
``benchmarks/RESULTS.md``. Every cell builds the training stack of ``orbit-raising train``
(:func:`training.rl.train.make_vec_env` + ``VecNormalize``) for one ``vec_env`` and times
``PPO.learn`` (collection and updates, one torch thread) over whole rollouts:

* ``--counts`` (default 8 64 256 envs) with the same light PPO update for every
  vectorisation (``n_steps=256, batch_size=2048, n_epochs=1``), so the env stepping shows;
* the packaged configurations at their own ``n_envs`` and hyperparameters, one rollout
  and its update each: ``ppo_scratch`` (all three) and ``ppo_residual`` on the paper case
  (``dummy`` and ``subproc``; ``batched`` cannot run residual configs).

With ``--rllib`` (needs the ``rllib`` extra) also RLlib PPO (:func:`training.rl.rllib.ppo_config`,
a local Ray instance of 2 CPUs, one remote env runner) at each ``--rllib-counts`` envs per
runner, native batched env against gymnasium's sync vectorisation in the same run:

* ``sample``: env steps/s of the runner's own ``sample()`` (inference, env stepping and
  connectors; no learner), timed inside the runner;
* ``iteration``: env steps/s of ``algo.train()`` with a light update (``num_epochs=1``, one
  minibatch), sampling and update one after the other as RLlib's PPO runs them.

``SubprocVecEnv`` workers are forked (``start_method="fork"``): with forkserver, 256
workers would each import the project before the first step.
"""

from __future__ import annotations

import argparse
import datetime as dt
import functools
import os
import platform
import sys
import tempfile
import time

import numpy as np

LIGHT_PPO = {"n_steps": 256, "batch_size": 2048, "n_epochs": 1, "gamma": 0.999}


def build_venv(config, files):
    """The (normalised) training VecEnv of ``config``; subproc workers forked."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from training.rl.train import make_single_env, make_vec_env, normalize

    if config.vec_env == "subproc":
        fns = [functools.partial(make_single_env, config.to_dict(), list(files), i) for i in range(config.n_envs)]
        venv = SubprocVecEnv(fns, start_method="fork")
        venv.seed(config.seed)
    else:
        venv = make_vec_env(config, files)
    return normalize(venv, config, float(config.algo_kwargs.get("gamma", 0.99)))


def ppo_rate(config, files, rollouts: int) -> float:
    """PPO steps per second over ``rollouts`` rollouts (and their updates)."""
    from stable_baselines3 import PPO

    venv = build_venv(config, files)
    try:
        model = PPO("MlpPolicy", venv, seed=config.seed, device="cpu", verbose=0, **config.algo_kwargs)
        steps = rollouts * config.n_envs * config.algo_kwargs["n_steps"]
        t0 = time.perf_counter()
        model.learn(steps)
        return steps / (time.perf_counter() - t0)
    finally:
        venv.close()


RLLIB_VECTORIZE = ("native", "sync")


def _timed_sample(runner, steps: int) -> tuple[int, float]:
    """``(env steps, seconds)`` of one ``runner.sample`` (run inside the env runner)."""
    t0 = time.perf_counter()
    episodes = runner.sample(num_timesteps=steps, explore=True)
    return sum(len(e) for e in episodes), time.perf_counter() - t0


def rllib_rates(counts: list[int], iterations: int) -> dict[tuple[str, int], tuple[float, float]]:
    """``(vectorize, envs per runner) -> (sample, iteration)`` env steps/s of RLlib PPO."""
    import ray

    from training.rl.rllib import ppo_config

    out: dict[tuple[str, int], tuple[float, float]] = {}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        for n in counts:
            for mode in RLLIB_VECTORIZE:
                config = ppo_config(num_env_runners=1, num_envs_per_env_runner=n, vectorize=mode)
                batch = LIGHT_PPO["n_steps"] * n
                config.training(train_batch_size_per_learner=batch, minibatch_size=batch, num_epochs=1)
                algo = config.build_algo()
                try:
                    algo.train()  # warm-up: numba kernels loaded, module and connectors built
                    # Iterations first: the runner's step count of the next train() would include
                    # the steps of the direct samples below.
                    t0 = time.perf_counter()
                    steps = sum(int(algo.train()["env_runners"]["num_env_steps_sampled"]) for _ in range(iterations))
                    iteration = steps / (time.perf_counter() - t0)
                    group = algo.env_runner_group
                    timed = [group.foreach_env_runner(lambda r: _timed_sample(r, batch), local_env_runner=False)[0]
                             for _ in range(iterations)]
                    out[(mode, n)] = (sum(t[0] for t in timed) / sum(t[1] for t in timed), iteration)
                finally:
                    algo.stop()
                print(f"RLlib PPO {mode} x{n}: sample {out[(mode, n)][0]:,.0f}, iteration {out[(mode, n)][1]:,.0f} "
                      "env steps/s", file=sys.stderr)
    finally:
        ray.shutdown()
    return out


def rllib_table(cells: dict[tuple[str, int], tuple[float, float]], counts: list[int]) -> None:
    print("| envs per runner | native sample | sync sample | native / sync | native iteration | "
          "sync iteration | native / sync |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for n in counts:
        (ns, ni), (ss, si) = cells[("native", n)], cells[("sync", n)]
        print(f"| {n} | {ns:,.0f} | {ss:,.0f} | {ns / ss:.2f}x | {ni:,.0f} | {si:,.0f} | {ni / si:.2f}x |")


def table(title: str, cells: dict[tuple[str, int], float], kinds: list[str], counts: list[int]) -> None:
    print(f"\n## {title}\n")
    print("| n_envs | " + " | ".join(f"{k} [steps/s]" for k in kinds) + " | batched / dummy | batched / subproc |")
    print("|---:|" + "---:|" * (len(kinds) + 2))
    for n in counts:
        rates = [cells.get((k, n)) for k in kinds]
        row = " | ".join(f"{r:,.0f}" if r else "-" for r in rates)
        b, d, s = (cells.get((k, n)) for k in ("batched", "dummy", "subproc"))
        ratio = lambda x, y: f"{x / y:.2f}x" if x and y else "-"  # noqa: E731
        print(f"| {n} | {row} | {ratio(b, d)} | {ratio(b, s)} |")


def main(argv=None) -> int:
    import torch

    from training.rl.config import TrainConfig
    from training.rl.train import reference_files

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[8, 64, 256])
    parser.add_argument("--rollouts", type=int, default=2, help="rollouts per light-PPO cell (default 2)")
    parser.add_argument("--subproc-max", type=int, default=256, help="largest n_envs run with SubprocVecEnv")
    parser.add_argument("--no-configs", action="store_true", help="skip the packaged-configuration cells")
    parser.add_argument("--no-sb3", action="store_true", help="skip every SB3 cell")
    parser.add_argument("--rllib", action="store_true", help="add the RLlib PPO cells (rllib extra)")
    parser.add_argument("--rllib-counts", type=int, nargs="+", default=[8, 64],
                        help="envs per RLlib env runner (default 8 64)")
    parser.add_argument("--rllib-iterations", type=int, default=3,
                        help="timed samples and timed iterations per RLlib cell (default 3)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    kinds = ["batched", "dummy", "subproc"]

    rllib_cells = rllib_rates(args.rllib_counts, args.rllib_iterations) if args.rllib else {}
    light: dict[tuple[str, int], float] = {}
    if args.no_sb3:
        args.counts, args.no_configs, kinds = [], True, []
    base = TrainConfig.load("ppo_scratch").replace(algo_kwargs=dict(LIGHT_PPO))
    for kind in kinds:  # warm-up: numba kernels loaded, torch and SB3 initialised
        ppo_rate(base.replace(n_envs=8, vec_env=kind), [], 1)
    for n in args.counts:
        for kind in kinds:
            if kind == "subproc" and n > args.subproc_max:
                continue
            light[(kind, n)] = ppo_rate(base.replace(n_envs=n, vec_env=kind), [], args.rollouts)
            print(f"light PPO {kind} x{n}: {light[(kind, n)]:,.0f} steps/s", file=sys.stderr)

    packaged: dict[tuple[str, str], float] = {}
    if not args.no_configs:
        scratch = TrainConfig.load("ppo_scratch")
        for kind in kinds:
            packaged[("ppo_scratch", kind)] = ppo_rate(scratch.replace(vec_env=kind), [], 1)
        with tempfile.TemporaryDirectory() as tmp:
            residual = TrainConfig.load("ppo_residual").replace(
                scenarios="paper", references={"n_scenarios": 1, "seed": 0, "path": os.path.join(tmp, "refs")})
            files = reference_files(residual, workers=1, progress=False)
            for kind in ("dummy", "subproc"):
                packaged[("ppo_residual", kind)] = ppo_rate(residual.replace(vec_env=kind), files, 1)

    print("# Training throughput (PPO steps/s)\n")
    print(f"- date: {dt.datetime.now(dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}")
    print(f"- machine: {platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
          f"load average at the end {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    import stable_baselines3

    print(f"- python {sys.version.split()[0]}, numpy {np.__version__}, torch {torch.__version__} (1 thread), "
          f"SB3 {stable_baselines3.__version__}")
    if args.counts:
        table(f"Light PPO update ({LIGHT_PPO}), scratch env with ScenarioSampler, {args.rollouts} rollouts per cell",
              light, kinds, args.counts)
    if packaged:
        print("\n## Packaged configurations (their n_envs and hyperparameters, one rollout + update)\n")
        print("| config | n_envs | " + " | ".join(kinds) + " |")
        print("|---|---:|" + "---:|" * len(kinds))
        for name in ("ppo_scratch", "ppo_residual"):
            n = TrainConfig.load(name).n_envs
            cells = " | ".join(f"{packaged[(name, k)]:,.0f}" if (name, k) in packaged else "n/a" for k in kinds)
            print(f"| {name} | {n} | {cells} |")
    if rllib_cells:
        import ray

        print(f"\n## RLlib PPO, one remote env runner (ray {ray.__version__}, ppo_scratch env settings, "
              f"light update: n_steps {LIGHT_PPO['n_steps']} per env, one epoch, one minibatch), env steps/s\n")
        rllib_table(rllib_cells, args.rllib_counts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
