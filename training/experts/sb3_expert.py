"""The DDP expert as a Stable-Baselines3 policy, for SB3-based tools that take an expert
policy (e.g. DAgger in ``imitation``).

:class:`ExpertPolicy` wraps a :class:`~training.experts.ddp_policy.DDPPolicy` (or a
:class:`~training.experts.ddp_policy.NominalPolicy`) in a
:class:`stable_baselines3.common.policies.BasePolicy`: it has the environment's observation
and action spaces, SB3's ``predict`` (single observations or batches, numpy in and out) and
``_predict`` / ``forward`` on torch tensors. The actions are the wrapped policy's, bit for
bit: the tensors are converted to numpy at the policy's boundary, never rounded in between.

It has no trainable parameters and cannot be saved with SB3's ``save`` (the DDP solution is
stored with :meth:`ddp_baseline.DDPResult.save`; rebuild the expert from the loaded result).
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy

from orbit_env.envs.orbit_raising import action_space as env_action_space
from orbit_env.envs.orbit_raising import observation_space as env_observation_space

from training.experts.ddp_policy import DDPPolicy, MemorylessPolicy


class ExpertPolicy(BasePolicy):
    """A :class:`~training.experts.ddp_policy.MemorylessPolicy` as an SB3 ``BasePolicy``.

    Args:
        policy: The expert (:class:`DDPPolicy` or :class:`NominalPolicy`) of one scenario.
        observation_space: Default the environment's ``Box(-inf, inf, (16,), float32)``.
        action_space: Default the environment's ``Box(-1, 1, (3,), float32)``.

    Attributes:
        expert: The wrapped policy.
    """

    def __init__(self, policy: MemorylessPolicy, observation_space: spaces.Box | None = None,
                 action_space: spaces.Box | None = None) -> None:
        if not isinstance(policy, MemorylessPolicy):
            raise ValueError(f"policy must be a training.experts.ddp_policy.MemorylessPolicy (DDPPolicy or "
                             f"NominalPolicy), got {type(policy)!r}")
        obs_space = env_observation_space() if observation_space is None else observation_space
        act_space = env_action_space() if action_space is None else action_space
        for name, space, shape in (("observation_space", obs_space, env_observation_space().shape),
                                   ("action_space", act_space, (3,))):
            if not isinstance(space, spaces.Box) or space.shape != shape:
                raise ValueError(f"{name} must be a gymnasium Box of shape {shape}, got {space!r}")
        super().__init__(obs_space, act_space)
        self.expert = policy

    @classmethod
    def from_result(cls, result: Any, mode: str = "closed_loop", **kwargs: Any) -> "ExpertPolicy":
        """The expert of a :class:`ddp_baseline.DDPResult` (``kwargs``: of :class:`DDPPolicy`)."""
        return cls(DDPPolicy(result, mode, **kwargs))

    def __repr__(self) -> str:
        return f"ExpertPolicy({self.expert!r})"

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """Actions ``(n, 3)`` (thrust / ``u_max_N``) for observations ``(n, 16)``.

        ``deterministic`` is ignored: the expert is deterministic.
        """
        obs = observation.detach().cpu().numpy().reshape(-1, self.observation_space.shape[0])
        return th.as_tensor(self.expert.actions(obs), device=observation.device)

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """Same as :meth:`_predict`."""
        return self._predict(obs, deterministic)

    def save(self, path: Any) -> None:
        raise NotImplementedError(
            "ExpertPolicy cannot be saved: save its DDP result (DDPResult.save) and rebuild "
            "it with ExpertPolicy.from_result(DDPResult.load(path))")
