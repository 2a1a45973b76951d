"""The terminal violation on the thrust-saturated set, for the saturation certificate.

When every stage's thrust is on its bound ``|u_k| = B``, the cost ``w sum |u_k|^2`` is
constant, so what is left to decide is whether the target is reachable at all: whether the
violation ``|psi|^2 / 2`` can still be reduced by a feasible move. Everything here is
adimensional (a :class:`~ddp_baseline.model.Problem`'s units) and independent of the DDP
solver; the derivatives are the exact stage-map Jacobians of :mod:`ddp_baseline.model`.

* :func:`constraint_control_jacobian`: ``dpsi / du_k`` of every stage, by one adjoint pass
  with one right-hand side per constraint.
* :func:`violation_gradient`: ``d(|psi|^2 / 2) / du_k``.
* :func:`violation_stationarity`: how far a saturated control is from a first-order
  stationary (KKT) point of the violation over the thrust balls (0 there).
"""

from __future__ import annotations

import math

import numpy as np

from .model import NX, Problem, stage_derivatives
from .orbit_model import OrbitModel

#: A control within this fraction of the bound counts as on it (:func:`saturated`).
SATURATION_TOL = 1e-3
#: A saturated control whose :func:`violation_stationarity` is at most this is certified.
STATIONARITY_TOL = 1e-2


def saturated(controls: np.ndarray, u_max: float) -> bool:
    """Whether every stage's control ``(N, 3)`` is on the bound ``u_max`` (same units), to
    :data:`SATURATION_TOL`."""
    return bool(np.all(np.linalg.norm(controls, axis=1) >= u_max * (1.0 - SATURATION_TOL)))


def constraint_control_jacobian(prob: Problem, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """``dpsi / du_k`` ``(N, 3, nc)`` of the terminal constraints of ``prob`` at the
    trajectory ``(states (N+1, 7), controls (N, 3))``: ``Lambda_N = dpsi/dx'``, ``dpsi/du_k
    = f_u,k' Lambda_{k+1}``, ``Lambda_k = f_x,k' Lambda_{k+1}``."""
    fz = stage_derivatives(prob.stage_map, states, controls, second_order=False).fz
    lam = prob.constraint_jacobian().T  # (7, nc)
    out = np.empty((len(controls), 3, lam.shape[1]))
    for k in range(len(controls) - 1, -1, -1):
        out[k] = fz[k, :, NX:].T @ lam
        lam = fz[k, :, :NX].T @ lam
    return out


def violation_gradient(prob: Problem, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """``d(|psi|^2 / 2) / du_k`` ``(N, 3)`` at the trajectory ``(states, controls)``."""
    return constraint_control_jacobian(prob, states, controls) @ prob.constraint(states[-1])


def violation_stationarity(prob: Problem, states: np.ndarray, controls: np.ndarray) -> float:
    """How far a control with every stage on the bound is from a first-order stationary
    point (KKT) of ``min |psi|^2`` over the thrust balls: the largest component of the
    violation gradient that some feasible move at some stage could use (its part
    tangential to the sphere, or an inward-pointing radial part, which a smaller thrust
    would follow), over the largest gradient. 0 at a KKT point (each stage's gradient points
    straight inward, its descent outward, out of the ball: a violation that no feasible
    first-order move reduces), at most 1; ``inf`` for a zero gradient."""
    return _stationarity(violation_gradient(prob, states, controls), controls)


def _stationarity(grad: np.ndarray, controls: np.ndarray) -> float:
    """:func:`violation_stationarity` from the violation gradient ``grad (N, 3)``."""
    radial_dir = controls / np.linalg.norm(controls, axis=1)[:, None]
    radial = np.sum(grad * radial_dir, axis=1)  # > 0: a smaller thrust reduces the violation
    tangential = np.linalg.norm(grad - radial[:, None] * radial_dir, axis=1)
    scale = float(np.max(np.linalg.norm(grad, axis=1)))
    if not scale > 0.0:
        return math.inf
    return float(max(np.max(tangential), np.max(radial, initial=0.0), 0.0) / scale)


#: Iterations of :func:`restore_on_sphere`.
RESTORATION_ITERATIONS = 100
#: The curvature of stage ``k`` in :func:`restore_on_sphere` is at least this fraction of
#: ``|g_k| / u_max``: a stage whose descent is tangential (no outward part, so no sphere
#: curvature in the model) would otherwise take an unbounded step (measured on four suite
#: cases: 15-83 iterations to a stationary point, against 25-115 without it).
TANGENTIAL_CURVATURE = 0.3


def restore_on_sphere(prob: Problem, controls: np.ndarray, max_iterations: int = RESTORATION_ITERATIONS,
                      tol_violation: float = 0.0,
                      tol_stationarity: float = STATIONARITY_TOL) -> tuple[np.ndarray, np.ndarray, float]:
    """Minimises the violation ``|psi|^2 / 2`` with every stage on the bound sphere
    ``|u_k| = u_max`` of ``prob``, from ``controls (N, 3)`` (moved radially onto the sphere).

    A target out of the bound's reach leaves a violation whose minimum over the thrust balls
    has every stage on the sphere (its gradient is non-zero at every stage, and the descent
    leaves the ball), which is what :func:`violation_stationarity` then certifies. Each
    iteration is a Newton step on the spheres with the Gauss-Newton model of the violation:
    on stage ``k``'s tangent plane the Hessian is ``P_k J_k J_k' P_k`` plus the spheres'
    curvature ``max(r_k, c |g_k|) / u_max`` (``r_k`` the outward part of the descent ``-g_k =
    -J_k psi``, ``c`` = :data:`TANGENTIAL_CURVATURE`)
    and a Levenberg-Marquardt term ``d max_k |P_k J_k|^2``, solved for all stages at once
    through the ``nc x nc`` matrix of Woodbury's identity; the step is retracted onto the
    spheres, and the damping ``d`` raised until the violation decreases. The damping is
    relative to the Gauss-Newton curvature, not to the gradient, so that it does not vanish
    with the violation: towards a reachable target the curvature terms go to 0 with ``psi``,
    and a damping tied to them would leave the stages with the smallest gradients the
    largest steps (measured on a suite case that reaches its target: 32 iterations against
    161).

    Stops after ``max_iterations``, when no damping decreases the violation, when
    ``max |psi| <= tol_violation`` (the target is within reach on the spheres) or when the
    stationarity measure is at most ``tol_stationarity``. Returns ``(controls, states,
    stationarity)`` of the last iterate (``stationarity`` per :func:`violation_stationarity`).
    """
    u_max = prob.u_max
    if not math.isfinite(u_max):
        raise ValueError("restore_on_sphere needs a problem with a finite thrust bound u_max")
    norms = np.linalg.norm(controls, axis=1, keepdims=True)
    fallback = np.zeros_like(controls)
    fallback[:, 0] = u_max  # a stage without thrust: tangential
    u = np.where(norms > 0.0, controls * (u_max / np.maximum(norms, 1e-300)), fallback)
    model = OrbitModel(prob)
    xs = prob.rollout(u)
    psi = prob.constraint(xs[-1])
    f = 0.5 * float(psi @ psi)
    nc = len(psi)
    damping = 1e-4  # Levenberg-Marquardt term, relative to the Gauss-Newton curvature
    for it in range(max_iterations + 1):
        jac = constraint_control_jacobian(prob, xs, u)  # (N, 3, nc)
        grad = jac @ psi
        measure = _stationarity(grad, u)
        if (measure <= tol_stationarity or float(np.max(np.abs(psi))) <= tol_violation
                or it == max_iterations):
            break
        unit = u / u_max
        outward = -np.sum(grad * unit, axis=1)  # the descent's outward part
        jt = jac - unit[:, :, None] * np.einsum("ki,kic->kc", unit, jac)[:, None, :]
        gnorm = np.linalg.norm(grad, axis=1)
        scale = max(float(np.max(np.einsum("kic,kic->k", jt, jt))), 1e-300)
        better = False
        while damping < 1e6:
            curvature = np.maximum(outward, TANGENTIAL_CURVATURE * gnorm) / u_max + damping * scale
            s = np.eye(nc) + np.einsum("kic,kid->cd", jt, jt / curvature[:, None, None])
            du = -(jt @ np.linalg.solve(s, psi)) / curvature[:, None]
            trial = u + du
            trial *= u_max / np.linalg.norm(trial, axis=1, keepdims=True)
            xs_t = prob.rollout(trial)
            if model.unphysical(xs_t) is None:
                psi_t = prob.constraint(xs_t[-1])
                f_t = 0.5 * float(psi_t @ psi_t)
                if f_t < f:
                    u, xs, psi, f, better = trial, xs_t, psi_t, f_t, True
                    damping = max(damping / 4.0, 1e-9)
                    break
            damping *= 4.0
        if not better:
            break
    return u, xs, measure

