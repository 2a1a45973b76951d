"""DAgger from the DDP: expert labels, re-solves, rollouts, aggregation and resume."""

from __future__ import annotations

import json

import numpy as np
import pytest

import orbit_env
from ddp_baseline import solve
from orbit_env.envs import OrbitRaisingEnv
from orbit_env.envs.guidance import GUIDANCE_SIZE
from training.imitation.dagger import label_rollouts, resolve_remaining, run_dagger, torch_policy
from training.experts.bank import DEFAULT_TRUST, ExpertBank, adimensional_to_physical, scenario_from_state
from training.imitation.rollout import observe_states, rollout


@pytest.fixture(scope="module")
def paper_reference():
    return solve(orbit_env.Scenario.paper())


@pytest.fixture(scope="module")
def guidance_options():
    return OrbitRaisingEnv(observation="guidance").options


def test_bank_labels_are_the_ddp_controls_on_the_reference(paper_reference):
    bank = ExpertBank.from_results([paper_reference])
    n = paper_reference.scenario.n_stages
    states = adimensional_to_physical(paper_reference.states[:n], paper_reference.scenario)
    a, ok = bank.labels(np.zeros(n, dtype=np.int64), np.arange(n), states)
    assert ok.all()
    np.testing.assert_allclose(a * 1.5, paper_reference.thrust_N, atol=1e-12)
    # Off the reference: thrust + K dx, and untrusted beyond the trust box.
    dx = np.zeros((n, 7))
    dx[:, 0] = 2.0  # km in p
    a2, ok2 = bank.labels(np.zeros(n, dtype=np.int64), np.arange(n), states + dx)
    assert ok2.all()
    assert not np.allclose(a2, a)
    dx[:, 0] = 2.0 * DEFAULT_TRUST[0]
    _, ok3 = bank.labels(np.zeros(n, dtype=np.int64), np.arange(n), states + dx)
    assert not ok3.any()


def test_resolve_from_a_reference_state_reproduces_the_rest(paper_reference):
    # Bellman: the optimum from a state on the optimal path is the rest of that path.
    k = 300
    state = adimensional_to_physical(paper_reference.states[k], paper_reference.scenario)
    res = resolve_remaining(paper_reference.scenario, k, state, paper_reference.thrust_N[k:], True)
    assert res is not None and res.converged
    np.testing.assert_allclose(res.thrust_N, paper_reference.thrust_N[k:], atol=2e-4)  # N
    sub = scenario_from_state(paper_reference.scenario, k, state)
    assert sub.n_stages == 300 and sub.tof_s == pytest.approx(300 * 144.0)


def test_neighbouring_labels_agree_with_a_resolve(paper_reference):
    # The linear law's label at a state 3 km off in p (inside the trust box) against the
    # first control of a DDP re-solve from that state: within 1 % of u_max per component.
    k = 200
    bank = ExpertBank.from_results([paper_reference])
    state = adimensional_to_physical(paper_reference.states[k], paper_reference.scenario)
    state[0] += 3.0
    label, ok = bank.labels(np.array([0]), np.array([k]), state[None])
    assert ok.all()
    res = resolve_remaining(paper_reference.scenario, k, state, paper_reference.thrust_N[k:], True)
    assert res is not None
    resolved = res.thrust_N[0] / 1.5
    np.testing.assert_allclose(label[0], resolved, atol=0.01)
    # ... while the reference's own control at that stage is further off.
    assert np.max(np.abs(paper_reference.thrust_N[k] / 1.5 - resolved)) > 0.01


def test_rollout_of_the_expert_reproduces_the_reference(paper_reference, guidance_options):
    bank = ExpertBank.from_results([paper_reference])
    roll = rollout(lambda obs, stage, states: bank.labels(np.zeros(len(obs), dtype=np.int64), stage, states)[0],
                   [paper_reference.scenario], guidance_options)
    assert roll.success.all() and roll.alive.all()
    assert roll.cost_N2s[0] == pytest.approx(paper_reference.cost_N2s, rel=1e-12)
    np.testing.assert_allclose(roll.states[0], adimensional_to_physical(paper_reference.states, paper_reference.scenario),
                               rtol=1e-12, atol=1e-9)
    # The observations are the environment's.
    env = OrbitRaisingEnv(observation="guidance")
    obs, _ = env.reset()
    np.testing.assert_array_equal(roll.observations[0, 0], obs)
    obs_again = observe_states(roll.states[0, :5], np.arange(5), [paper_reference.scenario], np.zeros(5, int),
                               guidance_options)
    np.testing.assert_allclose(obs_again, roll.observations[0, :5], rtol=1e-6, atol=1e-6)


def test_label_rollouts_resolves_where_the_reference_is_not_trusted(paper_reference, guidance_options):
    # A policy that flies 0.6 N tangential: it leaves the trust box early, so labels come
    # from re-solves (and states nobody covers are dropped).
    bank = ExpertBank.from_results([paper_reference])
    roll = rollout(lambda obs, stage, states: np.tile([0.4, 0.0, 0.0], (len(obs), 1)),
                   [paper_reference.scenario], guidance_options)
    obs, act, stats = label_rollouts(roll, np.array([0]), bank, [paper_reference.scenario], guidance_options,
                                     rendezvous=True, max_resolves=2, min_resolve_stages=60, workers=1)
    assert stats["resolves"] >= 1
    assert stats["resolve_labels"] > 0
    assert stats["reference_labels"] < roll.alive.sum()
    assert obs.shape[1] == GUIDANCE_SIZE and len(obs) == len(act) == stats["labelled"]
    assert np.all(np.linalg.norm(act, axis=1) <= 1.0 + 1e-12)


def _settings(rounds):
    return dict(rounds=rounds, rollouts_per_round=2, noisy_rollouts_per_reference=1, demo_noise=0.05,
                epochs_first=1, epochs_per_round=1, batch_size=512, learning_rate=1e-3, trust_scale=1.0,
                max_resolves_per_rollout=1, min_resolve_stages=60, workers=1, correction_shrink=1.0)


def test_dagger_aggregates_and_resumes(paper_reference, guidance_options, tmp_path):
    import torch as th
    from stable_baselines3 import PPO

    from training.rl.guidance_policy import CostateGuidancePolicy

    th.manual_seed(0)
    second = solve(orbit_env.ScenarioSampler().sample(np.random.default_rng(5)))
    assert second.converged
    refs = [paper_reference, second]
    env = OrbitRaisingEnv(observation="guidance")
    model = PPO(CostateGuidancePolicy, env, policy_kwargs={"net_arch": {"pi": [32], "vf": [16]}}, device="cpu")
    validation = [orbit_env.Scenario.paper()]
    h1 = run_dagger(model.policy, refs, guidance_options, _settings(1), tmp_path, validation, seed=0,
                    log=lambda s: None)
    assert [r["round"] for r in h1["rounds"]] == [0, 1]
    n0, n1 = h1["rounds"][0]["samples"], h1["rounds"][1]["samples"]
    # Round 1 keeps round 0's data and adds the labelled states of its rollouts.
    assert n1 == n0 + h1["rounds"][1]["stats"]["labelled"]
    assert h1["rounds"][1]["stats"]["labelled"] > 0
    # Resume: a later call with more rounds continues from the saved round, not from scratch.
    messages = []
    model2 = PPO(CostateGuidancePolicy, env, policy_kwargs={"net_arch": {"pi": [32], "vf": [16]}}, device="cpu")
    h2 = run_dagger(model2.policy, refs, guidance_options, _settings(2), tmp_path, validation, seed=0,
                    log=messages.append)
    assert any("resuming after round 1" in m for m in messages)
    assert h2["rounds"][:2] == h1["rounds"]
    assert h2["rounds"][2]["samples"] == n1 + h2["rounds"][2]["stats"]["labelled"]
    assert json.loads((tmp_path / "dagger" / "log.json").read_text()) == h2
    # The saved weights of round 1 were loaded before round 2 trained on.
    state1 = th.load(tmp_path / "dagger" / "policy_round1.pt")
    assert set(state1) == set(model2.policy.state_dict())
    act = torch_policy(model2.policy)(np.zeros((1, GUIDANCE_SIZE), dtype=np.float32), np.zeros(1), np.zeros((1, 7)))
    assert act.shape == (1, 3) and np.all(np.abs(act) <= 1.0)


def test_correction_fades_out_at_the_end_shrinks_and_survives_save(tmp_path):
    import gymnasium as gym
    import torch as th
    from stable_baselines3 import PPO

    import orbit_env
    from orbit_env.envs.guidance import MULTIPLIERS
    from training.rl.guidance_policy import CostateGuidancePolicy

    env = gym.make(orbit_env.GUIDANCE_ENV_ID)
    kwargs = {"net_arch": {"pi": [16], "vf": [16]}, "correction_fade": 0.2}
    model = PPO(CostateGuidancePolicy, env, policy_kwargs=kwargs, device="cpu")
    with th.no_grad():
        model.policy.mlp_extractor.multiplier_net[-1].bias.fill_(0.3)
    obs = np.tile(env.reset(seed=0)[0], (4, 1))
    obs[:, 15] = [1.0, 0.2, 0.1, 0.0]  # fraction of the time of flight left
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    for policy in (model.policy, loaded.policy):
        lam = policy.mlp_extractor.multipliers(th.as_tensor(obs)).detach().numpy()
        np.testing.assert_allclose(lam - obs[:, MULTIPLIERS:MULTIPLIERS + 6],
                                   np.array([1.0, 1.0, 0.5, 0.0])[:, None] * 0.3 * np.ones((4, 6)), atol=1e-6)
    with pytest.raises(ValueError, match="correction_fade"):
        PPO(CostateGuidancePolicy, env, policy_kwargs={"correction_fade": 1.5}, device="cpu")
    # Shrinking scales the correction; 0 leaves the analytic law.
    for factor, left in ((0.5, 0.15), (0.0, 0.0)):
        model.policy.shrink_correction(factor)
        lam = model.policy.mlp_extractor.multipliers(th.as_tensor(obs[:1])).detach().numpy()
        np.testing.assert_allclose(lam - obs[:1, MULTIPLIERS:MULTIPLIERS + 6], left, atol=1e-6)
    with pytest.raises(ValueError, match="factor"):
        model.policy.shrink_correction(2.0)


@pytest.mark.parametrize("value", [-0.1, 1.5, True, "half"])
def test_config_refuses_a_bad_correction_shrink(value):
    from training.rl.config import TrainConfig

    with pytest.raises(ValueError, match="dagger.correction_shrink must be a number in"):
        TrainConfig(mode="dagger", env={"observation": "guidance"}, normalize={"obs": False, "reward": True},
                    dagger={"correction_shrink": value})
