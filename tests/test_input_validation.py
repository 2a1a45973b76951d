"""Strict types at the API boundary, and angles reduced modulo 360 deg before use."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddp_baseline import solve
from orbit_env import KeplerianElements, Scenario
from orbit_env.envs import OrbitRaisingEnv
from orbit_env.envs.episode import EpisodeOptions
from orbit_env.envs.vector import OrbitRaisingVectorEnv
from orbit_env.propagate import propagate

ORBIT = dict(a_km=7000.0, e=0.01, i_deg=87.0, raan_deg=40.0, argp_deg=40.0, nu_deg=0.0)


@pytest.mark.parametrize("name", list(ORBIT))
@pytest.mark.parametrize("bad", ["7000", True, np.bool_(False), None, [7000.0]])
def test_orbit_numbers_must_be_real_numbers(name, bad):
    with pytest.raises(ValueError, match=f"{name} must be a real number"):
        KeplerianElements(**{**ORBIT, name: bad})


def test_numpy_numbers_are_numbers():
    orbit = KeplerianElements(**{**ORBIT, "a_km": np.float32(7000.0), "i_deg": np.int64(87)})
    assert orbit.a_km == 7000.0 and isinstance(orbit.i_deg, float)


@pytest.mark.parametrize("field, bad", [("m0_kg", "150"), ("tof_s", True), ("u_max_N", "1.5"),
                                        ("j2", 1), ("nominal_thrust_N", ("0.6", 0.0, 0.0)),
                                        ("nominal_thrust_N", (True, 0.0, 0.0)), ("n_stages", 60.0)])
def test_scenario_fields_must_have_their_types(field, bad):
    with pytest.raises(ValueError, match=field):
        Scenario.paper(**{field: bad})


def test_from_dict_names_missing_and_unknown_keys():
    data = Scenario.paper().to_dict()
    assert Scenario.from_dict(data) == Scenario.paper()
    del data["tof_s"]
    data["tof_h"] = 24.0
    with pytest.raises(ValueError, match=r"missing key\(s\) \['tof_s'\], unknown key\(s\) \['tof_h'\]"):
        Scenario.from_dict(data)
    data = Scenario.paper().to_dict()
    del data["initial"]["nu_deg"]
    with pytest.raises(ValueError, match=r"initial: missing key\(s\) \['nu_deg'\]"):
        Scenario.from_dict(data)
    with pytest.raises(ValueError, match="scenario must be a mapping"):
        Scenario.from_dict(["paper"])
    data = Scenario.paper().to_dict()
    for key in ("nominal_thrust_N", "mass_divisor", "n_substeps"):  # the fields with defaults
        del data[key]
    assert Scenario.from_dict(data).n_substeps == 4


ENV_BAD = [
    ("min_perigee_altitude_km", "100"), ("min_perigee_altitude_km", True),
    ("success_tolerance", [1]), ("success_tolerance", {"a_km": "2"}), ("success_tolerance", "a_km"),
    ("rendezvous", "no"), ("rendezvous", 1), ("terminal_weight", "0.1"), ("failure_penalty", None),
    ("max_eccentricity", "0.9"), ("max_eccentricity", False), ("elements", 1), ("elements", ["mee"]),
]


@pytest.mark.parametrize("name, bad", ENV_BAD)
def test_env_keyword_arguments_are_checked_by_name(name, bad):
    for make in (OrbitRaisingEnv, lambda **kw: OrbitRaisingVectorEnv(2, **kw)):
        with pytest.raises(ValueError, match=name):
            make(**{name: bad})


def test_every_env_keyword_argument_is_an_episode_option_or_checked_beside():
    import inspect

    params = set(inspect.signature(OrbitRaisingEnv.__init__).parameters) - {"self"}
    options = set(EpisodeOptions.__dataclass_fields__)
    assert params - options == {"scenario", "sampler", "render_mode"}
    for name, bad in (("scenario", "paper"), ("sampler", 3), ("render_mode", "human")):
        with pytest.raises(ValueError, match=name):
            OrbitRaisingEnv(**{name: bad})


def test_solve_refuses_non_bool_rendezvous_and_bad_arguments():
    scenario = Scenario.paper(n_stages=30, tof_s=4320.0)
    for bad in ("no", 0, None):
        with pytest.raises(ValueError, match="rendezvous must be a bool"):
            solve(scenario, rendezvous=bad)
    with pytest.raises(ValueError, match="callback must be callable"):
        solve(scenario, callback="print")
    with pytest.raises(ValueError, match="scenario must be"):
        solve(scenario.to_dict())


# ------------------------------------------------------------------------------------ angles
@pytest.mark.parametrize("name, value", [("raan_deg", 1e300), ("raan_deg", 3.6e16), ("nu_deg", 1e20),
                                         ("argp_deg", -7.5e200), ("nu_deg", 1e-300)])
def test_any_finite_angle_gives_the_trajectory_of_its_reduced_value(name, value):
    paper = Scenario.paper()
    huge = paper.replace(initial=KeplerianElements(**{**_paper_initial(), name: value}))
    reduced = paper.replace(initial=KeplerianElements(**{**_paper_initial(), name: math.fmod(value, 360.0)}))
    assert getattr(huge.initial, name) == math.fmod(value, 360.0)
    a, b = propagate(huge), propagate(reduced)
    np.testing.assert_array_equal(a.states, b.states)
    assert a.states[-1, 5] - a.states[0, 5] > 2.0 * math.pi * 14  # 14 revolutions in 24 h


def test_a_huge_raan_changes_nothing_but_the_node():
    # J2 is axisymmetric: the node's longitude leaves the in-plane evolution unchanged.
    paper = propagate(Scenario.paper())
    turned = Scenario.paper().replace(initial=KeplerianElements(**{**_paper_initial(), "raan_deg": 1e300}))
    final = propagate(turned).kepler[-1]
    np.testing.assert_allclose(final[:3], paper.kepler[-1, :3], rtol=1e-9)
    assert abs(final[1] - 0.0109) < 1e-4  # not 0.184, as the unreduced 1e300 deg gave


def test_angles_inside_one_turn_are_kept_exactly():
    orbit = KeplerianElements(**{**ORBIT, "raan_deg": -359.5, "argp_deg": 359.999, "nu_deg": -1e-12})
    assert (orbit.raan_deg, orbit.argp_deg, orbit.nu_deg) == (-359.5, 359.999, -1e-12)
    assert KeplerianElements(**{**ORBIT, "nu_deg": 400.0 + 360.0 * 2**40}).nu_deg == 40.0


def _paper_initial() -> dict:
    return dict(zip(KeplerianElements.FIELDS, Scenario.paper().initial.as_array().tolist()))


def test_ddp_options_from_dict_names_unknown_keys_and_refuses_bool_steps():
    from ddp_baseline import DDPOptions

    assert DDPOptions.from_dict(DDPOptions().to_dict()) == DDPOptions()
    with pytest.raises(ValueError, match=r"unknown DDP option\(s\) \['tolerance'\]"):
        DDPOptions.from_dict({"tolerance": 1e-9})
    with pytest.raises(ValueError, match="line_search"):
        DDPOptions(line_search=(True,))


@pytest.mark.parametrize("bad", [["guidance"], 1, "pixels", None])
def test_the_observation_argument_is_checked_by_name(bad):
    for make in (OrbitRaisingEnv, lambda **kw: OrbitRaisingVectorEnv(2, **kw)):
        with pytest.raises(ValueError, match="observation must be one of"):
            make(observation=bad)
