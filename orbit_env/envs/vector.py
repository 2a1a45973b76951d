"""A native batched orbit-raising vector environment: all spacecraft in one compiled call."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..dynamics import STATE_SIZE
from ..sampler import ScenarioSampler
from ..scenario import Scenario
from ..stage_map import PARALLEL_BATCH_THRESHOLD
from . import kernels as K
from ..propagate import terminal_error
from .episode import check_scenario, configure, episode_setup, is_success, terminal_penalty
from .orbit_raising import action_space, check_action, observation_space


_REASON_NAMES = np.array([K.END_REASONS[c] for c in sorted(K.END_REASONS)])


class OrbitRaisingVectorEnv(VectorEnv):
    """``num_envs`` independent copies of :class:`OrbitRaisingEnv`, stepped together.

    Same spaces, rewards, episode ends and keyword arguments as
    :class:`orbit_env.envs.OrbitRaisingEnv` (see its docstring), batched on the first axis.
    Made by ``gymnasium.make_vec("orbit_env/OrbitRaising-v0", num_envs=N,
    vectorization_mode="vector_entry_point", **kwargs)``. One ``step`` integrates every
    spacecraft in a single numba call (multi-threaded from 64 spacecraft on).

    Autoreset follows Gymnasium's ``NEXT_STEP`` mode: the step after a sub-environment's
    episode ends resets it (a new scenario if ``sampler`` is set), ignores its action and
    returns its first observation with reward 0.

    ``info`` holds ``cost_N2s`` ``(N,)``, ``elements`` ``(N, 6)``, ``thrust_N`` ``(N, 3)``
    and ``end_reason`` ``(N,)``; ``terminal_error`` ``(N, 6)`` and ``is_success`` ``(N,)``
    are valid where the mask ``_terminal_error`` / ``_is_success`` is true (NaN / False
    elsewhere). Rendering is not offered here: render a single environment instead.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: Scenario | None = None,
        elements: str = "mee",
        sampler: ScenarioSampler | None = None,
        rendezvous: bool = True,
        terminal_weight: float = 0.1,
        failure_penalty: float = 10.0,
        success_tolerance: dict[str, float] | None = None,
        min_perigee_altitude_km: float = 100.0,
        max_eccentricity: float = 0.95,
        render_mode: str | None = None,
        observation: str = "standard",
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("the native vector environment does not render; use render_mode=None")
        self.options, base, sampler = configure(
            scenario, sampler, elements, rendezvous, terminal_weight, failure_penalty, success_tolerance,
            min_perigee_altitude_km, max_eccentricity, observation,
        )
        self.num_envs = int(num_envs)
        self.render_mode = None
        if sampler is not None and sampler.base.n_substeps != base.n_substeps:
            raise ValueError("sampler.base.n_substeps must equal scenario.n_substeps (one kernel call per step)")
        self.sampler = sampler
        self.scenarios: list[Scenario] = [base] * self.num_envs
        self.single_action_space = action_space()
        self.single_observation_space = observation_space(self.options.observation_size)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        n = self.num_envs
        self._buf = K.StepBuffers(n, self.options.observation_size)
        self._state = np.empty((n, STATE_SIZE))
        self._params = np.empty((n, K.N_PARAMS))
        self._targets = np.empty((n, 6))
        self._steps = np.zeros(n, dtype=np.int64)
        self._cost_N2s = np.zeros(n)
        self._cost_scale = np.ones(n)
        self._prev_done = np.zeros(n, dtype=bool)
        self._parallel = n >= PARALLEL_BATCH_THRESHOLD
        self._started = False

    def _setup(self, index: np.ndarray, scenario: Scenario | None) -> None:
        for b in index:
            if scenario is not None:
                s = scenario
            elif self.sampler is not None:
                s = check_scenario(self.sampler.sample(self.np_random), self.options)
            else:
                s = self.scenarios[b]
            self.scenarios[b] = s
            self._state[b], self._params[b], self._targets[b] = episode_setup(s, self.options)
            self._cost_scale[b] = s.u_max_N**2 * s.tof_s
        self._steps[index] = 0
        self._cost_N2s[index] = 0.0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"scenario"}
        if unknown:
            raise ValueError(f"reset options may only contain 'scenario', got {sorted(unknown)}")
        scenario = options.get("scenario")
        if scenario is not None:
            check_scenario(scenario, self.options)
            if scenario.n_substeps != self.scenarios[0].n_substeps:
                raise ValueError("a reset scenario must keep n_substeps (one kernel call per step)")
        self._setup(np.arange(self.num_envs), scenario)
        self._prev_done[:] = False
        self._started = True
        K.observe_batch(self._state, self._params, self._steps, self.options.element_code,
                        self._buf.obs, self._buf.elements_phys)
        info = {"cost_N2s": self._cost_N2s.copy(), "elements": self._buf.elements_phys.copy()}
        return self._buf.obs.astype(np.float32), info

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = check_action(actions, (self.num_envs,))
        buf = self._buf
        K.step_batch(self._state, a, self._params, self._steps, self.scenarios[0].n_substeps,
                     self.options.element_code, buf, self._parallel)
        self._state[:] = buf.x
        self._steps += 1
        self._cost_N2s += buf.stage_cost_N2s
        codes = buf.codes.copy()
        rewards = -buf.stage_cost_N2s / self._cost_scale
        terminated = codes != K.RUNNING
        err = np.full((self.num_envs, 6), np.nan)
        success = np.zeros(self.num_envs, dtype=bool)
        if terminated.any():
            ended = np.flatnonzero(terminated)
            err[ended] = terminal_error(buf.elements_phys[ended], self._targets[ended])
            rewards[ended] -= terminal_penalty(err[ended], self.options)
            rewards[ended] -= self.options.failure_penalty * (codes[ended] != K.FINAL_TIME)
            success[ended] = is_success(err[ended], codes[ended], self.options)
        obs = buf.obs
        elements_phys = buf.elements_phys
        thrust = buf.thrust_N.copy()
        cost = self._cost_N2s.copy()
        if self._prev_done.any():
            # NEXT_STEP autoreset: the spacecraft that ended last step start a new episode;
            # what the kernel just computed for them is discarded.
            idx = np.flatnonzero(self._prev_done)
            self._setup(idx, None)
            sub_obs = np.empty((len(idx), self.options.observation_size))
            sub_el = np.empty((len(idx), 6))
            K.observe_batch(self._state[idx], self._params[idx], self._steps[idx], self.options.element_code,
                            sub_obs, sub_el)
            obs[idx] = sub_obs
            elements_phys[idx] = sub_el
            rewards[idx] = 0.0
            terminated[idx] = False
            codes[idx] = K.RUNNING
            err[idx] = np.nan
            success[idx] = False
            thrust[idx] = 0.0
            cost[idx] = 0.0
        ended_mask = terminated.copy()
        info = {
            "cost_N2s": cost,
            "elements": elements_phys.copy(),
            "thrust_N": thrust,
            "end_reason": _REASON_NAMES[codes],
            "terminal_error": err,
            "_terminal_error": ended_mask,
            "is_success": success,
            "_is_success": ended_mask.copy(),
        }
        self._prev_done = terminated
        truncated = np.zeros(self.num_envs, dtype=bool)
        return obs.astype(np.float32), rewards, terminated, truncated, info
