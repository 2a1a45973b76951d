"""Batched episodes of many scenarios at once, through the native vector environment.

:func:`rollout` flies one episode of each scenario together in one
:class:`~orbit_env.envs.OrbitRaisingVectorEnv` (one compiled call a stage), with a policy that maps a batch of observations to a
batch of actions, and returns everything imitation learning needs: the observations the
policy saw, the physical states behind them, the actions, and the episode outcomes scored
exactly as ``OrbitRaisingEnv`` scores them (``terminal_error``, ``is_success``, cost).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable, Sequence

import numpy as np

from orbit_env.dynamics import STATE_SIZE
from orbit_env.envs import kernels as K
from orbit_env.envs.episode import EpisodeOptions, episode_setup
from orbit_env.envs.vector import OrbitRaisingVectorEnv
from orbit_env.scenario import Scenario

#: ``policy(observations (n, obs_size) float32, stage (n,) int, states (n, 7) physical MEE)
#: -> actions (n, 3)``; learned policies use the observations only, experts the states.
BatchPolicy = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Rollout:
    """One episode per scenario.

    Attributes:
        observations: ``(R, N, obs_size)`` float32, the observation before stage ``k``'s action.
        states: ``(R, N + 1, 7)`` physical MEE states (``p_km, f, g, h, k, L, m_kg``).
        actions: ``(R, N, 3)`` the actions applied (before the norm bound).
        alive: ``(R, N)`` whether stage ``k`` was flown (the episode had not ended before it).
        end_code: ``(R,)`` :data:`orbit_env.envs.kernels.END_REASONS` code.
        terminal_error: ``(R, 6)`` final minus target elements (env units).
        score_error: ``(R, 6)`` the environment's score errors (:mod:`orbit_env.score`).
        success: ``(R,)`` ``info["is_success"]`` of the environment.
        cost_N2s: ``(R,)`` the control cost flown.
    """

    observations: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    alive: np.ndarray
    end_code: np.ndarray
    terminal_error: np.ndarray
    score_error: np.ndarray
    success: np.ndarray
    cost_N2s: np.ndarray


def physical_units(scenarios: Sequence[Scenario]) -> np.ndarray:
    """``(R, 7)`` factors from each scenario's adimensional MEE state to physical units (km, kg)."""
    units = np.ones((len(scenarios), STATE_SIZE))
    units[:, 0] = [s.reference.length_km for s in scenarios]
    units[:, 6] = [s.reference.mass_kg for s in scenarios]
    return units


def rollout(policy: BatchPolicy, scenarios: Sequence[Scenario], options: EpisodeOptions,
            action_noise: Callable[[np.ndarray, int], np.ndarray] | None = None) -> Rollout:
    """Flies one episode of every scenario (all with the same ``n_stages`` and substeps).

    Args:
        policy: Batch policy (see :data:`BatchPolicy`), called once per stage on all episodes.
        scenarios: The episodes' scenarios.
        options: Episode options (observation layout, rendezvous, tolerances).
        action_noise: Optional ``noise(actions, stage) -> actions`` applied before the step
            (e.g. exploration noise for expert demonstrations); the recorded actions are
            the noisy ones.
    """
    scenarios = list(scenarios)
    if options.elements != "mee":
        raise ValueError("rollout works on MEE episodes (options.elements == 'mee')")
    R = len(scenarios)
    n_stages = {s.n_stages for s in scenarios}
    n_sub = {s.n_substeps for s in scenarios}
    if len(n_stages) != 1 or len(n_sub) != 1:
        raise ValueError("rollout needs scenarios with one n_stages and one n_substeps")
    N = n_stages.pop()
    env = OrbitRaisingVectorEnv(R, scenario=scenarios[0], **_env_kwargs(options))
    every = np.arange(R)
    env.reset_sub_envs(every, options=[{"scenario": s} for s in scenarios])
    obs = env.observations()
    x = env.states()
    steps = np.zeros(R, dtype=np.int64)
    out_obs = np.zeros((R, N, options.observation_size), dtype=np.float32)
    out_states = np.empty((R, N + 1, STATE_SIZE))
    out_actions = np.zeros((R, N, 3))
    alive = np.zeros((R, N), dtype=bool)
    running = np.ones(R, dtype=bool)
    end_code = np.full(R, K.RUNNING, dtype=np.int64)
    terminal_err = np.zeros((R, 6))
    score_err = np.zeros((R, 6))
    success = np.zeros(R, dtype=bool)
    cost = np.zeros(R)
    to_phys = physical_units(scenarios)
    out_states[:, 0] = x
    for k in range(N):
        out_obs[:, k] = obs
        actions = np.asarray(policy(obs.copy(), steps.copy(), x * to_phys), dtype=np.float64).reshape(R, 3)
        if action_noise is not None:
            actions = action_noise(actions, k)
        actions = np.where(running[:, None], actions, 0.0)
        out_actions[:, k] = actions
        alive[:, k] = running
        step = env.step_arrays(actions)
        upd = running.copy()
        x[upd] = env.states()[upd]
        obs[upd] = step.obs[upd]
        steps[upd] += 1
        cost[upd] = step.cost_N2s[upd]
        ended = upd & step.terminated
        end_code[ended] = step.end_code[ended]
        terminal_err[ended] = step.terminal_error[ended]
        score_err[ended] = step.score_error[ended]
        success[ended] = step.is_success[ended]
        running &= ~ended
        out_states[:, k + 1] = x
        if not running.any():
            out_states[:, k + 2:] = x[:, None]
            break
        if ended.any():  # an ended spacecraft coasts on its scenario again, ignored
            done = np.flatnonzero(ended)
            env.reset_sub_envs(done, options=[{"scenario": scenarios[b]} for b in done])
    return Rollout(out_obs, out_states * to_phys[:, None], out_actions, alive, end_code, terminal_err, score_err, success,
                   cost)


def _env_kwargs(options: EpisodeOptions) -> dict:
    """The vector env's keyword arguments for episodes of ``options``."""
    return {f.name: getattr(options, f.name) for f in fields(options)} | {
        "success_tolerance": dict(options.success_tolerance)}


def observe_states(states: np.ndarray, stages: np.ndarray, scenarios: Sequence[Scenario],
                   which: np.ndarray, options: EpisodeOptions) -> np.ndarray:
    """Observations ``(n, obs_size)`` (float32) of physical MEE states at given stages.

    Args:
        states: ``(n, 7)`` physical MEE states; stages: ``(n,)``; scenarios: the episodes;
        which: ``(n,)`` index into ``scenarios`` of each state; options: the layout.
    """
    if options.elements != "mee":
        raise ValueError("observe_states works on MEE episodes")
    n = len(states)
    params = np.stack([episode_setup(s, options)[1] for s in scenarios])[which]
    x = np.asarray(states, dtype=np.float64) / physical_units(scenarios)[which]
    obs = np.empty((n, options.observation_size))
    elem = np.empty((n, 6))
    K.observe_batch(x, params, np.asarray(stages, dtype=np.int64), options.element_code, obs, elem)
    return obs.astype(np.float32)
