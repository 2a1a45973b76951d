"""The scenario sampler draws transfers that the optimiser can actually fly."""

from __future__ import annotations

import numpy as np
import pytest

import ddp_baseline
from orbit_env import ScenarioSampler


@pytest.mark.parametrize("seed", [1, 2])
def test_sampled_scenarios_are_solved_within_the_thrust_bound(seed):
    sampler = ScenarioSampler()
    scenario = sampler.sample(np.random.default_rng(seed))
    res = ddp_baseline.solve(scenario, "mee")
    assert res.converged, res.status
    assert res.constraint_violation <= 1e-9
    assert np.linalg.norm(res.thrust_N, axis=1).max() <= scenario.u_max_N * (1 + 1e-9)
    tol = np.array([1e-3, 1e-8, 1e-6, 1e-6, 1e-5, 1e-5])  # km, -, deg
    assert np.all(np.abs(res.terminal_error) <= tol), res.terminal_error


def test_sampler_ranges_are_respected_and_reproducible():
    sampler = ScenarioSampler()
    a = [sampler.sample(np.random.default_rng(7)) for _ in range(2)]
    assert a[0] == a[1]
    rng = np.random.default_rng(3)
    for _ in range(20):
        s = sampler.sample(rng)
        assert 400.0 <= s.initial.a_km - 6378.137 <= 600.0
        assert 1000.0 <= s.target.a_km - 6378.137 <= 1300.0
        assert 0.01 <= s.target.e <= 0.05
        assert abs(s.target.i_deg - s.initial.i_deg) <= 0.5 + 1e-12
        assert s.tof_s == sampler.base.tof_s and s.u_max_N == sampler.base.u_max_N


def test_sampler_rejects_bad_ranges():
    with pytest.raises(ValueError, match="target_e"):
        ScenarioSampler(target_e=(0.05, 0.01))
    with pytest.raises(ValueError, match="initial_i_deg"):
        ScenarioSampler(initial_i_deg=(0.0, 200.0))
