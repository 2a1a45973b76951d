"""The terminal score (orbit_env.score): defined at circular and equatorial targets, the
Keplerian |error| elsewhere, and the decisions of the environment built on it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ddp_baseline
import orbit_env
from orbit_env import ScenarioSampler
from orbit_env.envs import DEFAULT_SUCCESS_TOLERANCE, EpisodeOptions
from orbit_env.envs.episode import is_success
from orbit_env.propagate import terminal_error
from orbit_env.score import E_DEFINED, I_DEFINED_DEG, SCORE_NAMES, angle_weights, score_error

TOL = np.array(list(DEFAULT_SUCCESS_TOLERANCE.values()))


def _elements(rng, n, e=(0.0, 0.3), i=(0.0, 180.0)):
    return np.column_stack([rng.uniform(6700, 9000, n), rng.uniform(*e, n), rng.uniform(*i, n),
                            rng.uniform(0, 360, n), rng.uniform(0, 360, n), rng.uniform(0, 360, n)])


def test_names_follow_the_keplerian_order():
    assert len(SCORE_NAMES) == 6 and SCORE_NAMES[:3] == ("a_km", "e", "i_deg")


def test_is_the_keplerian_error_where_every_angle_is_defined():
    rng = np.random.default_rng(0)
    lo_i = I_DEFINED_DEG + 0.5
    achieved = _elements(rng, 2000, e=(E_DEFINED, 0.5), i=(lo_i, 180.0 - lo_i))
    target = _elements(rng, 2000, e=(E_DEFINED, 0.5), i=(lo_i, 180.0 - lo_i))
    w_e, w_i = angle_weights(achieved, target)
    assert np.all(w_e == 1.0) and np.all(w_i == 1.0)
    # bit for bit: the decisions there are the Keplerian ones, at any tolerance
    np.testing.assert_array_equal(score_error(achieved, target), np.abs(terminal_error(achieved, target)))


def test_passing_e_and_i_on_the_paper_preset_implies_full_weights():
    # every target of the paper preset has e >= 0.01 and i within 81.5-98.5 deg: an orbit
    # within the e and i tolerances of it has both weights 1, so its decision is Keplerian
    rng = np.random.default_rng(1)
    sampler = ScenarioSampler.preset("paper")
    targets = np.array([sampler.sample(rng).target.as_array() for _ in range(300)])
    worst = targets.copy()
    worst[:, 1] -= DEFAULT_SUCCESS_TOLERANCE["e"]
    worst[:, 2] = np.where(targets[:, 2] < 90.0, targets[:, 2] - DEFAULT_SUCCESS_TOLERANCE["i_deg"],
                           targets[:, 2] + DEFAULT_SUCCESS_TOLERANCE["i_deg"])
    w_e, w_i = angle_weights(worst, targets)
    assert np.all(w_e == 1.0) and np.all(w_i == 1.0)


@pytest.mark.parametrize("kind", ["circular", "equatorial", "retrograde-equatorial", "circular-equatorial"])
def test_undefined_angles_do_not_count(kind):
    # rotating the achieved orbit's angles in a way that leaves the orbit (and the position
    # on it) unchanged leaves the score unchanged, however large the rotation
    rng = np.random.default_rng(2)
    target = np.array([7200.0, 0.02, 60.0, 30.0, 40.0, 50.0])
    achieved = target + np.array([0.5, 2e-4, 0.01, 0.01, 0.3, -0.2])
    if kind in ("circular", "circular-equatorial"):
        target[1], achieved[1] = 0.0, 3e-4
    if kind in ("equatorial", "circular-equatorial"):
        target[2], achieved[2] = 0.0, 0.02
    if kind == "retrograde-equatorial":
        target[2], achieved[2] = 180.0, 179.98
    base = score_error(achieved, target)
    assert np.all(base <= TOL)
    for delta in rng.uniform(-180.0, 180.0, 20):
        moved = achieved.copy()
        if kind == "circular":  # pericentre anywhere: argp + nu is the angle
            moved[4] += delta
            moved[5] -= delta
        elif kind == "equatorial":  # node anywhere: raan + argp is the angle
            moved[3] += delta
            moved[4] -= delta
        elif kind == "retrograde-equatorial":  # at i = 180 deg: raan - argp
            moved[3] += delta
            moved[4] += delta
        else:  # only the true longitude raan + argp + nu
            moved[3] += delta
            moved[4] += 0.5 * delta
            moved[5] -= 1.5 * delta
        np.testing.assert_allclose(score_error(moved, target), base, atol=1e-9)
        # the Keplerian comparison calls the same orbit a miss
        kep = np.abs(terminal_error(moved, target))
        if abs(delta) > 5.0:
            assert np.any(kep > TOL)


def test_continuous_across_the_singular_targets():
    # a target slightly off circular/equatorial scores (nearly) as the singular one
    achieved = np.array([7200.0, 4e-4, 0.03, 10.0, 200.0, 77.0])
    for j, singular in ((1, 0.0), (2, 0.0)):
        target = np.array([7200.5, 0.0, 0.0, 170.0, 20.0, 300.0])
        near = target.copy()
        near[j] = singular + 1e-9
        np.testing.assert_allclose(score_error(achieved, near), score_error(achieved, target), atol=1e-4)
    # and the weights change smoothly through the fade
    e = np.linspace(0.0, 2 * E_DEFINED, 201)
    el = np.column_stack([np.full(201, 7200.0), e, np.full(201, 50.0), np.zeros(201), np.zeros(201), np.zeros(201)])
    w_e, _ = angle_weights(el, el)
    assert np.max(np.abs(np.diff(w_e))) <= 0.0101


def test_success_uses_the_score():
    options = EpisodeOptions()
    target = np.array([7200.0, 0.0, 50.0, 30.0, 40.0, 50.0])
    achieved = target + np.array([0.5, 3e-4, 0.01, 0.01, 120.0, -120.0])  # circular target, u matched
    score = score_error(achieved, target)
    assert bool(is_success(score, np.array(1), options))
    assert not bool(is_success(np.abs(terminal_error(achieved, target)), np.array(1), options))


def _first_draws(kind: str, n: int, seed: int = 123) -> list:
    rng = np.random.default_rng(seed)
    sampler = ScenarioSampler.preset("wide-leo")
    found = []
    while len(found) < n:
        sc = sampler.sample(rng)
        if (kind == "circular" and sc.target.e == 0.0 and sc.target.i_deg > 0.0) or (
                kind == "equatorial" and sc.target.i_deg == 0.0):
            found.append(sc)
    return found


@pytest.mark.parametrize("kind", ["circular", "equatorial"])
def test_ddp_optimum_to_a_singular_target_is_a_success(kind):
    # the optimum lands on the target to round-off in the MEE; its Keplerian angles there
    # are those of a round-off vector (a plain comparison calls it a miss by up to 180 deg,
    # on this machine or another), the score does not
    scenario = _first_draws(kind, 2)[1]
    res = ddp_baseline.solve(scenario)
    assert res.converged, res.status
    if kind == "circular":
        assert res.kepler[-1, 1] < 1e-12  # e at round-off: the pericentre is undefined
    else:
        assert res.kepler[-1, 2] < 1e-9  # i at round-off [deg]: the node is undefined
    env = gym.make(orbit_env.ENV_ID, scenario=scenario)
    env.reset(seed=0)
    for thrust in res.thrust_N:
        *_, info = env.step(thrust / scenario.u_max_N)
    assert info["end_reason"] == "final_time"
    assert np.all(info["score_error"] <= 1e-3 * TOL), info["score_error"]
    assert info["is_success"]
