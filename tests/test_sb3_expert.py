"""training.experts.sb3_expert: the DDP expert as a Stable-Baselines3 BasePolicy."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch as th  # noqa: E402
from gymnasium import spaces  # noqa: E402
from stable_baselines3.common.policies import BasePolicy  # noqa: E402

from orbit_env.envs import OrbitRaisingEnv  # noqa: E402
from training.experts.ddp_policy import DDPPolicy, NominalPolicy  # noqa: E402
from training.experts.sb3_expert import ExpertPolicy  # noqa: E402
from orbit_env.wrappers import Perturbation, PerturbationWrapper# noqa: E402


def rollout_observations(env, policy, seed: int = 0) -> np.ndarray:
    """The observations of one episode played by ``policy`` (float32, ``(n_stages + 1, 16)``)."""
    obs, _ = env.reset(seed=seed)
    out, done = [obs], False
    while not done:
        obs, _, done, truncated, _ = env.step(policy.predict(obs)[0])
        done = done or truncated
        out.append(obs)
    return np.stack(out)


@pytest.fixture(scope="module")
def observations(paper) -> np.ndarray:
    """Observations off the DDP path: the closed loop under initial dispersion and pointing errors."""
    scenario, res = paper
    env = PerturbationWrapper(OrbitRaisingEnv(scenario), Perturbation.preset("all"))
    return rollout_observations(env, DDPPolicy(res))


def test_is_an_sb3_policy_with_the_env_spaces(paper):
    scenario, res = paper
    expert = ExpertPolicy.from_result(res)
    env = OrbitRaisingEnv(scenario)
    assert isinstance(expert, BasePolicy)
    assert expert.observation_space == env.observation_space
    assert expert.action_space == env.action_space
    assert isinstance(expert.expert, DDPPolicy) and expert.expert.mode == "closed_loop"
    assert len(list(expert.parameters())) == 0


@pytest.mark.parametrize("mode", ["closed_loop", "open_loop"])
def test_predict_matches_ddp_policy_single_and_batched(paper, observations, mode):
    _, res = paper
    ddp = DDPPolicy(res, mode)
    expert = ExpertPolicy(ddp)
    want, _ = ddp.predict(observations)
    assert want.shape == (len(observations), 3)
    assert np.any(want != 0.0)
    got, state = expert.predict(observations)
    assert state is None and got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_array_equal(got, want)
    for obs, a in zip(observations[::50], want[::50]):
        single, _ = expert.predict(obs, deterministic=False)
        assert single.shape == (3,)
        np.testing.assert_array_equal(single, a)


def test_predict_keeps_float64_observations_and_actions(paper, observations):
    _, res = paper
    ddp = DDPPolicy(res, dtype=np.float64)
    obs64 = observations.astype(np.float64) * (1.0 + 1e-7)  # not representable in float32
    got, _ = ExpertPolicy(ddp).predict(obs64)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, ddp.predict(obs64)[0])


def test_forward_on_tensors(paper, observations):
    _, res = paper
    ddp = DDPPolicy(res)
    expert = ExpertPolicy(ddp)
    out = expert(th.as_tensor(observations))
    assert isinstance(out, th.Tensor) and tuple(out.shape) == (len(observations), 3)
    np.testing.assert_array_equal(out.numpy(), ddp.predict(observations)[0])
    np.testing.assert_array_equal(expert._predict(th.as_tensor(observations[:4])).numpy(),
                                  ddp.predict(observations[:4])[0])


def test_plays_the_episode_like_the_ddp_policy(paper):
    scenario, res = paper
    env = OrbitRaisingEnv(scenario)
    np.testing.assert_array_equal(rollout_observations(env, ExpertPolicy.from_result(res)),
                                  rollout_observations(env, DDPPolicy(res)))


def test_nominal_policy_expert(paper, observations):
    scenario, _ = paper
    nominal = NominalPolicy(scenario)
    np.testing.assert_array_equal(ExpertPolicy(nominal).predict(observations)[0],
                                  nominal.predict(observations)[0])


def test_bad_arguments(paper):
    _, res = paper
    with pytest.raises(ValueError, match="policy must be"):
        ExpertPolicy(res)
    with pytest.raises(ValueError, match="observation_space must be"):
        ExpertPolicy(DDPPolicy(res), observation_space=spaces.Box(-1, 1, (5,)))
    with pytest.raises(ValueError, match="action_space must be"):
        ExpertPolicy(DDPPolicy(res), action_space=spaces.Discrete(3))
    with pytest.raises(NotImplementedError, match="DDPResult.save"):
        ExpertPolicy(DDPPolicy(res)).save("x.zip")
