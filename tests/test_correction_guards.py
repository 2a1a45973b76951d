"""The guards of the guidance actor's learned correction: the input trust gate and the bound
relative to the law (training/rl/guidance_policy.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import orbit_env
from orbit_env import Scenario
from training.rl.guidance_policy import MULTIPLIER_INPUTS, CostateGuidancePolicy

SHORT = Scenario.paper().replace(n_stages=60)


def _env():
    return gym.make(orbit_env.GUIDANCE_ENV_ID, scenario=SHORT)


def _observations(n=30, seed=0):
    env = _env()
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(seed)
    for _ in range(n - 1):
        obs, *_ = env.step(rng.uniform(-1, 1, 3))
        out.append(obs)
    return np.array(out)


def _policy(**guards):
    env = _env()
    th.manual_seed(0)
    policy = CostateGuidancePolicy(env.observation_space, env.action_space, lambda _: 1e-4, **guards)
    last = policy.mlp_extractor.multiplier_net[-1]
    with th.no_grad():  # a large, input-dependent correction (trained nets start at zero)
        last.weight.normal_(0.0, 3.0)
        last.bias.normal_(0.0, 3.0)
    return policy


def _multipliers(policy, obs):
    with th.no_grad():
        return policy.mlp_extractor.multipliers(th.as_tensor(obs)).numpy().astype(np.float64)


def test_bound_keeps_the_correction_within_c_times_the_law():
    obs = _observations()
    law = obs[:, 48:54].astype(np.float64)
    free = _multipliers(_policy(), obs) - law
    ratio = np.linalg.norm(free, axis=1) / np.linalg.norm(law, axis=1)
    for c in (0.5 * ratio.min(), np.median(ratio), 2.0 * ratio.max()):
        corr = _multipliers(_policy(correction_bound=c), obs) - law
        size = np.linalg.norm(corr, axis=1)
        np.testing.assert_array_less(size, c * np.linalg.norm(law, axis=1) * (1 + 1e-5))
        small, large = ratio <= c * (1 - 1e-4), ratio >= 2 * c * (1 + 1e-4)
        # within the bound the correction is the network's; twice beyond it, none is left
        np.testing.assert_allclose(corr[small], free[small], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(corr[large], 0.0, atol=1e-6)
        assert small.any() or large.any()


def test_gate_keeps_the_correction_in_range_and_is_the_law_outside():
    obs = _observations()
    law = obs[:, 48:54].astype(np.float64)
    gated, free = _policy(trust_radius=3.0), _policy()
    gated.set_input_normalization(obs)
    free.set_input_normalization(obs)
    z = (obs[:, MULTIPLIER_INPUTS] - obs[:, MULTIPLIER_INPUTS].mean(0)) / np.maximum(obs[:, MULTIPLIER_INPUTS].std(0), 1e-6)
    inside = np.abs(z).max(axis=1) < 2.9
    assert inside.any()
    np.testing.assert_allclose(_multipliers(gated, obs[inside]), _multipliers(free, obs[inside]), rtol=1e-6, atol=1e-7)
    far = obs.copy()
    far[:, 7] = obs[:, 7] + 100.0 * obs[:, MULTIPLIER_INPUTS].std(0)[MULTIPLIER_INPUTS.index(7)]  # 100 sigma off in a
    np.testing.assert_array_equal(_multipliers(gated, far), far[:, 48:54].astype(np.float32).astype(np.float64))
    assert not np.allclose(_multipliers(free, far), law)


def test_guards_survive_save_and_load(tmp_path):
    from stable_baselines3 import PPO

    env = _env()
    model = PPO(CostateGuidancePolicy, env, n_steps=8, batch_size=8, device="cpu",
                policy_kwargs={"trust_radius": 3.0, "correction_bound": 0.25})
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    ext = loaded.policy.mlp_extractor
    assert (ext.trust_radius, ext.correction_bound) == (3.0, 0.25)


@pytest.mark.parametrize("field", ["trust_radius", "correction_bound"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), True, "3"])
def test_bad_guards_are_refused(field, value):
    env = _env()
    with pytest.raises(ValueError, match=f"{field} must be a finite number > 0 or None"):
        CostateGuidancePolicy(env.observation_space, env.action_space, lambda _: 1e-4, **{field: value})


def _outside_every_preset():
    """Two transfers no preset draws: 30 days (18,000 stages, about 300 revolutions) and a
    24 h raise at i = 175 deg."""
    from orbit_env import ScenarioSampler

    rng = np.random.default_rng(77)
    long = ScenarioSampler.preset("many-rev", base=Scenario.paper(tof_s=30 * 86400.0, n_stages=18000,
                                                                 nominal_thrust_N=(0.1, 0.0, 0.0)),
                                  target_altitude_km=(4500.0, 5500.0))
    retro = ScenarioSampler.preset("wide-leo", initial_i_deg=(174.5, 175.5), delta_i_deg=(-0.5, 0.5),
                                   circular_fraction=0.0, equatorial_fraction=0.0)
    return [long.sample(rng), retro.sample(rng)]


def test_shipped_guarded_policy_flies_the_law_outside_every_preset():
    # the unguarded clone blows up on both (a overshoots, the episode ends early); guarded, the
    # policy is the law there: the same decisions and the same cost to far below what any
    # correction changes (the learned correction moves costs by tenths of a per cent)
    from stable_baselines3 import PPO

    from orbit_env.envs import EpisodeOptions
    from orbit_env.score import score_error
    from training.baselines.linear_guidance import law_actions
    from training.imitation.rollout import rollout
    from training.rl.packaged import resolve_model

    options = EpisodeOptions(observation="guidance")

    def flown(model):
        def act(obs, steps, x):
            with th.no_grad():
                return model.policy.mean_actions(th.as_tensor(obs)).numpy()
        return act

    guarded = PPO.load(resolve_model("ppo_dagger_guarded") / "model.zip", device="cpu")
    unguarded = PPO.load(resolve_model("ppo_dagger") / "model.zip", device="cpu")
    for scenario in _outside_every_preset():
        law = rollout(lambda obs, steps, x: law_actions(obs), [scenario], options)
        assert law.success[0]
        tol = options.tolerance_array
        margin = 1.0 - np.max(score_error(law.terminal_error + scenario.target.as_array(),
                                          scenario.target.as_array()) / tol)
        assert margin > 0.01  # far from a decision round-off could flip
        got = rollout(flown(guarded), [scenario], options)
        assert got.success[0]
        assert got.cost_N2s[0] == pytest.approx(law.cost_N2s[0], rel=1e-4)
        assert not rollout(flown(unguarded), [scenario], options).success[0]
