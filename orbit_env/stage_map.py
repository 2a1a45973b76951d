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

from .dynamics import CONTROL_SIZE, STATE_SIZE, element_code, frame_code
from .scenario import ReferenceQuantities, Scenario
from .shadow import LIGHT_SIZE, rhs_in_light, stage_light

#: Batches at least this large are advanced by the multi-threaded kernel.
PARALLEL_BATCH_THRESHOLD = 64
#: Rows of the RK4 scratch array (:func:`rk4_stage_work`).
WORK_ROWS = 6
#: The light row of a stage without a shadow.
NO_LIGHT = np.zeros(LIGHT_SIZE)


def parallel_chunks(n: int) -> int:
    """Work chunks for a batch of ``n``: a few per thread, each with its own scratch space."""
    return max(1, min(n, 4 * numba.get_num_threads()))


@njit(cache=True, error_model="numpy")
def rk4_stage_work(x, u, dt, n_sub, elements, frame, j2c, cmass, light, out, work):
    """Integrates one stage from ``x`` (7,) with control ``u`` (3,) into ``out`` (7,).

    ``light`` is the stage's light row (:data:`orbit_env.shadow.LIGHT_SIZE`; all zeros: no
    shadow). ``work`` is a scratch array ``(WORK_ROWS, 7)``: the hot loops pass one per thread
    so no memory is allocated per stage (allocation serialises numba's threads); its last row's
    entries 3-5 hold the thrust scaled by the sunlit fraction.
    """
    h = dt / n_sub
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    y = work[4]
    uw = work[5, 3:6]
    for j in range(STATE_SIZE):
        out[j] = x[j]
    for _ in range(n_sub):
        rhs_in_light(out, u, elements, frame, j2c, cmass, light, uw, k1)
        for j in range(STATE_SIZE):
            y[j] = out[j] + 0.5 * h * k1[j]
        rhs_in_light(y, u, elements, frame, j2c, cmass, light, uw, k2)
        for j in range(STATE_SIZE):
            y[j] = out[j] + 0.5 * h * k2[j]
        rhs_in_light(y, u, elements, frame, j2c, cmass, light, uw, k3)
        for j in range(STATE_SIZE):
            y[j] = out[j] + h * k3[j]
        rhs_in_light(y, u, elements, frame, j2c, cmass, light, uw, k4)
        for j in range(STATE_SIZE):
            out[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True, error_model="numpy")
def rk4_stage(x, u, dt, n_sub, elements, frame, j2c, cmass, light, out):
    """:func:`rk4_stage_work` with its own scratch space (convenient, not for hot loops)."""
    rk4_stage_work(x, u, dt, n_sub, elements, frame, j2c, cmass, light, out, np.empty((WORK_ROWS, STATE_SIZE)))


@njit(cache=True, error_model="numpy")
def _stage_map_serial(x, u, dt, j2c, cmass, n_sub, elements, frame, light, out):
    work = np.empty((WORK_ROWS, STATE_SIZE))
    for b in range(x.shape[0]):
        rk4_stage_work(x[b], u[b], dt[b], n_sub, elements, frame, j2c[b], cmass[b], light[b], out[b], work)


@njit(cache=True, error_model="numpy", parallel=True)
def _stage_map_parallel(x, u, dt, j2c, cmass, n_sub, elements, frame, light, out, n_chunks):
    n = x.shape[0]
    for c in prange(n_chunks):
        work = np.empty((WORK_ROWS, STATE_SIZE))
        for b in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            rk4_stage_work(x[b], u[b], dt[b], n_sub, elements, frame, j2c[b], cmass[b], light[b], out[b], work)


def stage_map_batch(x, u, dt, j2c, cmass, n_sub, elements, frame, out=None, light=None):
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
        light: The stage's light rows ``(B, LIGHT_SIZE)`` (:mod:`orbit_env.shadow`); ``None``:
            no shadow.

    Returns:
        The states at the end of the stage, ``(B, 7)``.
    """
    if out is None:
        out = np.empty_like(x)
    if light is None:
        light = np.zeros((x.shape[0], LIGHT_SIZE))
    if x.shape[0] >= PARALLEL_BATCH_THRESHOLD:
        _stage_map_parallel(x, u, dt, j2c, cmass, n_sub, elements, frame, light, out, parallel_chunks(x.shape[0]))
    else:
        _stage_map_serial(x, u, dt, j2c, cmass, n_sub, elements, frame, light, out)
    return out


@njit(cache=True, error_model="numpy")
def rollout_kernel(x0, controls, dt, n_sub, elements, frame, j2c, cmass, light):
    """States ``(N+1, 7)`` from ``x0`` under the stage controls ``(N, 3)`` and the stages' light
    rows ``light`` ``(N, LIGHT_SIZE)``."""
    n = controls.shape[0]
    states = np.empty((n + 1, STATE_SIZE))
    work = np.empty((WORK_ROWS, STATE_SIZE))
    for j in range(STATE_SIZE):  # element by element: no shape-mismatch error code compiled in
        states[0, j] = x0[j]
    for k in range(n):
        rk4_stage_work(states[k], controls[k], dt, n_sub, elements, frame, j2c, cmass, light[k], states[k + 1],
                       work)
    return states


@dataclass(frozen=True, eq=False)
class StageMap:
    """The discrete dynamics of one scenario in one state representation.

    Build it with :meth:`from_scenario`; all quantities are adimensional. With a shadow the
    map depends on the stage (the Sun moves): stage ``k`` uses ``light[k]``.

    Attributes:
        elements: ``"mee"`` or ``"kepler"``.
        frame: Frame of the control, ``"tnh"`` or ``"rtn"``.
        dt: Stage duration in units of ``t_ref``.
        n_substeps: RK4 steps per stage.
        j2_coefficient: ``J2 (R_E / L_ref)^2`` or 0.
        mass_flow: ``c`` in ``dm/dt = -c |u|``.
        reference: The reference quantities used.
        light: The stages' light rows ``(n_stages, LIGHT_SIZE)`` (:func:`orbit_env.shadow.
            stage_light`; zeros without a shadow).
    """

    elements: str
    frame: str
    dt: float
    n_substeps: int
    j2_coefficient: float
    mass_flow: float
    reference: ReferenceQuantities
    light: np.ndarray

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
            light=stage_light(scenario),
        )

    @property
    def _codes(self) -> tuple[int, int]:
        return element_code(self.elements), frame_code(self.frame)

    @property
    def has_shadow(self) -> bool:
        """Whether a shadow scales the thrust (the map then depends on the stage)."""
        return bool(self.light.shape[0] and self.light[0, 0] != 0.0)

    def step(self, x: np.ndarray, u: np.ndarray, stage: int = 0) -> np.ndarray:
        """Stage ``stage``: ``x (7,)`` or ``(B, 7)``, ``u (3,)`` or ``(B, 3)`` -> next state(s)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        single = x.ndim == 1
        xb = np.ascontiguousarray(np.atleast_2d(x))
        ub = np.ascontiguousarray(np.broadcast_to(np.atleast_2d(u), (xb.shape[0], CONTROL_SIZE)))
        b = xb.shape[0]
        el, fr = self._codes
        light = np.ascontiguousarray(np.broadcast_to(self.light[stage], (b, LIGHT_SIZE)))
        out = stage_map_batch(
            xb, ub, np.full(b, self.dt), np.full(b, self.j2_coefficient), np.full(b, self.mass_flow),
            self.n_substeps, el, fr, light=light,
        )
        return out[0] if single else out

    def rollout(self, x0: np.ndarray, controls: np.ndarray, first_stage: int = 0) -> np.ndarray:
        """States ``(N+1, 7)`` from ``x0 (7,)`` under adimensional controls ``(N, 3)``, the first
        being stage ``first_stage``'s."""
        el, fr = self._codes
        controls = np.ascontiguousarray(controls, dtype=float)
        light = np.ascontiguousarray(self.light[first_stage:first_stage + controls.shape[0]])
        if light.shape[0] < controls.shape[0]:
            raise ValueError(f"rollout: {controls.shape[0]} controls from stage {first_stage} run past the "
                             f"scenario's {self.light.shape[0]} stages")
        return rollout_kernel(
            np.ascontiguousarray(x0, dtype=float), controls,
            self.dt, self.n_substeps, el, fr, self.j2_coefficient, self.mass_flow, light,
        )
