"""The native batched vector environment against copies of the single environment.

``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")`` must behave as a
``gymnasium.vector.SyncVectorEnv`` of single environments (both ``NEXT_STEP`` autoreset),
step by step and across episode ends, in its serial and in its multi-threaded kernel.
"""

from __future__ import annotations

from collections import Counter

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import orbit_env
from orbit_env import Scenario, ScenarioSampler
from orbit_env.envs import OrbitRaisingVectorEnv
from orbit_env.stage_map import PARALLEL_BATCH_THRESHOLD

pytestmark = pytest.mark.filterwarnings("error")

ENV_ID = orbit_env.ENV_ID
# Short episodes with a strong engine, so re-entry (early end) and the final time both
# happen within a few steps.
FAST = Scenario.paper(u_max_N=50.0, n_stages=8, tof_s=8 * 144.0)
RETRO = np.array([-1.0, 0.0, 0.0])  # re-enters FAST in 3 stages
GENTLE = np.array([0.6 / 50.0, 0.0, 0.0])  # flies FAST to the final time


def make_native(num_envs, **kwargs) -> OrbitRaisingVectorEnv:
    env = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    assert isinstance(env.unwrapped, OrbitRaisingVectorEnv)
    return env


def make_sync(num_envs, **kwargs) -> SyncVectorEnv:
    return SyncVectorEnv([lambda: gym.make(ENV_ID, **kwargs) for _ in range(num_envs)])


def _actions(n_steps, num_envs, seed=0):
    """Per-step actions: env 0 re-enters, env 1 flies gently, the rest random (some outside
    the box)."""
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1.5, 1.5, size=(n_steps, num_envs, 3))
    acts[:, :, 0] = np.abs(acts[:, :, 0])  # forward-ish: a mix of early and final-time ends
    acts[:, 0] = RETRO
    if num_envs > 1:
        acts[:, 1] = GENTLE
    return acts


def test_spaces_and_reset_shapes():
    env = make_native(3)
    assert env.num_envs == 3
    assert env.observation_space.shape == (3, 16) and env.action_space.shape == (3, 3)
    assert env.single_observation_space == gym.make(ENV_ID).observation_space
    assert env.single_action_space == gym.make(ENV_ID).action_space
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = env.reset(seed=0)
    assert obs.shape == (3, 16) and obs.dtype == np.float32
    assert info["elements"].shape == (3, 6) and info["cost_N2s"].shape == (3,)
    single, _ = gym.make(ENV_ID).reset(seed=0)
    for b in range(3):
        np.testing.assert_array_equal(obs[b], single)
    obs, rew, term, trunc, info = env.step(np.tile(GENTLE, (3, 1)))
    assert obs.shape == (3, 16) and rew.shape == (3,) and term.shape == (3,) and trunc.shape == (3,)
    assert not trunc.any()
    assert info["thrust_N"].shape == (3, 3) and info["end_reason"].shape == (3,)


@pytest.mark.parametrize("elements", ["mee", "kepler"])
def test_matches_sync_vector_env_across_episode_ends(elements):
    n_envs, n_steps = 3, 20
    native = make_native(n_envs, scenario=FAST, elements=elements)
    sync = make_sync(n_envs, scenario=FAST, elements=elements)
    assert sync.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs_n, info_n = native.reset(seed=0)
    obs_s, info_s = sync.reset(seed=0)
    np.testing.assert_array_equal(obs_n, obs_s)
    np.testing.assert_array_equal(info_n["elements"], info_s["elements"])
    first_obs = obs_s.copy()
    ended_before = np.zeros(n_envs, dtype=bool)
    n_ends = Counter()
    for k, action in enumerate(_actions(n_steps, n_envs)):
        obs_n, rew_n, term_n, trunc_n, info_n = native.step(action)
        obs_s, rew_s, term_s, trunc_s, info_s = sync.step(action)
        np.testing.assert_array_equal(obs_n, obs_s, err_msg=f"step {k}")
        np.testing.assert_array_equal(rew_n, rew_s, err_msg=f"step {k}")
        np.testing.assert_array_equal(term_n, term_s, err_msg=f"step {k}")
        np.testing.assert_array_equal(trunc_n, trunc_s)
        np.testing.assert_array_equal(info_n["cost_N2s"], info_s["cost_N2s"])
        np.testing.assert_array_equal(info_n["elements"], info_s["elements"])
        # sync: the sub-environments that stepped (not reset) report thrust_N
        stepped = info_s.get("_thrust_N", np.zeros(n_envs, bool))
        np.testing.assert_array_equal(stepped, ~ended_before)
        if stepped.any():
            np.testing.assert_array_equal(info_n["thrust_N"][stepped], info_s["thrust_N"][stepped])
            np.testing.assert_array_equal(info_n["end_reason"][stepped], info_s["end_reason"][stepped])
        assert np.all(info_n["thrust_N"][~stepped] == 0.0)
        assert np.all(info_n["end_reason"][~stepped] == "running")
        # Masks and the end-only entries.
        np.testing.assert_array_equal(info_n["_terminal_error"], term_s)
        np.testing.assert_array_equal(info_n["_is_success"], term_s)
        # (sync has the key only once some sub-environment reported it)
        np.testing.assert_array_equal(info_s.get("_terminal_error", np.zeros(n_envs, bool)), term_s)
        if term_s.any():
            np.testing.assert_array_equal(info_n["terminal_error"][term_s], info_s["terminal_error"][term_s])
            np.testing.assert_array_equal(info_n["is_success"][term_s], info_s["is_success"][term_s])
        assert np.all(np.isnan(info_n["terminal_error"][~term_s]))
        assert not info_n["is_success"][~term_s].any()
        # NEXT_STEP autoreset: the step after an end returns the first observation, reward 0.
        if ended_before.any():
            np.testing.assert_array_equal(obs_n[ended_before], first_obs[ended_before])
            assert np.all(rew_n[ended_before] == 0.0) and not term_n[ended_before].any()
            assert np.all(info_n["cost_N2s"][ended_before] == 0.0)
        for b in np.flatnonzero(term_n):
            n_ends[info_n["end_reason"][b]] += 1
        ended_before = term_n.copy()
    # The comparison covered an early end (re-entry; with Keplerian elements the retro
    # thrust first drives e through 0, the documented singular end) and the final time.
    early = "reentry" if elements == "mee" else "singular_elements"
    assert n_ends[early] >= 3 and n_ends["final_time"] >= 2


def test_native_obs_buffers_are_not_aliased():
    env = make_native(2, scenario=FAST)
    obs0, _ = env.reset(seed=0)
    keep = obs0.copy()
    obs1, _, _, _, info1 = env.step(np.tile(GENTLE, (2, 1)))
    elements1 = info1["elements"].copy()
    env.step(np.tile(GENTLE, (2, 1)))
    np.testing.assert_array_equal(obs0, keep)  # earlier returns are not overwritten
    np.testing.assert_array_equal(info1["elements"], elements1)


def test_parallel_kernel_matches_serial():
    n = 80
    assert n >= PARALLEL_BATCH_THRESHOLD
    par = make_native(n, scenario=FAST)
    ser = make_native(n, scenario=FAST)
    assert par.unwrapped._parallel is True
    ser.unwrapped._parallel = False  # force the serial kernel for the reference
    par.reset(seed=0)
    ser.reset(seed=0)
    ends = 0
    for action in _actions(14, n, seed=3):
        out_p = par.step(action)
        out_s = ser.step(action)
        for a, b in zip(out_p[:4], out_s[:4]):
            np.testing.assert_array_equal(a, b)
        for key in ("cost_N2s", "elements", "thrust_N", "end_reason", "is_success", "_terminal_error"):
            np.testing.assert_array_equal(out_p[4][key], out_s[4][key])
        np.testing.assert_array_equal(out_p[4]["terminal_error"], out_s[4]["terminal_error"])  # NaN == NaN
        ends += int(out_p[2].sum())
    assert ends > n  # every spacecraft ended at least once, some twice


def test_parallel_kernel_matches_single_env():
    n = 70
    vec = make_native(n, scenario=FAST)
    vec.reset(seed=0)
    singles = [gym.make(ENV_ID, scenario=FAST) for _ in (0, 1, 2)]
    columns = [0, 1, n - 1]
    for env in singles:
        env.reset(seed=0)
    for action in _actions(FAST.n_stages, n, seed=5):
        obs, rew, term, _, _ = vec.step(action)
        for env, b in zip(singles, columns):
            if env.unwrapped._done:
                continue
            o, r, t, _, _ = env.step(action[b])
            np.testing.assert_array_equal(obs[b], o)
            assert rew[b] == r and term[b] == t


def test_sampler_draws_per_sub_env_and_on_autoreset():
    sampler = ScenarioSampler(base=Scenario.paper(n_stages=3))
    env = make_native(3, sampler=sampler)
    other = make_native(3, sampler=sampler)
    obs, _ = env.reset(seed=11)
    obs2, _ = other.reset(seed=11)
    np.testing.assert_array_equal(obs, obs2)
    first = list(env.unwrapped.scenarios)
    assert len({s.initial for s in first}) == 3  # each sub-environment its own draw
    action = np.tile([0.4, 0.0, 0.0], (3, 1))
    for _ in range(3):
        _, _, term, _, _ = env.step(action)
        other.step(action)
    assert term.all()
    obs, rew, term, _, _ = env.step(action)  # the autoreset step
    obs2, *_ = other.step(action)
    np.testing.assert_array_equal(obs, obs2)
    assert not term.any() and np.all(rew == 0.0) and np.all(obs[:, 15] == 1.0)
    again = env.unwrapped.scenarios
    assert all(a.initial != b.initial for a, b in zip(first, again))  # new draws
    assert again == other.unwrapped.scenarios


def test_reset_options_and_errors():
    env = make_native(2, scenario=FAST)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 3)))
    s = FAST.replace(initial=FAST.initial.__class__(**{**FAST.initial.__dict__, "a_km": 7100.0}))
    obs, _ = env.reset(seed=0, options={"scenario": s})
    single, _ = gym.make(ENV_ID, scenario=s).reset()
    np.testing.assert_array_equal(obs[0], single)
    np.testing.assert_array_equal(obs[1], single)
    with pytest.raises(ValueError, match="scenario"):
        env.reset(options={"seed": 1})
    with pytest.raises(ValueError, match="n_substeps"):
        env.reset(options={"scenario": s.replace(n_substeps=2)})
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
    for bad in ({"num_envs": 0}, {"num_envs": 2, "render_mode": "rgb_array"},
                {"num_envs": 2, "terminal_weight": -1.0}, {"num_envs": 2, "elements": "rv"}):
        with pytest.raises(ValueError):
            OrbitRaisingVectorEnv(**bad)


def test_sync_vector_env_runs_full_episodes():
    env = make_sync(2, scenario=FAST)
    env.reset(seed=0)
    for k in range(FAST.n_stages):
        obs, rew, term, trunc, info = env.step(np.tile(GENTLE, (2, 1)))
        assert obs.shape == (2, 16) and np.all(np.isfinite(obs))
        assert term.all() == (k == FAST.n_stages - 1)
    assert list(info["end_reason"]) == ["final_time", "final_time"]


@pytest.mark.parametrize("kind", ["dummy", "subproc"])
def test_sb3_vec_envs(kind):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    kwargs = {"vec_env_cls": DummyVecEnv}
    if kind == "subproc":
        kwargs = {"vec_env_cls": SubprocVecEnv, "vec_env_kwargs": {"start_method": "fork"}}
    venv = make_vec_env(lambda: gym.make(ENV_ID, scenario=FAST), n_envs=2, seed=0, **kwargs)
    try:
        obs = venv.reset()
        assert obs.shape == (2, 16)
        ref = gym.make(ENV_ID, scenario=FAST)
        ref_obs, _ = ref.reset(seed=0)
        np.testing.assert_array_equal(obs[0], ref_obs)
        for k in range(FAST.n_stages + 2):
            obs, rewards, dones, infos = venv.step(np.tile(GENTLE, (2, 1)))
            assert obs.shape == (2, 16) and rewards.shape == (2,)
            assert dones.all() == (k == FAST.n_stages - 1) and dones.any() == dones.all()
            if k < FAST.n_stages:
                _, r, _, _, _ = ref.step(GENTLE)
                assert rewards[0] == pytest.approx(r, rel=1e-6)  # SB3 stores rewards as float32
            if dones.all():
                for info in infos:
                    assert info["terminal_observation"][15] == 0.0  # the episode's last obs
                    assert info["end_reason"] == "final_time"
                assert np.all(obs[:, 15] == 1.0)  # SB3 resets at once
    finally:
        venv.close()


@pytest.mark.parametrize("num_envs", [2, 64])
def test_blown_up_state_in_a_batch(num_envs):
    """A spacecraft whose state blows up (see tests/test_env.py) ends as non-finite in the
    serial and in the threaded kernel, without disturbing the others."""
    from test_env import RETROGRADE_EQUATORIAL

    env = make_native(num_envs, scenario=RETROGRADE_EQUATORIAL[0])
    obs0, _ = env.reset(seed=0)
    actions = np.zeros((num_envs, 3))
    actions[0] = 1.0  # only the first one thrusts out of plane
    obs, rew, term, _, info = env.step(actions)
    assert term[0] and info["end_reason"][0] == "non_finite_state"
    np.testing.assert_array_equal(obs[0], obs0[0])
    assert not term[1:].any() and np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
