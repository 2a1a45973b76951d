"""A DDP solution as an SB3-style policy: open loop (the stored thrust) or closed loop (the
stored thrust plus the DDP state feedback ``beta``), in the environment's action units.

The policies read only the observation (no hidden state), so one policy serves a single
environment or a batch of observations of the same scenario (e.g. a ``DummyVecEnv``).
"""

from __future__ import annotations

import abc
import math
from typing import Any

import numpy as np

from ddp_baseline.api import DDPResult
from orbit_env.elements import mee_to_kepler
from orbit_env.envs.episode import clip_norm, decode_observation
from orbit_env.envs.kernels import OBS_SIZE, OBS_SIZES
from orbit_env.scenario import Scenario

MODES = ("closed_loop", "closed_loop_beta", "open_loop")

#: State components that are angles (wrapped before differencing), per element set:
#: MEE ``(p, f, g, h, k, L, m)`` -> ``L``; Keplerian ``(a, e, i, raan, argp, nu, m)`` ->
#: ``raan, argp, nu`` (``i`` lives in ``[0, pi]`` and never wraps).
ANGLE_COMPONENTS = {"mee": (5,), "kepler": (3, 4, 5)}


def wrapped_difference(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``x - y`` [rad] reduced to ``(-pi, pi]`` elementwise (vectorised ``angle_difference``)."""
    d = np.mod(np.asarray(x, dtype=np.float64) - y, 2.0 * math.pi)
    return np.where(d > math.pi, d - 2.0 * math.pi, d)


def _check_observation(observation: Any) -> tuple[np.ndarray, bool]:
    """The standard part as float64 ``(n, 16)`` and whether a single observation was given.

    Accepts the standard layout (16 entries) and the guidance layout (54, whose first 16
    entries are the standard ones).
    """
    obs = np.asarray(observation, dtype=np.float64)
    sizes = sorted(OBS_SIZES.values())
    if not ((obs.ndim == 1 or obs.ndim == 2) and obs.shape[-1] in sizes):
        raise ValueError(f"observation must have shape (n_obs,) or (n, n_obs) with n_obs in {sizes}, got {obs.shape}")
    bad = ~np.isfinite(obs)
    if bad.any():
        # a non-finite entry would turn into a non-finite thrust (or a nonsense stage index)
        entries = sorted(set(np.nonzero(bad)[-1].tolist()))
        raise ValueError(f"observation must be finite; entries {entries} (of {obs.shape[-1]}) are NaN or inf")
    if obs.ndim == 1:
        return obs[:OBS_SIZE].reshape(1, OBS_SIZE), True
    return obs[:, :OBS_SIZE], False


def _u_max(scenario: Scenario, what: str) -> float:
    if scenario.u_max_N is None:
        raise ValueError(
            f"{what}.u_max_N is None (unbounded): the environment's actions are thrust / u_max_N, "
            "so the policy needs a bounded thrust"
        )
    return float(scenario.u_max_N)


def _stages(stage: np.ndarray, n_stages: int) -> np.ndarray:
    if np.any((stage < 0) | (stage > n_stages)):
        raise ValueError(
            f"observation stage index must be in [0, {n_stages}] (n_stages of the policy's "
            f"scenario), got {stage.tolist()}: is the observation from another scenario?"
        )
    return stage


class MemorylessPolicy(abc.ABC):
    """SB3-style ``predict`` around a batched :meth:`actions` (no recurrent state)."""

    @abc.abstractmethod
    def actions(self, obs: np.ndarray) -> np.ndarray:
        """Actions ``(n, 3)`` for a batch of observations ``(n, 16)``."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3-style prediction.

        Args:
            observation: One observation ``(16,)`` or a batch ``(n, 16)`` of this scenario.
            state, episode_start, deterministic: Ignored (the policy is memoryless and
                deterministic); accepted for SB3 compatibility.

        Returns:
            ``(actions, None)``: thrust / ``u_max_N`` with the norm clipped to 1, shape
            ``(3,)`` or ``(n, 3)`` like the input, ``dtype`` (default float32); zeros at
            stage ``n_stages`` (the episode's end).
        """
        obs, single = _check_observation(observation)
        action = self.actions(obs)
        return (action[0] if single else action), None


class DDPPolicy(MemorylessPolicy):
    """A :class:`ddp_baseline.DDPResult` played in ``orbit_env/OrbitRaising-v0``.

    * ``"open_loop"``: stage ``k`` gets the DDP thrust ``u_k`` [N].
    * ``"closed_loop"`` (default): ``u_k + force_N * K_k @ dx`` with ``dx = x - x_k`` the
      deviation of the observed state from the DDP state (adimensional, in the result's
      element set; angle components wrapped into ``(-pi, pi]``), ``K_k`` the
      neighbouring-optimal gains ``(3, 7)`` (``result.feedback_neighbouring``: the DDP gains
      with the multipliers re-solved at every stage, so the linearised terminal constraints
      still hold after a disturbance; see :func:`ddp_baseline.api.neighbouring_feedback`)
      and ``force_N`` the scenario's reference force (the gains' unit).
    * ``"closed_loop_beta"``: the same with the DDP's own gains ``beta_k``
      (``result.feedback_beta``), i.e. the multipliers of the nominal solution kept fixed.
      Much weaker: on the paper case it fails every missed-thrust episode that
      ``"closed_loop"`` recovers.

    The state ``x`` is decoded from the observation (:func:`orbit_env.envs.decode_observation`,
    MEE) and converted to Keplerian elements if the result is Keplerian; the stage ``k``
    comes from the observation's time-to-go. Float32 observations give ``x`` to float32
    precision, so even unperturbed the closed loop differs from the open loop by
    ``beta @ (float32 rounding)`` (measured on the paper case: cost within 1e-7 relative).

    Args:
        result: The DDP solution; its scenario must have a thrust bound ``u_max_N``.
        mode: ``"closed_loop"`` (default) or ``"open_loop"``.
        observation_scenario: The scenario whose episode produces the observations, if it
            is not ``result.scenario`` (e.g. an initial-orbit dispersion of it). It fixes
            the observation's length and mass units; it must have the same stage count.
        dtype: dtype of the returned actions (float32, the action space's, by default;
            float64 replays an open-loop solution bit for bit).

    Attributes:
        result, mode, scenario (the result's), u_max_N [N], n_stages.
    """

    def __init__(
        self,
        result: DDPResult,
        mode: str = "closed_loop",
        observation_scenario: Scenario | None = None,
        dtype: type = np.float32,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if not isinstance(result, DDPResult):
            raise ValueError(f"result must be a ddp_baseline.DDPResult, got {type(result)!r}")
        self.result = result
        self.mode = mode
        self.scenario = result.scenario
        self.u_max_N = _u_max(self.scenario, "result.scenario")
        self.n_stages = self.scenario.n_stages
        self.dtype = np.dtype(dtype)
        n = self.n_stages
        thrust = np.asarray(result.thrust_N, dtype=np.float64)
        if thrust.shape != (n, 3):
            raise ValueError(f"result.thrust_N must have shape ({n}, 3), got {thrust.shape}")
        # One extra all-zero row: the action after the last stage (stage index n) is zero.
        self._thrust_N = np.vstack([thrust, np.zeros((1, 3))])
        states = np.asarray(result.states, dtype=np.float64)
        if mode == "closed_loop" and result.feedback_neighbouring is None:
            raise ValueError("mode 'closed_loop' needs result.feedback_neighbouring (results saved "
                             "before it existed lack it): re-solve, or use mode 'closed_loop_beta'")
        if mode != "open_loop" and result.half_turned:
            raise ValueError(f"mode {mode!r} needs a result solved in its scenario's own frame; this one's "
                             "states and gains are in the half-turned frame (result.half_turned, a retrograde "
                             "transfer): solve again with half_turn=False, or use mode 'open_loop'")
        gains = result.feedback_neighbouring if mode == "closed_loop" else result.feedback_beta
        beta = np.asarray(gains, dtype=np.float64)
        if states.shape != (n + 1, 7):
            raise ValueError(f"result.states must have shape ({n + 1}, 7), got {states.shape}")
        if beta.shape != (n, 3, 7):
            raise ValueError(f"the result's feedback gains must have shape ({n}, 3, 7), got {beta.shape}")
        if result.elements not in ANGLE_COMPONENTS:
            raise ValueError(f"result.elements must be one of {tuple(ANGLE_COMPONENTS)}, got {result.elements!r}")
        self._states = states
        # Gains in newtons per unit adimensional state; zero after the last stage.
        self._gain_N = np.concatenate([beta, np.zeros((1, 3, 7))]) * self.scenario.reference.force_N
        self._angles = list(ANGLE_COMPONENTS[result.elements])
        obs_scenario = self.scenario if observation_scenario is None else observation_scenario
        if obs_scenario.n_stages != n:
            raise ValueError(
                f"observation_scenario.n_stages must equal the result's ({n}), got {obs_scenario.n_stages}"
            )
        self.observation_scenario = obs_scenario
        # decode_observation gives lengths in L_ref and masses in m_ref of the observed
        # scenario; the DDP states are in the result's units.
        ref_obs, ref_res = obs_scenario.reference, self.scenario.reference
        self._length_ratio = ref_obs.length_km / ref_res.length_km
        self._mass_ratio = ref_obs.mass_kg / ref_res.mass_kg

    def __repr__(self) -> str:
        return f"DDPPolicy(mode={self.mode!r}, n_stages={self.n_stages}, elements={self.result.elements!r})"

    def state_deviation(self, observation: Any) -> tuple[np.ndarray, np.ndarray]:
        """The stage ``(n,)`` and the deviation ``dx = x - x_ddp[k]`` ``(n, 7)`` behind a batch.

        Args:
            observation: ``(16,)`` or ``(n, 16)`` observations of this scenario.

        Returns:
            ``(stage, dx)``, ``dx`` adimensional in the result's element set, angles wrapped.
        """
        obs, _ = _check_observation(observation)
        mee, stage = decode_observation(obs, self.observation_scenario)
        stage = _stages(stage, self.n_stages)
        mee[:, 0] *= self._length_ratio
        mee[:, 6] *= self._mass_ratio
        if self.result.elements == "kepler":
            x = np.concatenate([mee_to_kepler(mee[:, :6]), mee[:, 6:]], axis=1)
        else:
            x = mee
        x_ddp = self._states[stage]
        dx = x - x_ddp
        dx[:, self._angles] = wrapped_difference(x[:, self._angles], x_ddp[:, self._angles])
        return stage, dx

    def thrust_N(self, observation: Any) -> np.ndarray:
        """The commanded thrust ``(n, 3)`` [N] TNH for a batch (before the norm bound)."""
        obs, _ = _check_observation(observation)
        if self.mode == "open_loop":
            _, stage = decode_observation(obs, self.observation_scenario)
            return self._thrust_N[_stages(stage, self.n_stages)].copy()
        stage, dx = self.state_deviation(obs)
        return self._thrust_N[stage] + np.einsum("nij,nj->ni", self._gain_N[stage], dx)

    def actions(self, obs: np.ndarray) -> np.ndarray:
        """Thrust / ``u_max_N`` with the norm clipped to 1 for a batch ``(n, 16)`` -> ``(n, 3)``."""
        return clip_norm(self.thrust_N(obs) / self.u_max_N).astype(self.dtype)

    @staticmethod
    def nominal(scenario: Scenario) -> NominalPolicy:
        """The scenario's constant nominal thrust as a policy (see :class:`NominalPolicy`)."""
        return NominalPolicy(scenario)


class NominalPolicy(MemorylessPolicy):
    """The constant nominal thrust ``scenario.nominal_thrust_N`` (the DDP's first guess).

    Same ``predict`` interface as :class:`DDPPolicy`: ``(16,)`` or ``(n, 16)`` observations
    give ``nominal_thrust_N / u_max_N`` (norm clipped to 1, float32), zeros at stage
    ``n_stages``.
    """

    def __init__(self, scenario: Scenario, dtype: type = np.float32) -> None:
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario must be an orbit_env.Scenario, got {type(scenario)!r}")
        self.scenario = scenario
        self.u_max_N = _u_max(scenario, "scenario")
        self.n_stages = scenario.n_stages
        self.dtype = np.dtype(dtype)
        self._action = clip_norm(np.asarray(scenario.nominal_thrust_N, dtype=np.float64) / self.u_max_N)

    def __repr__(self) -> str:
        return f"NominalPolicy(nominal_thrust_N={self.scenario.nominal_thrust_N})"

    def actions(self, obs: np.ndarray) -> np.ndarray:
        """The nominal action for a batch ``(n, 16)`` -> ``(n, 3)``; zeros at the end."""
        obs, _ = _check_observation(obs)
        _, stage = decode_observation(obs, self.scenario)
        stage = _stages(stage, self.n_stages)
        return np.where((stage < self.n_stages)[:, None], self._action, 0.0).astype(self.dtype)
