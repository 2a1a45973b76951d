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

from helpers import FAST, GENTLE, RETRO, assert_same, mixed_actions

pytestmark = pytest.mark.filterwarnings("error")

ENV_ID = orbit_env.ENV_ID


def make_native(num_envs, **kwargs) -> OrbitRaisingVectorEnv:
    env = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    assert isinstance(env.unwrapped, OrbitRaisingVectorEnv)
    return env


def make_sync(num_envs, **kwargs) -> SyncVectorEnv:
    return SyncVectorEnv([lambda: gym.make(ENV_ID, **kwargs) for _ in range(num_envs)])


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


def make_pair(num_envs, autoreset_mode=AutoresetMode.NEXT_STEP, **kwargs):
    """The native vector env and ``SyncVectorEnv`` of single envs, both from ``make_vec``."""
    native = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                          autoreset_mode=autoreset_mode, **kwargs)
    sync = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": autoreset_mode}, **kwargs)
    assert isinstance(native.unwrapped, OrbitRaisingVectorEnv) and isinstance(sync, SyncVectorEnv)
    assert native.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"] == autoreset_mode
    return native, sync


def run_side_by_side(native, sync, actions, seed):
    """Steps both with the same actions; every output equal. Returns the end reasons seen
    and the number of truncations."""
    assert_same(native.reset(seed=seed), sync.reset(seed=seed), "reset")
    ends, truncations = Counter(), 0
    for k, action in enumerate(actions):
        out_n, out_s = native.step(action), sync.step(action)
        assert_same(out_n, out_s, f"step {k}")
        info = out_s[4].get("final_info", out_s[4])
        for b in np.flatnonzero(out_s[2]):
            ends[info["end_reason"][b]] += 1
        truncations += int(out_s[3].sum())
    return ends, truncations


@pytest.mark.parametrize("elements, max_episode_steps", [("mee", None), ("kepler", None), ("mee", 6), ("mee", 8)])
def test_matches_sync_vector_env_across_episode_ends(elements, max_episode_steps):
    native, sync = make_pair(3, scenario=FAST, elements=elements, max_episode_steps=max_episode_steps)
    ends, truncations = run_side_by_side(native, sync, mixed_actions(24, 3), seed=0)
    # The comparison covered an early end (re-entry; with Keplerian elements the retro
    # thrust first drives e through 0, the documented singular end), the final time and
    # truncations: before the final time (limit 6) or at the same step (limit 8 = n_stages).
    early = "reentry" if elements == "mee" else "singular_elements"
    assert ends[early] >= 3
    if max_episode_steps is None:
        assert ends["final_time"] >= 2 and truncations == 0
    elif max_episode_steps < FAST.n_stages:
        assert ends["final_time"] == 0 and truncations >= 3
    else:
        assert ends["final_time"] >= 2 and truncations >= 2


def test_guidance_observation_matches_sync_vector_env():
    """``orbit_env/OrbitRaisingGuidance-v0`` (registered kwargs: the guidance observation)."""
    native = gym.make_vec(orbit_env.GUIDANCE_ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                          scenario=FAST, max_episode_steps=6)
    sync = gym.make_vec(orbit_env.GUIDANCE_ENV_ID, num_envs=3, vectorization_mode="sync", scenario=FAST,
                        max_episode_steps=6)
    assert native.single_observation_space == sync.single_observation_space
    assert native.single_observation_space.shape[0] > 16
    ends, truncations = run_side_by_side(native, sync, mixed_actions(16, 3), seed=1)
    assert ends["reentry"] >= 2 and truncations >= 2


@pytest.mark.parametrize("max_episode_steps", [None, 2])
def test_matches_sync_vector_env_same_step_autoreset(max_episode_steps):
    native, sync = make_pair(3, AutoresetMode.SAME_STEP, scenario=FAST, max_episode_steps=max_episode_steps)
    ends, truncations = run_side_by_side(native, sync, mixed_actions(20, 3, seed=1), seed=4)
    assert sum(ends.values()) + truncations >= 6


@pytest.mark.parametrize("autoreset_mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_sampler_scenarios_match_sync_vector_env(autoreset_mode):
    """Sub-environment i is seeded with seed + i and draws its own scenarios, at reset and
    at every autoreset, as the i-th single environment does."""
    sampler = ScenarioSampler(base=FAST)
    native, sync = make_pair(3, autoreset_mode, sampler=sampler, max_episode_steps=5)
    ends, truncations = run_side_by_side(native, sync, mixed_actions(22, 3, seed=2), seed=123)
    assert sum(ends.values()) >= 3 and truncations >= 3
    drawn = native.unwrapped.scenarios
    assert len({s.initial for s in drawn}) == 3  # each sub-environment its own draws
    assert drawn == [env.unwrapped.scenario for env in sync.envs]
    # Reseeding reproduces the first draws.
    assert_same(native.reset(seed=123), sync.reset(seed=123))


def test_reset_seeds_masks_and_options_match_sync_vector_env():
    native, sync = make_pair(3, scenario=FAST, sampler=ScenarioSampler(base=FAST))
    assert_same(native.reset(seed=[7, None, 9])[1]["_scenario"], np.ones(3, bool))
    sync.reset(seed=[7, None, 9])
    a = mixed_actions(4, 3, seed=6)
    for action in a:
        native.step(action), sync.step(action)
    mask = np.array([False, True, False])
    # reset_mask: only sub-environment 1 is reset (with seed 11 + 1), the others keep going.
    assert_same(native.reset(seed=11, options={"reset_mask": mask}),
                sync.reset(seed=11, options={"reset_mask": mask.copy()}))
    seeded = np.array([True, False, True])
    out_n = native.reset(seed=[5, None, 6], options={"reset_mask": seeded})
    assert_same(out_n, sync.reset(seed=[5, None, 6], options={"reset_mask": seeded.copy()}))
    assert out_n[1]["_scenario"].tolist() == [True, False, True]
    for k, action in enumerate(mixed_actions(10, 3, seed=8)):
        assert_same(native.step(action), sync.step(action), f"step {k}")
    # options["scenario"] runs that scenario in every sub-environment.
    s = FAST.replace(initial=FAST.initial.__class__(**{**FAST.initial.__dict__, "a_km": 7100.0}))
    assert_same(native.reset(seed=0, options={"scenario": s}), sync.reset(seed=0, options={"scenario": s}))
    assert native.unwrapped.scenarios == [s] * 3


@pytest.mark.parametrize("options", [{"scenario": None}, {"scenario": "paper"}, {"seed": 1},
                                     {"scenario": Scenario.paper(n_stages=8, tof_s=8 * 144.0)}])
def test_refuses_what_the_single_env_refuses(options):
    native, sync = make_pair(2, scenario=FAST)
    single = gym.make(ENV_ID, scenario=FAST)
    if "scenario" in options and isinstance(options["scenario"], Scenario):
        options = {"scenario": options["scenario"].replace(u_max_N=None)}
    for env in (single, sync, native):
        with pytest.raises(ValueError):
            env.reset(options=options)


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
    par = make_native(n, scenario=FAST, parallel=True)
    ser = make_native(n, scenario=FAST)
    assert par.unwrapped._parallel is True and ser.unwrapped._parallel is False  # serial by default
    assert_same(par.reset(seed=0), ser.reset(seed=0))
    ends = 0
    for k, action in enumerate(mixed_actions(14, n, seed=3)):
        out_p = par.step(action)
        assert_same(out_p, ser.step(action), f"step {k}")
        ends += int(out_p[2].sum())
    assert ends > n  # every spacecraft ended at least once, some twice


def test_parallel_kernel_matches_single_env():
    n = 70
    vec = make_native(n, scenario=FAST, parallel=True)
    vec.reset(seed=0)
    singles = [gym.make(ENV_ID, scenario=FAST) for _ in (0, 1, 2)]
    columns = [0, 1, n - 1]
    for env in singles:
        env.reset(seed=0)
    for action in mixed_actions(FAST.n_stages, n, seed=5):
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
    from helpers import RETROGRADE_EQUATORIAL

    env = make_native(num_envs, scenario=RETROGRADE_EQUATORIAL[0])
    obs0, _ = env.reset(seed=0)
    actions = np.zeros((num_envs, 3))
    actions[0] = 1.0  # only the first one thrusts out of plane
    obs, rew, term, _, info = env.step(actions)
    assert term[0] and info["end_reason"][0] == "non_finite_state"
    np.testing.assert_array_equal(obs[0], obs0[0])
    assert not term[1:].any() and np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))


def test_states_and_end_codes_for_batched_rollouts():
    """What a batched rollout reads: each spacecraft's state (a copy) and the end codes
    beside the end reasons."""
    from orbit_env.envs import kernels as K
    from orbit_env.envs.episode import episode_setup

    env = OrbitRaisingVectorEnv(2, scenario=FAST)
    env.reset(seed=0)
    states = env.states()
    np.testing.assert_array_equal(states[0], episode_setup(FAST, env.options)[0])
    states[:] = 0.0
    assert np.all(env.states()[:, 0] > 0.0)  # a copy
    for _ in range(FAST.n_stages):
        step = env.step_arrays(np.stack([RETRO, GENTLE]))
        assert [K.END_REASONS[c] for c in step.end_code] == list(step.end_reason)
        if step.terminated[0]:
            break
    assert step.terminated[0] and step.end_code[0] != K.RUNNING


@pytest.mark.parametrize("seed, message", [
    (1.5, r"seed must be None, an integer >= 0 or a list of num_envs=2 such seeds, got 1.5 \(float\)"),
    ("7", r"seed must be None, an integer >= 0 or a list of num_envs=2 such seeds, got '7' \(str\)"),
    (True, r"got True \(bool\)"),
    (-3, r"seed must be an integer >= 0, got -3"),
    ([1, 2, 3], r"a list of num_envs=2 seeds, got a list of 3"),
    ([1, -1], r"seed\[1\] must be None or an integer >= 0, got -1"),
    ([1, 2.0], r"seed\[1\] must be None or an integer >= 0, got 2.0"),
])
def test_bad_reset_seeds_say_what_is_wrong(seed, message):
    native = make_native(2, scenario=FAST)
    with pytest.raises(ValueError, match=message):
        native.reset(seed=seed)
    native.reset(seed=np.int64(3))  # numpy integers are integers
    native.reset(seed=[np.int64(1), None])
