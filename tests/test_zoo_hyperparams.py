"""The rl-zoo3 hyperparameter files shipped in training/zoo/ (rl-zoo3 itself is not needed)."""

from __future__ import annotations

import inspect
import pathlib

import pytest

yaml = pytest.importorskip("yaml")
pytest.importorskip("stable_baselines3")
import gymnasium as gym  # noqa: E402
import torch.nn as nn  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

import orbit_env  # noqa: E402, F401  (registers the env)
from training.rl.config import TrainConfig  # noqa: E402
from training.rl.packaged import ZOO_ALGOS, zoo_file  # noqa: E402
from training.rl.train import algo_class  # noqa: E402

ZOO = pathlib.Path(__file__).resolve().parents[1] / "training" / "zoo"
ENV_ID = "orbit_env/OrbitRaising-v0"
#: The file's keys that rl-zoo3 consumes itself (rl_zoo3.exp_manager); every other key is a
#: keyword argument of the SB3 algorithm.
ZOO_KEYS = {"n_timesteps", "policy", "n_envs", "normalize", "policy_kwargs"}
#: Each file and the packaged training configuration its values come from.
FILES = {"ppo": "ppo_scratch", "sac": "sac_scratch"}


def load(algo: str) -> dict:
    data = yaml.safe_load(zoo_file(algo).read_text())
    assert list(data) == [ENV_ID]  # rl-zoo3 looks the env id up in the file
    return data[ENV_ID]


def policy_kwargs(hyper: dict) -> dict:
    """rl-zoo3 evaluates the policy_kwargs string as Python (with ``nn`` in scope)."""
    assert isinstance(hyper["policy_kwargs"], str)
    value = eval(hyper["policy_kwargs"], {"dict": dict, "nn": nn})  # noqa: S307 - our own file
    assert isinstance(value, dict)
    return value


def test_one_file_per_algorithm():
    assert sorted(p.name for p in ZOO.glob("*.yml")) == sorted(f"{a}.yml" for a in FILES)
    assert ZOO_ALGOS == tuple(sorted(FILES))
    assert zoo_file("sac") == ZOO / "sac.yml"
    with pytest.raises(ValueError, match=r"algo must be one of \('ppo', 'sac'\), got 'td3'"):
        zoo_file("td3")


@pytest.mark.parametrize("algo", sorted(FILES))
def test_keys_are_what_rl_zoo3_and_sb3_accept(algo):
    hyper = load(algo)
    cls = algo_class(algo)
    assert {"n_timesteps", "policy"} <= set(hyper)
    assert isinstance(hyper["n_timesteps"], int) and hyper["n_timesteps"] > 0
    assert isinstance(hyper["n_envs"], int) and hyper["n_envs"] >= 1
    assert isinstance(hyper["normalize"], bool)
    assert hyper["policy"] in cls.policy_aliases
    algo_params = set(inspect.signature(cls.__init__).parameters) - {"self", "policy", "env"}
    unknown = set(hyper) - ZOO_KEYS - algo_params
    assert not unknown, f"{algo}.yml: not keyword arguments of {cls.__name__}: {sorted(unknown)}"
    policy_cls = cls.policy_aliases[hyper["policy"]]
    policy_params = set(inspect.signature(policy_cls.__init__).parameters)
    assert set(policy_kwargs(hyper)) <= policy_params


@pytest.mark.parametrize("algo", sorted(FILES))
def test_values_are_those_of_the_packaged_config(algo):
    hyper = load(algo)
    config = TrainConfig.load(FILES[algo])
    assert config.algo == algo and config.mode == "scratch"
    assert hyper["n_timesteps"] == config.total_timesteps and hyper["n_envs"] == config.n_envs
    kwargs = dict(config.algo_kwargs)
    assert policy_kwargs(hyper) == kwargs.pop("policy_kwargs")
    assert {k: v for k, v in hyper.items() if k not in ZOO_KEYS} == kwargs
    # rl-zoo3's `normalize: true` is VecNormalize's defaults (with the algorithm's gamma)
    n = config.normalize
    assert hyper["normalize"] == (n["obs"] and n["reward"])
    clip_default = inspect.signature(VecNormalize.__init__).parameters["clip_obs"].default
    assert n["clip_obs"] == clip_default


@pytest.mark.parametrize("algo", sorted(FILES))
def test_sb3_builds_the_model(algo):
    hyper = load(algo)
    kwargs = {k: v for k, v in hyper.items() if k not in ZOO_KEYS}
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(ENV_ID)]), gamma=hyper["gamma"])
    model = algo_class(algo)(hyper["policy"], venv, policy_kwargs=policy_kwargs(hyper),
                             device="cpu", **kwargs)
    assert model.gamma == hyper["gamma"] and model.batch_size == hyper["batch_size"]
    venv.close()
