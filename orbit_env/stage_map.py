"""The stage map: one constant-thrust stage integrated by fixed-step RK4.

``x_{k+1} = F(x_k, u_k)`` integrates the adimensional dynamics of
:mod:`orbit_env.dynamics` over one stage of duration ``dt`` with ``n_substeps`` classical
fourth-order Runge-Kutta steps, the thrust held constant in its local frame. This map *is*
the discrete problem: the environment steps with it and the DDP optimiser differentiates it,
so a control sequence replayed in either gives the same trajectory to round-off.

The kernels are compiled with numba. :func:`stage_map_batch` advances many spacecraft (each
with its own stage length, J2 coefficient and mass-flow coefficient) in one call, in parallel
over the batch; :func:`rollout_kernel` integrates a whole control sequence for one
spacecraft without returning to Python between stages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numba
from numba import njit, prange

from .dynamics import CONTROL_SIZE, STATE_SIZE, element_code, frame_code, rhs
from .scenario import ReferenceQuantities, Scenario

#: Batches at least this large are advanced by the multi-threaded kernel.
PARALLEL_BATCH_THRESHOLD = 64


def parallel_chunks(n: int) -> int:
    """Work chunks for a batch of ``n``: a few per thread, each with its own scratch space."""
    return max(1, min(n, 4 * numba.get_num_threads()))


@njit(cache=True, error_model="numpy")
def rk4_stage_work(x, u, dt, n_sub, elements, frame, j2c, cmass, out, work):
    """Integrates one stage from ``x`` (7,) with control ``u`` (3,) into ``out`` (7,).

    ``work`` is a scratch array ``(5, 7)``: the hot loops pass one per thread so no memory
    is allocated per stage (allocation serialises numba's threads).
    """
    h = dt / n_sub
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    y = work[4]
    for j in range(STATE_SIZE):
        out[j] = x[j]
    for _ in range(n_sub):
        rhs(out, u, elements, frame, j2c, cmass, k1)
        for j in range(STATE_SIZE):
            y[j] = out[j] + 0.5 * h * k1[j]
        rhs(y, u, elements, frame, j2c, cmass, k2)
        for j in range(STATE_SIZE):
            y[j] = out[j] + 0.5 * h * k2[j]
        rhs(y, u, elements, frame, j2c, cmass, k3)
        for j in range(STATE_SIZE):
            y[j] = out[j] + h * k3[j]
        rhs(y, u, elements, frame, j2c, cmass, k4)
        for j in range(STATE_SIZE):
            out[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True, error_model="numpy")
def rk4_stage(x, u, dt, n_sub, elements, frame, j2c, cmass, out):
    """:func:`rk4_stage_work` with its own scratch space (convenient, not for hot loops)."""
    rk4_stage_work(x, u, dt, n_sub, elements, frame, j2c, cmass, out, np.empty((5, STATE_SIZE)))


@njit(cache=True, error_model="numpy")
def _stage_map_serial(x, u, dt, j2c, cmass, n_sub, elements, frame, out):
    work = np.empty((5, STATE_SIZE))
    for b in range(x.shape[0]):
        rk4_stage_work(x[b], u[b], dt[b], n_sub, elements, frame, j2c[b], cmass[b], out[b], work)


@njit(cache=True, error_model="numpy", parallel=True)
def _stage_map_parallel(x, u, dt, j2c, cmass, n_sub, elements, frame, out, n_chunks):
    n = x.shape[0]
    for c in prange(n_chunks):
        work = np.empty((5, STATE_SIZE))
        for b in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            rk4_stage_work(x[b], u[b], dt[b], n_sub, elements, frame, j2c[b], cmass[b], out[b], work)


def stage_map_batch(x, u, dt, j2c, cmass, n_sub, elements, frame, out=None):
    """Advances a batch of spacecraft by one stage.

    Args:
        x: States ``(B, 7)`` (adimensional).
        u: Thrusts ``(B, 3)`` in units of ``u_ref``, in the frame given by ``frame`` (code).
        dt: Stage durations ``(B,)`` (adimensional).
        j2c: J2 coefficients ``(B,)`` (0 for no J2).
        cmass: Mass-flow coefficients ``(B,)``.
        n_sub: RK4 steps per stage.
        elements: Element-set code (:data:`orbit_env.dynamics.ELEMENTS_MEE` or ``_KEPLER``).
        frame: Thrust-frame code.
        out: Optional output array ``(B, 7)``.

    Returns:
        The states at the end of the stage, ``(B, 7)``.
    """
    if out is None:
        out = np.empty_like(x)
    if x.shape[0] >= PARALLEL_BATCH_THRESHOLD:
        _stage_map_parallel(x, u, dt, j2c, cmass, n_sub, elements, frame, out, parallel_chunks(x.shape[0]))
    else:
        _stage_map_serial(x, u, dt, j2c, cmass, n_sub, elements, frame, out)
    return out


@njit(cache=True, error_model="numpy")
def rollout_kernel(x0, controls, dt, n_sub, elements, frame, j2c, cmass):
    """States ``(N+1, 7)`` from ``x0`` under the stage controls ``(N, 3)``."""
    n = controls.shape[0]
    states = np.empty((n + 1, STATE_SIZE))
    work = np.empty((5, STATE_SIZE))
    states[0] = x0
    for k in range(n):
        rk4_stage_work(states[k], controls[k], dt, n_sub, elements, frame, j2c, cmass, states[k + 1], work)
    return states


@dataclass(frozen=True)
class StageMap:
    """The discrete dynamics of one scenario in one state representation.

    Build it with :meth:`from_scenario`; all quantities are adimensional.

    Attributes:
        elements: ``"mee"`` or ``"kepler"``.
        frame: Frame of the control, ``"tnh"`` or ``"rtn"``.
        dt: Stage duration in units of ``t_ref``.
        n_substeps: RK4 steps per stage.
        j2_coefficient: ``J2 (R_E / L_ref)^2`` or 0.
        mass_flow: ``c`` in ``dm/dt = -c |u|``.
        reference: The reference quantities used.
    """

    elements: str
    frame: str
    dt: float
    n_substeps: int
    j2_coefficient: float
    mass_flow: float
    reference: ReferenceQuantities

    @classmethod
    def from_scenario(cls, scenario: Scenario, elements: str = "mee", frame: str = "tnh") -> "StageMap":
        element_code(elements)
        frame_code(frame)
        ref = scenario.reference
        return cls(
            elements=elements,
            frame=frame,
            dt=scenario.stage_duration_s / ref.time_s,
            n_substeps=scenario.n_substeps,
            j2_coefficient=ref.j2_coefficient,
            mass_flow=ref.mass_flow,
            reference=ref,
        )

    @property
    def _codes(self) -> tuple[int, int]:
        return element_code(self.elements), frame_code(self.frame)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One stage: ``x (7,)`` or ``(B, 7)``, ``u (3,)`` or ``(B, 3)`` -> next state(s)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        single = x.ndim == 1
        xb = np.ascontiguousarray(np.atleast_2d(x))
        ub = np.ascontiguousarray(np.broadcast_to(np.atleast_2d(u), (xb.shape[0], CONTROL_SIZE)))
        b = xb.shape[0]
        el, fr = self._codes
        out = stage_map_batch(
            xb, ub, np.full(b, self.dt), np.full(b, self.j2_coefficient), np.full(b, self.mass_flow),
            self.n_substeps, el, fr,
        )
        return out[0] if single else out

    def rollout(self, x0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """States ``(N+1, 7)`` from ``x0 (7,)`` under adimensional controls ``(N, 3)``."""
        el, fr = self._codes
        return rollout_kernel(
            np.ascontiguousarray(x0, dtype=float), np.ascontiguousarray(controls, dtype=float),
            self.dt, self.n_substeps, el, fr, self.j2_coefficient, self.mass_flow,
        )
