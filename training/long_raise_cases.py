"""The long-raise family of the DDP suite: raises of 2-20 days as a new user would pose them.

Case ``j`` of seed ``s`` is drawn from ``np.random.default_rng([LONG_RAISE_CODE, s, j])``
(independent of the random family's streams), all draws independent:

* duration ``D`` uniform in ``[2, 20]`` days, the time of flight ``D`` days, 600 stages a
  day (the paper's 144 s stages: about 40 a revolution at 500 km), 4 RK4 steps per stage;
* the orbit raised from 500 km (over the equatorial radius) by 300 km a day, ``e = 0.01``
  before and after;
* inclination uniform in ``[0, 98]`` deg;
* with probability 0.5 a small plane change: the inclination changed by a uniform ``[-0.5,
  0.5]`` deg (reflected at 0) and the node by another; else none. The target node is where
  the tangential first guess (:func:`ddp_baseline.first_guess.tangential_thrust_N`) drifts
  under J2, plus that change;
* initial RAAN, argument of pericentre and true anomaly, target argument of pericentre and
  true anomaly: uniform in ``[0, 360)`` deg;
* the paper's spacecraft and its default nominal thrust, 0.6 N tangential (``first_guess=
  "auto"`` replaces it when it misses the target; over a long raise it does), bounded at
  the paper's 1.5 N with probability 0.5, else unbounded.

:func:`draw_long_raise` returns the same record layout as
:func:`training.ddp_suite.draw_case` (``revolutions``: the time of flight over the period of
the mean orbit), plus ``days``, ``plane_change`` and ``family``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: First entropy word of every long-raise case's generator.
LONG_RAISE_CODE = 0xDD96
#: Duration range [days].
DAYS = (2.0, 20.0)
#: Raise of the semi-major axis per day [km].
KM_PER_DAY = 300.0
#: Stages per day.
STAGES_PER_DAY = 600
#: Initial altitude over the equatorial radius [km].
ALTITUDE_KM = 500.0
#: Eccentricity before and after.
ECCENTRICITY = 0.01
#: Inclination range [deg].
INCLINATION_DEG = (0.0, 98.0)
#: Largest change of the inclination and of the node [deg] in a plane change.
PLANE_CHANGE_DEG = 0.5
#: The thrust bound of a bounded case [N] (the paper's).
U_MAX_N = 1.5
#: The family's name (``--family``).
FAMILY = "long-raise"


def draw_long_raise(seed: int, index: int) -> dict[str, Any]:
    """Case ``index`` of long-raise suite ``seed`` (module doc); ``seed`` and ``index`` >= 0
    (checked by the caller)."""
    from ddp_baseline.first_guess import tangential_thrust_N
    from orbit_env import KeplerianElements, Scenario, propagate
    from orbit_env.constants import MU_KM3_S2, R_EARTH_KM

    rng = np.random.default_rng([LONG_RAISE_CODE, seed, index])
    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    days = u(*DAYS)
    i0 = u(*INCLINATION_DEG)
    plane_change = bool(rng.random() < 0.5)
    di, d_raan = u(-PLANE_CHANGE_DEG, PLANE_CHANGE_DEG), u(-PLANE_CHANGE_DEG, PLANE_CHANGE_DEG)
    if not plane_change:
        di = d_raan = 0.0
    i1 = abs(i0 + di)
    angles0 = [u(0.0, 360.0) for _ in range(3)]
    angles1 = [u(0.0, 360.0) for _ in range(2)]
    bounded = bool(rng.random() < 0.5)

    a0 = R_EARTH_KM + ALTITUDE_KM
    a1 = a0 + KM_PER_DAY * days
    tof = 86400.0 * days
    initial = KeplerianElements(a_km=a0, e=ECCENTRICITY, i_deg=i0, raan_deg=angles0[0], argp_deg=angles0[1],
                                nu_deg=angles0[2])
    base = Scenario.paper(tof_s=tof, n_stages=int(round(STAGES_PER_DAY * days)), initial=initial, target=initial,
                          u_max_N=U_MAX_N if bounded else None)
    target = KeplerianElements(a_km=a1, e=ECCENTRICITY, i_deg=i1, raan_deg=0.0, argp_deg=angles1[0],
                               nu_deg=angles1[1])
    aimed = base.replace(target=target)
    raan = float(propagate(aimed, tangential_thrust_N(aimed)).kepler[-1, 3])
    scenario = aimed.replace(target=KeplerianElements(a_km=a1, e=ECCENTRICITY, i_deg=i1,
                                                      raan_deg=float(np.mod(raan + d_raan, 360.0)),
                                                      argp_deg=angles1[0], nu_deg=angles1[1]))
    a_mean = 0.5 * (a0 + a1)
    return {
        "index": index,
        "family": FAMILY,
        "days": days,
        "plane_change": plane_change,
        "revolutions": tof / (2.0 * math.pi * math.sqrt(a_mean**3 / MU_KM3_S2)),
        "stages_per_rev": None,
        "n_stages": scenario.n_stages,
        "bounded": bounded,
        "u_max_N": scenario.u_max_N,
        "nominal_thrust_N": float(scenario.nominal_thrust_N[0]),
        "equatorial_initial": False,
        "equatorial_target": False,
        "circular_initial": False,
        "circular_target": False,
        "scenario": scenario.to_dict(),
    }


def _inclination_deg(case: dict[str, Any]) -> float:
    """The initial inclination [deg] of a record."""
    return float(case["scenario"]["initial"]["i_deg"])


#: The long-raise family's summary groups: name -> predicate on a record.
LONG_RAISE_GROUPS = {
    "bounded": lambda c: c["bounded"],
    "unbounded": lambda c: not c["bounded"],
    "plane change": lambda c: c["plane_change"],
    "in plane": lambda c: not c["plane_change"],
    "i < 30 deg": lambda c: _inclination_deg(c) < 30.0,
    "30-60 deg": lambda c: 30.0 <= _inclination_deg(c) < 60.0,
    ">= 60 deg": lambda c: _inclination_deg(c) >= 60.0,
    "2-5 days": lambda c: c["days"] < 5.0,
    "5-10 days": lambda c: 5.0 <= c["days"] < 10.0,
    "10-20 days": lambda c: c["days"] >= 10.0,
}
