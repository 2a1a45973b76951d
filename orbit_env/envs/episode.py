"""Episode definition shared by the environments: options, parameters, terminal scoring."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..constants import R_EARTH_KM
from ..dynamics import element_code
from ..elements import KeplerianElements
from ..validation import check_bool, finite_float, is_real
from ..propagate import check_kepler_regular, initial_state, target_state
from ..scenario import Scenario
from ..shadow import LIGHT_PARAMS, light_params
from . import kernels as K

#: Order of the per-element arrays ``elements`` and ``terminal_error`` in ``info``.
ELEMENT_NAMES = KeplerianElements.FIELDS

#: Default success tolerances (physical units) on the score errors of
#: :func:`orbit_env.score.score_error`: ``a_km``, ``e`` and ``i_deg`` on those elements,
#: ``raan_deg`` on the node, ``argp_deg`` on the pericentre and ``nu_deg`` on the phase
#: (each equal to the Keplerian element's ``|error|`` away from circular and equatorial
#: orbits, :mod:`orbit_env.score`).
DEFAULT_SUCCESS_TOLERANCE = {
    "a_km": 2.0,
    "e": 1.0e-3,
    "i_deg": 0.05,
    "raan_deg": 0.05,
    "argp_deg": 1.0,
    "nu_deg": 1.0,
}


#: What the reward can charge (:attr:`EpisodeOptions.cost`).
COSTS = ("energy", "propellant")


@dataclass(frozen=True)
class EpisodeOptions:
    """Options of an orbit-raising episode (the environment keyword arguments).

    Attributes:
        elements: State representation integrated: ``"mee"`` or ``"kepler"``.
        rendezvous: Whether the true anomaly is a terminal target (else only the five
            slow elements are scored).
        terminal_weight: Weight of the terminal penalty (see the environment docstring).
        failure_penalty: Extra penalty on re-entry, escape or a non-finite/singular state.
        success_tolerance: Per-element tolerances, keys of :data:`ELEMENT_NAMES`.
        min_perigee_altitude_km: Re-entry altitude of the pericentre [km].
        max_eccentricity: Eccentricity at which the orbit counts as escaping.
        observation: Observation layout: ``"standard"`` (16 entries) or ``"guidance"``
            (54: the standard ones plus control sensitivities, errors per time to go, the
            predicted phase and final errors and an analytic law's multipliers;
            :mod:`orbit_env.envs.guidance`); ``"standard-light"`` and ``"guidance-light"``
            append the sunlit fraction and the next shadow entry and exit (3 entries).
        cost: What the reward charges each step: ``"energy"`` (``|u|^2 dt``, the paper's cost)
            or ``"propellant"`` (``|u| dt``, the commanded impulse: the propellant times
            ``Isp g0``); see :func:`stage_costs`.
    """

    elements: str = "mee"
    rendezvous: bool = True
    terminal_weight: float = 0.1
    failure_penalty: float = 10.0
    success_tolerance: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_SUCCESS_TOLERANCE))
    min_perigee_altitude_km: float = 100.0
    max_eccentricity: float = 0.95
    observation: str = "standard"
    cost: str = "energy"

    def __post_init__(self) -> None:
        element_code(self.elements)
        if not isinstance(self.cost, str) or self.cost not in COSTS:
            raise ValueError(f"cost must be one of {list(COSTS)}, got {self.cost!r}")
        if not isinstance(self.observation, str) or self.observation not in K.OBSERVATIONS:
            raise ValueError(f"observation must be one of {sorted(K.OBSERVATIONS)}, got {self.observation!r}")
        object.__setattr__(self, "rendezvous", check_bool("rendezvous", self.rendezvous))
        for name in ("terminal_weight", "failure_penalty", "min_perigee_altitude_km"):
            value = finite_float(name, getattr(self, name))
            if not value >= 0.0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, value)
        if not isinstance(self.success_tolerance, Mapping):
            raise ValueError("success_tolerance must be a mapping {element: tolerance} with keys in "
                             f"{ELEMENT_NAMES}, or None, got {self.success_tolerance!r}")
        tol = dict(DEFAULT_SUCCESS_TOLERANCE)
        for key, value in dict(self.success_tolerance).items():
            if key not in tol:
                raise ValueError(f"success_tolerance keys must be in {ELEMENT_NAMES}, got {key!r}")
            if not (is_real(value) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"success_tolerance[{key!r}] must be a finite number > 0, got {value!r}")
            tol[key] = float(value)
        object.__setattr__(self, "success_tolerance", tol)
        e_max = finite_float("max_eccentricity", self.max_eccentricity)
        if not 0.0 < e_max < 1.0:
            raise ValueError(f"max_eccentricity must be in (0, 1), got {self.max_eccentricity!r}")
        object.__setattr__(self, "max_eccentricity", e_max)

    @property
    def observation_size(self) -> int:
        """Length of the observation vector of this layout."""
        return K.OBS_SIZES[self.observation]

    @property
    def element_code(self) -> int:
        return element_code(self.elements)

    @property
    def tolerance_array(self) -> np.ndarray:
        """Tolerances ``(6,)`` in :data:`ELEMENT_NAMES` order."""
        return np.array([self.success_tolerance[n] for n in ELEMENT_NAMES])

    @property
    def scored(self) -> np.ndarray:
        """Mask ``(6,)`` of the score errors that count at the end (the phase only for rendezvous)."""
        return np.array([True] * 5 + [bool(self.rendezvous)])


def check_scenario(scenario: Scenario, options: EpisodeOptions) -> Scenario:
    """Refuses scenarios the environment cannot run, with the reason."""
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be an orbit_env.Scenario, got {type(scenario)!r}")
    if scenario.u_max_N is None:
        raise ValueError(
            "scenario.u_max_N is None (unbounded): the environment scales actions by u_max_N, "
            "so it needs a bounded thrust; set e.g. scenario.replace(u_max_N=1.5)"
        )
    if options.elements == "kepler":
        check_kepler_regular(scenario)
    return scenario


def configure(
    scenario: Scenario | None,
    sampler: Any,
    elements: str,
    rendezvous: bool,
    terminal_weight: float,
    failure_penalty: float,
    success_tolerance: Mapping[str, float] | None,
    min_perigee_altitude_km: float,
    max_eccentricity: float,
    observation: str = "standard",
    cost: str = "energy",
) -> tuple[EpisodeOptions, Scenario, Any]:
    """Validates the environment keyword arguments shared by the single and the vector env.

    Returns the :class:`EpisodeOptions`, the scenario (default ``Scenario.paper()``) and the
    sampler (``None`` or a :class:`orbit_env.ScenarioSampler`).
    """
    from ..sampler import ScenarioSampler

    options = EpisodeOptions(
        elements=elements,
        rendezvous=rendezvous,
        terminal_weight=terminal_weight,
        failure_penalty=failure_penalty,
        success_tolerance={} if success_tolerance is None else success_tolerance,
        min_perigee_altitude_km=min_perigee_altitude_km,
        max_eccentricity=max_eccentricity,
        observation=observation,
        cost=cost,
    )
    if sampler is not None and not isinstance(sampler, ScenarioSampler):
        raise ValueError(f"sampler must be an orbit_env.ScenarioSampler or None, got {type(sampler)!r}")
    base = check_scenario(scenario if scenario is not None else Scenario.paper(), options)
    return options, base, sampler


def episode_setup(scenario: Scenario, options: EpisodeOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Initial state ``(7,)``, parameter row ``(N_PARAMS,)`` and target elements ``(6,)`` [phys].

    The target true longitude is wrapped into ``[0, 2 pi)``: the observation and the score
    use the angle modulo ``2 pi``.
    """
    ref = scenario.reference
    x0 = initial_state(scenario, options.elements)
    target_mee = target_state(scenario, "mee")
    target_mee[5] = math.fmod(target_mee[5], 2.0 * math.pi)
    params = np.empty(K.N_PARAMS)
    params[K.P_DT] = scenario.stage_duration_s / ref.time_s
    params[K.P_J2C] = ref.j2_coefficient
    params[K.P_CMASS] = ref.mass_flow
    params[K.P_UMAX] = scenario.u_max_N / ref.force_N
    params[K.P_LREF_KM] = ref.length_km
    params[K.P_A_TARGET] = scenario.target.a_km / ref.length_km
    params[K.P_TARGET:K.P_TARGET + 6] = target_mee
    params[K.P_M0] = scenario.m0_kg / ref.mass_kg
    params[K.P_N_STAGES] = scenario.n_stages
    params[K.P_UREF_N] = ref.force_N
    params[K.P_STAGE_S] = scenario.stage_duration_s
    params[K.P_R_MIN] = (R_EARTH_KM + options.min_perigee_altitude_km) / ref.length_km
    params[K.P_E_MAX] = options.max_eccentricity
    params[K.P_OBS_MODE] = K.OBSERVATIONS[options.observation]
    params[K.P_RENDEZVOUS] = 1.0 if options.rendezvous else 0.0
    params[K.P_LIGHT:K.P_LIGHT + LIGHT_PARAMS] = light_params(scenario)
    return x0, params, scenario.target.as_array()


def cost_scale(scenario: Scenario, options: EpisodeOptions) -> float:
    """The reward's divisor of the episode's cost: ``u_max_N^2 tof_s`` [N^2 s] (energy) or
    ``u_max_N tof_s`` [N s] (propellant), the cost of thrusting on the bound throughout."""
    if options.cost == "energy":
        return scenario.u_max_N**2 * scenario.tof_s
    return scenario.u_max_N * scenario.tof_s


def stage_costs(stage_cost_N2s: np.ndarray, thrust_N: np.ndarray, stage_s: np.ndarray | float,
                options: EpisodeOptions) -> np.ndarray:
    """What the reward charges for the stages just flown, ``(n,)``: their ``|T|^2 dt``
    ``stage_cost_N2s (n,)`` [N^2 s] (energy), or the commanded impulse ``|T| dt`` [N s] of the
    thrust ``(n, 3)`` [N] over stages of ``stage_s`` [s] (propellant)."""
    if options.cost == "energy":
        return stage_cost_N2s
    return np.linalg.norm(thrust_N, axis=1) * stage_s


def terminal_penalty(score: np.ndarray, options: EpisodeOptions) -> np.ndarray:
    """``terminal_weight * sum_j score_j / tol_j`` over the scored entries, shape ``score[..., 0]``.

    ``score``: the score errors ``(..., 6)`` of :func:`orbit_env.score.score_error`.
    """
    normed = np.abs(score) / options.tolerance_array
    return options.terminal_weight * np.sum(normed * options.scored, axis=-1)


def clip_norm(action: np.ndarray) -> np.ndarray:
    """Scales each row ``(..., 3)`` whose Euclidean norm exceeds 1 back onto the unit sphere
    (the projection the step applies to an action)."""
    norm = np.linalg.norm(action, axis=-1, keepdims=True)
    return action / np.maximum(norm, 1.0)


def is_success(score: np.ndarray, end_code: np.ndarray, options: EpisodeOptions) -> np.ndarray:
    """Final time reached and every scored ``score_j <= tol_j`` (``score``: the score errors
    ``(..., 6)`` of :func:`orbit_env.score.score_error`)."""
    within = (np.abs(score) <= options.tolerance_array) | ~options.scored
    return np.all(within, axis=-1) & (np.asarray(end_code) == K.FINAL_TIME)


def decode_observation(obs: np.ndarray, scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Inverts the observation map: the MEE state and the stage index behind ``obs``.

    Args:
        obs: Observations ``(..., 16)`` (standard layout) or ``(..., 54)`` (guidance layout,
            whose first 16 entries are the standard ones) of an episode of ``scenario`` (see
            the environment docstring); float32 observations give the state to float32
            precision.
        scenario: The episode's scenario (it fixes ``L_ref``, ``m_ref`` and ``n_stages``).

    Returns:
        ``(state, stage)``: the adimensional MEE state ``(..., 7)`` ``(p, f, g, h, k, L, m)``
        with ``L`` in ``(-pi, pi]`` (the observation holds ``L`` modulo ``2 pi``), and the
        stage index ``(...,)`` (int64, ``0`` at reset, ``n_stages`` at the end).
    """
    o = np.asarray(obs, dtype=np.float64)
    if o.shape[-1] not in K.OBS_SIZES.values():
        raise ValueError(f"obs must have shape (..., n) with n in {sorted(K.OBS_SIZES.values())}, got {o.shape}")
    ref = scenario.reference
    f = o[..., 1] / K.ECC_SCALE
    g = o[..., 2] / K.ECC_SCALE
    state = np.empty(o.shape[:-1] + (7,))
    state[..., 0] = o[..., 0] * (1.0 - f * f - g * g)
    state[..., 1] = f
    state[..., 2] = g
    state[..., 3] = o[..., 3]
    state[..., 4] = o[..., 4]
    state[..., 5] = np.arctan2(o[..., 6], o[..., 5])
    state[..., 6] = o[..., 14] * scenario.m0_kg / ref.mass_kg
    stage = np.rint(scenario.n_stages * (1.0 - o[..., 15])).astype(np.int64)
    return state, stage
