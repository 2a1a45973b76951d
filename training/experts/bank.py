"""The optimiser as a labeller: neighbouring-optimal labels for any state near a DDP solution.

An :class:`ExpertBank` stacks DDP solutions (references, or re-solves from visited states)
in physical units so that a batch of states, each with the solution it belongs to and its
stage, gets its optimal thrust in one vectorised call:

    u = u_ddp[k] + K[k] (x - x_ddp[k])        (neighbouring-optimal feedback, ``K`` from
                                              ``DDPResult.feedback_neighbouring``)

States are modified equinoctial elements in physical units, ``(p_km, f, g, h, k, L_rad,
m_kg)`` with ``L`` unwrapped; the difference in ``L`` is wrapped into ``(-pi, pi]``. A
label is *trusted* when the deviation lies inside a box (:data:`DEFAULT_TRUST`) where the
linear law was checked against re-solves; outside it the caller re-solves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from orbit_env.elements import KeplerianElements, mee_to_kepler_scalar
from orbit_env.scenario import Scenario
from orbit_env.sun import shift_epoch

#: Half-widths of the trust box of the linear labels, per MEE component (p [km], f, g,
#: h, k, L [rad], m [kg]).
DEFAULT_TRUST = np.array([15.0, 3e-3, 3e-3, 2e-3, 2e-3, math.radians(15.0), 1.0])


def adimensional_to_physical(states: np.ndarray, scenario: Scenario) -> np.ndarray:
    """MEE states ``(..., 7)`` in ``scenario``'s reference units -> physical (km, kg)."""
    ref = scenario.reference
    out = np.array(states, dtype=np.float64, copy=True)
    out[..., 0] *= ref.length_km
    out[..., 6] *= ref.mass_kg
    return out


def wrap_pi(x: np.ndarray) -> np.ndarray:
    """Angles reduced to ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - x, 2.0 * np.pi)


@dataclass
class ExpertBank:
    """DDP solutions stacked for vectorised neighbouring-optimal labels.

    Attributes:
        start_stage: ``(R,)`` stage of the episode at which solution ``r`` starts (0 for a
            reference, ``k`` for a re-solve from the state visited at stage ``k``).
        thrust_N: ``(R, N + 1, 3)`` optimal thrust [N], zero after the solution's end.
        states: ``(R, N + 1, 7)`` physical MEE states along the solution.
        gains: ``(R, N + 1, 3, 7)`` neighbouring-optimal gains [N per physical unit].
        u_max_N: ``(R,)`` thrust bounds.
        n_stages: ``(R,)`` stages of each solution.
    """

    start_stage: np.ndarray
    thrust_N: np.ndarray
    states: np.ndarray
    gains: np.ndarray
    u_max_N: np.ndarray
    n_stages: np.ndarray

    @classmethod
    def from_results(cls, results: Sequence, start_stages: Sequence[int] | None = None,
                     horizon: int | None = None) -> "ExpertBank":
        """Stacks ``DDPResult`` s (MEE, with neighbouring gains) padded to ``horizon`` stages."""
        results = list(results)
        if not results:
            raise ValueError("results must hold at least one DDPResult")
        starts = np.zeros(len(results), dtype=np.int64) if start_stages is None else np.asarray(start_stages)
        n_max = max(r.scenario.n_stages for r in results) if horizon is None else int(horizon)
        R = len(results)
        thrust = np.zeros((R, n_max + 1, 3))
        states = np.zeros((R, n_max + 1, 7))
        gains = np.zeros((R, n_max + 1, 3, 7))
        for j, res in enumerate(results):
            if res.elements != "mee" or res.feedback_neighbouring is None or res.half_turned:
                raise ValueError("expert results must be MEE solutions in their scenario's own frame "
                                 "(half_turned False: solve retrograde transfers with half_turn=False) "
                                 "with neighbouring-optimal gains")
            n = res.scenario.n_stages
            ref = res.scenario.reference
            thrust[j, :n] = res.thrust_N
            states[j, :n + 1] = adimensional_to_physical(res.states, res.scenario)
            states[j, n + 1:] = states[j, n]
            k = np.asarray(res.feedback_neighbouring) * ref.force_N
            k[:, :, 0] /= ref.length_km
            k[:, :, 6] /= ref.mass_kg
            gains[j, :n] = k
        return cls(starts.astype(np.int64), thrust, states, gains,
                   np.array([r.scenario.u_max_N for r in results], dtype=np.float64),
                   np.array([r.scenario.n_stages for r in results], dtype=np.int64))

    def __len__(self) -> int:
        return len(self.start_stage)

    def subset(self, which: np.ndarray) -> "ExpertBank":
        """The solutions ``which`` (in that order) as a bank of their own."""
        return ExpertBank(self.start_stage[which], self.thrust_N[which], self.states[which],
                          self.gains[which], self.u_max_N[which], self.n_stages[which])

    def deviation(self, which: np.ndarray, stage: np.ndarray, states: np.ndarray) -> np.ndarray:
        """``x - x_ddp`` ``(n, 7)`` for episode stages ``stage`` of solutions ``which``."""
        local = np.clip(stage - self.start_stage[which], 0, self.thrust_N.shape[1] - 1)
        dx = states - self.states[which, local]
        dx[:, 5] = wrap_pi(dx[:, 5])
        return dx

    def labels(self, which: np.ndarray, stage: np.ndarray, states: np.ndarray,
               trust: np.ndarray = DEFAULT_TRUST) -> tuple[np.ndarray, np.ndarray]:
        """Optimal actions ``(n, 3)`` (thrust / u_max, norm clipped to 1) and a trusted mask ``(n,)``.

        Args:
            which: ``(n,)`` solution index of each state.
            stage: ``(n,)`` episode stage of each state (``start_stage <= stage``).
            states: ``(n, 7)`` physical MEE states.
            trust: Half-widths of the trust box (:data:`DEFAULT_TRUST`).
        """
        which = np.asarray(which, dtype=np.int64)
        stage = np.asarray(stage, dtype=np.int64)
        local = stage - self.start_stage[which]
        if np.any(local < 0):
            raise ValueError("a state precedes the start of its solution")
        local = np.minimum(local, self.thrust_N.shape[1] - 1)
        dx = self.deviation(which, stage, states)
        u = self.thrust_N[which, local] + np.einsum("nij,nj->ni", self.gains[which, local], dx)
        a = u / self.u_max_N[which, None]
        norm = np.linalg.norm(a, axis=1, keepdims=True)
        a = np.where(norm > 1.0, a / np.maximum(norm, 1e-300), a)
        trusted = np.all(np.abs(dx) <= trust, axis=1) & (local < self.n_stages[which])
        return a, trusted


def scenario_from_state(scenario: Scenario, stage: int, state: np.ndarray) -> Scenario:
    """The rest of ``scenario``'s transfer from physical MEE ``state`` at ``stage``.

    Same spacecraft, target and final time; ``n_stages - stage`` stages of the same length,
    starting ``stage`` stages after the scenario's epoch (the Sun of a shadow moves on).
    Raises ``ValueError`` (from :class:`Scenario`) if the state is not a valid orbit.
    """
    p, f, g, h, k, L, m = (float(v) for v in state)
    a, e, i, raan, argp, nu = mee_to_kepler_scalar(p, f, g, h, k, L)
    initial = KeplerianElements(
        a_km=a, e=e, i_deg=math.degrees(i), raan_deg=math.degrees(raan) % 360.0,
        argp_deg=math.degrees(argp) % 360.0, nu_deg=math.degrees(nu) % 360.0)
    remaining = scenario.n_stages - int(stage)
    if remaining < 1:
        raise ValueError(f"stage must be < n_stages = {scenario.n_stages}, got {stage}")
    epoch = None if scenario.epoch_utc is None else shift_epoch(scenario.epoch_utc, stage * scenario.stage_duration_s)
    return scenario.replace(initial=initial, m0_kg=m, n_stages=remaining,
                            tof_s=scenario.stage_duration_s * remaining, epoch_utc=epoch)
