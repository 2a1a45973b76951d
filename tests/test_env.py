"""The single-spacecraft environment ``orbit_env/OrbitRaising-v0`` against its docstring.

The central check is "one source of truth": stepping the environment with a thrust
sequence gives the same final orbit, mass and cost as :func:`orbit_env.propagate` with the
same thrust, to round-off, so what an agent is scored on is the validated dynamics.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import orbit_env
from orbit_env import KeplerianElements, Scenario, ScenarioSampler, propagate
from orbit_env.constants import G0_M_S2, R_EARTH_KM
from orbit_env.envs import DEFAULT_SUCCESS_TOLERANCE, ELEMENT_NAMES, OrbitRaisingEnv

from helpers import RETROGRADE_EQUATORIAL

# Any warning not caught on purpose is a failure.
pytestmark = pytest.mark.filterwarnings("error")

ENV_ID = orbit_env.ENV_ID
ELEMENTS = ["mee", "kepler"]
SMALL = Scenario.paper(n_stages=50)
NOMINAL_ACTION = np.array([0.6 / 1.5, 0.0, 0.0])  # the paper's 0.6 N tangential, u_max 1.5 N


def make(**kwargs) -> OrbitRaisingEnv:
    """The registered environment, unwrapped (so the checker wrappers do not interfere)."""
    return gym.make(ENV_ID, **kwargs).unwrapped


def run(env, actions, seed=None, options=None):
    """Resets and steps ``env`` through ``actions``; stops at the episode end."""
    obs, info = env.reset(seed=seed, options=options)
    out = {"obs": [obs], "rewards": [], "infos": [info], "terminated": []}
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        assert truncated is False
        out["obs"].append(obs)
        out["rewards"].append(reward)
        out["infos"].append(info)
        out["terminated"].append(terminated)
        if terminated:
            break
    return out


def wrap_deg(x):
    """Angle differences into (-180, 180] deg, written independently of the package."""
    x = np.asarray(x, dtype=float)
    return x - 360.0 * np.ceil((x - 180.0) / 360.0)


def assert_elements_close(got, want, rtol):
    """Keplerian ``(a_km, e, i_deg, raan, argp, nu)``: relative on the first three, wrapped
    absolute (relative to 360 deg) on the angles."""
    got, want = np.asarray(got), np.asarray(want)
    np.testing.assert_allclose(got[:3], want[:3], rtol=rtol, atol=0.0)
    assert np.all(np.abs(wrap_deg(got[3:] - want[3:])) <= rtol * 360.0), (got, want)


def _infinite_bound_warning(message: str) -> bool:
    text = str(message)
    return "infinity" in text and ("observation" in text.lower())


# ---------------------------------------------------------------------------------------
# Checkers
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs", [{}, {"elements": "kepler"}, {"sampler": ScenarioSampler(base=SMALL)}],
                         ids=["mee", "kepler", "sampler"])
def test_gymnasium_env_checker(kwargs):
    from gymnasium.utils.env_checker import check_env

    env = make(**kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    other = [w for w in caught if not _infinite_bound_warning(w.message)]
    assert not other, [str(w.message) for w in other]


def test_gymnasium_env_checker_render():
    from gymnasium.utils.env_checker import check_env

    env = make(scenario=SMALL, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    other = [w for w in caught if not _infinite_bound_warning(w.message)]
    assert not other, [str(w.message) for w in other]


def test_sb3_env_checker():
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(ENV_ID), warn=True)
        check_env(gym.make(ENV_ID, elements="kepler"), warn=True)
    other = [w for w in caught if not _infinite_bound_warning(w.message)]
    assert not other, [str(w.message) for w in other]


# ---------------------------------------------------------------------------------------
# Keyword arguments and errors
# ---------------------------------------------------------------------------------------
def test_make_kwargs_reach_the_environment():
    sampler = ScenarioSampler(base=SMALL)
    env = make(scenario=SMALL, elements="kepler", sampler=sampler, rendezvous=False, terminal_weight=0.5,
               failure_penalty=3.0, success_tolerance={"a_km": 5.0, "nu_deg": 2.0},
               min_perigee_altitude_km=150.0, max_eccentricity=0.5)
    assert env.scenario is SMALL
    assert env.sampler is sampler
    o = env.options
    assert (o.elements, o.rendezvous, o.terminal_weight, o.failure_penalty) == ("kepler", False, 0.5, 3.0)
    assert o.min_perigee_altitude_km == 150.0 and o.max_eccentricity == 0.5
    expected_tol = dict(DEFAULT_SUCCESS_TOLERANCE, a_km=5.0, nu_deg=2.0)
    assert o.success_tolerance == expected_tol
    assert o.scored.tolist() == [True] * 5 + [False]
    assert env.cost_scale_N2s == pytest.approx(1.5**2 * 86400.0, rel=1e-15)
    # Defaults as documented.
    d = make().options
    assert (d.elements, d.rendezvous, d.terminal_weight, d.failure_penalty) == ("mee", True, 0.1, 10.0)
    assert (d.min_perigee_altitude_km, d.max_eccentricity) == (100.0, 0.95)
    assert d.success_tolerance == {"a_km": 2.0, "e": 1e-3, "i_deg": 0.05, "raan_deg": 0.05,
                                   "argp_deg": 1.0, "nu_deg": 1.0}
    assert make().scenario == Scenario.paper()


CIRCULAR_EQUATORIAL = Scenario.paper(
    n_stages=50,
    initial=KeplerianElements(a_km=R_EARTH_KM + 450.0, e=0.0, i_deg=0.0, raan_deg=0.0, argp_deg=0.0, nu_deg=0.0),
    target=KeplerianElements(a_km=R_EARTH_KM + 800.0, e=0.0, i_deg=0.0, raan_deg=0.0, argp_deg=0.0, nu_deg=0.0),
)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"elements": "cartesian"}, "elements"),
        ({"elements": None}, "elements"),
        ({"terminal_weight": -0.1}, "terminal_weight"),
        ({"terminal_weight": float("nan")}, "terminal_weight"),
        ({"failure_penalty": -1.0}, "failure_penalty"),
        ({"success_tolerance": {"semi_major_axis": 1.0}}, "success_tolerance"),
        ({"success_tolerance": {"a_km": 0.0}}, "success_tolerance"),
        ({"min_perigee_altitude_km": -5.0}, "min_perigee_altitude_km"),
        ({"max_eccentricity": 1.0}, "max_eccentricity"),
        ({"scenario": Scenario.paper(u_max_N=None)}, "u_max_N"),
        ({"scenario": "paper"}, "scenario"),
        ({"sampler": "uniform"}, "sampler"),
        ({"scenario": CIRCULAR_EQUATORIAL, "elements": "kepler"}, "initial.e"),
    ],
)
def test_invalid_kwargs_raise_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        gym.make(ENV_ID, **kwargs)


def test_render_mode_other_than_rgb_array_is_refused():
    # gymnasium.make warns that the mode is not offered, then the environment refuses it.
    with pytest.warns(UserWarning, match="render_mode='ansi'"), pytest.raises(ValueError, match="render_mode"):
        gym.make(ENV_ID, render_mode="ansi")


def test_render_mode_human_is_refused():
    # The class refuses it. (gymnasium.make itself intercepts render_mode="human" for any
    # environment offering "rgb_array" and applies its HumanRendering wrapper instead, so
    # the refusal is checked on the class.)
    with pytest.raises(ValueError, match="render_mode"):
        OrbitRaisingEnv(render_mode="human")


def test_action_errors_and_episode_order():
    env = make(scenario=SMALL)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(NOMINAL_ACTION)  # before the first reset
    env.reset(seed=0)
    for bad in ([np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.0, 0.0, -np.inf]):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array(bad))
    for bad in (np.zeros(2), np.zeros(4), np.zeros((1, 3)), np.zeros((3, 3))):
        with pytest.raises(ValueError, match="shape"):
            env.step(bad)
    # Refused actions leave the episode untouched: it still runs n_stages steps.
    out = run(env, [NOMINAL_ACTION] * SMALL.n_stages)
    assert len(out["rewards"]) == SMALL.n_stages and out["terminated"][-1]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(NOMINAL_ACTION)
    env.reset()
    env.step(NOMINAL_ACTION)  # fine again after a reset


# ---------------------------------------------------------------------------------------
# One source of truth: the environment is propagate()
# ---------------------------------------------------------------------------------------
def _thrust_sequences(scenario):
    rng = np.random.default_rng(12345)
    n = scenario.n_stages
    nominal = np.tile(scenario.nominal_thrust_N, (n, 1))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    magnitude = scenario.u_max_N * rng.uniform(0.0, 0.999, size=(n, 1))
    # Mostly forward so the orbit stays far from re-entry over the 24 h.
    random = direction * magnitude
    random[:, 0] = np.abs(random[:, 0])
    return {"nominal": nominal, "random": random}


@pytest.mark.parametrize("elements", ELEMENTS)
@pytest.mark.parametrize("sequence", ["nominal", "random"])
def test_env_replays_propagate(elements, sequence):
    scenario = Scenario.paper()
    thrust = _thrust_sequences(scenario)[sequence]
    traj = propagate(scenario, thrust, frame="tnh", elements=elements)
    assert traj.kepler[-1, 0] - traj.kepler[0, 0] > 100.0  # a real transfer, not a no-op

    env = make(scenario=scenario, elements=elements)
    out = run(env, thrust / scenario.u_max_N)
    assert len(out["rewards"]) == scenario.n_stages
    infos = out["infos"]
    assert infos[-1]["end_reason"] == "final_time"
    # The thrust applied at every stage is the one asked for.
    applied = np.array([i["thrust_N"] for i in infos[1:]])
    np.testing.assert_allclose(applied, thrust, rtol=1e-14, atol=1e-15)
    # The same state, osculating elements at every stage and mass.
    np.testing.assert_allclose(env.state, traj.states[-1], rtol=1e-12, atol=0.0)
    for k in (1, scenario.n_stages // 2, scenario.n_stages):
        assert_elements_close(infos[k]["elements"], traj.kepler[k], rtol=1e-12)
    mass_kg = env.state[6] * scenario.reference.mass_kg
    assert mass_kg == pytest.approx(traj.mass_kg[-1], rel=1e-14)
    # Cost.
    assert infos[-1]["cost_N2s"] == pytest.approx(traj.cost_N2s, rel=1e-12)
    costs = np.array([i["cost_N2s"] for i in infos])
    np.testing.assert_allclose(costs, np.r_[0.0, np.cumsum(np.sum(thrust**2, axis=1))] * scenario.stage_duration_s,
                               rtol=1e-12, atol=0.0)
    # Return: the stage rewards sum to -cost / cost_scale; the last step adds the penalty.
    err = infos[-1]["terminal_error"]
    np.testing.assert_allclose(err[:3], traj.kepler[-1, :3] - scenario.target.as_array()[:3], rtol=1e-9)
    np.testing.assert_allclose(err[3:], wrap_deg(traj.kepler[-1, 3:] - scenario.target.as_array()[3:]),
                               rtol=1e-9, atol=1e-9)
    tol = np.array([DEFAULT_SUCCESS_TOLERANCE[n] for n in ELEMENT_NAMES])
    penalty = 0.1 * np.sum(np.abs(err) / tol)
    rewards = np.array(out["rewards"])
    assert rewards.sum() + penalty == pytest.approx(-traj.cost_N2s / env.cost_scale_N2s, rel=1e-12)
    stage_rewards = -np.sum(thrust**2, axis=1) * scenario.stage_duration_s / env.cost_scale_N2s
    np.testing.assert_allclose(rewards[:-1], stage_rewards[:-1], rtol=1e-12)
    assert rewards[-1] == pytest.approx(stage_rewards[-1] - penalty, rel=1e-12)


def test_terminal_penalty_weights_and_rendezvous():
    """The final-step penalty is terminal_weight * sum |err_j| / tol_j over the scored set."""
    actions = [NOMINAL_ACTION] * SMALL.n_stages
    stage_reward = -(0.6**2) * SMALL.stage_duration_s / (1.5**2 * SMALL.tof_s)
    tol = np.array([DEFAULT_SUCCESS_TOLERANCE[n] for n in ELEMENT_NAMES])
    final = {}
    for name, kwargs in {
        "default": {},
        "no_rendezvous": {"rendezvous": False},
        "weight": {"terminal_weight": 0.7},
        "zero_weight": {"terminal_weight": 0.0},
        "tolerance": {"success_tolerance": {"a_km": 8.0, "nu_deg": 3.0}},
    }.items():
        out = run(make(scenario=SMALL, **kwargs), actions)
        assert len(out["rewards"]) == SMALL.n_stages
        np.testing.assert_allclose(out["rewards"][:-1], stage_reward, rtol=1e-12)
        final[name] = (out["rewards"][-1], out["infos"][-1]["terminal_error"])
    err = final["default"][1]
    assert abs(err[5]) > 0.1  # the true anomaly is missed, so including it matters
    for name in final:
        np.testing.assert_array_equal(final[name][1], err)  # scoring does not change the flight
    normed = np.abs(err) / tol
    assert final["default"][0] == pytest.approx(stage_reward - 0.1 * normed.sum(), rel=1e-12)
    assert final["no_rendezvous"][0] == pytest.approx(stage_reward - 0.1 * normed[:5].sum(), rel=1e-12)
    assert final["weight"][0] == pytest.approx(stage_reward - 0.7 * normed.sum(), rel=1e-12)
    assert final["zero_weight"][0] == pytest.approx(stage_reward, rel=1e-12)
    tol2 = tol.copy()
    tol2[0], tol2[5] = 8.0, 3.0
    assert final["tolerance"][0] == pytest.approx(stage_reward - 0.1 * np.sum(np.abs(err) / tol2), rel=1e-12)


# ---------------------------------------------------------------------------------------
# Action projection
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "action, thrust",
    [
        ([1.0, 1.0, 1.0], 1.5 * np.ones(3) / math.sqrt(3.0)),
        ([-1.0, 1.0, -1.0], 1.5 * np.array([-1.0, 1.0, -1.0]) / math.sqrt(3.0)),
        ([0.3, -0.2, 0.1], 1.5 * np.array([0.3, -0.2, 0.1])),
        ([0.0, 0.0, 0.0], np.zeros(3)),
        ([0.9, 0.9, 0.0], 1.5 * np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)),  # in the box, outside the ball
        ([5.0, 0.0, 0.0], [1.5, 0.0, 0.0]),
        ([-3.0, 4.0, 0.0], [-0.9, 1.2, 0.0]),
        ([0.0, 0.0, -1e6], [0.0, 0.0, -1.5]),
        ([1e200, -1e200, 0.0], 1.5 * np.array([1.0, -1.0, 0.0]) / math.sqrt(2.0)),  # squares would overflow
        ([-1e308, 0.0, 0.0], [-1.5, 0.0, 0.0]),
    ],
)
def test_action_projection(action, thrust):
    env = make(scenario=SMALL)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array(action))
    np.testing.assert_allclose(info["thrust_N"], thrust, rtol=1e-14, atol=1e-15)
    # The cost is that of the thrust applied.
    cost = float(np.sum(np.square(thrust))) * SMALL.stage_duration_s
    assert info["cost_N2s"] == pytest.approx(cost, rel=1e-12, abs=1e-12)
    assert reward == pytest.approx(-cost / env.cost_scale_N2s, rel=1e-12, abs=1e-15)
    assert np.linalg.norm(info["thrust_N"]) <= 1.5 * (1.0 + 1e-15)


def test_float32_action_is_accepted():
    env = make(scenario=SMALL)
    env.reset(seed=0)
    action = np.array([0.25, -0.5, 0.125], dtype=np.float32)  # exact in float32
    _, _, _, _, info = env.step(action)
    np.testing.assert_allclose(info["thrust_N"], 1.5 * action.astype(np.float64), rtol=1e-15)


# ---------------------------------------------------------------------------------------
# Episode end
# ---------------------------------------------------------------------------------------
def test_terminates_exactly_at_final_time():
    env = make(scenario=SMALL)
    env.reset(seed=0)
    for k in range(1, SMALL.n_stages + 1):
        obs, reward, terminated, truncated, info = env.step(NOMINAL_ACTION)
        assert truncated is False
        assert set(info) >= {"cost_N2s", "elements", "thrust_N", "end_reason"}
        assert info["elements"].shape == (6,) and info["thrust_N"].shape == (3,)
        if k < SMALL.n_stages:
            assert terminated is False and info["end_reason"] == "running"
            assert "terminal_error" not in info and "score_error" not in info and "is_success" not in info
    assert terminated is True
    assert info["end_reason"] == "final_time"
    assert info["terminal_error"].shape == (6,) and np.all(np.isfinite(info["terminal_error"]))
    assert info["score_error"].shape == (6,) and np.all(info["score_error"] >= 0.0)
    assert isinstance(info["is_success"], bool) and info["is_success"] is False
    assert info["cost_N2s"] == pytest.approx(0.6**2 * SMALL.tof_s, rel=1e-12)


def test_time_limit_truncates():
    env = gym.make(ENV_ID, scenario=SMALL, max_episode_steps=10)
    env.reset(seed=0)
    for k in range(10):
        _, _, terminated, truncated, _ = env.step(NOMINAL_ACTION)
        assert terminated is False
        assert truncated is (k == 9)


def test_reentry_ends_early_with_failure_penalty():
    scenario = Scenario.paper(u_max_N=50.0)
    results = {}
    for penalty in (10.0, 0.0):
        env = make(scenario=scenario, failure_penalty=penalty)
        out = run(env, [np.array([-1.0, 0.0, 0.0])] * scenario.n_stages)
        results[penalty] = out
    out = results[10.0]
    n = len(out["rewards"])
    assert 0 < n < scenario.n_stages
    info = out["infos"][-1]
    assert out["terminated"][-1] and info["end_reason"] == "reentry" and info["is_success"] is False
    a_km, e = info["elements"][:2]
    assert a_km * (1.0 - e) - R_EARTH_KM < 100.0
    a_prev, e_prev = out["infos"][-2]["elements"][:2]
    assert a_prev * (1.0 - e_prev) - R_EARTH_KM >= 100.0
    tol = np.array([DEFAULT_SUCCESS_TOLERANCE[k] for k in ELEMENT_NAMES])
    stage = -(50.0**2) * scenario.stage_duration_s / env.cost_scale_N2s
    expected = stage - 0.1 * np.sum(info["score_error"] / tol) - 10.0
    assert out["rewards"][-1] == pytest.approx(expected, rel=1e-12)
    # The failure penalty is exactly the difference (same flight otherwise).
    assert len(results[0.0]["rewards"]) == n
    assert out["rewards"][-1] - results[0.0]["rewards"][-1] == pytest.approx(-10.0, rel=1e-12)
    np.testing.assert_allclose(out["rewards"][:-1], stage, rtol=1e-12)


def test_min_perigee_altitude_is_the_reentry_limit():
    # Starting at 450 km: a 500 km limit ends the episode at once, 100 km does not.
    env = make(scenario=SMALL, min_perigee_altitude_km=500.0)
    out = run(env, [NOMINAL_ACTION] * 3)
    assert len(out["rewards"]) == 1 and out["infos"][-1]["end_reason"] == "reentry"


def test_escape_ends_early():
    env = make(scenario=Scenario.paper(u_max_N=50.0), max_eccentricity=0.05)
    out = run(env, [np.array([0.0, 1.0, 0.0])] * 600)  # in-plane normal thrust pumps e
    info = out["infos"][-1]
    assert len(out["rewards"]) < 600 and info["end_reason"] == "escape"
    assert info["elements"][1] >= 0.05 > out["infos"][-2]["elements"][1]
    assert out["rewards"][-1] < -10.0




@pytest.mark.parametrize("scenario", RETROGRADE_EQUATORIAL, ids=["j2_zero_division", "float32_overflow"])
def test_blown_up_state_ends_as_non_finite(scenario):
    env = make(scenario=scenario)
    obs0, _ = env.reset(seed=0)
    state0 = env.state
    obs, reward, terminated, _, info = env.step(np.ones(3))  # raises nothing, warns nothing
    assert terminated and info["end_reason"] == "non_finite_state" and info["is_success"] is False
    np.testing.assert_array_equal(obs, obs0)  # the last valid observation
    np.testing.assert_array_equal(env.state, state0)
    assert np.all(np.isfinite(obs)) and math.isfinite(reward) and reward < -10.0
    np.testing.assert_allclose(np.linalg.norm(info["thrust_N"]), 1.0, rtol=1e-14)


def _reachable(scenario, elements="mee", **changes):
    """The scenario with its target set to where the nominal control takes it."""
    final = propagate(scenario, elements=elements).kepler[-1]
    target = dict(zip(KeplerianElements.FIELDS, final.tolist()))
    target.update(changes)
    return scenario.replace(target=KeplerianElements(**target))


@pytest.mark.parametrize("elements", ELEMENTS)
def test_is_success_when_target_is_the_nominal_final_orbit(elements):
    scenario = _reachable(SMALL, elements)
    out = run(make(scenario=scenario, elements=elements), [NOMINAL_ACTION] * SMALL.n_stages)
    info = out["infos"][-1]
    assert info["end_reason"] == "final_time"
    assert info["is_success"] is True
    # The target moved L_ref, so agreement is to round-off of the rescaling, not exact.
    assert np.all(np.abs(info["terminal_error"]) < 1e-6)
    assert out["rewards"][-1] == pytest.approx(-(0.6**2) * SMALL.stage_duration_s / (1.5**2 * SMALL.tof_s),
                                               rel=1e-6)
    # The paper's target is far from the 50-stage nominal flight.
    assert run(make(scenario=SMALL, elements=elements),
               [NOMINAL_ACTION] * SMALL.n_stages)["infos"][-1]["is_success"] is False


def test_is_success_uses_tolerances_and_rendezvous():
    base = propagate(SMALL).kepler[-1]
    actions = [NOMINAL_ACTION] * SMALL.n_stages

    def success(scenario, **kwargs):
        info = run(make(scenario=scenario, **kwargs), actions)["infos"][-1]
        return info["is_success"]

    off_a = _reachable(SMALL, a_km=base[0] + 3.0)  # 3 km off: outside the 2 km default
    assert success(off_a) is False
    assert success(off_a, success_tolerance={"a_km": 4.0}) is True
    off_nu = _reachable(SMALL, nu_deg=base[5] + 90.0)
    assert success(off_nu) is False
    assert success(off_nu, rendezvous=False) is True
    off_i = _reachable(SMALL, i_deg=base[2] + 0.1)
    assert success(off_i) is False
    assert success(off_i, rendezvous=False) is False
    # A failed episode is never a success, even if the orbit happened to be on target.
    env = make(scenario=_reachable(SMALL), min_perigee_altitude_km=500.0)
    assert run(env, actions)["infos"][-1]["is_success"] is False


# ---------------------------------------------------------------------------------------
# Seeding and reset options
# ---------------------------------------------------------------------------------------
def _random_actions(n, seed=0):
    return np.random.default_rng(seed).uniform(-1.2, 1.2, size=(n, 3))


def test_same_seed_same_episode_with_sampler():
    sampler = ScenarioSampler(base=Scenario.paper(n_stages=20))
    actions = _random_actions(20)
    a = run(make(sampler=sampler), actions, seed=7)
    b = run(make(sampler=sampler), actions, seed=7)
    assert a["infos"][0]["scenario"] == b["infos"][0]["scenario"]
    np.testing.assert_array_equal(np.array(a["obs"]), np.array(b["obs"]))
    np.testing.assert_array_equal(a["rewards"], b["rewards"])
    assert a["terminated"] == b["terminated"]
    c = run(make(sampler=sampler), actions, seed=8)
    assert c["infos"][0]["scenario"] != a["infos"][0]["scenario"]
    assert not np.array_equal(c["obs"][0], a["obs"][0])


def test_sampler_sequence_is_reproducible():
    sampler = ScenarioSampler(base=Scenario.paper(n_stages=5))
    envs = [make(sampler=sampler) for _ in range(2)]
    seqs = []
    for env in envs:
        seq = [env.reset(seed=123)[1]["scenario"]]
        seq += [env.reset()[1]["scenario"] for _ in range(3)]
        seqs.append(seq)
    assert seqs[0] == seqs[1]
    assert len({s.initial for s in seqs[0]}) == 4  # each reset draws a new scenario
    for s in seqs[0]:
        assert s.n_stages == 5 and s.u_max_N == 1.5


def test_no_sampler_reset_keeps_the_scenario():
    env = make(scenario=SMALL)
    obs0, info0 = env.reset(seed=1)
    obs1, info1 = env.reset(seed=2)
    assert info0["scenario"] is SMALL and info1["scenario"] is SMALL
    np.testing.assert_array_equal(obs0, obs1)


def test_reset_options():
    other = _reachable(SMALL)
    env = make(scenario=SMALL, sampler=ScenarioSampler(base=SMALL))
    obs, info = env.reset(seed=0, options={"scenario": other})
    assert env.scenario is other and info["scenario"] is other
    ref_obs, _ = make(scenario=other).reset()
    np.testing.assert_array_equal(obs, ref_obs)
    out = run(env, [NOMINAL_ACTION] * SMALL.n_stages, options={"scenario": other})
    assert out["infos"][-1]["is_success"] is True  # it flew the given scenario's target
    _, info = env.reset(seed=0)
    assert info["scenario"] != other  # back to the sampler
    with pytest.raises(ValueError, match="scenario"):
        env.reset(options={"scenarios": other})
    with pytest.raises(ValueError, match="u_max_N"):
        env.reset(options={"scenario": SMALL.replace(u_max_N=None)})
    with pytest.raises(ValueError, match="initial.e"):
        make(elements="kepler").reset(options={"scenario": CIRCULAR_EQUATORIAL})


# ---------------------------------------------------------------------------------------
# Observation
# ---------------------------------------------------------------------------------------
def _expected_obs(elements_phys, scenario, mass_fraction, time_to_go):
    """The documented observation from physical Keplerian elements, by hand."""
    a, e, i, raan, argp, nu = elements_phys
    i, raan, argp, nu = np.radians([i, raan, argp, nu])
    t = scenario.target
    ti, traan, targp, tnu = np.radians([t.i_deg, t.raan_deg, t.argp_deg, t.nu_deg])
    L_ref = max(scenario.initial.a_km, t.a_km)
    f, g = e * math.cos(raan + argp), e * math.sin(raan + argp)
    h, k = math.tan(i / 2) * math.cos(raan), math.tan(i / 2) * math.sin(raan)
    L = raan + argp + nu
    ft, gt = t.e * math.cos(traan + targp), t.e * math.sin(traan + targp)
    ht, kt = math.tan(ti / 2) * math.cos(traan), math.tan(ti / 2) * math.sin(traan)
    Lt = traan + targp + tnu
    return np.array([
        a / L_ref, 10 * f, 10 * g, h, k, math.cos(L), math.sin(L),
        10 * (t.a_km - a) / t.a_km, 10 * (ft - f), 10 * (gt - g), 10 * (ht - h), 10 * (kt - k),
        math.sin(Lt - L), math.cos(Lt - L), mass_fraction, time_to_go,
    ])


@pytest.mark.parametrize("elements", ELEMENTS)
def test_observation_matches_docstring(elements):
    scenario = SMALL
    env = make(scenario=scenario, elements=elements)
    obs, info = env.reset(seed=0)
    assert obs.shape == (16,) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert obs[14] == 1.0 and obs[15] == 1.0
    np.testing.assert_allclose(obs, _expected_obs(info["elements"], scenario, 1.0, 1.0), rtol=2e-6, atol=2e-6)
    np.testing.assert_allclose(info["elements"], scenario.initial.as_array(), rtol=1e-12, atol=1e-9)
    thrust = 0.6
    mdot_kg_s = thrust / (scenario.isp_s * G0_M_S2)
    n = scenario.n_stages
    for k in range(1, n + 1):
        obs, _, _, _, info = env.step(NOMINAL_ACTION)
        assert obs.shape == (16,) and obs.dtype == np.float32 and np.all(np.isfinite(obs))
        mass_fraction = 1.0 - mdot_kg_s * k * scenario.stage_duration_s / scenario.m0_kg
        assert mass_fraction < 1.0
        expected = _expected_obs(info["elements"], scenario, mass_fraction, (n - k) / n)
        np.testing.assert_allclose(obs, expected, rtol=2e-6, atol=2e-6)
        assert obs[15] == np.float32((n - k) / n)
        assert obs[5] ** 2 + obs[6] ** 2 == pytest.approx(1.0, abs=1e-6)
        assert obs[12] ** 2 + obs[13] ** 2 == pytest.approx(1.0, abs=1e-6)
    assert obs[15] == 0.0


def test_observation_nonsingular_circular_equatorial():
    env = make(scenario=CIRCULAR_EQUATORIAL, elements="mee")
    obs, info = env.reset(seed=0)
    assert np.all(np.isfinite(obs))
    np.testing.assert_array_equal(obs[1:5], 0.0)  # f = g = h = k = 0
    for _ in range(CIRCULAR_EQUATORIAL.n_stages):
        obs, reward, terminated, _, info = env.step(NOMINAL_ACTION)
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
    assert terminated and info["end_reason"] == "final_time"
    assert info["elements"][0] > CIRCULAR_EQUATORIAL.initial.a_km + 50.0
    assert abs(info["elements"][2]) < 1e-9  # tangential thrust keeps it equatorial
    np.testing.assert_allclose(obs[3:5], 0.0, atol=1e-9)


# ---------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------
def _assert_image(img):
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 5.0  # not blank
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20  # more than a few flat colours


@pytest.mark.parametrize("elements", ELEMENTS)
def test_render_rgb_array(elements):
    env = gym.make(ENV_ID, scenario=SMALL, render_mode="rgb_array", elements=elements)
    env.reset(seed=0)
    first = env.render()
    _assert_image(first)
    for _ in range(10):
        env.step(NOMINAL_ACTION)
    later = env.render()
    _assert_image(later)
    assert later.shape == first.shape
    assert np.any(later != first)  # the flown path (and the stage counter) show


def test_render_without_mode_returns_none():
    env = make(scenario=SMALL)
    env.reset(seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert env.render() is None
    assert any("render_mode" in str(w.message) for w in caught)
