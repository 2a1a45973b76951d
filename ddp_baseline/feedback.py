"""Feedback gains of a DDP solution: the neighbouring-optimal law (the DDP feedback with the
terminal multipliers re-solved at every stage)."""

from __future__ import annotations

import math

import numpy as np


def neighbouring_feedback(beta: np.ndarray, gamma: np.ndarray, vxb_stage: np.ndarray,
                          vbb_stage: np.ndarray, authority: float = 1e-2) -> np.ndarray:
    """Neighbouring-optimal feedback gains ``(N, nu, nx)`` from one backward sweep.

    The DDP law ``du_k = beta_k dx_k + gamma_k db`` keeps the multipliers ``b`` of the
    nominal solution. A spacecraft knocked off the nominal path (missed thrust, dispersion)
    also needs new multipliers to still meet the terminal constraints: at stage ``k`` the
    quadratic value ``V_k(dx, db)`` is stationary in ``db`` at ``db = -Vbb_k^-1 (Vb_k + Vxb_k'
    dx)`` (``Vb_k = psi = 0`` at a converged solution), which gives ``du_k = (beta_k -
    gamma_k Vbb_k^-1 Vxb_k') dx_k``, the classical neighbouring-extremal guidance law.

    ``-Vbb_k`` is (half the inverse control weight times) the controllability Gramian of the
    constraints over the stages left, so it shrinks to rank 0 at the end. Its directions with
    a singular value below ``authority`` times the smallest singular value of ``-Vbb_0`` (the
    whole transfer's weakest direction) are left out of the inverse: a constraint direction
    that has lost 99 % (default) of its steering authority is no longer corrected, instead
    of being chased with gains that turn float32 observation noise into full thrust over the
    last stages (measured: 9 of 100 random scenarios missed the target with a 1e-9
    relative cut-off, none with this one).
    """
    if not (math.isfinite(authority) and authority >= 0.0):
        raise ValueError(f"authority must be >= 0, got {authority!r}")
    sym = 0.5 * (vbb_stage + np.swapaxes(vbb_stage, 1, 2))
    u, sv, vt = np.linalg.svd(sym)  # batched over the stages
    floor = authority * float(sv[0].min())
    # the truncated pseudo-inverses, batched: the directions left out get a zero weight
    kept = sv > floor
    inv = np.divide(1.0, sv, out=np.zeros_like(sv), where=kept)
    pinv = np.matmul(np.swapaxes(vt, 1, 2) * inv[:, None, :], np.swapaxes(u, 1, 2))
    return np.asarray(beta, dtype=float) - np.matmul(gamma, np.matmul(pinv, np.swapaxes(vxb_stage, 1, 2)))
