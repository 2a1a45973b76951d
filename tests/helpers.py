"""Helpers shared by several test modules (imported as ``helpers``: pytest puts ``tests/`` on
the import path)."""

from __future__ import annotations

import math

import numpy as np

from ddp_baseline.sweeps import FORWARD_OK
from ddp_baseline.variants import NO_REEXPANSION
from orbit_env import KeplerianElements, Scenario
from orbit_env.constants import R_EARTH_KM

# Short episodes with a strong engine, so re-entry (early end) and the final time both
# happen within a few steps.
FAST = Scenario.paper(u_max_N=50.0, n_stages=8, tof_s=8 * 144.0)
RETRO = np.array([-1.0, 0.0, 0.0])  # re-enters FAST in 3 stages
GENTLE = np.array([0.6 / 50.0, 0.0, 0.0])  # flies FAST to the final time


def mixed_actions(n_steps, num_envs, seed=0):
    """Per-step actions: env 0 re-enters, env 1 flies gently, the rest random (some outside
    the box)."""
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1.5, 1.5, size=(n_steps, num_envs, 3))
    acts[:, :, 0] = np.abs(acts[:, :, 0])  # forward-ish: a mix of early and final-time ends
    acts[:, 0] = RETRO
    if num_envs > 1:
        acts[:, 1] = GENTLE
    return acts


def assert_same(a, b, where=""):
    """``a`` and ``b`` equal in type, dtype, shape, keys and values (NaN equal to NaN)."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and set(a) == set(b), f"{where}: keys {sorted(a)} != {sorted(b)}"
        for key in b:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(b, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), where
        for j, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{j}]")
    elif isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray), f"{where}: {type(a)} is not an array"
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        if b.dtype == object:
            for j, (x, y) in enumerate(zip(a, b)):
                assert_same(x, y, f"{where}[{j}]")
        else:
            np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


# Exactly retrograde equatorial: the equinoctial h = tan(i / 2) cos(raan) is 1.6e16, the
# documented singularity of the MEE. The first stage blows up; with J2 the dynamics then hit
# an exact zero denominator (numba raises ZeroDivisionError there), without J2 the state
# stays finite in float64 but overflows float32.
RETROGRADE_EQUATORIAL = [
    Scenario(m0_kg=10.0, isp_s=200.0, tof_s=600.0, n_stages=5, u_max_N=1.0, j2=j2,
             initial=KeplerianElements(a_km=R_EARTH_KM + 200.0, e=0.0, i_deg=180.0, raan_deg=0.0,
                                       argp_deg=0.0, nu_deg=0.0),
             target=KeplerianElements(a_km=R_EARTH_KM + 200.0, e=0.0, i_deg=0.0, raan_deg=0.0,
                                      argp_deg=0.0, nu_deg=0.0),
             n_substeps=1)
    for j2 in (True, False)
]


FAST_PPO = {"n_steps": 300, "batch_size": 300, "n_epochs": 1, "gamma": 0.999}


def tiny(tmp_path, **changes):
    """A training configuration that runs in seconds (``changes`` override its fields)."""
    from training.rl.config import TrainConfig

    base = dict(algo="ppo", mode="scratch", total_timesteps=1200, n_envs=2, vec_env="dummy",
                checkpoint_every_steps=600, algo_kwargs=dict(FAST_PPO),
                references={"n_scenarios": 1, "seed": 0, "path": str(tmp_path / "refs")})
    base.update(changes)
    return TrainConfig(**base)


class LinearModel:
    """``x_{k+1} = A x_k + B u_k``, cost ``w sum |u|^2``, ``psi = x_N[idx] - target[idx]``:
    a :class:`ddp_baseline.solver.StageModel` with a known optimum, which DDP must reach in
    one iteration."""

    def __init__(self, A, B, x0, target, idx, n_stages, weight=1.0, u_max=math.inf):
        self.A = np.asarray(A, float)
        self.B = np.asarray(B, float)
        self.x0 = np.asarray(x0, float)
        self.target = np.asarray(target, float)
        self.idx = tuple(idx)
        self.n_stages = n_stages
        self.weight = weight
        self.smoothing = math.inf  # the energy cost
        self.u_max = u_max

    def global_args(self, glob, states):
        # linear dynamics: the re-expansion of the "global" variant changes nothing
        return (False, states, 1.0, 1, 0, 0, 0.0, 0.0, np.zeros((1, 7)), NO_REEXPANSION)

    def rollout(self, controls):
        xs = np.empty((self.n_stages + 1, self.A.shape[0]))
        xs[0] = self.x0
        for k in range(self.n_stages):
            xs[k + 1] = self.A @ xs[k] + self.B @ controls[k]
        return xs

    def derivatives(self, states, controls, second, hessian_step_rad=0.0):
        nx, nu = self.B.shape
        fz = np.tile(np.hstack([self.A, self.B]), (self.n_stages, 1, 1))
        fzz = np.zeros((self.n_stages, nx, nx + nu, nx + nu)) if second else np.empty((1, 1, 1, 1))
        return fz, fzz

    def forward(self, xbar, ubar, alpha, beta, gamma, db, eps):
        xs = np.empty_like(xbar)
        us = np.empty_like(ubar)
        xs[0] = self.x0
        for k in range(self.n_stages):
            u = ubar[k] + eps * alpha[k] + beta[k] @ (xs[k] - xbar[k]) + eps * gamma[k] @ db
            n = np.linalg.norm(u)
            if n > self.u_max:
                u *= self.u_max / n
            us[k] = u
            xs[k + 1] = self.A @ xs[k] + self.B @ u
        return FORWARD_OK, xs, us

    def cost(self, controls):
        return float(self.weight * np.sum(np.square(controls)))

    def constraint(self, x_final):
        i = list(self.idx)
        return x_final[i] - self.target[i]

    def constraint_jacobian(self):
        out = np.zeros((len(self.idx), self.A.shape[0]))
        out[np.arange(len(self.idx)), list(self.idx)] = 1.0
        return out


def assert_equal_to_round_off(fast, exact):
    """Stage derivatives ``fast`` (``exact_x_next=False``) against ``exact`` (both
    :class:`ddp_baseline.model.StageDerivatives`): the next states to 1e-13 of ``max(|x|, 1)``,
    ``fz`` and ``fzz`` to 1e-12 of each row's scale."""
    x_scale = np.maximum(np.abs(exact.x_next), 1.0)
    assert np.max(np.abs(fast.x_next - exact.x_next) / x_scale) < 1e-13
    for a, b in ((fast.fz, exact.fz), (fast.fzz, exact.fzz)):
        scale = np.abs(b).max(axis=tuple(range(2, b.ndim)), keepdims=True) + 1e-300
        assert np.max(np.abs(a - b) / scale) < 1e-12
