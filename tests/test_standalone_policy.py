"""The shipped standalone guidance policy flies held-out transfers with the optimiser unimportable.

It is run in a fresh interpreter in which ``ddp_baseline`` cannot be imported, and must
reproduce, episode for episode, the evaluation committed in ``training/results/`` (success
and terminal errors): the figures in ``training/RESULTS.md`` are those of a policy that needs
nothing but the observation.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tomllib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: Shipped standalone models and their committed held-out evaluations (both rungs).
SHIPPED = [("ppo_dagger", "ppo_dagger_none.json"), ("ppo_dagger_slow", "ppo_dagger_slow_none.json")]

SCRIPT = r"""
import json, sys, tomllib
sys.modules["ddp_baseline"] = None  # any import of the optimiser now raises ImportError
import gymnasium as gym
from stable_baselines3 import PPO
import orbit_env
from training.evaluate import episode_seed
from training.scenarios import scenario_set

model_dir, seed, episodes = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
config = tomllib.loads(open(f"{model_dir}/config.toml").read())
model = PPO.load(f"{model_dir}/model.zip", device="cpu")
env = gym.make(config.get("env_id", orbit_env.ENV_ID), sampler=orbit_env.ScenarioSampler(), **config["env"])
scenarios = scenario_set("random", max(episodes) + 1, seed, "test")
out = []
for j in episodes:
    obs, info = env.reset(seed=episode_seed(seed, j), options={"scenario": scenarios[j]})
    done = False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    out.append({"episode": j, "is_success": bool(info["is_success"]),
                "terminal_error": [float(v) for v in info["terminal_error"]]})
print(json.dumps({"ddp_importable": sys.modules.get("ddp_baseline") is not None, "episodes": out}))
"""


def _paths(name: str, result: str) -> tuple[pathlib.Path, pathlib.Path]:
    return ROOT / "training" / "models" / name, ROOT / "training" / "results" / result


def _committed(model: pathlib.Path, result: pathlib.Path) -> dict:
    if not (model / "model.zip").exists() or not result.exists():
        pytest.fail(f"the standalone model {model} or its evaluation {result} is missing")
    return json.loads(result.read_text())


@pytest.mark.parametrize("name, result", SHIPPED)
def test_config_is_a_plain_sb3_model(name, result):
    MODEL, _ = _paths(name, result)
    config = tomllib.loads((MODEL / "config.toml").read_text())
    assert config["algo"] == "ppo" and config["mode"] not in ("residual",)
    assert config["env"]["observation"] == "guidance"
    assert not (MODEL / "vecnormalize.pkl").exists() or config["normalize"]["obs"] is False


@pytest.mark.parametrize("name, result", SHIPPED)
def test_flies_held_out_episodes_without_the_optimiser(name, result):
    MODEL, RESULT = _paths(name, result)
    committed = _committed(MODEL, RESULT)
    rows = committed["episodes"]
    successes = [r["episode"] for r in rows if r["is_success"]]
    assert successes, "the committed evaluation has no successful episode"
    episodes = sorted({0, 1, successes[0]})
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(MODEL), str(committed["seed"]), json.dumps(episodes)],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["ddp_importable"] is False
    by_episode = {r["episode"]: r for r in rows}
    for got in result["episodes"]:
        want = by_episode[got["episode"]]
        assert got["is_success"] == want["is_success"], got
        names = ("a_km", "e", "i_deg", "raan_deg", "argp_deg", "nu_deg")
        expected = [want["terminal_error"][n] for n in names]
        assert got["terminal_error"] == pytest.approx(expected, rel=1e-6, abs=1e-9)
    assert any(r["is_success"] for r in result["episodes"])
