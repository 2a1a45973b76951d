"""Receding-horizon DDP (model-predictive control): the baseline ``ddp-mpc``.

:class:`DDPMPCPolicy` flies a DDP solution with its neighbouring-optimal feedback (as
:class:`training.experts.ddp_policy.DDPPolicy` ``"closed_loop"`` does) and, every ``K``
stages, solves the DDP again for the rest of the transfer from the state it observes: a
scenario whose initial orbit is the current osculating orbit, whose initial mass is the
current mass, whose time of flight is the time left and whose stage count is the stages
left, warm-started from the remaining controls of the plan it was flying. A re-solve that
does not converge is dropped (counted in :attr:`DDPMPCPolicy.stats`) and the previous plan,
with its feedback, flies on.

Unlike :class:`~training.experts.ddp_policy.DDPPolicy` the policy has memory (the plan and
when it was made): one instance serves one episode at a time, single observations only. A
new episode is recognised by the stage index going back (or call :meth:`DDPMPCPolicy.reset`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ddp_baseline.api import DDPResult, solve
from orbit_env.constants import MU_KM3_S2
from orbit_env.elements import KeplerianElements, mee_to_kepler
from orbit_env.envs.episode import clip_norm, decode_observation
from orbit_env.scenario import Scenario
from orbit_env.validation import check_bool

from .ddp_policy import ANGLE_COMPONENTS, _check_observation, _stages, _u_max, wrapped_difference

#: Default of ``min_remaining_stages``: no re-solve when fewer stages are left (the
#: neighbouring-optimal feedback of the last plan flies the end of the transfer).
MIN_REMAINING_STAGES = 4


def orbital_period_s(a_km: float) -> float:
    """Keplerian period ``2 pi sqrt(a^3 / mu)`` [s] of a semi-major axis ``a_km`` [km]."""
    return 2.0 * math.pi * math.sqrt(a_km ** 3 / MU_KM3_S2)


@dataclass
class _Plan:
    """One DDP solution being flown: from global stage ``k0``, in its own scenario's units."""

    result: DDPResult
    k0: int
    thrust_N: np.ndarray  # (n + 1, 3), last row zero
    states: np.ndarray  # (n + 1, 7), adimensional in the result's units and elements
    gain_N: np.ndarray  # (n + 1, 3, 7), N per unit adimensional state, last row zero
    length_ratio: float  # L_ref of the observed scenario / L_ref of the plan's
    mass_ratio: float  # m_ref of the observed scenario / m_ref of the plan's
    has_feedback: bool

    @classmethod
    def make(cls, result: DDPResult, k0: int, observed: Scenario) -> "_Plan":
        n = result.scenario.n_stages
        thrust = np.asarray(result.thrust_N, dtype=np.float64)
        states = np.asarray(result.states, dtype=np.float64)
        if thrust.shape != (n, 3) or states.shape != (n + 1, 7):
            raise ValueError(f"the DDP result must have thrust_N ({n}, 3) and states ({n + 1}, 7), "
                             f"got {thrust.shape} and {states.shape}")
        gains = result.feedback_neighbouring
        has_feedback = gains is not None and np.shape(gains) == (n, 3, 7) and bool(np.all(np.isfinite(gains)))
        beta = np.asarray(gains, dtype=np.float64) if has_feedback else np.zeros((n, 3, 7))
        ref_obs, ref_plan = observed.reference, result.scenario.reference
        return cls(result=result, k0=k0, thrust_N=np.vstack([thrust, np.zeros((1, 3))]), states=states,
                   gain_N=np.concatenate([beta, np.zeros((1, 3, 7))]) * ref_plan.force_N,
                   length_ratio=ref_obs.length_km / ref_plan.length_km,
                   mass_ratio=ref_obs.mass_kg / ref_plan.mass_kg, has_feedback=has_feedback)

    @property
    def end(self) -> int:
        """The global stage at which the plan ends (the episode's ``n_stages``)."""
        return self.k0 + self.result.scenario.n_stages

    def remaining_thrust_N(self, stage: int) -> np.ndarray:
        """The plan's controls ``(end - stage, 3)`` [N] from global stage ``stage`` on."""
        return self.thrust_N[stage - self.k0:-1].copy()

    def thrust(self, stage: int, mee: np.ndarray) -> np.ndarray:
        """``u_j + force_N K_j (x - x_j)`` [N] at global stage ``stage``, ``j = stage - k0``,
        ``mee`` the observed adimensional MEE state ``(7,)`` in the observed scenario's units."""
        j = stage - self.k0
        if not 0 <= j <= self.end - self.k0:
            raise ValueError(f"stage {stage} is outside the plan (stages {self.k0}..{self.end})")
        if not self.has_feedback:
            return self.thrust_N[j].copy()
        x = np.array(mee, dtype=np.float64)
        x[0] *= self.length_ratio
        x[6] *= self.mass_ratio
        if self.result.elements == "kepler":
            x = np.concatenate([mee_to_kepler(x[:6]), x[6:]])
        angles = list(ANGLE_COMPONENTS[self.result.elements])
        dx = x - self.states[j]
        dx[angles] = wrapped_difference(x[angles], self.states[j, angles])
        return self.thrust_N[j] + self.gain_N[j] @ dx


class DDPMPCPolicy:
    """Receding-horizon DDP in ``orbit_env/OrbitRaising-v0`` (SB3-style :meth:`predict`).

    At each stage ``k`` (read from the observation's time to go) the action is the current
    plan's thrust plus its neighbouring-optimal feedback, ``u_j + force_N K_j (x - x_j)``
    with ``j = k - k0`` (``k0`` the stage the plan was made at, ``x`` decoded from the
    observation: :func:`orbit_env.envs.decode_observation`), divided by ``u_max_N`` and
    norm-clipped to 1; zero at stage ``n_stages``.

    Plans:

    * At the first observation (stage 0): ``reference`` itself when it is given, converged,
      solved for ``scenario`` (the same dataclass value) and has feedback gains; otherwise
      a solve from the observed state (counted as a solve), warm-started from
      ``reference.thrust_N`` when given, else from ``solve``'s own first guesses.
    * At every later stage ``k >= k_last + K`` (``k_last`` the stage of the last solve,
      successful or not) with at least ``min_remaining_stages`` stages left: a re-solve of
      ``scenario.replace(initial=<osculating orbit>, m0_kg=<mass>, tof_s=(n - k) dt,
      n_stages=n - k)`` (:func:`ddp_baseline.solve`, ``half_turn=False`` so that the gains
      act on the observed frame's states), warm-started (``initial_thrust_N``) from the
      current plan's controls of stages ``k..n-1``. The orbit and the mass are the
      observation's (float32 precision, like the closed loop's feedback). A converged
      re-solve becomes the plan; one that does not converge, or that cannot be posed (e.g.
      the observed pericentre under the Earth's surface: ``Scenario`` refuses it) or whose
      warm start is refused by :func:`~ddp_baseline.solve`, is counted in ``n_failed``
      and the previous plan flies on.

    ``K``: ``resolve_every`` if given; by default (``None``) one solve per revolution,
    ``K = ceil(T / dt)`` with ``T = 2 pi sqrt(a^3 / mu)`` the period of the osculating orbit
    at the solve and ``dt`` the stage duration (on the paper case 39 stages at the start,
    46 at the end: about 14 solves per episode). A fixed ``K`` gives a fixed schedule.

    Args:
        scenario: The scenario of the episode the observations come from (``info["scenario"]``
            at reset; e.g. an initial-orbit dispersion of the reference's). It must have a
            thrust bound ``u_max_N`` [N] and is the problem re-solved (its target, engine,
            stage duration, J2 and ``n_substeps``).
        reference: A :class:`ddp_baseline.DDPResult` of ``scenario`` (or of a scenario with the
            same stage count, e.g. the undispersed one) to fly from stage 0, or ``None``.
        resolve_every: ``K`` [stages], an integer >= 1, or ``None`` (one per revolution).
        min_remaining_stages: No re-solve with fewer stages left (integer >= 1; default
            :data:`MIN_REMAINING_STAGES`).
        elements: State representation of the solves, ``"mee"`` or ``"kepler"``; default
            the reference's, else ``"mee"``.
        rendezvous: Constrain the final true anomaly; default the reference's, else ``True``.
        ddp_options: Fields of :class:`ddp_baseline.DDPOptions` for every solve.
        dtype: dtype of the returned actions (default float32, the action space's).

    Attributes:
        scenario, reference, n_stages, u_max_N [N], stage_duration_s [s], plan (the
        :class:`ddp_baseline.DDPResult` being flown, ``None`` before the first observation),
        plan_stage (its ``k0``), :attr:`stats`.

    Raises:
        ValueError: ``scenario`` not a :class:`Scenario` or without ``u_max_N``; ``reference``
            not a :class:`DDPResult`, half-turned, or of another stage count; a bad
            ``resolve_every`` / ``min_remaining_stages`` / ``elements`` / ``rendezvous`` /
            ``ddp_options``; in :meth:`predict`, an observation of the wrong shape, a batch
            of more than one, or a stage index outside ``[0, n_stages]``.
    """

    def __init__(
        self,
        scenario: Scenario,
        reference: DDPResult | None = None,
        *,
        resolve_every: int | None = None,
        min_remaining_stages: int = MIN_REMAINING_STAGES,
        elements: str | None = None,
        rendezvous: bool | None = None,
        ddp_options: Mapping[str, Any] | None = None,
        dtype: type = np.float32,
    ) -> None:
        from ddp_baseline.solver import DDPOptions

        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario must be an orbit_env.Scenario, got {type(scenario)!r}")
        self.u_max_N = _u_max(scenario, "scenario")
        if reference is not None:
            if not isinstance(reference, DDPResult):
                raise ValueError(f"reference must be a ddp_baseline.DDPResult or None, got {type(reference)!r}")
            if reference.scenario.n_stages != scenario.n_stages:
                raise ValueError(f"reference.scenario.n_stages must equal scenario.n_stages ({scenario.n_stages}), "
                                 f"got {reference.scenario.n_stages}")
            if reference.half_turned:
                raise ValueError("reference was solved in the half-turned frame (reference.half_turned, a "
                                 "retrograde transfer): its states and gains do not act on the observed "
                                 "frame; solve it with half_turn=False")
        if resolve_every is not None and (isinstance(resolve_every, bool)
                                          or not isinstance(resolve_every, (int, np.integer)) or resolve_every < 1):
            raise ValueError(f"resolve_every must be an integer >= 1 or None (one per revolution), got {resolve_every!r}")
        if (isinstance(min_remaining_stages, bool) or not isinstance(min_remaining_stages, (int, np.integer))
                or min_remaining_stages < 1):
            raise ValueError(f"min_remaining_stages must be an integer >= 1, got {min_remaining_stages!r}")
        if elements is None:
            elements = reference.elements if reference is not None else "mee"
        if elements not in ANGLE_COMPONENTS:
            raise ValueError(f"elements must be one of {tuple(ANGLE_COMPONENTS)}, got {elements!r}")
        if rendezvous is None:
            rendezvous = reference.rendezvous if reference is not None else True
        rendezvous = check_bool("rendezvous", rendezvous)
        options = dict(ddp_options or {})
        unknown = set(options) - set(DDPOptions.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown DDP option(s) {sorted(unknown)}; valid: {sorted(DDPOptions.__dataclass_fields__)}")
        DDPOptions(**options)  # the options' own checks, now rather than at the first solve
        self.scenario = scenario
        self.reference = reference
        self.n_stages = scenario.n_stages
        self.stage_duration_s = scenario.stage_duration_s
        self.resolve_every = None if resolve_every is None else int(resolve_every)
        self.min_remaining_stages = int(min_remaining_stages)
        self.elements = elements
        self.rendezvous = rendezvous
        self.ddp_options = options
        self.dtype = np.dtype(dtype)
        self.reset()

    def __repr__(self) -> str:
        every = "per revolution" if self.resolve_every is None else f"every {self.resolve_every} stages"
        return f"DDPMPCPolicy(n_stages={self.n_stages}, re-solve {every}, elements={self.elements!r})"

    # ------------------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forgets the plan and the statistics (a new episode)."""
        self._plan: _Plan | None = None
        self._used_reference = False
        self._next_solve = 0
        self._last_stage = -1
        self._solves: list[dict[str, Any]] = []

    @property
    def plan(self) -> DDPResult | None:
        """The DDP solution being flown (``None`` before the first observation)."""
        return None if self._plan is None else self._plan.result

    @property
    def plan_stage(self) -> int | None:
        """The stage at which :attr:`plan` was made (``0`` for the reference)."""
        return None if self._plan is None else self._plan.k0

    @property
    def stats(self) -> dict[str, Any]:
        """This episode's solves: ``n_solves`` (solves attempted, the reference flown as it is
        not counted), ``n_failed`` (of those, not converged or not posed: the previous plan
        flew on), ``solve_wall_s`` (their total wall time [s]), ``used_reference`` (the
        reference was the stage-0 plan) and ``solves``, one dict per solve: ``stage``,
        ``remaining_stages``, ``converged``, ``status``, ``wall_s``, ``cost_N2s`` (the
        remaining problem's optimum, NaN when not converged), ``iterations``."""
        return {
            "n_solves": len(self._solves),
            "n_failed": sum(not s["converged"] for s in self._solves),
            "solve_wall_s": float(sum(s["wall_s"] for s in self._solves)),
            "used_reference": self._plan is not None and self._used_reference,
            "solves": [dict(s) for s in self._solves],
        }

    # ------------------------------------------------------------------------------ solves
    def _period_stages(self, mee: np.ndarray) -> int:
        ref = self.scenario.reference
        f, g = float(mee[1]), float(mee[2])
        a_km = float(mee[0]) / max(1.0 - f * f - g * g, 1e-12) * ref.length_km
        return max(1, math.ceil(orbital_period_s(a_km) / self.stage_duration_s - 1e-9))

    def _remaining_scenario(self, stage: int, mee: np.ndarray) -> Scenario:
        """The rest of the transfer from the observed state (raises ValueError if it cannot be posed)."""
        ref = self.scenario.reference
        kep = mee_to_kepler(np.asarray(mee[:6], dtype=np.float64))
        orbit = KeplerianElements.from_array(np.concatenate([[kep[0] * ref.length_km, kep[1]], np.degrees(kep[2:])]))
        remaining = self.n_stages - stage
        return self.scenario.replace(initial=orbit, m0_kg=float(mee[6]) * ref.mass_kg,
                                     tof_s=remaining * self.stage_duration_s, n_stages=remaining)

    def _solve(self, stage: int, mee: np.ndarray, warm: np.ndarray | None) -> tuple[DDPResult | None, bool]:
        """One solve of the remaining problem at ``stage``: ``(result or None if not posed, converged)``."""
        t0 = time.perf_counter()
        result, status, iterations = None, "", 0
        try:
            sub = self._remaining_scenario(stage, mee)
            result = solve(sub, self.elements, self.rendezvous, initial_thrust_N=warm, half_turn=False,
                           **self.ddp_options)
            status, iterations = result.status, result.iterations
        except ValueError as exc:  # not posed (orbit under the surface, unusable warm start...)
            status = f"not posed: {exc}"
        except (ArithmeticError, np.linalg.LinAlgError) as exc:  # defensive: solve catches its own
            status = f"numerical_error: {exc}"
        ok = result is not None and result.converged
        self._solves.append({"stage": stage, "remaining_stages": self.n_stages - stage, "converged": ok,
                             "status": status, "wall_s": time.perf_counter() - t0,
                             "cost_N2s": float(result.cost_N2s) if ok else math.nan, "iterations": iterations})
        return result, ok

    def _first_plan(self, stage: int, mee: np.ndarray) -> None:
        ref = self.reference
        self._used_reference = False
        if (stage == 0 and ref is not None and ref.converged and ref.scenario == self.scenario
                and ref.feedback_neighbouring is not None):
            self._plan = _Plan.make(ref, 0, self.scenario)
            self._used_reference = True
            return
        warm = None
        if ref is not None:
            warm = np.asarray(ref.thrust_N, dtype=np.float64)[stage:]
        result, ok = self._solve(stage, mee, warm)
        if ok:
            self._plan = _Plan.make(result, stage, self.scenario)
        elif ref is not None:  # fly the reference (of another scenario, or unconverged) from here
            self._plan = _Plan.make(ref, 0, self.scenario)
            self._used_reference = True
        elif result is not None:  # nothing better: the unconverged iterate, with what gains it has
            self._plan = _Plan.make(result, stage, self.scenario)
        else:
            raise ValueError(f"no plan to fly: the first solve could not be posed "
                             f"({self._solves[-1]['status']}) and there is no reference")

    def _resolve(self, stage: int, mee: np.ndarray) -> None:
        result, ok = self._solve(stage, mee, self._plan.remaining_thrust_N(stage))
        if ok:
            self._plan = _Plan.make(result, stage, self.scenario)

    # ---------------------------------------------------------------------------- predict
    def thrust_N(self, observation: Any) -> np.ndarray:
        """The commanded thrust ``(3,)`` [N] TNH for one observation (before the norm bound);
        makes the first plan / re-solves when due."""
        obs, _ = _check_observation(observation)
        if obs.shape[0] != 1:
            raise ValueError(f"DDPMPCPolicy keeps one episode's plan: give one observation at a time, got a batch "
                             f"of {obs.shape[0]}")
        mee, stage_arr = decode_observation(obs, self.scenario)
        stage = int(_stages(stage_arr, self.n_stages)[0])
        mee = mee[0]
        if stage < self._last_stage:
            self.reset()  # the stage went back: a new episode
        self._last_stage = stage
        if stage >= self.n_stages:
            return np.zeros(3)
        if self._plan is None:
            self._first_plan(stage, mee)
            self._next_solve = stage + (self.resolve_every or self._period_stages(mee))
        elif stage >= self._next_solve and self.n_stages - stage >= self.min_remaining_stages:
            self._resolve(stage, mee)
            self._next_solve = stage + (self.resolve_every or self._period_stages(mee))
        return self._plan.thrust(stage, mee)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """SB3-style prediction for one observation.

        Args:
            observation: ``(16,)`` / ``(54,)`` or a batch of one ``(1, 16)`` of this episode.
            state, deterministic: Ignored (SB3 compatibility).
            episode_start: If truthy, the episode restarts (plan and statistics dropped).

        Returns:
            ``(action, None)``: thrust / ``u_max_N`` norm-clipped to 1, shape ``(3,)`` or
            ``(1, 3)`` like the input, :attr:`dtype`; zeros at stage ``n_stages``.
        """
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        single = np.ndim(observation) == 1
        action = clip_norm(self.thrust_N(observation) / self.u_max_N).astype(self.dtype)
        return (action if single else action[None, :]), None
