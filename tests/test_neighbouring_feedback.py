"""The neighbouring-optimal feedback of a DDP solution against re-solving the DDP.

A spacecraft that starts off the nominal orbit and follows ``u_k + K_k dx_k`` (gains
``DDPResult.feedback_neighbouring``) should, to second order in the offset, fly the optimal
transfer from where it actually is: reach the target and pay what a new DDP solve from the
offset orbit pays. The DDP's own gains ``beta`` (multipliers held fixed) do not.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import ddp_baseline
from ddp_baseline.api import neighbouring_feedback
from orbit_env.envs import OrbitRaisingEnv
from training.experts.ddp_policy import DDPPolicy


def replay(result, mode, start):
    env = OrbitRaisingEnv(result.scenario)
    obs, _ = env.reset(options={"scenario": start})
    policy = DDPPolicy(result, mode, observation_scenario=start, dtype=np.float64)
    done = False
    while not done:
        action, _ = policy.predict(obs)
        obs, _, done, _, info = env.step(action)
    return info


@pytest.mark.parametrize("da_km", [1.0, 3.0])
def test_neighbouring_feedback_flies_the_resolved_optimum(paper, da_km):
    scenario, result = paper
    start = scenario.replace(initial=dataclasses.replace(scenario.initial, a_km=scenario.initial.a_km + da_km))
    resolved = ddp_baseline.solve(start)
    assert resolved.converged
    change = resolved.cost_N2s / result.cost_N2s - 1  # what the offset is worth: -0.18 %, -0.54 %
    assert abs(change) > 1e-3
    info = replay(result, "closed_loop", start)
    # measured (1 / 3 km): |da_f| 1.1 / 3.6 m, angles <= 3.2e-4 deg, cost within 3.5e-6 /
    # 1.1e-5 of the re-solved optimum (the change itself: 1.8e-3 / 5.4e-3)
    assert abs(info["terminal_error"][0]) < 1e-2
    assert np.all(np.abs(info["terminal_error"][1:]) < 1e-3)
    assert info["cost_N2s"] == pytest.approx(resolved.cost_N2s, rel=5e-5)
    # the fixed-multiplier gains miss by 0.23 / 0.69 km in a (measured): 100x worse at least
    beta = replay(result, "closed_loop_beta", start)
    assert abs(beta["terminal_error"][0]) > 100 * abs(info["terminal_error"][0])


def test_gains_drop_the_directions_that_lost_their_authority():
    rng = np.random.default_rng(0)
    n, nu, nx, nc = 4, 3, 7, 2
    beta, gamma = rng.standard_normal((n, nu, nx)), rng.standard_normal((n, nu, nc))
    vxb = rng.standard_normal((n, nx, nc))
    q = np.linalg.qr(rng.standard_normal((nc, nc)))[0]
    vbb = np.zeros((n, nc, nc))
    vbb[0] = -q @ np.diag([10.0, 1.0]) @ q.T  # weakest direction of the transfer: 1
    vbb[1] = -q @ np.diag([5.0, 0.5]) @ q.T  # both above 1e-2: full inverse
    vbb[2] = -q @ np.diag([2.0, 0.001]) @ q.T  # one direction below 1e-2: dropped
    K = neighbouring_feedback(beta, gamma, vxb, vbb, authority=1e-2)
    np.testing.assert_array_equal(K[3], beta[3])  # nothing left to steer
    np.testing.assert_allclose(K[1], beta[1] - gamma[1] @ np.linalg.solve(vbb[1], vxb[1].T), rtol=1e-10)
    kept = np.outer(q[:, 0], q[:, 0]) / -2.0  # pseudo-inverse on the strong direction only
    np.testing.assert_allclose(K[2], beta[2] - gamma[2] @ kept @ vxb[2].T, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="authority"):
        neighbouring_feedback(beta, gamma, vxb, vbb, authority=-1.0)


def test_saved_results_keep_the_gains(paper, tmp_path):
    _, result = paper
    loaded = ddp_baseline.DDPResult.load(result.save(tmp_path / "r.npz"))
    for name in ("feedback_neighbouring", "value_vxb", "value_vbb"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(result, name))
    np.testing.assert_allclose(neighbouring_feedback(result.feedback_beta, result.feedback_gamma,
                                                     loaded.value_vxb, loaded.value_vbb),
                               result.feedback_neighbouring, rtol=1e-12)
