"""The shipped standalone guidance policy flies held-out transfers with the optimiser unimportable.

It is run in a fresh interpreter in which ``ddp_baseline`` cannot be imported, and must
reproduce, episode for episode, the evaluation committed in ``training/results/`` of every
preset its ``config.toml`` names (success, and score errors to :data:`TERMINAL_ERROR_TOL` of
the success tolerances, which any processor meets): the figures in ``training/RESULTS.md`` are those of a policy that needs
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
#: Shipped standalone models, each preset its ``config.toml`` names, and the committed
#: held-out evaluation of that preset.
SHIPPED = [("ppo_dagger", "paper", "ppo_dagger_none.json"),
           ("ppo_dagger_slow", "paper", "ppo_dagger_slow_none.json"),
           ("ppo_dagger_guarded", "paper", "presets/ppo_dagger_guarded_paper_none.json"),
           ("ppo_dagger_guarded", "wide-leo", "presets/ppo_dagger_guarded_wide-leo_none.json"),
           ("ppo_dagger_guarded", "many-rev", "presets/ppo_dagger_guarded_many-rev_none.json")]

SCRIPT = r"""
import json, sys, tomllib
sys.modules["ddp_baseline"] = None  # any import of the optimiser now raises ImportError
import gymnasium as gym
from stable_baselines3 import PPO
import orbit_env
from training.evaluation.evaluate import episode_seed
from training.references.scenarios import scenario_set

model_dir, seed, episodes, preset = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3]), sys.argv[4]
config = tomllib.loads(open(f"{model_dir}/config.toml").read())
model = PPO.load(f"{model_dir}/model.zip", device="cpu")
env = gym.make(config.get("env_id", orbit_env.ENV_ID), sampler=orbit_env.ScenarioSampler.preset(preset), **config["env"])
scenarios = scenario_set("random", max(episodes) + 1, seed, "test", preset)
out = []
for j in episodes:
    obs, info = env.reset(seed=episode_seed(seed, j), options={"scenario": scenarios[j]})
    done = False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    out.append({"episode": j, "is_success": bool(info["is_success"]),
                "terminal_error": [float(v) for v in info["terminal_error"]],
                "score_error": [float(v) for v in info["score_error"]]})
print(json.dumps({"ddp_importable": sys.modules.get("ddp_baseline") is not None, "episodes": out}))
"""


def _paths(name: str, result: str) -> tuple[pathlib.Path, pathlib.Path]:
    return ROOT / "training" / "models" / name, ROOT / "training" / "results" / result


def _committed(model: pathlib.Path, result: pathlib.Path) -> dict:
    if not (model / "model.zip").exists() or not result.exists():
        pytest.fail(f"the standalone model {model} or its evaluation {result} is missing")
    return json.loads(result.read_text())


def test_every_preset_a_standalone_model_claims_is_flown():
    claimed = set()
    for model in sorted((ROOT / "training" / "models").iterdir()):
        if (model / "config.toml").is_file():
            config = tomllib.loads((model / "config.toml").read_text())
            if config["mode"] == "dagger":
                claimed |= {(model.name, preset) for preset in config["presets"]}
    assert claimed == {(name, preset) for name, preset, _ in SHIPPED}


@pytest.mark.parametrize("name, preset, result", SHIPPED)
def test_config_is_a_plain_sb3_model(name, preset, result):
    MODEL, _ = _paths(name, result)
    config = tomllib.loads((MODEL / "config.toml").read_text())
    assert config["algo"] == "ppo" and config["mode"] not in ("residual",)
    assert config["env"]["observation"] == "guidance"
    assert not (MODEL / "vecnormalize.pkl").exists() or config["normalize"]["obs"] is False


#: How close a re-flown episode's terminal errors must be to the committed ones, per element,
#: as a fraction of the element's success tolerance. The episodes are 600 closed-loop steps of
#: a float32 network, whose last bits differ between processors and BLAS builds (summation
#: order, SIMD width). Measured on the shipped models: flipping the last float32 bit of every
#: action at random moves the terminal errors by at most 9e-7 of the tolerance, and the machine
#: that wrote the evaluations and an AMD EPYC one differ by under 1e-7 of it; scaling every
#: action by 1 + 1e-5 moves them by 1.5e-5 to 2e-3 of it (the closed loop damps a bias). 1e-5
#: sits between the two: ten times the worst round-off measured, and under what a change of
#: the policy's actions in the fifth digit does.
TERMINAL_ERROR_TOL = 1e-5


def _scores(row: dict) -> list[float]:
    """An evaluation row's score errors in the tolerances' order (rows written before the
    score existed hold the Keplerian errors only: paper-preset targets, where the two agree)."""
    from orbit_env.envs import ELEMENT_NAMES
    from orbit_env.score import SCORE_NAMES

    if "score_error" in row:
        return [row["score_error"][n] for n in SCORE_NAMES]
    return [abs(row["terminal_error"][n]) for n in ELEMENT_NAMES]


def _margin(scores: list[float], n_scored: int) -> float:
    """How far an episode's success decision is from flipping: the smallest
    ``1 - score_j / tol_j`` over the scored entries (negative: an entry is outside)."""
    from orbit_env.envs import DEFAULT_SUCCESS_TOLERANCE as TOL

    return min(1.0 - s / t for s, t in list(zip(scores, TOL.values()))[:n_scored])


@pytest.mark.parametrize("name, preset, result", SHIPPED)
def test_flies_held_out_episodes_without_the_optimiser(name, preset, result):
    from orbit_env.envs import DEFAULT_SUCCESS_TOLERANCE as TOL

    MODEL, RESULT = _paths(name, result)
    committed = _committed(MODEL, RESULT)
    config = tomllib.loads((MODEL / "config.toml").read_text())
    names = ("a_km", "e", "i_deg", "raan_deg", "argp_deg", "nu_deg")
    n_scored = 6 if config["env"].get("rendezvous", True) else 5
    assert committed.get("preset", "paper") == preset
    rows = committed["episodes"]
    successes = [r["episode"] for r in rows if r["is_success"]]
    assert successes, "the committed evaluation has no successful episode"
    episodes = sorted({0, 1, successes[0]})
    by_episode = {r["episode"]: r for r in rows}
    for j in episodes:
        # a decision that round-off could flip would make the comparison below meaningless
        margin = abs(_margin(_scores(by_episode[j]), n_scored))
        assert margin > 100 * TERMINAL_ERROR_TOL, (j, margin)
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(MODEL), str(committed["seed"]), json.dumps(episodes),
                           preset],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["ddp_importable"] is False
    for got in result["episodes"]:
        want = by_episode[got["episode"]]
        assert got["is_success"] == want["is_success"], got
        if "score_error" not in want:  # the Keplerian errors (paper-preset targets: all defined)
            for n, value in zip(names, got["terminal_error"]):
                assert abs(value - want["terminal_error"][n]) <= TERMINAL_ERROR_TOL * TOL[n], (got["episode"], n, value)
        # the score errors (defined at every target; a Keplerian angle of a near-circular or
        # near-equatorial orbit is not, and round-off moves it by more than the score)
        for n, value, wanted in zip(names, got["score_error"], _scores(want)):
            assert abs(value - wanted) <= TERMINAL_ERROR_TOL * TOL[n], (got["episode"], n, value)
    assert any(r["is_success"] for r in result["episodes"])
