"""A Stable-Baselines3 actor-critic whose actor has the structure of the optimal thrust.

For the quadratic cost ``sum |u|^2 dt`` the optimal thrust is ``u = B(x)^T lambda``
(projected onto the thrust bound, which the environment does): the Gauss matrix ``B(x)``
of the current state times a multiplier ``lambda`` that varies slowly along the transfer.
The guidance observation of ``orbit_env/OrbitRaisingGuidance-v0`` carries ``B`` (scaled, entries
16-33), so the actor here is

    lambda = lambda^ + MLP(observation without B and the fast angle)   # (6,)
    mean action = B~^T lambda                                           # (3,)

where ``lambda^`` (entries 48-53) are the multipliers of the observation's analytic
linear-guidance law. The network only has to learn the smooth, slowly varying correction
that makes the multiplier optimal, not the once-per-revolution modulation of the thrust
direction; its last layer starts at zero, so an untrained policy flies the analytic law. The critic is an ordinary MLP on
the whole observation. The class is a plain :class:`ActorCriticPolicy` otherwise: PPO
trains and fine-tunes it, and ``PPO.load`` restores it (this module imports neither the
optimiser nor anything beyond torch and SB3).

Inputs of the multiplier network are standardised by fixed buffers ``input_shift`` and
``input_scale`` (set from data with :meth:`CostateGuidancePolicy.set_input_normalization`,
saved with the weights), so no ``VecNormalize`` is needed (it would distort ``B~``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from orbit_env.envs.guidance import GUIDANCE_SIZE, MULTIPLIERS, SENSITIVITY

#: Observation entries the multiplier network does not see: ``cos L, sin L`` (the fast
#: angle) and the sensitivity block (it enters through the product instead).
EXCLUDED = (5, 6) + tuple(range(SENSITIVITY, SENSITIVITY + 18))
MULTIPLIER_INPUTS = tuple(j for j in range(GUIDANCE_SIZE) if j not in EXCLUDED)
N_MULTIPLIERS = 6
TIME_TO_GO = 15  # observation entry: fraction of the time of flight left


def _mlp(sizes: list[int], activation: type[nn.Module], last_activation: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for j in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[j], sizes[j + 1]))
        if j < len(sizes) - 2 or last_activation:
            layers.append(activation())
    return nn.Sequential(*layers)


class CostateExtractor(nn.Module):
    """``forward_actor``: ``B~^T lambda`` ``(batch, 3)``; ``forward_critic``: MLP latent.

    Args:
        feature_dim: Observation length (must be the guidance layout's, ``GUIDANCE_SIZE``).
        pi_arch: Hidden sizes of the multiplier network.
        vf_arch: Hidden sizes of the critic (its last is ``latent_dim_vf``).
        activation_fn: Hidden activation.
        correction_fade: Fraction of the time of flight at the end over which the learned
            correction fades linearly to zero (0: no fade), so that the analytic law alone
            flies the end of the transfer, where its feedback meets the tolerances.
    """

    def __init__(self, feature_dim: int, pi_arch: list[int], vf_arch: list[int],
                 activation_fn: type[nn.Module], correction_fade: float = 0.0) -> None:
        super().__init__()
        if not 0.0 <= float(correction_fade) <= 1.0:
            raise ValueError(f"correction_fade must be in [0, 1], got {correction_fade!r}")
        self.correction_fade = float(correction_fade)
        if feature_dim != GUIDANCE_SIZE:
            raise ValueError(
                f"CostateGuidancePolicy needs the guidance observation ({GUIDANCE_SIZE} entries, "
                f"orbit_env/OrbitRaisingGuidance-v0), got {feature_dim}")
        self.register_buffer("inputs", th.tensor(MULTIPLIER_INPUTS, dtype=th.long))
        self.register_buffer("input_shift", th.zeros(len(MULTIPLIER_INPUTS)))
        self.register_buffer("input_scale", th.ones(len(MULTIPLIER_INPUTS)))
        self.multiplier_net = _mlp([len(MULTIPLIER_INPUTS), *pi_arch, N_MULTIPLIERS], activation_fn, False)
        last = self.multiplier_net[-1]
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.value_net = _mlp([feature_dim, *vf_arch], activation_fn, True)
        self.latent_dim_pi = 3
        self.latent_dim_vf = vf_arch[-1]

    def multipliers(self, features: th.Tensor) -> th.Tensor:
        """``lambda`` ``(batch, 6)`` for guidance observations ``(batch, GUIDANCE_SIZE)``."""
        x = (features[:, self.inputs] - self.input_shift) / self.input_scale
        correction = self.multiplier_net(x)
        if self.correction_fade > 0.0:
            correction = correction * th.clamp(features[:, TIME_TO_GO:TIME_TO_GO + 1] / self.correction_fade, 0.0, 1.0)
        return features[:, MULTIPLIERS:MULTIPLIERS + N_MULTIPLIERS] + correction

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        sens = features[:, SENSITIVITY:SENSITIVITY + 18].reshape(-1, N_MULTIPLIERS, 3)
        return th.einsum("bj,bjd->bd", self.multipliers(features), sens)

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return self.value_net(features)

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)


class CostateGuidancePolicy(ActorCriticPolicy):
    """:class:`ActorCriticPolicy` with the ``B~^T lambda`` actor (see the module docstring).

    ``net_arch`` is ``dict(pi=[...], vf=[...])`` (or a list used for both); the action head
    is the identity (fixed), so the Gaussian's mean is ``B~^T lambda`` itself.
    ``correction_fade``: see :class:`CostateExtractor`.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, lr_schedule: Any,
                 net_arch: list[int] | dict[str, list[int]] | None = None, correction_fade: float = 0.0,
                 **kwargs: Any) -> None:
        kwargs.setdefault("ortho_init", False)
        self.correction_fade = correction_fade
        super().__init__(observation_space, action_space, lr_schedule, net_arch=net_arch, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["correction_fade"] = self.correction_fade
        return data

    def _build_mlp_extractor(self) -> None:
        arch = self.net_arch if self.net_arch is not None else [256, 256]
        if isinstance(arch, dict):
            pi, vf = list(arch.get("pi", [256, 256])), list(arch.get("vf", [256, 256]))
        else:
            pi, vf = list(arch), list(arch)
        self.mlp_extractor = CostateExtractor(self.features_dim, pi, vf, self.activation_fn, self.correction_fade)

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        with th.no_grad():
            self.action_net.weight.copy_(th.eye(3))
            self.action_net.bias.zero_()
        self.action_net.requires_grad_(False)

    def set_input_normalization(self, observations: np.ndarray) -> None:
        """Sets the multiplier network's input standardisation from observations ``(n, GUIDANCE_SIZE)``."""
        obs = np.asarray(observations, dtype=np.float64)[:, list(MULTIPLIER_INPUTS)]
        shift = obs.mean(axis=0)
        scale = np.maximum(obs.std(axis=0), 1e-6)
        ext = self.mlp_extractor
        ext.input_shift.copy_(th.as_tensor(shift, dtype=th.float32))
        ext.input_scale.copy_(th.as_tensor(scale, dtype=th.float32))

    def shrink_correction(self, factor: float) -> None:
        """Multiplies the learned multiplier correction by ``factor`` in ``[0, 1]`` (0: the analytic law)."""
        if not 0.0 <= float(factor) <= 1.0:
            raise ValueError(f"factor must be in [0, 1], got {factor!r}")
        last = self.mlp_extractor.multiplier_net[-1]
        with th.no_grad():
            last.weight.mul_(float(factor))
            last.bias.mul_(float(factor))

    def mean_actions(self, observations: th.Tensor) -> th.Tensor:
        """The deterministic action ``(batch, 3)`` (before the environment's norm bound)."""
        features = self.extract_features(observations)
        return self.action_net(self.mlp_extractor.forward_actor(features))
