"""The DDP solver on the paper case (Scenario.paper()), both element sets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orbit_env import Scenario, propagate
from orbit_env.propagate import initial_state, target_state

import ddp_baseline
from ddp_baseline.api import DDPResult, continuation_targets, nearest_revolution
from ddp_baseline.model import Problem
from ddp_baseline.solver import DDPOptions, solve_problem
from ddp_baseline.orbit_model import OrbitModel


@pytest.fixture(scope="module")
def slow():
    sc = Scenario.paper()
    return {el: ddp_baseline.solve(sc, el, rendezvous=False) for el in ("mee", "kepler")}


@pytest.fixture(scope="module")
def full():
    sc = Scenario.paper()
    return {el: ddp_baseline.solve(sc, el) for el in ("mee", "kepler")}


def _check_replay(res: DDPResult):
    """orbit_env.propagate of thrust_N reproduces the DDP's trajectory and cost."""
    traj = propagate(res.scenario, res.thrust_N, elements=res.elements)
    np.testing.assert_array_equal(traj.states, res.states)
    np.testing.assert_array_equal(traj.kepler, res.kepler)
    assert traj.cost_N2s == res.cost_N2s


@pytest.mark.parametrize("el", ["mee", "kepler"])
def test_slow_stage_converges(slow, el):
    res = slow[el]
    assert res.converged and res.status == "converged", res.status
    assert res.constraint_violation <= 1e-9
    assert res.constrained == (0, 1, 2, 3, 4) and res.revolutions is None
    err = res.terminal_error
    assert abs(err[0]) < 1e-4 and abs(err[1]) < 1e-9 and np.all(np.abs(err[2:5]) < 1e-6)
    assert res.iterations <= 20
    _check_replay(res)


def test_slow_stage_same_cost_both_element_sets(slow):
    assert slow["mee"].cost_N2s == pytest.approx(slow["kepler"].cost_N2s, rel=1e-7)
    # the multipliers refer to different elements; the costs and final orbits agree
    np.testing.assert_allclose(slow["mee"].kepler[-1, :5], slow["kepler"].kepler[-1, :5],
                               rtol=1e-8, atol=1e-7)


@pytest.mark.parametrize("el", ["mee", "kepler"])
def test_rendezvous_converges(full, el):
    res = full[el]
    assert res.converged and res.status == "converged", res.status
    assert res.constraint_violation <= 1e-9
    assert res.constrained == (0, 1, 2, 3, 4, 5)
    assert res.revolutions == 14  # from the slow-stage solution: ~14 revolutions in 24 h
    err = res.terminal_error
    assert abs(err[0]) < 1e-4  # km
    assert np.all(np.abs(err[2:]) < 1e-6)  # deg
    assert res.feedback_beta.shape == (600, 3, 7) and res.feedback_gamma.shape == (600, 3, 6)
    assert np.linalg.norm(res.thrust_N, axis=1).max() < res.scenario.u_max_N  # interior
    assert res.wall_s < 30.0
    _check_replay(res)


def test_rendezvous_same_cost_both_element_sets(full, slow):
    assert full["mee"].cost_N2s == pytest.approx(full["kepler"].cost_N2s, rel=1e-7)
    assert full["mee"].cost_N2s > slow["mee"].cost_N2s  # one more constraint


def test_global_variant_and_gauss_newton_reach_the_same_optimum(full):
    ref = full["mee"].cost_N2s
    g = ddp_baseline.solve(Scenario.paper(), "mee", variant="global")
    assert g.converged and g.cost_N2s == pytest.approx(ref, rel=1e-8)
    gn = ddp_baseline.solve(Scenario.paper(), "mee", second_order=False)
    assert gn.converged and gn.cost_N2s == pytest.approx(ref, rel=1e-8)


@pytest.mark.parametrize("el", ["mee", "kepler"])
def test_exact_hessians_reach_the_same_optimum(full, el):
    """The default Hessians (of one RK4 step per stage here) shape the Newton steps only: the exact stage-map
    Hessians (``hessian_step_rad=0``) reach the same optimum, multipliers and constraints."""
    ref = full[el]
    exact = ddp_baseline.solve(Scenario.paper(), el, hessian_step_rad=0.0)
    assert exact.converged and ref.options.hessian_step_rad == 0.2
    assert exact.cost_N2s == pytest.approx(ref.cost_N2s, rel=1e-9)
    np.testing.assert_allclose(exact.multipliers, ref.multipliers, rtol=1e-6, atol=1e-9 * np.abs(ref.multipliers).max())
    np.testing.assert_allclose(exact.thrust_N, ref.thrust_N, rtol=0, atol=1e-6 * np.abs(ref.thrust_N).max())


def test_continuation_with_several_steps(full):
    res = ddp_baseline.solve(Scenario.paper(), "mee", continuation_step_rad=0.05)
    assert res.converged
    phases = {r.phase for r in res.history}
    assert sum(p.startswith("rendezvous") for p in phases) >= 3
    assert res.cost_N2s == pytest.approx(full["mee"].cost_N2s, rel=1e-8)


def test_multipliers_are_cost_sensitivities(slow):
    """d cost / d x_f[idx] = -multipliers, by re-solving with perturbed targets."""
    sc = Scenario.paper()
    el = "mee"
    res = slow[el]
    x0 = initial_state(sc, el)
    target = np.append(target_state(sc, el), 0.0)
    opts = DDPOptions(tol_constraint=1e-11, tol_cost=1e-13)
    base = Problem.from_scenario(sc, el, (0, 1, 2, 3, 4), target, x0)
    u = res.thrust_N / base.stage_map.reference.force_N
    b = res.multipliers / base.cost_scale_N2s
    h = 1e-6
    for j in range(5):
        costs = []
        for sign in (1, -1):
            t = target.copy()
            t[j] += sign * h
            r = solve_problem(OrbitModel(base.with_target(t)), u, b, opts)
            assert r.converged
            costs.append(r.cost * base.cost_scale_N2s)
        slope = (costs[0] - costs[1]) / (2 * h)
        assert slope == pytest.approx(-res.multipliers[j], rel=1e-4)


def test_save_and_load_roundtrip(full, tmp_path):
    res = full["kepler"]
    path = res.save(tmp_path / "res")
    assert path.suffix == ".npz" and path.exists()
    back = DDPResult.load(path)
    assert back.scenario == res.scenario and back.options == res.options
    for name in ("thrust_N", "kepler", "mass_kg", "states", "multipliers", "feedback_beta",
                 "feedback_gamma", "terminal_error", "t_s", "target_state"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    assert back.history == res.history
    assert (back.status, back.iterations, back.cost_N2s, back.constrained) == (
        res.status, res.iterations, res.cost_N2s, res.constrained)
    assert back.summary() == res.summary()


def test_thrust_bound_active():
    """With u_max = 1 N (below the unbounded optimum's 1.22 N) the bound is handled."""
    sc = Scenario.paper(u_max_N=1.0)
    res = ddp_baseline.solve(sc, "mee")
    assert res.converged, res.status
    norms = np.linalg.norm(res.thrust_N, axis=1)
    assert norms.max() <= 1.0 + 1e-12
    assert np.sum(norms > 1.0 - 1e-9) > 10
    assert res.constraint_violation <= 1e-9
    _check_replay(res)  # propagate() validates |u| <= u_max


def test_failures_return_a_status_not_nan():
    res = ddp_baseline.solve(Scenario.paper(), "mee", max_iterations=1)
    assert not res.converged and "max_iterations" in res.status
    assert np.all(np.isfinite(res.thrust_N)) and math.isfinite(res.cost_N2s)
    # an unreachable target: too little thrust for 750 km in 24 h
    weak = Scenario.paper(u_max_N=0.05, nominal_thrust_N=(0.05, 0.0, 0.0))
    res = ddp_baseline.solve(weak, "mee", max_iterations=15)
    assert not res.converged and res.status.startswith("infeasible: "), res.status
    assert res.status.endswith("bounded solve not needed"), res.status
    assert np.all(np.isfinite(res.states)) and np.all(np.isfinite(res.thrust_N))
    assert np.linalg.norm(res.thrust_N, axis=1).max() <= 0.05 * (1 + 1e-12)
    _check_replay(res)


def test_revolution_helpers():
    from orbit_env.elements import unwrap_to_reference

    assert nearest_revolution(14 * 2 * math.pi + 0.3, 0.1) == 14
    # the unwrapped target is eq. (12)'s closed form, orbit_env.elements.unwrap_to_reference
    for f0, tgt in ((90.3, 2.09), (87.1, 5.5), (3.2, 2 * math.pi - 0.1)):
        k = nearest_revolution(f0, tgt)
        assert tgt + 2 * math.pi * k == pytest.approx(float(unwrap_to_reference(tgt, f0)), abs=1e-12)
    assert nearest_revolution(3.2, 2 * math.pi - 0.1) == 0
    assert nearest_revolution(3.0, 2 * math.pi - 0.1) == -1
    steps = continuation_targets(1.0, 2.0, 0.3)
    assert len(steps) == 4 and steps[-1] == 2.0
    np.testing.assert_allclose(np.diff(np.r_[1.0, steps]), 0.25)


def test_rendezvous_failure_keeps_a_usable_iterate(slow):
    """Warm-started from the slow solution, the slow stage needs at most one iteration; two iterations
    are too few for the rendezvous (without the fallback strategies, which would add their own
    budgets): the result says so and is still a valid trajectory."""
    sc = Scenario.paper()
    res = ddp_baseline.solve(sc, "mee", initial_thrust_N=slow["mee"].thrust_N, max_iterations=2,
                             fallback=False)
    assert not res.converged
    assert res.status.startswith("rendezvous 1/1: max_iterations"), res.status
    assert res.constrained == (0, 1, 2, 3, 4, 5) and res.multipliers.shape == (6,)
    # the bounded solve's records come first (then those of the bound-relaxed check)
    first_rendezvous = next(k for k, r in enumerate(res.history) if r.phase.startswith("rendezvous"))
    assert sum(r.phase == "slow" for r in res.history[:first_rendezvous]) <= 1
    _check_replay(res)


@pytest.mark.slow
def test_direct_transcription_agrees(full):
    """CasADi + IPOPT on the same discrete problem finds the same cost (optional extra)."""
    pytest.importorskip("casadi")
    pytest.importorskip("sympy")
    from ddp_baseline.direct import solve_direct

    sc = Scenario.paper()
    res = full["mee"]
    pb = Problem.from_scenario(sc, "mee", (0, 1, 2, 3, 4, 5), np.append(res.target_state, 0.0),
                               initial_state(sc, "mee"))
    u0 = np.tile(np.asarray(sc.nominal_thrust_N) / pb.stage_map.reference.force_N, (600, 1))
    d = solve_direct(pb, u0)
    assert d.status == "Solve_Succeeded"
    assert d.cost * pb.cost_scale_N2s == pytest.approx(res.cost_N2s, rel=1e-6)


def test_bad_input_raises_value_error():
    with pytest.raises(ValueError, match="unknown DDP option"):
        ddp_baseline.solve(Scenario.paper(), "mee", tolerance=1.0)
    with pytest.raises(ValueError):
        ddp_baseline.solve(Scenario.paper(), "cartesian")
    circular = Scenario.paper().initial.__class__(
        a_km=6828.137, e=0.0, i_deg=87.4, raan_deg=40.0, argp_deg=40.0, nu_deg=0.0)
    with pytest.raises(ValueError, match="singular"):
        ddp_baseline.solve(Scenario.paper(initial=circular), "kepler")


@pytest.mark.parametrize("nu_deg", [0.0, 240.0])
def test_other_rendezvous_phases_both_element_sets(nu_deg):
    """Rendezvous phases far from the nominal's (bound active, several continuation steps):
    both element sets converge to the same optimum."""
    base = Scenario.paper()
    t = base.target
    target = t.__class__(a_km=t.a_km, e=t.e, i_deg=t.i_deg, raan_deg=t.raan_deg,
                         argp_deg=t.argp_deg, nu_deg=nu_deg)
    sc = base.replace(target=target)
    res = {el: ddp_baseline.solve(sc, el) for el in ("mee", "kepler")}
    for r in res.values():
        assert r.converged, r.status
        assert r.constraint_violation <= 1e-9
        assert np.linalg.norm(r.thrust_N, axis=1).max() <= sc.u_max_N * (1 + 1e-12)
        assert len({h.phase for h in r.history}) >= 3  # slow + >= 2 continuation steps
    assert res["mee"].cost_N2s == pytest.approx(res["kepler"].cost_N2s, rel=1e-7)


@pytest.mark.parametrize("el", ["mee", "kepler"])
def test_zero_first_guess_reaches_the_same_optimum(full, el):
    """From zero thrust (|u| not differentiable: the mass-flow surrogate) to the optimum."""
    res = ddp_baseline.solve(Scenario.paper(), el, initial_thrust_N=np.zeros((600, 3)))
    assert res.converged, res.status
    assert res.cost_N2s == pytest.approx(full[el].cost_N2s, rel=1e-8)
    with pytest.raises(ValueError, match="initial_thrust_N"):
        ddp_baseline.solve(Scenario.paper(), el, initial_thrust_N=np.full((600, 3), 1.0))
