"""Randomised orbit-raising scenarios, for agents that must generalise beyond the paper case."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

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


def _check_fraction(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")


@dataclass(frozen=True)
class ScenarioSampler:
    """Draws scenarios around a base case (by default the paper's), uniformly in each range.

    Named presets (:data:`SAMPLER_PRESETS`, :meth:`preset`): ``"paper"`` (the defaults
    below), ``"wide-leo"``, ``"many-rev"`` and ``"eclipse"``; ``ScenarioSampler(...)`` with no preset is
    ``"paper"``.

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

    Exact special orbits (probabilities, default 0: no extra random numbers are drawn, so
    the draws of a sampler that leaves them at 0 do not change):
        circular_fraction: Probability that the initial orbit is exactly circular (``e = 0``)
            instead of drawn from ``initial_e``, and, independently, that the target is.
        equatorial_fraction: Probability that the initial orbit is exactly equatorial
            (``i = 0``) instead of drawn from ``initial_i_deg``.

    The date (default ``None``: the base's ``epoch_utc``; drawn first, so samplers that leave
    it unset keep their stream):
        epoch_range_utc: ``(start, end)`` ISO 8601 UTC strings: ``epoch_utc`` uniform between
            them (to the second). With a shadow in ``base`` it sets the Sun of each draw.

    The target inclination is the initial one plus ``delta_i_deg``, clipped at 0 (so an
    equatorial initial orbit with a symmetric ``delta_i_deg`` has an equatorial target half
    the time) and reflected at 180 deg (``360 - i``: exactly retrograde equatorial orbits
    are singular in every element set the project integrates). Circular and equatorial
    orbits can be flown and solved with modified equinoctial elements only (the Keplerian
    ones are singular there and are refused with a ``ValueError``).
    """

    base: Scenario = field(default_factory=Scenario.paper)
    initial_altitude_km: tuple[float, float] = (400.0, 600.0)
    initial_e: tuple[float, float] = (0.005, 0.02)
    initial_i_deg: tuple[float, float] = (82.0, 98.0)
    target_altitude_km: tuple[float, float] = (1000.0, 1300.0)
    target_e: tuple[float, float] = (0.01, 0.05)
    delta_i_deg: tuple[float, float] = (-0.5, 0.5)
    delta_raan_deg: tuple[float, float] = (-0.2, 0.2)
    circular_fraction: float = 0.0
    equatorial_fraction: float = 0.0
    epoch_range_utc: tuple[str, str] | None = None

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "ScenarioSampler":
        """The sampler of preset ``name`` (:data:`SAMPLER_PRESETS`), with fields replaced by
        ``overrides`` (e.g. ``ScenarioSampler.preset("wide-leo", initial_i_deg=(0, 90))``).

        A ``base`` override is merged into the preset's own base, not put in its place, so
        the preset keeps what makes it the preset (``"eclipse"``: its shadow; ``"many-rev"``:
        its 10 days, 6,000 stages and 0.2 N nominal thrust) unless the override changes it:

        * a mapping of :class:`Scenario` fields (``base={"n_stages": 1200}``) replaces those
          fields of the preset's base, and only those;
        * a :class:`Scenario` is read as :meth:`Scenario.paper` with changes: the fields in
          which it differs from the paper case replace the preset's, the others keep the
          preset's (``base=Scenario.paper(tof_s=2 * 86400, n_stages=1200)`` on ``"eclipse"``
          is a two-day transfer in the shadow). To set one of the preset's base fields back
          to the paper's value, pass a mapping (``base={"shadow": "none",
          "shadow_smoothing_deg": 0.0}``: a smoothing needs a shadow).

        Raises:
            ValueError: unknown preset (the allowed names are listed), unknown field, a
                ``base`` that is neither a Scenario nor a mapping of its fields, or an
                invalid value.
        """
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown ScenarioSampler field(s) {sorted(unknown)}; allowed: "
                             f"{[f.name for f in fields(cls)]}")
        merged = {**preset_fields(name), **overrides}
        if "base" in overrides:
            merged["base"] = preset_base(name, overrides["base"])
        return cls(**merged)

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
        for name in ("circular_fraction", "equatorial_fraction"):
            _check_fraction(name, getattr(self, name))
        if self.epoch_range_utc is not None:
            from .sun import parse_epoch_utc

            bounds = self.epoch_range_utc
            if not (isinstance(bounds, (tuple, list)) and len(bounds) == 2):
                raise ValueError(f"epoch_range_utc must be a (start, end) pair of ISO 8601 UTC strings, got {bounds!r}")
            start, end = (parse_epoch_utc(b, "epoch_range_utc") for b in bounds)
            if not start <= end:
                raise ValueError(f"epoch_range_utc must have start <= end, got {bounds!r}")
            object.__setattr__(self, "epoch_range_utc", tuple(bounds))

    def _special(self, rng: np.random.Generator, fraction: float) -> bool:
        # Draws only when the fraction is set: samplers without special orbits keep their stream.
        return fraction > 0.0 and bool(rng.random() < fraction)

    def sample(self, rng: np.random.Generator) -> Scenario:
        """One scenario drawn with ``rng`` (e.g. an environment's ``np_random``)."""
        from .propagate import propagate

        def u(bounds: tuple[float, float]) -> float:
            return float(rng.uniform(bounds[0], bounds[1]))

        base = self.base
        if self.epoch_range_utc is not None:
            from .sun import parse_epoch_utc, shift_epoch

            start, end = (parse_epoch_utc(b) for b in self.epoch_range_utc)
            seconds = round(u((0.0, (end - start) * 86_400.0)))
            base = base.replace(epoch_utc=shift_epoch(self.epoch_range_utc[0], seconds))
        a_km = R_EARTH_KM + u(self.initial_altitude_km)
        e = 0.0 if self._special(rng, self.circular_fraction) else u(self.initial_e)
        i_deg = 0.0 if self._special(rng, self.equatorial_fraction) else u(self.initial_i_deg)
        initial = KeplerianElements(
            a_km=a_km,
            e=e,
            i_deg=i_deg,
            raan_deg=u((0.0, 360.0)),
            argp_deg=u((0.0, 360.0)),
            nu_deg=u((0.0, 360.0)),
        )
        i_target = max(initial.i_deg + u(self.delta_i_deg), 0.0)
        if i_target >= 180.0:
            i_target = 360.0 - i_target
        # The node drifts under J2 (degrees a day at mid inclinations): aim the target node
        # relative to where the nominal control takes it, so every draw is reachable.
        placeholder = base.replace(initial=initial, target=initial)
        raan_nominal = propagate(placeholder).kepler[-1, 3]
        target = KeplerianElements(
            a_km=R_EARTH_KM + u(self.target_altitude_km),
            e=0.0 if self._special(rng, self.circular_fraction) else u(self.target_e),
            i_deg=i_target,
            raan_deg=float(np.mod(raan_nominal + u(self.delta_raan_deg), 360.0)),
            argp_deg=u((0.0, 360.0)),
            nu_deg=u((0.0, 360.0)),
        )
        return base.replace(initial=initial, target=target)


_DAY_S = 86400.0

#: The named presets of :meth:`ScenarioSampler.preset`: their fields, and what they are.
SAMPLER_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "doc": "The defaults: near-polar raises around the paper case (24 h, 600 stages, 1.5 N "
               "on 150 kg, about 15 revolutions); the draws of ScenarioSampler().",
        "fields": {},
    },
    "wide-leo": {
        "doc": "Any inclination and low orbit, circular and equatorial orbits included, on the "
               "paper's spacecraft and 24 h: initial altitude 300-900 km, e 0-0.01 (pericentre at least "
               "230 km up), target e 0-0.05, 20 % of the initial and of the target orbits exactly "
               "circular (independently), inclination 0-180 deg (10 % exactly "
               "equatorial), target altitude 900-1400 km, inclination change +-1 deg, "
               "node +-0.5 deg off where J2 takes it. The largest raises need most of the 1.5 N "
               "bound: some draws may be infeasible.",
        "fields": {
            "initial_altitude_km": (300.0, 900.0), "initial_e": (0.0, 0.01), "initial_i_deg": (0.0, 180.0),
            "target_altitude_km": (900.0, 1400.0), "target_e": (0.0, 0.05), "delta_i_deg": (-1.0, 1.0),
            "delta_raan_deg": (-0.5, 0.5), "circular_fraction": 0.2, "equatorial_fraction": 0.1,
        },
    },
    "many-rev": {
        "doc": "About 130 revolutions: 10 days in 6,000 stages (144 s each, as the paper's), the "
               "paper's spacecraft with a 0.2 N tangential nominal thrust (roughly the velocity "
               "change of the raise spread over the 10 days); near-polar raises from 400-600 km "
               "to 2,800-3,800 km altitude, e 0.005-0.02 to 0.01-0.05, inclination change "
               "+-0.5 deg, node +-0.2 deg off where J2 takes it.",
        "fields": {
            "base": {"tof_s": 10.0 * _DAY_S, "n_stages": 6000, "nominal_thrust_N": (0.2, 0.0, 0.0)},
            "target_altitude_km": (2800.0, 3800.0),
        },
    },
    "eclipse": {
        "doc": "The paper preset's raises in the Earth's shadow: the conical shadow smoothed over "
               "2 deg (orbit_env.shadow), the start drawn uniformly over 2025, so the Sun's angle to "
               "the orbit (and the eclipse fraction, 0 to about 40 %) varies from draw to draw.",
        "fields": {
            "base": {"epoch_utc": "2025-01-01T00:00:00Z", "shadow": "conical", "shadow_smoothing_deg": 2.0},
            "epoch_range_utc": ("2025-01-01T00:00:00Z", "2026-01-01T00:00:00Z"),
        },
    },
}
#: The preset names.
PRESET_NAMES = tuple(SAMPLER_PRESETS)


def preset_base(name: str, base: Any) -> Scenario:
    """Preset ``name``'s base with the user's ``base`` merged in (see :meth:`ScenarioSampler.preset`):
    the changes to :meth:`Scenario.paper` of the preset, then those of ``base`` (a mapping of
    :class:`Scenario` fields, or a :class:`Scenario`'s fields that differ from the paper case).

    Raises:
        ValueError: ``base`` is neither, names a field :class:`Scenario` does not have, or
            the merged scenario is invalid.
    """
    own = dict(SAMPLER_PRESETS[name]["fields"].get("base", {})) if name in SAMPLER_PRESETS else {}
    names = [f.name for f in fields(Scenario)]
    if isinstance(base, Scenario):
        paper = Scenario.paper()
        changes = {k: getattr(base, k) for k in names if getattr(base, k) != getattr(paper, k)}
    elif isinstance(base, Mapping):
        changes = dict(base)
        unknown = sorted(set(map(str, changes)) - set(names))
        if unknown:
            raise ValueError(f"base has unknown Scenario field(s) {unknown}; allowed: {names}")
    else:
        raise ValueError(f"base must be an orbit_env.Scenario or a mapping of its fields, got {type(base)!r}")
    return Scenario.paper(**{**own, **changes})


def preset_fields(name: str) -> dict[str, Any]:
    """The :class:`ScenarioSampler` fields of preset ``name`` (a preset's ``base`` holds
    changes to :meth:`Scenario.paper`; here it is built).

    Raises:
        ValueError: ``name`` is not one of :data:`PRESET_NAMES` (listed).
    """
    if not isinstance(name, str) or name not in SAMPLER_PRESETS:
        raise ValueError(f"unknown scenario preset {name!r}; allowed: {list(PRESET_NAMES)}")
    out = dict(SAMPLER_PRESETS[name]["fields"])
    if "base" in out:
        out["base"] = Scenario.paper(**out["base"])
    return out
