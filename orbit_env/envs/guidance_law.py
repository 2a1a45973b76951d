"""The minimum-energy linear-guidance law of the guidance observation.

The guidance observation (:mod:`orbit_env.envs.guidance`) carries the control sensitivities
``B~`` (entries 16-33, ``(6, 3)`` row-major) and the multipliers ``lambda^`` of the law that
steers the slow elements to the target with the least ``sum |u|^2`` over the time left. Its
action is their product, ``B~^T lambda^``, which the environment projects onto the thrust
ball. It flies the analytic baseline of ``training`` and the optimiser's ``"guidance"`` first
guess (:func:`ddp_baseline.first_guess.guidance_thrust_N`).
"""

from __future__ import annotations

import numpy as np

from .guidance import GUIDANCE_SIZE, MULTIPLIERS, SENSITIVITY
from .kernels import LIGHT_OBS_SIZE


def law_actions(observations: np.ndarray) -> np.ndarray:
    """``nu B~^T lambda^`` ``(..., 3)`` (float64) for guidance observations ``(..., 54)`` (``nu =
    1``) or ``guidance-light`` ones ``(..., 57)`` (``nu``: the sunlit fraction now, entry 54:
    the law commands only the thrust the shadow leaves, which is what its multipliers plan for).

    Raises:
        ValueError: the last axis is neither layout's, or an entry is not finite.
    """
    obs = np.asarray(observations, dtype=np.float64)
    sizes = (GUIDANCE_SIZE, GUIDANCE_SIZE + LIGHT_OBS_SIZE)
    if obs.ndim == 0 or obs.shape[-1] not in sizes:
        raise ValueError(f"observations must have shape (..., n), n in {sizes} (the guidance layouts, "
                         f"orbit_env/OrbitRaisingGuidance-v0 or observation='guidance-light'), got {obs.shape}")
    if not np.all(np.isfinite(obs)):
        raise ValueError("observations must be finite")
    sens = obs[..., SENSITIVITY:SENSITIVITY + 18].reshape(obs.shape[:-1] + (6, 3))
    lam = obs[..., MULTIPLIERS:MULTIPLIERS + 6]
    action = np.einsum("...j,...jd->...d", lam, sens)
    if obs.shape[-1] == GUIDANCE_SIZE:
        return action
    return action * obs[..., GUIDANCE_SIZE:GUIDANCE_SIZE + 1]
