"""RLlib configurations (``training/rl/rllib.py``) on a local Ray instance, and the scorer on an RLlib checkpoint."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

from orbit_env.scenario import Scenario  # noqa: E402
from training.evaluation import evaluate as ev  # noqa: E402
from training.rl import rllib  # noqa: E402
from orbit_env.wrappers import Perturbation# noqa: E402

SMALL = Scenario.paper().replace(n_stages=60)  # 60-step episodes; its DDP converges in ~0.05 s
ENVS = 4  # per runner: one iteration of 4 * 60 steps holds 4 whole episodes


@pytest.fixture(scope="module")
def ray_local():
    import ray
    from ray import cloudpickle  # Ray's vendored copy is the one that pickles its tasks

    # Ray workers do not get this test module on their path: ship its functions by value.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def trained(ray_local, tmp_path_factory):
    """Two PPO iterations with one remote env runner (native batched env), then a checkpoint."""
    config = rllib.ppo_config(num_env_runners=1, num_envs_per_env_runner=ENVS, scenario=SMALL, sampler=None)
    config.training(train_batch_size_per_learner=ENVS * SMALL.n_stages, minibatch_size=120, num_epochs=2)
    algo = config.build_algo()
    try:
        results = [algo.train() for _ in range(2)]
        path = algo.save(str(tmp_path_factory.mktemp("rllib") / "ppo-small")).checkpoint.path
        yield algo, results, path
    finally:
        algo.stop()


def test_ppo_samples_whole_episodes_in_a_remote_runner_and_the_losses_are_finite(trained):
    algo, results, _ = trained
    assert algo.config.num_env_runners == 1 and algo.config.gym_env_vectorize_mode == "vector_entry_point"
    last = results[-1]
    runners = last["env_runners"]
    assert runners["num_env_steps_sampled_lifetime"] == 2 * ENVS * SMALL.n_stages
    assert runners["episode_len_mean"] == runners["episode_len_min"] == runners["episode_len_max"] == SMALL.n_stages
    assert runners["num_episodes_lifetime"] == 2 * ENVS
    assert math.isfinite(runners["episode_return_mean"])
    losses = last["learners"]["default_policy"]
    for key in ("total_loss", "policy_loss", "vf_loss"):
        assert math.isfinite(losses[key]), (key, losses[key])
    assert losses["vf_loss"] > 0.0  # the critic was fitted to something


def _runner_facts(runner):
    import numba
    import torch

    return type(runner.env.unwrapped).__name__, runner.env.num_envs, numba.get_num_threads(), torch.get_num_threads()


def test_the_remote_runner_steps_one_batched_env_on_one_thread(trained):
    algo, _, _ = trained
    facts = algo.env_runner_group.foreach_env_runner(_runner_facts, local_env_runner=False)
    assert facts == [("OrbitRaisingVectorEnv", ENVS, 1, 1)]
    assert not rllib.in_ray_actor()  # the driver's threads are left alone


def test_the_ppo_settings_follow_the_training_configuration():
    from training.rl.config import TrainConfig

    cfg = TrainConfig.load("ppo_scratch")
    kw = cfg.algo_kwargs
    config = rllib.ppo_config(num_env_runners=2, num_envs_per_env_runner=8)
    assert config.lr == kw["learning_rate"] and config.gamma == kw["gamma"] and config.lambda_ == kw["gae_lambda"]
    assert config.clip_param == kw["clip_range"] and config.num_epochs == kw["n_epochs"]
    assert config.minibatch_size == kw["batch_size"] and config.train_batch_size_per_learner == kw["n_steps"] * 16
    assert config.model_config["fcnet_hiddens"] == kw["policy_kwargs"]["net_arch"]
    assert not config.use_kl_loss and config.seed == cfg.seed
    env_config = config.env_config
    assert env_config["normalize_reward"] is cfg.normalize["reward"] and env_config["gamma"] == kw["gamma"]
    assert env_config["env_kwargs"]["sampler"] is not None and env_config["perturbation"] is None
    assert config.env == rllib.ENV_NAME


def test_the_sac_twin_follows_its_configuration():
    from training.rl.config import TrainConfig

    kw = TrainConfig.load("sac_scratch").algo_kwargs
    config = rllib.sac_config(observation="guidance")
    assert config.actor_lr == config.critic_lr == kw["learning_rate"] and config.gamma == kw["gamma"]
    assert config.train_batch_size_per_learner == kw["batch_size"]
    assert config.replay_buffer_config["capacity"] == kw["buffer_size"]
    assert config.num_steps_sampled_before_learning_starts == kw["learning_starts"]
    assert config.training_intensity == kw["batch_size"] * kw["gradient_steps"] / kw["train_freq"]
    assert config.env_config["env_kwargs"]["observation"] == "guidance"


def test_the_env_creator_builds_what_the_runner_asks_for():
    settings = rllib.run_settings("ppo_scratch", "ppo", "native", None, {"scenario": SMALL, "sampler": None})
    venv = rllib.make_env({**settings.env_config(), "num_envs": 3})
    assert venv.num_envs == 3 and venv.unwrapped.scenarios[0] == SMALL
    obs, _ = venv.reset(seed=0)
    _, reward, *_ = venv.step(np.zeros((3, 3)))
    assert obs.shape == (3, 16) and reward.shape == (3,) and np.all(np.abs(reward) <= rllib.REWARD_CLIP)
    sync = rllib.run_settings("ppo_scratch", "ppo", "sync", "thrust-errors", {"max_episode_steps": 5})
    env = rllib.make_env(sync.env_config())
    assert type(env.unwrapped).__name__ == "OrbitRaisingEnv"
    env.reset(seed=0)
    assert [env.step(np.zeros(3))[3] for _ in range(5)] == [False] * 4 + [True]  # truncated at 5
    assert Perturbation.from_dict(sync.perturbation) == Perturbation.preset("thrust-errors")
    assert env.reset(seed=1)[0].shape == (16,)


@pytest.mark.parametrize("kwargs, match", [
    ({"vectorize": "async"}, "vectorize must be one of"),
    ({"perturbation": "all"}, "vectorize='native' cannot run a perturbation"),
    ({"perturbation": 3}, "perturbation must be None, a preset name"),
    ({"config": "sac_scratch"}, "algo must be 'ppo'"),
    ({"config": "ppo_residual"}, "mode must be 'scratch'"),
    ({"num_envs": 4}, "'num_envs' cannot be set here: it is num_envs_per_env_runner"),
    ({"autoreset_mode": "same-step"}, "'autoreset_mode' cannot be set here"),
    ({"num_env_runners": -1}, "num_env_runners must be"),
    ({"num_envs_per_env_runner": 0}, "num_envs_per_env_runner must be"),
])
def test_bad_arguments_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        rllib.ppo_config(**kwargs)


def test_an_rllib_checkpoint_is_scored_like_an_sb3_model(trained, tmp_path):
    import torch

    algo, _, path = trained
    assert rllib.is_checkpoint(path) and not rllib.is_checkpoint(tmp_path)
    agent = ev.resolve_policy(str(path))
    assert isinstance(agent, ev.Agent) and isinstance(agent, rllib.RLlibAgent)
    assert agent.env_kwargs == {} and agent.obs_filter is not None
    assert np.any(agent.obs_filter.mean != 0.0) and np.any(agent.obs_filter.scale != 1.0)

    # the deterministic action: the mean of the trained module's Gaussian, clipped to the box
    obs = np.linspace(-1.0, 1.0, 16, dtype=np.float32)
    action, _ = agent.predict(obs)
    module = algo.get_module()
    with torch.no_grad():
        inputs = module.forward_inference({"obs": torch.from_numpy(agent.obs_filter(obs)[None])})["action_dist_inputs"]
    np.testing.assert_allclose(action, np.clip(inputs.numpy()[0, :3], -1.0, 1.0), rtol=1e-6, atol=1e-7)
    assert np.array_equal(agent.predict(obs)[0], action)

    cache = str(tmp_path / "refs")
    out = ev.compare([agent, "ddp-closed-loop"], SMALL, cache_root=cache, episodes_per_scenario=2)
    assert out["policy"] == "ppo-small" and set(out["comparison"]) == {"ppo-small", "ddp-closed-loop"}
    for row in out["episodes"]:
        assert row["steps"] == SMALL.n_stages and math.isfinite(row["cost_N2s"]) and math.isfinite(row["gap"])
    doc = json.loads(ev.write_json(out, tmp_path / "rllib.json").read_text())
    sb3_like = ev.evaluate("nominal", SMALL, cache_root=cache)
    assert set(doc) == set(ev.to_json_dict(sb3_like)) | {"comparison", "comparison_episodes"}
    assert set(doc["summary"]) == set(sb3_like["summary"])


def test_a_foreign_directory_is_refused(tmp_path):
    (tmp_path / rllib.CHECKPOINT_MARKER).write_text("{}")
    with pytest.raises(ValueError, match="class_and_ctor_args.pkl"):
        rllib.load_checkpoint_agent(tmp_path)


def test_orbit_raising_evaluate_scores_the_checkpoint_against_the_ddp(trained, tmp_path, capsys):
    from training.cli import main

    _, _, path = trained
    js = tmp_path / "e.json"
    rc = main(["evaluate", "--model", str(path), "--scenarios", "paper", "--episodes", "1", "--json", str(js),
               "--compare", "--cache", str(tmp_path / "refs"), "--quiet"])
    assert rc == 0 and "| ppo-small |" in capsys.readouterr().out
    doc = json.loads(js.read_text())
    assert doc["format"] == ev.FORMAT and list(doc["comparison"]) == ["ppo-small", "ddp-open-loop", "ddp-closed-loop"]
    row, ddp = doc["episodes"][0], doc["comparison_episodes"]["ddp-open-loop"][0]
    assert row["ddp_converged"] and row["ddp_cost_N2s"] == ddp["ddp_cost_N2s"] and row["seed"] == ddp["seed"]
    assert row["gap"] == pytest.approx(row["cost_N2s"] / row["ddp_cost_N2s"] - 1.0)


def test_a_sac_checkpoint_acts_with_its_squashed_mean(ray_local, tmp_path):
    import torch

    config = rllib.sac_config(num_env_runners=0, num_envs_per_env_runner=2, scenario=SMALL, sampler=None)
    # one iteration of sampling only: no update before 10,000 steps
    config.training(num_steps_sampled_before_learning_starts=10_000).reporting(min_sample_timesteps_per_iteration=120)
    algo = config.build_algo()
    try:
        result = algo.train()
        assert result["env_runners"]["episode_len_mean"] == SMALL.n_stages
        path = algo.save(str(tmp_path / "sac-small")).checkpoint.path
    finally:
        algo.stop()
    agent = ev.resolve_policy(str(path))
    obs = np.linspace(-1.0, 1.0, 16, dtype=np.float32)
    with torch.no_grad():
        inputs = agent.module.forward_inference({"obs": torch.from_numpy(agent.obs_filter(obs)[None])})
    loc = inputs["action_dist_inputs"].numpy()[0, :3]
    np.testing.assert_allclose(agent.predict(obs)[0], np.tanh(loc), rtol=1e-5, atol=1e-6)
    out = ev.evaluate(agent, SMALL, cache_root=str(tmp_path / "refs"))
    assert out["policy"] == "sac-small" and out["episodes"][0]["steps"] == SMALL.n_stages
