"""Behaviour cloning: DDP closed-loop controls into an SB3 policy network, before RL.

The demonstrations are DART-style: the expert (:class:`training.experts.ddp_policy.DDPPolicy`,
closed loop) is rolled out with Gaussian noise added to the *executed* action, and every
visited state is labelled with the expert's noise-free action there. The data so covers
states just off the optimal path, where a cloned policy drifts to, labelled with the
feedback that brings it back.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from orbit_env.envs import OrbitRaisingEnv


def collect_demonstrations(references: Sequence[Any], env_kwargs: dict[str, Any], *,
                           rollouts_per_reference: int = 2, action_noise: float = 0.05,
                           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(observations (N, 16), expert actions (N, 3))``, float32, from noisy expert rollouts.

    The first rollout of each reference is noise-free; the others add ``N(0,
    action_noise^2)`` per component (action units, i.e. fractions of ``u_max``).
    """
    from training.experts.ddp_policy import DDPPolicy

    if not action_noise >= 0.0:
        raise ValueError(f"action_noise must be >= 0, got {action_noise!r}")
    rng = np.random.default_rng(seed)
    obs_rows, act_rows = [], []
    for ref in references:
        env = OrbitRaisingEnv(scenario=ref.scenario, **env_kwargs)
        expert = DDPPolicy(ref, mode="closed_loop")
        for r in range(rollouts_per_reference):
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
            done = False
            while not done:
                action, _ = expert.predict(obs)
                obs_rows.append(obs)
                act_rows.append(action)
                executed = action + (rng.normal(0.0, action_noise, 3) if r > 0 else 0.0)
                obs, _, done, _, _ = env.step(executed)
    return np.asarray(obs_rows, dtype=np.float32), np.asarray(act_rows, dtype=np.float32)


def imitation_loss(policy, obs_normalized: np.ndarray, actions: np.ndarray, batch: int = 8192) -> float:
    """Mean squared error between the policy's mean action and the expert's."""
    import torch

    total = 0.0
    with torch.no_grad():
        for i in range(0, len(actions), batch):
            o = torch.as_tensor(obs_normalized[i:i + batch])
            mean = policy.get_distribution(o).distribution.mean
            total += float(((mean - torch.as_tensor(actions[i:i + batch])) ** 2).sum())
    return total / actions.size


def clone(policy, obs_normalized: np.ndarray, actions: np.ndarray, *, epochs: int, batch_size: int,
          learning_rate: float, seed: int = 0) -> list[float]:
    """Fits the policy's mean action to ``actions`` by Adam on the MSE; per-epoch losses."""
    import torch

    gen = torch.Generator().manual_seed(seed)
    obs_t = torch.as_tensor(obs_normalized)
    act_t = torch.as_tensor(actions)
    params = [p for name, p in policy.named_parameters() if not name.startswith(("value_net", "log_std"))]
    opt = torch.optim.Adam(params, lr=learning_rate)
    losses = []
    policy.set_training_mode(True)
    for _ in range(epochs):
        perm = torch.randperm(len(act_t), generator=gen)
        epoch_loss = 0.0
        for i in range(0, len(perm), batch_size):
            idx = perm[i:i + batch_size]
            mean = policy.get_distribution(obs_t[idx]).distribution.mean
            loss = ((mean - act_t[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            epoch_loss += float(loss.detach()) * len(idx)
        losses.append(epoch_loss / len(perm))
    policy.set_training_mode(False)
    return losses


def pretrain_from_references(model, vec_normalize, references: Sequence[Any], config, progress: bool = True
                             ) -> dict[str, Any]:
    """Clones the references into ``model.policy`` (PPO) and seeds ``vec_normalize``'s statistics.

    The observation statistics of the ``VecNormalize`` wrapper are set from the
    demonstrations, so the cloned network sees the inputs it will see during RL.

    Returns:
        A record: samples, epochs, imitation loss before and after, per-epoch losses.
    """
    import torch

    bc = config.bc
    obs, actions = collect_demonstrations(references, config.env, seed=config.seed,
                                          rollouts_per_reference=bc["rollouts_per_reference"],
                                          action_noise=bc["action_noise"])
    if vec_normalize.norm_obs:
        vec_normalize.obs_rms.mean = obs.mean(axis=0).astype(np.float64)
        vec_normalize.obs_rms.var = obs.var(axis=0).astype(np.float64)
        vec_normalize.obs_rms.count = float(len(obs))
    obs_n = vec_normalize.normalize_obs(obs).astype(np.float32)
    before = imitation_loss(model.policy, obs_n, actions)
    losses = clone(model.policy, obs_n, actions, epochs=bc["epochs"], batch_size=bc["batch_size"],
                   learning_rate=bc["learning_rate"], seed=config.seed)
    after = imitation_loss(model.policy, obs_n, actions)
    with torch.no_grad():
        model.policy.log_std.fill_(float(bc["log_std"]))
    if progress:
        print(f"behaviour cloning: {len(actions)} samples, MSE {before:.3e} -> {after:.3e}")
    return {"samples": int(len(actions)), "epochs": bc["epochs"], "loss_before": before,
            "loss_after": after, "epoch_losses": losses}
