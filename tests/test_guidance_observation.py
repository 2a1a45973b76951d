"""The guidance observation (``observation="guidance"``, ``orbit_env/OrbitRaisingGuidance-v0``)."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

import orbit_env
from orbit_env.dynamics import state_derivative
from orbit_env.envs import OrbitRaisingEnv
from orbit_env.envs import guidance as G
from orbit_env.envs.kernels import OBS_SIZES


def test_sizes_and_registration():
    assert OBS_SIZES == {"standard": 16, "guidance": G.GUIDANCE_SIZE}
    env = gym.make(orbit_env.GUIDANCE_ENV_ID)
    assert env.observation_space.shape == (G.GUIDANCE_SIZE,)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (G.GUIDANCE_SIZE,) and obs.dtype == np.float32 and np.all(np.isfinite(obs))
    with pytest.raises(ValueError, match="observation must be one of"):
        OrbitRaisingEnv(observation="rich")


def test_standard_part_is_the_standard_observation():
    sampler = orbit_env.ScenarioSampler()
    std = OrbitRaisingEnv(sampler=sampler)
    gui = OrbitRaisingEnv(sampler=sampler, observation="guidance")
    o_std, _ = std.reset(seed=3)
    o_gui, _ = gui.reset(seed=3)
    np.testing.assert_array_equal(o_gui[:16], o_std)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-1, 1, 3)
        o_std, r1, *_ = std.step(a)
        o_gui, r2, *_ = gui.step(a)
        np.testing.assert_array_equal(o_gui[:16], o_std)
        assert r1 == r2


def test_sensitivities_are_the_gauss_rates_at_the_stage_midpoint():
    env = OrbitRaisingEnv(observation="guidance")
    obs, _ = env.reset()
    s = env.scenario
    ref = s.reference
    x = env.state.copy()  # (p, f, g, h, k, L, m)
    dt = s.stage_duration_s / ref.time_s
    p, f, g = x[0], x[1], x[2]
    w = 1.0 + f * math.cos(x[5]) + g * math.sin(x[5])
    x_mid = x.copy()
    x_mid[5] += 0.5 * dt * w * w / p ** 1.5
    umax = s.u_max_N / ref.force_N
    tof = s.n_stages * dt
    a_target = s.target.a_km / ref.length_km
    base = state_derivative(x_mid, np.zeros(3), "mee", "tnh", ref.j2_coefficient, 0.0)
    sens = obs[G.SENSITIVITY:G.SENSITIVITY + 18].reshape(6, 3)
    eps = 1e-7  # a finite difference in a (the kernel uses the chain rule through p, f, g)
    for d in range(3):
        u = np.zeros(3)
        u[d] = umax
        rate = state_derivative(x_mid, u, "mee", "tnh", ref.j2_coefficient, 0.0) - base
        a_of = lambda q: q[0] / (1.0 - q[1] ** 2 - q[2] ** 2)
        da = (a_of(x_mid[:3] + eps * rate[:3]) - a_of(x_mid[:3])) / eps
        expected = np.array([da * 10.0 / a_target, *(10.0 * rate[1:5]), rate[5]]) * tof
        np.testing.assert_allclose(sens[:, d], expected, rtol=1e-5, atol=1e-6)


def _mean_longitude(f, g, L):
    # Independent: Kepler's equation through the true -> eccentric -> mean anomaly chain.
    e = math.hypot(f, g)
    peri = math.atan2(g, f)
    nu = L - peri
    E = math.atan2(math.sqrt(1 - e * e) * math.sin(nu), e + math.cos(nu))
    return peri + E - e * math.sin(E)


def test_at_the_final_time_predictions_are_the_current_errors():
    # With no time left, nothing is predicted to drift: the predicted final errors are the
    # errors (a's between mean semi-major axes), and the phase error is the mean-longitude
    # difference.
    scenario = orbit_env.Scenario.paper(n_stages=3, tof_s=3 * 144.0)
    env = OrbitRaisingEnv(scenario=scenario, observation="guidance")
    env.reset()
    for _ in range(3):
        obs, *_ = env.step(np.array([0.5, 0.1, -0.2]))
    np.testing.assert_allclose(obs[G.PREDICTED_ERRORS + 1:G.PREDICTED_ERRORS + 5], obs[8:12], atol=1e-6)
    x = env.state
    tgt = orbit_env.target_state(scenario, "mee")
    # a: the mean semi-major axes' difference (Kozai's short-period term, e -> 0).
    j2c = scenario.reference.j2_coefficient

    def mean_a(mee):
        a = mee[0] / (1 - mee[1] ** 2 - mee[2] ** 2)
        tan2 = mee[3] ** 2 + mee[4] ** 2
        sin2_i = 4 * tan2 / (1 + tan2) ** 2
        u = mee[5] - math.atan2(mee[4], mee[3])
        return a - 1.5 * j2c / a * sin2_i * math.cos(2 * u)

    a_t = tgt[0] / (1 - tgt[1] ** 2 - tgt[2] ** 2)
    assert obs[G.PREDICTED_ERRORS] == pytest.approx(10 * (mean_a(tgt) - mean_a(x)) / a_t, abs=1e-6)
    assert abs(obs[G.PREDICTED_ERRORS] - obs[7]) > 1e-4  # the short-period term is not negligible
    d = _mean_longitude(tgt[1], tgt[2], tgt[5]) - _mean_longitude(x[1], x[2], x[5])
    d = (d + math.pi) % (2 * math.pi) - math.pi
    assert obs[G.PHASE + 2] == pytest.approx(d / math.pi, abs=1e-6)
    assert obs[G.PHASE] == pytest.approx(math.sin(d), abs=1e-6)


def test_predicted_node_drift_matches_a_coast():
    # Coasting (no thrust, J2 on) keeps a constant, as the linear profile assumes when the
    # target a equals the current one: the predicted final node error then matches the
    # error reached after coasting, to the secular theory's accuracy.
    s = orbit_env.Scenario.paper()
    init = dataclasses.replace(s.initial, i_deg=60.0)
    tgt = dataclasses.replace(init, nu_deg=10.0)
    scenario = s.replace(initial=init, target=tgt)
    env = OrbitRaisingEnv(scenario=scenario, observation="guidance")
    obs0, _ = env.reset()
    predicted = obs0[G.PREDICTED_ERRORS + 3:G.PREDICTED_ERRORS + 5]
    for _ in range(scenario.n_stages):
        obs, *_ = env.step(np.zeros(3))
    reached = obs[10:12]
    drift = obs0[10:12] - reached  # the node's J2 drift over the day (in 10 h, 10 k units)
    assert np.linalg.norm(drift) > 0.05  # degrees of node drift at 60 deg inclination
    np.testing.assert_allclose(predicted, reached, atol=0.02 * np.linalg.norm(drift))


def test_analytic_law_flies_near_the_target():
    # The observation's linear-guidance law alone (B~^T lambda^) brings the paper case close:
    # not within the tolerances (that is what the learned correction is for), but within
    # tens of km and a few degrees, and every inclination and node error within 0.05 deg.
    env = OrbitRaisingEnv(observation="guidance")
    obs, _ = env.reset()
    done = False
    while not done:
        sens = obs[G.SENSITIVITY:G.SENSITIVITY + 18].reshape(6, 3)
        lam = obs[G.MULTIPLIERS:G.MULTIPLIERS + 6]
        obs, _, done, _, info = env.step(np.clip(sens.T @ lam, -1, 1))
    err = info["terminal_error"]
    assert info["end_reason"] == "final_time"
    assert abs(err[0]) < 40.0 and abs(err[1]) < 2e-3
    assert abs(err[2]) < 0.05 and abs(err[3]) < 0.05
    assert abs(err[4]) < 5.0 and abs(err[5]) < 5.0
