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

Two optional guards keep the correction from extrapolating (a network fitted on one family
of transfers answers anything on another: on retrograde and ten-day transfers the
standardised inputs reach hundreds and the correction many times the law):

* ``trust_radius`` ``r``: the correction is multiplied by
  ``clip(2 - max_j |z_j| / r, 0, 1)``, ``z`` the standardised inputs: whole where every
  input is within ``r`` standard deviations of the training data, none beyond ``2 r``. Off
  the training distribution the policy *is* the analytic law.
* ``correction_bound`` ``c``: a correction whose norm exceeds ``c |lambda^|`` is faded
  out, by ``clip(2 - |correction| / (c |lambda^|), 0, 1)`` (none from ``2 c`` on): the
  correction that acts is never larger than ``c |lambda^|``, and one far larger than any
  seen in training (the symptom of inputs it was not trained on) leaves the law alone.

The guards judge finite inputs only: :meth:`CostateGuidancePolicy.predict` refuses an
observation with a NaN or infinite entry with a ``ValueError`` (the law's own multipliers and
sensitivities are entries of the observation, so nothing is left to fly).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from orbit_env.envs.guidance import GUIDANCE_SIZE, MULTIPLIERS, SENSITIVITY
from orbit_env.validation import is_real

#: Observation entries the multiplier network does not see: ``cos L, sin L`` (the fast
#: angle) and the sensitivity block (it enters through the product instead).
EXCLUDED = (5, 6) + tuple(range(SENSITIVITY, SENSITIVITY + 18))
MULTIPLIER_INPUTS = tuple(j for j in range(GUIDANCE_SIZE) if j not in EXCLUDED)
N_MULTIPLIERS = 6
TIME_TO_GO = 15  # observation entry: fraction of the time of flight left


def _positive_or_none(name: str, value: Any) -> float | None:
    """``float(value)``, ``None`` for ``None``, or a ``ValueError`` naming ``name`` unless it is
    a finite real number > 0 (Python or NumPy; not a bool or a string)."""
    if value is None:
        return None
    if not is_real(value) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0 or None, got {value!r}")
    return float(value)


def _fraction(name: str, value: Any) -> float:
    """``float(value)``, or a ``ValueError`` naming ``name`` unless it is a real number in [0, 1]."""
    if not is_real(value) or not 0.0 <= float(value) <= 1.0:  # NaN fails the comparison
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return float(value)


#: The keyword arguments of :class:`CostateGuidancePolicy` that :func:`check_guard_kwargs` checks.
GUARD_KWARGS = ("correction_fade", "trust_radius", "correction_bound")


def check_guard_kwargs(correction_fade: Any = 0.0, trust_radius: Any = None,
                       correction_bound: Any = None) -> dict[str, float | None]:
    """The correction's fade and guards (:class:`CostateExtractor`), checked, as floats.

    ``correction_fade`` must be a number in ``[0, 1]``; ``trust_radius`` and
    ``correction_bound`` a finite number > 0 or ``None``. NumPy scalars count as numbers;
    booleans and strings do not. The policy and the training configuration's check
    (:class:`training.rl.config.TrainConfig`) both call this.

    Raises:
        ValueError: naming the keyword and what is allowed.
    """
    return {"correction_fade": _fraction("correction_fade", correction_fade),
            "trust_radius": _positive_or_none("trust_radius", trust_radius),
            "correction_bound": _positive_or_none("correction_bound", correction_bound)}


def check_finite_observation(observation: Any) -> None:
    """Refuses a guidance observation (or batch of them) with a NaN or infinite entry.

    Raises:
        ValueError: naming the observation's first non-finite entries (batch row and entry).
    """
    try:
        obs = np.asarray(observation, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"observation must be an array of real numbers, got {type(observation).__name__}") from None
    bad = np.argwhere(~np.isfinite(obs))
    if bad.size:
        where = ", ".join(str(tuple(int(j) for j in b)) if len(b) > 1 else str(int(b[0])) for b in bad[:5])
        raise ValueError(f"observation must be finite, got {bad.shape[0]} NaN or infinite entr"
                         f"{'y' if bad.shape[0] == 1 else 'ies'} (at {where}{', ...' if bad.shape[0] > 5 else ''}): "
                         "the guidance policy cannot act on it, neither its correction nor the analytic law")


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
        trust_radius: ``r > 0`` of the input gate (module docstring), or ``None`` (no gate).
        correction_bound: ``c > 0``: the correction acting is at most ``c`` times the law
            multipliers' norm, faded out beyond (module docstring), or ``None`` (unbounded).
    """

    def __init__(self, feature_dim: int, pi_arch: list[int], vf_arch: list[int],
                 activation_fn: type[nn.Module], correction_fade: float = 0.0,
                 trust_radius: float | None = None, correction_bound: float | None = None) -> None:
        super().__init__()
        guards = check_guard_kwargs(correction_fade, trust_radius, correction_bound)
        self.correction_fade = guards["correction_fade"]
        self.trust_radius = guards["trust_radius"]
        self.correction_bound = guards["correction_bound"]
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
        law = features[:, MULTIPLIERS:MULTIPLIERS + N_MULTIPLIERS]
        # each guard judges the network's own answer, before either fades it, so that one
        # cannot shrink a correction into the range the other would let through
        trust = th.ones_like(correction[:, :1])
        if self.correction_bound is not None:
            # a correction larger than c |law| is one the network was not trained to give: it
            # fades out (to none at 2 c), so what acts is never larger than c |law|
            limit = th.clamp(self.correction_bound * law.norm(dim=1, keepdim=True), min=1e-30)
            ratio = correction.norm(dim=1, keepdim=True) / limit
            trust = trust * th.clamp(2.0 - ratio, 0.0, 1.0)
        if self.trust_radius is not None:
            reach = x.abs().amax(dim=1, keepdim=True) / self.trust_radius
            trust = trust * th.clamp(2.0 - reach, 0.0, 1.0)
        if self.correction_bound is not None or self.trust_radius is not None:
            correction = correction * trust
        return law + correction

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
    ``correction_fade``, ``trust_radius``, ``correction_bound``: see :class:`CostateExtractor`.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, lr_schedule: Any,
                 net_arch: list[int] | dict[str, list[int]] | None = None, correction_fade: float = 0.0,
                 trust_radius: float | None = None, correction_bound: float | None = None,
                 **kwargs: Any) -> None:
        kwargs.setdefault("ortho_init", False)
        guards = check_guard_kwargs(correction_fade, trust_radius, correction_bound)  # before any network
        self.correction_fade = guards["correction_fade"]
        self.trust_radius = guards["trust_radius"]
        self.correction_bound = guards["correction_bound"]
        super().__init__(observation_space, action_space, lr_schedule, net_arch=net_arch, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["correction_fade"] = self.correction_fade
        data["trust_radius"] = self.trust_radius
        data["correction_bound"] = self.correction_bound
        return data

    def _build_mlp_extractor(self) -> None:
        arch = self.net_arch if self.net_arch is not None else [256, 256]
        if isinstance(arch, dict):
            pi, vf = list(arch.get("pi", [256, 256])), list(arch.get("vf", [256, 256]))
        else:
            pi, vf = list(arch), list(arch)
        self.mlp_extractor = CostateExtractor(self.features_dim, pi, vf, self.activation_fn, self.correction_fade,
                                              self.trust_radius, self.correction_bound)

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

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """SB3's :meth:`~stable_baselines3.common.policies.BasePolicy.predict`, after checking
        that every entry of ``observation`` is finite.

        Raises:
            ValueError: ``observation`` has a NaN or infinite entry (named): the law's
                multipliers and sensitivities are part of the observation, so neither the
                guards nor the law can answer it.
        """
        check_finite_observation(observation)
        return super().predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)

    def mean_actions(self, observations: th.Tensor) -> th.Tensor:
        """The deterministic action ``(batch, 3)`` (before the environment's norm bound)."""
        features = self.extract_features(observations)
        return self.action_net(self.mlp_extractor.forward_actor(features))
