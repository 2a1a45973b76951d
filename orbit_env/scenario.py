"""The orbit-raising problem definition, in physical units.

A :class:`Scenario` is everything the environment and the optimiser need to pose one
transfer: the spacecraft (mass, engine), the time of flight and its discretisation into
constant-thrust stages, the perturbations, the initial and target orbits, and the nominal
control used as the optimiser's first guess. :class:`ReferenceQuantities` holds the
adimensionalisation of the paper's eq. (2) derived from it.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, replace
from typing import Any, Mapping, Sequence

import numpy as np

from .constants import G0_M_S2, J2, MU_KM3_S2, R_EARTH_KM
from .elements import KeplerianElements
from .validation import check_bool, finite_float, is_real


def _check_orbit(name: str, elements: Any) -> KeplerianElements:
    if not isinstance(elements, KeplerianElements):
        raise ValueError(f"{name} must be an orbit_env.KeplerianElements, got {type(elements)!r}")
    if not elements.a_km > R_EARTH_KM:
        raise ValueError(
            f"{name}.a_km must be > R_E = {R_EARTH_KM} km, got {elements.a_km}"
        )
    if elements.a_km * (1.0 - elements.e) <= R_EARTH_KM:
        raise ValueError(
            f"{name}: the pericentre radius a_km * (1 - e) = "
            f"{elements.a_km * (1.0 - elements.e):.3f} km must be > R_E = {R_EARTH_KM} km"
        )
    return elements


@dataclass(frozen=True)
class Scenario:
    """One low-thrust orbit transfer, in physical units (validated on construction).

    Attributes:
        m0_kg: Initial wet mass [kg], > 0.
        isp_s: Specific impulse [s], > 0.
        tof_s: Time of flight [s], > 0.
        n_stages: Number of decision steps, >= 1. A stage lasts ``tof_s / n_stages`` seconds
            with a thrust constant in the local frame (TNH or RTN).
        u_max_N: Maximum thrust magnitude [N], > 0, or ``None`` for an unbounded control.
        j2: Whether the J2 zonal perturbation acts.
        initial: Initial orbit (osculating), ``a (1 - e) > R_E``.
        target: Target orbit (osculating at the final time); ``target.nu_deg`` is the
            rendezvous true anomaly.
        nominal_thrust_N: Nominal (first-guess) thrust ``(u_t, u_n, u_h)`` in TNH [N].
        mass_divisor: The divisor ``n`` of the paper's eq. (2): ``m_ref = m0 / n``, > 0.
        n_substeps: Fixed Runge-Kutta (RK4) steps per stage, >= 1. Part of the problem's
            discretisation: the environment and the optimiser both integrate with it, so the
            discrete problem they solve is the same.
        epoch_utc: Start of the transfer, an ISO 8601 date-time (``"2024-06-20T20:51:00Z"``;
            another zone is converted, a naive one read as UTC), or ``None``: it places the
            Sun (:mod:`orbit_env.sun`). Needed by a shadow. The transfer must start and end
            within 1950-2049 UTC. Stored in one spelling (:func:`orbit_env.sun.canonical_epoch`).
        shadow: The Earth's shadow on the solar-electric thrust: ``"none"`` (default),
            ``"cylindrical"`` (umbra) or ``"conical"`` (umbra and penumbra); the thrust
            applied is the commanded one times the sunlit fraction (:mod:`orbit_env.shadow`).
        shadow_smoothing_deg: Half-width [deg] of the smoothed shadow switch: 0 (the exact
            model) or in ``[MIN_SMOOTHING_DEG, 30]`` (:data:`orbit_env.shadow.MIN_SMOOTHING_DEG`);
            0 without a shadow. The optimiser needs it > 0.
    """

    m0_kg: float
    isp_s: float
    tof_s: float
    n_stages: int
    u_max_N: float | None
    j2: bool
    initial: KeplerianElements
    target: KeplerianElements
    nominal_thrust_N: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mass_divisor: float = 1.0
    n_substeps: int = 4
    epoch_utc: str | None = None
    shadow: str = "none"
    shadow_smoothing_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("m0_kg", "isp_s", "tof_s", "mass_divisor"):
            value = finite_float(name, getattr(self, name))
            if not value > 0.0:
                raise ValueError(f"{name} must be > 0, got {value}")
            object.__setattr__(self, name, value)
        for name in ("n_stages", "n_substeps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.u_max_N is not None:
            u_max = finite_float("u_max_N", self.u_max_N)
            if not u_max > 0.0:
                raise ValueError(f"u_max_N must be > 0 or None (unbounded), got {u_max}")
            object.__setattr__(self, "u_max_N", u_max)
        object.__setattr__(self, "j2", check_bool("j2", self.j2))
        _check_orbit("initial", self.initial)
        _check_orbit("target", self.target)
        self._check_light()
        raw = self.nominal_thrust_N
        if isinstance(raw, (str, bytes)) or not all(is_real(v) for v in np.ravel(np.asarray(raw, dtype=object))):
            raise ValueError(f"nominal_thrust_N must hold 3 real numbers (u_t, u_n, u_h) [N], got {raw!r}")
        nominal = np.asarray(raw, dtype=float)
        if nominal.shape != (3,):
            raise ValueError(
                f"nominal_thrust_N must hold 3 values (u_t, u_n, u_h) [N], got shape {nominal.shape}"
            )
        if not np.all(np.isfinite(nominal)):
            raise ValueError(f"nominal_thrust_N must be finite, got {nominal.tolist()}")
        if self.u_max_N is not None and np.linalg.norm(nominal) > self.u_max_N * (1 + 1e-12):
            raise ValueError(
                f"|nominal_thrust_N| = {np.linalg.norm(nominal):.6g} N must be <= "
                f"u_max_N = {self.u_max_N} N"
            )
        object.__setattr__(self, "nominal_thrust_N", tuple(float(v) for v in nominal))

    def _check_light(self) -> None:
        from .shadow import MIN_SMOOTHING_DEG, SHADOW_CODES
        from .sun import canonical_epoch, check_epoch_span

        if self.epoch_utc is not None:
            object.__setattr__(self, "epoch_utc", canonical_epoch(self.epoch_utc))
            check_epoch_span(self.epoch_utc, self.tof_s)
        if not isinstance(self.shadow, str) or self.shadow not in SHADOW_CODES:
            raise ValueError(f"shadow must be one of {tuple(SHADOW_CODES)}, got {self.shadow!r}")
        if self.shadow != "none" and self.epoch_utc is None:
            raise ValueError(f"shadow {self.shadow!r} needs epoch_utc (the date places the Sun), got None")
        width = finite_float("shadow_smoothing_deg", self.shadow_smoothing_deg)
        if not (width == 0.0 or MIN_SMOOTHING_DEG <= width <= 30.0):
            raise ValueError(f"shadow_smoothing_deg must be 0 (the exact switch) or in [{MIN_SMOOTHING_DEG:g}, 30], "
                             f"got {width}")
        if self.shadow == "none" and width != 0.0:
            raise ValueError(f"shadow_smoothing_deg smooths a shadow: with shadow 'none' it must be 0, got {width}")
        object.__setattr__(self, "shadow_smoothing_deg", width)

    # ------------------------------------------------------------------------------------
    @classmethod
    def paper(cls, **overrides: Any) -> "Scenario":
        """The orbit raising of Nugnes & Colombo, Tables 1-2, with the gaps filled.

        From the paper: m0 = 150 kg, Isp = 1500 s, TOF = 24 h, initial altitude 450 km and
        inclination 87.4 deg; target altitude 1200 km, e = 0.05, i = 87.9 deg, RAAN = 40 deg,
        argument of pericentre = 40 deg, true anomaly = 120 deg; nominal thrust [0.6, 0, 0] N
        (tangential); J2 on.

        Not given by the paper, fixed here:

        * initial e = 0.01 (the Keplerian form is singular at e = 0), RAAN = 40 deg,
          argument of pericentre = 40 deg, true anomaly = 0 deg;
        * altitudes are taken over the equatorial radius: ``a = R_E + altitude``;
        * ``n_stages = 600`` (144 s per stage, ~40 stages per revolution);
        * ``u_max_N = 1.5`` N, so the paper's unbounded optimum is interior while RL actions
          stay bounded;
        * ``mass_divisor`` ``n = 1`` (the adimensional mass starts at 1 and stays near it);
        * ``n_substeps = 4`` RK4 steps per stage (36 s): the final semi-major axis then
          agrees with a tight adaptive integration to well under 1 m (see the tests).

        Keyword arguments replace any field, e.g. ``Scenario.paper(n_stages=1200)``.
        """
        scenario = cls(
            m0_kg=150.0,
            isp_s=1500.0,
            tof_s=24.0 * 3600.0,
            n_stages=600,
            u_max_N=1.5,
            j2=True,
            initial=KeplerianElements(
                a_km=R_EARTH_KM + 450.0, e=0.01, i_deg=87.4, raan_deg=40.0, argp_deg=40.0, nu_deg=0.0
            ),
            target=KeplerianElements(
                a_km=R_EARTH_KM + 1200.0, e=0.05, i_deg=87.9, raan_deg=40.0, argp_deg=40.0,
                nu_deg=120.0,
            ),
            nominal_thrust_N=(0.6, 0.0, 0.0),
            mass_divisor=1.0,
            n_substeps=4,
        )
        return replace(scenario, **overrides) if overrides else scenario

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def half_turned(self) -> "Scenario":
        """The same transfer in the inertial frame turned half a revolution about its x axis
        (:meth:`KeplerianElements.half_turned` of both orbits; everything else unchanged).
        The dynamics (two-body, J2, thrust in the local frame) are the same in both frames,
        so a control sequence flies both to the same physical trajectory; a retrograde
        transfer's half-turned copy is prograde, where the modified equinoctial elements are
        well conditioned. Its own inverse."""
        if self.shadow != "none":
            raise ValueError("half_turned: a scenario with a shadow has its Sun in the J2000 frame; "
                             "the half-turned frame has none (solve it in its own frame)")
        return replace(self, initial=self.initial.half_turned(), target=self.target.half_turned())

    @property
    def stage_duration_s(self) -> float:
        """Duration of one constant-thrust stage [s]."""
        return self.tof_s / self.n_stages

    @property
    def reference(self) -> "ReferenceQuantities":
        """The adimensionalisation of eq. (2) for this scenario."""
        return ReferenceQuantities.from_scenario(self)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable description (inverse: :meth:`from_dict`)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["initial"] = dict(zip(KeplerianElements.FIELDS, self.initial.as_array().tolist()))
        out["target"] = dict(zip(KeplerianElements.FIELDS, self.target.as_array().tolist()))
        out["nominal_thrust_N"] = list(self.nominal_thrust_N)
        # Left out at their defaults, so that a scenario without a Sun keeps the description
        # (and the reference-set key) it had before these fields existed.
        for key, default in (("epoch_utc", None), ("shadow", "none"), ("shadow_smoothing_deg", 0.0)):
            if out[key] == default:
                del out[key]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Scenario":
        """Builds a scenario from :meth:`to_dict` output.

        Raises:
            ValueError: ``data`` is not a mapping, a required key is missing or an unknown
                key is present (both named), or a value is invalid.
        """
        fields = cls.__dataclass_fields__
        required = [k for k, f in fields.items() if f.default is MISSING and f.default_factory is MISSING]
        data = dict(_check_keys("scenario", data, required, list(fields)))
        for name in ("initial", "target"):
            orbit = _check_keys(name, data[name], KeplerianElements.FIELDS, KeplerianElements.FIELDS)
            data[name] = KeplerianElements(**orbit)
        if "nominal_thrust_N" in data:
            nominal = data["nominal_thrust_N"]
            if not isinstance(nominal, (list, tuple)):
                raise ValueError(f"nominal_thrust_N must be a list of 3 numbers [N], got {nominal!r}")
            data["nominal_thrust_N"] = tuple(nominal)
        return cls(**data)


def _check_keys(name: str, data: Any, required: Sequence[str], allowed: Sequence[str]) -> Mapping[str, Any]:
    """``data`` if it is a mapping with every ``required`` key and no other than ``allowed``."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{name} must be a mapping (dict), got {type(data).__name__}")
    missing = [k for k in required if k not in data]
    extra = sorted(str(k) for k in data if k not in allowed)
    if missing or extra:
        raise ValueError(f"{name}: missing key(s) {missing}, unknown key(s) {extra}; "
                         f"expected {list(allowed)}")
    return data


@dataclass(frozen=True)
class ReferenceQuantities:
    """Reference quantities of the paper's eq. (2) for the adimensional dynamics.

    ``L_ref`` is the larger of the initial and target semi-major axes; ``t_ref =
    sqrt(L_ref^3 / mu)``, ``v_ref = sqrt(mu / L_ref)``, ``m_ref = m0 / n`` and ``u_ref =
    m_ref mu / L_ref^2`` (a force). In these units ``mu = 1``, so the adimensional Gauss
    equations are the dimensional ones with ``mu = 1`` and disturbing acceleration
    ``u / m``.

    Attributes:
        length_km: ``L_ref`` [km].
        time_s: ``t_ref`` [s].
        speed_km_s: ``v_ref`` [km/s].
        mass_kg: ``m_ref`` [kg].
        force_N: ``u_ref`` [N] (``m_ref * mu / L_ref^2`` with the km -> m conversion).
        mass_flow: The adimensional mass-flow coefficient ``c``: ``dm/dt = -c |u|``.
            Derived from ``dm/dt = -|u| / (Isp g0)``: ``c = u_ref t_ref / (m_ref Isp g0)
            = v_ref / (Isp g0)`` (the paper's eq. (3) prints ``mu / L_ref`` where
            ``sqrt(mu / L_ref)`` belongs).
        j2_coefficient: ``J2 (R_E / L_ref)^2`` if J2 is on, else 0.
        radius_earth: ``R_E / L_ref``.
    """

    length_km: float
    time_s: float
    speed_km_s: float
    mass_kg: float
    force_N: float
    mass_flow: float
    j2_coefficient: float
    radius_earth: float

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> "ReferenceQuantities":
        length = max(scenario.initial.a_km, scenario.target.a_km)
        time = math.sqrt(length**3 / MU_KM3_S2)
        speed = math.sqrt(MU_KM3_S2 / length)
        mass = scenario.m0_kg / scenario.mass_divisor
        force = mass * MU_KM3_S2 / length**2 * 1.0e3  # kg km/s^2 -> N
        mass_flow = speed * 1.0e3 / (scenario.isp_s * G0_M_S2)
        radius = R_EARTH_KM / length
        return cls(
            length_km=length,
            time_s=time,
            speed_km_s=speed,
            mass_kg=mass,
            force_N=force,
            mass_flow=mass_flow,
            j2_coefficient=J2 * radius**2 if scenario.j2 else 0.0,
            radius_earth=radius,
        )
