"""DAgger from the DDP: a policy network that flies the transfer alone, taught by the optimiser.

The optimiser makes the data; it does not fly. Round 0 clones the DDP references: their
optimal trajectories, and noisy expert rollouts (DART: the closed-loop expert flown with
correlated action noise) labelled with the clean neighbouring-optimal action. Each DAgger
round (Ross, Gordon & Bagnell 2011) then flies the current policy on training scenarios,
labels every visited state with the expert and refits on everything gathered so far:

* a state inside the trust box of the episode's reference (:data:`training.experts.bank.
  DEFAULT_TRUST`) gets the reference's neighbouring-optimal action;
* at the first state outside it, the DDP is re-solved from that state for the rest of the
  transfer (warm-started with the reference's remaining controls, in worker processes), and
  the states that follow are labelled with the re-solve's own neighbouring feedback (while
  inside its trust box; up to ``max_resolves_per_rollout`` re-solves per rollout). The
  re-solved optimal trajectory is added as a demonstration too;
* states no trusted expert covers are dropped, never labelled with an extrapolated law.

Everything a round produces is saved in ``<run>/dagger/`` (data, weights, the round log),
so an interrupted run resumes at the next round. The loss is the squared error between the
policy's action and the label after both go through what the environment does to an action
(the box clip of SB3's ``predict``, then the thrust-norm bound).
"""

from __future__ import annotations

import json
import math
import pathlib
import time
from typing import Any, Callable, Sequence

import numpy as np

from orbit_env.envs.episode import EpisodeOptions
from orbit_env.scenario import Scenario

from training.experts.bank import DEFAULT_TRUST, ExpertBank, scenario_from_state
from training.imitation.rollout import Rollout, observe_states, rollout

DAGGER_DIR = "dagger"
LOG_NAME = "log.json"


# ------------------------------------------------------------------------------ policies
def torch_policy(policy) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """Batch policy of :func:`training.imitation.rollout.rollout` from an SB3 policy (deterministic)."""
    import torch as th

    def act(obs: np.ndarray, stage: np.ndarray, states: np.ndarray) -> np.ndarray:
        with th.no_grad():
            a = policy.mean_actions(th.as_tensor(obs)).numpy()
        return np.clip(a, -1.0, 1.0)  # what SB3's predict does for a Box action space

    return act


def expert_policy(bank: ExpertBank, which: np.ndarray):
    """Batch policy flying each episode's expert closed loop (``which[r]``: its solution)."""
    def act(obs: np.ndarray, stage: np.ndarray, states: np.ndarray) -> np.ndarray:
        return bank.labels(which, stage, states)[0]

    return act


def correlated_noise(sigma: float, n: int, rng: np.random.Generator, correlation_stages: float = 10.0):
    """Action noise: a first-order Gauss-Markov process of std ``sigma`` per component."""
    phi = math.exp(-1.0 / correlation_stages)
    state = rng.normal(0.0, sigma, (n, 3))

    def noise(actions: np.ndarray, stage: int) -> np.ndarray:
        nonlocal state
        state = phi * state + math.sqrt(1.0 - phi * phi) * rng.normal(0.0, sigma, (n, 3))
        return actions + state

    return noise


# ------------------------------------------------------------------------------ labelling
def resolve_remaining(scenario: Scenario, stage: int, state: np.ndarray, warm_thrust_N: np.ndarray,
                      rendezvous: bool):
    """DDP re-solve of the rest of the transfer from physical MEE ``state`` at ``stage``.

    Returns the converged ``DDPResult`` or ``None`` (not converged, or not a valid orbit).
    Module level so worker processes can run it.
    """
    from ddp_baseline import solve

    try:
        sub = scenario_from_state(scenario, stage, state)
    except ValueError:
        return None
    u_max = sub.u_max_N
    warm = np.asarray(warm_thrust_N, dtype=np.float64)
    norm = np.linalg.norm(warm, axis=1, keepdims=True)
    warm = np.where(norm > u_max, warm * (u_max / np.maximum(norm, 1e-300)), warm)
    try:
        res = solve(sub, elements="mee", rendezvous=rendezvous, initial_thrust_N=warm)
    except ValueError:
        return None
    return res if res.converged else None


def _demonstration(result, start: int, scenario_index: int, scenarios: Sequence[Scenario],
                   options: EpisodeOptions) -> tuple[np.ndarray, np.ndarray]:
    """``(obs, actions)`` of a solution's optimal trajectory in the episode's observation frame."""
    bank = ExpertBank.from_results([result])
    n = result.scenario.n_stages
    stages = start + np.arange(n)
    states = bank.states[0, :n]
    obs = observe_states(states, stages, scenarios, np.full(n, scenario_index), options)
    return obs, bank.thrust_N[0, :n] / bank.u_max_N[0]


def label_rollouts(roll: Rollout, which: np.ndarray, bank: ExpertBank, scenarios: Sequence[Scenario],
                   options: EpisodeOptions, *, rendezvous: bool, max_resolves: int, min_resolve_stages: int,
                   workers: int, trust: np.ndarray = DEFAULT_TRUST) -> tuple[np.ndarray, np.ndarray, dict]:
    """Expert labels for the states of rollouts of the policy (see the module docstring).

    Args:
        roll: Rollouts of episode ``r`` on ``scenarios[which[r]]``; bank: references
            (solution ``which[r]`` is episode ``r``'s).

    Returns:
        ``(obs, actions, stats)``: the labelled observations and actions, and counts.
    """
    from training.jobs.parallel import Task, run_tasks

    R, N = roll.alive.shape
    stage = np.broadcast_to(np.arange(N), (R, N))
    labels = np.zeros((R, N, 3))
    a, ok = bank.labels(np.repeat(which, N), stage.reshape(-1), roll.states[:, :N].reshape(-1, 7), trust)
    labels[:] = a.reshape(R, N, 3)
    # A reference label is used up to the first stage that leaves its trust box.
    ok = ok.reshape(R, N) & roll.alive
    first_bad = np.where((~ok & roll.alive).any(axis=1), np.argmax(~ok & roll.alive, axis=1), N)
    labelled = np.arange(N)[None, :] < first_bad[:, None]
    extra_obs, extra_act = [], []
    stats = {"states": int(roll.alive.sum()), "reference_labels": int(labelled.sum()), "resolves": 0,
             "resolves_converged": 0, "resolve_labels": 0}
    frontier = first_bad.copy()
    # Warm start of each rollout's next re-solve: its latest expert's controls, by episode stage.
    current_thrust = [bank.thrust_N[which[r]] for r in range(R)]
    for _ in range(max_resolves):
        todo = [r for r in range(R) if frontier[r] < N and N - frontier[r] >= min_resolve_stages
                and roll.alive[r, frontier[r]]]
        if not todo:
            break
        tasks = []
        for r in todo:
            k = int(frontier[r])
            tasks.append(Task(str(r), (scenarios[which[r]], k, roll.states[r, k],
                                       current_thrust[r][k:N], rendezvous)))
        stats["resolves"] += len(tasks)
        results = {}
        for out in run_tasks(resolve_remaining, tasks, backend="process" if workers > 1 else "serial",
                             workers=workers):
            if out.value is not None:
                results[int(out.key)] = out.value
        stats["resolves_converged"] += len(results)
        for r in todo:
            k = int(frontier[r])
            if r not in results:
                frontier[r] = N
                continue
            res = results[r]
            sub = ExpertBank.from_results([res], start_stages=[k], horizon=N)
            n_rest = N - k
            a_r, ok_r = sub.labels(np.zeros(n_rest, dtype=np.int64), np.arange(k, N), roll.states[r, k:N], trust)
            ok_r &= roll.alive[r, k:]
            stop = int(np.argmax(~ok_r)) if (~ok_r).any() else n_rest
            labels[r, k:k + stop] = a_r[:stop]
            labelled[r, k:k + stop] = True
            stats["resolve_labels"] += stop
            o, act = _demonstration(res, k, which[r], scenarios, options)
            extra_obs.append(o)
            extra_act.append(act)
            frontier[r] = k + stop if stop > 0 else N
            current_thrust[r] = np.vstack([np.zeros((k, 3)), res.thrust_N])
    obs = roll.observations[labelled]
    act = labels[labelled]
    if extra_obs:
        obs = np.concatenate([obs, *extra_obs])
        act = np.concatenate([act, *extra_act])
    stats["labelled"] = int(len(obs))
    return obs.astype(np.float32), act, stats


# ------------------------------------------------------------------------------ fitting
def project(actions, torch_module):
    """Box clip to ``[-1, 1]`` then the norm bound 1: what the env does to an SB3 action."""
    th = torch_module
    a = th.clamp(actions, -1.0, 1.0)
    norm = th.linalg.vector_norm(a, dim=1, keepdim=True)
    return a / th.clamp(norm, min=1.0)


def fit(policy, obs: np.ndarray, actions: np.ndarray, *, epochs: int, batch_size: int, learning_rate: float,
        rng: np.random.Generator, log: Callable[[str], None] | None = None) -> float:
    """Regresses the policy's deterministic action onto ``actions``; returns the final mean loss."""
    import torch as th

    params = [p for p in policy.parameters() if p.requires_grad]
    opt = th.optim.Adam(params, lr=learning_rate)
    sched = th.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    x_all = th.as_tensor(obs, dtype=th.float32)
    y_all = project(th.as_tensor(actions, dtype=th.float32), th)
    n = len(x_all)
    loss_value = float("nan")
    for epoch in range(epochs):
        perm = th.as_tensor(rng.permutation(n))
        total = 0.0
        for start in range(0, n, batch_size):
            idx = perm[start:start + batch_size]
            pred = project(policy.mean_actions(x_all[idx]), th)
            loss = ((pred - y_all[idx]) ** 2).sum(dim=1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        sched.step()
        loss_value = total / n
        if log is not None:
            log(f"  epoch {epoch + 1}/{epochs}: loss {loss_value:.3e}")
    return loss_value


# ------------------------------------------------------------------------------ scoring
def rollout_summary(roll: Rollout, tolerance: np.ndarray) -> dict[str, Any]:
    """Success rate and median score error / tolerance per scored quantity."""
    err = np.abs(roll.score_error) / tolerance
    return {"success_rate": float(np.mean(roll.success)),
            "median_error_over_tol": [float(v) for v in np.nanmedian(err, axis=0)],
            "ended_early": int(np.sum(roll.end_code != 1))}


# ------------------------------------------------------------------------------ the loop
def run_dagger(policy, results: Sequence, options: EpisodeOptions, settings: dict[str, Any], run_dir: pathlib.Path,
               validation: Sequence[Scenario], seed: int, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Cloning then DAgger rounds into ``policy`` (a :class:`CostateGuidancePolicy`), resumable.

    Args:
        policy: The SB3 policy to train (weights changed in place).
        results: Converged MEE DDP references of the training scenarios.
        options: Episode options of the environment the policy acts in.
        settings: The ``[dagger]`` table (:data:`training.rl.config` documents the keys).
        run_dir: The run directory; state is kept in ``run_dir / "dagger"``.
        validation: Scenarios scored after every round (success only: no reference needed).
        seed: Seeds the noise, the scenario draws and the minibatches.

    Returns:
        The round log (also in ``run_dir/dagger/log.json``).
    """
    import torch as th

    state_dir = pathlib.Path(run_dir) / DAGGER_DIR
    state_dir.mkdir(parents=True, exist_ok=True)
    log_path = state_dir / LOG_NAME
    history: dict[str, Any] = json.loads(log_path.read_text()) if log_path.exists() else {"rounds": []}
    scenarios = [r.scenario for r in results]
    bank = ExpertBank.from_results(results)
    R = len(results)
    tol = options.tolerance_array
    trust = DEFAULT_TRUST * float(settings["trust_scale"])
    done = len(history["rounds"])
    if done:
        policy.load_state_dict(th.load(state_dir / f"policy_round{done - 1}.pt"))
        log(f"dagger: resuming after round {done - 1}")
    act = torch_policy(policy)
    for rnd in range(done, int(settings["rounds"]) + 1):
        t0 = time.time()
        rng = np.random.default_rng([seed, rnd])
        if rnd == 0:
            obs_parts, act_parts = [], []
            for j, res in enumerate(results):
                o, a = _demonstration(res, 0, j, scenarios, options)
                obs_parts.append(o)
                act_parts.append(a)
            stats = {"demonstrations": int(sum(len(o) for o in obs_parts))}
            which_all = np.arange(R)
            for _ in range(int(settings["noisy_rollouts_per_reference"])):
                noisy = rollout(expert_policy(bank, which_all), scenarios, options,
                                action_noise=correlated_noise(float(settings["demo_noise"]), R, rng))
                a, ok = bank.labels(np.repeat(which_all, noisy.alive.shape[1]),
                                    np.tile(np.arange(noisy.alive.shape[1]), R),
                                    noisy.states[:, :-1].reshape(-1, 7), trust)
                keep = ok & noisy.alive.reshape(-1)
                obs_parts.append(noisy.observations.reshape(-1, noisy.observations.shape[-1])[keep])
                act_parts.append(a[keep])
            obs = np.concatenate(obs_parts)
            actions = np.concatenate(act_parts)
            policy.set_input_normalization(obs)
            epochs = int(settings["epochs_first"])
        else:
            which = rng.choice(R, size=min(R, int(settings["rollouts_per_round"])), replace=False)
            roll = rollout(act, [scenarios[j] for j in which], options)
            sub = bank.subset(which)
            obs, actions, stats = label_rollouts(
                roll, np.arange(len(which)), sub, [scenarios[j] for j in which], options,
                rendezvous=options.rendezvous, max_resolves=int(settings["max_resolves_per_rollout"]),
                min_resolve_stages=int(settings["min_resolve_stages"]), workers=int(settings["workers"]),
                trust=trust)
            stats["train_rollouts"] = rollout_summary(roll, tol)
            prev = np.load(state_dir / f"data_round{rnd - 1}.npz")
            obs = np.concatenate([prev["obs"], obs])
            actions = np.concatenate([prev["actions"], actions])
            epochs = int(settings["epochs_per_round"])
        np.savez(state_dir / f"data_round{rnd}.npz", obs=obs, actions=actions)
        loss = fit(policy, obs, actions, epochs=epochs, batch_size=int(settings["batch_size"]),
                   learning_rate=float(settings["learning_rate"]), rng=rng)
        policy.shrink_correction(float(settings["correction_shrink"]))
        val = rollout_summary(rollout(act, validation, options), tol) if validation else None
        entry = {"round": rnd, "samples": int(len(obs)), "loss": loss, "wall_s": time.time() - t0,
                 "stats": stats, "validation": val}
        th.save(policy.state_dict(), state_dir / f"policy_round{rnd}.pt")
        history["rounds"].append(entry)
        log_path.write_text(json.dumps(history, indent=1))
        if rnd > 0:
            (state_dir / f"data_round{rnd - 1}.npz").unlink(missing_ok=True)
        log(f"dagger round {rnd}: {len(obs)} samples, loss {loss:.3e}, "
            f"validation success {val['success_rate'] if val else float('nan'):.2f}, "
            f"median err/tol {np.round(val['median_error_over_tol'], 2).tolist() if val else None}, "
            f"{entry['wall_s']:.0f} s")
    return history


def pretrain_dagger(model, config, run_dir: pathlib.Path, references: Sequence) -> dict[str, Any]:
    """DAgger (:func:`run_dagger`) into a PPO model's policy, from a run's configuration.

    The validation scenarios are ``train``-split draws of ``dagger.validation_seed`` (not the
    training references' seed, and not the held-out ``test`` split). Afterwards PPO's
    exploration is set to ``exp(dagger.log_std)``. Returns the last round's log entry.
    """
    import torch as th

    from orbit_env.envs import OrbitRaisingEnv

    from training.references.scenarios import random_scenarios, sampler_of

    settings = config.dagger
    options = OrbitRaisingEnv(**config.env).options
    n_val = int(settings["validation_episodes"])
    validation = (random_scenarios(n_val, int(settings["validation_seed"]), "train",
                                   sampler_of(config.scenario_preset)) if n_val else [])
    history = run_dagger(model.policy, references, options, settings, pathlib.Path(run_dir), validation,
                         seed=config.seed)
    with th.no_grad():
        model.policy.log_std.fill_(float(settings["log_std"]))
    last = history["rounds"][-1]
    return {"rounds": len(history["rounds"]), "samples": last["samples"], "loss": last["loss"],
            "validation": last["validation"]}


def export_round(run_dir: pathlib.Path, round_index: int, out_dir: pathlib.Path) -> pathlib.Path:
    """A model directory (``model.zip``, ``config.toml``) holding the policy of one saved round.

    Round 0 is the cloned policy before any DAgger round (behaviour cloning); ``-1`` the
    untrained policy, i.e. the observation's analytic linear-guidance law alone.
    """
    import shutil

    import torch as th
    from stable_baselines3 import PPO

    from orbit_env.envs import OrbitRaisingEnv

    from training.rl.config import TrainConfig
    from training.rl.guidance_policy import CostateGuidancePolicy

    run_dir, out_dir = pathlib.Path(run_dir), pathlib.Path(out_dir)
    config = TrainConfig.load(run_dir / "config.toml")
    model = PPO(CostateGuidancePolicy, OrbitRaisingEnv(**config.env), device="cpu",
                policy_kwargs=dict(config.algo_kwargs.get("policy_kwargs", {})))
    if round_index >= 0:
        model.policy.load_state_dict(th.load(run_dir / DAGGER_DIR / f"policy_round{round_index}.pt"))
    with th.no_grad():  # the exploration a fine-tune from this model starts with
        model.policy.log_std.fill_(float(config.dagger["log_std"]))
    out_dir.mkdir(parents=True, exist_ok=True)
    model.save(str(out_dir / "model.zip"))
    shutil.copy(run_dir / "config.toml", out_dir / "config.toml")
    return out_dir
