"""orbit_env.wrappers (Perturbation, PerturbationWrapper) and training.rl.residual (ResidualDDPWrapper)."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ddp_baseline
from orbit_env import ScenarioSampler
from orbit_env.envs import OrbitRaisingEnv
from training.experts.ddp_policy import DDPPolicy
from orbit_env.wrappers import Perturbation, PerturbationWrapper, rotate_perpendicular
from training.rl.residual import ResidualDDPWrapper


@pytest.fixture(scope="module")
def references(paper) -> list[ddp_baseline.DDPResult]:
    """Three references of distinct scenarios (the copies differ only in the nominal
    thrust, which the closed-loop policy does not use: no extra solves)."""
    scenario, res = paper
    others = [dataclasses.replace(res, scenario=scenario.replace(nominal_thrust_N=(t, 0.0, 0.0)))
              for t in (0.5, 0.55)]
    return [res, *others]


def run(env, policy=None, action=None, seed=0, options=None):
    """One episode; returns (observations, infos, total reward)."""
    obs, info = env.reset(seed=seed, options=options)
    observations, infos, total, done = [obs], [info], 0.0, False
    while not done:
        a = policy.predict(obs)[0] if policy is not None else action
        obs, reward, done, truncated, info = env.step(a)
        assert not truncated
        observations.append(obs)
        infos.append(info)
        total += reward
    return np.array(observations), infos, total


# ---------------------------------------------------------------------------- Perturbation
@pytest.mark.parametrize(
    "field, value, match",
    [
        ("thrust_magnitude_sigma", -0.1, r"thrust_magnitude_sigma must be in \[0, 1.0\]"),
        ("thrust_noise_sigma", 2.0, r"thrust_noise_sigma must be in \[0, 1.0\]"),
        ("pointing_sigma_deg", float("nan"), r"pointing_sigma_deg must be in \[0, 90.0\]"),
        ("initial_a_sigma_km", "1", "initial_a_sigma_km must be a number"),
        ("initial_e_sigma", 0.5, r"initial_e_sigma must be in \[0, 0.1\]"),
        ("initial_angle_sigma_deg", True, "initial_angle_sigma_deg must be a number"),
        ("missed_thrust_windows", 1.5, "missed_thrust_windows must be an integer >= 0"),
        ("missed_thrust_stages", -1, "missed_thrust_stages must be an integer >= 0"),
    ],
)
def test_perturbation_validation(field, value, match):
    with pytest.raises(ValueError, match=match):
        Perturbation(**{field: value})


def test_perturbation_windows_need_a_length():
    with pytest.raises(ValueError, match="missed_thrust_stages must be >= 1"):
        Perturbation(missed_thrust_windows=2)


def test_presets_and_round_trip():
    for name in Perturbation.PRESETS:
        p = Perturbation.preset(name)
        assert Perturbation.from_dict(p.to_dict()) == p
    assert Perturbation.preset("none") == Perturbation()
    everything = Perturbation.preset("all")
    assert everything.missed_thrust_windows > 0 and everything.pointing_sigma_deg > 0
    assert everything.disperses_initial_state
    with pytest.raises(ValueError, match="preset name must be one of"):
        Perturbation.preset("heavy")
    with pytest.raises(ValueError, match="unknown Perturbation field"):
        Perturbation.from_dict({"thrust_sigma": 0.1})


def test_missed_thrust_windows_are_contiguous():
    p = Perturbation(missed_thrust_windows=1, missed_thrust_stages=10)
    for seed in range(20):
        missed = p.draw_stages(600, np.random.default_rng(seed))["missed"]
        idx = np.flatnonzero(missed)
        assert len(idx) == 10 and idx[-1] - idx[0] == 9
    # windows longer than the episode cover it all
    long = Perturbation(missed_thrust_windows=1, missed_thrust_stages=50).draw_stages(20, np.random.default_rng(0))
    assert long["missed"].all()


def test_rotate_perpendicular_keeps_the_norm_and_turns_by_the_angle():
    rng = np.random.default_rng(0)
    for _ in range(50):
        u, axis, t = rng.normal(size=3), rng.normal(size=3), rng.uniform(-1.0, 1.0)
        v = rotate_perpendicular(u, axis, t)
        assert np.linalg.norm(v) == pytest.approx(np.linalg.norm(u), rel=1e-12)
        cos = np.dot(u, v) / np.dot(u, u)
        assert np.arccos(np.clip(cos, -1, 1)) == pytest.approx(abs(t), abs=1e-7)
    np.testing.assert_array_equal(rotate_perpendicular(np.zeros(3), np.ones(3), 0.3), np.zeros(3))
    u = np.array([1.0, 0.0, 0.0])  # axis parallel to u: another perpendicular axis is used
    assert np.dot(u, rotate_perpendicular(u, u, 0.2)) == pytest.approx(np.cos(0.2))


# ---------------------------------------------------------------------- PerturbationWrapper
def test_no_perturbation_is_transparent(paper):
    scenario, res = paper
    policy = DDPPolicy(res)
    bare = run(OrbitRaisingEnv(scenario), policy)
    wrapped = run(PerturbationWrapper(OrbitRaisingEnv(scenario)), policy)
    np.testing.assert_array_equal(bare[0], wrapped[0])
    assert bare[2] == wrapped[2]
    assert wrapped[1][0]["nominal_scenario"] == scenario
    assert not any(i["missed_thrust"] for i in wrapped[1][1:])


def test_perturbed_episodes_are_reproducible_by_seed(paper):
    scenario, res = paper
    env = PerturbationWrapper(OrbitRaisingEnv(scenario), Perturbation.preset("all"))
    policy = DDPPolicy(res)
    a, b, c = run(env, policy, seed=3), run(env, policy, seed=3), run(env, policy, seed=4)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[2] == b[2]
    assert not np.array_equal(a[0][-1], c[0][-1])
    # unseeded resets continue the stream reproducibly
    env.reset(seed=5)
    first = [env.reset()[1]["scenario"].initial for _ in range(2)]
    env.reset(seed=5)
    second = [env.reset()[1]["scenario"].initial for _ in range(2)]
    assert first == second and first[0] != first[1]


def test_missed_thrust_zeroes_the_executed_thrust(paper):
    scenario, res = paper
    p = Perturbation(missed_thrust_windows=2, missed_thrust_stages=7)
    env = PerturbationWrapper(OrbitRaisingEnv(scenario), p)
    _, infos, _ = run(env, DDPPolicy(res, "open_loop"), seed=1)
    missed = np.array([i["missed_thrust"] for i in infos[1:]])
    thrust = np.array([i["thrust_N"] for i in infos[1:]])
    assert 7 <= missed.sum() <= 14
    np.testing.assert_array_equal(thrust[missed], 0.0)
    np.testing.assert_allclose(thrust[~missed], res.thrust_N[~missed], rtol=1e-6, atol=1e-7)
    assert not infos[-1]["is_success"]


def test_thrust_errors_statistics(paper):
    scenario, res = paper
    thrust_cmd = res.thrust_N / scenario.u_max_N
    pointing = PerturbationWrapper(OrbitRaisingEnv(scenario), Perturbation(pointing_sigma_deg=2.0))
    _, infos, _ = run(pointing, DDPPolicy(res, "open_loop", dtype=np.float64), seed=0)
    executed = np.array([i["executed_action"] for i in infos[1:]])
    np.testing.assert_allclose(np.linalg.norm(executed, axis=1), np.linalg.norm(thrust_cmd, axis=1), rtol=1e-12)
    cos = np.sum(executed * thrust_cmd, axis=1) / np.sum(thrust_cmd**2, axis=1)
    angle_deg = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    # |N(0, 2 deg)|: rms 2 deg (600 draws: +-6 % at 1 sigma)
    assert np.sqrt(np.mean(angle_deg**2)) == pytest.approx(2.0, rel=0.2)

    magnitude = PerturbationWrapper(OrbitRaisingEnv(scenario), Perturbation(thrust_noise_sigma=0.05))
    _, infos, _ = run(magnitude, DDPPolicy(res, "open_loop", dtype=np.float64), seed=0)
    executed = np.array([i["executed_action"] for i in infos[1:]])
    ratio = np.linalg.norm(executed, axis=1) / np.linalg.norm(thrust_cmd, axis=1)
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.01)
    assert np.std(ratio) == pytest.approx(0.05, rel=0.2)
    # the same direction
    np.testing.assert_allclose(executed / ratio[:, None], thrust_cmd, rtol=1e-12, atol=1e-15)


def test_initial_dispersion_keeps_the_target(paper):
    scenario, _ = paper
    env = PerturbationWrapper(OrbitRaisingEnv(scenario), Perturbation.preset("dispersion"))
    custom = scenario.replace(nominal_thrust_N=(0.5, 0.0, 0.0))
    for options, nominal in ((None, scenario), ({"scenario": custom}, custom)):
        _, info = env.reset(seed=0, options=options)
        assert info["nominal_scenario"] == nominal
        run_scenario = info["scenario"]
        assert run_scenario.target == nominal.target
        assert run_scenario.initial != nominal.initial
        assert run_scenario == nominal.replace(initial=run_scenario.initial)
        assert abs(run_scenario.initial.a_km - nominal.initial.a_km) < 10.0
        assert env.unwrapped.scenario == run_scenario


def test_nominal_scenario_from_the_sampler(paper):
    env = PerturbationWrapper(OrbitRaisingEnv(sampler=ScenarioSampler()), Perturbation.preset("dispersion"))
    nominal = [env.reset(seed=s)[1]["nominal_scenario"] for s in (0, 0, 1)]
    assert nominal[0] == nominal[1] != nominal[2]
    assert nominal[0] != paper[0]


# ---------------------------------------------------------------------- ResidualDDPWrapper
def test_zero_residual_replays_the_closed_loop_policy(paper):
    scenario, res = paper
    env = ResidualDDPWrapper(OrbitRaisingEnv(scenario), [res])
    assert env.observation_space == gym.spaces.Box(-np.inf, np.inf, (19,), np.float32)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    obs, infos, total = run(env, action=np.zeros(3, dtype=np.float32))
    ref_obs, ref_infos, ref_total = run(OrbitRaisingEnv(scenario), DDPPolicy(res, "closed_loop"))
    np.testing.assert_array_equal(obs[:, :16], ref_obs)
    assert total == ref_total
    assert infos[-1]["cost_N2s"] == ref_infos[-1]["cost_N2s"] and infos[-1]["is_success"]
    policy = DDPPolicy(res)
    np.testing.assert_array_equal(obs[:, 16:], policy.predict(ref_obs)[0])
    np.testing.assert_array_equal(np.array([i["ddp_action"] for i in infos]), obs[:, 16:])
    assert infos[0]["reference"] is res


def test_constant_residual_changes_the_cost(paper):
    scenario, res = paper
    env = ResidualDDPWrapper(OrbitRaisingEnv(scenario), [res], residual_scale=0.1)
    _, infos, _ = run(env, action=np.array([1.0, 0.0, 0.0], dtype=np.float32))
    assert infos[-1]["cost_N2s"] > res.cost_N2s * 1.01
    first = infos[1]
    np.testing.assert_allclose(first["applied_action"], infos[0]["ddp_action"] + [0.1, 0.0, 0.0], rtol=1e-6)
    # the residual is clipped to [-1, 1] and the sum to the unit ball
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([50.0, 0.0, 0.0]))
    assert np.linalg.norm(info["applied_action"]) <= 1.0 + 1e-12
    big = ResidualDDPWrapper(OrbitRaisingEnv(scenario), [res], residual_scale=1.0)
    big.reset(seed=0)
    _, _, _, _, info = big.step(np.ones(3))
    assert np.linalg.norm(info["applied_action"]) == pytest.approx(1.0)


def test_references_drawn_reproducibly(paper, references):
    scenario, _ = paper
    env = ResidualDDPWrapper(OrbitRaisingEnv(scenario), references)

    def drawn(seed):
        _, info = env.reset(seed=seed)
        assert env.unwrapped.scenario == info["reference"].scenario
        return references.index(info["reference"])

    draws = [drawn(s) for s in range(12)]
    assert draws == [drawn(s) for s in range(12)]
    assert set(draws) == {0, 1, 2}
    # options["scenario"] picks the matching reference
    _, info = env.reset(options={"scenario": references[2].scenario})
    assert info["reference"] is references[2]
    with pytest.raises(ValueError, match="matches none"):
        env.reset(options={"scenario": scenario.replace(n_stages=300)})


def test_callable_references(paper, references):
    scenario, res = paper
    calls = []

    def lookup(s):
        calls.append(s)
        return next(r for r in references if r.scenario == s)

    env = ResidualDDPWrapper(OrbitRaisingEnv(scenario), lookup)
    _, info = env.reset(seed=0)
    assert calls == [scenario] and info["reference"] is res
    _, info = env.reset(options={"scenario": references[1].scenario})
    assert info["reference"] is references[1]
    with pytest.raises(ValueError, match="another scenario"):
        ResidualDDPWrapper(OrbitRaisingEnv(scenario), lambda s: res).reset(options={"scenario": references[1].scenario})


@pytest.mark.parametrize("scale", [0.0, -0.1, 1.5, float("nan"), "0.1"])
def test_invalid_residual_scale(paper, scale):
    with pytest.raises(ValueError, match="residual_scale"):
        ResidualDDPWrapper(OrbitRaisingEnv(paper[0]), [paper[1]], residual_scale=scale)


def test_invalid_references(paper):
    with pytest.raises(ValueError, match="non-empty"):
        ResidualDDPWrapper(OrbitRaisingEnv(paper[0]), [])
    with pytest.raises(ValueError, match=r"references\[0\]"):
        ResidualDDPWrapper(OrbitRaisingEnv(paper[0]), [paper[0]])


def test_evaluation_stack(paper, references):
    """ResidualDDPWrapper(PerturbationWrapper(env)): the scenario goes down, the initial
    orbit is dispersed, the feedback tracks the reference."""
    env = ResidualDDPWrapper(PerturbationWrapper(OrbitRaisingEnv(paper[0]), Perturbation.preset("dispersion")),
                             references)
    _obs, info = env.reset(seed=2)
    ref = info["reference"]
    assert info["nominal_scenario"] == ref.scenario
    assert info["scenario"].initial != ref.scenario.initial
    assert info["scenario"].target == ref.scenario.target
    _, infos, _ = run(env, action=np.zeros(3), seed=2)
    assert infos[-1]["is_success"]  # the closed loop absorbs the "dispersion" preset


def test_env_checkers_and_dummy_vec_env(paper, references):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    def make():
        return ResidualDDPWrapper(PerturbationWrapper(OrbitRaisingEnv(paper[0]), Perturbation.preset("all")),
                                  references)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the infinite-bounds and wrapped-env notices
        check_env(make(), skip_render_check=True)
        sb3_check_env(make())
    venv = DummyVecEnv([make, make])
    venv.seed(0)
    obs = venv.reset()
    assert obs.shape == (2, 19) and obs.dtype == np.float32
    dones = np.zeros(2, dtype=bool)
    for _ in range(paper[0].n_stages):
        obs, _rewards, dones, infos = venv.step(np.zeros((2, 3), dtype=np.float32))
    assert dones.all() and all("terminal_observation" in i for i in infos)
    assert np.isfinite(obs).all()
