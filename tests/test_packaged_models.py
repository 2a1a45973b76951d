"""Packaged models by name (training.rl.packaged): listing, resolution, evaluate, load, fine-tune."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import training.rl.packaged as packaged  # noqa: E402
from training import cli  # noqa: E402
from training.evaluation import evaluate as ev  # noqa: E402
from training.rl.config import TrainConfig  # noqa: E402
from training.rl.train import load_agent, train  # noqa: E402

FAST_PPO = {"n_steps": 300, "batch_size": 300, "n_epochs": 1, "gamma": 0.999}


def tiny(**changes) -> TrainConfig:
    base = dict(algo="ppo", mode="scratch", scenarios="paper", total_timesteps=300, n_envs=1,
                vec_env="dummy", checkpoint_every_steps=300, algo_kwargs=dict(FAST_PPO))
    return TrainConfig(**{**base, **changes})


def weights(agent) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in agent.model.policy.state_dict().items()}


@pytest.fixture(scope="module")
def shelf(tmp_path_factory):
    """A fake packaged-models directory: two trained runs (``alpha`` with a description) and
    a directory that is not a model."""
    root = tmp_path_factory.mktemp("models")
    for name, seed in (("alpha", 0), ("beta", 1)):
        train(tiny(seed=seed), root / name, progress=False)
    config = root / "alpha" / "config.toml"
    config.write_text("# A tiny PPO for the tests\n" + config.read_text())
    (root / "__pycache__").mkdir()
    return root


@pytest.fixture
def packaged_root(shelf, monkeypatch):
    monkeypatch.setattr(packaged, "MODELS_DIR", shelf)
    return shelf


def test_the_shipped_agent_is_listed_by_name():
    assert "ppo_residual" in packaged.model_names()
    info = packaged.describe("ppo_residual")
    assert (info["algo"], info["mode"], info["total_timesteps"]) == ("ppo", "residual", 1_000_000)
    assert info["description"].startswith("PPO residual")


def test_names_and_descriptions(packaged_root):
    assert packaged.model_names() == ["alpha", "beta"]  # __pycache__ is no model
    assert packaged.describe("alpha") == {
        "name": "alpha", "algo": "ppo", "mode": "scratch", "total_timesteps": 300,
        "description": "A tiny PPO for the tests", "path": str(packaged_root / "alpha")}
    assert packaged.describe("beta")["description"] == ""
    with pytest.raises(ValueError, match=r"model must be one of the packaged models \['alpha', 'beta'\]"):
        packaged.describe("gamma")


def test_models_command_lists_them(packaged_root, capsys):
    assert cli.main(["models"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["name", "algo", "mode", "steps", "description"]
    assert lines[1].split() == ["alpha", "ppo", "scratch", "300", "A", "tiny", "PPO", "for", "the", "tests"]
    assert lines[2].split() == ["beta", "ppo", "scratch", "300"]


def test_load_and_evaluate_by_name(packaged_root):
    agent = load_agent("alpha")
    assert agent.name == "alpha" and agent.config == tiny(seed=0)
    by_path = load_agent(packaged_root / "alpha")
    for key, value in weights(by_path).items():
        np.testing.assert_array_equal(weights(agent)[key], value)
    resolved = ev.resolve_policy("beta")
    assert isinstance(resolved, ev.Agent) and resolved.config.seed == 1
    assert ev.resolve_policy("nominal") == ev.Baseline("nominal")  # baselines are unchanged


def test_an_existing_path_wins_over_a_name(packaged_root, tmp_path, monkeypatch):
    shutil.copytree(packaged_root / "beta", tmp_path / "alpha")  # ./alpha is beta's run
    monkeypatch.chdir(tmp_path)
    assert packaged.resolve_model("alpha") == tmp_path.joinpath("alpha").relative_to(tmp_path)
    assert load_agent("alpha").config.seed == 1
    assert ev.resolve_policy("alpha").config.seed == 1
    assert packaged.resolve_model(packaged_root / "alpha" / "model.zip") == packaged_root / "alpha" / "model.zip"


def test_unknown_names_list_the_packaged_models(packaged_root):
    names = r"\['alpha', 'beta'\]"
    with pytest.raises(ValueError, match=r"no packaged model of that name; packaged models: " + names):
        packaged.resolve_model("gamma")
    with pytest.raises(ValueError, match=r"no model file .*'gamma'.*" + names):
        load_agent("gamma")
    with pytest.raises(ValueError, match=r"a packaged model " + names + r", 'linear-guidance' .*, or one of .*'nominal'"):
        ev.resolve_policy("gamma")


def test_evaluate_cli_accepts_a_name(packaged_root, tmp_path):
    out = tmp_path / "eval.json"
    assert cli.main(["evaluate", "--model", "alpha", "--json", str(out), "--quiet",
                     "--cache", str(tmp_path / "cache")]) == 0
    report = json.loads(out.read_text())
    assert report["policy"] == "alpha" and len(report["episodes"]) == 1


def test_fine_tune_from_a_name(packaged_root, tmp_path):
    config = tiny(seed=7, total_timesteps=0)  # no RL: the new run is the source model
    train(config, tmp_path / "copy", progress=False, init_from="alpha")
    record = json.loads((tmp_path / "copy" / "run.json").read_text())
    assert record["init_from"] == str(packaged_root / "alpha")
    source, copy = load_agent("alpha"), load_agent(tmp_path / "copy")
    for key, value in weights(source).items():
        np.testing.assert_array_equal(weights(copy)[key], value)
    np.testing.assert_array_equal(copy.obs_normalizer.obs_rms.mean, source.obs_normalizer.obs_rms.mean)
    assert np.any(source.obs_normalizer.obs_rms.mean != 0.0)

    # ... and it trains on from there
    train(config.replace(total_timesteps=300), tmp_path / "tuned", progress=False, init_from="alpha")
    tuned = load_agent(tmp_path / "tuned")
    assert any(np.any(weights(tuned)[k] != v) for k, v in weights(source).items())


def test_fine_tune_refuses_what_does_not_fit(packaged_root, tmp_path):
    with pytest.raises(ValueError, match="its algo is 'ppo', the configuration's 'sac'"):
        train(tiny(algo="sac", algo_kwargs={"learning_starts": 0}), tmp_path / "a", progress=False,
              init_from="alpha")
    bigger = dict(FAST_PPO, policy_kwargs={"net_arch": [8]})
    with pytest.raises(ValueError, match="does not fit the configuration's policy_kwargs"):
        train(tiny(algo_kwargs=bigger), tmp_path / "b", progress=False, init_from="alpha")
    with pytest.raises(ValueError, match="cannot be combined with resume"):
        train(tiny(), tmp_path / "c", progress=False, resume=True, init_from="alpha")
    with pytest.raises(ValueError, match="no packaged model of that name"):
        train(tiny(), tmp_path / "d", progress=False, init_from="gamma")


def test_train_cli_has_init_from():
    args = cli.build_parser().parse_args(["train", "--init-from", "ppo_residual"])
    assert args.init_from == "ppo_residual"
