"""The scorer (``training/evaluation/evaluate.py``) and its plots (``training/evaluation/plots.py``)."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np
import pytest

from orbit_env.envs import ELEMENT_NAMES, OrbitRaisingEnv
from orbit_env.scenario import Scenario
from training.evaluation import evaluate as ev
from training.references import sets as references
from training.experts.ddp_policy import DDPPolicy
from training.evaluation.plots import episode_plots
from orbit_env.score import SCORE_NAMES

PAPER = Scenario.paper()
SMALL = Scenario.paper().replace(n_stages=60)  # DDP converges in ~0.05 s (checked below)
ROW_KEYS = {"episode", "scenario", "repeat", "seed", "is_success", "end_reason", "terminal_error",
            "score_error", "cost_N2s", "ddp_cost_N2s", "gap", "ddp_converged", "final_mass_kg", "steps", "return", "wall_s",
            "propellant_kg", "ddp_propellant_kg", "propellant_gap"}
SUMMARY_KEYS = {"n_episodes", "n_success", "success_rate", "n_ddp_converged", "mean_gap", "mean_gap_all",
                "gap_p50", "gap_p90", "gap_p95", "gap_max", "mean_cost_N2s", "mean_ddp_cost_N2s",
                "mean_abs_terminal_error", "mean_score_error", "end_reasons", "wall_s", "mean_propellant_gap",
                "propellant_gap_max"}


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> str:
    """One reference cache for the module: each scenario is solved once."""
    return str(tmp_path_factory.mktemp("refs"))


def _strip_wall(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


class TinyAgent:
    """The smallest object satisfying :class:`training.evaluation.evaluate.Agent` around an SB3 model."""

    def __init__(self, model: Any, name: str = "ppo-tiny") -> None:
        self.model = model
        self.name = name
        self.env_kwargs: dict[str, Any] = {}

    def wrap_env(self, env, reference_fn):
        return env

    def predict(self, observation, deterministic=True):
        return self.model.predict(observation, deterministic=deterministic)


# ------------------------------------------------------------------------------ baselines
def test_small_scenario_ddp_converges(cache):
    ref = references.reference_for(SMALL, cache)
    assert ref.converged and ref.thrust_N.shape == (60, 3)


def test_closed_loop_without_neighbouring_gains_flies_the_ddp_gains(cache):
    """A reference without neighbouring-optimal gains (an infeasible target certified by the
    restoration has none) is flown with the DDP's own gains instead of failing the evaluation."""
    import dataclasses

    ref = references.reference_for(SMALL, cache)
    bare = dataclasses.replace(ref, feedback_neighbouring=None)
    policy = ev.Baseline("ddp-closed-loop").policy_for(SMALL, bare)
    assert policy.mode == "closed_loop_beta"
    assert ev.Baseline("ddp-closed-loop").policy_for(SMALL, ref).mode == "closed_loop"


def test_open_loop_replays_the_ddp_on_the_paper_case(cache):
    out = ev.evaluate("ddp-open-loop", PAPER, cache_root=cache)
    row = out["episodes"][0]
    assert out["success_rate"] == 1.0 and row["is_success"] and row["ddp_converged"]
    assert abs(row["gap"]) < 1e-9 and abs(out["mean_gap"]) < 1e-9
    assert row["steps"] == PAPER.n_stages and row["end_reason"] == "final_time"


def test_nominal_fails_and_its_gap_is_computed(cache):
    out = ev.evaluate("nominal", PAPER, cache_root=cache)
    row = out["episodes"][0]
    assert not row["is_success"] and out["success_rate"] == 0.0
    # 0.6 N tangential for 24 h costs 0.36 * 86400 N^2 s, cheaper than the DDP optimum.
    assert row["cost_N2s"] == pytest.approx(0.6**2 * PAPER.tof_s, rel=1e-6)  # float32 action
    assert row["gap"] == pytest.approx(row["cost_N2s"] / row["ddp_cost_N2s"] - 1.0, rel=1e-12)
    assert out["mean_gap"] is None  # no successful episode
    assert out["summary"]["mean_gap_all"] == pytest.approx(row["gap"])


def test_json_keys_and_rows_agree_with_a_manual_rollout(cache, tmp_path):
    out = ev.evaluate("ddp-closed-loop", SMALL, cache_root=cache, seed=3)
    path = ev.write_json(out, tmp_path / "eval.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == ev.FORMAT == "orbit-raising.evaluation/1"
    for key in ("success_rate", "mean_gap", "summary", "episodes", "policy", "scenarios", "seed", "perturbation"):
        assert key in doc
    assert doc["policy"] == "ddp-closed-loop" and doc["seed"] == 3 and "comparison" not in doc
    assert set(doc["summary"]) == SUMMARY_KEYS
    assert set(doc["episodes"][0]) == ROW_KEYS
    assert set(doc["episodes"][0]["terminal_error"]) == set(ELEMENT_NAMES)
    assert Scenario.from_dict(doc["scenarios"][0]) == SMALL
    assert doc["perturbation"]["missed_thrust_windows"] == 0 and doc["perturbation_name"] == "none"

    # Manual rollout of the same policy in the same environment.
    ref = references.reference_for(SMALL, cache)
    policy = DDPPolicy(ref, "closed_loop", dtype=np.float64)
    env = OrbitRaisingEnv(scenario=SMALL)
    obs, _ = env.reset(seed=doc["episodes"][0]["seed"], options={"scenario": SMALL})
    steps, total, done = 0, 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.predict(obs)[0])
        steps, total, done = steps + 1, total + reward, terminated or truncated
    row = doc["episodes"][0]
    assert row["steps"] == steps and row["is_success"] == info["is_success"]
    assert row["end_reason"] == info["end_reason"]
    assert row["cost_N2s"] == info["cost_N2s"] and row["return"] == pytest.approx(total, rel=1e-12)
    assert [row["terminal_error"][k] for k in ELEMENT_NAMES] == pytest.approx(info["terminal_error"].tolist(),
                                                                               rel=0, abs=0)
    assert row["final_mass_kg"] == pytest.approx(env.state[6] * SMALL.reference.mass_kg, rel=1e-12)
    assert row["final_mass_kg"] < SMALL.m0_kg
    assert row["ddp_cost_N2s"] == ref.cost_N2s and row["gap"] == pytest.approx(info["cost_N2s"] / ref.cost_N2s - 1)


def test_markdown_has_summary_and_episode_rows(cache):
    out = ev.evaluate("nominal", SMALL, cache_root=cache, episodes_per_scenario=2)
    text = ev.to_markdown(out)
    assert "## Summary" in text and "## Episodes of `nominal`" in text
    assert text.count("| nominal |") == 1
    assert "\n| 1 | 0 |" in text  # second episode row


# ---------------------------------------------------------------------------- references
def test_references_are_cached(cache, monkeypatch):
    ev.evaluate("ddp-open-loop", SMALL, cache_root=cache)  # solved here or by an earlier test
    n_entries = len(references.ReferenceSet(cache).entries())

    def no_solve():
        raise AssertionError("the cached reference was solved again")

    monkeypatch.setattr(references, "_default_solve", no_solve)
    out = ev.evaluate("ddp-closed-loop", SMALL, cache_root=cache)
    assert out["episodes"][0]["ddp_converged"]
    assert len(references.ReferenceSet(cache).entries()) == n_entries


# -------------------------------------------------------------------------------- seeding
def test_same_seed_same_results_under_all_perturbations(cache):
    kw = {"cache_root": cache, "episodes_per_scenario": 2, "perturbation": "all"}
    a = ev.evaluate("ddp-closed-loop", SMALL, seed=7, **kw)
    b = ev.evaluate("ddp-closed-loop", SMALL, seed=7, **kw)
    c = ev.evaluate("ddp-closed-loop", SMALL, seed=8, **kw)
    assert _strip_wall(a["episodes"]) == _strip_wall(b["episodes"])
    assert a["episodes"][0]["seed"] != a["episodes"][1]["seed"]
    assert a["episodes"][0]["cost_N2s"] != a["episodes"][1]["cost_N2s"]  # repeats differ by seed
    assert [r["seed"] for r in a["episodes"]] != [r["seed"] for r in c["episodes"]]
    assert a["perturbation_name"] == "all"


def test_missed_thrust_open_and_closed_loop_see_the_same_windows(cache, capsys):
    out = ev.compare(["ddp-open-loop", "ddp-closed-loop"], PAPER, cache_root=cache, episodes_per_scenario=4,
                     seed=0, perturbation="missed-thrust", trajectories=True)
    trs = out["comparison_trajectories"]
    for ol, cl in zip(trs["ddp-open-loop"], trs["ddp-closed-loop"]):
        assert ol["seed"] == cl["seed"]
        assert ol["missed_thrust"].any() and np.array_equal(ol["missed_thrust"], cl["missed_thrust"])
        # the executed thrust is zero exactly inside the missed windows
        np.testing.assert_array_equal(np.linalg.norm(ol["thrust_N"], axis=1) == 0.0, ol["missed_thrust"])
    assert list(out["comparison"]) == ["ddp-open-loop", "ddp-closed-loop"]
    assert out["success_rate"] == out["comparison"]["ddp-open-loop"]["success_rate"]
    text = ev.to_markdown(out)
    assert "## Side by side" in text
    with capsys.disabled():  # the side-by-side numbers the report quotes
        print("\nmissed-thrust, paper case, 4 episodes, seed 0:")
        for name, s in out["comparison"].items():
            print(f"  {name}: success {s['n_success']}/{s['n_episodes']}, mean gap (all) "
                  f"{100 * s['mean_gap_all']:.3f} %, mean |da| {s['mean_abs_terminal_error']['a_km']:.3f} km")


# --------------------------------------------------------------------------------- agents
def test_tiny_sb3_agent_is_scored_end_to_end(cache, tmp_path):
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", OrbitRaisingEnv(scenario=SMALL), n_steps=64, batch_size=64, n_epochs=1,
                seed=0, device="cpu")
    model.learn(64)
    agent = TinyAgent(model)
    assert isinstance(agent, ev.Agent)
    out = ev.compare([agent, "ddp-closed-loop"], SMALL, cache_root=cache, episodes_per_scenario=2,
                     perturbation="thrust-errors", trajectories=True)
    assert out["policy"] == "ppo-tiny" and set(out["comparison"]) == {"ppo-tiny", "ddp-closed-loop"}
    for row in out["episodes"]:
        assert 1 <= row["steps"] <= SMALL.n_stages and math.isfinite(row["cost_N2s"]) and math.isfinite(row["gap"])
    assert [r["seed"] for r in out["episodes"]] == [r["seed"] for r in out["comparison_episodes"]["ddp-closed-loop"]]
    doc = json.loads(ev.write_json(out, tmp_path / "agent.json").read_text())
    assert "comparison_trajectories" not in doc and set(doc["comparison"]["ppo-tiny"]) == SUMMARY_KEYS
    paths = episode_plots(out, tmp_path / "plots", episodes=[0, 1])
    assert len(paths) == 4 and all(p.exists() and p.stat().st_size > 10_000 for p in paths)


def test_a_trained_run_is_resolved_and_scored(tmp_path, cache):
    pytest.importorskip("training.rl.train")
    from training.rl.config import TrainConfig
    from training.rl.train import train

    # The run's paper reference, solved here in-process (no worker pool to spawn).
    references.generate_references([PAPER], tmp_path / "refs" / "paper", backend="serial", progress=False)
    config = TrainConfig(algo="ppo", mode="residual", scenarios="paper", total_timesteps=300, n_envs=1,
                         vec_env="dummy", checkpoint_every_steps=300,
                         algo_kwargs={"n_steps": 300, "batch_size": 300, "n_epochs": 1},
                         references={"n_scenarios": 1, "seed": 0, "path": str(tmp_path / "refs" / "x")})
    train(config, tmp_path / "run", progress=False, reference_workers=1)
    agent = ev.resolve_policy(str(tmp_path / "run"))
    assert isinstance(agent, ev.Agent)
    out = ev.compare([agent, "ddp-closed-loop"], PAPER, cache_root=cache, perturbation="missed-thrust")
    assert out["policy"] == "run" and out["episodes"][0]["steps"] == PAPER.n_stages
    # a residual agent acts around the DDP closed loop: same missed windows, similar outcome
    assert out["episodes"][0]["seed"] == out["comparison_episodes"]["ddp-closed-loop"][0]["seed"]
    assert abs(out["episodes"][0]["gap"]) < 0.2


def test_resolve_policy():
    assert ev.resolve_policy("nominal") == ev.Baseline("nominal")
    with pytest.raises(ValueError, match="model must be .*ddp-open-loop"):
        ev.resolve_policy("no/such/run")
    with pytest.raises(ValueError, match="baseline must be one of"):
        ev.Baseline("ddp")


# ---------------------------------------------------------------------------------- plots
def test_plots_need_trajectories_and_are_written(cache, tmp_path):
    out = ev.evaluate("ddp-closed-loop", SMALL, cache_root=cache, trajectories=True)
    tr = out["trajectories"][0]
    assert tr["thrust_N"].shape == (60, 3) and tr["elements"].shape == (61, 6) and tr["t_s"].shape == (61,)
    paths = episode_plots(out, tmp_path)
    assert [p.name for p in paths] == ["episode0_thrust.png", "episode0_elements.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
    with pytest.raises(ValueError, match="episodes must be in"):
        episode_plots(out, tmp_path, episodes=[5])
    with pytest.raises(ValueError, match="trajectories=True"):
        episode_plots(ev.evaluate("nominal", SMALL, cache_root=cache), tmp_path)


# ------------------------------------------------------------------------------------ CLI
def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="orbit-raising")
    ev.register_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.handler(args)


def test_cli_compare_writes_json_markdown_and_plots(cache, tmp_path, capsys):
    js, md, plots = tmp_path / "e.json", tmp_path / "e.md", tmp_path / "plots"
    rc = _cli(["evaluate", "--model", "nominal", "--scenarios", "paper", "--episodes", "2", "--seed", "1",
               "--json", str(js), "--markdown", str(md), "--plots", str(plots), "--plot-episodes", "1",
               "--perturbation", "missed-thrust", "--compare", "--cache", cache, "--quiet"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "## Summary" in out and "| ddp-closed-loop |" in out and "## Episodes" not in out  # --quiet
    doc = json.loads(js.read_text())
    assert list(doc["comparison"]) == ["nominal", "ddp-open-loop", "ddp-closed-loop"]
    assert doc["scenario_set"] == {"kind": "paper", "episodes": 2, "seed": 1, "split": "test", "preset": None}
    assert doc["preset"] is None
    assert len(doc["episodes"]) == 2 and doc["perturbation"]["missed_thrust_windows"] == 2
    assert "## Episodes of `nominal`" in md.read_text()
    assert sorted(p.name for p in plots.iterdir()) == ["episode1_elements.png", "episode1_thrust.png"]


def test_cli_random_scenarios_are_the_held_out_split():
    from training.references.scenarios import scenario_set

    scenarios, per = ev.scenarios_for("random", 3, 5)
    assert per == 1 and scenarios == scenario_set("random", 3, 5, split="test")
    assert scenarios != scenario_set("random", 3, 5, split="train")
    scenarios, per = ev.scenarios_for("paper", 4, 5)
    assert scenarios == [PAPER] and per == 4


def test_presets_draw_their_own_held_out_split():
    from training.references.scenarios import scenario_set

    scenarios, per = ev.scenarios_for("random", 3, 5, preset="many-rev")
    assert per == 1 and scenarios == scenario_set("random", 3, 5, split="test", preset="many-rev")
    assert scenarios != scenario_set("random", 3, 5, split="train", preset="many-rev")
    assert all(s.n_stages == 6000 for s in scenarios)
    with pytest.raises(ValueError, match=r"preset must be one of \['paper', 'wide-leo', 'many-rev', 'eclipse'\]"):
        ev.scenarios_for("random", 3, 5, preset="geo")
    with pytest.raises(ValueError, match="preset 'wide-leo' needs scenarios 'random'"):
        ev.scenarios_for("paper", 3, 5, preset="wide-leo")


def test_cli_preset_scores_held_out_draws_of_the_preset(cache, tmp_path):
    js = tmp_path / "w.json"
    rc = _cli(["evaluate", "--model", "nominal", "--preset", "wide-leo", "--episodes", "2", "--seed", "3",
               "--json", str(js), "--cache", cache, "--quiet"])
    assert rc == 0
    doc = json.loads(js.read_text())
    assert doc["preset"] == "wide-leo" and doc["scenario_set"]["preset"] == "wide-leo"
    assert doc["scenario_set"]["kind"] == "random"
    want, _ = ev.scenarios_for("random", 2, 3, preset="wide-leo")
    assert doc["scenarios"] == [s.to_dict() for s in want]
    assert set(doc["episodes"][0]["score_error"]) == set(SCORE_NAMES)


@pytest.mark.parametrize("argv, match", [
    (["--scenarios", "all"], r"scenarios must be one of \('paper', 'random'\)"),
    (["--perturbation", "wind"], r"perturbation must be one of \('none', 'missed-thrust'"),
    (["--episodes", "0"], "episodes must be an integer >= 1"),
    (["--preset", "geo"], r"preset must be one of \['paper', 'wide-leo', 'many-rev', 'eclipse'\]"),
    (["--preset", "wide-leo", "--scenarios", "paper"], "preset 'wide-leo' needs scenarios 'random'"),
    (["--model", "missing-run"], "model must be .*a path to a trained run"),
    (["--plots", "p", "--plot-episodes", "3"], r"plot-episodes must be .* in \[0, 1\)"),
])
def test_cli_bad_input_names_the_field(argv, match, tmp_path, cache):
    base = {"--model": "nominal", "--json": str(tmp_path / "x.json"), "--cache": cache}
    args = [a for k, v in base.items() if k not in argv for a in (k, v)]
    with pytest.raises(ValueError, match=match):
        _cli(["evaluate", *args, *argv])


def test_cli_checks_its_outputs_before_the_episodes(tmp_path, cache, monkeypatch):
    # an unusable output is refused up front: no episode is flown, nothing is lost
    flown = []
    monkeypatch.setattr(ev, "evaluate", lambda *a, **k: flown.append(1) or pytest.fail("evaluated"))
    folder, blocker = tmp_path / "folder", tmp_path / "file"
    folder.mkdir()
    blocker.write_text("x")
    base = ["evaluate", "--model", "nominal", "--cache", cache]
    cases = [
        (["--json", str(folder)], r"--json .* is a folder; give a file name"),
        (["--json", str(blocker / "e.json")], r"--json .* is a file, not a folder"),
        (["--json", str(tmp_path / "e.json"), "--markdown", str(folder)], r"--markdown .* is a folder"),
        (["--json", str(tmp_path / "e.json"), "--plots", str(blocker)], r"--plots .* is a file, not a folder"),
        (["--json", str(tmp_path / "e.json"), "--cache", str(blocker)], r"--cache .* is a file, not a folder"),
    ]
    for argv, match in cases:
        with pytest.raises(ValueError, match=match):
            _cli(base + argv)
    assert not flown and not (tmp_path / "e.json").exists()


def test_orbit_raising_main_prints_the_error(tmp_path, capsys):
    pytest.importorskip("training.rl.train")
    from training.cli import main

    assert main(["evaluate", "--model", "nominal", "--scenarios", "moon", "--json", str(tmp_path / "x.json")]) == 2
    assert "scenarios must be one of" in capsys.readouterr().err
