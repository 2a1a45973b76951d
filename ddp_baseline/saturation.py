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
    grad = violation_gradient(prob, states, controls)
    radial_dir = controls / np.linalg.norm(controls, axis=1)[:, None]
    radial = np.sum(grad * radial_dir, axis=1)  # > 0: a smaller thrust reduces the violation
    tangential = np.linalg.norm(grad - radial[:, None] * radial_dir, axis=1)
    scale = float(np.max(np.linalg.norm(grad, axis=1)))
    if not scale > 0.0:
        return math.inf
    return float(max(np.max(tangential), np.max(radial, initial=0.0), 0.0) / scale)
