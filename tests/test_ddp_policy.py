"""training.experts.ddp_policy: a DDP solution played open- and closed-loop in the environment."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import ddp_baseline
from orbit_env.envs import OrbitRaisingEnv
from orbit_env.envs.episode import DEFAULT_SUCCESS_TOLERANCE, ELEMENT_NAMES
from training.experts.ddp_policy import DDPPolicy, NominalPolicy, wrapped_difference
from orbit_env.wrappers import Perturbation, PerturbationWrapper

TOL = np.array([DEFAULT_SUCCESS_TOLERANCE[n] for n in ELEMENT_NAMES])


def weighted_error(err: np.ndarray) -> float:
    """``sum_j |err_j| / tol_j`` (the terminal penalty over its weight)."""
    return float(np.sum(np.abs(err) / TOL))


def play(policy, env, seed: int = 0, options: dict | None = None) -> tuple[dict, list[np.ndarray]]:
    obs, _ = env.reset(seed=seed, options=options)
    actions, done = [], False
    while not done:
        action, state = policy.predict(obs)
        assert state is None
        actions.append(action)
        obs, _, done, truncated, info = env.step(action)
        assert not truncated
    # after the last stage the policy returns zeros
    np.testing.assert_array_equal(policy.predict(obs)[0], np.zeros(3))
    return info, actions


@pytest.fixture(scope="module")
def paper_kepler(paper) -> ddp_baseline.DDPResult:
    res = ddp_baseline.solve(paper[0], "kepler")
    assert res.converged, res.status
    return res


def test_open_loop_reproduces_the_ddp_cost(paper):
    scenario, res = paper
    env = OrbitRaisingEnv(scenario)
    policy = DDPPolicy(res, "open_loop")
    info, actions = play(policy, env)
    assert all(a.dtype == np.float32 and a.shape == (3,) for a in actions)
    assert all(env.action_space.contains(a) for a in actions)
    # float32 actions: measured 7.6e-10 relative
    assert info["cost_N2s"] == pytest.approx(res.cost_N2s, rel=1e-9)
    assert info["is_success"]
    # float64 actions replay the solution at full precision
    info64, _ = play(DDPPolicy(res, "open_loop", dtype=np.float64), env)
    assert info64["cost_N2s"] == pytest.approx(res.cost_N2s, rel=1e-13)
    np.testing.assert_allclose(info64["terminal_error"], res.terminal_error, atol=1e-8)


# The feedback acts on float32-rounded states only. Measured on the paper case: the DDP's
# own gains change the cost by ~5e-9 relative and the actions by < 1e-4; the
# neighbouring-optimal gains, large over the last stages where few stages are left to
# steer the constraints, by 4.5e-7 and 2e-3 (at stage 594), with a final weighted error
# of 1.3e-4 (Keplerian state: 0.2 m in a).
@pytest.mark.parametrize("mode, rel_cost, atol_action, max_error", [("closed_loop_beta", 1e-7, 1e-4, 1e-4),
                                                                    ("closed_loop", 2e-6, 5e-3, 1e-3)])
@pytest.mark.parametrize("elements", ["mee", "kepler"])
def test_closed_loop_without_perturbation_stays_on_the_solution(paper, paper_kepler, elements, mode,
                                                                rel_cost, atol_action, max_error):
    scenario, res = paper
    res = res if elements == "mee" else paper_kepler
    env = OrbitRaisingEnv(scenario, elements=elements)
    info, actions = play(DDPPolicy(res, mode), env)
    assert info["cost_N2s"] == pytest.approx(res.cost_N2s, rel=rel_cost)
    assert info["is_success"]
    assert weighted_error(info["terminal_error"]) < max_error
    np.testing.assert_allclose(np.array(actions), res.thrust_N / scenario.u_max_N, atol=atol_action)


def test_batch_prediction_matches_single(paper):
    scenario, res = paper
    env = OrbitRaisingEnv(scenario)
    obs = [env.reset(seed=0)[0]]
    for k in range(5):
        obs.append(env.step(res.thrust_N[k] / scenario.u_max_N)[0])
    batch = np.array(obs)
    for mode in ("open_loop", "closed_loop"):
        policy = DDPPolicy(res, mode)
        actions, state = policy.predict(batch)
        assert state is None and actions.shape == (6, 3) and actions.dtype == np.float32
        for o, a in zip(batch, actions):
            np.testing.assert_array_equal(policy.predict(o)[0], a)
    np.testing.assert_array_equal(DDPPolicy(res, "open_loop").predict(batch)[0],
                                  (res.thrust_N[:6] / scenario.u_max_N).astype(np.float32))


def test_closed_loop_recovers_an_initial_offset_better(paper):
    scenario, res = paper
    env = OrbitRaisingEnv(scenario)
    offset = scenario.replace(initial=dataclasses.replace(scenario.initial, a_km=scenario.initial.a_km + 1.0))
    errors = {}
    for mode in ("open_loop", "closed_loop"):
        info, _ = play(DDPPolicy(res, mode), env, options={"scenario": offset})
        errors[mode] = weighted_error(info["terminal_error"])
    # measured: open loop 1.80, closed loop 0.40
    assert errors["closed_loop"] < 0.5 * errors["open_loop"]


def test_missed_thrust_preset_breaks_open_loop_and_the_neighbouring_closed_loop_recovers(paper):
    scenario, res = paper
    env = PerturbationWrapper(OrbitRaisingEnv(scenario), Perturbation.preset("missed-thrust"))
    seeds = range(5)
    results = {}
    for mode in ("open_loop", "closed_loop_beta", "closed_loop"):
        policy = DDPPolicy(res, mode)
        infos = [play(policy, env, seed)[0] for seed in seeds]
        results[mode] = ([i["is_success"] for i in infos], [weighted_error(i["terminal_error"]) for i in infos])
    assert not any(results["open_loop"][0])
    assert not any(results["closed_loop_beta"][0])
    # measured mean weighted error, seeds 0-4: open loop 19.2, fixed-multiplier gains 14.3
    assert np.mean(results["closed_loop_beta"][1]) < 0.9 * np.mean(results["open_loop"][1])
    # re-solving the multipliers at every stage recovers all five (measured)
    assert all(results["closed_loop"][0]), results["closed_loop"]


def test_closed_loop_needs_the_neighbouring_gains(paper):
    _, res = paper
    old = dataclasses.replace(res, feedback_neighbouring=None)
    with pytest.raises(ValueError, match="feedback_neighbouring"):
        DDPPolicy(old, "closed_loop")
    DDPPolicy(old, "closed_loop_beta")  # the DDP's own gains are always there


def test_nominal_policy(paper):
    scenario, _ = paper
    env = OrbitRaisingEnv(scenario)
    policy = DDPPolicy.nominal(scenario)
    assert isinstance(policy, NominalPolicy)
    obs, _ = env.reset(seed=0)
    action, state = policy.predict(obs)
    assert state is None and action.dtype == np.float32
    np.testing.assert_allclose(action, np.array(scenario.nominal_thrust_N) / scenario.u_max_N, rtol=1e-7)
    assert policy.predict(np.stack([obs, obs]))[0].shape == (2, 3)
    info, _ = play(policy, env)
    # the nominal control alone does not reach the target
    assert not info["is_success"]


def test_validation(paper):
    scenario, res = paper
    with pytest.raises(ValueError, match="mode"):
        DDPPolicy(res, "closedloop")
    policy = DDPPolicy(res)
    for bad in (np.zeros(15), np.zeros((2, 3, 16)), np.zeros((4, 17))):
        with pytest.raises(ValueError, match="observation must have shape"):
            policy.predict(bad)
    unbounded = dataclasses.replace(res, scenario=scenario.replace(u_max_N=None))
    with pytest.raises(ValueError, match="u_max_N"):
        DDPPolicy(unbounded)
    with pytest.raises(ValueError, match="u_max_N"):
        NominalPolicy(scenario.replace(u_max_N=None))
    with pytest.raises(ValueError, match="n_stages"):
        DDPPolicy(res, observation_scenario=scenario.replace(n_stages=10))
    obs = OrbitRaisingEnv(scenario).reset(seed=0)[0]
    obs[15] = 2.0  # time to go of twice the time of flight: a stage before the start
    with pytest.raises(ValueError, match="stage index"):
        policy.predict(obs)


def test_wrapped_difference():
    x = np.array([0.1, -3.1, 3.1, np.pi, 7.0])
    y = np.array([2 * np.pi, 3.1, -3.1, 0.0, 0.0])
    d = wrapped_difference(x, y)
    assert np.all((d > -np.pi) & (d <= np.pi))
    np.testing.assert_allclose(np.exp(1j * d), np.exp(1j * (x - y)), atol=1e-12)
    np.testing.assert_allclose(d[[0, 3]], [0.1, np.pi], atol=1e-12)


def test_observation_scenario_fixes_the_observation_units(paper):
    """An episode whose L_ref differs from the result's (initial orbit above the target)."""
    from orbit_env.propagate import initial_state

    scenario, res = paper
    higher = scenario.replace(initial=dataclasses.replace(scenario.initial, a_km=scenario.target.a_km + 50.0))
    assert higher.reference.length_km != scenario.reference.length_km
    obs, _ = OrbitRaisingEnv(higher).reset(seed=0)
    policy = DDPPolicy(res, observation_scenario=higher)
    stage, dx = policy.state_deviation(obs)
    x = initial_state(higher, "mee")
    x[0] *= higher.reference.length_km / scenario.reference.length_km
    expected = x - res.states[0]
    expected[5] = wrapped_difference(x[5], res.states[0, 5])
    assert stage.tolist() == [0]
    np.testing.assert_allclose(dx[0], expected, atol=1e-6)
    # without it the semi-major axis would be read in the wrong unit
    _, wrong = DDPPolicy(res).state_deviation(obs)
    assert abs(wrong[0, 0] - expected[0]) > 1e-3


@pytest.mark.parametrize("entry, value", [(3, np.nan), (15, np.inf), (40, -np.inf)])
def test_non_finite_observations_are_refused_with_the_entries(paper, entry, value):
    # the closed loop would turn them into NaN thrust (and a NaN stage index into a nonsense
    # stage); every policy refuses them, naming the entries, as the env refuses NaN actions
    from training.experts.sb3_expert import ExpertPolicy

    scenario, res = paper
    env = OrbitRaisingEnv(scenario=scenario, observation="guidance")
    obs, _ = env.reset(seed=0)
    bad = obs.copy()
    bad[entry] = value
    policies = [DDPPolicy(res, mode=m) for m in ("open_loop", "closed_loop", "closed_loop_beta")]
    policies.append(NominalPolicy(scenario))
    for policy in policies:
        with pytest.raises(ValueError, match=rf"observation must be finite; entries \[{entry}\] \(of 54\)"):
            policy.predict(bad)
        with pytest.raises(ValueError, match=rf"entries \[{entry}\]"):
            policy.predict(np.stack([obs, bad]))
        policy.predict(obs)  # the finite one still flies
    if entry < 16:
        import torch as th

        expert = ExpertPolicy.from_result(res)
        with pytest.raises(ValueError, match=rf"entries \[{entry}\] \(of 16\)"):
            expert.predict(bad[:16])
        with pytest.raises(ValueError, match=rf"entries \[{entry}\]"):
            expert(th.as_tensor(bad[None, :16]))
