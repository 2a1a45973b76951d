"""Potential-based reward shaping (``orbit_env.shaping``)."""

from __future__ import annotations

import numpy as np
import pytest

import orbit_env
from orbit_env.envs import OrbitRaisingEnv
from orbit_env.shaping import PotentialShaping, error_potential


@pytest.mark.parametrize("gamma", [1.0, 0.99])
def test_shaping_telescopes_to_minus_the_initial_potential(gamma):
    # sum_t gamma^t F_t = gamma^T Phi(s_T) - Phi(s_0) = -Phi(s_0), Phi = 0 on termination.
    scenario = orbit_env.Scenario.paper(n_stages=40, tof_s=40 * 144.0)
    env = PotentialShaping(OrbitRaisingEnv(scenario=scenario), gamma=gamma, scale=2.0)
    base = OrbitRaisingEnv(scenario=scenario)
    obs, _ = env.reset(seed=1)
    base.reset(seed=1)
    phi0 = 2.0 * error_potential(obs)
    assert phi0 < 0.0
    rng = np.random.default_rng(0)
    discounted, t, done = 0.0, 0, False
    while not done:
        a = rng.uniform(-1, 1, 3)
        obs, r, terminated, truncated, info = env.step(a)
        _, r_base, *_ = base.step(a)
        assert r == pytest.approx(r_base + info["shaping"], abs=1e-12)
        discounted += gamma ** t * info["shaping"]
        t += 1
        done = terminated or truncated
    assert terminated and env.last_potential == 0.0
    assert discounted == pytest.approx(-phi0, rel=1e-12, abs=1e-12)


def test_error_potential_is_zero_on_the_target_only():
    env = OrbitRaisingEnv()
    obs, _ = env.reset()
    assert error_potential(obs) < 0.0
    at_target = obs.copy()
    at_target[7:12] = 0.0
    at_target[12], at_target[13] = 0.0, 1.0
    assert error_potential(at_target) == 0.0
    off_phase = at_target.copy()
    off_phase[12], off_phase[13] = 1.0, 0.0
    assert error_potential(off_phase) == pytest.approx(-1.0)
    assert error_potential(off_phase, phase_weight=0.0) == 0.0


@pytest.mark.parametrize("kwargs, match", [({"gamma": 0.0}, "gamma"), ({"gamma": 1.5}, "gamma"),
                                           ({"scale": -1.0}, "scale"), ({"scale": float("nan")}, "scale")])
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PotentialShaping(OrbitRaisingEnv(), **kwargs)
