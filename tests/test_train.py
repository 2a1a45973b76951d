"""Training configurations, the training run (smoke, checkpoints, resume), BC and agents."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from orbit_env.envs import OrbitRaisingEnv  # noqa: E402
from orbit_env.scenario import Scenario  # noqa: E402
from training.rl.config import CONFIG_DIR, TrainConfig  # noqa: E402
from training.rl.train import latest_checkpoint, load_agent, train  # noqa: E402

from helpers import tiny  # noqa: E402



# ------------------------------------------------------------------------------ configs
@pytest.mark.parametrize("path", sorted(CONFIG_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_packaged_configs_load_and_round_trip(path):
    config = TrainConfig.load(path)
    assert TrainConfig.from_dict(tomllib.loads(config.to_toml())) == config
    assert TrainConfig.load(path.stem) == config  # by name


@pytest.mark.parametrize("change, field", [
    ({"algo": "dqn"}, "algo"), ({"mode": "imitation"}, "mode"), ({"n_envs": 0}, "n_envs"),
    ({"residual_scale": 1.5}, "residual_scale"), ({"total_timesteps": -1}, "total_timesteps"),
    ({"total_timesteps": 2.5}, "total_timesteps"),
    ({"vec_env": "ray"}, "vec_env"), ({"perturbation": "storm"}, "preset"),
    ({"bc": {"epoch": 3}}, "bc"), ({"mode": "bc", "algo": "sac"}, "bc"),
    ({"normalize": {"clip_obs": -1.0}}, r"normalize.clip_obs must be a finite number > 0, got -1.0"),
    ({"normalize": {"clip_obs": 0}}, "normalize.clip_obs"), ({"normalize": {"clip_obs": float("inf")}}, "normalize.clip_obs"),
    ({"normalize": {"obs": "yes"}}, "normalize.obs must be true or false"),
    ({"presets": ["geo"]}, "presets"), ({"presets": ["paper", "paper"]}, "presets"),
    ({"env": {"bogus_env": 1}}, r"\[env\] has unknown key\(s\) \['bogus_env'\]; allowed: \['cost', 'elements'"),
    ({"env": {"elements": "cartesian"}}, r"\[env\]: elements must be one of"),
    ({"env": {"scenario": None}}, r"\[env\] has unknown key"),
])
def test_bad_config_names_the_field(change, field):
    with pytest.raises(ValueError, match=field):
        TrainConfig(**change)


def test_config_version_is_checked(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('config_version = 2\nalgo = "ppo"\n')
    with pytest.raises(ValueError, match="config_version must be 1"):
        TrainConfig.load(p)
    with pytest.raises(ValueError, match="neither a file nor a packaged config"):
        TrainConfig.load("no_such_config")


# ------------------------------------------------------------------------------ training
def test_scratch_smoke_run_checkpoints_and_resumes(tmp_path):
    run = tmp_path / "run"
    config = tiny(tmp_path)
    final = train(config, run, progress=False)
    assert final == run / "model.zip" and final.exists()
    assert (run / "vecnormalize.pkl").exists() and (run / "config.toml").exists()
    assert list((run / "tb").rglob("events.out.tfevents.*")), "no TensorBoard log"
    record = json.loads((run / "run.json").read_text())
    assert record["status"] == "finished" and record["timesteps"] == 1200
    ckpt = latest_checkpoint(run)
    assert ckpt is not None and ckpt[2] == 1200 and ckpt[1] is not None
    with pytest.raises(ValueError, match="already holds a run"):
        train(config, run, progress=False)

    # Resume to a longer budget: continues from the newest checkpoint's step count.
    longer = config.replace(total_timesteps=2400)
    train(longer, run, resume=True, progress=False)
    record = json.loads((run / "run.json").read_text())
    assert record["resumed_from_steps"] == 1200 and record["timesteps"] == 2400
    assert latest_checkpoint(run)[2] == 2400
    with pytest.raises(ValueError, match="differs"):
        train(longer.replace(seed=5), run, resume=True, progress=False)


def test_same_seed_same_model(tmp_path):
    config = tiny(tmp_path, total_timesteps=600)
    agents = []
    for name in ("a", "b"):
        train(config, tmp_path / name, progress=False)
        agents.append(load_agent(tmp_path / name))
    env = OrbitRaisingEnv()
    obs, _ = env.reset(seed=3)
    a0, _ = agents[0].predict(obs)
    a1, _ = agents[1].predict(obs)
    np.testing.assert_array_equal(a0, a1)


def test_loaded_agent_plays_an_episode_with_its_normalisation(tmp_path):
    train(tiny(tmp_path, total_timesteps=600), tmp_path / "run", progress=False)
    agent = load_agent(tmp_path / "run" / "model.zip")
    assert agent.obs_normalizer is not None and agent.obs_normalizer.training is False
    env = agent.wrap_env(OrbitRaisingEnv(**agent.env_kwargs), reference_fn=None)
    obs, _ = env.reset(seed=0)
    raw, _ = agent.model.predict(obs, deterministic=True)
    normed, _ = agent.predict(obs)
    assert env.action_space.contains(normed.astype(np.float32))
    assert not np.allclose(raw, normed), "normalisation was not applied"
    with pytest.raises(ValueError, match="no model file"):
        load_agent(tmp_path / "nowhere")


@pytest.fixture(scope="module")
def paper_reference(tmp_path_factory):
    from training.references.sets import ReferenceSet, generate_references

    root = tmp_path_factory.mktemp("refs") / "paper"
    generate_references([Scenario.paper()], root, backend="serial", progress=False)
    return ReferenceSet(root).converged_results()[0]


def test_behaviour_cloning_reduces_the_imitation_loss(paper_reference):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from training.imitation.bc import pretrain_from_references

    config = TrainConfig(mode="bc", bc={"epochs": 40, "rollouts_per_reference": 2, "batch_size": 128})
    env = VecNormalize(DummyVecEnv([OrbitRaisingEnv]))
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    record = pretrain_from_references(model, env, [paper_reference], config, progress=False)
    assert record["samples"] == 2 * 600
    assert record["loss_after"] < 0.2 * record["loss_before"], record
    assert np.allclose(env.obs_rms.count, 1200)
    assert float(model.policy.log_std.detach().mean()) == pytest.approx(config.bc["log_std"])


def test_residual_run_on_the_paper_reference(tmp_path, paper_reference):
    # The residual agent starts at the DDP closed loop: its untrained policy outputs ~0.
    config = tiny(tmp_path, mode="residual", scenarios="paper", total_timesteps=600,
                  references={"n_scenarios": 1, "seed": 0, "path": str(tmp_path / "refs" / "x")})
    train(config, tmp_path / "run", progress=False)
    agent = load_agent(tmp_path / "run")
    assert agent.config.mode == "residual"
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert len(record["reference_files"]) == 1


def test_a_terminated_run_keeps_its_model_and_record(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    config = tiny(tmp_path, total_timesteps=10**6, checkpoint_every_steps=600)
    (tmp_path / "c.toml").write_text(config.to_toml())
    run = tmp_path / "run"
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err_file:  # a file, not a pipe: a full pipe would block the run
        proc = subprocess.Popen([sys.executable, "-m", "training.cli", "train", "--config",
                                 str(tmp_path / "c.toml"), "--out", str(run), "--no-progress"],
                                stderr=err_file)
    try:
        deadline = time.time() + 120
        while latest_checkpoint(run) is None and time.time() < deadline and proc.poll() is None:
            time.sleep(0.5)
        assert latest_checkpoint(run) is not None, "no checkpoint within 120 s"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 143  # 128 + SIGTERM
    last = err_path.read_text().strip().splitlines()[-1]
    assert last == (f"orbit-raising train: terminated (SIGTERM); kept: the checkpoints in {run / 'checkpoints'} "
                    f"and the model reached, {run / 'interrupted.zip'}; resume: orbit-raising train --out {run} "
                    "--resume")
    record = json.loads((run / "run.json").read_text())
    assert record["status"] == "interrupted" and record["timesteps"] >= 600
    assert (run / "interrupted.zip").exists() and (run / "interrupted_vecnormalize.pkl").exists()
    assert not (run / "model.zip").exists()


def test_dummy_and_subproc_vec_envs_train_the_same_model(tmp_path):
    import torch

    params = []
    for vec in ("dummy", "subproc"):
        train(tiny(tmp_path, vec_env=vec, total_timesteps=600), tmp_path / vec, progress=False)
        policy = load_agent(tmp_path / vec).model.policy
        params.append(torch.nn.utils.parameters_to_vector(policy.parameters()).detach().numpy())
    # same seeds, same episodes: equal up to float32 summation order (measured 3e-8)
    np.testing.assert_allclose(params[0], params[1], atol=1e-6)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_smoke_run_resumes_with_its_replay_buffer(tmp_path, algo):
    config = tiny(tmp_path, algo=algo, n_envs=1, total_timesteps=300, checkpoint_every_steps=150,
                  algo_kwargs={"learning_starts": 100, "buffer_size": 1000, "batch_size": 32,
                               "policy_kwargs": {"net_arch": [16, 16]}})
    run = tmp_path / "run"
    train(config, run, progress=False)
    assert (run / "checkpoints" / "model_replay_buffer_300_steps.pkl").exists()
    train(config.replace(total_timesteps=450), run, resume=True, progress=False)
    record = json.loads((run / "run.json").read_text())
    assert record["resumed_from_steps"] == 300 and record["timesteps"] == 450
    agent = load_agent(run)
    obs, _ = OrbitRaisingEnv().reset(seed=0)
    action, _ = agent.predict(obs)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)


def test_a_run_missing_or_with_a_wrong_normalisation_file_is_refused(tmp_path):
    import shutil

    from training.rl.packaged import resolve_model
    from training.rl.train import initialise_from, load_agent

    run = tmp_path / "residual"
    shutil.copytree(resolve_model("ppo_residual"), run)
    agent = load_agent(run)
    assert agent.obs_normalizer is not None  # the intact copy loads with its statistics
    (run / "vecnormalize.pkl").unlink()
    with pytest.raises(ValueError, match=r"normalises observations \(\[normalize\] obs = true\) but .*vecnormalize.pkl is missing"):
        load_agent(run)
    with pytest.raises(ValueError, match="vecnormalize.pkl is missing"):
        initialise_from(agent.model, None, run)
    (run / "vecnormalize.pkl").write_bytes(b"\x80\x04not a pickle")
    with pytest.raises(ValueError, match=r"vecnormalize.pkl is not a readable VecNormalize file"):
        load_agent(run)
    other = tmp_path / "other.pkl"
    import pickle

    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import gymnasium as gym
    small = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    with open(other, "wb") as fh:
        pickle.dump(small, fh)
    shutil.copy(other, run / "vecnormalize.pkl")
    with pytest.raises(ValueError, match=r"statistics of observations of shape \(3,\), the model's observations have shape"):
        load_agent(run)


@pytest.mark.parametrize("algo_kwargs, match", [
    ({"learning_rate": "fast"}, "algo_kwargs.learning_rate must be a finite number, got 'fast'"),
    ({"learning_rate": -1e-3}, "algo_kwargs.learning_rate must be a number > 0"),
    ({"n_stepz": 8}, r"\[algo_kwargs\] has unknown key\(s\) \['n_stepz'\] for ppo"),
    ({"n_steps": 2.5}, "algo_kwargs.n_steps must be an integer, got 2.5"),
    ({"policy_kwargs": {"net_arch": "big"}}, "net_arch must be a list of positive integers"),
    ({"policy_kwargs": {"net_arch": {"pi": [0]}}}, "net_arch must be a list of positive integers"),
    ({"policy_kwargs": {"wat": 1}}, r"policy_kwargs has unknown key\(s\) \['wat'\]"),
])
def test_a_bad_algorithm_table_is_refused_before_anything_is_written(tmp_path, algo_kwargs, match):
    from training.rl.train import train

    config = TrainConfig(algo="ppo", mode="scratch", total_timesteps=16, n_envs=1, vec_env="dummy",
                         algo_kwargs=algo_kwargs)
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=match):
        train(config, out, progress=False)
    assert not (out / "config.toml").exists()  # the corrected rerun is not blocked
    good = config.replace(algo_kwargs={"n_steps": 8, "batch_size": 8, "n_epochs": 1})
    assert train(good, out, progress=False).exists()


def test_a_model_zip_without_its_run_config_and_a_resume_of_nothing_say_so(tmp_path, capsys):
    import shutil

    from training.cli import main
    from training.rl.packaged import resolve_model
    from training.rl.train import load_agent

    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(resolve_model("ppo_residual") / "model.zip", lone / "model.zip")
    with pytest.raises(ValueError, match=r"--model .*model.zip'.*lone holds no trained run \(no config.toml there; "
                                         r"a model zip is read with the config.toml of the run that trained it"):
        load_agent(lone / "model.zip")
    assert main(["train", "--resume", "--out", str(tmp_path / "new"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--resume: " in err and "new holds no trained run (no config.toml there; start a new run without --resume)" in err
    assert "neither a file nor a packaged config" not in err
    assert not (tmp_path / "new").exists()
