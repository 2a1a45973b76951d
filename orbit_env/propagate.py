"""Propagation of a scenario under a piecewise-constant thrust, in physical units."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .constants import R_EARTH_KM
from .dynamics import element_code, frame_code
from .elements import kepler_to_mee, mee_to_kepler
from .validation import finite_float
from .scenario import ReferenceQuantities, Scenario
from .stage_map import StageMap

#: Below this eccentricity or inclination [rad] the Keplerian form is refused (singular).
KEPLER_SINGULARITY_TOL = 1e-6

#: Why a propagated trajectory ended: ``"completed"`` (every stage flown) or the first
#: non-physical state met, with the environment's names (``orbit_env.envs.kernels``) plus
#: ``"mass_depleted"`` (the environment counts that one as ``"non_finite_state"``).
END_REASONS = ("completed", "non_finite_state", "mass_depleted", "singular_elements", "escape",
               "reentry")


def first_unphysical(states: np.ndarray, elements: str, radius_min: float) -> tuple[int, str]:
    """The first row of ``states`` that is not a physical state, and why.

    Args:
        states: Adimensional states ``(N+1, 7)`` in ``elements``.
        elements: ``"mee"`` or ``"kepler"``.
        radius_min: Smallest allowed pericentre radius (adimensional, e.g. ``R_E / L_ref``).

    Returns:
        ``(row, reason)``: ``(N+1, "completed")`` if every row is physical, else the first bad
        row and the first reason that applies, checked in this order: a non-finite entry
        (``"non_finite_state"``), mass ``<= 0`` (``"mass_depleted"``), Keplerian ``e <= 0`` or
        ``i`` outside ``(0, pi)`` (``"singular_elements"``, Keplerian only), not elliptic:
        ``e >= 1`` or ``p, a <= 0`` (``"escape"``), pericentre radius below ``radius_min``
        (``"reentry"``).
    """
    x = np.asarray(states, dtype=float)
    with np.errstate(all="ignore"):  # the bad rows are what we are looking for
        finite = np.all(np.isfinite(x), axis=1)
        if elements == "mee":
            e = np.hypot(x[:, 1], x[:, 2])
            singular = np.zeros(len(x), dtype=bool)
            elliptic = (x[:, 0] > 0.0) & (e < 1.0)
            perigee = x[:, 0] / (1.0 + e)
        else:
            e = x[:, 1]
            singular = (e <= 0.0) | ~(np.sin(x[:, 2]) > 0.0)
            elliptic = (x[:, 0] > 0.0) & (e < 1.0)
            perigee = x[:, 0] * (1.0 - e)
        checks = (("non_finite_state", ~finite), ("mass_depleted", ~(x[:, 6] > 0.0)),
                  ("singular_elements", singular), ("escape", ~elliptic),
                  ("reentry", ~(perigee >= radius_min)))
    bad = np.zeros(len(x), dtype=bool)
    for _, mask in checks:
        bad |= mask
    if not bad.any():
        return len(x), "completed"
    row = int(np.argmax(bad))
    return row, next(name for name, mask in checks if mask[row])


def initial_state(scenario: Scenario, elements: str = "mee") -> np.ndarray:
    """The adimensional initial state ``(7,)`` of a scenario (mass 1 * n, i.e. m0 / m_ref)."""
    return orbit_state(scenario, scenario.initial.as_radians(), elements, scenario.m0_kg)


def target_state(scenario: Scenario, elements: str = "mee") -> np.ndarray:
    """The adimensional target elements ``(6,)`` (no mass) in the chosen representation."""
    return orbit_state(scenario, scenario.target.as_radians(), elements, scenario.m0_kg)[:6]


def orbit_state(scenario: Scenario, kepler_rad_km: np.ndarray, elements: str, mass_kg: float) -> np.ndarray:
    """Adimensional state ``(7,)`` from ``(a_km, e, i, raan, argp, nu)`` (angles in rad)."""
    element_code(elements)
    ref = scenario.reference
    kep = np.array(kepler_rad_km, dtype=float)
    kep[0] /= ref.length_km
    orbit = kepler_to_mee(kep) if elements == "mee" else kep
    return np.append(orbit, mass_kg / ref.mass_kg)


def states_to_kepler(states: np.ndarray, elements: str, reference: ReferenceQuantities) -> np.ndarray:
    """Adimensional states ``(..., 7)`` -> physical Keplerian ``(..., 6)``.

    Columns ``a_km, e, i_deg, raan_deg, argp_deg, nu_deg``; the three angles are wrapped
    into ``[0, 360)``.
    """
    states = np.asarray(states, dtype=float)
    orbit = states[..., :6]
    kep = mee_to_kepler(orbit) if elements == "mee" else orbit.copy()
    out = np.empty_like(kep)
    out[..., 0] = kep[..., 0] * reference.length_km
    out[..., 1] = kep[..., 1]
    out[..., 2] = np.degrees(kep[..., 2])
    out[..., 3:] = np.degrees(np.mod(kep[..., 3:], 2.0 * math.pi))
    return out


def wrap_deg(x: np.ndarray) -> np.ndarray:
    """Angle differences [deg] wrapped into ``(-180, 180]``."""
    return -np.mod(-np.asarray(x, dtype=float) + 180.0, 360.0) + 180.0


def terminal_error(elements_phys: np.ndarray, target_phys: np.ndarray) -> np.ndarray:
    """Achieved minus target Keplerian elements (physical, as :func:`states_to_kepler`) ``(..., 6)``; angle errors wrapped into ``(-180, 180]`` deg."""
    err = np.asarray(elements_phys, dtype=float) - np.asarray(target_phys, dtype=float)
    err[..., 3:] = wrap_deg(err[..., 3:])
    return err


def check_thrust(thrust_N: np.ndarray, scenario: Scenario, name: str = "thrust_N") -> np.ndarray:
    """Validates a control sequence ``(n_stages, 3)`` [N] against the scenario."""
    thrust = np.asarray(thrust_N, dtype=float)
    if thrust.shape != (scenario.n_stages, 3):
        raise ValueError(
            f"{name} must have shape (n_stages, 3) = ({scenario.n_stages}, 3), got {thrust.shape}"
        )
    bad = ~np.all(np.isfinite(thrust), axis=1)
    if bad.any():
        raise ValueError(f"{name} must be finite; stage {int(np.argmax(bad))} is {thrust[bad][0]}")
    if scenario.u_max_N is not None:
        norms = np.linalg.norm(thrust, axis=1)
        over = norms > scenario.u_max_N * (1.0 + 1e-9)
        if over.any():
            k = int(np.argmax(over))
            raise ValueError(
                f"{name}: |u| must be <= u_max_N = {scenario.u_max_N} N; stage {k} has {norms[k]:.6g} N"
            )
    return thrust


def check_kepler_regular(scenario: Scenario) -> None:
    """Refuses scenarios on which the Keplerian Gauss equations are singular."""
    for name, orbit in (("initial", scenario.initial), ("target", scenario.target)):
        if orbit.e < KEPLER_SINGULARITY_TOL:
            raise ValueError(
                f"{name}.e = {orbit.e} is (near) 0, where the Keplerian form is singular; "
                "use elements='mee'"
            )
        i = math.radians(orbit.i_deg)
        if min(i, math.pi - i) < KEPLER_SINGULARITY_TOL:
            raise ValueError(
                f"{name}.i_deg = {orbit.i_deg} is (near) equatorial, where the Keplerian form is "
                "singular; use elements='mee'"
            )


@dataclass(frozen=True)
class Trajectory:
    """A propagated transfer in physical units.

    Attributes:
        t_s: Stage boundary times ``(N+1,)`` [s].
        kepler: Osculating Keplerian elements ``(N+1, 6)``: ``a_km, e, i_deg, raan_deg,
            argp_deg, nu_deg`` (angles in ``[0, 360)``).
        mass_kg: Mass ``(N+1,)`` [kg].
        thrust_N: The stage thrusts ``(N, 3)`` [N] in ``frame``.
        cost_N2s: The paper's cost ``sum_k |u_k|^2 dt`` [N^2 s].
        states: The adimensional states ``(N+1, 7)`` in ``elements``.
        elements: ``"mee"`` or ``"kepler"``.
        frame: ``"tnh"`` or ``"rtn"``.
        end_reason: ``"completed"``, or why the propagation stopped early (one of
            :data:`END_REASONS`).
        end_stage: Stages flown, ``N``: ``n_stages`` if completed, else the index of the stage
            whose final state was not physical. The arrays are truncated to the physical part:
            ``N + 1`` boundary rows and ``N`` thrust rows, every row physical.
    """

    t_s: np.ndarray
    kepler: np.ndarray
    mass_kg: np.ndarray
    thrust_N: np.ndarray
    cost_N2s: float
    states: np.ndarray
    elements: str
    frame: str
    end_reason: str = "completed"
    end_stage: int = 0

    @property
    def completed(self) -> bool:
        """Whether every stage was flown on a physical orbit."""
        return self.end_reason == "completed"


def control_cost_N2s(thrust_N: np.ndarray, stage_duration_s: float) -> float:
    """The paper's cost, eq. (1), for piecewise-constant thrust: ``sum |u_k|^2 dt`` [N^2 s]."""
    return float(np.sum(np.square(thrust_N)) * stage_duration_s)


def propagate(
    scenario: Scenario, thrust_N: np.ndarray | None = None, frame: str = "tnh", elements: str = "mee",
    min_perigee_altitude_km: float = 0.0,
) -> Trajectory:
    """Propagates a scenario under piecewise-constant thrust.

    Args:
        scenario: The transfer.
        thrust_N: Thrust per stage ``(n_stages, 3)`` [N], constant over each stage in the
            local ``frame``; ``None`` repeats ``scenario.nominal_thrust_N`` (TNH).
        frame: ``"tnh"`` (tangential, normal, out-of-plane) or ``"rtn"``.
        elements: State representation integrated: ``"mee"`` (default, non-singular) or
            ``"kepler"`` (the paper's; refused for ``e = 0`` or equatorial orbits).
        min_perigee_altitude_km: Lowest pericentre altitude [km] over the equatorial radius
            still counted as physical, >= 0; default 0, the Earth's surface (the environment
            uses 100 km).

    Returns:
        The :class:`Trajectory`. It stops at the first stage whose final state is not
        physical (mass used up, pericentre below ``min_perigee_altitude_km``, orbit no longer
        elliptic, non-finite state: :func:`first_unphysical`), with the reason in
        ``end_reason`` and the stage in ``end_stage``; every row it returns is physical.

    Raises:
        ValueError: bad shape, non-finite or over-``u_max`` thrust, unknown frame or
            element set, a Keplerian integration of a singular orbit, or an initial
            pericentre below ``min_perigee_altitude_km``.
    """
    min_alt = finite_float("min_perigee_altitude_km", min_perigee_altitude_km)
    if not min_alt >= 0.0:
        raise ValueError(f"min_perigee_altitude_km must be a finite number >= 0, got {min_alt}")
    frame_code(frame)
    element_code(elements)
    if thrust_N is None:
        if frame != "tnh":
            raise ValueError("thrust_N=None uses the nominal TNH thrust; pass frame='tnh'")
        thrust_N = np.tile(np.asarray(scenario.nominal_thrust_N), (scenario.n_stages, 1))
    thrust = check_thrust(thrust_N, scenario)
    if elements == "kepler":
        check_kepler_regular(scenario)
    stage_map = StageMap.from_scenario(scenario, elements, frame)
    ref = stage_map.reference
    states = stage_map.rollout(initial_state(scenario, elements), thrust / ref.force_N)
    row, reason = first_unphysical(states, elements, (R_EARTH_KM + min_alt) / ref.length_km)
    if row == 0:
        raise ValueError(f"the initial state is not physical ({reason}): its pericentre altitude "
                         f"{scenario.initial.perigee_altitude_km:.3f} km must be >= "
                         f"min_perigee_altitude_km = {min_alt} km")
    n = row - 1  # stages flown on physical orbits
    states, thrust = states[:n + 1], thrust[:n]
    return Trajectory(
        t_s=np.arange(n + 1) * scenario.stage_duration_s,
        kepler=states_to_kepler(states, elements, ref),
        mass_kg=states[:, 6] * ref.mass_kg,
        thrust_N=thrust,
        cost_N2s=control_cost_N2s(thrust, scenario.stage_duration_s),
        states=states,
        elements=elements,
        frame=frame,
        end_reason=reason,
        end_stage=n,
    )
