"""Residual learning on top of the DDP closed-loop policy (:class:`ResidualDDPWrapper`).

Under a perturbation the stack is ``ResidualDDPWrapper(PerturbationWrapper(env), references)``
(:class:`orbit_env.wrappers.PerturbationWrapper`): this wrapper chooses the scenario and
passes it down as ``options["scenario"]``, the perturbation wrapper disperses its initial
orbit and corrupts the executed thrust.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ddp_baseline.api import DDPResult
from orbit_env.scenario import Scenario
from orbit_env.envs.episode import clip_norm
from orbit_env.wrappers.perturbation import nominal_source

from training.experts.ddp_policy import DDPPolicy

#: Second word of the wrapper's seed sequence ``default_rng([seed, word])`` (reference draws),
#: independent of the environment's ``np_random`` and of the perturbation wrapper's stream.
REFERENCE_SEED_WORD = 0x5EED_0002


References = Sequence[DDPResult] | Callable[[Scenario], DDPResult]


class ResidualDDPWrapper(gym.Wrapper):
    """Residual learning on top of the DDP closed-loop policy of the episode's scenario.

    The agent's action ``a`` corrects the DDP closed-loop action ``a_ddp``
    (:class:`training.experts.ddp_policy.DDPPolicy`, thrust / ``u_max_N``): the executed action is
    ``a_ddp + residual_scale * clip(a, -1, 1)``, its norm clipped to 1. A zero residual
    therefore replays the DDP closed loop.

    ## Action Space

    ``Box(-1, 1, (3,), float32)``: the residual in units of ``residual_scale * u_max_N``.

    ## Observation Space

    ``Box(-inf, inf, (19,), float32)``: the environment's 16 observations followed by the
    DDP closed-loop action ``a_ddp`` ``(3,)`` for that observation (zeros at the end).

    ## Starting State

    With ``references`` a list of :class:`ddp_baseline.DDPResult`, ``reset()`` draws one
    uniformly (wrapper generator, ``default_rng([seed, REFERENCE_SEED_WORD])`` on
    ``reset(seed=seed)``) and resets the inner environment with ``options={"scenario":
    ref.scenario}``; ``reset(options={"scenario": s})`` uses the reference whose scenario is
    ``s`` (``ValueError`` if none). With ``references`` a callable ``scenario ->
    DDPResult``, the scenario is ``options["scenario"]``, else a draw from the inner
    environment's sampler (wrapper generator), else its scenario. The scenario is passed
    down as ``options["scenario"]``, so a :class:`PerturbationWrapper` below disperses it.

    ## Info

    ``info["ddp_action"]`` ``(3,)`` (the DDP action in the returned observation) at reset and
    each step, ``info["reference"]`` (the :class:`DDPResult`) at reset, and
    ``info["applied_action"]`` ``(3,)`` (the action sent to the inner environment) each step.

    Args:
        env: An orbit-raising environment (possibly wrapped, e.g. by
            :class:`PerturbationWrapper`).
        references: A non-empty list of DDP results or a callable ``scenario -> DDPResult``.
        residual_scale: Scale of the residual, in ``(0, 1]``.
    """

    def __init__(self, env: gym.Env, references: References, residual_scale: float = 0.1) -> None:
        super().__init__(env)
        if isinstance(residual_scale, bool) or not isinstance(residual_scale, (int, float, np.integer, np.floating)):
            raise ValueError(f"residual_scale must be a number in (0, 1], got {residual_scale!r}")
        if not (math.isfinite(residual_scale) and 0.0 < residual_scale <= 1.0):
            raise ValueError(f"residual_scale must be in (0, 1], got {residual_scale!r}")
        self.residual_scale = float(residual_scale)
        if callable(references) and not isinstance(references, DDPResult):
            self._reference_fn: Callable[[Scenario], DDPResult] | None = references
            self._references: list[DDPResult] = []
        else:
            refs = list(references)
            if not refs:
                raise ValueError("references must be a non-empty list of DDPResult or a callable")
            for j, r in enumerate(refs):
                if not isinstance(r, DDPResult):
                    raise ValueError(f"references[{j}] must be a ddp_baseline.DDPResult, got {type(r)!r}")
                if r.scenario.u_max_N is None:
                    raise ValueError(f"references[{j}].scenario.u_max_N is None: the policy needs a thrust bound")
            self._reference_fn = None
            self._references = refs
        self._sampler, self._base_scenario = nominal_source(env)
        inner = env.observation_space
        if not (isinstance(inner, spaces.Box) and inner.shape == (16,)):
            raise ValueError(f"env.observation_space must be Box of shape (16,), got {inner!r}")
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(19,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._ref_rng: np.random.Generator | None = None
        self.policy: DDPPolicy | None = None
        self._obs = np.zeros(19, dtype=np.float32)
        self.reference: DDPResult | None = None

    def _choose(self, options: dict[str, Any]) -> DDPResult:
        if self._reference_fn is None:
            if "scenario" in options:
                for r in self._references:
                    if r.scenario == options["scenario"]:
                        return r
                raise ValueError("options['scenario'] matches none of the references' scenarios")
            return self._references[int(self._ref_rng.integers(len(self._references)))]
        if "scenario" in options:
            scenario = options["scenario"]
        elif self._sampler is not None:
            scenario = self._sampler.sample(self._ref_rng)
        else:
            scenario = self._base_scenario
        ref = self._reference_fn(scenario)
        if not isinstance(ref, DDPResult):
            raise ValueError(f"the references callable must return a DDPResult, got {type(ref)!r}")
        if ref.scenario != scenario:
            raise ValueError("the references callable returned a result of another scenario")
        return ref

    def _observe(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a_ddp, _ = self.policy.predict(obs)
        return np.concatenate([np.asarray(obs, dtype=np.float32), a_ddp]), a_ddp

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._ref_rng = np.random.default_rng([seed, REFERENCE_SEED_WORD])
        elif self._ref_rng is None:
            self._ref_rng = np.random.default_rng(self.env.unwrapped.np_random.integers(2**63))
        options = dict(options or {})
        ref = self._choose(options)
        options["scenario"] = ref.scenario
        obs, info = self.env.reset(seed=seed, options=options)
        # The observation's units follow the scenario actually run (a dispersed initial
        # orbit can change L_ref), the feedback the reference's.
        actual = info.get("scenario", ref.scenario)
        self.reference = ref
        self.policy = DDPPolicy(ref, "closed_loop", observation_scenario=actual)
        out, a_ddp = self._observe(obs)
        self._obs = out
        info["ddp_action"] = a_ddp
        info["reference"] = ref
        return out, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.policy is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be a finite array of shape (3,), got {a!r}")
        a_ddp = self._last_ddp_action()
        if np.any(a != 0.0):
            applied = clip_norm(a_ddp.astype(np.float64) + self.residual_scale * np.clip(a, -1.0, 1.0))
        else:
            # Zero residual: the DDP action unchanged (bit for bit the DDPPolicy episode).
            applied = a_ddp
        obs, reward, terminated, truncated, info = self.env.step(applied)
        out, a_next = self._observe(obs)
        self._obs = out
        info["ddp_action"] = a_next
        info["applied_action"] = np.asarray(applied, dtype=np.float64)
        return out, reward, terminated, truncated, info

    def _last_ddp_action(self) -> np.ndarray:
        return self._obs[16:19]
