"""Potential-based reward shaping for the orbit-raising environments.

``PotentialShaping(env, potential, gamma)`` adds ``F = gamma * Phi(s') - Phi(s)`` to every
reward, with ``Phi(s') = 0`` when the episode terminates (Ng, Harada & Russell 1999): the
shaped return of any episode is the unshaped return minus ``Phi(s_0)``, so the optimal
policy is unchanged, while the dense term tells a learner at every stage whether it is
getting closer to the target. Truncation (a time limit) is not termination: there the
potential of the state reached is used.

The default potential, :func:`error_potential`, is minus the scaled distance to the target
read from the observation's error entries (7-11: ``a, f, g, h, k``; 12-13: the sine and
cosine of the true-longitude error), in the units of the environment's terminal penalty.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

#: Weights of :func:`error_potential` on the observation's error entries 7-11 (scaled as
#: the observation: ``10 da / a_target`` and ``10`` times the MEE errors).
ERROR_WEIGHTS = np.array([1.0, 1.0, 1.0, 1.0, 1.0])


def error_potential(observation: np.ndarray, phase_weight: float = 1.0) -> float:
    """``-(sum_j w_j |obs[7 + j]| + phase_weight (1 - cos dL))``: 0 at the target, negative elsewhere.

    ``phase_weight`` weighs the true-longitude error (``obs[13]`` is its cosine); use 0 when
    the true anomaly is not a target (``rendezvous=False``).
    """
    obs = np.asarray(observation, dtype=np.float64)
    return -float(np.dot(ERROR_WEIGHTS, np.abs(obs[7:12])) + phase_weight * (1.0 - obs[13]))


class PotentialShaping(gym.Wrapper):
    """Adds ``gamma * Phi(s') - Phi(s)`` to the reward (``Phi(s') = 0`` on termination).

    Args:
        env: An orbit-raising environment (or any env whose observation ``potential`` reads).
        potential: ``Phi(observation) -> float``; default :func:`error_potential`.
        gamma: Discount of the learner (the shaping leaves its optimal policy unchanged
            only for this discount), in ``(0, 1]``.
        scale: Multiplies ``Phi`` (> 0).

    ``info["shaping"]`` holds the term added at each step.
    """

    def __init__(self, env: gym.Env, potential: Callable[[np.ndarray], float] | None = None,
                 gamma: float = 0.99, scale: float = 1.0) -> None:
        super().__init__(env)
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be a number in (0, 1], got {gamma!r}")
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
        self.potential = potential or error_potential
        self.gamma = float(gamma)
        self.scale = float(scale)
        self._phi = 0.0

    def _phi_of(self, observation: np.ndarray) -> float:
        value = self.scale * float(self.potential(observation))
        if not np.isfinite(value):
            raise ValueError(f"the potential must be finite, got {value!r}")
        return value

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._phi = self._phi_of(obs)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        phi_next = 0.0 if terminated else self._phi_of(obs)
        shaping = self.gamma * phi_next - self._phi
        self._phi = phi_next
        info = dict(info)
        info["shaping"] = shaping
        return obs, float(reward) + shaping, terminated, truncated, info

    @property
    def last_potential(self) -> SupportsFloat:
        """``Phi`` of the last observation (0 after termination)."""
        return self._phi
