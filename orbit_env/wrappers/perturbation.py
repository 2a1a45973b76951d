"""Execution errors and initial-state dispersion for ``orbit_env/OrbitRaising-v0``
(:class:`PerturbationWrapper`, its parameters :class:`Perturbation` and their presets).

Under a residual policy (``training.rl.residual``) the stack is
``ResidualDDPWrapper(PerturbationWrapper(env), references)``: the outer wrapper chooses the
scenario and passes it down as ``options["scenario"]``; this one disperses its initial orbit
and corrupts the executed thrust.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np

from ..elements import KeplerianElements
from ..envs.episode import clip_norm
from ..scenario import Scenario

#: Second word of the wrapper's seed sequence ``default_rng([seed, word])``: its stream is
#: independent of the environment's ``np_random`` (seeded with ``seed`` alone).
PERTURBATION_SEED_WORD = 0x5EED_0001

#: Upper bound of the perturbation sigmas, per field: beyond these the model stops making
#: physical sense (relative errors of 100 %, pointing errors of a right angle, ...).
_SIGMA_LIMITS = {
    "thrust_magnitude_sigma": 1.0,
    "thrust_noise_sigma": 1.0,
    "pointing_sigma_deg": 90.0,
    "initial_a_sigma_km": 1000.0,
    "initial_e_sigma": 0.1,
    "initial_angle_sigma_deg": 180.0,
}


@dataclass(frozen=True)
class Perturbation:
    """Execution errors and initial-state dispersion of an orbit-raising episode.

    All sigmas are 1-sigma of zero-mean normal distributions; 0 switches a term off.

    Attributes:
        thrust_magnitude_sigma: Relative thrust-magnitude bias [-], drawn once per
            episode, in ``[0, 1]``.
        thrust_noise_sigma: Relative thrust-magnitude noise [-], drawn per stage, in ``[0, 1]``.
        pointing_sigma_deg: Pointing error [deg] per stage: the thrust is rotated by an
            angle ``~ N(0, sigma)`` about a random axis perpendicular to it; in ``[0, 90]``.
        missed_thrust_windows: Number of missed-thrust windows per episode, integer >= 0.
        missed_thrust_stages: Length of each window [stages], integer >= 0 (0 with
            windows > 0 is refused; windows may overlap).
        initial_a_sigma_km: Initial semi-major-axis dispersion [km], in ``[0, 1000]``.
        initial_e_sigma: Initial eccentricity dispersion [-], in ``[0, 0.1]``.
        initial_angle_sigma_deg: Dispersion [deg] of each initial angle (inclination,
            RAAN, argument of pericentre, true anomaly), in ``[0, 180]``.
    """

    thrust_magnitude_sigma: float = 0.0
    thrust_noise_sigma: float = 0.0
    pointing_sigma_deg: float = 0.0
    missed_thrust_windows: int = 0
    missed_thrust_stages: int = 0
    initial_a_sigma_km: float = 0.0
    initial_e_sigma: float = 0.0
    initial_angle_sigma_deg: float = 0.0

    #: Preset names of :meth:`preset`.
    PRESETS = ("none", "missed-thrust", "thrust-errors", "dispersion", "all")

    def __post_init__(self) -> None:
        for name, hi in _SIGMA_LIMITS.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise ValueError(f"{name} must be a number in [0, {hi}], got {value!r}")
            value = float(value)
            if not (math.isfinite(value) and 0.0 <= value <= hi):
                raise ValueError(f"{name} must be in [0, {hi}], got {value!r}")
            object.__setattr__(self, name, value)
        for name in ("missed_thrust_windows", "missed_thrust_stages"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.missed_thrust_windows > 0 and self.missed_thrust_stages == 0:
            raise ValueError(
                f"missed_thrust_stages must be >= 1 when missed_thrust_windows > 0, "
                f"got {self.missed_thrust_stages}"
            )

    @classmethod
    def preset(cls, name: str) -> Perturbation:
        """A named perturbation level (values chosen on the paper case, 600 stages of 144 s).

        Measured with the DDP solution of ``Scenario.paper()`` over seeds 0-9 (successes of
        ``training.experts.ddp_policy.DDPPolicy`` open loop / closed loop with the DDP's fixed-
        multiplier gains ``"closed_loop_beta"`` / neighbouring-optimal ``"closed_loop"``):

        * ``"none"``: no perturbation (10 / 10 / 10).
        * ``"missed-thrust"``: 2 windows of 10 stages (24 min each) without thrust
          (0 / 0 / 9; the closed loop pays +2.2 % cost on average). A window may fall on the
          last stages, which no controller can recover.
        * ``"thrust-errors"``: 0.5 % magnitude bias, 1 % per-stage noise, 0.5 deg pointing
          (4 / 7 / 10).
        * ``"dispersion"``: initial ``a`` 2 km, ``e`` 2e-4, angles 0.01 deg (8 / 10 / 10).
        * ``"all"``: the three above together (0 / 0 / 9).
        """
        thrust = {"thrust_magnitude_sigma": 0.005, "thrust_noise_sigma": 0.01, "pointing_sigma_deg": 0.5}
        missed = {"missed_thrust_windows": 2, "missed_thrust_stages": 10}
        dispersion = {"initial_a_sigma_km": 2.0, "initial_e_sigma": 2e-4, "initial_angle_sigma_deg": 0.01}
        table = {
            "none": {},
            "missed-thrust": missed,
            "thrust-errors": thrust,
            "dispersion": dispersion,
            "all": {**thrust, **missed, **dispersion},
        }
        if name not in table:
            raise ValueError(f"preset name must be one of {cls.PRESETS}, got {name!r}")
        return cls(**table[name])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (inverse: :meth:`from_dict`)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Perturbation:
        """Builds a perturbation from :meth:`to_dict` output (unknown keys are refused)."""
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown Perturbation field(s) {sorted(unknown)}; valid: {[f.name for f in fields(cls)]}")
        return cls(**data)

    @property
    def disperses_initial_state(self) -> bool:
        return self.initial_a_sigma_km > 0 or self.initial_e_sigma > 0 or self.initial_angle_sigma_deg > 0

    def draw_initial(self, initial: KeplerianElements, rng: np.random.Generator) -> KeplerianElements:
        """A dispersed copy of ``initial`` (always 6 normal draws, so streams stay aligned).

        The eccentricity is reflected at 0 (``|e + de|``) and kept below 0.95, the
        inclination reflected into ``[0, 180]`` deg.
        """
        z = rng.standard_normal(6)
        a_km = initial.a_km + self.initial_a_sigma_km * z[0]
        e = min(abs(initial.e + self.initial_e_sigma * z[1]), 0.95)
        i_deg = initial.i_deg + self.initial_angle_sigma_deg * z[2]
        i_deg = 180.0 - abs(180.0 - abs(i_deg))  # reflect into [0, 180]
        s = self.initial_angle_sigma_deg
        return KeplerianElements(
            a_km=a_km, e=e, i_deg=i_deg, raan_deg=initial.raan_deg + s * z[3],
            argp_deg=initial.argp_deg + s * z[4], nu_deg=initial.nu_deg + s * z[5],
        )

    def draw_stages(self, n_stages: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Per-stage execution errors of one episode (fixed draw count per episode).

        Returns:
            ``gain`` ``(n,)`` thrust-magnitude factor ``1 + bias + noise_k`` (floored at 0),
            ``angle_rad`` ``(n,)`` pointing error, ``axis`` ``(n, 3)`` a random direction
            (made perpendicular to the thrust when it is applied) and ``missed`` ``(n,)`` bool.
        """
        bias = self.thrust_magnitude_sigma * rng.standard_normal()
        gain = np.maximum(1.0 + bias + self.thrust_noise_sigma * rng.standard_normal(n_stages), 0.0)
        angle = np.deg2rad(self.pointing_sigma_deg) * rng.standard_normal(n_stages)
        axis = rng.standard_normal((n_stages, 3))
        missed = np.zeros(n_stages + 1, dtype=np.int64)
        if self.missed_thrust_windows > 0:
            length = min(self.missed_thrust_stages, n_stages)
            starts = rng.integers(0, n_stages - length + 1, size=self.missed_thrust_windows)
            # Difference array: +1 at each start, -1 after each end; cumsum > 0 inside a window.
            np.add.at(missed, starts, 1)
            np.add.at(missed, starts + length, -1)
        return {"gain": gain, "angle_rad": angle, "axis": axis, "missed": np.cumsum(missed)[:n_stages] > 0}


def rotate_perpendicular(u: np.ndarray, axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """``u`` ``(3,)`` rotated by ``angle_rad`` about ``axis`` made perpendicular to ``u``.

    With ``n`` the unit component of ``axis`` perpendicular to ``u``, Rodrigues' formula
    reduces to ``cos(t) u + sin(t) n x u`` (``n . u = 0``): the norm is kept and the angle
    between ``u`` and the result is ``|t|``.
    """
    norm_u = float(np.linalg.norm(u))
    if norm_u == 0.0 or angle_rad == 0.0:
        return u
    d = u / norm_u
    n = axis - np.dot(axis, d) * d
    norm_n = float(np.linalg.norm(n))
    if norm_n < 1e-12:  # axis (almost) parallel to u: any perpendicular axis does
        n = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        norm_n = float(np.linalg.norm(n))
    n /= norm_n
    return math.cos(angle_rad) * u + math.sin(angle_rad) * np.cross(n, u)


def nominal_source(env: gym.Env) -> tuple[Any, Scenario]:
    """The sampler and the fixed scenario of the environment under a wrapper stack."""
    base = env.unwrapped
    return getattr(base, "sampler", None), getattr(base, "scenario", None)


class PerturbationWrapper(gym.Wrapper):
    """Corrupts the executed thrust and disperses the initial orbit of an orbit-raising env.

    Perturbation model (per episode, all drawn at ``reset`` from the wrapper's own
    generator, see :class:`Perturbation` for the parameters):

    * The commanded action ``a`` (thrust / ``u_max_N``, TNH) is first projected onto the
      unit ball, as the environment would. At stage ``k`` the executed action is
      ``g_k R_k a``: ``g_k = max(0, 1 + b + n_k)`` with the episode bias
      ``b ~ N(0, thrust_magnitude_sigma)`` and the noise ``n_k ~ N(0, thrust_noise_sigma)``;
      ``R_k`` a rotation by ``t_k ~ N(0, pointing_sigma_deg)`` about a random axis
      perpendicular to ``a``. The environment then projects it onto ``|u| <= u_max_N``
      again, so a positive magnitude error is lost at full thrust (the engine's bound).
    * Missed thrust: ``missed_thrust_windows`` windows of ``missed_thrust_stages`` stages,
      starts uniform over ``[0, n_stages - missed_thrust_stages]``, executed thrust zero
      inside (``info["missed_thrust"]`` is true there).
    * Initial dispersion: the initial Keplerian elements get ``N(0, sigma)`` offsets
      (:meth:`Perturbation.draw_initial`); the target is unchanged. The inner environment is
      reset with ``options={"scenario": nominal.replace(initial=dispersed)}`` where the
      nominal scenario is ``options["scenario"]`` if given, else a draw from the inner
      environment's sampler (with the wrapper's generator), else the inner environment's
      scenario at wrapper construction.

    The executed (perturbed) action is what the inner environment sees, so its reward,
    cost and ``info["thrust_N"]`` are those of the executed thrust.

    ## Seeding

    ``reset(seed=s)`` reseeds the wrapper's generator with ``default_rng([s,
    PERTURBATION_SEED_WORD])`` and passes ``seed=s`` on; ``reset()`` continues the stream
    (first created from the inner environment's ``np_random``). An evaluation seeded once
    is therefore reproducible.

    ## Info

    At reset, ``info["nominal_scenario"]`` (the undispersed scenario; ``info["scenario"]``
    of the inner environment is the dispersed one); each step, ``info["missed_thrust"]``
    (bool) and ``info["executed_action"]`` ``(3,)``.

    Args:
        env: An ``orbit_env/OrbitRaising-v0`` environment (possibly wrapped).
        perturbation: The perturbation model (default: none).
    """

    def __init__(self, env: gym.Env, perturbation: Perturbation | None = None) -> None:
        super().__init__(env)
        if perturbation is None:
            perturbation = Perturbation()
        if not isinstance(perturbation, Perturbation):
            raise ValueError(f"perturbation must be a orbit_env.wrappers.Perturbation, got {type(perturbation)!r}")
        self.perturbation = perturbation
        self._sampler, self._base_scenario = nominal_source(env)
        if self._base_scenario is None:
            raise ValueError("env must be an orbit-raising environment (env.unwrapped.scenario is missing)")
        self._rng: np.random.Generator | None = None
        self._draws: dict[str, np.ndarray] | None = None
        self._stage = 0
        self.nominal_scenario: Scenario = self._base_scenario

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng([seed, PERTURBATION_SEED_WORD])
        elif self._rng is None:
            self._rng = np.random.default_rng(self.env.unwrapped.np_random.integers(2**63))
        options = dict(options or {})
        if "scenario" in options:
            nominal = options["scenario"]
        elif self._sampler is not None:
            nominal = self._sampler.sample(self._rng)
        else:
            nominal = self._base_scenario
        if not isinstance(nominal, Scenario):
            raise ValueError(f"options['scenario'] must be an orbit_env.Scenario, got {type(nominal)!r}")
        p = self.perturbation
        initial = p.draw_initial(nominal.initial, self._rng)
        scenario = nominal.replace(initial=initial) if p.disperses_initial_state else nominal
        self._draws = p.draw_stages(nominal.n_stages, self._rng)
        self._stage = 0
        self.nominal_scenario = nominal
        options["scenario"] = scenario
        obs, info = self.env.reset(seed=seed, options=options)
        info["nominal_scenario"] = nominal
        return obs, info

    def perturbed_action(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """The executed action ``(3,)`` (float64) at the current stage and whether it is missed."""
        a = clip_norm(np.asarray(action, dtype=np.float64).reshape(3))
        d = self._draws
        k = min(self._stage, len(d["gain"]) - 1)
        if d["missed"][k]:
            return np.zeros(3), True
        a = rotate_perpendicular(a, d["axis"][k], float(d["angle_rad"][k]))
        return d["gain"][k] * a, False

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._draws is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be a finite array of shape (3,), got {a!r}")
        executed, missed = self.perturbed_action(a)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        self._stage += 1
        info["missed_thrust"] = missed
        info["executed_action"] = executed
        return obs, reward, terminated, truncated, info
