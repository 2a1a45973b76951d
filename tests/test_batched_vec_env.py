"""``training.rl.vec_env.BatchedVecEnv`` against SB3's ``DummyVecEnv`` of the single env.

Both are stepped side by side with the same seeds and actions over several episodes
(early ends, the final time, step limits, sampled scenarios): observations, rewards, dones,
every info entry (``terminal_observation``, ``TimeLimit.truncated`` included) and the reset
infos must be equal.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import register, registry
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

import orbit_env
from orbit_env import ScenarioSampler
from helpers import FAST, assert_same, mixed_actions
from training.rl.vec_env import BatchedVecEnv

ENV_ID = orbit_env.ENV_ID
# A second id on the same entry points with registered default kwargs, as further versions
# of the environment are registered.
OTHER_ID = "orbit_env/OrbitRaisingBatchedTest-v0"
if OTHER_ID not in registry:
    register(id=OTHER_ID, entry_point="orbit_env.envs.orbit_raising:OrbitRaisingEnv",
             vector_entry_point="orbit_env.envs.vector:OrbitRaisingVectorEnv",
             kwargs={"scenario": FAST, "elements": "kepler", "rendezvous": False})


def make_pair(num_envs, env_id=ENV_ID, seed=0, **kwargs):
    batched = BatchedVecEnv(num_envs, env_id, **kwargs)
    dummy = DummyVecEnv([lambda: gym.make(env_id, **kwargs) for _ in range(num_envs)])
    batched.seed(seed)
    dummy.seed(seed)
    return batched, dummy


def run_side_by_side(batched, dummy, actions):
    """Every output equal; returns (episode ends, truncations) seen."""
    assert_same(batched.reset(), dummy.reset(), "reset")
    assert_same(batched.reset_infos, dummy.reset_infos, "reset_infos")
    ends = truncations = 0
    for k, action in enumerate(actions.astype(np.float32)):  # SB3 passes float32 actions
        out_b, out_d = batched.step(action), dummy.step(action)
        assert_same(out_b[:3], out_d[:3], f"step {k}")
        assert len(out_b[3]) == len(out_d[3])
        for j, (ib, id_) in enumerate(zip(out_b[3], out_d[3])):
            assert_same(ib, id_, f"step {k} info {j}")
        assert_same(batched.reset_infos, dummy.reset_infos, f"step {k} reset_infos")
        ends += int(out_d[2].sum())
        truncations += sum(info["TimeLimit.truncated"] for info in out_d[3])
    return ends, truncations


@pytest.mark.parametrize("kwargs", [
    {"scenario": FAST},
    {"scenario": FAST, "elements": "kepler", "max_episode_steps": 6},
    {"scenario": FAST, "max_episode_steps": FAST.n_stages},  # truncated and terminated at once
    {"sampler": ScenarioSampler(base=FAST), "max_episode_steps": 5},
])
def test_matches_dummy_vec_env(kwargs):
    batched, dummy = make_pair(3, seed=17, **kwargs)
    assert batched.observation_space == dummy.observation_space
    assert batched.action_space == dummy.action_space
    ends, truncations = run_side_by_side(batched, dummy, mixed_actions(22, 3, seed=4))
    assert ends >= 6
    # TimeLimit.truncated: the limit cut the episode before it terminated
    assert (truncations > 0) == (kwargs.get("max_episode_steps", FAST.n_stages) < FAST.n_stages)
    # The same scenarios (sampler draws) in every environment.
    assert batched.get_attr("scenario") == dummy.get_attr("scenario")
    assert batched.get_attr("cost_scale_N2s") == dummy.get_attr("cost_scale_N2s")
    # reseeding: the next reset repeats the first
    batched.seed(17)
    dummy.seed(17)
    assert_same(batched.reset(), dummy.reset())


def test_registered_kwargs_and_spaces_come_from_the_env():
    batched, dummy = make_pair(2, env_id=OTHER_ID, seed=3)
    native = batched.venv_native
    assert native.options.elements == "kepler" and native.options.rendezvous is False
    assert batched.observation_space == gym.make(OTHER_ID).observation_space
    run_side_by_side(batched, dummy, mixed_actions(12, 2, seed=5))


def test_guidance_env_id():
    batched, dummy = make_pair(2, env_id=orbit_env.GUIDANCE_ENV_ID, seed=5, scenario=FAST)
    assert batched.observation_space == dummy.observation_space
    assert batched.observation_space.shape[0] > 16
    assert run_side_by_side(batched, dummy, mixed_actions(12, 2, seed=3))[0] >= 2


def test_set_options_seeds_and_attributes():
    s = FAST.replace(initial=FAST.initial.__class__(**{**FAST.initial.__dict__, "a_km": 7100.0}))
    batched, dummy = make_pair(2, scenario=FAST, sampler=ScenarioSampler(base=FAST))
    for venv in (batched, dummy):
        venv.set_options([{"scenario": s}, {}])
    run_side_by_side(batched, dummy, mixed_actions(10, 2, seed=7))
    assert batched.get_attr("scenario", indices=[0]) != [s]  # autoresets draw again
    assert batched.get_attr("render_mode") == [None, None]
    assert batched.env_method("get_wrapper_attr", "scenario") == batched.get_attr("scenario")
    assert batched.env_method("has_wrapper_attr", "sampler") == [True, True]
    assert batched.env_is_wrapped(gym.Wrapper) == [False, False]
    batched.set_attr("sampler", None)
    assert batched.venv_native.sampler is None
    with pytest.raises(ValueError, match="every env"):
        batched.set_attr("sampler", None, indices=[0])
    with pytest.raises(ValueError, match="per environment"):
        batched.set_attr("scenario", s)
    with pytest.raises(AttributeError, match="get_wrapper_attr"):
        batched.env_method("reset")
    batched.set_options({"scenario": None})
    with pytest.raises(ValueError, match="scenario"):
        batched.reset()


@pytest.mark.parametrize("bad, match", [
    ({"num_envs": 0}, "num_envs"), ({"num_envs": 2, "autoreset_mode": "same_step"}, "autoreset_mode"),
    ({"num_envs": 2, "env_id": "CartPole-v1"}, "vector entry point"),
    ({"num_envs": 2, "max_episode_steps": 0}, "max_episode_steps"),
])
def test_refuses_bad_arguments(bad, match):
    with pytest.raises((ValueError, gym.error.Error), match=match):
        BatchedVecEnv(**bad)


def test_vec_monitor_and_vec_normalize_match_dummy_vec_env():
    batched, dummy = make_pair(3, scenario=FAST, seed=2)
    wrapped = [VecNormalize(VecMonitor(v), gamma=0.9) for v in (batched, dummy)]
    assert_same(wrapped[0].reset(), wrapped[1].reset())
    episodes = 0
    for k, action in enumerate(mixed_actions(20, 3, seed=9).astype(np.float32)):
        (ob, rb, db, ib), (od, rd, dd, id_) = wrapped[0].step(action), wrapped[1].step(action)
        assert_same((ob, rb, db), (od, rd, dd), f"step {k}")
        for x, y in zip(ib, id_):
            assert ("episode" in x) == ("episode" in y)
            if "episode" in y:
                episodes += 1
                assert (x["episode"]["r"], x["episode"]["l"]) == (y["episode"]["r"], y["episode"]["l"])
    assert episodes >= 6


def test_ppo_trains_the_same_model_on_batched_and_dummy():
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    params = []
    for venv in make_pair(4, scenario=FAST, seed=0):
        model = PPO("MlpPolicy", VecNormalize(VecMonitor(venv)), n_steps=16, batch_size=32, n_epochs=2,
                    seed=0, device="cpu")
        model.learn(128)
        params.append(torch.nn.utils.parameters_to_vector(model.policy.parameters()).detach().numpy())
    np.testing.assert_array_equal(params[0], params[1])


# ------------------------------------------------------------------------------ training runs
@pytest.mark.parametrize("change, reason", [
    ({"mode": "residual"}, "ResidualDDPWrapper"), ({"mode": "bc"}, "ScenarioPoolWrapper"),
    ({"perturbation": "missed-thrust"}, "PerturbationWrapper"),
])
def test_batched_training_refuses_per_env_wrappers(change, reason):
    from training.rl.config import TrainConfig

    TrainConfig(vec_env="dummy", **change)  # fine in process
    with pytest.raises(ValueError, match=f"vec_env 'batched'.*{reason}"):
        TrainConfig(vec_env="batched", **change)


def test_cli_trains_on_the_batched_env_the_model_dummy_trains(tmp_path):
    import torch

    from training.cli import main
    from helpers import tiny
    from training.rl.train import load_agent

    config = tmp_path / "c.toml"
    config.write_text(tiny(tmp_path, total_timesteps=600, n_envs=3).to_toml())
    params = []
    for vec in ("batched", "dummy"):
        assert main(["train", "--config", str(config), "--vec-env", vec, "--out", str(tmp_path / vec),
                     "--no-progress"]) == 0
        agent = load_agent(tmp_path / vec)
        assert agent.config.vec_env == vec
        params.append(torch.nn.utils.parameters_to_vector(agent.model.policy.parameters()).detach().numpy())
        params.append(agent.obs_normalizer.obs_rms.mean)
    # Same seeds, same episodes, same rollouts: the same model and normalisation.
    np.testing.assert_array_equal(params[0], params[2])
    np.testing.assert_array_equal(params[1], params[3])


def test_attributes_are_validated():
    from orbit_env import ScenarioSampler

    batched = BatchedVecEnv(3, scenario=FAST)
    batched.reset()
    for name, value in (("num_envs", 7), ("autoreset_mode", "bogus"), ("_state", None), ("options", None)):
        with pytest.raises(ValueError, match=rf"set_attr: '{name}' is not settable; settable: \['max_episode_steps', 'sampler'\]"):
            batched.set_attr(name, value)
    assert batched.venv_native.num_envs == 3
    for bad in (-5, 0, 2.5, "abc", True):
        with pytest.raises(ValueError, match="max_episode_steps must be an integer >= 1 or None"):
            batched.set_attr("max_episode_steps", bad)
    assert batched.venv_native.max_episode_steps is None
    batched.set_attr("max_episode_steps", 4)
    assert batched.get_attr("max_episode_steps") == [4, 4, 4]
    with pytest.raises(ValueError, match="sampler must be an orbit_env.ScenarioSampler or None, got str"):
        batched.set_attr("sampler", "paper")
    batched.set_attr("sampler", ScenarioSampler())
    with pytest.raises(ValueError, match=r"get_attr: indices must be integers in \[0, 3\), got \[9\]"):
        batched.get_attr("scenario", indices=[9])
    with pytest.raises(ValueError, match=r"indices must be integers in \[0, 3\), got \[-1\]"):
        batched.env_is_wrapped(gym.Wrapper, indices=[-1])
    with pytest.raises(AttributeError, match="not a public attribute"):
        batched.get_attr("_state")
    for bad in ("7", 1.5, -1, True):
        with pytest.raises(ValueError, match="seed must be an integer >= 0 or None"):
            batched.seed(bad)
    assert batched.seed(7) == [7, 8, 9]
