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
    assert OBS_SIZES == {"standard": 16, "guidance": G.GUIDANCE_SIZE, "standard-light": 19,
                         "guidance-light": G.GUIDANCE_SIZE + 3}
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
    # a central difference in a (the kernel uses the chain rule through p, f, g); its step
    # keeps the cancellation (a zero rate for the normal and out-of-plane thrust) far below
    # the tolerance
    eps = 1e-5
    for d in range(3):
        u = np.zeros(3)
        u[d] = umax
        rate = state_derivative(x_mid, u, "mee", "tnh", ref.j2_coefficient, 0.0) - base
        a_of = lambda q: q[0] / (1.0 - q[1] ** 2 - q[2] ** 2)
        da = (a_of(x_mid[:3] + eps * rate[:3]) - a_of(x_mid[:3] - eps * rate[:3])) / (2.0 * eps)
        expected = np.array([da * 10.0 / a_target, *(10.0 * rate[1:5]), rate[5]]) * tof
        np.testing.assert_allclose(sens[:, d], expected, rtol=1e-5, atol=1e-6)


def _mean_longitude(f, g, L):
    # Independent: Kepler's equation through the true -> eccentric -> mean anomaly chain.
    e = math.hypot(f, g)
    peri = math.atan2(g, f)
    nu = L - peri
    E = math.atan2(math.sqrt(1 - e * e) * math.sin(nu), e + math.cos(nu))
    return peri + E - e * math.sin(E)


J2 = 1.08262668e-3


def _mean_a_e_vector(mee, j2c):
    """Independent twin of the kernel's mean elements: Keplerian elements, node frame."""
    p, f, g, h, k, L = mee[:6]
    e = math.hypot(f, g)
    a = p / (1 - e * e)
    raan = math.atan2(k, h)
    argp = math.atan2(g, f) - raan
    u = L - raan
    nu = u - argp
    sin2_i = math.sin(2 * math.atan(math.hypot(h, k))) ** 2
    a_r3 = ((1 + e * math.cos(nu)) / (1 - e * e)) ** 3
    da = j2c / a * ((a_r3 - (1 - e * e) ** -1.5) * (1 - 1.5 * sin2_i) + 1.5 * sin2_i * a_r3 * math.cos(2 * u))
    K = 1.5 * j2c / a ** 2
    dq1 = K * ((1 - 1.25 * sin2_i) * math.cos(u) + 7 / 12 * sin2_i * math.cos(3 * u))
    dq2 = K * ((1 - 1.75 * sin2_i) * math.sin(u) + 7 / 12 * sin2_i * math.sin(3 * u))
    q = complex(e * math.cos(argp) - dq1, e * math.sin(argp) - dq2) * complex(math.cos(raan), math.sin(raan))
    return a - da, q.real, q.imag


def test_at_the_final_time_predictions_are_the_current_errors():
    # With no time left, nothing is predicted to drift: the predicted final errors are the
    # errors between mean elements (a and the eccentricity vector; h, k are osculating), and
    # the phase error is the mean-longitude difference.
    scenario = orbit_env.Scenario.paper(n_stages=3, tof_s=3 * 144.0)
    env = OrbitRaisingEnv(scenario=scenario, observation="guidance")
    env.reset()
    for _ in range(3):
        obs, *_ = env.step(np.array([0.5, 0.1, -0.2]))
    np.testing.assert_allclose(obs[G.PREDICTED_ERRORS + 3:G.PREDICTED_ERRORS + 5], obs[10:12], atol=1e-6)
    x = env.state
    tgt = orbit_env.target_state(scenario, "mee")
    j2c = scenario.reference.j2_coefficient
    a_x, f_x, g_x = _mean_a_e_vector(x, j2c)
    a_t, f_t, g_t = _mean_a_e_vector(tgt, j2c)
    a_target = tgt[0] / (1 - tgt[1] ** 2 - tgt[2] ** 2)
    pred = obs[G.PREDICTED_ERRORS:G.PREDICTED_ERRORS + 3]
    np.testing.assert_allclose(pred, [10 * (a_t - a_x) / a_target, 10 * (f_t - f_x), 10 * (g_t - g_x)], atol=1e-6)
    # the short-period terms are not negligible against the osculating errors
    assert abs(pred[0] - obs[7]) > 1e-4 and np.max(np.abs(pred[1:3] - obs[8:10])) > 1e-4
    d = _mean_longitude(tgt[1], tgt[2], tgt[5]) - _mean_longitude(x[1], x[2], x[5])
    d = (d + math.pi) % (2 * math.pi) - math.pi
    assert obs[G.PHASE + 2] == pytest.approx(d / math.pi, abs=1e-6)
    assert obs[G.PHASE] == pytest.approx(math.sin(d), abs=1e-6)


def _detrended_std(y):
    t = np.arange(len(y))
    return float(np.std(y - np.polyval(np.polyfit(t, y, 1), t)))


@pytest.mark.parametrize("alt_km, e, i_deg, ratio_a, ratio_e", [
    (600.0, 0.01, 90.0, 0.005, 0.05),
    (900.0, 0.04, 85.0, 0.005, 0.12),
    (500.0, 0.002, 51.6, 0.005, 0.02),
])
def test_mean_elements_remove_the_short_period_swing_of_a_coast(alt_km, e, i_deg, ratio_a, ratio_e):
    # Over six hours of coasting under J2 the osculating a swings by ~10 km twice per
    # revolution and the eccentricity vector by ~1e-3; the kernel's mean elements vary by
    # a small fraction of that (what is left: second-order and e * J2 terms).
    s = orbit_env.Scenario.paper()
    init = orbit_env.KeplerianElements(a_km=orbit_env.R_EARTH_KM + alt_km, e=e, i_deg=i_deg,
                                       raan_deg=30.0, argp_deg=40.0, nu_deg=0.0)
    s = s.replace(initial=init, target=init, n_stages=600, tof_s=6 * 3600.0)
    states = orbit_env.propagate(s, np.zeros((600, 3))).states
    j2c = s.reference.j2_coefficient
    mean = np.array([G.mean_a_fg(*x[:6], j2c) for x in states])
    a_osc = states[:, 0] / (1 - states[:, 1] ** 2 - states[:, 2] ** 2)
    assert _detrended_std(mean[:, 0]) < ratio_a * _detrended_std(a_osc)
    for j in (1, 2):
        assert _detrended_std(mean[:, j]) < ratio_e * _detrended_std(states[:, j])


def test_gramian_is_the_integral_over_the_time_to_go():
    # guidance_gramian (whole revolutions x orbit average + the partial arc) against a dense
    # time integration of B~ B~^T along the Keplerian coast (Kepler's equation solved here),
    # to the accuracy of the 12-point quadratures (about 0.3 % of the diagonal scale;
    # sampling uniformly in true instead of mean longitude is off by 2.5 % at this e).
    p, f, g, h, k, L, m = 1.12, 0.02, -0.015, 0.9, 0.3, 0.7, 1.0
    umax, j2c, a_target, tof = 2e-4, 1e-3, 1.18, 107.0
    a = p / (1 - f * f - g * g)
    n = a ** -1.5
    lon0 = _mean_longitude(f, g, L)
    sens = np.empty((6, 3))
    for revs in (0.37, 2.6):
        T = revs * 2 * math.pi / n
        M = np.empty((5, 5))
        W = np.empty((5, 5))
        G.guidance_gramian(p, f, g, h, k, L, m, umax, j2c, a_target, tof, T, M, W, np.zeros(7))
        t = (np.arange(4000) + 0.5) * T / 4000
        expected = np.zeros((5, 5))
        e, peri = math.hypot(f, g), math.atan2(g, f)
        for tq in t:
            Mq = lon0 + n * tq - peri
            E = Mq
            for _ in range(30):
                E = Mq + e * math.sin(E)
            nu = 2 * math.atan2(math.sqrt(1 + e) * math.sin(E / 2), math.sqrt(1 - e) * math.cos(E / 2))
            G.scaled_sensitivities(p, f, g, h, k, peri + nu, m, umax, a_target, tof, sens)
            expected += sens[:5] @ sens[:5].T * (T / 4000) / tof
        scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
        np.testing.assert_allclose(W / scale, expected / scale, atol=5e-3)


def test_solve_spd_matches_numpy():
    rng = np.random.default_rng(4)
    for n in (1, 5):
        B = rng.normal(size=(n, n))
        A = B @ B.T + 0.1 * np.eye(n)
        b = rng.normal(size=n)
        out = np.empty(n)
        G.solve_spd(A.copy(), b, out)
        np.testing.assert_allclose(out, np.linalg.solve(A, b), rtol=1e-10)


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


@pytest.mark.parametrize("rendezvous", [True, False])
def test_analytic_law_flies_the_paper_case_within_the_tolerances(rendezvous):
    # The observation's linear-guidance law alone (B~^T lambda^) flies the paper case to
    # success, both with the phase (rendezvous) and with the slow elements only.
    env = OrbitRaisingEnv(observation="guidance", rendezvous=rendezvous)
    obs, _ = env.reset()
    done = False
    while not done:
        sens = obs[G.SENSITIVITY:G.SENSITIVITY + 18].reshape(6, 3)
        lam = obs[G.MULTIPLIERS:G.MULTIPLIERS + 6]
        obs, _, done, _, info = env.step(np.clip(sens.T @ lam, -1, 1))
    assert info["end_reason"] == "final_time"
    assert info["is_success"], info["terminal_error"]


# ------------------------------------------------------------------ the fast pieces, pinned
def _kepler_reference(e, M):
    # Independent: bisection-safe Newton in Python, iterated far past convergence.
    E = M if e < 0.8 else math.pi * np.sign(math.sin(M)) + M - math.sin(M)
    for _ in range(100):
        E -= (E - e * math.sin(E) - M) / (1.0 - e * math.cos(E))
    return E


@pytest.mark.parametrize("e", [0.0, 1e-4, 0.02, 0.3, 0.7, 0.9])
def test_true_longitude_from_the_rotated_kepler_solve(e):
    """true_longitude_cs (Halley from a series start, cos E and sin E carried by rotation) is
    Kepler's equation solved to round-off, also at the large mean anomalies of a long transfer."""
    rng = np.random.default_rng(7)
    for M in np.concatenate([rng.uniform(-math.pi, math.pi, 40), rng.uniform(-3000.0, 3000.0, 20)]):
        peri = rng.uniform(-math.pi, math.pi)
        c, s = G.true_longitude_cs(e, math.cos(peri), math.sin(peri), M, math.cos(M), math.sin(M))
        E = _kepler_reference(e, M)
        nu = 2.0 * math.atan2(math.sqrt(1 + e) * math.sin(E / 2), math.sqrt(1 - e) * math.cos(E / 2))
        # the reference's own error grows with |M| (its residual cancels two large angles)
        tol = 2e-14 * max(1.0, abs(M)) / (1.0 - e)
        assert abs(c - math.cos(peri + nu)) < tol and abs(s - math.sin(peri + nu)) < tol


def _random_orbits(n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        e = rng.choice([0.0, rng.uniform(0, 0.02), rng.uniform(0.1, 0.7)])  # 0: f = -0.0 in some draws
        w, raan, i = rng.uniform(0, 2 * math.pi), rng.uniform(0, 2 * math.pi), rng.uniform(0, 3.0)
        p = rng.uniform(1.05, 7.0) * (1 - e * e)
        yield (p, e * math.cos(w + raan), e * math.sin(w + raan), math.tan(i / 2) * math.cos(raan),
               math.tan(i / 2) * math.sin(raan), rng.uniform(-100.0, 100.0), rng.uniform(0.5, 1.0))


def _sensitivities_by_difference(p, f, g, h, k, L, m, umax, j2c, a_target, tof):
    # The definition: the rate with full thrust along each TNH axis less the rate without.
    x = np.array([p, f, g, h, k, L, m])
    base = state_derivative(x, np.zeros(3), "mee", "tnh", j2c, 0.0)
    out = np.empty((6, 3))
    for d in range(3):
        u = np.zeros(3)
        u[d] = umax
        r = state_derivative(x, u, "mee", "tnh", j2c, 0.0) - base
        one = 1.0 - f * f - g * g
        da = r[0] / one + 2.0 * p * (f * r[1] + g * r[2]) / one ** 2
        out[:, d] = np.array([da * 10.0 / a_target, *(10.0 * r[1:5]), r[5]]) * tof
    return out


def test_sensitivities_are_the_gauss_rates_by_difference_on_random_orbits():
    """gauss_rates (the thrust part of the Gauss equations, in closed form) equals the difference
    of two right-hand sides, to that difference's round-off; the structural zeros are exact."""
    umax, j2c, a_target, tof = 2e-4, 1.08e-3, 1.3, 500.0
    sens = np.empty((6, 3))
    for orbit in _random_orbits(40, 3):
        G.scaled_sensitivities(*orbit, umax, a_target, tof, sens)
        ref = _sensitivities_by_difference(*orbit, umax, j2c, a_target, tof)
        scale = np.abs(ref).max(axis=1, keepdims=True)
        np.testing.assert_allclose(sens / scale, ref / scale, rtol=0, atol=1e-9)
        assert sens[0, 1] == sens[0, 2] == 0.0 and np.all(sens[3:, :2] == 0.0)


def test_gramian_is_its_full_recomputation_on_random_orbits():
    """The Gramian and orbit average (samples rotated in mean anomaly, closed-form rates,
    structural zeros skipped) against their recomputation from the definition: Kepler's
    equation solved per sample, rates by difference of right-hand sides, all 25 entries."""
    umax, j2c, a_target, tof = 2e-4, 1.08e-3, 1.3, 500.0
    for orbit in _random_orbits(12, 5):
        p, f, g, h, k, L, m = orbit
        a = p / (1 - f * f - g * g)
        period = 2 * math.pi * a ** 1.5
        e, peri = math.hypot(f, g), math.atan2(g, f)
        M0 = _mean_longitude(f, g, L) - peri
        for revs in (0.3, 4.7):
            M, W = np.empty((5, 5)), np.empty((5, 5))
            G.guidance_gramian(p, f, g, h, k, L, m, umax, j2c, a_target, tof, revs * period, M, W, np.zeros(7))
            Mref, Wref = np.zeros((5, 5)), np.zeros((5, 5))

            def add(target, weight, Mq):
                E = _kepler_reference(e, Mq)
                nu = 2.0 * math.atan2(math.sqrt(1 + e) * math.sin(E / 2), math.sqrt(1 - e) * math.cos(E / 2))
                B = _sensitivities_by_difference(p, f, g, h, k, peri + nu, m, umax, j2c, a_target, tof)[:5]
                target += weight * B @ B.T

            for q in range(G.N_AVERAGE):
                add(Mref, 1.0 / G.N_AVERAGE, M0 + 2 * math.pi * q / G.N_AVERAGE)
            Wref += Mref * (math.floor(revs) * period / tof)
            frac = revs - math.floor(revs)
            for q in range(G.N_PARTIAL):
                add(Wref, frac * period / tof / G.N_PARTIAL, M0 + 2 * math.pi * frac * (q + 0.5) / G.N_PARTIAL)
            for got, ref in ((M, Mref), (W, Wref)):
                scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
                np.testing.assert_allclose(got / scale, ref / scale, rtol=0, atol=1e-9)


@pytest.mark.parametrize("e", [0.0, 0.005, 0.02, 0.05, 0.089, 0.2, 0.6])
def test_the_vectorised_samples_are_the_sample_by_sample_solve(e):
    """sample_longitudes (all samples at once below KEPLER_VECTOR_E, a fixed count of Halley
    steps) gives each sample's true_longitude_cs (Halley until its error bound is round-off)."""
    out = np.empty((2, G.SAMPLE_LANES))
    for M_first, spacing in ((0.3, 2 * math.pi / G.N_AVERAGE), (-2500.7, 0.05), (11.0, 0.4)):
        peri = 1.1
        G.sample_longitudes(e, math.cos(peri), math.sin(peri), M_first, spacing, G.N_AVERAGE, out)
        for q in range(G.N_AVERAGE):
            M = M_first + spacing * q
            c, s = G.true_longitude_cs(e, math.cos(peri), math.sin(peri), M, math.cos(M), math.sin(M))
            # the samples' mean-anomaly cosines come by rotation (a few ulp per step), the
            # reference's from M itself (M = M_first + q spacing rounded twice: 1e-12 at 2500 rad)
            tol = 1e-14 + 1e-15 * abs(M)
            assert abs(out[0, q] - c) < tol and abs(out[1, q] - s) < tol
