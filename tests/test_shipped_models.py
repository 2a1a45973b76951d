"""The agents shipped under training/models/ reproduce their committed evaluation rows."""

from __future__ import annotations

import json
import pathlib

import pytest

pytest.importorskip("stable_baselines3")

from training.evaluate import evaluate  # noqa: E402
from training.scenarios import scenario_set  # noqa: E402
from training.train import load_agent  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1] / "training"
SHIPPED = sorted(p for p in (ROOT / "models").iterdir() if p.is_dir())
N_CHECK = 3  # episodes re-run per (model, perturbation): the rest is the same code path


def test_a_residual_agent_is_shipped():
    assert any(load_agent(p).config.mode == "residual" for p in SHIPPED), SHIPPED


@pytest.mark.parametrize("model_dir", SHIPPED, ids=lambda p: p.name)
@pytest.mark.parametrize("perturbation", ["none", "missed-thrust"])
def test_shipped_agent_reproduces_its_evaluation(model_dir, perturbation, tmp_path):
    report = json.loads((ROOT / "results" / f"{model_dir.name}_{perturbation}.json").read_text())
    assert report["policy"] == model_dir.name and report["perturbation_name"] == perturbation
    assert len(report["episodes"]) == 100  # the report is over 100 held-out scenarios
    agent = load_agent(model_dir)
    scenarios = scenario_set("random", N_CHECK, report["seed"], split="test")
    got = evaluate(agent, scenarios, seed=report["seed"], perturbation=perturbation,
                   cache_root=tmp_path / "cache")
    for new, old in zip(got["episodes"], report["episodes"][:N_CHECK]):
        assert new["seed"] == old["seed"]
        assert new["is_success"] == old["is_success"]
        assert new["cost_N2s"] == pytest.approx(old["cost_N2s"], rel=1e-6)
        assert new["ddp_cost_N2s"] == pytest.approx(old["ddp_cost_N2s"], rel=1e-9)
