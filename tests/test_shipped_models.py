"""The agents shipped under training/models/ reproduce their committed evaluation rows."""

from __future__ import annotations

import json
import pathlib

import pytest

pytest.importorskip("stable_baselines3")

from orbit_env.envs import DEFAULT_SUCCESS_TOLERANCE, ELEMENT_NAMES  # noqa: E402
from training.evaluation.evaluate import evaluate  # noqa: E402
from training.references.scenarios import scenario_set  # noqa: E402
from training.rl.train import load_agent  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1] / "training"
SHIPPED = sorted(p for p in (ROOT / "models").iterdir() if p.is_dir())
N_CHECK = 3  # episodes re-run per (model, perturbation): the rest is the same code path
#: Relative tolerance of a re-flown episode's cost against the committed one. The episodes are
#: 600 steps of a float32 network whose last bits differ between processors and BLAS builds;
#: the machine that wrote the evaluations and an AMD EPYC one differ by at most 2.4e-8
#: (``ppo_residual``; 1.4e-9 for the standalone policies), a fortieth of this.
COST_RTOL = 1e-6
#: The same for the DDP reference's cost: each reference is solved again, to the solver's
#: tolerances, on a path whose last bits differ by machine; measured differences are at most
#: 5.9e-11, and Newton's quadratic convergence keeps a converged cost far inside ``tol_cost``.
DDP_COST_RTOL = 1e-9
#: A committed success decision is compared only where no scored element is within this
#: fraction of its tolerance's edge (every checked episode is far from it: 0.68 or more).
SUCCESS_MARGIN = 1e-3


def test_a_residual_agent_is_shipped():
    assert any(load_agent(p).config.mode == "residual" for p in SHIPPED), SHIPPED


def _report(model_dir: pathlib.Path, perturbation: str) -> tuple[dict, str]:
    """The committed evaluation of a shipped model and its preset: ``results/<name>_<p>.json``
    (the paper preset), else ``results/presets/<name>_<preset>_<p>.json`` of the first preset
    its configuration names."""
    flat = ROOT / "results" / f"{model_dir.name}_{perturbation}.json"
    if flat.exists():
        return json.loads(flat.read_text()), "paper"
    preset = load_agent(model_dir).config.presets[0]
    path = ROOT / "results" / "presets" / f"{model_dir.name}_{preset}_{perturbation}.json"
    return json.loads(path.read_text()), preset


def _scores(row: dict, names: tuple[str, ...]) -> list[float]:
    # rows written before the score existed hold the Keplerian errors (paper preset: the same)
    if "score_error" in row:
        return list(row["score_error"].values())[:len(names)]
    return [abs(row["terminal_error"][n]) for n in names]


@pytest.mark.parametrize("model_dir", SHIPPED, ids=lambda p: p.name)
@pytest.mark.parametrize("perturbation", ["none", "missed-thrust"])
def test_shipped_agent_reproduces_its_evaluation(model_dir, perturbation, tmp_path):
    report, preset = _report(model_dir, perturbation)
    assert report["policy"] == model_dir.name and report["perturbation_name"] == perturbation
    assert report.get("preset") in (None, preset)
    assert len(report["episodes"]) == 100  # the report is over 100 held-out scenarios
    agent = load_agent(model_dir)
    scenarios = scenario_set("random", N_CHECK, report["seed"], split="test", preset=preset)
    got = evaluate(agent, scenarios, seed=report["seed"], perturbation=perturbation,
                   cache_root=tmp_path / "cache")
    scored = ELEMENT_NAMES if agent.env_kwargs.get("rendezvous", True) else ELEMENT_NAMES[:5]
    for new, old in zip(got["episodes"], report["episodes"][:N_CHECK]):
        assert new["seed"] == old["seed"]
        edge = min(abs(1.0 - v / DEFAULT_SUCCESS_TOLERANCE[n]) for n, v in zip(scored, _scores(old, scored)))
        assert edge > SUCCESS_MARGIN, (old["episode"], edge)  # a decision round-off cannot flip
        assert new["is_success"] == old["is_success"]
        assert new["cost_N2s"] == pytest.approx(old["cost_N2s"], rel=COST_RTOL)
        assert new["ddp_cost_N2s"] == pytest.approx(old["ddp_cost_N2s"], rel=DDP_COST_RTOL)
