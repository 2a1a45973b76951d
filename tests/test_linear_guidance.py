"""The ``linear-guidance`` baseline: the guidance observation's analytic law as a policy."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import orbit_env
from orbit_env import Scenario
from training.baselines.linear_guidance import LinearGuidancePolicy, law_actions
from training.evaluation import evaluate as ev

SHORT = Scenario.paper().replace(n_stages=60)


def _observations(n: int = 40) -> np.ndarray:
    env = gym.make(orbit_env.GUIDANCE_ENV_ID, scenario=SHORT)
    obs, _ = env.reset(seed=0)
    out = [obs]
    rng = np.random.default_rng(0)
    for _ in range(n - 1):
        obs, *_ = env.step(rng.uniform(-1, 1, 3))
        out.append(obs)
    return np.array(out)


def test_action_is_the_product_of_sensitivities_and_multipliers():
    obs = _observations()
    acts = law_actions(obs)
    assert acts.shape == (len(obs), 3)
    for o, a in zip(obs.astype(np.float64), acts):
        np.testing.assert_allclose(a, o[48:54] @ o[16:34].reshape(6, 3), rtol=1e-12, atol=1e-15)
    single, state = LinearGuidancePolicy().predict(obs[3])
    assert state is None and single.dtype == np.float32 and single.shape == (3,)
    np.testing.assert_allclose(single, acts[3], rtol=1e-6)


def test_it_is_what_an_untrained_guidance_actor_flies():
    # the learned policies correct this law: with a zero correction they are it
    import torch as th

    from training.rl.guidance_policy import CostateGuidancePolicy

    env = gym.make(orbit_env.GUIDANCE_ENV_ID, scenario=SHORT)

    policy = CostateGuidancePolicy(env.observation_space, env.action_space, lambda _: 1e-4)
    obs = _observations(10)
    with th.no_grad():
        mean = policy.mean_actions(th.as_tensor(obs)).numpy()
    np.testing.assert_allclose(mean, law_actions(obs), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("bad, match", [
    (np.zeros(16), r"shape \(\.\.\., n\), n in \(54, 57\)"),
    (np.full(54, np.nan), "must be finite"),
])
def test_bad_observations_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        law_actions(bad)


def test_scored_by_name_in_the_guidance_environment(tmp_path):
    result = ev.evaluate("linear-guidance", SHORT, cache_root=str(tmp_path / "refs"))
    assert result["policy"] == "linear-guidance" and result["env_kwargs"]["observation"] == "guidance-light"
    row = result["episodes"][0]
    assert row["end_reason"] == "final_time" and row["ddp_converged"]
    slow = ev.resolve_policy("linear-guidance-slow")
    assert slow.env_kwargs["rendezvous"] is False and slow.name == "linear-guidance-slow"


def test_importable_without_the_optimiser_or_torch():
    code = textwrap.dedent("""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split('.')[0] in ('ddp_baseline', 'torch', 'stable_baselines3'):
                    raise ImportError(f'{name} is blocked')
        sys.meta_path.insert(0, Block())
        import gymnasium as gym, numpy as np, orbit_env
        from training.baselines.linear_guidance import LinearGuidancePolicy
        env = gym.make(orbit_env.GUIDANCE_ENV_ID)
        obs, _ = env.reset(seed=0)
        policy = LinearGuidancePolicy()
        done = False
        while not done:
            action, _ = policy.predict(obs)
            obs, r, term, trunc, info = env.step(action)
            done = term or trunc
        print(info['is_success'], info['end_reason'])
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "final_time"]


def test_episodes_flown_at_once_are_those_flown_one_at_a_time():
    """run_episodes (one batched predict a step over the episodes still running) against
    run_episode, episode by episode, for the law (its batched actions are its row-wise ones)."""
    from orbit_env.envs import OrbitRaisingEnv

    policy = LinearGuidancePolicy()
    assert ev.predicts_batches(policy)
    sampler = orbit_env.ScenarioSampler()
    scenarios = [sampler.sample(np.random.default_rng(k)).replace(n_stages=40 + 15 * k) for k in range(3)]
    envs = [OrbitRaisingEnv(scenario=sc, **policy.env_kwargs) for sc in scenarios]
    together = ev.run_episodes(envs, policy, scenarios, [11, 12, 13], record=True)
    for k, (sc, (outcome, history)) in enumerate(zip(scenarios, together)):
        alone, alone_history = ev.run_episode(OrbitRaisingEnv(scenario=sc, **policy.env_kwargs),
                                              lambda info: policy, sc, 11 + k, record=True)
        assert outcome["steps"] == alone["steps"] == sc.n_stages
        np.testing.assert_allclose(outcome["cost_N2s"], alone["cost_N2s"], rtol=1e-12)
        np.testing.assert_allclose(history["thrust_N"], alone_history["thrust_N"], rtol=1e-9, atol=1e-12)


def test_batch_episodes_is_checked(tmp_path):
    with pytest.raises(ValueError, match="batch_episodes"):
        ev.evaluate("linear-guidance", SHORT, batch_episodes=0, cache_root=str(tmp_path / "refs"))
