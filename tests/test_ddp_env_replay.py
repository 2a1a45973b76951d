"""One source of truth: a DDP control replayed in the Gymnasium environment gives the DDP's
trajectory, cost and a successful episode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ddp_baseline
import orbit_env
from orbit_env import Scenario


@pytest.mark.parametrize("elements", ["mee", "kepler"])
def test_ddp_control_replayed_in_env(elements):
    scenario = Scenario.paper()
    res = ddp_baseline.solve(scenario, elements)
    assert res.converged, res.status
    env = gym.make(orbit_env.ENV_ID, scenario=scenario, elements=elements)
    obs, info = env.reset(seed=0)
    total_reward = 0.0
    for k, thrust in enumerate(res.thrust_N):
        # float64 actions are used at full precision: thrust / u_max exactly
        obs, reward, terminated, truncated, info = env.step(thrust / scenario.u_max_N)
        total_reward += reward
        np.testing.assert_allclose(info["thrust_N"], thrust, rtol=1e-14, atol=1e-15)
        assert terminated == (k == scenario.n_stages - 1)
    np.testing.assert_allclose(env.unwrapped.state, res.states[-1], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(info["elements"], res.kepler[-1], rtol=1e-12, atol=1e-9)
    assert info["cost_N2s"] == pytest.approx(res.cost_N2s, rel=1e-12)
    assert info["is_success"] and info["end_reason"] == "final_time"
    np.testing.assert_allclose(info["terminal_error"], res.terminal_error, atol=1e-8)
    # the return is the DDP cost over the stated factor, minus a (tiny) terminal penalty
    penalty = -total_reward - res.cost_N2s / env.unwrapped.cost_scale_N2s
    assert 0.0 <= penalty < 1e-6
