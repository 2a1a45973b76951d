"""Front doors of the guidance policy, the scenario presets and the environments: values that
must be refused when given (with a ``ValueError`` naming what is wrong) and values that must be
taken, checked without training or solving anything."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import orbit_env
from orbit_env import Scenario, ScenarioSampler
from training.rl.config import TrainConfig
from training.rl.guidance_policy import CostateGuidancePolicy

ENV_ID = "orbit_env/OrbitRaising-v0"
SHORT = Scenario.paper(n_stages=60)
DAY_S = 86400.0

#: A minimal mode-"dagger" configuration; the test appends a key to its policy_kwargs table.
DAGGER_TOML = """config_version = 1
algo = "ppo"
mode = "dagger"
vec_env = "dummy"

[env]
observation = "guidance"

[normalize]
obs = false

[algo_kwargs.policy_kwargs]
net_arch = { pi = [8], vf = [8] }
"""


# ------------------------------------------------------------------ (a) configuration guards
@pytest.mark.parametrize("key, toml_value", [
    ("trust_radius", "-1.0"),
    ("trust_radius", "nan"),
    ("correction_bound", '"big"'),
    ("correction_fade", "2.0"),
])
def test_dagger_config_refuses_bad_guard_when_read(tmp_path, key, toml_value):
    """Reading the file (no reference is solved yet) refuses the value, naming the full key."""
    path = tmp_path / "c.toml"
    path.write_text(DAGGER_TOML + f"{key} = {toml_value}\n")
    with pytest.raises(ValueError, match=rf"algo_kwargs\.policy_kwargs\.{key}"):
        TrainConfig.load(path)


# ------------------------------------------------------------------ (b) preset bases
def test_eclipse_preset_keeps_its_shadow_under_a_scenario_base():
    """A Scenario base changes only the fields in which it differs from the paper case."""
    sampler = ScenarioSampler.preset("eclipse", base=Scenario.paper(tof_s=2 * DAY_S, n_stages=1200))
    drawn = sampler.sample(np.random.default_rng(0))
    assert drawn.shadow == "conical"
    assert drawn.shadow_smoothing_deg == 2.0
    assert (drawn.tof_s, drawn.n_stages) == (2 * DAY_S, 1200)
    assert drawn.epoch_utc.startswith("2025-")


def test_many_rev_keeps_its_flight_time_under_a_mapping_base():
    """A mapping base replaces only the fields it names."""
    base = ScenarioSampler.preset("many-rev", base={"n_stages": 1200}).base
    assert base.n_stages == 1200
    assert base.tof_s == 10 * DAY_S
    assert base.nominal_thrust_N == (0.2, 0.0, 0.0)


def test_mapping_base_can_set_a_preset_field_back():
    """A mapping turns the eclipse preset's shadow (and its smoothing) off; its epochs stay."""
    sampler = ScenarioSampler.preset("eclipse", base={"shadow": "none", "shadow_smoothing_deg": 0.0})
    assert (sampler.base.shadow, sampler.base.shadow_smoothing_deg) == ("none", 0.0)
    assert sampler.sample(np.random.default_rng(0)).epoch_utc.startswith("2025-")


def test_mapping_base_with_an_unknown_field_is_refused():
    with pytest.raises(ValueError, match=r"unknown Scenario field.*bogus"):
        ScenarioSampler.preset("many-rev", base={"bogus": 1})


# ------------------------------------------------------------------ (c) actions and seeds
BAD_ACTIONS = [["1", "0", "0"], [1j, 0, 0], np.array([1 + 0j, 0, 0]), None, [True, False, False]]


@pytest.mark.parametrize("action", BAD_ACTIONS, ids=["strings", "complex", "complex-array", "none", "bools"])
def test_env_refuses_actions_that_are_not_real_numbers(action):
    env = gym.make(ENV_ID, scenario=SHORT)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be real numbers"):
        env.step(action)


@pytest.mark.parametrize("action", BAD_ACTIONS[:3] + BAD_ACTIONS[4:], ids=["strings", "complex", "complex-array", "bools"])
def test_vector_env_refuses_actions_that_are_not_real_numbers(action):
    """The batched env runs the single env's action check on its ``(N, 3)`` batch."""
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", scenario=SHORT)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be real numbers"):
        venv.step(np.array([action, action]))


@pytest.mark.parametrize("seed", [True, np.bool_(False)])
def test_env_reset_refuses_a_bool_seed(seed):
    env = gym.make(ENV_ID, scenario=SHORT)
    with pytest.raises(ValueError, match=r"seed must be None or an integer >= 0"):
        env.reset(seed=seed)


@pytest.mark.parametrize("seed", [np.int64(3), np.uint32(3)])
def test_env_reset_takes_a_numpy_integer_seed_as_the_int(seed):
    env = gym.make(ENV_ID, sampler=ScenarioSampler())
    obs_np, info_np = env.reset(seed=seed)
    obs_int, info_int = env.reset(seed=3)
    np.testing.assert_array_equal(obs_np, obs_int)
    assert info_np["scenario"] == info_int["scenario"]


# ------------------------------------------------------------------ (d) guidance policy
def _guidance_env():
    return gym.make(orbit_env.GUIDANCE_ENV_ID, scenario=SHORT)


def _policy(**guards):
    env = _guidance_env()
    return CostateGuidancePolicy(env.observation_space, env.action_space, lambda _: 1e-4, **guards)


@pytest.mark.parametrize("fade", ["abc", math.nan, True])
def test_policy_refuses_a_correction_fade_that_is_not_a_fraction(fade):
    with pytest.raises(ValueError, match=r"correction_fade must be a number in \[0, 1\]"):
        _policy(correction_fade=fade)


@pytest.mark.parametrize("radius", [np.float32(0.5), np.float64(0.5)], ids=["float32", "float64"])
def test_policy_takes_a_numpy_trust_radius_as_a_float(radius):
    """The policy and its extractor hold a plain float (what its saved parameters record)."""
    policy = _policy(trust_radius=radius, correction_bound=radius)
    for holder in (policy, policy.mlp_extractor):
        assert type(holder.trust_radius) is float and holder.trust_radius == 0.5
        assert type(holder.correction_bound) is float and holder.correction_bound == 0.5


@pytest.mark.parametrize("bad", [math.nan, math.inf])
@pytest.mark.parametrize("batched", [False, True])
def test_guarded_policy_predict_refuses_a_non_finite_observation(bad, batched):
    obs, _ = _guidance_env().reset(seed=0)
    obs = obs.copy()
    obs[5] = bad
    if batched:
        obs = np.stack([obs, obs])
    policy = _policy(trust_radius=3.0, correction_bound=1.0)
    with pytest.raises(ValueError, match=r"observation must be finite.*\(at (5|\(0, 5\))"):
        policy.predict(obs, deterministic=True)


# ------------------------------------------------------------------ num_envs bound
@pytest.mark.parametrize("num_envs", [10**12, 65_537, 0])
def test_make_vec_refuses_num_envs_outside_the_bound(num_envs):
    with pytest.raises(ValueError, match=r"num_envs must be an integer in \[1, 65536\]"):
        gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point")


def test_make_vec_takes_max_num_envs():
    """The bound itself is allowed (building the env allocates only its buffers)."""
    from orbit_env.envs.vector import MAX_NUM_ENVS

    assert MAX_NUM_ENVS == 65_536
    assert gym.make_vec(ENV_ID, num_envs=MAX_NUM_ENVS).num_envs == MAX_NUM_ENVS


def test_batched_vec_env_refuses_num_envs_beyond_the_bound():
    """The SB3 batched env of training builds the native env, and so has its bound."""
    from training.rl.vec_env import BatchedVecEnv

    with pytest.raises(ValueError, match=r"num_envs must be an integer in \[1, 65536\]"):
        BatchedVecEnv(10**12)
