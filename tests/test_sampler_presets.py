"""Named ScenarioSampler presets: the default's draws unchanged, the wide and many-revolution
presets' documented ranges, and the preset name wired through references and training."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

import ddp_baseline
from orbit_env import ScenarioSampler, propagate
from orbit_env.constants import R_EARTH_KM
from orbit_env.sampler import PRESET_NAMES, SAMPLER_PRESETS
from training.rl.config import TrainConfig
from training.references.sets import default_out
from training.references.scenarios import random_scenarios, scenario_set
from training.rl.train import training_sampler

#: 12 default draws (random_scenarios(6, 0, "train"), random_scenarios(3, 5, "test"), 3 draws
#: of default_rng(11)) as they were before presets existed: reference sets, tests and shipped
#: models depend on them. SHA-256 of their JSON without the target node, which alone is not
#: drawn bit for bit: it is aimed where a propagation of the nominal control takes the node
#: (sin / cos over 600 stages, the last bits the machine's libm's), so it is compared to
#: 1e-9 deg instead.
DEFAULT_DRAWS_SHA256 = "1678b1025956326d09dd4f571552c66012be9674405df6bcf66bcdb6e5342fdb"
DEFAULT_TARGET_RAAN_DEG = (28.483880754014336, 315.54758092139775, 77.19202466583236, 34.82506627134353,
                           247.50657585164964, 327.1685983784176, 294.8839148278586, 149.40292150903363,
                           168.3675650992008, 10.570537809330661, 282.92783032884006, 288.45762712630335)


def _digest_and_nodes(scenarios) -> tuple[str, np.ndarray]:
    dicts = [s.to_dict() for s in scenarios]
    nodes = np.array([d["target"].pop("raan_deg") for d in dicts])
    return hashlib.sha256(json.dumps(dicts).encode()).hexdigest(), nodes


@pytest.mark.parametrize("sampler", [ScenarioSampler(), ScenarioSampler.preset("paper")])
def test_the_default_draws_are_unchanged(sampler):
    draws = random_scenarios(6, 0, "train", sampler) + random_scenarios(3, 5, "test", sampler)
    rng = np.random.default_rng(11)
    draws += [sampler.sample(rng) for _ in range(3)]
    digest, nodes = _digest_and_nodes(draws)
    assert digest == DEFAULT_DRAWS_SHA256
    off = np.mod(nodes - np.array(DEFAULT_TARGET_RAAN_DEG) + 180.0, 360.0) - 180.0
    np.testing.assert_allclose(off, 0.0, atol=1e-9)
    assert scenario_set("random", 6, 0, "train") == scenario_set("random", 6, 0, "train", preset="paper")


def test_unknown_preset_names_the_allowed_ones():
    with pytest.raises(ValueError, match=r"unknown scenario preset 'leo'; allowed: \['paper', 'wide-leo', 'many-rev', 'eclipse'\]"):
        ScenarioSampler.preset("leo")
    with pytest.raises(ValueError, match="unknown ScenarioSampler field"):
        ScenarioSampler.preset("wide-leo", inclination=(0, 1))
    with pytest.raises(ValueError, match="circular_fraction"):
        ScenarioSampler(circular_fraction=1.5)
    assert set(PRESET_NAMES) == set(SAMPLER_PRESETS) and all(p["doc"] for p in SAMPLER_PRESETS.values())


def test_preset_fields_can_be_overridden():
    s = ScenarioSampler.preset("wide-leo", initial_i_deg=(10.0, 20.0))
    assert s.initial_i_deg == (10.0, 20.0) and s.equatorial_fraction == 0.1


def test_wide_leo_draws_circular_equatorial_and_retrograde_orbits():
    sampler = ScenarioSampler.preset("wide-leo")
    rng = np.random.default_rng(0)
    draws = [sampler.sample(rng) for _ in range(300)]
    for s in draws:
        assert 300.0 <= s.initial.a_km - R_EARTH_KM <= 900.0 and 900.0 <= s.target.a_km - R_EARTH_KM <= 1400.0
        assert 0.0 <= s.initial.e <= 0.01 and 0.0 <= s.target.e <= 0.05
        assert s.initial.a_km * (1.0 - s.initial.e) - R_EARTH_KM >= 230.0  # pericentre altitude
        assert 0.0 <= s.initial.i_deg < 180.0 and 0.0 <= s.target.i_deg < 180.0
        assert abs(s.target.i_deg - s.initial.i_deg) <= 1.0 + 1e-9 or s.target.i_deg > 179.0
        assert s.n_stages == 600 and s.u_max_N == 1.5
    frac = lambda pred: np.mean([pred(s) for s in draws])  # noqa: E731
    assert 0.12 < frac(lambda s: s.initial.e == 0.0) < 0.28 and 0.12 < frac(lambda s: s.target.e == 0.0) < 0.28
    assert 0.05 < frac(lambda s: s.initial.i_deg == 0.0) < 0.16
    assert any(s.initial.i_deg == 0.0 and s.target.i_deg == 0.0 for s in draws)
    assert frac(lambda s: s.initial.i_deg > 90.0) > 0.3
    # only the modified equinoctial elements fly the singular orbits
    singular = next(s for s in draws if s.initial.i_deg == 0.0 and s.initial.e == 0.0)
    assert propagate(singular, elements="mee").completed
    with pytest.raises(ValueError):
        propagate(singular, elements="kepler")
    with pytest.raises(ValueError):
        ddp_baseline.solve(singular, "kepler")


def test_no_target_is_exactly_retrograde_equatorial():
    s = ScenarioSampler(initial_i_deg=(179.9, 180.0), delta_i_deg=(0.5, 1.0)).sample(np.random.default_rng(0))
    assert 179.0 <= s.target.i_deg < 180.0


def test_many_rev_preset_flies_over_a_hundred_revolutions():
    sampler = ScenarioSampler.preset("many-rev")
    s = sampler.sample(np.random.default_rng(1))
    assert s.n_stages == 6000 and s.tof_s == 10 * 86400.0 and s.nominal_thrust_N == (0.2, 0.0, 0.0)
    assert 2800.0 <= s.target.a_km - R_EARTH_KM <= 3800.0
    traj = propagate(s)
    assert traj.completed
    revolutions = (traj.states[-1, 5] - traj.states[0, 5]) / (2.0 * math.pi)
    assert 100.0 < revolutions < 160.0
    # the nominal raise reaches the target band: the first guess is sized for the transfer
    assert 2000.0 < traj.kepler[-1, 0] - R_EARTH_KM < 4500.0
    assert 40.0 < s.n_stages / revolutions < 60.0  # stages a revolution, on average


def test_the_preset_reaches_training_and_reference_sets():
    config = TrainConfig(scenario_preset="wide-leo")
    assert training_sampler(config) == ScenarioSampler.preset("wide-leo")
    assert str(config.references_path()).endswith("train-wide-leo-seed0-n64")
    assert str(TrainConfig().references_path()).endswith("train-seed0-n64")
    with pytest.raises(ValueError, match="scenario_preset must be one of"):
        TrainConfig(scenario_preset="wide")
    assert str(default_out("random", "train", 0, "many-rev")).endswith("random-many-rev-train-seed0")
    assert str(default_out("random", "train", 0)).endswith("random-train-seed0")
    wide = scenario_set("random", 2, 0, "train", preset="wide-leo")
    assert wide == random_scenarios(2, 0, "train", ScenarioSampler.preset("wide-leo"))


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_the_environment_draws_from_every_preset(name):
    from orbit_env.envs import OrbitRaisingEnv

    env = OrbitRaisingEnv(sampler=ScenarioSampler.preset(name))
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        assert np.all(np.isfinite(obs))
    assert env.scenario.n_stages == ScenarioSampler.preset(name).base.n_stages
