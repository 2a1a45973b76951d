"""``linear-guidance``: the analytic law of the guidance observation, as a policy.

The guidance observation (:mod:`orbit_env.envs.guidance`) carries the control sensitivities
``B~`` (entries 16-33, ``(6, 3)`` row-major) and the multipliers ``lambda^`` of its
minimum-energy linear-guidance law (entries 48-53). The law's action is their product,
``B~^T lambda^`` ``(3,)``, projected by the environment onto the thrust ball. It is what the
learned guidance policies correct (they fly it when their correction is zero), so it is
the baseline a learned correction has to beat.

This module imports neither the optimiser nor torch: the law runs on the observation alone.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from orbit_env.envs.guidance_law import law_actions
from orbit_env.validation import check_bool

#: The name the scorer knows the law by (``orbit-raising evaluate --model linear-guidance``).
NAME = "linear-guidance"


class LinearGuidancePolicy:
    """The analytic linear-guidance law as a policy (an :class:`~training.evaluation.evaluate.Agent`).

    Args:
        rendezvous: The episodes it flies score the true anomaly (the law then has its
            phase term; it reads this from the observation, the flag sets the environment
            the scorer builds for it).

    Attributes:
        name: ``"linear-guidance"`` (``"linear-guidance-slow"`` without rendezvous).
        env_kwargs: ``{"observation": "guidance-light", "rendezvous": rendezvous}`` (the
            light entries are 1 without a shadow, so the law's actions are then those of the
            plain guidance layout bit for bit).
    """

    #: ``predict`` takes a batch of observations (the scorer flies many episodes at once).
    predicts_batches = True

    def __init__(self, rendezvous: bool = True) -> None:
        self.rendezvous = check_bool("rendezvous", rendezvous)
        self.name = NAME if self.rendezvous else f"{NAME}-slow"
        self.env_kwargs: dict[str, Any] = {"observation": "guidance-light", "rendezvous": self.rendezvous}

    def __repr__(self) -> str:
        return f"LinearGuidancePolicy(rendezvous={self.rendezvous})"

    def wrap_env(self, env: gym.Env, reference_fn: Any = None) -> gym.Env:
        return env

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """``(action, None)``: the law's action, ``(3,)`` for one observation or ``(n, 3)``
        for a batch, float32 as the action space."""
        return law_actions(observation).astype(np.float32), None
