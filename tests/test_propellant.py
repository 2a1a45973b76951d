"""Minimum-propellant transfers: the smoothed cost and its stage model, the continuation on a
convex problem with a known optimum, the paper case, the environment's propellant reward."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import minimize

from ddp_baseline import DDPResult, solve
from ddp_baseline.model import Problem
from ddp_baseline.propellant import BURN_FRACTION, smoothings, thrust_arcs
from ddp_baseline.solver import DDPOptions, solve_problem
from ddp_baseline.sweeps import _add_norm_expansion, _propellant_model, _smoothed_norm
from orbit_env import KeplerianElements, Scenario
from orbit_env.propagate import initial_state, propagate, target_state

from helpers import LinearModel


def _norm_terms(w, s):
    g, h = np.zeros(3), np.zeros((3, 3))
    _add_norm_expansion(g, h, np.asarray(w, float), 1.0, s)
    return g, h


@pytest.mark.parametrize("s", [1e-4, 0.3, 10.0])
def test_norm_expansion_matches_finite_differences(s):
    """The gradient and Hessian of the smoothed norm equal central differences of its value,
    where |w| << s, ~ s and >> s."""
    rng = np.random.default_rng(1)
    for w in (rng.standard_normal(3), 1e-3 * rng.standard_normal(3), np.array([0.0, 0.0, 0.0])):
        g, h = _norm_terms(w, s)
        d = 1e-6 * max(s, float(np.linalg.norm(w)))
        for i in range(3):
            e = np.zeros(3)
            e[i] = d
            fd = (_smoothed_norm(w + e, 1.0, s) - _smoothed_norm(w - e, 1.0, s)) / (2 * d)
            assert g[i] == pytest.approx(fd, rel=1e-6, abs=1e-9)
            gp, _ = _norm_terms(w + e, s)
            gm, _ = _norm_terms(w - e, s)
            np.testing.assert_allclose(h[:, i], (gp - gm) / (2 * d), rtol=1e-5, atol=1e-6 / s)


def test_smoothed_cost_lies_within_the_smoothing_of_the_norm():
    """l_s(u) = sqrt(|u|^2 + s^2) - s lies in [|u| - s, |u|] per stage, exactly as the
    propellant problem's cost states; the energy problem keeps w sum |u|^2."""
    sc = Scenario.paper(n_stages=50)
    prob = Problem.from_scenario(sc, "mee", (0, 1, 2, 3, 4), np.append(target_state(sc, "mee"), 0.0),
                                 initial_state(sc, "mee"))
    u = np.random.default_rng(0).standard_normal((50, 3)) * prob.u_max / 3
    s = 0.05 * prob.u_max
    p = prob.propellant(s)
    norms = np.linalg.norm(u, axis=1)
    assert p.cost(u) <= p.weight * norms.sum() * (1 + 1e-15)
    assert p.cost(u) >= p.weight * (norms.sum() - 50 * s)
    assert prob.cost(u) == prob.weight * float(np.sum(u**2))
    # J * I_scale is the impulse in N s as s -> 0
    tiny = prob.propellant(1e-12 * prob.u_max)
    impulse = norms.sum() * prob.stage_map.reference.force_N * sc.stage_duration_s
    assert tiny.cost(u) * tiny.impulse_scale_Ns == pytest.approx(impulse, rel=1e-9)
    with pytest.raises(ValueError, match="smoothing"):
        prob.propellant(0.0)


def _stage_objective(Qu, Quu, u, mu, s):
    def f(w):
        d = w - u
        return Qu @ d + 0.5 * d @ (Quu + mu * np.eye(3)) @ d + _smoothed_norm(w, 1.0, s)
    return f


def test_stage_model_of_a_falling_thrust_steps_to_the_exact_stage_minimiser():
    """A coasting stage (|u| >> s) whose thrust should fall: the Newton step of the cost's
    expansion about u runs through u = 0 (so the model is built about the exact minimiser),
    and the model's regularised Newton step lands on the minimiser of the stage problem with
    the exact cost: its gradient vanishes there, and BFGS finds no lower value."""
    s, mu = 1e-3, 1e-3
    u = np.array([0.01, 0.002, 0.0])
    Quu = np.array([[0.02, 0.001, 0.0], [0.001, 0.03, 0.0], [0.0, 0.0, 0.01]])
    Qu = np.array([-0.6, 0.1, 0.05])
    # precondition: the expansion about u reverses the thrust
    g, h = _norm_terms(u, s)
    newton = u - np.linalg.solve(Quu + h + mu * np.eye(3), Qu + g)
    assert newton @ u < 0.0
    Qm, Hm = Qu.copy(), Quu.copy()
    work = [np.empty((3, 3)) for _ in range(3)] + [np.empty((3, 1)), np.empty((3, 1)), np.empty(3)]
    assert _propellant_model(Hm, Qm, u, 1.0, s, 1.0, mu, 0.0, False, *work)
    step = u - np.linalg.solve(Hm + mu * np.eye(3), Qm)
    # the stage problem's gradient vanishes there (it is strictly convex: the minimiser)
    gradient = Qu + (Quu + mu * np.eye(3)) @ (step - u) + _norm_terms(step, s)[0]
    assert np.max(np.abs(gradient)) < 1e-12 * np.max(np.abs(Qu))
    objective = _stage_objective(Qu, Quu, u, mu, s)
    best = minimize(objective, u, method="BFGS", options={"gtol": 1e-12}).x
    assert objective(step) <= objective(best)
    np.testing.assert_allclose(step, best, atol=1e-4 * np.linalg.norm(best))
    assert np.linalg.norm(step) < np.linalg.norm(u)


def test_stage_model_of_a_rising_thrust_is_the_expansion_about_the_nominal():
    """A thrust that grows keeps Newton's model: the cost's gradient and Hessian at u."""
    s, mu = 1e-3, 0.0
    u = np.array([0.2, 0.0, 0.0])
    Quu = 0.1 * np.eye(3)
    Qu = np.array([-1.5, 0.0, 0.0])
    g, h = _norm_terms(u, s)
    Qm, Hm = Qu.copy(), Quu.copy()
    work = [np.empty((3, 3)) for _ in range(3)] + [np.empty((3, 1)), np.empty((3, 1)), np.empty(3)]
    assert _propellant_model(Hm, Qm, u, 1.0, s, 1.0, mu, 0.0, False, *work)
    np.testing.assert_array_equal(Qm, Qu + g)
    np.testing.assert_array_equal(Hm, Quu + h)


class _SmoothedLinear(LinearModel):
    """The linear test model with the smoothed propellant cost ``w sum l_s(u_k)``."""

    def __init__(self, *args, smoothing, **kwargs):
        super().__init__(*args, **kwargs)
        self.smoothing = smoothing

    def cost(self, controls):
        sq = np.sum(np.square(controls), axis=1)
        return float(self.weight * np.sum(sq / (np.sqrt(sq + self.smoothing**2) + self.smoothing)))


def test_smoothed_linear_problem_reaches_the_convex_optimum():
    """On linear dynamics with a thrust bound the smoothed propellant problem is convex: the
    DDP's continuation on the smoothing, started from zero thrust, reaches the optimum SLSQP
    finds for the same problem, and its thrust is bang-bang (on the bound or near zero) but for
    a few stages."""
    rng = np.random.default_rng(3)
    nx, nu, n = 4, 3, 24
    A = np.eye(nx) + 0.05 * rng.standard_normal((nx, nx))
    B = 0.3 * rng.standard_normal((nx, nu))
    x0 = rng.standard_normal(nx)
    target = np.zeros(nx)
    u_max = 1.0
    model = _SmoothedLinear(A, B, x0, target, range(nx), n, weight=1.0, u_max=u_max, smoothing=1.0)
    u, b = np.zeros((n, nu)), None
    for s in smoothings(u_max)[:7]:  # down to 7.3e-4: the continuation's first seven steps
        model.smoothing = s
        res = solve_problem(model, u, b, options=DDPOptions(max_iterations=300))
        assert res.converged, (s, res.status)
        u, b = res.controls, res.multipliers

    def objective(z):
        return model.cost(z.reshape(n, nu))

    def terminal(z):
        return model.rollout(z.reshape(n, nu))[-1] - target

    cons = [{"type": "eq", "fun": terminal},
            {"type": "ineq", "fun": lambda z: u_max**2 - np.sum(z.reshape(n, nu) ** 2, axis=1)}]
    ref = minimize(objective, res.controls.ravel() * 0.9, constraints=cons, method="SLSQP",
                   options={"ftol": 1e-14, "maxiter": 1000})
    assert ref.success, ref.message
    assert res.cost == pytest.approx(ref.fun, rel=1e-6)
    assert np.max(np.abs(res.constraint)) < 1e-8
    norms = np.linalg.norm(res.controls, axis=1) / u_max
    assert np.sum((norms > 0.05) & (norms < 0.95)) <= 4


def test_smoothing_schedule_and_arcs():
    """The continuation starts at the bound, falls by SMOOTHING_FACTOR and ends at SMOOTHING_END;
    arcs are runs of stages above / below half the bound."""
    steps = smoothings(2.0)
    assert steps[0] == 2.0 and steps[-1] == pytest.approx(2e-6) and all(np.diff(steps) < 0)
    thrust = np.zeros((10, 3))
    thrust[[0, 1, 5, 9], 0] = 1.5
    thrust[6, 0] = 0.5 * 1.5 * BURN_FRACTION  # below half: a coast stage
    assert thrust_arcs(thrust, 1.5) == (3, 2)
    assert thrust_arcs(np.zeros((4, 3)), 1.5) == (0, 1)


def test_propellant_needs_a_bound_and_a_known_cost():
    with pytest.raises(ValueError, match="u_max_N"):
        solve(Scenario.paper(u_max_N=None), cost="propellant")
    with pytest.raises(ValueError, match="cost must be one of"):
        solve(Scenario.paper(), cost="fuel")
    with pytest.raises(ValueError, match="cost must be one of"):
        gym.make("orbit_env/OrbitRaising-v0", cost="fuel")


@pytest.fixture(scope="module")
def paper_propellant():
    return solve(Scenario.paper(), cost="propellant")


def test_paper_case_minimum_propellant(paper_propellant, tmp_path):
    """The paper case: the propellant optimum converges, uses less propellant than the energy
    optimum, is bang-bang (every stage on the bound or below 1 % of it, but at most two a
    switch), within its smoothing bound of the non-smooth optimum, and saves and loads."""
    res = paper_propellant
    assert res.converged and res.cost == "propellant", res.status
    assert res.energy_propellant_kg == pytest.approx(4.1329, rel=1e-4)  # the energy optimum's
    assert res.propellant_kg < 0.97 * res.energy_propellant_kg
    assert res.propellant_bound_kg < 1e-5 * res.propellant_kg
    norms = np.linalg.norm(res.thrust_N, axis=1) / 1.5
    burns, coasts = res.thrust_arcs
    assert burns >= 10 and abs(burns - coasts) <= 1
    between = np.count_nonzero((norms > 0.01) & (norms < 0.99))
    assert between <= 2 * (burns + coasts)
    assert res.constraint_violation <= 1e-9
    # the propellant is the mass used, the impulse over Isp g0
    sc = res.scenario
    assert res.propellant_kg == pytest.approx(res.impulse_Ns / (sc.isp_s * 9.80665), rel=1e-9)
    loaded = DDPResult.load(res.save(tmp_path / "propellant.npz"))
    assert (loaded.cost, loaded.energy_propellant_kg, loaded.smoothing_N, loaded.propellant_bound_kg) == (
        res.cost, res.energy_propellant_kg, res.smoothing_N, res.propellant_bound_kg)


def test_propellant_reward_replays_the_optimum(paper_propellant):
    """Replayed in the environment with cost="propellant", the optimum's rewards sum to minus its
    impulse over u_max_N tof_s (the terminal penalty aside), and its final mass is the
    optimiser's."""
    res = paper_propellant
    sc = res.scenario
    env = gym.make("orbit_env/OrbitRaising-v0", scenario=sc, cost="propellant").unwrapped
    env.reset(seed=0)
    rewards = []
    for thrust in res.thrust_N:
        _, r, terminated, _, info = env.step(thrust / sc.u_max_N)
        rewards.append(r)
    assert terminated and info["is_success"]
    # the return is the impulse over the stated factor, minus a (tiny) terminal penalty
    penalty = -sum(rewards) - res.impulse_Ns / (sc.u_max_N * sc.tof_s)
    assert 0.0 <= penalty < 1e-6
    assert env.state[6] * sc.reference.mass_kg == pytest.approx(res.final_mass_kg, rel=1e-12)
    traj = propagate(sc, res.thrust_N)
    assert traj.kepler[-1] == pytest.approx(res.kepler[-1], rel=1e-9, abs=1e-9)


def _short(hours: float, n: int, thrust_N: tuple[float, float, float]) -> Scenario:
    """A paper-like transfer to where a constant thrust arrives (a feasible target)."""
    base = Scenario.paper(tof_s=hours * 3600.0, n_stages=n)
    k = propagate(base, np.tile(thrust_N, (n, 1))).kepler[-1]
    return base.replace(target=KeplerianElements(*[float(v) for v in k]))


#: IPOPT options for starting at an optimum: a small barrier and bound push, so that the
#: interior point does not first walk away from it (measured on the short raise: 354
#: iterations to another, cheaper local optimum; with the defaults, 934 to the DDP's own).
NEAR_OPTIMUM = {"mu_init": 1e-6, "bound_push": 1e-9, "bound_frac": 1e-9}


def _smoothed_problem_and_optimum(case: str) -> tuple[Problem, np.ndarray, float]:
    """The DDP's smoothed problem of ``case``, its optimum's controls and propellant [kg]: the
    last of the continuation for the short transfers, its fifth (``s = 8.1e-3 u_max``) for the
    paper case, whose last one IPOPT does not solve from the DDP's answer within 15 minutes
    (its interior point leaves the optimum and crawls back in restoration steps)."""
    if case == "paper":
        import time

        from ddp_baseline.propellant import smoothings
        from ddp_baseline.subproblem import run_subproblem

        energy = solve(Scenario.paper())
        pb = Problem.from_scenario(energy.scenario, energy.elements, energy.constrained,
                                   np.append(energy.target_state, 0.0), energy.states[0])
        u = energy.thrust_N / pb.stage_map.reference.force_N
        b = energy.multipliers / pb.cost_scale_N2s
        for j, s in enumerate(smoothings(pb.u_max)[:5]):
            p = pb.propellant(s)
            b = b * p.weight / (2.0 * s * pb.weight) if j == 0 else b
            res = run_subproblem(p, u, b, energy.options, "propellant", True, None, time.perf_counter(),
                                 p.impulse_scale_Ns)
            assert res.converged, res.status
            u, b = res.controls, res.multipliers
        return p, u, (res.states[0, 6] - res.states[-1, 6]) * pb.stage_map.reference.mass_kg
    sc = _short(4, 100, (0.4, 0.0, 0.2)) if case == "short-plane" else _short(3, 60, (0.6, 0.0, 0.0))
    res = solve(sc, cost="propellant")
    assert res.converged, res.status
    pb = Problem.from_scenario(sc, res.elements, res.constrained, np.append(res.target_state, 0.0), res.states[0])
    force = pb.stage_map.reference.force_N
    return pb.propellant(res.smoothing_N / force), res.thrust_N / force, res.propellant_kg


@pytest.mark.slow
@pytest.mark.parametrize("case", ["paper", "short-plane", "short-raise"])
def test_propellant_agrees_with_direct_transcription(case):
    """IPOPT on the same discrete smoothed problem (a slack per stage), from the DDP's answer,
    finds the same propellant to 1e-4 relative, or a different local optimum: then both
    answers are evaluated in the problem (the same one for both), both meet its constraints
    and IPOPT's costs less. Optional extra: casadi."""
    pytest.importorskip("casadi")
    pytest.importorskip("sympy")
    from ddp_baseline.direct import solve_direct

    p, u_ddp, ddp_kg = _smoothed_problem_and_optimum(case)
    direct = solve_direct(p, u_ddp, max_iter=3000, cost="propellant", ipopt_options=NEAR_OPTIMUM)
    assert direct.status == "Solve_Succeeded", direct.status
    xs = p.rollout(direct.controls)
    assert np.max(np.abs(p.constraint(xs[-1]))) < 1e-8
    assert np.max(np.linalg.norm(direct.controls, axis=1)) <= p.u_max * (1 + 1e-6)
    ipopt_kg = (xs[0, 6] - xs[-1, 6]) * p.stage_map.reference.mass_kg
    if abs(ddp_kg - ipopt_kg) <= 1e-4 * ddp_kg:
        print(f"{case}: DDP {ddp_kg:.7f} kg, IPOPT {ipopt_kg:.7f} kg, the same optimum")
        return
    # a different local optimum of the same problem: both answers meet its constraints (the
    # DDP's converged, IPOPT's checked above), each is a solver's KKT point, IPOPT's costs less
    assert np.max(np.abs(p.constraint(p.rollout(u_ddp)[-1]))) < 1e-8
    assert p.cost(direct.controls) < p.cost(u_ddp)
    print(f"{case}: DDP {ddp_kg:.7f} kg, IPOPT {ipopt_kg:.7f} kg ({ipopt_kg / ddp_kg - 1:+.2e}), "
          f"{direct.iterations} iterations, {direct.wall_s:.0f} s")


def test_scorer_reports_the_propellant_gap_against_the_propellant_optimum(tmp_path):
    """With env cost="propellant" the scorer's reference is the minimum-propellant optimum: the
    DDP's own controls replayed open loop score a propellant gap of 0, and the nominal thrust a
    positive one; an energy env keeps the energy optimum (a different, larger propellant)."""
    from training.evaluation.evaluate import evaluate

    sc = _short(3, 60, (0.6, 0.0, 0.0))
    cache = tmp_path / "refs"
    replay = evaluate("ddp-open-loop", [sc], cache_root=cache, env_kwargs={"cost": "propellant"})
    row = replay["episodes"][0]
    assert row["is_success"] and row["ddp_converged"]
    assert row["propellant_gap"] == pytest.approx(0.0, abs=1e-9)
    assert replay["summary"]["mean_propellant_gap"] == pytest.approx(0.0, abs=1e-9)
    energy = evaluate("ddp-open-loop", [sc], cache_root=cache)["episodes"][0]
    assert energy["ddp_propellant_kg"] > row["ddp_propellant_kg"]
    assert energy["propellant_gap"] == pytest.approx(0.0, abs=1e-9)
    nominal = evaluate("nominal", [sc], cache_root=cache, env_kwargs={"cost": "propellant"})["episodes"][0]
    assert nominal["propellant_gap"] > 0.0


def test_vector_env_charges_the_same_propellant_as_the_single_env():
    """cost="propellant" in the native vector env: the same rewards as the single env, step by
    step, for the same actions (and the energy rewards unchanged)."""
    from orbit_env.envs import OrbitRaisingVectorEnv

    sc = Scenario.paper(n_stages=30)
    actions = np.random.default_rng(2).uniform(-0.8, 0.8, (30, 2, 3))
    for cost in ("propellant", "energy"):
        vec = OrbitRaisingVectorEnv(num_envs=2, scenario=sc, cost=cost)
        vec.reset(seed=0)
        singles = [gym.make("orbit_env/OrbitRaising-v0", scenario=sc, cost=cost).unwrapped for _ in range(2)]
        for env in singles:
            env.reset(seed=0)
        for k in range(29):  # the last step adds the terminal penalty
            _, rewards, _, _, _ = vec.step(actions[k])
            for b, env in enumerate(singles):
                _, r, _, _, _ = env.step(actions[k, b])
                assert rewards[b] == r
        if cost == "propellant":  # |T| dt / (u_max_N tof_s), |T| = |action| u_max_N
            assert r == pytest.approx(-np.linalg.norm(actions[28, 1]) * sc.stage_duration_s / sc.tof_s, rel=1e-12)
