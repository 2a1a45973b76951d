"""The shipped standalone guidance policy flies held-out transfers with the optimiser unimportable."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tomllib

import pytest

MODELS = pathlib.Path(__file__).resolve().parents[1] / "training" / "models"
STANDALONE = "ppo_dagger"

# Run in a fresh interpreter: ``ddp_baseline`` is made unimportable before anything else is
# imported, so nothing on the policy's path (SB3 loading, the policy class, the env) can use it.
SCRIPT = r"""
import json, sys, tomllib
sys.modules["ddp_baseline"] = None
import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
import orbit_env
from training.scenarios import scenario_set

model_dir, episodes = sys.argv[1], json.loads(sys.argv[2])
config = tomllib.loads(open(f"{model_dir}/config.toml").read())
assert config["mode"] != "residual"
model = PPO.load(f"{model_dir}/model.zip", device="cpu")
env_id = config.get("env_id", orbit_env.ENV_ID)
env = gym.make(env_id, sampler=orbit_env.ScenarioSampler(), **config["env"])
scenarios = scenario_set("random", max(episodes) + 1, 0, "test")
out = []
for j in episodes:
    obs, info = env.reset(seed=j, options={"scenario": scenarios[j]})
    done = False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    out.append({"episode": j, "is_success": bool(info["is_success"]),
                "terminal_error": [float(v) for v in info["terminal_error"]]})
print(json.dumps({"ddp_loaded": "ddp_baseline" in sys.modules and sys.modules["ddp_baseline"] is not None,
                  "episodes": out}))
"""


def _model_dir() -> pathlib.Path:
    path = MODELS / STANDALONE
    if not (path / "model.zip").exists():
        pytest.fail(f"the standalone model {path} is missing")
    return path


def test_config_is_a_plain_sb3_model():
    config = tomllib.loads((_model_dir() / "config.toml").read_text())
    assert config["algo"] == "ppo" and config["mode"] == "dagger"
    assert config["env"]["observation"] == "guidance"


def test_flies_held_out_episodes_without_the_optimiser():
    episodes = [0, 1, 2, 3]
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(_model_dir()), json.dumps(episodes)],
                          capture_output=True, text=True, timeout=600,
                          cwd=pathlib.Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["ddp_loaded"] is False
    assert [e["episode"] for e in result["episodes"]] == episodes
    assert all(e["is_success"] for e in result["episodes"]), result["episodes"]
