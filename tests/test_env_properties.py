"""Property tests of the environment over random scenarios and random (finite) actions.

Whatever the orbit (altitudes up to 40 000 km, e up to 0.2, any inclination and angles),
engine (1 mN to 50 N) and actions (also far outside the action box), an episode gives
finite float32 observations and finite rewards, ends with a documented reason, and raises
nothing. The same seed replays the same episode.
"""

from __future__ import annotations

import math

import gymnasium as gym
import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import orbit_env
from orbit_env import KeplerianElements, Scenario, ScenarioSampler
from orbit_env.constants import R_EARTH_KM
from helpers import assert_same

pytestmark = pytest.mark.filterwarnings("error")

ENV_ID = orbit_env.ENV_ID
END_REASONS = {"final_time", "reentry", "escape", "non_finite_state", "singular_elements"}
SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

angles = st.floats(-1000.0, 1000.0)  # anywhere, not only in [0, 360)


@st.composite
def orbits(draw):
    a_km = R_EARTH_KM + draw(st.floats(200.0, 40000.0))
    e = draw(st.one_of(st.just(0.0), st.floats(0.0, 0.2)))
    assume(a_km * (1.0 - e) > R_EARTH_KM + 1.0)  # Scenario needs the pericentre above ground
    i_deg = draw(st.one_of(st.sampled_from([0.0, 90.0, 180.0]), st.floats(0.0, 180.0)))
    return KeplerianElements(a_km=a_km, e=e, i_deg=i_deg, raan_deg=draw(angles), argp_deg=draw(angles),
                             nu_deg=draw(angles))


@st.composite
def scenarios(draw):
    return Scenario(
        m0_kg=draw(st.floats(10.0, 2000.0)),
        isp_s=draw(st.floats(200.0, 5000.0)),
        tof_s=draw(st.floats(600.0, 2 * 86400.0)),
        n_stages=draw(st.integers(5, 20)),
        u_max_N=draw(st.floats(1e-3, 50.0)),
        j2=draw(st.booleans()),
        initial=draw(orbits()),
        target=draw(orbits()),
        n_substeps=draw(st.integers(1, 4)),
    )


def kepler_regular(orbit: KeplerianElements) -> bool:
    i = math.radians(orbit.i_deg)
    return orbit.e >= 1e-3 and min(i, math.pi - i) >= 1e-3


component = st.one_of(
    st.floats(-1.5, 1.5),  # the box and a bit beyond
    st.floats(-1e6, 1e6),
    st.floats(allow_nan=False, allow_infinity=False),  # any finite double, up to 1.8e308
)


def action_sequences(n):
    return hnp.arrays(np.float64, (n, 3), elements=component)


def _check_episode(env, actions, seed):
    obs, info = env.reset(seed=seed)
    assert obs.shape == (16,) and obs.dtype == np.float32 and np.all(np.isfinite(obs))
    assert np.all(np.isfinite(info["elements"]))
    trace = [obs]
    rewards = []
    for k, action in enumerate(actions):
        obs, reward, terminated, truncated, info = env.step(action)
        assert obs.shape == (16,) and obs.dtype == np.float32
        assert np.all(np.isfinite(obs)), (k, obs, info)
        assert isinstance(reward, float) and math.isfinite(reward), (k, reward, info)
        assert truncated is False
        assert np.all(np.isfinite(info["elements"])) and np.all(np.isfinite(info["thrust_N"]))
        assert np.linalg.norm(info["thrust_N"]) <= env.unwrapped.scenario.u_max_N * (1.0 + 1e-12)
        assert math.isfinite(info["cost_N2s"])
        trace.append(obs)
        rewards.append(reward)
        if terminated:
            assert info["end_reason"] in END_REASONS
            assert np.all(np.isfinite(info["terminal_error"]))
            assert isinstance(info["is_success"], bool)
            assert info["is_success"] is False or info["end_reason"] == "final_time"
            # The final time only after n_stages steps (an early end may coincide with it).
            assert k + 1 <= env.unwrapped.scenario.n_stages
            assert info["end_reason"] != "final_time" or k + 1 == env.unwrapped.scenario.n_stages
            break
        assert info["end_reason"] == "running"
    else:
        raise AssertionError("the episode outlived n_stages steps")
    return np.array(trace), np.array(rewards)


@SETTINGS
@given(scenario=scenarios(), elements=st.sampled_from(["mee", "kepler"]), data=st.data())
def test_random_episodes_stay_finite(scenario, elements, data):
    if elements == "kepler":
        assume(kepler_regular(scenario.initial) and kepler_regular(scenario.target))
    env = gym.make(ENV_ID, scenario=scenario, elements=elements)
    actions = data.draw(action_sequences(scenario.n_stages))
    _check_episode(env, actions, seed=0)


@SETTINGS
@given(scenario=scenarios(), seed=st.integers(0, 2**32 - 1), data=st.data())
def test_same_seed_same_episode(scenario, seed, data):
    sampler = ScenarioSampler(base=scenario)
    actions = data.draw(action_sequences(scenario.n_stages))
    obs_a, rew_a = _check_episode(gym.make(ENV_ID, sampler=sampler), actions, seed)
    obs_b, rew_b = _check_episode(gym.make(ENV_ID, sampler=sampler), actions, seed)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)


@settings(max_examples=100, deadline=None)
@given(scenario=scenarios(), data=st.data())
def test_vector_env_matches_single_env(scenario, data):
    n = scenario.n_stages + 3  # past the end: the autoreset step too
    actions = data.draw(hnp.arrays(np.float64, (n, 2, 3), elements=component))
    vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", scenario=scenario)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID, scenario=scenario)] * 2)
    assert_same(vec.reset(seed=0), sync.reset(seed=0))
    for k, action in enumerate(actions):
        out_v = vec.step(action)
        out_s = sync.step(action)
        assert_same(out_v, out_s, f"step {k}")  # observations, rewards, flags, infos and masks
        assert np.all(np.isfinite(out_v[0])) and np.all(np.isfinite(out_v[1]))
