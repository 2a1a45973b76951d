"""First guesses of the DDP built from the scenario alone.

The scenario's ``nominal_thrust_N`` is one constant thrust whatever the transfer: a good
guess for the paper's one-day raise, a poor one for a raise of a few hundred kilometres a
day over many days (it overshoots the semi-major axis by thousands of kilometres, and the
J2 drift of the node then differs by degrees from the target's). The guess built here is

* **tangential**: a constant thrust along the velocity (TNH ``t``), its magnitude sized so
  that it delivers the velocity change between the initial and target circular orbits
  (``|sqrt(mu/a0) - sqrt(mu/af)|``, the low-thrust spiral's) in the time of flight with
  the rocket equation (``F = m0 c (1 - exp(-dv/c)) / tof``, ``c = Isp g0``), capped at
  ``u_max_N``; raising or lowering sets the sign. A transfer with no change of semi-major
  axis gets a zero guess.

* **guidance** (asked for by name): the thrust of the minimum-energy linear-guidance law
  (:mod:`orbit_env.envs.guidance_law`) flown in closed loop through the environment, whose
  stage map is the optimiser's. It steers every slow element to the target over the time
  left, so on a transfer that the constant guesses miss by far (GTO to GEO: the nominal ends
  at twice GEO's semi-major axis) it starts the optimiser next to a feasible transfer. It
  needs a thrust bound (the law's action is a fraction of it).

:func:`guess_miss_km` is the cheap test :func:`ddp_baseline.solve` uses for
``first_guess="auto"``: how far the guess's final semi-major axis lands from the target's.
"""

from __future__ import annotations

import math

import numpy as np

from orbit_env.constants import G0_M_S2, MU_KM3_S2
from orbit_env.propagate import initial_state
from orbit_env.scenario import Scenario
from orbit_env.stage_map import StageMap

#: ``first_guess`` values of :func:`ddp_baseline.solve`.
FIRST_GUESSES = ("auto", "nominal", "tangential", "guidance")


def circular_velocity_change_km_s(scenario: Scenario) -> float:
    """``|sqrt(mu/a0) - sqrt(mu/af)|`` [km/s] between the initial and target semi-major axes."""
    return abs(math.sqrt(MU_KM3_S2 / scenario.initial.a_km) - math.sqrt(MU_KM3_S2 / scenario.target.a_km))


def tangential_thrust_N(scenario: Scenario) -> np.ndarray:
    """The tangential guess ``(n_stages, 3)`` [N] TNH (see the module doc)."""
    dv = circular_velocity_change_km_s(scenario) * 1e3
    c = scenario.isp_s * G0_M_S2
    force = scenario.m0_kg * c * (-math.expm1(-dv / c)) / scenario.tof_s
    if scenario.u_max_N is not None:
        force = min(force, scenario.u_max_N)
    sign = 1.0 if scenario.target.a_km >= scenario.initial.a_km else -1.0
    out = np.zeros((scenario.n_stages, 3))
    out[:, 0] = sign * force
    return out


def guidance_thrust_N(scenario: Scenario) -> np.ndarray:
    """The guidance guess ``(n_stages, 3)`` [N] TNH (see the module doc): the law's thrust at
    every stage of one episode of the environment on ``scenario`` (no rendezvous; the
    sunlit fraction applied where the scenario has a shadow).

    Raises:
        ValueError: the scenario has no thrust bound, or the law's flight ends before the
            last stage (the environment's reason named).
    """
    from orbit_env.envs import OrbitRaisingEnv
    from orbit_env.envs.guidance_law import law_actions

    if scenario.u_max_N is None:
        raise ValueError("first_guess='guidance' needs a thrust bound (scenario.u_max_N): the law's "
                         "action is a fraction of it")
    observation = "guidance" if scenario.shadow == "none" else "guidance-light"
    env = OrbitRaisingEnv(scenario=scenario, observation=observation, rendezvous=False)
    obs, _ = env.reset(seed=0)
    thrust = np.empty((scenario.n_stages, 3))
    for k in range(scenario.n_stages):
        obs, _, terminated, truncated, info = env.step(law_actions(obs))
        thrust[k] = info["thrust_N"]
        if (terminated or truncated) and k + 1 < scenario.n_stages:
            raise ValueError(f"the guidance law's flight ends at stage {k + 1} of {scenario.n_stages} "
                             f"({info.get('end_reason')}); choose another first guess")
    env.close()
    return thrust


def nominal_thrust_N(scenario: Scenario) -> np.ndarray:
    """The scenario's constant nominal thrust, ``(n_stages, 3)`` [N] TNH."""
    return np.tile(np.asarray(scenario.nominal_thrust_N, dtype=float), (scenario.n_stages, 1))


def guess_miss_km(scenario: Scenario, thrust_N: np.ndarray) -> float:
    """``|a_final - a_target|`` [km] of the guess flown through the stage map (``inf`` when
    its trajectory is not finite)."""
    stage_map = StageMap.from_scenario(scenario, "mee", "tnh")
    ref = stage_map.reference
    x = stage_map.rollout(initial_state(scenario, "mee"), np.asarray(thrust_N) / ref.force_N)[-1]
    a = x[0] / (1.0 - x[1] ** 2 - x[2] ** 2) * ref.length_km  # p / (1 - e^2)
    return float(abs(a - scenario.target.a_km)) if math.isfinite(a) else math.inf


def first_guesses(scenario: Scenario, first_guess: str) -> list[tuple[str, np.ndarray]]:
    """The first guesses ``solve`` tries, in order, as ``(name, thrust_N)``.

    ``"nominal"``: the nominal, then the tangential guess; ``"tangential"``: that one only;
    ``"guidance"``: the guidance guess, then the tangential one;
    ``"auto"``: both, the tangential first when the nominal is poor: its final semi-major
    axis misses the target's by more than the whole change ``|af - a0|`` (worse than not
    thrusting) and the tangential misses by less than half as much.

    Raises:
        ValueError: ``first_guess`` not in :data:`FIRST_GUESSES`.
    """
    if first_guess not in FIRST_GUESSES:
        raise ValueError(f"first_guess must be one of {FIRST_GUESSES}, got {first_guess!r}")
    if first_guess == "guidance":
        return [("guidance", guidance_thrust_N(scenario)), ("tangential", tangential_thrust_N(scenario))]
    nominal = ("nominal", nominal_thrust_N(scenario))
    tangential = ("tangential", tangential_thrust_N(scenario))
    if first_guess == "tangential":
        return [tangential]
    if first_guess == "auto":
        miss = guess_miss_km(scenario, nominal[1])
        if (miss > abs(scenario.target.a_km - scenario.initial.a_km)
                and 2.0 * guess_miss_km(scenario, tangential[1]) < miss):
            return [tangential, nominal]
    return [nominal, tangential]
