"""Derivatives of the DDP model: symbolic mirror vs orbit_env, and exact discrete-map
derivatives vs finite differences."""

from __future__ import annotations

import os

import numpy as np
import pytest

from orbit_env import Scenario, StageMap
from orbit_env.dynamics import element_code, frame_code, state_derivative
from orbit_env.propagate import propagate

from ddp_baseline.model import NX, NZ, hessian_substeps, rhs_derivatives, rhs_jacobian, stage_derivatives
from ddp_baseline.solver import DDPOptions

from helpers import assert_equal_to_round_off

VARIANTS = [(e, f) for e in ("mee", "kepler") for f in ("tnh", "rtn")]


@pytest.fixture(scope="module")
def paper_states():
    sc = Scenario.paper()
    return {el: propagate(sc, elements=el).states for el in ("mee", "kepler")}


def _sample_points(states, rng, n=6):
    ks = rng.choice(len(states) - 1, size=n, replace=False)
    us = rng.normal(size=(n, 3)) * 1e-3  # ~1 N in units of u_ref ~ 1 kN
    return states[ks], us


def _rhs_all(x, u, el, fr, sm):
    F = np.empty(NX)
    J = np.empty((NX, NZ))
    H = np.empty((NX, NZ, NZ))
    rhs_derivatives(x, u, element_code(el), frame_code(fr), sm.j2_coefficient, sm.mass_flow, F, J, H)
    return F, J, H


@pytest.mark.parametrize("el,fr", VARIANTS)
def test_symbolic_rhs_mirrors_orbit_env(el, fr, paper_states):
    """The generated RHS equals orbit_env.dynamics.rhs (the generator mirrors it)."""
    sm = StageMap.from_scenario(Scenario.paper(), el, fr)
    rng = np.random.default_rng(1)
    for x, u in zip(*_sample_points(paper_states[el], rng)):
        F, _, _ = _rhs_all(x, u, el, fr, sm)
        ref = state_derivative(x, u, el, fr, sm.j2_coefficient, sm.mass_flow)
        np.testing.assert_allclose(F, ref, rtol=1e-13, atol=1e-15 * np.abs(ref).max())


@pytest.mark.parametrize("el,fr", VARIANTS)
def test_jacobian_only_rhs_is_the_full_functions_bit_for_bit(el, fr, paper_states):
    """The first-order pass's RHS (the Hessian's work left out) gives the very numbers of
    the full one, also at zero thrust (the mass row's surrogate)."""
    sm = StageMap.from_scenario(Scenario.paper(), el, fr)
    rng = np.random.default_rng(4)
    xs, us = _sample_points(paper_states[el], rng)
    us[0] = 0.0
    for x, u in zip(xs, us):
        F, J, _ = _rhs_all(x, u, el, fr, sm)
        F1, J1 = np.full(NX, np.nan), np.full((NX, NZ), np.nan)
        rhs_jacobian(x, u, element_code(el), frame_code(fr), sm.j2_coefficient, sm.mass_flow, F1, J1)
        np.testing.assert_array_equal(F1, F)
        np.testing.assert_array_equal(J1, J)


def _fd_steps(z):
    """Central-difference steps: relative for the elements and the mass, absolute for the
    (unwrapped, possibly large) fast angle, a fraction of the thrust scale for the controls."""
    steps = 1e-4 * np.maximum(np.abs(z), 1e-2)
    steps[5] = 1e-4
    steps[7:] = 1e-4 * max(np.abs(z[7:]).max(), 1e-6)
    return steps


@pytest.mark.parametrize("el,fr", VARIANTS)
def test_continuous_jacobian_and_hessian_vs_fd(el, fr, paper_states):
    sm = StageMap.from_scenario(Scenario.paper(), el, fr)
    rng = np.random.default_rng(2)
    for x, u in zip(*_sample_points(paper_states[el], rng, 3)):
        z = np.r_[x, u]
        F, J, H = _rhs_all(x, u, el, fr, sm)
        steps = _fd_steps(z)
        Jfd = np.empty_like(J)
        Hfd = np.empty_like(H)
        for j in range(NZ):
            zp, zm = z.copy(), z.copy()
            zp[j] += steps[j]
            zm[j] -= steps[j]
            Fp, Jp, _ = _rhs_all(zp[:7], zp[7:], el, fr, sm)
            Fm, Jm, _ = _rhs_all(zm[:7], zm[7:], el, fr, sm)
            Jfd[:, j] = (Fp - Fm) / (2 * steps[j])
            Hfd[:, :, j] = (Jp - Jm) / (2 * steps[j])
        scale_j = np.abs(J).max(axis=1, keepdims=True) + 1e-300
        assert np.max(np.abs(Jfd - J) / scale_j) < 1e-6
        scale_h = np.abs(H).max(axis=(1, 2), keepdims=True) + 1e-300
        assert np.max(np.abs(Hfd - H) / scale_h) < 1e-6
        np.testing.assert_allclose(H, np.swapaxes(H, 1, 2), rtol=0, atol=1e-12 * np.abs(H).max())


@pytest.mark.parametrize("el,fr", VARIANTS)
def test_discrete_stage_map_derivatives_vs_fd(el, fr, paper_states):
    """First and second derivatives of the *discrete* map (RK4 stage) vs central differences."""
    sc = Scenario.paper()
    sm = StageMap.from_scenario(sc, el, fr)
    rng = np.random.default_rng(3)
    xs, us = _sample_points(paper_states[el], rng, 3)
    d = stage_derivatives(sm, xs, us)
    # the value is the environment's own stage map, bit for bit
    np.testing.assert_array_equal(d.x_next, sm.step(xs, us))
    for b in range(len(us)):
        z = np.r_[xs[b], us[b]]
        steps = _fd_steps(z)
        Gfd = np.empty((NX, NZ))
        Hfd = np.empty((NX, NZ, NZ))
        for j in range(NZ):
            zp, zm = z.copy(), z.copy()
            zp[j] += steps[j]
            zm[j] -= steps[j]
            Gfd[:, j] = (sm.step(zp[:7], zp[7:]) - sm.step(zm[:7], zm[7:])) / (2 * steps[j])
            dp = stage_derivatives(sm, zp[None, :7], zp[None, 7:])
            dm = stage_derivatives(sm, zm[None, :7], zm[None, 7:])
            Hfd[:, :, j] = (dp.fz[0] - dm.fz[0]) / (2 * steps[j])
        # column-wise relative error (columns differ by orders of magnitude)
        col = np.abs(d.fz[b]).max(axis=0) + 1e-300
        assert np.max(np.abs(Gfd - d.fz[b]) / col) < 1e-6, el + fr
        scale_h = np.abs(d.fzz[b]).max(axis=(1, 2), keepdims=True) + 1e-300
        assert np.max(np.abs(Hfd - d.fzz[b]) / scale_h) < 1e-6, el + fr


def test_batched_equals_single_and_gauss_newton(paper_states):
    sc = Scenario.paper()
    sm = StageMap.from_scenario(sc, "mee")
    traj = propagate(sc)
    controls = traj.thrust_N / sm.reference.force_N
    full = stage_derivatives(sm, traj.states, controls)
    assert full.fz.shape == (sc.n_stages, 7, 10) and full.fzz.shape == (sc.n_stages, 7, 10, 10)
    np.testing.assert_array_equal(full.x_next, traj.states[1:])
    one = stage_derivatives(sm, traj.states[123:124], controls[123:124])
    np.testing.assert_array_equal(one.fz[0], full.fz[123])
    np.testing.assert_array_equal(one.fzz[0], full.fzz[123])
    gn = stage_derivatives(sm, traj.states, controls, second_order=False)
    assert gn.fzz is None
    np.testing.assert_array_equal(gn.fz, full.fz)


@pytest.mark.parametrize("el,fr", VARIANTS)
def test_generated_values_give_the_derivatives_to_round_off(el, fr, paper_states):
    """``exact_x_next=False`` integrates the generated RHS that comes with the Jacobian instead
    of orbit_env's: the next states and both derivatives equal the exact ones to round-off."""
    sm = StageMap.from_scenario(Scenario.paper(), el, fr)
    xs, us = _sample_points(paper_states[el], np.random.default_rng(9), 8)
    exact = stage_derivatives(sm, xs, us)
    fast = stage_derivatives(sm, xs, us, exact_x_next=False)
    assert_equal_to_round_off(fast, exact)


def test_zero_thrust_is_finite():
    """|u| is not differentiable at 0: the surrogate keeps every derivative finite."""
    sc = Scenario.paper()
    for el in ("mee", "kepler"):
        sm = StageMap.from_scenario(sc, el)
        x = propagate(sc, elements=el).states[:5]
        d = stage_derivatives(sm, x, np.zeros((5, 3)))
        assert np.all(np.isfinite(d.fz)) and np.all(np.isfinite(d.fzz))
        np.testing.assert_array_equal(d.fz[:, 6, 7:], 0.0)


def test_a_problem_compiles_its_own_variant_alone(tmp_path):
    """From an empty numba cache, the derivatives of one element set and frame without a shadow
    compile that variant's generated functions and none of the others' or the shadow's."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent("""
        import numpy as np
        from ddp_baseline import _generated_light as genl, _generated_rhs as gen
        from ddp_baseline.model import NX, NZ, rhs_derivatives
        rhs_derivatives(np.array([1.1, 0.01, 0.02, 0.1, 0.05, 1.0, 1.0]), np.array([1e-3, 0, 0]), 1, 1, 1e-3, 0.1,
                        np.empty(NX), np.empty((NX, NZ)), np.empty((NX, NZ, NZ)))
        compiled = sorted(name for mod in (gen, genl) for name in dir(mod)
                          if getattr(getattr(mod, name), "signatures", None))
        print(" ".join(compiled))
    """)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "NUMBA_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["derivs_mee_rtn", "jacobian_mee_rtn"]


@pytest.mark.parametrize("el", ["mee", "kepler"])
def test_coarse_hessian_keeps_the_exact_map_and_jacobian(el, paper_states):
    """``hessian_substeps`` changes ``fzz`` alone: the next states and ``fz`` are the exact map's
    bit for bit, and ``fzz`` of one RK4 step over the stage is the exact one to within the
    step's truncation error (the paper's 144 s stage, 0.16 rad: measured on 50 stages at most
    2.5e-5 of each row's scale in MEE, 8e-4 in Keplerian elements). The default step picks one step for the paper's stage, and the exact
    Hessians for stages ten times as long."""
    sc = Scenario.paper()
    sm = StageMap.from_scenario(sc, el)
    rng = np.random.default_rng(5)
    xs, us = _sample_points(paper_states[el], rng, 8)
    exact = stage_derivatives(sm, xs, us)
    coarse = stage_derivatives(sm, xs, us, hessian_substeps=1)
    np.testing.assert_array_equal(coarse.x_next, exact.x_next)
    np.testing.assert_array_equal(coarse.fz, exact.fz)
    scale = np.abs(exact.fzz).max(axis=(2, 3), keepdims=True) + 1e-300
    err = np.max(np.abs(coarse.fzz - exact.fzz) / scale)
    assert 0.0 < err < 5e-3
    # not fewer steps than the map's own: the exact fzz itself
    same = stage_derivatives(sm, xs, us, hessian_substeps=sc.n_substeps)
    np.testing.assert_array_equal(same.fzz, exact.fzz)
    step = DDPOptions().hessian_step_rad
    assert hessian_substeps(sm, paper_states[el], step) == 1
    long = Scenario.paper(n_stages=60)
    assert hessian_substeps(StageMap.from_scenario(long, el), paper_states[el], step) == 0
    assert hessian_substeps(sm, paper_states[el], 0.0) == 0
