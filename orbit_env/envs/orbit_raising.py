"""The low-thrust orbit-raising environment (one spacecraft)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..dynamics import STATE_SIZE
from ..sampler import ScenarioSampler
from ..scenario import Scenario
from ..validation import is_real
from . import kernels as K
from ..propagate import terminal_error
from ..score import score_error
from .episode import (check_scenario, configure, cost_scale, episode_setup, is_success, stage_costs,
                      terminal_penalty)


def check_action(action: Any, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
    """The action as float64 of shape ``batch_shape + (3,)``.

    Refuses (``ValueError`` naming ``action``) an action that is not real numbers (strings,
    booleans, complex numbers, ``None``: NumPy would convert the first, drop the imaginary
    part of the third), of another shape, or not finite.
    """
    expected = f"real numbers (float32 thrust in TNH / u_max) of shape {batch_shape + (3,)}"
    try:
        raw = np.asarray(action)
    except ValueError:  # ragged nesting
        raise ValueError(f"action must be {expected}, got {action!r}") from None
    if raw.dtype.kind == "O":
        if not all(is_real(v) for v in raw.ravel()):
            raise ValueError(f"action must be {expected}, got {action!r}")
    elif raw.dtype.kind not in "iuf":
        raise ValueError(f"action must be {expected}, got dtype {raw.dtype} ({action!r})")
    a = raw.astype(np.float64, copy=False)
    if a.shape != batch_shape + (3,):
        raise ValueError(f"action must have shape {batch_shape + (3,)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite (thrust in TNH / u_max), got {a.tolist()}")
    return a


def check_seed(seed: Any, name: str = "seed") -> int | None:
    """``seed`` as a Python ``int`` (or ``None``) for ``reset(seed=...)``.

    Gymnasium takes ``None`` or a Python integer >= 0 (and lets ``True`` through, as an
    ``int``); here NumPy integers are taken too, and booleans, floats, strings and
    negative integers are refused.

    Raises:
        ValueError: naming ``name`` and what is allowed.
    """
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name} must be None or an integer >= 0, got {seed!r} ({type(seed).__name__})")
    return int(seed)


def observation_space(size: int = K.OBS_SIZE) -> spaces.Box:
    """The observation space: 16 entries (standard), 54 (guidance), 3 more with ``-light``
    (see the environment docstring)."""
    return spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)


def action_space() -> spaces.Box:
    """Thrust in TNH as a fraction of ``u_max_N`` per component."""
    return spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


class OrbitRaisingEnv(gym.Env[np.ndarray, np.ndarray]):
    """Multi-revolution low-thrust orbit raising (Nugnes & Colombo), one stage per step.

    An episode is one transfer of a :class:`orbit_env.Scenario` (by default the paper's:
    150 kg, 1500 s Isp, 24 h from a 450 km to a 1200 km near-polar orbit with J2, in 600
    stages of 144 s). Each step applies one thrust vector, constant in the local TNH frame
    for one stage, and integrates the adimensional Gauss equations with the project's
    RK4 stage map (the one the DDP optimiser uses), so a DDP control replayed here gives the
    DDP's trajectory and cost.

    ## Action Space

    ``Box(-1, 1, (3,), float32)``: the thrust ``(u_t, u_n, u_h)`` in the TNH frame (``t``
    along the velocity, ``h`` along the orbital angular momentum, ``n = h x t``) divided by
    ``u_max_N``. The thrust is ``u = u_max_N * action`` projected onto the ball
    ``|u| <= u_max_N`` (so corners of the box give the full bound, not ``sqrt(3)`` times it;
    any finite action is accepted, values outside the box are projected the same way).
    Non-finite actions raise ``ValueError``.

    ## Observation Space

    ``Box(-inf, inf, (16,), float32)``, roughly unit-scaled, from the modified equinoctial
    elements ``(p, f, g, h, k, L)`` so it is non-singular at ``e = 0`` and ``i = 0``:

    | index | observation |
    |-------|-------------|
    | 0     | ``a / L_ref`` (``L_ref`` = larger of initial and target ``a``) |
    | 1, 2  | ``10 f``, ``10 g`` (eccentricity vector ``e (cos, sin)(raan + argp)``) |
    | 3, 4  | ``h``, ``k`` (``tan(i/2) (cos, sin) raan``) |
    | 5, 6  | ``cos L``, ``sin L`` (true longitude) |
    | 7     | ``10 (a_target - a) / a_target`` |
    | 8, 9  | ``10 (f_target - f)``, ``10 (g_target - g)`` |
    | 10, 11| ``10 (h_target - h)``, ``10 (k_target - k)`` |
    | 12, 13| ``sin``, ``cos`` of ``L_target - L`` (``L_target`` the target true longitude) |
    | 14    | mass fraction ``m / m0`` |
    | 15    | time to go as a fraction of the time of flight |

    With ``observation="guidance"`` (the default of ``orbit_env/OrbitRaisingGuidance-v0``) the
    observation has 54 entries: these 16, then the control sensitivities of ``a, f, g, h,
    k, L`` to each TNH thrust component (18), the errors 7-11 divided by the time to go (5),
    the predicted phase error at the final time (4), the predicted final errors under the
    J2 drift (5) and the multipliers of an analytic linear-guidance law (6); the layout and
    its reasons are in :mod:`orbit_env.envs.guidance`.

    ``observation="standard-light"`` and ``"guidance-light"`` append 3 entries about the
    Earth's shadow (:mod:`orbit_env.shadow`; a scenario with ``shadow`` set): the sunlit
    fraction now, and the fractions of a revolution (in true longitude along the osculating
    orbit, the Sun held) to the next shadow entry and exit (where the fraction crosses 0.5;
    1 when there is none within a revolution, and ``1, 1, 1`` without a shadow).

    ## Rewards

    Each step: ``-|u|^2 dt / (u_max_N^2 tof_s)``, the stage's share of the paper's cost
    ``J = sum |u_k|^2 dt`` [N^2 s], so the undiscounted return without the end term is
    ``-cost_N2s / cost_scale_N2s`` with ``cost_scale_N2s = u_max_N^2 tof_s`` (attribute
    ``cost_scale_N2s``). With ``cost="propellant"`` each step is charged its commanded
    impulse instead, ``-|u| dt / (u_max_N tof_s)``, the stage's propellant over what thrust
    on the bound throughout would use: the return without the end term is ``-impulse_Ns /
    (u_max_N tof_s)``; a minimum-propellant DDP control
    (``ddp_baseline.solve(..., cost="propellant")``) replayed here is charged its optimum. On the last
    step the terminal penalty
    ``terminal_weight * sum_j score_error_j / tolerance_j`` is subtracted, summed over the
    score errors of ``a, e, i``, the node, the pericentre and, with ``rendezvous=True``, the
    phase (see *Score* below); an episode that ends early (re-entry, escape, non-finite or
    singular state) also loses ``failure_penalty``.

    In the Earth's shadow (``Scenario.shadow``) the thrust *applied* is the commanded thrust
    times the sunlit fraction, and the mass flow follows it; the reward (like the optimiser's
    cost) counts the *commanded* thrust, so that a policy, like the optimum, learns not to
    command thrust it cannot use, and a DDP control replayed here gives the DDP's cost.

    ## Score

    The end of an episode is judged on quantities that are defined and continuous at every
    target orbit (:mod:`orbit_env.score`), so that circular and equatorial targets are scored
    right: ``|da|``, ``|de|``, ``|di|``, the node ``w_i |d raan|``, the pericentre
    ``w_e (w_i |d argp| + (1 - w_i) |d (raan + argp)|)`` and the phase
    ``w_e |d nu| + (1 - w_e) (w_i |d (argp + nu)| + (1 - w_i) |d (raan + argp + nu)|)``
    (``raan - ...`` about a retrograde target), with weights ``w_e`` (1 where both orbits
    have ``e >= 0.005``, falling to 0 at ``e = 0``) and ``w_i`` (1 where both are at least 5
    deg from the equator, falling to 0 there). Where both weights are 1 these are the
    Keplerian ``|error|`` of ``a, e, i, raan, argp, nu`` bit for bit, so the tolerances keep
    their element names: ``raan_deg`` bounds the node, ``argp_deg`` the pericentre and
    ``nu_deg`` the phase. At a circular target only ``argp + nu`` (the argument of latitude)
    counts, at an equatorial one ``raan + argp`` and ``raan + argp + nu``.

    ## Starting State

    The scenario's initial orbit with the full mass. With ``sampler`` set, each reset draws
    a new scenario from it with the environment's ``np_random`` (seeded by
    ``reset(seed=...)``); ``reset(options={"scenario": s})`` runs scenario ``s`` instead.

    ## Episode End

    ``terminated`` is true at the final time (after ``n_stages`` steps), on re-entry
    (pericentre altitude below ``min_perigee_altitude_km``), on escape (``e >=
    max_eccentricity``), on a non-finite state, or (Keplerian elements only) when
    ``e`` reaches 0 or the orbit becomes equatorial, where those equations are singular;
    after a non-finite or singular state the observation is the last valid one.
    ``truncated`` is always false here: wrap the environment in ``TimeLimit`` (the
    ``max_episode_steps`` argument of ``gymnasium.make``) to truncate.

    ``info`` holds at every step ``cost_N2s`` (cost so far), ``elements`` (osculating
    ``a_km, e, i_deg, raan_deg, argp_deg, nu_deg``, shape ``(6,)``), ``thrust_N`` (TNH,
    ``(3,)``, commanded), ``sunlit_fraction`` (at the end of the stage; 1 without a shadow)
    and ``end_reason``; at the end also ``terminal_error`` (achieved minus target
    Keplerian elements, same order and units, angles wrapped into ``(-180, 180]``; for
    reading: some of those angles are arbitrary at circular and equatorial orbits),
    ``score_error`` (the six score errors, :data:`orbit_env.score.SCORE_NAMES`, ``>= 0``) and
    ``is_success`` (final time reached and every scored ``score_error`` within
    ``success_tolerance``; defaults: 2 km, 1e-3, 0.05 deg, 0.05 deg, 1 deg, 1 deg).

    ## Arguments

    ``gymnasium.make("orbit_env/OrbitRaising-v0", **kwargs)`` with:

    * ``scenario`` (:class:`orbit_env.Scenario`, default ``Scenario.paper()``): must have a
      thrust bound ``u_max_N``.
    * ``elements`` (``"mee"`` default, or ``"kepler"``): the state representation integrated.
    * ``sampler`` (:class:`orbit_env.ScenarioSampler` or ``None``): randomised scenarios.
    * ``rendezvous`` (bool, default ``True``): score the true anomaly at the end.
    * ``terminal_weight`` (0.1), ``failure_penalty`` (10.0), ``success_tolerance`` (dict of
      overrides, keys ``a_km, e, i_deg, raan_deg, argp_deg, nu_deg``: see *Score*), ``min_perigee_altitude_km`` (100), ``max_eccentricity`` (0.95).
    * ``render_mode``: ``None`` or ``"rgb_array"`` (matplotlib, headless).
    * ``observation`` (``"standard"``, the default, ``"guidance"``, ``"standard-light"`` or
      ``"guidance-light"``): the layout.
    * ``cost`` (``"energy"``, the default, or ``"propellant"``): what each step's reward
      charges (*Rewards*).

    ``orbit_env/OrbitRaisingGuidance-v0`` is this environment with ``observation="guidance"``;
    ``OrbitRaising-v0`` keeps the standard layout.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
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
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.options, self.scenario, self.sampler = configure(
            scenario, sampler, elements, rendezvous, terminal_weight, failure_penalty, success_tolerance,
            min_perigee_altitude_km, max_eccentricity, observation, cost,
        )
        self.render_mode = render_mode
        self.action_space = action_space()
        self.observation_space = observation_space(self.options.observation_size)
        self._buf = K.StepBuffers(1, self.options.observation_size)
        self._state = np.empty((1, STATE_SIZE))
        self._params = np.empty((1, K.N_PARAMS))
        self._steps = np.zeros(1, dtype=np.int64)
        self._target = np.empty(6)
        self._cost_N2s = 0.0
        self._done = True
        self._history: list[np.ndarray] = []

    # ------------------------------------------------------------------------------------
    @property
    def cost_scale_N2s(self) -> float:
        """``u_max_N^2 tof_s``: the return's cost part is ``-cost_N2s / cost_scale_N2s`` (with
        ``cost="propellant"`` it is ``-impulse / (u_max_N tof_s)`` instead: *Rewards*)."""
        return self.scenario.u_max_N**2 * self.scenario.tof_s

    @property
    def state(self) -> np.ndarray:
        """The adimensional state ``(7,)`` in the environment's element set (a copy)."""
        return self._state[0].copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=check_seed(seed))
        options = options or {}
        unknown = set(options) - {"scenario"}
        if unknown:
            raise ValueError(f"reset options may only contain 'scenario', got {sorted(unknown)}")
        if "scenario" in options:
            self.scenario = check_scenario(options["scenario"], self.options)
        elif self.sampler is not None:
            self.scenario = check_scenario(self.sampler.sample(self.np_random), self.options)
        x0, params, target = episode_setup(self.scenario, self.options)
        self._state[0] = x0
        self._params[0] = params
        self._target = target
        self._steps[0] = 0
        self._cost_N2s = 0.0
        self._done = False
        K.observe_batch(self._state, self._params, self._steps, self.options.element_code,
                        self._buf.obs, self._buf.elements_phys)
        self._history = [self._state[0].copy()] if self.render_mode else []
        info = {"cost_N2s": 0.0, "elements": self._buf.elements_phys[0].copy(), "scenario": self.scenario}
        return self._buf.obs[0].astype(np.float32), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("the episode has ended: call reset() before step()")
        a = check_action(action)
        buf = self._buf
        K.step_batch(self._state, a.reshape(1, 3), self._params, self._steps, self.scenario.n_substeps,
                     self.options.element_code, buf, False)
        self._state[0] = buf.x[0]
        self._steps[0] += 1
        stage_cost = float(buf.stage_cost_N2s[0])
        self._cost_N2s += stage_cost
        code = int(buf.codes[0])
        charged = stage_costs(buf.stage_cost_N2s, buf.thrust_N, self.scenario.stage_duration_s, self.options)
        reward = -float(charged[0]) / cost_scale(self.scenario, self.options)
        info: dict[str, Any] = {
            "cost_N2s": self._cost_N2s,
            "elements": buf.elements_phys[0].copy(),
            "thrust_N": buf.thrust_N[0].copy(),
            "sunlit_fraction": float(buf.sunlit[0]),
            "end_reason": K.END_REASONS[code],
        }
        terminated = code != K.RUNNING
        if terminated:
            self._done = True
            err = terminal_error(info["elements"], self._target)
            score = score_error(info["elements"], self._target, err)
            reward -= float(terminal_penalty(score, self.options))
            if code != K.FINAL_TIME:
                reward -= self.options.failure_penalty
            info["terminal_error"] = err
            info["score_error"] = score
            info["is_success"] = bool(is_success(score, code, self.options))
        if self.render_mode:
            self._history.append(self._state[0].copy())
        return buf.obs[0].astype(np.float32), reward, terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' to gymnasium.make"
            )
            return None
        from ..render import render_transfer

        return render_transfer(self.scenario, np.array(self._history), self.options.elements)
