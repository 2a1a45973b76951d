"""Randomised orbit-raising scenarios, for agents that must generalise beyond the paper case."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from .constants import R_EARTH_KM
from .elements import KeplerianElements
from .scenario import Scenario


def _check_range(name: str, bounds: tuple[float, float], lo: float, hi: float) -> None:
    try:
        a, b = (float(v) for v in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (low, high) pair, got {bounds!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and lo <= a <= b <= hi):
        raise ValueError(f"{name} = {bounds!r} must satisfy {lo} <= low <= high <= {hi}")


@dataclass(frozen=True)
class ScenarioSampler:
    """Draws scenarios around a base case (by default the paper's), uniformly in each range.

    Everything not drawn (mass, engine, time of flight, stages, J2, thrust bound, nominal
    control) is taken from ``base``. The defaults keep the transfers within reach of the
    paper's spacecraft (1.5 N on 150 kg for 24 h): the DDP optimiser solved each of 8 draws
    (``np.random.default_rng(1)``) within the bound, at costs of 25,000-63,000 N^2 s (the
    paper case: 49,034), with the 1.5 N bound active in 5 of them; the tests solve two draws.

    Ranges (low, high):
        initial_altitude_km: Initial altitude over R_E [km]. Default (400, 600).
        initial_e: Initial eccentricity. Default (0.005, 0.02).
        initial_i_deg: Initial inclination [deg]. Default (82, 98): near-polar, as the paper.
        target_altitude_km: Target altitude over R_E [km]. Default (1000, 1300).
        target_e: Target eccentricity. Default (0.01, 0.05).
        delta_i_deg: Target minus initial inclination [deg]. Default (-0.5, 0.5).
        delta_raan_deg: Target RAAN minus the RAAN the nominal control reaches (which
            includes the J2 drift of the node) [deg]. Default (-0.2, 0.2).
        Initial RAAN, argument of pericentre and true anomaly, and target argument of
        pericentre and true anomaly, are uniform in [0, 360) deg.
    """

    base: Scenario = field(default_factory=Scenario.paper)
    initial_altitude_km: tuple[float, float] = (400.0, 600.0)
    initial_e: tuple[float, float] = (0.005, 0.02)
    initial_i_deg: tuple[float, float] = (82.0, 98.0)
    target_altitude_km: tuple[float, float] = (1000.0, 1300.0)
    target_e: tuple[float, float] = (0.01, 0.05)
    delta_i_deg: tuple[float, float] = (-0.5, 0.5)
    delta_raan_deg: tuple[float, float] = (-0.2, 0.2)

    def __post_init__(self) -> None:
        if not isinstance(self.base, Scenario):
            raise ValueError(f"base must be an orbit_env.Scenario, got {type(self.base)!r}")
        limits = {
            "initial_altitude_km": (0.0, 1e6),
            "target_altitude_km": (0.0, 1e6),
            "initial_e": (0.0, 0.9),
            "target_e": (0.0, 0.9),
            "initial_i_deg": (0.0, 180.0),
            "delta_i_deg": (-180.0, 180.0),
            "delta_raan_deg": (-180.0, 180.0),
        }
        for f in fields(self):
            if f.name in limits:
                _check_range(f.name, getattr(self, f.name), *limits[f.name])

    def sample(self, rng: np.random.Generator) -> Scenario:
        """One scenario drawn with ``rng`` (e.g. an environment's ``np_random``)."""
        from .propagate import propagate

        def u(bounds: tuple[float, float]) -> float:
            return float(rng.uniform(bounds[0], bounds[1]))

        initial = KeplerianElements(
            a_km=R_EARTH_KM + u(self.initial_altitude_km),
            e=u(self.initial_e),
            i_deg=u(self.initial_i_deg),
            raan_deg=u((0.0, 360.0)),
            argp_deg=u((0.0, 360.0)),
            nu_deg=u((0.0, 360.0)),
        )
        i_target = min(max(initial.i_deg + u(self.delta_i_deg), 0.0), 180.0)
        # The node drifts under J2 (degrees a day at mid inclinations): aim the target node
        # relative to where the nominal control takes it, so every draw is reachable.
        placeholder = self.base.replace(initial=initial, target=initial)
        raan_nominal = propagate(placeholder).kepler[-1, 3]
        target = KeplerianElements(
            a_km=R_EARTH_KM + u(self.target_altitude_km),
            e=u(self.target_e),
            i_deg=i_target,
            raan_deg=float(np.mod(raan_nominal + u(self.delta_raan_deg), 360.0)),
            argp_deg=u((0.0, 360.0)),
            nu_deg=u((0.0, 360.0)),
        )
        return self.base.replace(initial=initial, target=target)
