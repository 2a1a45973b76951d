"""A native batched orbit-raising vector environment: all spacecraft in one compiled call."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..dynamics import STATE_SIZE
from ..propagate import terminal_error
from ..score import score_error
from ..sampler import ScenarioSampler
from ..scenario import Scenario
from ..stage_map import PARALLEL_BATCH_THRESHOLD
from . import kernels as K
from .episode import (check_scenario, configure, cost_scale, episode_setup, is_success, stage_costs,
                      terminal_penalty)
from .orbit_raising import action_space, check_action, observation_space
from .vector_info import add_masked, object_array

_REASON_NAMES = np.array([K.END_REASONS[c] for c in sorted(K.END_REASONS)], dtype=object)
_AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)

#: The most sub-environments one :class:`OrbitRaisingVectorEnv` takes. Its buffers grow by
#: about 1 kB per spacecraft (tens of MB at this bound), far beyond the batches that pay
#: (the benchmarks stop gaining well below it); a larger count is a mistake (``10**12``
#: would otherwise fail with a bare ``MemoryError`` while allocating).
MAX_NUM_ENVS = 65_536


def check_seeds(seed: Any, n: int) -> list[int | None]:
    """The per-sub-environment seeds of ``reset(seed=...)``, or a ``ValueError`` saying what is wrong.

    ``seed`` is ``None``, one integer ``>= 0`` (sub-environment ``i`` gets ``seed + i``) or a
    sequence of ``n`` entries, each ``None`` or an integer ``>= 0``.
    """
    def is_int(value: Any) -> bool:
        return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))

    if seed is None:
        return [None] * n
    if is_int(seed):
        if seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed}")
        return [int(seed) + i for i in range(n)]
    if isinstance(seed, (str, bytes)) or not isinstance(seed, (list, tuple, np.ndarray)):
        raise ValueError(f"seed must be None, an integer >= 0 or a list of num_envs={n} such seeds, "
                         f"got {seed!r} ({type(seed).__name__})")
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be None, an integer >= 0 or a list of num_envs={n} seeds, "
                         f"got a list of {len(seeds)}")
    for i, value in enumerate(seeds):
        if value is not None and not (is_int(value) and value >= 0):
            raise ValueError(f"seed[{i}] must be None or an integer >= 0, got {value!r}")
    return [None if value is None else int(value) for value in seeds]


def check_num_envs(num_envs: Any) -> int:
    """``int(num_envs)``, or a ``ValueError`` naming ``num_envs`` unless it is an integer
    (Python or NumPy, not a bool) in ``[1, MAX_NUM_ENVS]``."""
    if (isinstance(num_envs, (bool, np.bool_)) or not isinstance(num_envs, (int, np.integer))
            or not 1 <= num_envs <= MAX_NUM_ENVS):
        raise ValueError(f"num_envs must be an integer in [1, {MAX_NUM_ENVS}] (MAX_NUM_ENVS), got {num_envs!r}")
    return int(num_envs)


@dataclass
class StepArrays:
    """One step of every spacecraft, before any autoreset (arrays over the batch, ``N``).

    Attributes:
        obs: Observations ``(N, obs_dim)`` float32.
        rewards: ``(N,)`` float64.
        terminated, truncated: ``(N,)`` bool (``truncated``: the ``max_episode_steps`` limit).
        cost_N2s: Episode cost so far ``(N,)`` [N^2 s].
        elements: Osculating elements ``(N, 6)`` (``a_km, e, i_deg, raan_deg, argp_deg, nu_deg``).
        thrust_N: Commanded thrust ``(N, 3)`` [N], TNH (the thrust applied is it times the
            sunlit fraction along the stage).
        sunlit_fraction: ``(N,)`` the sunlit fraction at the end of the stage (1 without a
            shadow).
        end_reason: ``(N,)`` object array of ``str``.
        end_code: ``(N,)`` the same as :data:`orbit_env.envs.kernels.END_REASONS` codes.
        terminal_error: ``(N, 6)`` Keplerian, valid where ``terminated`` (zero elsewhere).
        score_error: ``(N, 6)`` (:func:`orbit_env.score.score_error`), valid where
            ``terminated`` (zero elsewhere).
        is_success: ``(N,)`` bool, false where not ``terminated``.
        n_terminated: The number of terminated sub-environments.
    """

    obs: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    cost_N2s: np.ndarray
    elements: np.ndarray
    thrust_N: np.ndarray
    sunlit_fraction: np.ndarray
    end_reason: np.ndarray
    end_code: np.ndarray
    terminal_error: np.ndarray
    score_error: np.ndarray
    is_success: np.ndarray
    n_terminated: int


class OrbitRaisingVectorEnv(VectorEnv):
    """``num_envs`` independent copies of :class:`OrbitRaisingEnv`, stepped together.

    Same spaces, rewards, episode ends and keyword arguments as
    :class:`orbit_env.envs.OrbitRaisingEnv` (see its docstring), batched on the first axis.
    Made by ``gymnasium.make_vec("orbit_env/OrbitRaising-v0", num_envs=N,
    vectorization_mode="vector_entry_point", **kwargs)``; one ``step`` integrates every
    spacecraft in a single numba call.

    It behaves as ``gymnasium.vector.SyncVectorEnv`` of ``gymnasium.make(env_id, **kwargs)``
    with the same seeds and actions: same observations, rewards, ``terminated`` /
    ``truncated``, info keys, ``_key`` masks and dtypes (``tests/test_vector_env.py`` steps
    both side by side). In particular:

    * ``reset(seed=s)`` seeds sub-environment ``i`` with ``s + i`` (a list of seeds is taken
      as is); with a ``sampler``, sub-environment ``i`` draws its scenarios from its own
      generator, as the ``i``-th single environment would. ``options`` go to every
      sub-environment; ``options["reset_mask"]`` (bool ``(N,)``) resets only those marked.
    * ``max_episode_steps`` truncates as ``gymnasium.wrappers.TimeLimit`` does.
    * ``autoreset_mode`` (``metadata["autoreset_mode"]``): ``NEXT_STEP`` (default; the step
      after an end resets that sub-environment, ignores its action and returns its reset
      observation and info with reward 0) or ``SAME_STEP`` (the ending step returns the
      reset observation and info, the last ones in ``info["final_obs"]`` /
      ``info["final_info"]``).
    * ``info`` at reset: ``cost_N2s`` ``(N,)``, ``elements`` ``(N, 6)``, ``scenario``
      ``(N,)`` object; at a step also ``thrust_N`` ``(N, 3)``, ``sunlit_fraction`` ``(N,)`` and
      ``end_reason`` ``(N,)``
      object, and where an episode terminated ``terminal_error`` ``(N, 6)``,
      ``score_error`` ``(N, 6)`` and ``is_success`` ``(N,)``; every key ``k`` with its mask ``_k``, zero / ``None`` where
      the mask is false.

    Differences: no rendering, and every scenario must keep the first one's ``n_substeps``
    (one kernel call per step); both are refused with ``ValueError``. ``autoreset_mode``
    and ``parallel`` are keywords of this class only (``make_vec(..., autoreset_mode=...)``
    in this mode; ``SyncVectorEnv`` takes its mode from ``vector_kwargs``).

    ## Threads

    ``parallel=False`` (default) steps the batch in one thread: faster than
    ``SyncVectorEnv`` at every batch size, loaded machine or not (1.3-11x from 1 to 1024
    spacecraft, ``benchmarks/RESULTS.md``). ``parallel=True`` uses numba's threaded kernel
    from 64 spacecraft on. It only pays on an otherwise idle machine (0.84M spacecraft-steps/s
    at 64 on 2 idle cores); when other processes hold cores, its threads wait for each other
    at every step and it fell to 3-90k spacecraft-steps/s, below ``SyncVectorEnv`` up to 256
    spacecraft (``benchmarks/env_speed.py`` shows both, idle and with a busy loop beside).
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
        cost: str = "energy",
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        parallel: bool = False,
    ) -> None:
        check_num_envs(num_envs)
        if render_mode is not None:
            raise ValueError("the native vector environment does not render; use render_mode=None")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer))
            or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in _AUTORESET_MODES:
            raise ValueError(f"autoreset_mode must be one of {[m.value for m in _AUTORESET_MODES]}, got {autoreset_mode!r}")
        if not isinstance(parallel, bool):
            raise ValueError(f"parallel must be a bool, got {parallel!r}")
        self.options, base, sampler = configure(
            scenario, sampler, elements, rendezvous, terminal_weight, failure_penalty, success_tolerance,
            min_perigee_altitude_km, max_eccentricity, observation, cost,
        )
        self.num_envs = int(num_envs)
        self.render_mode = None
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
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
        self._stage_s = np.ones(n)
        self._obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._autoreset = np.zeros(n, dtype=bool)
        self._parallel = parallel and n >= PARALLEL_BATCH_THRESHOLD
        self._started = False

    # ------------------------------------------------------------------------------ core
    def sub_env_rng(self, index: int) -> np.random.Generator:
        """Sub-environment ``index``'s generator (its ``np_random``: draws its scenarios)."""
        if self._rngs[index] is None:
            self._rngs[index], _ = seeding.np_random()
        return self._rngs[index]

    def reset_sub_envs(
        self, index: np.ndarray, seeds: Sequence[int | None] | None = None,
        options: Sequence[dict[str, Any] | None] | None = None,
    ) -> dict[str, Any]:
        """Resets the sub-environments ``index`` as ``OrbitRaisingEnv.reset`` would each.

        Args:
            index: Sub-environment indices ``(k,)``.
            seeds: ``None`` or one seed (or ``None``) per index.
            options: ``None`` or one reset-options dict (or ``None``) per index.

        Returns:
            Their reset infos as arrays over ``index``: ``cost_N2s`` ``(k,)``, ``elements``
            ``(k, 6)``, ``scenario`` ``(k,)`` object. Their observations are in ``self._obs``.
        """
        index = np.asarray(index, dtype=np.int64)
        picked = []
        for j, b in enumerate(index):
            seed = None if seeds is None else seeds[j]
            if seed is not None:
                self._rngs[b], _ = seeding.np_random(seed)
            opts = {} if options is None or options[j] is None else options[j]
            unknown = set(opts) - {"scenario"}
            if unknown:
                raise ValueError(f"reset options may only contain 'scenario', got {sorted(unknown)}")
            if "scenario" in opts:
                s = check_scenario(opts["scenario"], self.options)
                if s.n_substeps != self.scenarios[0].n_substeps:
                    raise ValueError("a reset scenario must keep n_substeps (one kernel call per step)")
            elif self.sampler is not None:
                s = check_scenario(self.sampler.sample(self.sub_env_rng(b)), self.options)
            else:
                s = self.scenarios[b]
            picked.append(s)
        for b, s in zip(index, picked):  # the states change only once every option is valid
            self.scenarios[b] = s
            self._state[b], self._params[b], self._targets[b] = episode_setup(s, self.options)
            self._cost_scale[b] = cost_scale(s, self.options)
            self._stage_s[b] = s.stage_duration_s
        self._steps[index] = 0
        self._cost_N2s[index] = 0.0
        self._autoreset[index] = False
        obs = np.empty((len(index), self._buf.obs.shape[1]))
        elements = np.empty((len(index), 6))
        K.observe_batch(self._state[index], self._params[index], self._steps[index], self.options.element_code,
                        obs, elements)
        self._obs[index] = obs
        self._started = True
        return {"cost_N2s": np.zeros(len(index)), "elements": elements, "scenario": object_array(picked)}

    def observations(self) -> np.ndarray:
        """A copy of every sub-environment's latest observation ``(N, obs_dim)`` float32."""
        return self._obs.copy()

    def states(self) -> np.ndarray:
        """A copy of every spacecraft's state ``(N, 7)``: adimensional elements of
        ``elements`` (the scenario's reference quantities) and mass. :meth:`step_arrays`
        steps every spacecraft, an ended one too, until its sub-environment is reset."""
        return self._state.copy()

    def step_arrays(self, actions: np.ndarray) -> StepArrays:
        """Steps every spacecraft once (no autoreset: the caller resets the ended ones)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = check_action(actions, (self.num_envs,))
        buf = self._buf
        K.step_batch(self._state, a, self._params, self._steps, self.scenarios[0].n_substeps,
                     self.options.element_code, buf, self._parallel)
        self._state[:] = buf.x
        self._steps += 1
        self._cost_N2s += buf.stage_cost_N2s
        codes = buf.codes
        rewards = -stage_costs(buf.stage_cost_N2s, buf.thrust_N, self._stage_s, self.options) / self._cost_scale
        terminated = codes != K.RUNNING
        err = np.zeros((self.num_envs, 6))
        score = np.zeros((self.num_envs, 6))
        success = np.zeros(self.num_envs, dtype=bool)
        n_terminated = int(np.count_nonzero(terminated))
        if n_terminated:
            ended = np.flatnonzero(terminated)
            err[ended] = terminal_error(buf.elements_phys[ended], self._targets[ended])
            score[ended] = score_error(buf.elements_phys[ended], self._targets[ended], err[ended])
            rewards[ended] -= terminal_penalty(score[ended], self.options)
            rewards[ended] -= self.options.failure_penalty * (codes[ended] != K.FINAL_TIME)
            success[ended] = is_success(score[ended], codes[ended], self.options)
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = self._steps >= self.max_episode_steps
        obs = buf.obs.astype(np.float32)
        self._obs[:] = obs
        return StepArrays(
            obs=obs, rewards=rewards, terminated=terminated, truncated=truncated,
            cost_N2s=self._cost_N2s.copy(), elements=buf.elements_phys.copy(), thrust_N=buf.thrust_N.copy(),
            sunlit_fraction=buf.sunlit.copy(),
            end_reason=_REASON_NAMES[codes], end_code=codes.copy(), terminal_error=err, score_error=score, is_success=success, n_terminated=n_terminated,
        )

    # ------------------------------------------------------------------------------ Gymnasium API
    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        seeds = check_seeds(seed, self.num_envs)
        n = self.num_envs
        super().reset(seed=int(seed) if isinstance(seed, (int, np.integer)) else None)
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,) and mask.any()):
            raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({n},) with a True entry, "
                             f"got {mask!r}")
        index = np.flatnonzero(mask)
        part = self.reset_sub_envs(index, [seeds[b] for b in index], [options] * len(index))
        info: dict[str, Any] = {}
        for key, values in part.items():
            full = np.full((n,) + values.shape[1:], None, dtype=object) if values.dtype == object \
                else np.zeros((n,) + values.shape[1:], dtype=values.dtype)
            full[index] = values
            add_masked(info, key, full, mask)
        return self.observations(), info

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        n = self.num_envs
        pending = self._autoreset.copy()
        n_pending = int(np.count_nonzero(pending))
        r = self.step_arrays(actions)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            # Ended last step: reset now; what the kernel just computed for them is discarded.
            reset, n_reset = pending, n_pending
            stepped = ~pending
            if n_pending:
                r.rewards[pending] = 0.0
                r.terminated &= stepped
                r.truncated &= stepped
        else:
            reset = r.terminated | r.truncated
            n_reset = int(np.count_nonzero(reset))
            stepped = ~reset
        info: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.SAME_STEP and n_reset:
            add_masked(info, "final_obs", object_array(list(r.obs)), reset, n_reset)
            final: dict[str, Any] = {}
            add_masked(final, "cost_N2s", r.cost_N2s, reset, n_reset)
            add_masked(final, "elements", r.elements, reset, n_reset)
            self._step_info(final, r, reset, n_reset)
            info["final_info"], info["_final_info"] = final, reset.copy()
        cost, elements = r.cost_N2s, r.elements
        scenarios = np.full(n, None, dtype=object)
        if n_reset:
            index = np.flatnonzero(reset)
            part = self.reset_sub_envs(index)
            cost[index] = part["cost_N2s"]
            elements[index] = part["elements"]
            scenarios[index] = part["scenario"]
        everyone = np.ones(n, dtype=bool)
        add_masked(info, "cost_N2s", cost, everyone, n, copy=False)
        add_masked(info, "elements", elements, everyone, n, copy=False)
        add_masked(info, "scenario", scenarios, reset, n_reset, copy=False)
        self._step_info(info, r, stepped, n - n_reset)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = r.terminated | r.truncated
        return self.observations(), r.rewards, r.terminated, r.truncated, info

    @staticmethod
    def _step_info(info: dict[str, Any], r: StepArrays, mask: np.ndarray, count: int) -> None:
        """``thrust_N``, ``end_reason`` and the end entries of the sub-environments ``mask``
        (``count`` of them) that stepped."""
        add_masked(info, "thrust_N", r.thrust_N, mask, count, copy=False)
        add_masked(info, "sunlit_fraction", r.sunlit_fraction, mask, count, copy=False)
        add_masked(info, "end_reason", r.end_reason, mask, count, copy=False)
        if r.n_terminated:
            ended = mask & r.terminated
            count = int(np.count_nonzero(ended))
            add_masked(info, "terminal_error", r.terminal_error, ended, count)
            add_masked(info, "score_error", r.score_error, ended, count)
            add_masked(info, "is_success", r.is_success, ended, count)
