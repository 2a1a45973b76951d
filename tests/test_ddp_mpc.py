"""training.experts.mpc: receding-horizon DDP (the baseline ``ddp-mpc``)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

import ddp_baseline
from orbit_env import Scenario
from orbit_env.envs import OrbitRaisingEnv
from orbit_env.envs.episode import DEFAULT_SUCCESS_TOLERANCE, ELEMENT_NAMES
from orbit_env.wrappers import Perturbation, PerturbationWrapper
from training.evaluation import evaluate as ev
from training.experts import mpc
from training.experts.ddp_policy import DDPPolicy
from training.experts.mpc import DDPMPCPolicy, orbital_period_s

# The paper case in 60 stages of 24 min (about 4 stages a revolution): its DDP converges in
# a fraction of a second, so an MPC episode (12 solves) takes about 1 s.
SMALL = Scenario.paper().replace(n_stages=60)
TOL = np.array([DEFAULT_SUCCESS_TOLERANCE[n] for n in ELEMENT_NAMES])


def weighted_error(err) -> float:
    """``sum_j |err_j| / tol_j`` over the six elements (the terminal penalty over its weight)."""
    return float(np.sum(np.abs(np.asarray(err)) / TOL))


@pytest.fixture(scope="module")
def small() -> ddp_baseline.DDPResult:
    res = ddp_baseline.solve(SMALL)
    assert res.converged, res.status
    return res


def play(policy, env, seed=0, options=None, record=None):
    """One episode; returns the final info and the executed stages without thrust."""
    obs, _ = env.reset(seed=seed, options=options)
    done, missed, stage = False, [], 0
    while not done:
        action, state = policy.predict(obs)
        assert state is None and action.shape == (3,)
        if record is not None:
            record(stage, obs, action)
        obs, _, done, truncated, info = env.step(action)
        assert not truncated
        missed.append(bool(info.get("missed_thrust", False)))
        stage += 1
    np.testing.assert_array_equal(policy.predict(obs)[0], np.zeros(3))  # zero after the last stage
    return info, np.flatnonzero(missed)


def policies(res):
    return {"open_loop": DDPPolicy(res, "open_loop", dtype=np.float64),
            "closed_loop": DDPPolicy(res, "closed_loop", dtype=np.float64),
            "mpc": DDPMPCPolicy(res.scenario, res, dtype=np.float64)}


# The observation is float32, so every re-solve starts from the state rounded to ~6e-8
# relative and its plan differs from the tail of the DDP optimum by that much: measured cost
# 3.5e-7 relative above the DDP's (the neighbouring closed loop, flying the same rounded
# states through its gains, lands at -1.6e-7). The tolerance, 1e-5, is 30 times that and
# far above float64 round-off (1e-16), yet a re-solve that changed the plan (another
# revolution count, a worse local optimum) would move the cost by 1e-3 or more.
def test_unperturbed_mpc_reproduces_the_ddp_optimum(small):
    env = OrbitRaisingEnv(SMALL)
    masses = {}

    def record(stage, obs, action):
        masses[stage] = float(env.unwrapped.state[6] * SMALL.reference.mass_kg)

    policy = DDPMPCPolicy(SMALL, small, dtype=np.float64)
    info, _ = play(policy, env, record=record)
    assert info["is_success"]
    assert info["cost_N2s"] == pytest.approx(small.cost_N2s, rel=1e-5)
    assert weighted_error(info["terminal_error"]) < 1e-2
    stats = policy.stats
    assert stats["used_reference"] and stats["n_failed"] == 0
    # one solve per revolution of the current orbit, none with fewer than 4 stages left
    dt = SMALL.stage_duration_s
    first = math.ceil(orbital_period_s(SMALL.initial.a_km) / dt)
    stages = [s["stage"] for s in stats["solves"]]
    assert stages[0] == first and all(b - a >= first for a, b in zip(stages, stages[1:]))
    assert stages[-1] <= SMALL.n_stages - mpc.MIN_REMAINING_STAGES
    assert stats["n_solves"] == len(stages) == 12  # measured
    assert stats["solve_wall_s"] == pytest.approx(sum(s["wall_s"] for s in stats["solves"]))
    # the last plan is the remaining problem: current mass, time and stages left
    plan, k = policy.plan, policy.plan_stage
    assert k == stages[-1] and plan.converged
    assert plan.scenario.n_stages == SMALL.n_stages - k
    assert plan.scenario.tof_s == pytest.approx((SMALL.n_stages - k) * dt, rel=1e-12)
    assert plan.scenario.m0_kg == pytest.approx(masses[k], rel=1e-6)  # the observation's float32 mass
    assert plan.scenario.target == SMALL.target
    # principle of optimality: the cost flown up to each re-solve (the DDP's first k stages)
    # plus the remaining problem's optimum is the DDP's optimum
    stage_cost = np.sum(np.square(small.thrust_N), axis=1) * dt
    for s in stats["solves"]:
        assert stage_cost[:s["stage"]].sum() + s["cost_N2s"] == pytest.approx(small.cost_N2s, rel=1e-5)


# A planted perturbation: one window of 9 stages (3.6 h of the 24 h) without thrust, at
# stages 27-35 with seed 1. Measured: open loop misses (weighted terminal error 130), the
# neighbouring closed loop misses too (37.5: its linearisation does not reach that far),
# the MPC re-plans from the state it finds and arrives (1.2e-4), paying 83 % more than the
# unperturbed optimum. A 3-stage window at 19-21 (seed 0): open loop misses (57), the closed
# loop arrives with 0.073, the MPC with 1.8e-4.
@pytest.mark.parametrize("stages, seed, window, closed_loop_succeeds",
                         [(9, 1, range(27, 36), False), (3, 0, range(19, 22), True)])
def test_mpc_recovers_a_missed_thrust_window(small, stages, seed, window, closed_loop_succeeds):
    env = PerturbationWrapper(OrbitRaisingEnv(SMALL), Perturbation(missed_thrust_windows=1,
                                                                   missed_thrust_stages=stages))
    out = {}
    for name, policy in policies(small).items():
        info, missed = play(policy, env, seed)
        assert missed.tolist() == list(window)
        out[name] = (info["is_success"], weighted_error(info["terminal_error"]))
    assert not out["open_loop"][0]
    assert out["closed_loop"][0] == closed_loop_succeeds
    assert out["mpc"][0], out
    assert out["mpc"][1] < 0.01 * out["closed_loop"][1] and out["mpc"][1] < 1e-2


def test_failed_resolves_keep_flying_the_previous_plan(small, monkeypatch):
    real = mpc.solve
    calls = []

    def failing(*args, **kwargs):
        calls.append(kwargs["initial_thrust_N"].shape)
        if len(calls) % 2:
            return dataclasses.replace(real(*args, **kwargs), converged=False, status="slow: max_iterations")
        raise ValueError("the first guess leaves the physical orbits")

    monkeypatch.setattr(mpc, "solve", failing)
    env = OrbitRaisingEnv(SMALL)
    closed = DDPPolicy(small, "closed_loop", dtype=np.float64)
    policy = DDPMPCPolicy(SMALL, small, dtype=np.float64)
    diffs = []
    play(policy, env, record=lambda k, obs, a: diffs.append(np.max(np.abs(a - closed.predict(obs)[0]))))
    stats = policy.stats
    assert stats["n_solves"] == stats["n_failed"] == len(calls) > 0
    assert policy.plan is small and policy.plan_stage == 0
    assert {s["status"] for s in stats["solves"]} == {"slow: max_iterations",
                                                      "not posed: the first guess leaves the physical orbits"}
    # warm starts are the remaining controls of the plan flown
    assert calls[0] == (SMALL.n_stages - stats["solves"][0]["stage"], 3)
    # the reference's neighbouring feedback, flown as the closed loop flies it
    assert max(diffs) < 1e-12


def test_fixed_schedule_a_new_episode_and_a_dispersed_start(small):
    env = OrbitRaisingEnv(SMALL)
    policy = DDPMPCPolicy(SMALL, small, resolve_every=10, min_remaining_stages=15, dtype=np.float64)
    for _ in range(2):  # the second episode starts afresh (the stage index went back)
        info, _ = play(policy, env)
        assert info["is_success"]
        assert [s["stage"] for s in policy.stats["solves"]] == [10, 20, 30, 40]
    # an initial orbit 1 km higher than the reference's: solved at stage 0, warm-started
    offset = SMALL.replace(initial=dataclasses.replace(SMALL.initial, a_km=SMALL.initial.a_km + 1.0))
    policy = DDPMPCPolicy(offset, small, dtype=np.float64)
    info, _ = play(policy, env, options={"scenario": offset})
    assert info["is_success"] and weighted_error(info["terminal_error"]) < 1e-2
    assert not policy.stats["used_reference"] and policy.stats["solves"][0]["stage"] == 0
    assert policy.stats["n_failed"] == 0
    # no reference at all: a cold solve at stage 0
    policy = DDPMPCPolicy(SMALL, dtype=np.float64)
    info, _ = play(policy, env, options={"scenario": SMALL})
    assert info["is_success"] and policy.stats["solves"][0]["stage"] == 0
    assert info["cost_N2s"] == pytest.approx(small.cost_N2s, rel=1e-5)


def test_validation(small):
    with pytest.raises(ValueError, match="scenario must be an orbit_env.Scenario"):
        DDPMPCPolicy(small)
    with pytest.raises(ValueError, match="u_max_N"):
        DDPMPCPolicy(SMALL.replace(u_max_N=None))
    with pytest.raises(ValueError, match="reference must be a ddp_baseline.DDPResult"):
        DDPMPCPolicy(SMALL, "ddp")
    with pytest.raises(ValueError, match="n_stages"):
        DDPMPCPolicy(SMALL.replace(n_stages=30), small)
    with pytest.raises(ValueError, match="half-turned"):
        DDPMPCPolicy(SMALL, dataclasses.replace(small, half_turned=True))
    for bad in (0, -3, 2.5, True, "4"):
        with pytest.raises(ValueError, match="resolve_every must be an integer >= 1"):
            DDPMPCPolicy(SMALL, small, resolve_every=bad)
    for bad in (0, 1.0, False):
        with pytest.raises(ValueError, match="min_remaining_stages must be an integer >= 1"):
            DDPMPCPolicy(SMALL, small, min_remaining_stages=bad)
    with pytest.raises(ValueError, match="elements must be one of"):
        DDPMPCPolicy(SMALL, elements="cartesian")
    with pytest.raises(ValueError, match="rendezvous"):
        DDPMPCPolicy(SMALL, rendezvous="yes")
    with pytest.raises(ValueError, match=r"unknown DDP option\(s\) \['max_iter'\]"):
        DDPMPCPolicy(SMALL, ddp_options={"max_iter": 3})
    policy = DDPMPCPolicy(SMALL, small)
    obs = OrbitRaisingEnv(SMALL).reset(seed=0)[0]
    for bad in (np.zeros(15), np.zeros((2, 3, 16))):
        with pytest.raises(ValueError, match="observation must have shape"):
            policy.predict(bad)
    with pytest.raises(ValueError, match="one observation at a time"):
        policy.predict(np.stack([obs, obs]))
    late = obs.copy()
    late[15] = 2.0  # a time to go of twice the time of flight
    with pytest.raises(ValueError, match="stage index"):
        policy.predict(late)
    action, _ = policy.predict(obs[None, :])  # a batch of one is fine
    assert action.shape == (1, 3) and action.dtype == np.float32


def test_reachable_by_name_through_the_scorer(small, tmp_path, capsys):
    assert "ddp-mpc" in ev.BASELINES
    baseline = ev.resolve_policy("ddp-mpc")
    assert isinstance(baseline, ev.Baseline) and ev.policy_name(baseline) == "ddp-mpc"
    policy = baseline.policy_for(SMALL, small, SMALL)
    assert isinstance(policy, DDPMPCPolicy) and policy.dtype == np.float64
    result = ev.evaluate("ddp-mpc", SMALL, cache_root=str(tmp_path / "refs"), perturbation="missed-thrust",
                         episodes_per_scenario=1, seed=3)
    (row,) = result["episodes"]
    assert result["policy"] == "ddp-mpc" and row["ddp_converged"]
    assert math.isfinite(row["gap"]) and row["steps"] == SMALL.n_stages
    # the episode's compute is in its row (a schedule of 12 solves on this scenario)
    stats = row["policy_stats"]
    assert set(stats) == {"n_solves", "n_failed", "solve_wall_s"}
    assert stats["n_solves"] >= 1 and 0 <= stats["n_failed"] <= stats["n_solves"] and stats["solve_wall_s"] > 0.0
    assert "policy_stats" not in ev.evaluate("nominal", SMALL, cache_root=str(tmp_path / "refs"))["episodes"][0]
    # the CLI (the paper case, 600 stages: about 14 solves)
    js = tmp_path / "mpc.json"
    rc = ev._cli(_parse(["--model", "ddp-mpc", "--episodes", "1", "--json", str(js),
                         "--cache", str(tmp_path / "refs"), "--quiet"]))
    assert rc == 0 and "| ddp-mpc |" in capsys.readouterr().out
    doc = json.loads(js.read_text())
    assert doc["policy"] == "ddp-mpc" and doc["episodes"][0]["is_success"]
    assert abs(doc["episodes"][0]["gap"]) < 1e-5


def _parse(argv):
    import argparse

    parser = argparse.ArgumentParser()
    ev.add_arguments(parser)
    return parser.parse_args(argv)
